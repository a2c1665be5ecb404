"""Springs on shapes that are stacks of cones by construction (known answers)."""

from __future__ import annotations

import math
import os
import sys
from dataclasses import replace

import numpy as np
import pytest
import shapely

from springcam.errors import GeometryError
from springcam.geometry.contours import layer_intervals
from springcam.geometry.model import LayeredMesh, Slice
from springcam.geometry.shapes import layered_revolution
from springcam.geometry.springs import (
    RELAX_MARGIN,
    as_cone_shape,
    make_springs,
    points_at_fraction,
    verify_springs,
)
from springcam.params import spring_params

H = 120.0


def cone_r(z):
    return 60.0 - 50.0 * z / H


def hourglass_r(z):
    return 20.0 + 30.0 * np.abs(2 * z / H - 1)


def spindle_r(z):  # sphere-like: expanding below the equator, contracting above, no vertical band
    return 60.0 * np.maximum(1 - np.abs(2 * z / H - 1), 1e-3) ** 0.6


def slope(layered):
    """min over non-cap faces of |n_z| (what a_min can be at most)."""
    return as_cone_shape(layered).min_fnz


@pytest.fixture(scope="module")
def cone():
    return as_cone_shape(layered_revolution(cone_r, height=H, slices=30))


def _turn_crossings(points, center=(0.0, 0.0), angle=0.0):
    """Heights where the 3D polyline crosses the half-plane at ``angle`` about ``center``."""
    p = np.asarray(points)
    ang = np.unwrap(np.arctan2(p[:, 1] - center[1], p[:, 0] - center[0]) - angle)
    k = np.floor(ang / (2 * np.pi))
    idx = np.flatnonzero(np.diff(k) != 0)
    a0, a1 = ang[idx], ang[idx + 1]
    target = np.maximum(k[idx], k[idx + 1]) * 2 * np.pi
    w = (target - a0) / (a1 - a0)
    return p[idx, 2] + w * (p[idx + 1, 2] - p[idx, 2])


def test_cone_one_sub_spring_with_height_over_h_turns(cone):
    params = spring_params(a_min=0.999 * cone.min_fnz)
    out = make_springs(cone, params, relax=False)
    assert len(out.springs) == 1 and len(out.sub_springs) == 1
    sub = out.sub_springs[0]
    assert sub.f == 1
    z0, z1 = sub.z_range
    heights = cone.layered.heights
    assert z0 == pytest.approx(heights[0])  # the down-facing bottom cap is a floor
    assert z1 > heights[-1]  # wound up into the top cap
    assert sub.turns == pytest.approx((z1 - z0) / params.h, rel=1e-9)
    assert sub.turns == pytest.approx((heights[-1] - heights[0]) / params.h, abs=0.5)
    assert np.all(np.diff(sub.points[:, 2]) >= 0)
    assert sub.length_mm > sub.turns * 2 * np.pi * 8.0
    assert sub.layers[0] == 1 and sub.layers[-1] == 30


def test_vertical_spacing_between_windings_is_h(cone):
    params = spring_params(a_min=0.999 * cone.min_fnz)
    sub = make_springs(cone, params, relax=False).sub_springs[0]
    for angle in (0.3, 2.0, 4.0):
        z = _turn_crossings(sub.points, angle=angle)
        z = z[z < cone.layered.heights[-1]]
        spacing = np.diff(z)
        assert len(spacing) >= 15
        assert np.allclose(spacing, params.h, rtol=0.01), (spacing.min(), spacing.max(), params.h)


def test_relaxation_adds_windings_in_flatter_layers(cone):
    params = spring_params(a_min=0.5 * cone.min_fnz)  # shape steeper than needed everywhere
    plain = make_springs(cone, params, relax=False).sub_springs[0]
    relaxed = make_springs(cone, params, relax=True).sub_springs[0]
    a = cone.min_fnz
    expected_h = RELAX_MARGIN * params.local_h(a)
    assert expected_h < params.h
    z = _turn_crossings(relaxed.points, angle=1.0)
    z = z[z < cone.layered.heights[-1]]
    assert np.allclose(np.diff(z), expected_h, rtol=0.01)
    assert relaxed.turns > plain.turns * 1.5
    assert verify_springs(make_springs(cone, params)).ok


@pytest.mark.parametrize("radius,slices,f", [(hourglass_r, 31, (1, -1)), (spindle_r, 31, (-1, 1))])
def test_two_cones_give_two_sub_springs_split_where_f_switches(radius, slices, f):
    shape = as_cone_shape(layered_revolution(radius, height=H, slices=slices))
    params = spring_params(a_min=min(0.4, 0.999 * shape.min_fnz))
    out = make_springs(shape, params)
    subs = out.sub_springs
    assert len(out.springs) == 1 and len(subs) == 2
    assert tuple(s.f for s in subs) == f
    # split exactly on the switching slice, sharing the end point
    assert subs[0].z_range[1] == pytest.approx(H / 2) == subs[1].z_range[0]
    np.testing.assert_allclose(subs[0].points[-1], subs[1].points[0])
    assert set(subs[0].layers).isdisjoint(subs[1].layers)
    report = verify_springs(out)
    assert report.ok and report.min_gap_mm >= params.g - 0.05


def test_projected_sub_springs_never_self_intersect():
    for radius, slices in ((cone_r, 30), (hourglass_r, 31), (spindle_r, 31)):
        shape = as_cone_shape(layered_revolution(radius, height=H, slices=slices))
        out = make_springs(shape, spring_params(a_min=min(0.4, 0.999 * shape.min_fnz)))
        for sub in out.sub_springs:
            assert shapely.LineString(sub.flat).is_simple, sub.id
            np.testing.assert_array_equal(sub.flat, sub.points[:, :2])
            assert sub.min_gap_mm >= 0.7 - 0.05


