"""Holder plates: choice of plates, support, notches, interlocking slots, pieces."""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest
import shapely
import trimesh
from shapely.geometry import LineString, Point

from springcam.cam.holders import line_crossings, make_holders, winding_angle
from springcam.errors import InputError
from springcam.geometry.model import (
    ConeShape,
    LayeredMesh,
    Segmentation,
    Spring,
    SpringSet,
    SubSpring,
)
from springcam.geometry.shapes import layered_revolution
from springcam.params import load_profile

# ----------------------------------------------------------------------------- test inputs
# (also used by tests/export/test_solids.py)


def cone_shape_from(layered) -> ConeShape:
    """A ConeShape that is just the layered mesh (no optimisation), f from the normals."""
    v, f = layered.vertices, layered.faces
    nz = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])[:, 2]
    lf = np.sign(layered.layer_normal_z()).astype(int)
    lf[lf == 0] = 1
    seg = Segmentation(f=lf, cones=1, mismatch=-1.0, switches=0,
                       branches=(tuple(range(layered.n_layers)),), parts_lower_bound=1)
    return ConeShape(layered=layered, segmentation=seg, vertices=v,
                     face_f=np.where(nz >= 0, 1, -1), a_min=0.2, min_fnz=0.2,
                     displacement=np.zeros(len(v)), max_deviation_mm=0.0, mean_deviation_mm=0.0,
                     iterations=0, solver_status="test")


def revolution_shape(radius, *, height=120.0, slices=30, sections=64) -> ConeShape:
    return cone_shape_from(layered_revolution(radius, height=height, slices=slices,
                                              sections=sections))


def mesh_shape(mesh: trimesh.Trimesh) -> ConeShape:
    """A ConeShape of any closed mesh (one layer; only vertices/faces matter to holders)."""
    lay = LayeredMesh(vertices=mesh.vertices, faces=mesh.faces, heights=np.array([0.0]),
                      face_layer=np.zeros(len(mesh.faces), int), layer_slab=np.array([0]),
                      vertex_plane=-np.ones(len(mesh.vertices), int), slices=(),
                      layer_pairs=np.zeros((0, 2)))
    return cone_shape_from(lay)


def helix(radius, z0, z1, h, *, phase=0.0, step_deg=3.0, center=(0.0, 0.0), sid="S1.1",
          spring_id="S1", f=1) -> SubSpring:
    """A conical helix r(z) climbing h per turn, z0 → z1 (flat = its xy projection)."""
    turns = (z1 - z0) / h
    n = max(int(turns * 360 / step_deg), 2)
    th = phase + np.linspace(0, 2 * np.pi * turns, n + 1)
    z = np.linspace(z0, z1, n + 1)
    r = radius(z) if callable(radius) else np.full_like(z, float(radius))
    pts = np.column_stack([center[0] + r * np.cos(th), center[1] + r * np.sin(th), z])
    length = float(np.linalg.norm(np.diff(pts, axis=0), axis=1).sum())
    return SubSpring(id=sid, spring_id=spring_id, points=pts, flat=pts[:, :2], f=f, turns=turns,
                     length_mm=length, z_range=(z0, z1), layers=(), min_gap_mm=0.5)


def cone_r(z):
    return 60.0 - 40.0 * np.asarray(z) / 120.0


def cone_case():
    shape = revolution_shape(cone_r)
    sub = helix(cone_r, 6.0, 114.0, 9.0)
    springs = SpringSet(springs=(Spring(id="S1", sub_springs=(sub,)),), d=3.0, g=0.5, h=9.0,
                        a_min=0.2)
    return shape, springs


def wavy_r(z):
    return 45.0 + 10.0 * np.cos(2 * np.pi * 5 * np.asarray(z) / 200.0)


def ten_part_case():
    """One spring of 10 sub-springs (f alternating) on a wavy surface of revolution."""
    shape = revolution_shape(wavy_r, height=200.0, slices=60)
    edges = np.linspace(4.0, 196.0, 11)
    subs = tuple(
        helix(wavy_r, a, b, 8.0, phase=2 * np.pi * (a - 4.0) / 8.0, sid=f"S1.{i + 1}",
              f=1 if i % 2 == 0 else -1)
        for i, (a, b) in enumerate(zip(edges[:-1], edges[1:], strict=True))
    )
    springs = SpringSet(springs=(Spring(id="S1", sub_springs=subs),), d=3.0, g=0.5, h=8.0,
                        a_min=0.2)
    return shape, springs


