import itertools
from dataclasses import replace

import numpy as np
import pytest
import shapely
from shapely.geometry import Point, box

from springcam.cam import layout, strips
from springcam.cam.model import Part
from springcam.cam.samples import spiral_spring_set, spiral_sub_spring
from springcam.errors import LayoutError
from springcam.params import load_profile


@pytest.fixture(scope="module")
def profile():
    return load_profile("plywood-3mm")


def _check(sheets, parts, profile, spacing):
    by_id = {p.id: p for p in parts}
    placed = []
    for sh in sheets:
        W, H = sh.size_mm
        inner = box(profile.margin_mm, profile.margin_mm, W - profile.margin_mm,
                    H - profile.margin_mm)
        geoms = layout.sheet_geometry(sh, by_id)
        for g in geoms.values():
            assert inner.contains(g)
        for (ia, a), (ib, b) in itertools.combinations(geoms.items(), 2):
            assert a.distance(b) >= spacing - 1e-6, (ia, ib, a.distance(b))
        placed += list(geoms)
        area = sum(by_id[p.part_id].shape.area for p in sh.placements)
        assert sh.utilisation == pytest.approx(area / (W * H), abs=1e-4)
        assert 0 < sh.utilisation <= 1
    assert sorted(placed) == sorted(by_id)


def test_ten_strips_do_not_overlap_and_keep_spacing(profile):
    parts = strips.make_strips(spiral_spring_set(10))
    sheets = layout.layout_sheets(parts, profile)
    _check(sheets, parts, profile, profile.kerf_mm + layout.PART_MARGIN_MM)
    assert sheets[0].id == "plywood-3mm-1"


def test_small_parts_go_into_the_middle_of_a_spiral(profile):
    big = strips.make_strip(spiral_sub_spring("S1.1", r0=70, turns=2, d=3, g=1), d=3, g=1)
    small = [Part(id=f"H{k}", kind="holder", role="holder", shape=Point(0, 0).buffer(12))
             for k in range(2)]
    b = big.shape.bounds
    size = (b[2] - b[0] + 2 * profile.margin_mm + 2, b[3] - b[1] + 2 * profile.margin_mm + 2)
    prof = replace(profile, sheet_mm=size)
    sheets = layout.layout_sheets([big, *small], prof)
    assert len(sheets) == 1
    _check(sheets, [big, *small], prof, prof.kerf_mm + layout.PART_MARGIN_MM)


def test_rotation_is_used_for_long_parts(profile):
    W, H = profile.sheet_mm
    long = Part(id="H1a", kind="holder", role="holder", shape=box(0, 0, 20, H - 5))
    rotated = shapely.affinity.rotate(box(0, 0, 20, H - 5), 30, origin=(0, 0))
    tilted = Part(id="H2a", kind="holder", role="holder", shape=rotated)
    sheets = layout.layout_sheets([long, tilted], profile)
    assert len(sheets) == 1
    _check(sheets, [long, tilted], profile, profile.kerf_mm + layout.PART_MARGIN_MM)


def test_more_sheets_when_full(profile):
    parts = [Part(id=f"P{k}", kind="holder", role="holder", shape=box(0, 0, 180, 130))
             for k in range(5)]
    sheets = layout.layout_sheets(parts, profile)
    assert [s.id for s in sheets] == ["plywood-3mm-1", "plywood-3mm-2"]
    _check(sheets, parts, profile, profile.kerf_mm + layout.PART_MARGIN_MM)


def test_part_too_big_names_part_size_sheet_and_height(profile):
    huge = Part(id="S1.1", kind="strip", role="spring", shape=Point(0, 0).buffer(250))
    with pytest.raises(LayoutError) as exc:
        layout.layout_sheets([huge], profile, model_height_mm=200.0)
    msg = str(exc.value)
    assert "S1.1" in msg and "500.0 × 500.0 mm" in msg and "plywood-3mm" in msg
    assert "400 × 300 mm" in msg and "--height" in msg
    suggested = float(msg.split("--height ")[1].split()[0])
    assert 0 < suggested < 200 * (290 / 500)


def test_place_points_matches_placed_geometry():
    pl = layout.Placement("P", 37.0, (12.0, -3.0))
    pts = np.array([[1.0, 2.0], [5.0, -1.0]])
    moved = layout.place_points(pts, pl)
    geom = layout.placed_geometry(shapely.MultiPoint(pts), pl)
    assert np.allclose(moved, shapely.get_coordinates(geom))


def test_check_sheet_reports_overlaps(profile):
    parts = [Part(id=f"P{k}", kind="holder", role="holder", shape=box(0, 0, 50, 40))
             for k in range(3)]
    sheets = layout.layout_sheets(parts, profile)
    by_id = {p.id: p for p in parts}
    assert layout.check_sheet(sheets[0], by_id, profile) == []
    bad = replace(sheets[0], placements=tuple(
        layout.Placement(p.part_id, 0.0, (10.0 + k * 50.5, 10.0))
        for k, p in enumerate(sheets[0].placements)))
    problems = layout.check_sheet(bad, by_id, profile)
    assert len(problems) == 2 and "closer than 1.2 mm" in problems[0]


def test_fit_scale_is_the_factor_at_which_a_part_just_fits(profile):
    """A 500 mm disc needs 289.8/500 (the sheet's short side inside the margins); a long bar
    fits diagonally-free only when turned to the long side; what fits gives 1."""
    W, H = profile.sheet_mm
    m = profile.margin_mm + profile.kerf_mm / 2
    disc = Point(0, 0).buffer(250, quad_segs=64)
    s = layout.fit_scale([disc], profile)
    assert s == pytest.approx((H - 2 * m) / 500.0, rel=1e-3)
    bar = box(0, 0, 20, 2 * (W - 2 * m))  # along y: only turned by 90° is it 2× too long
    assert layout.fit_scale([bar], profile) == pytest.approx(0.5, rel=1e-6)
    small = box(0, 0, 100, 100)
    assert layout.fit_scale([small], profile) == 1.0
    assert layout.fit_scale([small, disc], profile) == s
    # scaled by it, the disc is laid out (and by a little more, it is refused)
    fits = shapely.affinity.scale(disc, s * 0.999, s * 0.999)
    assert layout.layout_sheets([Part(id="S1.1", kind="strip", role="spring", shape=fits)],
                                profile)
    with pytest.raises(LayoutError):
        too = shapely.affinity.scale(disc, s * 1.01, s * 1.01)
        layout.layout_sheets([Part(id="S1.1", kind="strip", role="spring", shape=too)], profile)
