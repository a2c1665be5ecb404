"""Thin webs: the opening test finds a web narrower than min web + kerf, and the repair."""

from __future__ import annotations

import dataclasses

import pytest
from shapely.geometry import Point, box

from springcam.cam.webs import remove_thin_webs, thin_webs, web_radius

MIN_WEB, KERF = 0.5, 0.2


def plate_with_slot_and_notch(web: float):
    """A 60 × 40 plate slotted from the top at u = 0 (3.2 wide) with a notch beside it that
    leaves ``web`` mm of material (the bunny's H2a had 0.084 mm)."""
    plate = box(-30, 0, 30, 40)
    slot = box(-1.6, 20, 1.6, 41)
    notch = box(1.6 + web, 25, 12, 28.2)
    return plate.difference(slot).difference(notch)


def test_a_notch_next_to_a_slot_is_found_where_it_is():
    poly = plate_with_slot_and_notch(0.084)
    webs = thin_webs(poly, min_web=MIN_WEB, kerf=KERF)
    assert len(webs) == 1
    w = webs[0]
    assert w.width == pytest.approx(0.084, abs=1e-3)
    assert w.length == pytest.approx(3.2, abs=1e-2)
    assert 1.6 < w.at[0] < 1.684 and 25 < w.at[1] < 28.2


def test_the_repair_merges_the_notch_into_the_slot_and_nothing_else_moves():
    poly = plate_with_slot_and_notch(0.084)
    fixed, removed = remove_thin_webs(poly, min_web=MIN_WEB, kerf=KERF)
    assert len(removed) == 1
    assert thin_webs(fixed, min_web=MIN_WEB, kerf=KERF) == []
    assert not fixed.covers(Point(1.64, 26.5))  # the web is gone: notch and slot are one cut
    assert poly.area - fixed.area == pytest.approx(0.084 * 3.2, rel=1e-3)
    # every other edge stays exactly where it was
    assert fixed.symmetric_difference(poly).area == pytest.approx(0.084 * 3.2, rel=1e-3)


@pytest.mark.parametrize("web", [0.71, 1.0, 3.0])
def test_webs_at_least_min_web_plus_kerf_are_sound(web):
    assert 2 * web_radius(MIN_WEB, KERF) == pytest.approx(0.7)
    poly = plate_with_slot_and_notch(web)
    assert thin_webs(poly, min_web=MIN_WEB, kerf=KERF) == []
    fixed, removed = remove_thin_webs(poly, min_web=MIN_WEB, kerf=KERF)
    assert removed == [] and fixed.equals(poly)


def test_corners_and_wedges_are_not_webs():
    # right-angled notches, slots and a rectangle's corners lose nothing under the opening
    assert thin_webs(box(0, 0, 50, 3), min_web=MIN_WEB, kerf=KERF) == []
    assert thin_webs(box(0, 0, 50, 50).difference(box(10, 10, 20, 60)), min_web=MIN_WEB,
                     kerf=KERF) == []


def test_make_cam_refuses_a_part_with_a_thin_web():
    """A holder piece with a notch 0.084 mm beside its slot gets past nothing: make_cam's
    check names the part and the place (the repair in make_holders normally removes it)."""
    from springcam import pipeline
    from springcam.cam.model import Part
    from springcam.errors import LayoutError
    from springcam.params import load_profile

    prof = load_profile("plywood-3mm")
    bad = Part(id="H2a", kind="holder", role="holder", shape=plate_with_slot_and_notch(0.084))
    ok = dataclasses.replace(bad, id="H1a", shape=plate_with_slot_and_notch(1.0))
    with pytest.raises(LayoutError, match=r"part H2a: a web 0\.084 mm wide .* at \(1\.6, 2"):
        pipeline._assembly_checks((ok, bad), None, None, prof, prof)
    assert pipeline._assembly_checks((ok,), None, None, prof, prof)["ok"] is True


def test_the_lost_material_is_what_the_opening_inside_the_part_loses(monkeypatch):
    """``_lost`` subtracts the erode-dilate of a part without first cutting it back to the
    part (a mitre may reach past a corner, outside it): the same webs as with that cut, on
    notched plates and on a wound strip."""
    import numpy as np
    from shapely.geometry import LineString

    from springcam.cam import webs as webs_mod

    t = np.linspace(0, 6 * np.pi, 800)
    curve = np.c_[(30 - 1.2 * t) * np.cos(t), (30 - 1.2 * t) * np.sin(t)]
    strip = LineString(curve).buffer(2.0, single_sided=True, quad_segs=8)
    shapes = (plate_with_slot_and_notch(0.084), plate_with_slot_and_notch(0.3), strip)
    r = web_radius(MIN_WEB, KERF)
    got = [webs_mod._lost(shape, r) for shape in shapes]
    opened = webs_mod._opened
    monkeypatch.setattr(webs_mod, "_opened", lambda g, r: opened(g, r).intersection(g))
    ref = [webs_mod._lost(shape, r) for shape in shapes]
    assert [len(w) for w in got] == [len(w) for w in ref] and len(got[0]) == 1
    for a, b in zip(got, ref, strict=True):
        for (ga, la), (gb, lb) in zip(a, b, strict=True):
            assert ga.symmetric_difference(gb).area < 1e-9 and la == pytest.approx(lb)
