"""Slice loops → material regions by orientation: outer loops minus hole loops."""

from __future__ import annotations

import numpy as np
import pytest
import shapely

from springcam.geometry import regions


def _ring(r, n, *, clockwise=False, centre=(0.0, 0.0)):
    t = 2 * np.pi * np.arange(n) / n
    t = -t if clockwise else t
    return np.column_stack([centre[0] + r * np.cos(t), centre[1] + r * np.sin(t)])


def _points(*rings):
    pts = np.vstack(rings)
    starts = np.cumsum([0] + [len(r) for r in rings])
    loops = [np.arange(a, b) for a, b in zip(starts[:-1], starts[1:], strict=True)]
    return pts, loops


def test_signs_follow_the_winding():
    pts, loops = _points(_ring(10, 24), _ring(4, 12, clockwise=True))
    area = regions.signed_areas(pts, loops)
    assert area[0] == pytest.approx(0.5 * 24 * 100 * np.sin(2 * np.pi / 24), rel=1e-12)
    assert area[1] < 0
    assert regions.loop_signs(pts, loops).tolist() == [1, -1]
    # a degenerate loop between them has no area and changes no other loop's
    mixed = regions.signed_areas(pts, [loops[0], np.array([0, 1]), loops[1]])
    assert mixed[1] == 0 and mixed[[0, 2]] == pytest.approx(area, rel=1e-12)


def test_a_lone_hole_loop_is_material_around_it_not_a_disk():
    pts, loops = _points(_ring(4, 12, clockwise=True))
    frame = shapely.box(-50, -50, 50, 50)
    region = regions.loops_region(pts, loops, regions.loop_signs(pts, loops), frame=frame)
    assert not region.contains(shapely.Point(0, 0))  # the hole is empty
    assert region.contains(shapely.Point(20, 0))
    assert region.area == pytest.approx(100 * 100 - abs(regions.signed_areas(pts, loops)[0]))
    assert regions.loops_region(pts, loops, [-1]) is None  # no frame: nothing to cut from


def test_outer_minus_holes_and_islands_in_holes():
    # outer r=20, hole r=12 in it, an island r=6 in the hole, a hole r=2 in the island
    pts, loops = _points(_ring(20, 48), _ring(12, 36, clockwise=True), _ring(6, 24),
                         _ring(2, 12, clockwise=True))
    signs = regions.loop_signs(pts, loops)
    region = regions.loops_region(pts, loops, signs)
    for x, inside in [(16, True), (9, False), (4, True), (0, False)]:
        assert region.contains(shapely.Point(x, 0.1)) is inside
    polys = regions.plane_polygons(pts, loops, signs)
    owner = {int(outer[0]): [int(h[0]) for h in holes] for outer, holes in polys}
    assert owner == {int(loops[0][0]): [int(loops[1][0])], int(loops[2][0]): [int(loops[3][0])]}
