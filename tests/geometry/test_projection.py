"""geometry.projection: the derived shape is nested with the slope margin and sloped by
construction — checked here on the derived mesh, not on the fields' promise."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import shapely
import trimesh

from springcam import tol
from springcam.geometry import projection as P
from springcam.geometry.model import Segmentation
from springcam.geometry.segmentation import branches, segment
from springcam.geometry.shape_opt import face_fnz
from springcam.geometry.shapes import layered_revolution

A = 0.21
C = A / math.sqrt(1 - A * A)


def _loops_by_plane(layered):
    out: dict[int, list] = {}
    for s in layered.slices:
        xy = layered.vertices[s.loop, :2]
        area = 0.5 * np.sum(xy[:, 0] * np.roll(xy[:, 1], -1) - np.roll(xy[:, 0], -1) * xy[:, 1])
        out.setdefault(s.plane, []).append((shapely.Polygon(xy), area < 0))
    return out


def check_invariants(shape, a=A):
    """Every invariant the springs rely on, measured on the derived mesh."""
    lay = shape.layered
    mesh = trimesh.Trimesh(lay.vertices, lay.faces, process=False)
    assert mesh.is_watertight and mesh.volume > 0
    # every face between two consecutive planes of its layer's slab
    z = lay.vertices[lay.faces, 2]
    slab = lay.layer_slab[lay.face_layer]
    lo = np.concatenate([[-np.inf], lay.heights])[slab]
    hi = np.concatenate([lay.heights, [np.inf]])[slab]
    assert np.all(z.min(axis=1) >= lo - 1e-9) and np.all(z.max(axis=1) <= hi + 1e-9)
    # slope: f·n_z ≥ a_min on every face (flat lids / floors of apexes are end caps)
    fnz = face_fnz(lay.vertices, lay.faces, shape.face_f)
    ok = np.ones(len(fnz), bool)
    ok[shape.segmentation.end_caps] = False
    assert np.isfinite(fnz[ok]).all()
    assert fnz[ok].min() >= a - 1e-6
    caps = shape.segmentation.end_caps
    if len(caps):  # end caps (flat lids and floors, or domed by less than half a level) face
        # along the axis
        assert np.all(np.abs(fnz[caps]) >= a)
    # nesting with the slope margin c·Δz, layer by layer (holes count with orientation)
    _, worst, _ = P.nesting_excess(lay, shape.segmentation.f, a / math.sqrt(1 - a * a))
    assert worst <= tol.NESTING_MM
    # loops of one plane do not overlap
    for loops in _loops_by_plane(lay).values():
        outer = [p for p, hole in loops if not hole]
        for i in range(len(outer)):
            for j in range(i + 1, len(outer)):
                assert outer[i].intersection(outer[j]).area < 1e-6
    assert shape.min_fnz >= a - 1e-6


def _random_profile(seed):
    rng = np.random.default_rng(seed)
    k = rng.integers(1, 4, size=3)
    amp = rng.uniform(3, 12, size=3)
    ph = rng.uniform(0, 2 * np.pi, size=3)
    return lambda z: 32 + sum(a * np.sin(kk * np.pi * z / 120 + p)
                              for a, kk, p in zip(amp, k, ph, strict=True))


@pytest.mark.parametrize("seed", [0, 1])
def test_random_revolutions_are_nested_and_sloped(seed):
    lay = layered_revolution(_random_profile(seed), height=120, slices=12, sections=48)
    seg = segment(lay, cones=3)
    shape = P.project_shape(lay, seg, a_min=A)
    check_invariants(shape)
    assert shape.optimizer == "projection"
    assert shape.surface_mean_mm < 6  # it still looks like the input


def test_the_checker_rejects_a_shape_that_is_not_nested():
    """nesting_excess can fail: an hourglass taken as one contracting cone is not nested."""
    lay = layered_revolution(lambda z: 20 + 30 * np.abs(2 * z / 120 - 1), height=120, slices=12,
                             sections=48)
    f = np.ones(lay.n_layers, np.int64)
    bad, worst, _ = P.nesting_excess(lay, f, C)
    assert bad and worst > 5


def _one_cone(lay):
    """Every layer contracting, but the bottom cap expanding (it closes on its apex)."""
    f = np.ones(lay.n_layers, np.int64)
    f[lay.layer_slab == 0] = -1
    br = branches(lay.n_layers, lay.layer_pairs)
    return Segmentation(f=f, cones=1, mismatch=0.0, switches=0, branches=br, parts_lower_bound=1)


def test_a_slice_that_cannot_nest_vanishes():
    """An hourglass with a thin waist forced to contract: carving (w = 0) removes the upper
    bulb layer by layer until its slices vanish; the rest is still a valid stack."""
    lay = layered_revolution(lambda z: 6 + 40 * np.abs(2 * z / 120 - 1), height=120, slices=12,
                             sections=48)
    shape = P.project_shape(lay, _one_cone(lay), a_min=A, blend=0.0)
    check_invariants(shape)
    planes = {s.plane for s in shape.layered.slices}
    assert len(planes) < len(lay.heights)  # the top planes have no slice any more
    assert max(planes) < len(lay.heights) - 1
    assert shape.vertices[:, 2].max() < 100


def test_fill_keeps_what_carving_loses():
    """The same hourglass with w = 1 (fill): nothing vanishes, the waist is filled out."""
    lay = layered_revolution(lambda z: 6 + 40 * np.abs(2 * z / 120 - 1), height=120, slices=12,
                             sections=48)
    shape = P.project_shape(lay, _one_cone(lay), a_min=A, blend=1.0)
    check_invariants(shape)
    assert {s.plane for s in shape.layered.slices} == set(range(len(lay.heights)))
    assert shape.vertices[:, 2].max() > 119


def test_fields_are_feasible_and_one_lipschitz():
    lay = layered_revolution(_random_profile(3), height=120, slices=12, sections=48)
    proj = P.project_fields(lay, segment(lay, cones=2), a_min=A)
    assert P.constraint_violation(list(proj.fields), proj.edges) <= 1e-4
    for f in proj.fields:  # neighbouring grid nodes differ by at most one spacing
        assert np.abs(np.diff(f, axis=0)).max() <= proj.grid.h * (1 + 1e-4)
        assert np.abs(np.diff(f, axis=1)).max() <= proj.grid.h * (1 + 1e-4)


def _layered(mesh, slices, faces=4000):
    from springcam.geometry.layering import layer_mesh

    v = np.asarray(mesh.vertices, float)
    v = v - [0, 0, v[:, 2].min()]
    return layer_mesh(v, np.asarray(mesh.faces), slices=slices, face_budget=faces)


@pytest.mark.slow
def test_box_with_a_vertical_hole():
    """A tube along the axis: hole loops on every plane, nested as holes (they grow where
    the tube contracts)."""
    from springcam.geometry.shapes import _manifold, _trimesh

    box = trimesh.creation.box(extents=(80, 60, 100))
    box.apply_translation((0, 0, 50))
    hole = trimesh.creation.cylinder(radius=15, height=140, sections=48)
    hole.apply_translation((0, 0, 50))
    tube = _trimesh(_manifold(box) - _manifold(hole))
    lay = _layered(tube, 10)
    # the hole's wall is a layer of its own (made of hole loops only)
    shape = P.project_shape(lay, segment(lay, cones=2), a_min=A, grid_mm=0.75)
    check_invariants(shape)
    # the hole's wall is vertical, so its f is a toss-up; where it expands upward the hole
    # narrows by c·Δz per layer (where it contracts, downward) and closes; loops remain between
    holes = {p for p, loops in _loops_by_plane(shape.layered).items() if any(h for _, h in loops)}
    assert len(holes) >= 3


@pytest.mark.slow
def test_branch_splits_and_merges():
    from springcam.geometry.shapes import branch

    lay = _layered(branch(), 16)
    shape = P.project_shape(lay, segment(lay, cones=4), a_min=A, grid_mm=0.75)
    check_invariants(shape)
    pairs = shape.layered.layer_pairs
    assert np.bincount(pairs[:, 0]).max() >= 2  # the derived graph still forks


@pytest.mark.slow
def test_two_loops_on_one_plane_do_not_grow_into_each_other():
    """Two upright columns 6 mm apart on a base, filled (w = 1) as contracting cones: their
    lower slices would grow by c·Δz per layer into each other; the Voronoi barrier keeps them
    apart (without it the fields overlap)."""
    from springcam.geometry.shapes import _manifold, _trimesh

    base = trimesh.creation.box(extents=(90, 40, 10))
    base.apply_translation((0, 0, 5))
    parts = _manifold(base)
    for x in (-18.0, 18.0):
        col = trimesh.creation.cylinder(radius=15, height=80, sections=48)
        col.apply_translation((x, 0, 48))
        parts = parts + _manifold(col)
    lay = _layered(_trimesh(parts), 14)
    seg = _one_cone(lay)
    loose = P.project_fields(lay, seg, a_min=A + P.SLOPE_PAD, grid_mm=0.75, blend=1.0,
                             barrier=False)
    held = P.project_fields(lay, seg, a_min=A + P.SLOPE_PAD, grid_mm=0.75, blend=1.0)

    def overlap(proj):
        worst = 0
        for plane in range(len(lay.heights)):
            ids = [i for i, n in enumerate(proj.nodes) if n.plane == plane and not n.hole]
            if len(ids) > 1:
                inside = np.sum([proj.fields[i] < 0 for i in ids], axis=0)
                worst = max(worst, int(np.sum(inside > 1)))
        return worst

    assert overlap(loose) > 0
    assert overlap(held) == 0
    shape = P.project_shape(lay, seg, a_min=A, grid_mm=0.75, blend=1.0)
    check_invariants(shape)
    by_plane = _loops_by_plane(shape.layered)
    assert max(len(v) for v in by_plane.values()) == 2
    # and they stay the separation gap apart (SEPARATION_CELLS cells of the 1.5 mm mesh),
    # so marching cubes cannot join them (up to how it places the contour on cell edges)
    gap = P.SEPARATION_CELLS * 2 * 0.75
    for loops in by_plane.values():
        if len(loops) == 2:
            assert loops[0][0].distance(loops[1][0]) >= 0.8 * gap


def _clamp(gap: float, top: float = 30.0):
    """A C-clamp: a post with a flat top at ``top`` just under the upper jaw's flat underside
    (``gap`` mm higher): a contracting and an expanding cone meeting in one slab."""
    from springcam.geometry.shapes import _manifold, _trimesh

    parts = None
    for ext, c in [((80, 40, 10), (0, 0, 5)), ((10, 40, 70), (-35, 0, 35)),
                   ((80, 40, 70 - top - gap), (0, 0, (70 + top + gap) / 2))]:
        b = trimesh.creation.box(extents=ext)
        b.apply_translation(c)
        parts = _manifold(b) if parts is None else parts + _manifold(b)
    post = trimesh.creation.cylinder(radius=12, height=top - 5, sections=48)
    post.apply_translation((10, 0, (top + 5) / 2))
    return _trimesh(parts + _manifold(post))


def _mixed(lay, seg, **kw):
    proj = P.project_fields(lay, seg, a_min=A + P.SLOPE_PAD, **kw)
    xyz, faces, levels, origin = P.derived_mesh(proj, lay.heights, stride=3)
    out = P.relayer(xyz, faces, lay.heights)
    return P._new_segmentation(out, seg, proj, origin, levels)[1]


@pytest.mark.parametrize("gap", [0.5, 1.5])
def test_opposite_cones_in_one_slab_stay_apart(gap):
    """The post's flat top (contracting) and the jaw's underside (expanding) lie in one
    slab: filled, they would meet in it (one derived layer of both directions). Kept apart
    at every grid level and the next, the derived mesh is a valid stack of cones."""
    lay = _layered(_clamp(gap), 14)
    seg = segment(lay, cones=4)
    z_top, z_jaw = 30.0, 30.0 + gap
    slab = np.searchsorted(lay.heights, [z_top, z_jaw])
    assert slab[0] == slab[1]  # the two ends lie in one slab
    assert _mixed(lay, seg, barrier=False) > 0  # without the separation they join
    assert _mixed(lay, seg) == 0
    shape = P.project_shape(lay, seg, a_min=A)
    check_invariants(shape)
    # the post and the spine with the jaw are still two parts in that slab, and the post
    # still reaches up into it
    k = int(slab[0])
    lay2 = shape.layered
    assert np.count_nonzero(lay2.layer_slab == k) == 2
    post = [ly for ly in np.flatnonzero(lay2.layer_slab == k)
            if lay2.vertices[lay2.faces[lay2.face_layer == ly], 0].min() > -20]
    assert len(post) == 1
    assert lay2.vertices[lay2.faces[lay2.face_layer == post[0]], 2].max() > z_top - 2


def test_a_blind_hole_closes_inside_the_shape():
    """A cup (a box with a blind hole from the top): the hole's floor is a cap whose other
    side is hole loops only, so its apex is a hole too; taken for material, the cap's
    region was everything outside the hole and the derived mesh ran to the grid's edge."""
    from springcam.geometry.shapes import _manifold, _trimesh

    box = trimesh.creation.box(extents=(60, 60, 60))
    box.apply_translation((0, 0, 30))
    hole = trimesh.creation.cylinder(radius=14, height=40, sections=48)
    hole.apply_translation((0, 0, 45))  # from z = 25 up through the top
    lay = _layered(_trimesh(_manifold(box) - _manifold(hole)), 10)
    nodes, sides, _ = P._build_graph(lay, segment(lay, cones=2), 0.5)
    floor = [ly for ly in sides if ly.apex_lo and all(nodes[n].hole for n in ly.upper)]
    assert floor and all(nodes[ly.lower[0]].hole for ly in floor)
    # the derived mesh stays around the input
    proj = P.project_fields(lay, segment(lay, cones=2), a_min=A + P.SLOPE_PAD)
    xyz, _, _, _ = P.derived_mesh(proj, lay.heights, stride=3)
    lo, hi = lay.vertices.min(axis=0), lay.vertices.max(axis=0)
    reach = C * 60 + 5  # what the fill may add around the input
    assert np.all(xyz[:, :2] >= lo[:2] - reach)
    assert np.all(xyz[:, :2] <= hi[:2] + reach)
    # and the whole shape verifies as segmented, in one piece, its hole open on every plane
    # the hole spans. (Before, faces of the outer wall under the floor were credited to the
    # hole's layer, where it has no field: end caps that no slope check saw)
    shape = P.project_shape(lay, segment(lay, cones=2), a_min=A, measure=False)
    assert shape.fallbacks == ()
    check_invariants(shape)
    holes = {p for p, loops in _loops_by_plane(shape.layered).items() if any(h for _, h in loops)}
    assert holes == set(np.flatnonzero(lay.heights > 25.5 + 1))