def test_clockwise_and_start_angle(cone):
    params = spring_params(a_min=0.999 * cone.min_fnz)
    ccw = make_springs(cone, params).sub_springs[0]
    cw = make_springs(cone, params, clockwise=True, start_angle_deg=90.0).sub_springs[0]
    turn = lambda s: np.unwrap(np.arctan2(s.flat[:, 1], s.flat[:, 0]))  # noqa: E731
    assert turn(ccw)[-1] - turn(ccw)[0] > 0 > turn(cw)[-1] - turn(cw)[0]
    assert np.degrees(np.arctan2(ccw.flat[0, 1], ccw.flat[0, 0])) == pytest.approx(0.0, abs=1.0)
    # (a crowded start may be shortened by one TRIM_STEP_MM: ≈ 3° on this cone)
    assert np.degrees(np.arctan2(cw.flat[0, 1], cw.flat[0, 0])) == pytest.approx(90.0, abs=4.0)
    assert cw.turns == pytest.approx(ccw.turns, abs=0.05)  # cap end depends on the seam a little
    assert verify_springs(make_springs(cone, params, clockwise=True)).ok


def test_verify_names_sub_spring_height_and_shortfall(cone):
    # windings closer than the cone's slope allows: h for a_min = 0.6 on a 0.38 slope
    params = spring_params(a_min=0.6)
    out = make_springs(cone, params, relax=False)
    report = verify_springs(out, raise_on_failure=False)
    assert not report.ok and report.checks[0].min_gap_mm < params.g
    with pytest.raises(GeometryError, match=r"sub-spring S1\.1 .* z = [\d.]+ mm, [\d.]+ mm short"):
        verify_springs(out)


@pytest.mark.parametrize("a_min", [0.3, 0.6])
def test_the_proof_made_while_winding_is_the_proof(cone, a_min):
    """make_springs keeps each sub-spring's proof; verify_springs reports it, and it is
    what checking every sub-spring again gives (also when it fails: a_min 0.6, no relax)."""
    params = spring_params(a_min=a_min)
    out = make_springs(cone, params, relax=False)
    assert out.proof is not None and len(out.proof) == len(out.sub_springs)
    again = verify_springs(replace(out, proof=None), raise_on_failure=False)
    kept = verify_springs(out, raise_on_failure=False)
    assert kept.checks == again.checks and kept.ok == (a_min < 0.5)
    for sub, check in zip(out.sub_springs, again.checks, strict=True):
        assert sub.min_gap_mm == check.min_gap_mm
    spring = out.springs[0]
    assert spring.tries == (1 if kept.ok else 8) and spring.relax_turns is not None


def test_a_band_wound_closer_than_g_is_relaxed_less_there():
    """Where the relaxed windings of a layer come closer than g (here: the relaxation is
    made to overshoot on the flat shoulder only), that layer is wound less densely and the
    spring packs at the first phase; the other layers keep their spacing."""
    import dataclasses

    def shoulder(z):  # steep sides, one flat layer at 60-64 mm
        return np.where(z < 60, 40 - 0.3 * z, np.where(z < 64, 22 - 3.0 * (z - 60), 10 - 0.1 * (z - 64)))

    shape = as_cone_shape(layered_revolution(shoulder, height=H, slices=30))
    base = spring_params(a_min=0.09)

    @dataclasses.dataclass(frozen=True)
    class Overshoot(type(base)):
        def local_h(self, a: float) -> float:
            return super().local_h(a) * (0.7 if a > 0.8 else 1.0)

    params = Overshoot(**{f.name: getattr(base, f.name) for f in dataclasses.fields(base)})
    out = make_springs(shape, params)
    assert verify_springs(out).ok
    (spring,) = out.springs
    assert 1 <= spring.widened <= 3 and spring.phase_turns == 0.0 and spring.tries >= 2
    plain = make_springs(shape, base)
    assert plain.springs[0].widened == 0 and plain.springs[0].tries == 1
    # the steep layers are wound as before: the same turns below the shoulder
    below = [s for s in out.sub_springs if s.z_range[0] < 50]
    assert below and below[0].z_range[0] == pytest.approx(plain.sub_springs[0].z_range[0])


def test_a_band_flatter_than_a_min_is_wound_wider_than_h_and_packs(monkeypatch):
    """Windings h apart on a band of layers at f·n_z = 0.19 < a_min = 0.2 come 0.54 mm
    apart, short of g: the same layers at h cannot pack, at any phase. Those layers are wound
    wider (at most MAX_WIDEN·h) and the spring packs; the spring says how wide."""
    from springcam.geometry import springs as S

    steep, flat = 0.3 / math.sqrt(1 - 0.3**2), 0.19 / math.sqrt(1 - 0.19**2)

    def r(z):
        z = np.asarray(z, float)
        return 60 - steep * np.minimum(z, 48) - flat * np.clip(z - 48, 0, 30) \
            - steep * np.maximum(z - 78, 0)

    shape = as_cone_shape(layered_revolution(r, height=H, slices=30, sections=96))
    params = spring_params(a_min=0.2)
    out = make_springs(shape, params)
    report = verify_springs(out, raise_on_failure=False)
    (spring,) = out.springs
    assert report.ok and report.min_gap_mm >= params.g - S.GAP_TOL_MM
    assert spring.widened > 0 and params.h < spring.widest_mm <= S.MAX_WIDEN * params.h + 1e-9
    monkeypatch.setattr(S, "MAX_WIDEN", 1.0)  # at most h: no layout packs
    assert not verify_springs(make_springs(shape, params), raise_on_failure=False).ok