def ring_case():
    """A thick ring (hole around the axis): every plate's cross-section has two pieces."""
    ann = trimesh.creation.annulus(r_min=25.0, r_max=50.0, height=80.0)
    ann.apply_translation((0, 0, 40.0))
    sub = helix(50.0, 5.0, 75.0, 10.0)
    springs = SpringSet(springs=(Spring(id="S1", sub_springs=(sub,),
                                        axis_xy=np.array([1e-9, 0.0])),),
                        d=3.0, g=0.5, h=10.0, a_min=0.2)
    return mesh_shape(ann), springs


PROFILE = load_profile("plywood-3mm")


def build(shape, springs, **kw):
    return make_holders(shape, springs, spring_profile=PROFILE, holder_profile=PROFILE, **kw)


@pytest.fixture(scope="module")
def cone_holders():
    shape, springs = cone_case()
    return shape, springs, build(shape, springs)


# ----------------------------------------------------------------------------- tests


def test_at_least_two_plates_through_the_axis(cone_holders):
    _, springs, holders = cone_holders
    assert len(holders.plates) >= 2
    angles = sorted(p.angle_deg % 180 for p in holders.plates)
    assert len(set(np.round(angles, 6))) == len(angles)
    for p in holders.plates:
        assert np.allclose(p.origin[:2], holders.axis_of("S1"), atol=1e-6)
        assert p.thickness == PROFILE.thickness_mm
        # (u, z, w) frame is right-handed and orthonormal
        m = p.matrix[:3, :3]
        assert np.allclose(m.T @ m, np.eye(3)) and np.isclose(np.linalg.det(m), 1.0)
    assert all(part.kind == "holder" and part.role == "holder" for part in holders.parts)
    assert [part.id for part in holders.parts] == [p.id for p in holders.pieces]


def test_every_sub_spring_supported_twice_per_turn(cone_holders):
    _, springs, holders = cone_holders
    assert holders.supported
    for sub in springs.sub_springs:
        # independent count: crossings of the flat curve with every plate line, per turn
        phi = winding_angle(sub.flat, holders.axis_of(sub.spring_id))
        supports = []
        for p in holders.plates:
            seg, t = line_crossings(sub.flat, p.origin[:2], p.direction[:2])
            supports.extend(phi[seg] + t * (phi[seg + 1] - phi[seg]))
        supports = np.sort(supports)
        for start in np.arange(phi.min(), phi.max() - 2 * np.pi, np.radians(7.0)):
            inside = np.count_nonzero((supports >= start) & (supports < start + 2 * np.pi))
            assert inside >= 2
        assert len(supports) >= 2 * int(sub.turns)


def test_ten_sub_springs_supported():
    shape, springs = ten_part_case()
    holders = build(shape, springs)  # its speed: benchmarks/bench_cam.py
    assert holders.supported
    assert {s.sub_spring_id for s in holders.supports} == {s.id for s in springs.sub_springs}
    assert min(s.min_per_turn for s in holders.supports) >= 2


def test_notch_count_equals_winding_crossings(cone_holders):
    _, springs, holders = cone_holders
    sub = springs.sub_springs[0]
    for plate in holders.plates:
        seg, _ = line_crossings(sub.flat, plate.origin[:2], plate.direction[:2])
        notches = [n for piece in holders.pieces if piece.plate_id == plate.plate_id
                   for n in piece.notches]
        assert len(notches) == len(seg) > 0
    assert len(holders.contacts) == sum(len(p.notches) for p in holders.pieces)


