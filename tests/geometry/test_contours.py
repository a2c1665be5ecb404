"""Layer contours: exact critical intervals, and keyframe bands on meshes with many heights."""

from __future__ import annotations

import numpy as np
import pytest
import shapely

from springcam.geometry import contours as C
from springcam.geometry.contours import layer_contours, layer_intervals, loop_xy


def _contour_at(vertices, intervals, z):
    """Polygons (shapely) of the contour at height z from the intervals that hold it."""
    iv = next(iv for iv in intervals if iv.za <= z <= iv.zb)
    return [shapely.Polygon(loop_xy(vertices, lp, np.array([z]))[0]) for lp in iv.loops]


def _jittered_band(seed=0, sections=72, rows=40, height=5.0):
    """A closed band between z = 0 and z = height (a bulging tube) whose inner vertices each
    sit at their own height: what marching cubes makes, a distinct height per vertex."""
    rng = np.random.default_rng(seed)
    zr = np.linspace(0.0, height, rows)
    z = np.repeat(zr[:, None], sections, axis=1)
    z[1:-1] += rng.uniform(-0.3, 0.3, (rows - 2, sections)) * (height / rows)
    t = np.linspace(0, 2 * np.pi, sections, endpoint=False)[None, :] + 0.02 * z
    r = 20.0 + 3.0 * np.sin(z / height * np.pi)
    v = np.column_stack([(r * np.cos(t)).ravel(), (r * np.sin(t)).ravel(), z.ravel()])
    faces = []
    for i in range(rows - 1):
        for j in range(sections):
            a, b = i * sections + j, i * sections + (j + 1) % sections
            c, d = a + sections, b + sections
            faces += [(a, b, d), (a, d, c)]  # outward: CCW seen from outside
    return v, np.array(faces)


def test_few_heights_are_sliced_exactly():
    v, f = _jittered_band()
    flat = v.copy()
    flat[:, 2] = np.round(flat[:, 2] / (5.0 / 39)) * (5.0 / 39)  # rows back on their planes
    pts, ivs = layer_contours(flat, f)
    exact = layer_intervals(flat, f)
    assert pts is not None and len(ivs) == len(exact) == 39
    assert all(a.za == b.za and all(np.array_equal(x, y) for x, y in zip(a.loops, b.loops, strict=True))
               for a, b in zip(ivs, exact, strict=True))


def test_keyframe_bands_follow_the_mesh():
    """Many heights: few intervals, covering the layer, and the contour at any height is the
    mesh's own within a few µm (same area and length, Hausdorff distance)."""
    v, f = _jittered_band()
    exact = layer_intervals(v, f)
    pts, ivs = layer_contours(v, f)
    assert len(exact) > 1000 and len(ivs) <= int(np.ceil(5.0 / C.KEY_MM))
    assert ivs[0].za == 0.0 and ivs[-1].zb == 5.0
    assert all(a.zb == b.za for a, b in zip(ivs[:-1], ivs[1:], strict=True))
    for z in np.random.default_rng(1).uniform(0.0, 5.0, 40):
        (want,) = _contour_at(v, exact, z)
        (got,) = _contour_at(pts, ivs, z)
        assert got.is_valid and got.area > 0  # counter-clockwise, like the exact loop
        assert abs(got.area - want.area) < 1e-3 * want.area
        assert abs(got.length - want.length) < 1e-3 * want.length
        assert want.exterior.hausdorff_distance(got.exterior) < 0.02


def _pants(levels=(0.0, 6.0), n=61):
    """Marching cubes of a field interpolated in z between two discs (bottom) and one disc
    (top) on two levels, as the projection meshes a layer: the contour merges inside."""
    from skimage.measure import marching_cubes

    x = np.linspace(-30, 30, n)
    X, Y = np.meshgrid(x, x)
    two = np.minimum(np.hypot(X - 11, Y), np.hypot(X + 11, Y)) - 9.0
    one = np.hypot(X, Y) - 22.0
    far = np.full_like(X, 1e3)
    vol = np.stack([far, two, one, far])  # levels: below, z0, z1, above
    verts, faces, _, _ = marching_cubes(vol, level=0.0, allow_degenerate=False)
    h = x[1] - x[0]
    zl = np.array([levels[0] - 1.0, levels[0], levels[1], levels[1] + 1.0])
    z = np.interp(verts[:, 0], np.arange(4), zl)
    xyz = np.column_stack([x[0] + h * verts[:, 2], x[0] + h * verts[:, 1], z])
    faces = np.asarray(faces, np.int64)
    a, b, c = xyz[faces[:, 0]], xyz[faces[:, 1]], xyz[faces[:, 2]]
    if np.einsum("ij,ij->i", a, np.cross(b, c)).sum() < 0:
        faces = faces[:, ::-1]
    zf = xyz[faces, 2]
    inside = (zf.min(axis=1) >= levels[0] - 1e-9) & (zf.max(axis=1) <= levels[1] + 1e-9)
    return xyz, faces[inside]


def test_a_merge_inside_the_layer_keeps_its_exact_intervals():
    """Where the contour changes topology (a saddle) the bands would be wrong: the gaps with
    a critical vertex keep the exact intervals, so the loop count is right at every height."""
    v, f = _pants()
    exact = layer_intervals(v, f)
    pts, ivs = layer_contours(v, f, key_mm=0.5)
    assert len(C.critical_heights(v, f)) >= 1
    assert len(ivs) < len(exact)
    counts = set()
    for z in np.linspace(0.01, 5.99, 300):
        want = _contour_at(v, exact, z)
        got = _contour_at(pts, ivs, z)
        assert len(got) == len(want)
        counts.add(len(want))
        assert abs(sum(p.area for p in got) - sum(p.area for p in want)) < 1e-2 * sum(
            p.area for p in want)
    assert counts == {1, 2}


@pytest.mark.parametrize("key_mm", [0.25, 1.0])
def test_regular_vertices_are_not_critical(key_mm):
    """A band whose every inner vertex is regular has no critical height: all bands, on
    keyframes key_mm apart or halved where a band strays from the mesh (never the mesh's
    own heights)."""
    v, f = _jittered_band(seed=2)
    assert len(C.critical_heights(v, f)) == 0
    _, ivs = layer_contours(v, f, key_mm=key_mm)
    ends = np.array([iv.za for iv in ivs] + [ivs[-1].zb]) / (5.0 / np.ceil(5.0 / key_mm))
    step = 2**C.KEY_ROUNDS
    assert np.allclose(ends * step, np.round(ends * step))
    assert len(ivs) <= step * np.ceil(5.0 / key_mm)


def test_a_band_that_strays_is_halved():
    """With a tolerance of 0 no band passes its mid-height check: every gap is halved
    KEY_ROUNDS times and then keeps the exact intervals, so the contour is exact."""
    v, f = _jittered_band(seed=3)
    tol = C.KEY_TOL_MM
    try:
        C.KEY_TOL_MM = -1.0
        pts, ivs = layer_contours(v, f)
    finally:
        C.KEY_TOL_MM = tol
    exact = layer_intervals(v, f)
    for z in np.random.default_rng(4).uniform(0.0, 5.0, 20):
        (want,) = _contour_at(v, exact, z)
        (got,) = _contour_at(pts, ivs, z)
        assert want.exterior.hausdorff_distance(got.exterior) < 1e-9