def test_a_thin_bowl_keeps_its_shell():
    """A hemispherical shell 4 mm thick, open at the top: its flat rim caps the top layer with
    a ring. As one ring node it held the outer loop under it inside the ring inset c·Δz, the
    loop under that inside that inset, until the outer loops were gone (a bowl's bottom
    carved away: p95 48 % of H). The rim is a filled outer node and a hole node, each
    bounding its own kind, and the shell is kept on every plane."""
    from springcam.geometry.shapes import _manifold, _trimesh

    outer = _manifold(trimesh.creation.icosphere(3, radius=40))
    inner = _manifold(trimesh.creation.icosphere(3, radius=36))
    top = trimesh.creation.box(extents=(100, 100, 50))
    top.apply_translation((0, 0, 25))
    lay = _layered(_trimesh(outer - inner - _manifold(top)), 8)
    seg = segment(lay, cones=4)
    nodes, sides, _ = P._build_graph(lay, seg, 0.5)
    rim = [ly for ly in sides if ly.apex_hi]
    assert len(rim) == 1 and len(rim[0].upper) == 2
    assert sorted(nodes[n].hole for n in rim[0].upper) == [False, True]
    assert all(not nodes[n].polygon.interiors for n in rim[0].upper)
    shape = P.project_shape(lay, seg, a_min=A, measure=False)
    assert shape.fallbacks == ()
    check_invariants(shape)
    # every plane keeps an outer loop about as large as the input's (the fill only grows it)
    before, after = _loops_by_plane(lay), _loops_by_plane(shape.layered)
    for plane, loops in before.items():
        want = max(p.area for p, hole in loops if not hole)
        got = max((p.area for p, hole in after.get(plane, []) if not hole), default=0.0)
        assert got >= 0.8 * want, plane