def test_labels_stay_in_order_where_a_lobe_grows_out_between_two():
    """A lobe growing out of a contour between two carried labels is split at every step;
    the halves used to round to their ends, equal labels sorted the arcs out of order, and
    the winding jumped across the contour (branch: a 147 mm chord, crossing 3 windings)."""
    from springcam.geometry import springs as S

    def contour_at(z):
        th = np.linspace(0, 2 * np.pi, 720, endpoint=False)
        lobe = 200.0 * min(max(z / 30.0, 0.0), 1.0) * np.exp(-(np.angle(np.exp(1j * (th - 1.0))) / 0.08) ** 2)
        return np.column_stack([(20 + lobe) * np.cos(th), (20 + lobe) * np.sin(th)]), 1

    seam = S._track_seam(contour_at, 0.0, 40.0, np.array([1.0, 0.0]), knots=np.array([0.0, 40.0]),
                         step_mm=0.25, spacing_mm=2.0, min_width=2.0, relax_mm=lambda z: 50.0)
    for a in range(len(seam.z)):
        lab, rel = seam.label[seam.off[a]:seam.off[a + 1]], seam.rel[seam.off[a]:seam.off[a + 1]]
        assert np.all(np.diff(lab) > 0) and np.all(np.diff(rel) >= 0)
    # the winding moves continuously with its label: no step between two near labels jumps
    t = np.linspace(0.0, 1.0, 20001)[:-1]
    for a in range(0, len(seam.z), 25):
        pts = seam._point(np.full(len(t), a), t)
        assert np.linalg.norm(np.diff(pts, axis=0), axis=1).max() < 0.25 * seam.per[a]


def test_a_finger_narrower_than_the_strip_is_cut_across():
    """A winding that runs out along a contour's finger 1 mm wide and back would fold its
    strip (a web of hundredths of a mm, which CAM refuses): the finger is cut across by its
    short chord; a polyline without one is left as it is."""
    from springcam.geometry.springs import cut_excursions, strip_polygon

    phi = np.linspace(0.0, 3.0, 3001)
    rad = 30 + 2.7 * phi
    th = 2 * np.pi * phi
    xy = np.column_stack([rad * np.cos(th), rad * np.sin(th)])
    pts = np.column_stack([xy, 13.0 * phi])
    same = cut_excursions(pts, phi, 2.0, longest=80.0)
    assert same[2] == 0 and same[0] is pts
    # windings closer than d on a small contour are no finger (the proof reports them)
    tight = np.column_stack([(5 + 1.5 * phi) * np.cos(th), (5 + 1.5 * phi) * np.sin(th), phi])
    assert cut_excursions(tight, phi, 2.0, longest=80.0)[2] == 0
    # a finger 12 mm long and 1 mm wide at φ = 1.5 (pointing outwards, then back)
    k = int(np.searchsorted(phi, 1.5))
    out = np.array([np.cos(th[k]), np.sin(th[k])])
    side = np.array([-out[1], out[0]])
    go = xy[k] + np.outer(np.linspace(0, 12, 25), out)
    back = xy[k] + 1.0 * side + np.outer(np.linspace(12, 0, 25), out)
    fxy = np.vstack([xy[:k + 1], go[1:], back, xy[k + 3:]])
    fphi = np.concatenate([phi[:k + 1], np.linspace(phi[k], phi[k + 3], 51)[1:-1], phi[k + 3:]])
    fpts = np.column_stack([fxy, 13.0 * fphi])
    before = strip_polygon(fxy, fphi, 2.0)
    assert len(before.interiors) > 0  # the strip folds round the finger: not one simple part
    kept, kept_phi, cuts = cut_excursions(fpts, fphi, 2.0, longest=80.0)
    assert cuts == 1 and len(kept) < len(fpts) and np.all(np.diff(kept_phi) > 0)
    assert np.linalg.norm(kept[:, :2], axis=1).max() < rad.max() + 1.0  # the finger is gone
    after = strip_polygon(kept[:, :2], kept_phi, 2.0)
    plain = strip_polygon(xy, phi, 2.0)
    assert after.geom_type == "Polygon" and not after.interiors
    assert after.area == pytest.approx(plain.area, rel=0.01)


def _side_by_side(a: LayeredMesh, b: LayeredMesh, dx: float) -> LayeredMesh:
    """Two layered bodies in one mesh (two branches of the layer graph)."""
    nv, nl = len(a.vertices), a.n_layers
    vb = np.asarray(b.vertices) + [dx, 0.0, 0.0]
    slices = a.slices + tuple(
        Slice(plane=s.plane, loop=np.asarray(s.loop) + nv, below=s.below + nl, above=s.above + nl)
        for s in b.slices
    )
    return LayeredMesh(
        vertices=np.vstack([a.vertices, vb]), faces=np.vstack([a.faces, np.asarray(b.faces) + nv]),
        heights=a.heights, face_layer=np.concatenate([a.face_layer, np.asarray(b.face_layer) + nl]),
        layer_slab=np.concatenate([a.layer_slab, b.layer_slab]),
        vertex_plane=np.concatenate([a.vertex_plane, b.vertex_plane]), slices=slices,
        layer_pairs=np.vstack([a.layer_pairs, np.asarray(b.layer_pairs) + nl]),
    )


def test_one_spring_per_branch():
    a = layered_revolution(cone_r, height=H, slices=30)
    b = layered_revolution(lambda z: 30.0 - 20.0 * z / H, height=H, slices=30)
    shape = as_cone_shape(_side_by_side(a, b, 150.0))
    params = spring_params(a_min=min(0.3, 0.999 * shape.min_fnz))
    out = make_springs(shape, params)
    assert len(out.springs) == 2
    centers = sorted(float(s.axis_xy[0]) for s in out.springs)
    assert centers == pytest.approx([0.0, 150.0], abs=1.0)
    assert verify_springs(out).ok
    assert len({s.id for s in out.sub_springs}) == len(out.sub_springs)


