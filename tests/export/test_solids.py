"""Holder solids (STEP/STL), the assembly model (GLB) and the assembly check."""

from __future__ import annotations

import importlib.util
import os
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import trimesh
from shapely.geometry import box

from springcam.errors import GeometryError
from springcam.export import solids

_spec = importlib.util.spec_from_file_location(
    "_holder_cases", Path(__file__).resolve().parents[1] / "cam" / "test_holders.py"
)
cases = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(cases)


@pytest.fixture(scope="module")
def cone():
    shape, springs = cases.cone_case()
    return shape, springs, cases.build(shape, springs)


def _unnotched(holders, shape):
    """The same plates without indents (and without slots): a deliberately wrong assembly."""
    import trimesh as tm

    from springcam.cam.holders import cross_section

    mesh = tm.Trimesh(shape.vertices, shape.layered.faces, process=False)
    pieces = []
    for p in holders.pieces:
        section = cross_section(mesh, p.placement.origin[:2], p.placement.direction[:2])
        pieces.append(replace(p, polygon=section))
    return replace(holders, pieces=tuple(pieces))


def test_strip_mesh_is_a_closed_ribbon_of_width_d_and_thickness_t(cone):
    _, springs, _ = cone
    sub = springs.sub_springs[0]
    mesh = solids.strip_mesh(sub, d=3.0, thickness=3.0)
    assert mesh.is_watertight and mesh.volume > 0
    # inner edge d inside the curve (towards the axis), ±t/2 about the curve's z
    r_curve = np.linalg.norm(sub.flat, axis=1)
    r_mesh = np.linalg.norm(mesh.vertices[:, :2], axis=1).reshape(-1, 4)
    assert np.allclose(r_mesh[:, 0], r_curve) and np.allclose(r_mesh[:, 3], r_curve)
    assert np.allclose(r_mesh[:, 1], r_curve - 3.0, atol=0.01)
    dz = mesh.vertices[:, 2].reshape(-1, 4) - sub.points[:, 2:3]
    assert np.allclose(dz[:, [0, 1]], -1.5) and np.allclose(dz[:, [2, 3]], 1.5)
    # volume ≈ d · t · (length of the curve's middle line)
    mid = sub.points[:, :2] * ((r_curve - 1.5) / r_curve)[:, None]
    mid_len = np.linalg.norm(np.diff(np.column_stack([mid, sub.points[:, 2]]), axis=0),
                             axis=1).sum()
    assert np.isclose(mesh.volume, 9.0 * mid_len, rtol=0.01)


def test_holder_mesh_volume_is_area_times_thickness(cone):
    _, _, holders = cone
    for piece in holders.pieces:
        mesh = solids.holder_mesh(piece, thickness=holders.thickness)
        assert mesh.is_watertight
        assert np.isclose(mesh.volume, piece.polygon.area * holders.thickness, rtol=1e-4)
        # the mid-plane of the mesh is the plate's plane
        w = piece.placement.to_plate(mesh.vertices)[:, 2]
        assert np.isclose(w.min(), -holders.thickness / 2, atol=1e-3)
        assert np.isclose(w.max(), holders.thickness / 2, atol=1e-3)


def test_assembly_check_passes_a_correct_assembly(cone):
    _, springs, holders = cone
    report = solids.assembly_check(holders, springs)
    assert report.ok
    assert report.pairs_checked >= len(holders.pieces) + 1  # strip × pieces + plate pair
    assert report.worst is None or report.worst.depth_mm <= solids.ASSEMBLY_TOLERANCE_MM
    # the interlocking plates do not overlap at all
    assert not [o for o in report.overlaps if o.kind == "holder-holder"]
    d = report.to_dict()
    assert d["ok"] is True and d["failures"] == []


def test_assembly_check_flags_missing_notches_and_slots(cone):
    shape, springs, holders = cone
    wrong = _unnotched(holders, shape)
    report = solids.assembly_check(wrong, springs)
    assert not report.ok
    kinds = {o.kind for o in report.failures()}
    assert kinds == {"strip-holder", "holder-holder"}
    strip_hits = [o for o in report.failures() if o.kind == "strip-holder"]
    # every plate collides with the strip at each of its crossings: d × t × T blocks
    assert {o.b for o in strip_hits} == {p.id for p in holders.pieces}
    n_crossings = len(holders.contacts)
    assert sum(o.volume_mm3 for o in strip_hits) > 0.5 * n_crossings * 3.0 * 3.0 * 3.0
    assert report.worst.depth_mm > 0.5


