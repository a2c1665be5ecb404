import dataclasses

import numpy as np
import pytest
import shapely
from shapely.geometry import LineString, Point

from springcam.cam import strips
from springcam.cam.samples import spiral_spring_set, spiral_sub_spring
from springcam.cam.strips import CutStyle
from springcam.errors import InputError


def test_cut_style_accepts_name_or_enum_and_rejects_others():
    assert CutStyle.parse("strip") is CutStyle.STRIP
    assert CutStyle.parse("SINGLE") is CutStyle.SINGLE
    assert CutStyle.parse(CutStyle.SINGLE) is CutStyle.SINGLE
    with pytest.raises(InputError, match="valid: strip, single"):
        CutStyle.parse("double")
    with pytest.raises(InputError):
        CutStyle.parse(3)


@pytest.mark.parametrize("clockwise", [False, True])
@pytest.mark.parametrize("f", [1, -1])
def test_strip_has_width_d_on_the_inside_of_the_winding(clockwise, f):
    d, g = 3.0, 1.0
    sub = spiral_sub_spring(r0=50, turns=3, d=d, g=g, f=f, clockwise=clockwise)
    poly = strips.strip_polygon(sub.flat, d)
    assert poly.is_valid and poly.geom_type == "Polygon"
    # the curve is the strip's outer edge: every curve point on the boundary
    assert shapely.distance(shapely.points(sub.flat), poly.exterior).max() < 1e-9
    # the middle of the strip is inside, a point just outside the curve is not
    r = np.linalg.norm(sub.flat, axis=1)
    u = sub.flat / r[:, None]
    i = len(sub.flat) // 2
    assert poly.contains(Point(sub.flat[i] - u[i] * d / 2))
    assert not poly.contains(Point(sub.flat[i] + u[i] * 0.2))
    # area ≈ d × centre line length
    cl = LineString(strips.centreline(sub.flat, d))
    assert poly.area == pytest.approx(d * cl.length, rel=0.01)


def test_strip_part_carries_label_and_ticks_inside_the_strip():
    sub = spiral_sub_spring("S2.3", r0=50, turns=2.5)
    contacts = sub.flat[[100, 400, 700]] + 0.05
    part = strips.make_strip(sub, d=3.0, g=1.0, contacts=contacts)
    assert (part.id, part.kind, part.role) == ("S2.3", "strip", "spring")
    assert part.label.startswith("S2.3")
    grown = part.shape.buffer(1e-6)
    for stroke in part.engrave:
        assert shapely.contains_xy(grown, stroke[:, 0], stroke[:, 1]).all()
    ticks = [e for e in part.engrave if len(e) == 2 and np.isclose(
        np.linalg.norm(e[1] - e[0]), 0.7 * 3.0)]
    assert len(ticks) >= 3


def test_single_style_cuts_about_half():
    sub = spiral_sub_spring(r0=90, turns=8, d=3.0, g=1.0)
    ss = spiral_spring_set(1)
    ss = type(ss)(springs=(type(ss.springs[0])(id="S1", sub_springs=(sub,)),), d=3.0, g=1.0,
                  h=8.0, a_min=0.4)
    lengths = strips.cut_lengths_by_style(ss)
    assert lengths["single"] < 0.65 * lengths["strip"]
    foot, lines = strips.single_cut_geometry(sub.flat, 3.0, 1.0)
    assert foot.is_valid and len(foot.interiors) == 1
    assert len(lines) == 1
    # the gap line lies inside the footprint and is g/2 outside the curve
    assert shapely.contains_xy(foot.buffer(1e-6), lines[0][:, 0], lines[0][:, 1]).all()
    dist = shapely.distance(shapely.points(lines[0][::50]), LineString(sub.flat))
    assert np.allclose(dist, 0.5, atol=1e-3)
    # strips between two passes of the line are d + g wide: area ≈ (d + g) × length
    assert foot.area == pytest.approx(4.0 * sub.length_mm, rel=0.08)


def test_cut_lengths_take_the_parts_made_in_one_style_as_they_are():
    """CAM passes its strip parts: their style's total is their cut length, the other
    style's is made as without them (the same numbers either way)."""
    ss = spiral_spring_set(3)
    for style in strips.CutStyle:
        made = strips.make_strips(ss, style=style)
        assert strips.cut_lengths_by_style(ss, made, style) == pytest.approx(
            strips.cut_lengths_by_style(ss), abs=1e-9)
    fake = [dataclasses.replace(p, cut_lines=(np.array([[0.0, 0.0], [1000.0, 0.0]]),))
            for p in strips.make_strips(ss)]  # 1 m more each: the given parts are used
    got = strips.cut_lengths_by_style(ss, fake, "strip")
    assert got["strip"] == pytest.approx(strips.cut_lengths_by_style(ss)["strip"] + 3000.0)


def test_make_strips_one_part_per_sub_spring():
    ss = spiral_spring_set(4)
    parts = strips.make_strips(ss, style="single")
    assert [p.id for p in parts] == [s.id for s in ss.sub_springs]
    assert all(p.cut_lines for p in parts)
    assert not any(p.cut_lines for p in strips.make_strips(ss))


def test_short_strip_keeps_its_label_on_the_strip():
    sub = spiral_sub_spring("S1.12", r0=12, turns=0.3, d=3.0, g=1.0)
    part = strips.make_strip(sub, d=3.0, g=1.0)
    pts = np.vstack(part.engrave)
    assert shapely.contains_xy(part.shape.buffer(0.01), pts[:, 0], pts[:, 1]).all()