def test_contour_loops_are_ccw_and_fraction_follows_arc_length():
    lay = layered_revolution(lambda z: 30.0 - 0.1 * z, height=H, slices=10, sections=32)
    faces = lay.faces[lay.face_layer == 4]
    (iv,) = layer_intervals(lay.vertices, faces)
    (loop,) = iv.loops
    zs = np.array([0.5 * (iv.za + iv.zb)])
    p, q = lay.vertices[loop[:, 0]], lay.vertices[loop[:, 1]]
    xy = (p + (zs[0] - p[:, 2:3]) / (q[:, 2:3] - p[:, 2:3]) * (q - p))[None, :, :2]
    area = 0.5 * np.sum(xy[0, :, 0] * np.roll(xy[0, :, 1], -1) - np.roll(xy[0, :, 0], -1) * xy[0, :, 1])
    assert area > 0  # counter-clockwise seen from +z
    frac = np.array([0.0, 0.25, 0.5])
    pts, per, c, area = points_at_fraction(np.repeat(xy, 3, axis=0), frac, np.array([1.0, 0.0]))
    ang = np.degrees(np.arctan2(pts[:, 1], pts[:, 0]))
    wrapped = (ang - [0.0, 90.0, 180.0] + 180.0) % 360.0 - 180.0
    np.testing.assert_allclose(wrapped, 0.0, atol=1.0)
    np.testing.assert_allclose(c, 0.0, atol=1e-9)


def test_spring_set_is_frozen_and_carries_params(cone):
    params = spring_params(a_min=0.3)
    out = make_springs(cone, params)
    assert (out.d, out.g, out.h, out.a_min) == (params.d, params.g, params.h, params.a_min)
    sub = out.sub_springs[0]
    with pytest.raises(ValueError):
        sub.points[0, 0] = 1.0
    assert sub.phi is not None and sub.phi[0] == 0.0 and sub.phi[-1] == pytest.approx(sub.turns)


def test_springs_on_10k_triangles():
    lay = layered_revolution(spindle_r, height=H, slices=31, sections=166)
    assert 10_000 <= len(lay.faces) <= 10_600
    shape = as_cone_shape(lay)
    params = spring_params(a_min=0.3)
    out = make_springs(shape, params)  # its speed: benchmarks (not a timed assertion)
    assert len(out.sub_springs) == 2


def test_floor_and_lid_are_not_wound():
    shape = as_cone_shape(layered_revolution(hourglass_r, height=H, slices=31))
    out = make_springs(shape, spring_params(a_min=0.3))
    lids = {0, shape.layered.n_layers - 1}
    assert not lids & {lid for s in out.sub_springs for lid in s.layers}


def test_infeasible_shape_is_reported_not_hidden(cone):
    # flatten part of the cone into a vertical band: windings there cannot keep the gap
    v = np.array(cone.vertices)
    ring = np.asarray(cone.layered.slices[15].loop)
    v[ring, :2] = np.asarray(cone.vertices)[np.asarray(cone.layered.slices[14].loop), :2]
    bad = replace(cone, vertices=v)
    with pytest.raises(GeometryError, match=r"S1\.1"):
        verify_springs(make_springs(bad, spring_params(a_min=0.999 * cone.min_fnz)))


@pytest.mark.slow
def test_sphere_after_shape_optimisation_two_sub_springs():
    from springcam.geometry.segmentation import segment
    from springcam.geometry.shape_opt import optimize_shape

    lay = layered_revolution(lambda z: np.sqrt(np.maximum(60**2 - (z - 60) ** 2, 1)), height=H,
                             slices=30)
    params = spring_params(a_min=0.15)
    shape = optimize_shape(lay, segment(lay, cones=2), a_min=params.a_min)
    out = make_springs(shape, params)
    assert [s.f for s in out.sub_springs] == [-1, 1]
    assert verify_springs(out).ok


@pytest.mark.slow
@pytest.mark.filterwarnings("ignore::DeprecationWarning", "ignore::RuntimeWarning")  # layering's deps
@pytest.mark.parametrize("name", ["two_hills", "branch"])
def test_branching_shapes_get_one_spring_per_branch(name):
    from springcam.geometry import shapes
    from springcam.geometry.layering import layer_mesh
    from springcam.geometry.model import ConeShape
    from springcam.geometry.segmentation import segment

    mesh = shapes.CATALOGUE[name]()
    v = np.asarray(mesh.vertices) - [0.0, 0.0, float(mesh.vertices[:, 2].min())]
    try:
        lay = layer_mesh(v, np.asarray(mesh.faces), slices=20, face_budget=4000)
    except GeometryError as exc:  # the remesher's own tests cover this; here we need its output
        pytest.skip(f"layering failed on {name}: {exc}")
    seg = segment(lay, cones=4)
    shape = ConeShape(layered=lay, segmentation=seg, vertices=lay.vertices, face_f=seg.face_f(lay),
                      a_min=0.0, min_fnz=0.0, displacement=np.zeros(len(lay.vertices)),
                      max_deviation_mm=0.0, mean_deviation_mm=0.0, iterations=0, solver_status="as-is")
    out = make_springs(shape, spring_params(a_min=0.5))  # h ≈ 4.7 mm: several turns per branch
    assert len(seg.branches) == 3 and len(out.springs) == 3
    base, *arms = sorted(out.springs, key=lambda s: s.sub_springs[0].z_range[0])
    junction = max(s.z_range[1] for s in base.sub_springs)
    top = float(v[:, 2].max())
    for arm in arms:
        assert arm.sub_springs[0].z_range[0] >= junction  # clean ends at the branch slice
        assert arm.sub_springs[-1].z_range[1] > top - 0.05 * top  # wound up into the cap
    assert abs(arms[0].axis_xy[0] - arms[1].axis_xy[0]) > 40.0