def test_a_cup_with_8_mm_walls_projects_to_a_shape_that_verifies():
    """An open cup (r 30 × 80 mm, 8 mm walls, 6 mm floor), upright: its outer wall and its
    cavity's wall (hole loops) are layers of one slab, and the segmentation gives some of
    them opposite f. Where the cavity's floor meets its wall, faces credited to the outer
    wall made a derived layer "of both directions" although they all faced one way; a
    derived layer's f comes from its faces, so the cup verifies as segmented, with no
    layer turned and the cavity open."""
    from springcam.geometry.shapes import _manifold, _trimesh

    cup = trimesh.creation.cylinder(radius=30, height=80, sections=64)
    cup.apply_translation((0, 0, 40))
    cavity = trimesh.creation.cylinder(radius=22, height=80, sections=64)
    cavity.apply_translation((0, 0, 46))
    lay = _layered(_trimesh(_manifold(cup) - _manifold(cavity)), 20)
    seg = segment(lay, cones=4)
    shape = P.project_shape(lay, seg, a_min=A, measure=False)
    check_invariants(shape)
    assert not any("turned to the direction of the hole walls" in f for f in shape.fallbacks)
    # the cavity stays open: hole loops on most of the planes it spans
    holes = {p for p, loops in _loops_by_plane(shape.layered).items() if any(h for _, h in loops)}
    assert len(holes) >= 10