def test_notch_depth_and_height_measured_on_the_polygon(cone_holders):
    _, springs, holders = cone_holders
    d, height = springs.d, PROFILE.thickness_mm + 0.2
    assert holders.notch_depth == d and np.isclose(holders.notch_height, height)
    eps = 0.02
    for piece in holders.pieces:
        poly = piece.polygon
        for n in piece.notches:
            # these windings are wide and gentle: every notch has the nominal size
            assert n.depth == d and np.isclose(n.height, height)
            assert np.isclose(n.z_lo, n.z - height / 2) and np.isclose(n.z_hi, n.z + height / 2)
            s = n.inward
            # depth: material starts exactly d behind the curve point
            assert not poly.contains(Point(n.u + s * (d - eps), n.z))
            assert poly.contains(Point(n.u + s * (d + eps), n.z))
            # height: t + clearance, centred on the curve's z
            mid = n.u + s * d / 2
            for sign in (-1, 1):
                assert not poly.contains(Point(mid, n.z + sign * (height / 2 - eps)))
                assert poly.contains(Point(mid, n.z + sign * (height / 2 + eps)))
            # the notch is open to the outside: the curve point itself is not material
            assert not poly.contains(Point(n.u, n.z))


def test_contacts_lie_on_the_flat_curves(cone_holders):
    _, springs, holders = cone_holders
    flats = {s.id: LineString(s.flat) for s in springs.sub_springs}
    for c in holders.contacts:
        assert flats[c.sub_spring_id].distance(Point(c.xy)) < 1e-9
        assert c.holder_id in {p.id for p in holders.pieces}
    points = holders.contact_points()
    assert set(points) == {"S1.1"} and points["S1.1"].shape == (len(holders.contacts), 2)


def _axis_extent(poly):
    hit = poly.intersection(LineString([(0.0, -1e3), (0.0, 1e3)]))
    return hit.bounds[1], hit.bounds[3]


def test_slots_interlock_half_depth_each(cone_holders):
    shape, _, holders = cone_holders
    assert len(holders.plates) == 2
    (a,), (b,) = ([p for p in holders.pieces if p.plate_id == pl.plate_id]
                  for pl in holders.plates)
    z_bottom = float(shape.vertices[:, 2].min())
    z_top = float(shape.vertices[:, 2].max())
    a_lo, a_hi = _axis_extent(a.polygon)
    b_lo, b_hi = _axis_extent(b.polygon)
    full = z_top - z_bottom
    # one plate slotted from the top, the other from the bottom, each half deep
    assert np.isclose(a_lo, z_bottom, atol=1e-6) and np.isclose(a_hi, z_bottom + full / 2)
    assert np.isclose(b_hi, z_top, atol=1e-6) and np.isclose(b_lo, z_bottom + full / 2)
    top_slot, bottom_slot = z_top - a_hi, b_lo - z_bottom
    assert np.isclose(top_slot, full / 2) and np.isclose(top_slot + bottom_slot, full)
    sa, sb = holders.slots
    assert np.isclose(sa.top_depth + sb.bottom_depth, sa.axis_hi - sa.axis_lo)
    # slot width = holder thickness + clearance (perpendicular plates), measured
    width = PROFILE.thickness_mm + 0.2
    z = z_bottom + 0.75 * full
    gap = LineString([(-10, z), (10, z)]).difference(a.polygon)
    inner = [g for g in shapely.get_parts(gap) if g.bounds[0] > -10 and g.bounds[2] < 10]
    assert len(inner) == 1 and np.isclose(inner[0].length, width)


def test_disconnected_cross_section_gives_several_pieces():
    shape, springs = ring_case()
    holders = build(shape, springs)
    for plate in holders.plates:
        pieces = [p for p in holders.pieces if p.plate_id == plate.plate_id]
        assert len(pieces) == 2
        assert [p.id[-1] for p in pieces] == ["a", "b"]
        assert all(len(p.notches) > 0 for p in pieces)
    # the hole is around the axis, so plates need no slots
    assert all(s.width == 0 for s in holders.slots)
    assert holders.supported


def test_axis_from_slice_centroid_when_zero():
    shape = revolution_shape(40.0, height=60.0, slices=12)
    v = np.asarray(shape.vertices) + np.array([30.0, 10.0, 0.0])
    moved = cone_shape_from(LayeredMesh(
        vertices=v, faces=shape.layered.faces, heights=shape.layered.heights,
        face_layer=shape.layered.face_layer, layer_slab=shape.layered.layer_slab,
        vertex_plane=shape.layered.vertex_plane, slices=shape.layered.slices,
        layer_pairs=shape.layered.layer_pairs))
    sub = helix(40.0, 4.0, 56.0, 8.0, center=(30.0, 10.0))
    springs = SpringSet(springs=(Spring(id="S1", sub_springs=(sub,)),), d=3.0, g=0.5, h=8.0,
                        a_min=0.2)
    holders = build(moved, springs)
    assert np.allclose(holders.axis_of("S1"), (30.0, 10.0), atol=1e-6)
    assert holders.supported