def test_a_crowded_end_is_trimmed_until_the_cut_fits():
    """A spiral whose last stretch curls in beside the winding before it loses that stretch."""
    from springcam.geometry.gaps import min_gap
    from springcam.geometry.springs import strip_polygon, trim_crowded_ends

    # a clean Archimedean spiral (pitch 4 mm, strip 2 mm: gap 2 mm), whose last 40° swing in
    # to 0.3 mm from the previous winding
    t = np.linspace(0, 3 * 2 * np.pi, 600)
    r = 60 - 4 * t / (2 * np.pi)
    curl = t > t[-1] - np.radians(40)
    r[curl] += np.linspace(0, 3.7, curl.sum())
    pts = np.column_stack([r * np.cos(t), r * np.sin(t), 10 * t / (2 * np.pi)])
    phi = t / (2 * np.pi)
    assert min_gap(strip_polygon(pts[:, :2], phi, 2.0), limit=0.65) is not None
    p2, phi2 = trim_crowded_ends(pts, phi, 2.0, 0.65, False)
    assert len(p2) < len(pts) and np.array_equal(p2, pts[: len(p2)])  # the end went
    assert phi[-1] - phi2[-1] <= 0.5
    assert min_gap(strip_polygon(p2[:, :2], phi2, 2.0), limit=0.65) is None
    # a spiral that is fine everywhere is returned as it is
    clean, cphi = pts[~curl], phi[~curl]
    p3, phi3 = trim_crowded_ends(clean, cphi, 2.0, 0.65, False)
    assert p3 is clean and phi3 is cphi


def _mesh_distance(points, vertices, faces):
    """Exact distance (mm) of every point to the triangle mesh (all faces near it)."""
    import trimesh
    from scipy.spatial import cKDTree

    tri = vertices[faces]
    cen = tri.mean(axis=1)
    reach = np.linalg.norm(tri - cen[:, None], axis=2).max() + 0.5
    cand = cKDTree(cen).query_ball_point(points, reach)
    pi = np.repeat(np.arange(len(points)), [len(c) for c in cand])
    fi = np.concatenate([np.asarray(c, np.int64) for c in cand])
    d = np.linalg.norm(trimesh.triangles.closest_point(tri[fi], points[pi]) - points[pi], axis=1)
    best = np.full(len(points), np.inf)
    np.minimum.at(best, pi, d)
    return best


def test_springs_on_a_projected_shape_pack_and_lie_on_its_surface():
    """The projection's marching-cubes mesh has a distinct height at nearly every vertex; its
    layers are wound on keyframe bands: the springs still pack (the proof, unchanged), lie on
    the derived surface, and match the springs of exact slicing."""
    from springcam.geometry import contours
    from springcam.geometry.projection import project_shape
    from springcam.geometry.segmentation import segment

    lay = layered_revolution(lambda z: 20 + 5 * np.sin(np.pi * z / 60) + 2 * np.sin(3 * np.pi * z / 60),
                             height=60, slices=8, sections=48)
    shape = project_shape(lay, segment(lay, cones=2), a_min=0.21)
    out = shape.layered
    banded = 0
    for lid in range(out.n_layers):
        fl = out.faces[out.face_layer == lid]
        _, ivs = contours.layer_contours(out.vertices, fl)
        banded += len(ivs) < len(np.unique(out.vertices[fl, 2])) - 1
    assert banded >= 3  # the keyframe bands are what is under test
    params = spring_params(a_min=0.2)
    springs = make_springs(shape, params)
    report = verify_springs(springs)
    assert report.ok and report.min_gap_mm >= params.g - 0.05
    pts = np.concatenate([s.points for s in springs.sub_springs])
    # within the derived mesh's own creases: a 0.25 mm keyframe gap cuts a 45° crease by ≤ 0.06 mm
    assert _mesh_distance(pts, out.vertices, out.faces).max() < 0.1
    exact = contours.EXACT_PER_GAP
    try:
        contours.EXACT_PER_GAP = 10**9  # every layer sliced at every vertex height
        ref = make_springs(shape, params)
    finally:
        contours.EXACT_PER_GAP = exact
    assert [s.id for s in ref.sub_springs] == [s.id for s in springs.sub_springs]
    for a, b in zip(springs.sub_springs, ref.sub_springs, strict=True):
        assert abs(a.turns - b.turns) < 0.01
        assert abs(a.length_mm - b.length_mm) < 0.002 * b.length_mm


def _lobed_cone(*, z_lobe: float, amp: float, angle: float, grow: float = 0.0,
                slices: int = 120, sections: int = 96):
    """An expanding cone (r = 20 + 0.3 z) out of which a lobe of ``amp`` mm grows at
    ``angle``: within one 1 mm slab above ``z_lobe`` (``grow`` = 0: a near-flat shelf on
    which the contour's length jumps by ~2·amp, the spot mesh's failure in small), or
    evenly over ``grow`` mm above it (an arm growing out)."""
    lay = layered_revolution(lambda z: 20.0 + 0.3 * z, height=H, slices=slices, sections=sections)
    v = lay.vertices.copy()
    ring = v[:-2]
    th = np.arctan2(ring[:, 1], ring[:, 0])
    rise = (ring[:, 2] >= z_lobe) if grow <= 0 else np.clip((ring[:, 2] - z_lobe) / grow, 0.0, 1.0)
    bump = amp * np.exp(-(np.angle(np.exp(1j * (th - angle))) / 0.25) ** 2) * rise
    r = np.hypot(ring[:, 0], ring[:, 1]) + bump
    v[:-2, 0], v[:-2, 1] = r * np.cos(th), r * np.sin(th)
    return as_cone_shape(replace(lay, vertices=v))