def test_slope_touch_up_lifts_the_faces_below_and_moves_little():
    """A cone with one vertex pushed out: the faces around it tilt below the bound; the
    touch-up brings every face to it by moves in x and y of at most TOUCH_MM (z stays)."""
    lay = layered_revolution(lambda z: 40 - 0.5 * z, height=40, slices=8, sections=48)
    f = np.ones(len(lay.faces))
    fnz = face_fnz(lay.vertices, lay.faces, f)
    free = np.isfinite(fnz) & (np.abs(fnz) < 0.9)  # the cone's side, not its end fans
    a = float(np.min(fnz[free])) - 1e-3  # the side is at a + 0.001
    v = lay.vertices.copy()
    mid = np.flatnonzero(np.isclose(v[:, 2], lay.heights[3]))[0]
    v[mid, :2] *= 1 + 0.05 / np.hypot(*v[mid, :2])  # 0.05 mm out
    fnz = face_fnz(v, lay.faces, f)
    assert 2 <= np.sum(fnz[free] < a) <= 6
    moved, left = P.touch_up_slope(v, lay.faces, f, free, a)
    assert left == 0
    after = face_fnz(moved, lay.faces, f)
    assert np.all(after[free] >= a)
    assert np.array_equal(moved[:, 2], v[:, 2])
    assert np.hypot(*(moved - v)[:, :2].T).max() <= P.TOUCH_MM + 1e-12