def test_assembly_check_flags_a_single_missing_notch(cone):
    _, springs, holders = cone
    piece = holders.pieces[0]
    n = piece.notches[len(piece.notches) // 2]
    plug = box(*sorted((n.u, n.u + n.inward * n.depth))[:1], n.z - n.height / 2,
               *sorted((n.u, n.u + n.inward * n.depth))[1:], n.z + n.height / 2)
    filled = replace(piece, polygon=piece.polygon.union(plug))
    wrong = replace(holders, pieces=(filled, *holders.pieces[1:]))
    report = solids.assembly_check(wrong, springs)
    assert not report.ok
    (fail,) = report.failures()
    assert fail.a == "S1.1" and fail.b == piece.id and fail.depth_mm > 0.5


def test_glb_has_one_node_per_part(cone, tmp_path):
    _, springs, holders = cone
    path = solids.write_assembly_glb(holders, springs, tmp_path / "assembly.glb")
    scene = trimesh.load(path)
    names = set(scene.graph.nodes_geometry)
    expected = {s.id for s in springs.sub_springs} | {p.id for p in holders.pieces}
    assert names == expected
    assert len(scene.geometry) == len(expected)
    assert [p.name for p in tmp_path.iterdir()] == ["assembly.glb"]


def test_ten_part_assembly_check():
    shape, springs = cases.ten_part_case()
    holders = cases.build(shape, springs)
    report = solids.assembly_check(holders, springs)
    assert report.ok, report.to_dict()


@pytest.mark.slow
def test_step_reimports_and_stl_is_watertight(cone, tmp_path):
    import build123d as bd

    _, _, holders = cone
    out = solids.write_holder_files(holders, tmp_path / "holders.step", tmp_path / "holders.stl")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["holders.step", "holders.stl"]
    expected = sum(p.polygon.area for p in holders.pieces) * holders.thickness
    back = bd.import_step(out["step"])
    assert len(back.solids()) == len(holders.pieces)
    assert np.isclose(back.volume, expected, rtol=1e-6)
    # placed in the spring frame: same centre of mass as the (independent) plate meshes
    meshes = [solids.holder_mesh(p) for p in holders.pieces]
    vols = np.array([m.volume for m in meshes])
    centre = np.sum([m.center_mass * v for m, v in zip(meshes, vols, strict=True)], axis=0)
    c = back.center(bd.CenterOf.MASS)
    assert np.allclose([c.X, c.Y, c.Z], centre / vols.sum(), atol=1e-3)
    stl = trimesh.load(out["stl"])
    assert stl.is_watertight
    assert np.isclose(stl.volume, expected, rtol=1e-3)


@pytest.mark.slow
def test_ring_holders_export_all_pieces(tmp_path):
    import build123d as bd

    shape, springs = cases.ring_case()
    holders = cases.build(shape, springs)
    out = solids.write_holder_files(holders, tmp_path / "holders.step")
    back = bd.import_step(out["step"])
    assert len(back.solids()) == len(holders.pieces) == 4


@pytest.mark.slow
def test_export_solids_writes_three_files_and_the_check(tmp_path):
    shape, springs = cases.cone_case()
    holders = cases.build(shape, springs)
    info = solids.export_solids(holders, springs, tmp_path)
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(info["files"])
    assert info["assembly_check"]["ok"] is True
    assert set(info["timings_s"]) == {"holders.step+stl", "assembly.glb", "assembly check"}


def _glb_json(path) -> dict:
    """The JSON chunk of a binary glTF (header, then chunk length + type 'JSON')."""
    import json
    import struct

    data = Path(path).read_bytes()
    magic, version, length = struct.unpack_from("<4sII", data, 0)
    assert magic == b"glTF" and version == 2 and length == len(data)
    chunk_len, chunk_type = struct.unpack_from("<I4s", data, 12)
    assert chunk_type == b"JSON"
    return json.loads(data[20:20 + chunk_len])


def test_glb_is_in_metres_with_y_up(cone, tmp_path):
    """glTF is metres, Y up: the vase stands on +Y at H/1000, and nothing is mirrored."""
    _, springs, holders = cone
    path = solids.write_assembly_glb(holders, springs, tmp_path / "assembly.glb")
    gltf = _glb_json(path)
    lo, hi = np.full(3, np.inf), np.full(3, -np.inf)
    for mesh in gltf["meshes"]:
        for prim in mesh["primitives"]:
            acc = gltf["accessors"][prim["attributes"]["POSITION"]]
            lo, hi = np.minimum(lo, acc["min"]), np.maximum(hi, acc["max"])
    nodes = [n for n in gltf["nodes"] if "matrix" in n or "scale" in n or "rotation" in n]
    for n in nodes:  # no node may undo or repeat the frame change
        assert np.allclose(n.get("matrix", np.eye(4).ravel()), np.eye(4).ravel())
        assert n.get("scale", [1, 1, 1]) == [1, 1, 1]
    mm = np.vstack([m.vertices for _, _, m in solids.assembly_meshes(holders, springs)])
    mlo, mhi = mm.min(axis=0), mm.max(axis=0)
    H = mhi[2] - mlo[2]
    assert H > 10  # a real assembly in mm
    assert hi[1] - lo[1] == pytest.approx(H / 1000, rel=1e-4)  # height along +Y, metres
    assert lo[1] == pytest.approx(mlo[2] / 1000, abs=1e-6)
    assert [lo[0], hi[0]] == pytest.approx([mlo[0] / 1000, mhi[0] / 1000], abs=1e-6)
    assert [lo[2], hi[2]] == pytest.approx([-mhi[1] / 1000, -mlo[1] / 1000], abs=1e-6)
    scene = trimesh.load(path)
    for mesh in scene.geometry.values():  # a rotation, not a mirror: solids keep volume > 0
        if mesh.is_watertight:
            assert mesh.volume > 0


def _step_worker(monkeypatch):
    """A ready STEP worker (``forked.Warm`` with ``load_occ``), as a plan starts one."""
    from springcam import forked

    monkeypatch.setattr(forked, "cores", lambda: 2)
    return forked.Warm(solids.load_occ)


def test_the_step_from_a_ready_worker_is_the_step_written_here(cone, tmp_path, monkeypatch):
    """holders.step written by a worker that got OCCT ready before it had the holders
    (``write_step_beside``) is the one written here."""
    import build123d as bd

    _, _, holders = cone

    writer = _step_worker(monkeypatch)
    assert writer.pid is not None and writer.pid != os.getpid()
    writer.submit(solids.write_step_beside, holders, tmp_path / "holders.step")
    solids.write_holder_step(holders, tmp_path / "here.step")
    path = writer.result()
    assert path == tmp_path / "holders.step"
    writer.cancel()  # after the result: nothing left to stop
    back, here = bd.import_step(path), bd.import_step(tmp_path / "here.step")
    assert len(back.solids()) == len(here.solids()) == len(holders.pieces)
    assert np.isclose(back.volume, here.volume, rtol=1e-9)
    expected = sum(p.polygon.area for p in holders.pieces) * holders.thickness
    assert np.isclose(back.volume, expected, rtol=1e-6)
    text = path.read_text()  # an assembly "holders" with one part per piece, named by its id
    assert "PRODUCT('holders'" in text and "SI_UNIT(.MILLI.,.METRE.)" in text
    assert all(f"PRODUCT('{p.id}'" in text for p in holders.pieces)
    assert text.count("NEXT_ASSEMBLY_USAGE_OCCURRENCE") == len(holders.pieces)
    assert all(s.is_valid for s in back.solids())


def test_a_failing_step_export_says_why(cone, tmp_path, monkeypatch):
    _, _, holders = cone
    taken = tmp_path / "holders.step"  # a folder with something in it: no file goes there
    taken.mkdir()
    (taken / "keep").write_text("")
    writer = _step_worker(monkeypatch).submit(solids.write_step_beside, holders, taken)
    with pytest.raises(GeometryError, match="^holders.step: STEP export of the holders failed: "):
        writer.result()


def test_a_cancelled_writer_leaves_nothing(cone, tmp_path, monkeypatch):
    _, _, holders = cone
    writer = _step_worker(monkeypatch)
    pid = writer.pid
    writer.submit(solids.write_step_beside, holders, tmp_path / "holders.step")
    job = writer._file
    writer.cancel()
    with pytest.raises(ProcessLookupError):  # ended and reaped
        os.kill(pid, 0)
    assert not (tmp_path / "holders.step").exists() and not os.path.exists(job)


def test_the_stl_holds_every_piece_closed(cone, tmp_path):
    _, _, holders = cone
    path = solids.write_holder_stl(holders, tmp_path / "holders.stl")
    mesh = trimesh.load(path)
    bodies = mesh.split(only_watertight=False)
    assert len(bodies) == len(holders.pieces) and all(b.is_watertight for b in bodies)
    expected = sum(p.polygon.area for p in holders.pieces) * holders.thickness
    assert np.isclose(mesh.volume, expected, rtol=1e-6)