def test_explicit_plate_angles_and_bad_options(cone_holders):
    shape, springs, _ = cone_holders
    holders = build(shape, springs, plates=[0.0, 60.0, 120.0])
    assert [p.angle_deg for p in holders.plates] == [0.0, 60.0, 120.0]
    # three plates through one line: three bands at the axis, stacked bottom to top
    bands = [(s.keep_lo, s.keep_hi) for s in holders.slots]
    lo, hi = holders.slots[0].axis_lo, holders.slots[0].axis_hi
    assert np.allclose([b for band in bands for b in band],
                       np.repeat(np.linspace(lo, hi, 4), 2)[1:-1])
    # plates 60° apart need a wider slot than perpendicular ones
    t = PROFILE.thickness_mm
    assert np.isclose(holders.slots[0].width, t * 1.5 / math.sin(math.radians(60)) + 0.2)
    assert len(build(shape, springs, plates=4).plates) >= 4
    for bad in (1, [10.0], [0.0, 180.0], "two"):
        with pytest.raises(InputError):
            build(shape, springs, plates=bad)
    with pytest.raises(InputError):
        build(shape, springs, clearance_mm=-1)


def test_import_does_not_load_build123d():
    """build123d/OCP load only inside the functions of export.solids that need them."""
    code = ("import sys, springcam.cam.holders, springcam.export.solids; "
            "bad = [m for m in ('build123d', 'OCP', 'cyipopt', 'serial') if m in sys.modules]; "
            "print(bad); sys.exit(1 if bad else 0)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 0, out.stdout + out.stderr


def test_tight_curl_near_a_pole_gets_a_deeper_notch():
    """Windings curled tightly on a flat cap: the strip's footprint across the plate
    thickness reaches beyond d + clearance, so those notches (and only those) are deeper."""
    r = lambda z: np.interp(z, [0.0, 100.0, 120.0], [40.0, 30.0, 4.0])  # noqa: E731
    shape = revolution_shape(r, height=120.0, slices=40)
    sub = helix(r, 4.0, 117.0, 8.0)
    springs = SpringSet(springs=(Spring(id="S1", sub_springs=(sub,)),), d=3.0, g=0.5, h=8.0,
                        a_min=0.2)
    holders = build(shape, springs)
    notches = [n for p in holders.pieces for n in p.notches]
    deep = [n for n in notches if n.depth > springs.d]
    assert deep and all(n.z > 100.0 for n in deep)  # only on the tightly curled cap
    assert all(n.depth == springs.d for n in notches if n.z < 100.0)
    assert max(n.depth for n in deep) > springs.d + 0.5


def test_with_springs_from_the_spring_stage():
    from springcam.export.solids import assembly_check
    from springcam.geometry.springs import make_springs
    from springcam.params import spring_params

    shape = revolution_shape(cone_r, height=120.0, slices=40)
    springs = make_springs(shape, spring_params(d=3.0, h=8.0, profile="plywood-3mm"))
    holders = build(shape, springs)
    assert holders.supported and len(holders.plates) >= 2
    assert assembly_check(holders, springs).ok


def two_hills_case():
    """Two springs (one per hill of ``shapes.two_hills``), 80 mm apart."""
    from springcam.geometry.shapes import two_hills

    def hill(z):
        return 32.0 * np.cos(0.5 * np.pi * (np.asarray(z) - 10.0) / 72.0) ** 0.8 + 1.0

    springs = []
    for i, x in enumerate((-40.0, 40.0)):
        sub = helix(hill, 22.0, 70.0, 8.0, center=(x, 0.0), sid=f"S{i + 1}.1",
                    spring_id=f"S{i + 1}")
        springs.append(Spring(id=f"S{i + 1}", sub_springs=(sub,), axis_xy=np.array([x, 0.0])))
    return mesh_shape(two_hills()), SpringSet(springs=tuple(springs), d=3.0, g=0.5, h=8.0,
                                              a_min=0.2)


def three_hills_case(solid_union):
    """Three hills on one slab, 120° apart around the centre: three springs that branch
    from one base (the three-spring branching shape)."""
    from springcam.geometry.shapes import revolve

    def hill(z):
        return 22.0 * np.cos(0.5 * np.pi * (np.asarray(z) - 10.0) / 62.0) ** 0.8 + 1.0

    base = trimesh.creation.cylinder(radius=75.0, height=20.0, sections=96)
    base.apply_translation((0, 0, 10.0))
    z = np.linspace(0.0, 60.0, 30)
    meshes, springs = [base], []
    for i in range(3):
        ang = np.radians(90.0 + 120.0 * i)
        c = (45.0 * np.cos(ang), 45.0 * np.sin(ang))
        m = revolve(22.0 * np.cos(0.5 * np.pi * z / 62.0) ** 0.8 + 1.0, z, sections=64)
        m.apply_translation((c[0], c[1], 10.0))
        meshes.append(m)
        sub = helix(hill, 22.0, 62.0, 8.0, center=c, sid=f"S{i + 1}.1", spring_id=f"S{i + 1}")
        springs.append(Spring(id=f"S{i + 1}", sub_springs=(sub,), axis_xy=np.array(c)))
    shape = mesh_shape(solid_union(*meshes))
    return shape, SpringSet(springs=tuple(springs), d=3.0, g=0.5, h=8.0, a_min=0.2)


def vase_case():
    """The catalogue's vase (four cones) with its spring split where the belly turns."""
    from springcam.geometry.shapes import vase

    def r(z):
        t = np.asarray(z) / 160.0
        return 28 + 30 * np.sin(np.pi * t) ** 1.5 - 14 * np.exp(-(((t - 0.82) / 0.08) ** 2)) \
            + 8 * t**6

    cuts = (6.0, 80.0, 131.0, 154.0)
    subs = tuple(helix(r, a, b, 8.0, phase=2 * np.pi * (a - 6.0) / 8.0, sid=f"S1.{i + 1}",
                       f=1 if i % 2 else -1)
                 for i, (a, b) in enumerate(zip(cuts[:-1], cuts[1:], strict=True)))
    springs = SpringSet(springs=(Spring(id="S1", sub_springs=subs),), d=3.0, g=0.5, h=8.0,
                        a_min=0.2)
    return mesh_shape(vase()), springs


def assert_one_sound_structure(holders, springs, profile=PROFILE):
    """The invariants of issue 13 on one holder structure."""
    from springcam.cam.structure import check_structure
    from springcam.cam.webs import thin_webs
    from springcam.export.solids import assembly_check

    assert holders.supported
    # the main plates cross in the structure's centre, orthogonal for two
    main = [p for p in holders.plates if np.allclose(p.origin[:2], holders.centre)]
    assert len(main) >= 2
    if len(main) == 2:
        assert np.isclose(abs(main[0].angle_deg - main[1].angle_deg), 90.0)
    # one rigid structure that stands
    st = check_structure(holders, springs, strip_thickness=profile.thickness_mm)
    assert st.connected, st.components
    assert st.stands, st.to_dict()
    # nothing thinner than min web + kerf, no overlap beyond the tolerance
    for piece in holders.pieces:
        assert thin_webs(piece.polygon, min_web=profile.min_web_mm, kerf=profile.kerf_mm) == []
    report = assembly_check(holders, springs, strip_thickness=profile.thickness_mm)
    assert report.ok, report.to_dict()
    # every spring is held by a piece that is joined to the others
    held = {c.sub_spring_id.split(".")[0] for c in holders.contacts}
    assert held == {s.id for s in springs.springs}
    return st


def test_two_springs_one_structure():
    shape, springs = two_hills_case()
    holders = build(shape, springs)
    st = assert_one_sound_structure(holders, springs)
    # the hills are joined through plates that pass through both or slot into each other
    assert holders.joints
    multi = [p for p in holders.pieces if len(p.spring_ids) >= 2]
    assert multi or len({(j.a, j.b) for j in holders.joints}) >= 2
    assert len(st.components) == 1


def test_three_spring_branching_one_structure(solid_union):
    shape, springs = three_hills_case(solid_union)
    holders = build(shape, springs)
    assert_one_sound_structure(holders, springs)
    assert {sid for p in holders.pieces for sid in p.spring_ids} == {"S1", "S2", "S3"}


def test_vase_one_structure():
    shape, springs = vase_case()
    holders = build(shape, springs)
    assert_one_sound_structure(holders, springs)


def test_holder_angles_override_and_layout_file(tmp_path):
    from springcam.cam.holders import parse_holder_option

    shape, springs = vase_case()
    holders = build(shape, springs, plates=parse_holder_option("30,120"))
    main = [p for p in holders.plates if np.allclose(p.origin[:2], holders.centre)]
    assert sorted(round(p.angle_deg, 6) for p in main) == [30.0, 120.0]
    shape, springs = two_hills_case()
    toml = tmp_path / "h.toml"
    toml.write_text("angles = [0, 90]\nauto = false\n[springs]\nS2 = [45, 135]\n")
    holders = build(shape, springs, plates=parse_holder_option(str(toml)))
    got = sorted((tuple(np.round(p.origin[:2], 3)), round(p.angle_deg, 3))
                 for p in holders.plates)
    c = tuple(np.round(holders.centre, 3))
    # the plate at 90° through the centre meets no winding (between the hills): dropped
    assert got == sorted([(c, 0.0), ((40.0, 0.0), 45.0), ((40.0, 0.0), 135.0)])
    assert not holders.supported  # auto = false: S1 keeps only the plate through both hills
    for bad in ("0", "a,b", str(tmp_path / "missing.toml")):
        with pytest.raises(InputError):
            parse_holder_option(bad)
    with pytest.raises(InputError):
        build(shape, springs, plates={"springs": {"S9": [0, 90]}})


def test_strip_ending_inside_a_plate_gets_a_notch():
    from springcam.export.solids import assembly_check

    shape, springs = cone_case()  # the helix starts and ends at angle 0
    holders = build(shape, springs, plates=[0.0, 90.0])
    sub = springs.sub_springs[0]
    pts = holders.contact_points()[sub.id]
    for end in (sub.flat[0], sub.flat[-1]):
        assert np.linalg.norm(pts - end, axis=1).min() < 1e-6
    assert assembly_check(holders, springs).ok


def test_summary_for_the_plan(cone_holders):
    import json

    _, _, holders = cone_holders
    summary = json.loads(json.dumps(holders.to_dict()))
    assert [p["id"] for p in summary["plates"]] == ["H1", "H2"]
    assert summary["supported"] is True and summary["min_supports_per_turn"] >= 2
    assert summary["contacts"] == len(holders.contacts)


def test_a_notch_beside_a_slot_is_merged_into_it():
    """A winding crossing plate H1 so that its notch would leave 0.084 mm beside H1's slot
    (as on the bunny's H2a): make_holders cuts the web away and reports it."""
    from springcam.cam.webs import thin_webs

    shape = revolution_shape(40.0, height=120.0, slices=30)
    d, slot_half = 3.0, (PROFILE.thickness_mm + 0.2) / 2
    radius = 15.0
    cx = slot_half + 0.084 + d - radius  # far crossing at u = cx + R: notch ends 0.084 short
    sub = helix(radius, 70.0, 110.0, 9.0, center=(cx, 0.0))
    springs = SpringSet(springs=(Spring(id="S1", sub_springs=(sub,),
                                        axis_xy=np.array([cx, 0.0])),),
                        d=d, g=0.5, h=9.0, a_min=0.2)
    holders = build(shape, springs, plates={"angles": [0.0, 90.0], "centre": [0.0, 0.0],
                                            "auto": False})
    h1 = [p for p in holders.pieces if p.plate_id == "H1"]
    assert h1 and holders.slots[0].plate_id == "H1" and holders.slots[0].keep_hi < 70.0
    fixed = [r for r in holders.repairs if r.piece_id.startswith("H1")]
    # one web per winding (the polygonal helix reaches 0.080 … 0.084 mm short of the slot)
    assert len(fixed) >= 4 and max(r.width for r in fixed) == pytest.approx(0.084, abs=1e-3)
    assert all(0.07 < r.width < 0.09 for r in fixed)
    for r in fixed:
        assert slot_half <= r.at[0] <= slot_half + 0.084 and 70.0 <= r.at[1] <= 110.0
    for piece in holders.pieces:
        assert thin_webs(piece.polygon, min_web=PROFILE.min_web_mm, kerf=PROFILE.kerf_mm) == []
        # the material between slot and notch is gone: slot and notch are one cut
        for n in piece.notches:
            if piece.plate_id == "H1" and n.u > 0 and 70 < n.z < 110:
                assert not piece.polygon.covers(Point(slot_half + 0.04, n.z))


def test_a_part_the_plates_leave_apart_gets_a_joining_plate(monkeypatch):
    """Two hills whose own plates (90° and 30° through each axis) never cross inside the
    solid: each hill is held, but by a group of its own. make_holders adds the plate that
    joins them (the cow's loose leg, the bunny's ear) instead of leaving a plan that CAM's
    connected check refuses."""
    from springcam.cam import holders as holders_mod
    from springcam.cam.structure import check_structure

    shape, springs = two_hills_case()
    plates = {"angles": [0.0, 90.0], "centre": [0.0, 45.0],  # they meet no winding: dropped
              "springs": {"S1": [90.0, 30.0], "S2": [90.0, 30.0]}, "auto": True}
    strips = [s.id for s in springs.sub_springs]
    monkeypatch.setattr(holders_mod, "MAX_JOINING_PLATES", 0)
    apart = build(shape, springs, plates=plates)
    assert len(apart.groups(strips)) == 2
    assert len(apart.plates) == 4
    monkeypatch.undo()
    joined = build(shape, springs, plates=plates)
    st = check_structure(joined, springs, strip_thickness=PROFILE.thickness_mm)
    assert st.connected, st.components
    assert len(joined.plates) == 5
    extra = joined.plates[-1]
    assert any(np.allclose(extra.origin[:2], joined.axis_of(s)) for s in ("S1", "S2"))
    assert set(extra.spring_ids) == {"S1", "S2"}  # it holds both hills
    assert joined.supported


def test_plates_given_without_auto_are_left_as_they_are():
    shape, springs = two_hills_case()
    plates = {"angles": [0.0, 90.0], "centre": [0.0, 45.0],
              "springs": {"S1": [90.0, 30.0], "S2": [90.0, 30.0]}, "auto": False}
    hold = build(shape, springs, plates=plates)
    assert len(hold.plates) == 4
    assert len(hold.groups([s.id for s in springs.sub_springs])) == 2


def knob_case(solid_union):
    """A drum with a knob on top 50 mm off its axis; one spring winds the drum and then
    the knob (a sub-spring whose windings do not go round the spring's axis)."""
    drum = trimesh.creation.cylinder(radius=40.0, height=60.0, sections=96)
    drum.apply_translation((0, 0, 30.0))
    knob = trimesh.creation.cylinder(radius=12.0, height=44.0, sections=64)
    knob.apply_translation((50.0, 0, 78.0))
    subs = (helix(38.0, 5.0, 55.0, 8.0, sid="S1.1"),
            helix(10.0, 64.0, 96.0, 8.0, center=(50.0, 0.0), sid="S1.2"))
    springs = SpringSet(springs=(Spring(id="S1", sub_springs=subs, axis_xy=np.array([0.0, 0.0])),),
                        d=3.0, g=0.5, h=8.0, a_min=0.2)
    return mesh_shape(solid_union(drum, knob)), springs


def test_a_sub_spring_off_its_springs_axis_is_held_by_plates_through_its_own_middle(
        solid_union, monkeypatch):
    """Plates through a spring's axis cross a knob 50 mm off it within ±12° only, so no two
    of them (20° apart at least) can hold its sub-spring twice per turn (cow's head at
    K = 4 was left apart: the plan failed). Its windings' own middle gets plates too."""
    from springcam.cam import holders as H

    shape, springs = knob_case(solid_union)
    centres = H.winding_centres(springs, {"S1": np.zeros(2)})
    assert np.allclose(centres["S1.1"], 0.0)
    assert np.allclose(centres["S1.2"], (50.0, 0.0), atol=0.5)
    hold = build(shape, springs)
    assert all(s.ok for s in hold.supports)
    assert len(hold.groups(["S1.1", "S1.2"])) == 1
    monkeypatch.setattr(H, "winding_centres", lambda springs, axes: {
        sub.id: np.asarray(axes[sp.id]) for sp in springs.springs for sub in sp.sub_springs})
    before = build(shape, springs)
    assert not all(s.ok for s in before.supports)