@pytest.mark.parametrize("fnz", [0.22, 0.24])
def test_a_cone_that_already_satisfies_the_bound_stays_where_it_is(fnz):
    """Near identity: a cone whose walls are already sloped f·n_z = 0.22 / 0.24 ≥ a_min =
    0.21 needs no move, so the result is the input up to the representation (fields on a
    0.5 mm grid, marching cubes ≈1.5 mm apart, a touch-up ≤ TOUCH_MM). A slope pad that
    always projects for a steeper bound than asked moved it by 0.6 / 1.1 mm on average
    (each layer inset by pad·Δz more, accumulated up the cone)."""
    from springcam.geometry.fidelity import fidelity, surface_to_surface

    k = fnz / math.sqrt(1 - fnz**2)
    lay = layered_revolution(lambda z: 40 - k * z, height=120, slices=12, sections=96)
    shape = P.project_shape(lay, _one_cone(lay), a_min=A)
    check_invariants(shape)
    fid = fidelity(lay.vertices, lay.faces, shape.vertices, shape.layered.faces)
    assert fid.mean_mm < 0.1 and fid.p95_mm < 0.25
    v = shape.vertices  # the walls between the first and the last plane lie on the input
    wall = (v[:, 2] > lay.heights[0] + 1e-6) & (v[:, 2] < lay.heights[-1] - 1e-6)
    d = surface_to_surface(v[wall], lay.vertices, lay.faces)
    assert np.mean(d) < 0.1 and np.percentile(d, 95) < 0.2