def _turns_back(flat: np.ndarray) -> int:
    """Steps of the flat curve that reverse the one before (a fold)."""
    d = np.diff(flat, axis=0)
    dot = (d[1:] * d[:-1]).sum(axis=1)
    return int(np.count_nonzero(dot < -0.5 * np.linalg.norm(d[1:], axis=1) * np.linalg.norm(d[:-1], axis=1)))


def test_a_lobe_born_on_a_shelf_packs_at_the_first_seam(monkeypatch):
    """Arc-length fractions from a seam slide back wherever the contour lengthens fast
    before them (a lobe growing out of a shelf), by more than the winding moves on, and the
    curve folds (main before the tracked seam: "strip crosses itself", packed only with the
    seam turned). Carried reference points move the winding on gradually: it packs at the
    first seam and first phase, never turns back, and keeps its gap."""
    from springcam.geometry import springs as springs_mod

    # no second try (the first one packs), the seam at the start angle
    for name, value in (("PHASES", (0.0,)), ("RELAX_TRIES", (4.0,)), ("SEAM_CANDIDATES", (0.0,))):
        monkeypatch.setattr(springs_mod, name, value, raising=False)
    shape = _lobed_cone(z_lobe=56.0, amp=40.0, angle=1.0)
    params = spring_params(a_min=shape.min_fnz - 0.01)
    out = make_springs(shape, params)
    report = verify_springs(out)
    assert report.ok and report.min_gap_mm >= params.g - 0.05
    for sub in out.sub_springs:
        assert shapely.LineString(sub.flat).is_simple, sub.id
        assert _turns_back(sub.flat) == 0, sub.id
        assert np.all(np.diff(sub.phi) > 0) and np.all(np.diff(sub.points[:, 2]) >= 0)


def test_the_seam_starts_where_it_moves_least_not_on_a_growing_arm():
    """A contour out of which an arm grows along the start angle's ray: a seam carried on
    the surface from there rides out on the arm's tip (100 mm), dragging every label with
    it. The seam starts at a turn of the start angle where it hardly moves; on a contour
    that only grows evenly, the start angle is kept."""
    from springcam.geometry.springs import SEAM_CANDIDATES, _steady_seam

    theta = np.linspace(0, 2 * np.pi, 360, endpoint=False)

    def arm(z):
        r = 30.0 + 0.3 * z + 5.0 * z * np.exp(-(np.angle(np.exp(1j * theta)) / 0.1) ** 2)
        return np.column_stack([r * np.cos(theta), r * np.sin(theta)]), 1

    def even(z):
        r = 30.0 + 0.3 * z
        return np.column_stack([r * np.cos(theta), r * np.sin(theta)]), 1

    u = _steady_seam(arm, 0.0, 20.0, np.array([1.0, 0.0]), min_width=2.0)
    turned = np.degrees(np.arctan2(u[1], u[0])) % 360.0
    assert turned != pytest.approx(0.0, abs=1.0)
    assert min(abs(turned - c) for c in SEAM_CANDIDATES) < 1e-6
    keep = _steady_seam(even, 0.0, 20.0, np.array([0.0, 1.0]), min_width=2.0)
    np.testing.assert_allclose(keep, [0.0, 1.0], atol=1e-12)


def test_contours_kept_between_seams_give_the_same_springs(monkeypatch):
    """The pipeline keeps one ``contours`` dict while it turns the seam on one shape: each
    layer's contours are computed once, and the springs at every seam are the ones
    computed without it."""
    from springcam.geometry import springs as springs_mod

    shape = as_cone_shape(layered_revolution(hourglass_r, height=H, slices=20))
    params = spring_params()
    calls = []
    real = springs_mod.layer_contours

    def counting(*a, **kw):
        calls.append(1)
        return real(*a, **kw)

    monkeypatch.setattr(springs_mod, "layer_contours", counting)
    cache: dict = {}
    for angle in (0.0, 90.0):
        kept = make_springs(shape, params, start_angle_deg=angle, contours=cache)
        n_once = len(calls)
        fresh = make_springs(shape, params, start_angle_deg=angle)
        assert len(calls) - n_once == shape.layered.n_layers  # without the cache: again
        assert [s.id for s in kept.sub_springs] == [s.id for s in fresh.sub_springs]
        for a, b in zip(kept.sub_springs, fresh.sub_springs, strict=True):
            assert np.array_equal(a.points, b.points)
    # with the cache, the layers' contours were computed at the first seam only
    assert len(calls) == 3 * shape.layered.n_layers


def test_springs_wound_by_forked_workers_are_those_wound_in_turn(monkeypatch):
    """Every layer's contours solved at once by forked workers (on the layer's own
    vertices), then the springs (one per branch) wound by them side by side, give bit
    for bit the springs of doing it all in this process; the loop plans the workers made
    come back for the next seam."""
    from springcam import forked
    from springcam.geometry import springs as springs_mod

    a = layered_revolution(cone_r, height=H, slices=20)
    b = layered_revolution(lambda z: 30.0 - 20.0 * z / H, height=H, slices=20)
    shape = as_cone_shape(_side_by_side(a, b, 150.0))
    params = spring_params(a_min=min(0.3, 0.999 * shape.min_fnz))
    monkeypatch.setenv(forked.JOBS_ENV, "1")
    alone = make_springs(shape, params)
    monkeypatch.delenv(forked.JOBS_ENV)
    monkeypatch.setattr(forked, "cores", lambda: 2)
    monkeypatch.setattr(springs_mod, "FORK_FACES", 0)
    pids = []
    real = springs_mod.layer_contours

    def where(*a, **kw):
        pids.append(os.getpid())
        return real(*a, **kw)

    monkeypatch.setattr(springs_mod, "layer_contours", where)
    cache: dict = {}
    spread = make_springs(shape, params, contours=cache)
    assert all(lid in cache for lid in range(shape.layered.n_layers))
    assert sum(1 for key in cache if isinstance(key, tuple) and key[0] == "plans") == 2
    if sys.platform.startswith("linux"):  # this process solved its share, a worker the rest
        assert 0 < len(pids) < shape.layered.n_layers
    assert len(spread.springs) == 2
    _same_spring_sets(spread, alone)