def test_the_smallest_slope_pad_that_verifies_is_used(caplog):
    """Pads are tried in turn; a cone that verifies unpadded is projected for a_min itself:
    its walls keep their slope (a pad of 0.05 would have made them f·n_z ≥ 0.26)."""
    import logging

    k = 0.24 / math.sqrt(1 - 0.24**2)
    lay = layered_revolution(lambda z: 40 - k * z, height=120, slices=12, sections=96)
    with caplog.at_level(logging.INFO, logger="springcam.geometry.projection"):
        shape = P.project_shape(lay, _one_cone(lay), a_min=A)
    assert "did not verify" not in caplog.text
    fnz = face_fnz(shape.vertices, shape.layered.faces, shape.face_f)
    ok = np.isfinite(fnz)
    ok[shape.segmentation.end_caps] = False
    assert np.median(fnz[ok]) < 0.25
    with pytest.raises(P.SolverError):
        P.project_shape(lay, _one_cone(lay), a_min=A, slope_pad=[])


def _random_region(seed):
    rng = np.random.default_rng(seed)
    t = np.sort(rng.uniform(0, 2 * np.pi, 40))
    r = 20 + rng.uniform(-6, 6, 40)
    outer = shapely.Polygon(np.column_stack([r * np.cos(t), r * np.sin(t)]) + rng.uniform(-3, 3, 2))
    outer = shapely.make_valid(outer)
    hole = shapely.Point(rng.uniform(-2, 2, 2)).buffer(5, quad_segs=7)
    other = shapely.Point(40.3, -7.1).buffer(6.2)  # a second piece (a MultiPolygon)
    return shapely.union_all([outer.difference(hole), other])


def _on_the_grid():
    """Walls exactly through grid nodes (x0 = -60, h = 0.5), as a CAD part's straight walls
    run through the columns of a grid that starts at its own bounds: boundary nodes."""
    box = shapely.box(-20.0, -10.0, 30.0, 25.0).difference(shapely.box(-5.0, 0.0, 5.0, 10.0))
    return box.union(shapely.Polygon([(40, -10), (60, -10), (40, 10)]))


@pytest.mark.parametrize("seed", [0, 1, 2, -1])
def test_windowed_fields_match_the_full_plane_reference(seed):
    """The scanline raster equals shapely's point-in-polygon test on the window (nodes on
    the boundary too), and the windowed inside transform gives the same field as transforms
    over the whole grid."""
    from scipy.ndimage import distance_transform_edt

    geom = _random_region(seed) if seed >= 0 else _on_the_grid()
    grid = P.Grid(-60.13, -45.71, 0.5, 260, 190) if seed >= 0 else P.Grid(-60.0, -45.0, 0.5,
                                                                          260, 190)
    wi, wj = grid.window(geom.bounds, 2 * grid.h)
    X, Y = grid.points()
    ref = shapely.contains_xy(geom, X[wi, wj], Y[wi, wj])
    assert np.array_equal(P.rasterize(geom, grid, wi, wj), ref)
    inside = np.zeros((grid.ny, grid.nx), bool)
    inside[wi, wj] = ref
    full = distance_transform_edt(~inside, sampling=grid.h) - 0.25
    full[inside] = -(distance_transform_edt(inside, sampling=grid.h) - 0.25)[inside]
    np.testing.assert_allclose(P.signed_distance(geom, grid), full, atol=1e-5)


def test_sampled_fields_are_the_full_fields_at_the_kept_nodes():
    """project_fields(sample=k) smooths at the full resolution and keeps every k-th node:
    the same numbers as the full fields sampled there, on a grid k times coarser."""
    lay = layered_revolution(_random_profile(4), height=120, slices=12, sections=48)
    seg = segment(lay, cones=2)
    full = P.project_fields(lay, seg, a_min=A, gap=4.5)
    kept = P.project_fields(lay, seg, a_min=A, gap=4.5, sample=3)
    assert kept.grid.h == pytest.approx(3 * full.grid.h)
    assert (kept.grid.x0, kept.grid.y0) == (full.grid.x0, full.grid.y0)
    for a, b in zip(full.fields, kept.fields, strict=True):
        np.testing.assert_allclose(a[::3, ::3], b, atol=1e-5)
    assert P.constraint_violation(list(kept.fields), kept.edges) <= 1e-4


def test_a_mesh_that_must_be_coarse_starts_coarse():
    """The first stride comes from the input's area (lids ∝ 1/h², walls ∝ 1/h): a wide flat
    slab needs a coarser mesh than a tall thin column, and the estimate keeps the first
    derived mesh within the face budget (no projection only to count faces)."""
    column = layered_revolution(10.0, height=120, slices=12, sections=48)
    slab = layered_revolution(lambda z: 200 - 0.5 * z, height=24, slices=6, sections=96)
    assert P._first_stride(column, 0.5, 3) == 3
    s = P._first_stride(slab, 0.5, 3)
    assert s > 3
    est = P.FACES_PER_CELL * (2 * np.pi * 200**2 / (s * 0.5) ** 2)
    assert est <= 1.2 * P.MAX_FACES


def test_a_derived_mesh_that_came_apart_keeps_its_largest_body():
    """The carve can cut a thin part's neck (the cow's leg tip): the piece left in the air is
    dropped, faces and their origins renumbered together, and the note says how much."""
    big = trimesh.creation.icosphere(subdivisions=3, radius=40.0)
    small = trimesh.creation.icosphere(subdivisions=1, radius=5.0)
    small.apply_translation((100.0, 0.0, 0.0))
    xyz = np.vstack([small.vertices, big.vertices])  # the small one first: indices shift
    faces = np.vstack([small.faces, big.faces + len(small.vertices)])
    origin = np.r_[np.full(len(small.faces), 7), np.arange(len(big.faces)) % 5]
    v, f, o, note, lost = P.one_body(xyz, faces, origin)
    kept = trimesh.Trimesh(v, f, process=False)
    assert len(f) == len(big.faces) and len(v) == len(big.vertices)
    assert kept.is_watertight and math.isclose(kept.volume, big.volume, rel_tol=1e-9)
    assert np.array_equal(o, np.arange(len(big.faces)) % 5)
    assert f"{len(small.faces)} faces" in note and "around (100, " in note
    assert lost == pytest.approx(small.area / (small.area + big.area))
    same = P.one_body(big.vertices, big.faces, np.zeros(len(big.faces), int))
    assert same[3] == "" and same[4] == 0.0 and len(same[1]) == len(big.faces)


@pytest.mark.slow
def test_a_knotted_tube_that_blending_takes_apart_is_filled_whole():
    """A trefoil-knot tube: blended (w = 0.6), carve takes away what holds its leaning
    passages and most of it comes apart (59 % of the area left out along its searched axis).
    Fill only adds material, so the shape projected again with blend 1 is one body; it is
    taken, and said so."""
    t = np.linspace(0, 2 * np.pi, 240, endpoint=False)
    path = np.column_stack([np.sin(t) + 2 * np.sin(2 * t), np.cos(t) - 2 * np.cos(2 * t),
                            -np.sin(3 * t)]) * 25
    ring = np.linspace(0, 2 * np.pi, 16, endpoint=False)
    tang = np.roll(path, -1, axis=0) - np.roll(path, 1, axis=0)
    tang /= np.linalg.norm(tang, axis=1)[:, None]
    nrm = np.cross(tang, [0.3, 0.2, 1.0])
    nrm /= np.linalg.norm(nrm, axis=1)[:, None]
    bin_ = np.cross(tang, nrm)
    verts = (path[:, None] + 8 * (np.cos(ring)[None, :, None] * nrm[:, None]
                                  + np.sin(ring)[None, :, None] * bin_[:, None])).reshape(-1, 3)
    faces = []
    for i in range(len(t)):
        for j in range(len(ring)):
            a, b = i * 16 + j, i * 16 + (j + 1) % 16
            c, d = ((i + 1) % len(t)) * 16 + j, ((i + 1) % len(t)) * 16 + (j + 1) % 16
            faces += [(a, c, b), (b, c, d)]
    knot = trimesh.Trimesh(verts, faces)
    knot.fix_normals()
    assert knot.is_watertight and knot.volume > 0
    lay = _layered(knot, 24, faces=6000)
    seg = segment(lay, cones=4)
    blended = P._project_turned(lay, seg, blend=P.BLEND, a_min=A, grid_mm=1.0, stride=None,
                                slope_pad=P.SLOPE_PADS, stages=None, input_mesh=None,
                                refuse=None, measure=False)
    assert blended.lost_area > P.REFILL_LOST
    shape = P.project_shape(lay, seg, a_min=A, grid_mm=1.0, measure=False)
    assert shape.lost_area < blended.lost_area
    assert any("filled only" in f for f in shape.fallbacks)
    check_invariants(shape)