@pytest.mark.parametrize("rule", ["none", "some"])
def test_phases_tried_beside_the_current_one_keep_what_trying_in_turn_keeps(rule, monkeypatch):
    """After a layout fails, the next phase is laid and proven by a forked worker while
    the current one is tried: the same tries, the same spring kept (the first that packs,
    or the first tried with its whole proof when none does) as trying them one by one."""
    from springcam import forked
    from springcam.geometry import springs as springs_mod

    shape = as_cone_shape(layered_revolution(cone_r, height=H, slices=30))
    params = spring_params(a_min=min(0.3, 0.999 * shape.min_fnz))

    def accept(sub):  # a rule of the strip alone (a worker's calls are not seen here)
        return rule == "some" and int(round(sub.length_mm * 1e3)) % 3 == 0

    monkeypatch.setenv(forked.JOBS_ENV, "1")
    alone = make_springs(shape, params, accept=accept)
    monkeypatch.delenv(forked.JOBS_ENV)
    monkeypatch.setattr(forked, "cores", lambda: 2)
    begun = []
    real = forked.Beside.__init__

    def counting(self, fn):
        begun.append(1)
        real(self, fn)

    monkeypatch.setattr(forked.Beside, "__init__", counting)
    beside = make_springs(shape, params, accept=accept)
    assert begun  # a worker tried phases ahead
    assert [s.tries for s in beside.springs] == [s.tries for s in alone.springs]
    assert beside.springs[0].tries > 1
    assert beside.accepted == alone.accepted
    _same_spring_sets(beside, alone)
    assert springs_mod.Beside is forked.Beside


class _NearestByPairs:
    """``springs._Nearest`` as first written (candidates as (k, 12, 2) arrays): the
    reference its split-coordinate form must match bit for bit."""

    def __init__(self, c, seglen, cum):
        from scipy.spatial import cKDTree

        from springcam.geometry.springs import NEAR_MM

        self.c, self.seglen, self.cum = c, seglen, cum
        self.seg = np.roll(c, -1, axis=0) - c
        cnt = np.maximum(np.ceil(seglen / NEAR_MM).astype(np.int64), 1)
        self.sid = np.repeat(np.arange(len(c)), cnt)
        frac = (np.arange(int(cnt.sum())) - np.repeat(np.cumsum(cnt) - cnt, cnt)) / np.repeat(cnt, cnt)
        self.tree = cKDTree(c[self.sid] + frac[:, None] * self.seg[self.sid])

    def __call__(self, q):
        k = min(4, len(self.sid))
        _, near = self.tree.query(q, k=k)
        cand = self.sid[np.asarray(near).reshape(len(q), k)]
        cand = np.concatenate([cand, (cand - 1) % len(self.c), (cand + 1) % len(self.c)], axis=1)
        a, sg = self.c[cand], self.seg[cand]
        d = q[:, None, :] - a
        l2 = (sg * sg).sum(axis=-1)
        w = np.clip((d * sg).sum(axis=-1) / np.where(l2 > 0, l2, 1.0), 0.0, 1.0)
        r = d - w[..., None] * sg
        best = np.argmin((r * r).sum(axis=-1), axis=1)
        rows = np.arange(len(q))
        j = cand[rows, best]
        return self.cum[j] - self.seglen[j] * (1.0 - w[rows, best])


def _along_by_pairs(lo, pts):
    """``contours._along`` as first written (einsum over (k, 4, 2) arrays)."""
    from scipy.spatial import cKDTree

    n = len(lo.xy)
    start = np.concatenate([[0.0], np.cumsum(lo.seg)[:-1]])
    k = min(2, n)
    _, near = cKDTree(lo.xy).query(pts, k=k)
    near = near.reshape(len(pts), k)
    cand = np.concatenate([near, (near - 1) % n], axis=1)
    a = lo.xy[cand]
    d = lo.xy[(cand + 1) % n] - a
    ln2 = np.maximum(np.einsum("ijk,ijk->ij", d, d), 1e-30)
    t = np.clip(np.einsum("ijk,ijk->ij", pts[:, None] - a, d) / ln2, 0.0, 1.0)
    foot = a + t[..., None] * d
    dist = np.einsum("ijk,ijk->ij", foot - pts[:, None], foot - pts[:, None])
    best = np.argmin(dist, axis=1)
    rows = np.arange(len(pts))
    return (start[cand[rows, best]] + t[rows, best] * lo.seg[cand[rows, best]],
            np.sqrt(dist[rows, best]))


def _same_spring_sets(a, b) -> None:
    assert a.accepted == b.accepted and a.proof == b.proof
    assert len(a.springs) == len(b.springs)
    for sa, sb in zip(a.springs, b.springs, strict=True):
        assert (sa.id, sa.tries, sa.phase_turns, sa.relax_turns, sa.widened) == \
            (sb.id, sb.tries, sb.phase_turns, sb.relax_turns, sb.widened)
        assert np.array_equal(sa.axis_xy, sb.axis_xy)
        assert len(sa.sub_springs) == len(sb.sub_springs)
        for x, y in zip(sa.sub_springs, sb.sub_springs, strict=True):
            assert (x.id, x.f, x.turns, x.length_mm, x.z_range, x.layers, x.min_gap_mm) == \
                (y.id, y.f, y.turns, y.length_mm, y.z_range, y.layers, y.min_gap_mm)
            assert np.array_equal(x.points, y.points) and np.array_equal(x.phi, y.phi)