def test_the_cow_plans_as_one_body_with_its_tail(meshes_dir):
    """cow K = 4 came apart in the projection (its tail, 352 faces: the layer where it joins
    the body contracted, see segmentation.forced_orientation), and its springs made a plan
    whose holders could not join it. The shape is one body and nothing is left out."""
    from springcam.pipeline import plan_geometry

    geo = plan_geometry(meshes_dir / "cow.obj", cones=4)
    mesh = trimesh.Trimesh(geo.shape.vertices, geo.shape.layered.faces, process=False)
    assert len(mesh.split(only_watertight=False)) == 1
    assert mesh.is_watertight
    assert not [f for f in geo.shape.fallbacks if "came apart" in f]


def test_the_touch_up_gives_up_when_its_pace_would_not_finish_within_its_sweeps():
    """``_too_slow``: from RATE_SWEEPS sweeps on, the count's geometric rate over the last
    half of the sweeps, kept up, must bring the last face up within the sweeps left."""
    slow = [int(1000 * 0.997 ** k) for k in range(P.RATE_SWEEPS + 1)]  # 2 000 sweeps to go
    fast = [int(1000 * 0.93 ** k) for k in range(P.RATE_SWEEPS + 1)]  # ~100 sweeps in all
    assert P._too_slow(slow, 400)
    assert not P._too_slow(fast, 400)
    assert not P._too_slow(slow[:-1], 400)  # judged every 20 sweeps only
    assert not P._too_slow(slow, 100_000)
    assert not P._too_slow([500] * (P.RATE_SWEEPS + 1), 400)  # a stall: STALL_SWEEPS' call
    tail = [min(c, P.TAIL_FACES) for c in slow]  # a few faces left: they are let finish
    assert not P._too_slow(tail, 400)


def test_the_next_pad_is_projected_beside_and_gives_the_same_shape(monkeypatch, caplog):
    """While a pad's mesh is checked, the next pad is projected by a worker (on the core the
    check leaves idle); when the first fails, the worker's shape is the one projecting that
    pad here would give."""
    import logging
    import os

    from springcam import forked

    k = 0.24 / math.sqrt(1 - 0.24**2)
    lay = layered_revolution(lambda z: 40 - k * z, height=120, slices=12, sections=96)
    real = P.check_projection

    def unpadded_fails(shape, c, constraint_mm, mixed):  # as fandisk's pad 0 does
        got = real(shape, c, constraint_mm, mixed)
        return dataclasses.replace(got, slope_faces=1) if shape.slope_pad == 0 else got

    monkeypatch.setattr(P, "check_projection", unpadded_fails)
    monkeypatch.setenv(forked.JOBS_ENV, "1")
    here = P.project_shape(lay, _one_cone(lay), a_min=A, slope_pad=(0.0, 0.01, 0.02))
    monkeypatch.delenv(forked.JOBS_ENV)
    monkeypatch.setattr(forked, "cores", lambda: 2)
    with caplog.at_level(logging.INFO, logger="springcam.geometry.projection"):
        beside = P.project_shape(lay, _one_cone(lay), a_min=A, slope_pad=(0.0, 0.01, 0.02))
    assert here.slope_pad == beside.slope_pad == 0.01
    assert np.array_equal(here.vertices, beside.vertices)
    assert np.array_equal(here.layered.faces, beside.layered.faces)
    assert np.array_equal(here.face_f, beside.face_f)
    projected = [r for r in caplog.records if r.getMessage().startswith("projection: ")]
    assert len(projected) == 2  # pad 0 here, pad 0.01 by the worker; 0.02 never started
    assert projected[0].process == os.getpid() != projected[1].process