def test_the_fast_paths_wind_the_same_springs(monkeypatch):
    """The speed-ups of the springs stage (nearest points and keyframe feet on split x/y
    arrays, the contour solver's node ranks by marking, the tracked seam's labels kept
    between phases) change no bit of the springs: the same ``SpringSet`` as the reference
    forms on a projected (marching-cubes, keyframe-banded) shape, every try included."""
    from springcam import forked
    from springcam.geometry import contours
    from springcam.geometry import springs as springs_mod
    from springcam.geometry.projection import project_shape
    from springcam.geometry.segmentation import segment

    monkeypatch.setenv(forked.JOBS_ENV, "1")  # every accept() asked here, to count them
    lay = layered_revolution(lambda z: 20 + 5 * np.sin(np.pi * z / 60) + 2 * np.sin(3 * np.pi * z / 60),
                             height=60, slices=8, sections=48)
    shape = project_shape(lay, segment(lay, cones=2), a_min=0.21)
    params = spring_params(a_min=0.2)
    seen = []

    def accept(sub):  # every phase and relaxation tried: the cached labels are reused
        seen.append(sub.id)
        return False

    fast = [make_springs(shape, params), make_springs(shape, params, accept=accept,
                                                      start_angle_deg=90.0)]
    assert len(seen) >= len(springs_mod.PHASES) * len(springs_mod.RELAX_TRIES)
    monkeypatch.setattr(springs_mod, "_Nearest", _NearestByPairs)
    monkeypatch.setattr(contours, "_along", _along_by_pairs)
    monkeypatch.setattr(contours, "_MARK_PER_NODE", 0)  # always unique + searchsorted
    for name in ("_corner_labels", "_label_key"):  # computed afresh at every use
        monkeypatch.setattr(springs_mod._Seam, name,
                            property(springs_mod._Seam.__dict__[name].func))
    ref = [make_springs(shape, params), make_springs(shape, params, accept=lambda sub: False,
                                                     start_angle_deg=90.0)]
    for a, b in zip(fast, ref, strict=True):
        _same_spring_sets(a, b)


def test_loop_stats_in_one_pass_are_those_of_each_loop():
    """``_loop_stats`` (all loops of a layer's intervals at once, each its own length) gives
    each loop the perimeter and area centroid ``_shape_stats`` gives it alone, a
    degenerate (zero-area) loop its mean point."""
    from springcam.geometry import springs as S
    from springcam.geometry.contours import loop_xy

    rng = np.random.default_rng(4)
    loops, zs, verts = [], [], []
    for k, n in enumerate((3, 7, 40, 5)):
        t = np.sort(rng.uniform(0, 2 * np.pi, n))
        r = rng.uniform(5, 20, n) * (k != 3)  # the last loop: every point at the centre
        lo = np.column_stack([r * np.cos(t), r * np.sin(t), np.zeros(n)])
        hi = lo * [1.2, 1.2, 0] + [3.0, -1.0, 10.0]
        base = sum(len(v) for v in verts)
        verts.append(np.vstack([lo, hi]))
        loops.append(np.column_stack([base + np.arange(n), base + n + np.arange(n)]))
        zs.append(rng.uniform(0, 10))
    v = np.vstack(verts)
    per, cen = S._loop_stats(v, loops, np.array(zs))
    for lp, z, p, c in zip(loops, zs, per, cen, strict=True):
        _, _, p1, c1, _ = S._shape_stats(loop_xy(v, lp, np.array([z])))
        assert p == pytest.approx(float(p1[0]), abs=1e-9)
        assert np.allclose(c, c1[0], atol=1e-9)
    assert per[3] == pytest.approx(0.0, abs=1e-12)


def test_cams_test_of_a_long_strip_runs_beside_its_proof_and_decides_the_same(
        cone, monkeypatch):
    """A strip of ACCEPT_BESIDE_POINTS points or more has ``accept`` run by a worker
    (``Beside``) while its proof runs: the same springs and the same verdict as in turn, a
    refusal included."""
    import functools

    from springcam import forked
    from springcam.geometry import springs as S

    monkeypatch.setattr(forked, "cores", lambda: 2)
    params = spring_params(d=3.0, a_min=0.25)
    beside_accepts = []

    class Counting(forked.Beside):
        def __init__(self, fn):
            if isinstance(fn, functools.partial) and fn.func is accept:
                beside_accepts.append(fn.args[0].id)
            super().__init__(fn)

    verdicts = {}

    def accept(sub):
        return verdicts["now"]

    monkeypatch.setattr(S, "Beside", Counting)
    for verdict in (True, False):
        verdicts["now"] = verdict
        monkeypatch.setattr(S, "ACCEPT_BESIDE_POINTS", 10**9)
        alone = S.make_springs(cone, params, accept=accept)
        assert beside_accepts == []
        monkeypatch.setattr(S, "ACCEPT_BESIDE_POINTS", 0)
        beside = S.make_springs(cone, params, accept=accept)
        assert beside_accepts and set(beside_accepts) <= {s.id for s in beside.sub_springs}
        beside_accepts.clear()
        assert beside.accepted is alone.accepted is verdict
        assert [s.tries for s in beside.springs] == [s.tries for s in alone.springs]
        for a, b in zip(alone.sub_springs, beside.sub_springs, strict=True):
            assert np.array_equal(a.points, b.points)
