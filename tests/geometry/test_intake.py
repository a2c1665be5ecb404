import numpy as np
import pytest
import trimesh

from springcam.errors import GeometryError, InputError
from springcam.export.report import working_copy_summary
from springcam.geometry import intake


def closed_one_body(mesh) -> bool:
    t = trimesh.Trimesh(mesh.vertices, mesh.faces, process=False)
    return t.is_watertight and t.is_winding_consistent and len(t.split(only_watertight=False)) == 1


def volume(mesh) -> float:
    return trimesh.Trimesh(mesh.vertices, mesh.faces, process=False).volume


def write_obj(path, vertices, faces):
    lines = [f"v {x} {y} {z}" for x, y, z in vertices]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in faces]
    path.write_text("\n".join(lines) + "\n")
    return path


# ---------------------------------------------------------------- refusals


def test_missing_file(tmp_path):
    with pytest.raises(InputError, match="not found"):
        intake.load_mesh(tmp_path / "nope.obj")


def test_folder_and_unknown_format(tmp_path):
    with pytest.raises(InputError, match="folder"):
        intake.load_mesh(tmp_path)
    p = tmp_path / "points.xyz"
    p.write_text("0 0 0\n")
    with pytest.raises(InputError, match="unknown mesh format"):
        intake.load_mesh(p)


@pytest.mark.parametrize("suffix", [".obj", ".stl", ".ply", ".off", ".glb", ".3mf"])
def test_garbage_bytes(tmp_path, suffix):
    p = tmp_path / f"garbage{suffix}"
    p.write_bytes(np.random.default_rng(3).bytes(4096))
    with pytest.raises(InputError) as exc:
        intake.load_mesh(p)
    assert "\n" not in str(exc.value)


def test_empty_file(tmp_path):
    p = tmp_path / "empty.stl"
    p.write_bytes(b"")
    with pytest.raises(InputError, match="no triangles"):
        intake.load_mesh(p)


def test_nan_coordinates(tmp_path):
    box = trimesh.creation.box()
    v = box.vertices.copy()
    v[3, 1] = np.nan
    with pytest.raises(InputError, match="NaN"):
        intake.load_mesh(write_obj(tmp_path / "nan.obj", v, box.faces))
    v[3, 1] = np.inf
    with pytest.raises(InputError, match="NaN or infinite"):
        intake.repair_mesh(v, box.faces)


@pytest.mark.parametrize("name", ["woody.obj", "alligator.obj"])
def test_flat_meshes_are_refused(meshes_dir, name):
    with pytest.raises(GeometryError, match="flat") as exc:
        intake.load_mesh(meshes_dir / name)
    assert "\n" not in str(exc.value)
    with pytest.raises(GeometryError, match="flat"):
        intake.load_mesh(meshes_dir / name, solidify=64)


def test_two_disjoint_boxes(tmp_path):
    a = trimesh.creation.box(extents=(1, 1, 1))
    b = trimesh.creation.box(extents=(2, 2, 2))
    b.apply_translation((5, 0, 0))
    both = trimesh.util.concatenate([a, b])
    p = tmp_path / "two.stl"
    both.export(p)
    with pytest.raises(GeometryError, match="2 separate bodies.*--largest-body"):
        intake.load_mesh(p)
    kept = intake.load_mesh(p, largest_body=True)
    assert closed_one_body(kept) and volume(kept) == pytest.approx(8.0)
    assert any("largest of 2 bodies" in r for r in kept.repairs)


def test_overlapping_boxes_are_united(tmp_path):
    a = trimesh.creation.box(extents=(2, 2, 2))
    b = trimesh.creation.box(extents=(2, 2, 2))
    b.apply_translation((1, 0, 0))
    p = tmp_path / "overlap.obj"
    trimesh.util.concatenate([a, b]).export(p)
    m = intake.load_mesh(p)
    assert closed_one_body(m) and volume(m) == pytest.approx(12.0, rel=1e-5)
    assert any("united 2" in r for r in m.repairs)


def test_open_tube_is_refused_with_the_hole_size(tmp_path):
    tube = trimesh.creation.cylinder(radius=1.0, height=1.0, sections=32)
    side = np.abs(tube.face_normals[:, 2]) < 0.5
    tube.update_faces(side)
    tube.remove_unreferenced_vertices()
    p = tmp_path / "tube.ply"
    tube.export(p)
    with pytest.raises(GeometryError, match=r"open after repair: 2 boundary loops.*largest hole spans 2"):
        intake.load_mesh(p)


def test_teapot_is_refused_then_solidified(meshes_dir):
    with pytest.raises(GeometryError, match="open after repair.*--solidify"):
        intake.load_mesh(meshes_dir / "teapot.obj")
    m = intake.load_mesh(meshes_dir / "teapot.obj", solidify=48)
    assert closed_one_body(m) and volume(m) > 0
    assert any("solidified at 48 voxels" in r for r in m.repairs)
    with pytest.raises(InputError, match="resolution"):
        intake.load_mesh(meshes_dir / "teapot.obj", solidify=2)


# ---------------------------------------------------------------- repairs


def test_spot_is_one_closed_body_after_merging(meshes_dir):
    raw = trimesh.load(meshes_dir / "spot.obj", process=False, force="mesh")
    assert len(raw.split(only_watertight=False)) > 1  # UV seams split it
    m = intake.load_mesh(meshes_dir / "spot.obj")
    assert closed_one_body(m) and volume(m) > 0
    # trimesh's reader splits the vertices at UV seams, intake's OBJ reader does not (it
    # reads positions only); through trimesh the merge is what joins the bodies again
    v, f, repairs = intake.repair_mesh(raw.vertices, raw.faces)
    assert any("merged" in r and "texture" in r for r in repairs)
    assert len(f) == len(m.faces) and len(v) == len(m.vertices)


def test_bunny_is_closed_after_filling_its_holes(meshes_dir):
    m = intake.load_mesh(meshes_dir / "stanford-bunny.obj")
    assert closed_one_body(m) and volume(m) > 0
    assert intake.edge_counts(m.faces) == (0, 0)
    assert any("filled 5 small holes" in r for r in m.repairs)
    assert len(m.faces) > 69_451  # only triangles were added


def test_suzanne_eyes_are_united_with_the_head(meshes_dir):
    m = intake.load_mesh(meshes_dir / "suzanne.obj")
    assert closed_one_body(m)
    assert any("united" in r for r in m.repairs)


def test_clean_meshes_need_no_repairs(meshes_dir):
    m = intake.load_mesh(meshes_dir / "cow.obj")
    assert m.repairs == () and closed_one_body(m)


def test_inside_out_mesh_is_turned_outward(tmp_path):
    box = trimesh.creation.box(extents=(1, 2, 3))
    p = write_obj(tmp_path / "inverted.obj", box.vertices, box.faces[:, ::-1])
    m = intake.load_mesh(p)
    assert volume(m) == pytest.approx(6.0)
    assert any("reoriented" in r or "flipped" in r for r in m.repairs)


def test_degenerate_and_duplicate_faces_are_dropped():
    box = trimesh.creation.box()
    faces = np.vstack([box.faces, box.faces[:2], [[0, 0, 1]]])
    v, f, repairs = intake.repair_mesh(box.vertices, faces)
    assert len(f) == 12
    assert any("duplicate" in r for r in repairs) and any("degenerate" in r for r in repairs)


def test_non_convex_hole_is_filled_flat():
    # an L-shaped prism (with collinear points on its edges) without its top face
    import shapely

    outline = shapely.Polygon([(0, 0), (1, 0), (2, 0), (2, 1), (1, 1), (1, 2), (0, 2), (0, 1)])
    prism = trimesh.creation.extrude_polygon(outline, 1.0)
    prism.update_faces(prism.face_normals[:, 2] < 0.9)
    prism.remove_unreferenced_vertices()
    (loop,) = intake.boundary_loops(prism.faces)
    assert len(loop) == 8
    v, f, repairs = intake.repair_mesh(prism.vertices, prism.faces, hole_fraction=1.0)
    assert intake.edge_counts(f) == (0, 0)
    assert len(v) == len(prism.vertices)  # ear clipping, no added centre
    assert trimesh.Trimesh(v, f, process=False).volume == pytest.approx(3.0)
    assert any("filled 1 small holes" in r for r in repairs)


def test_triangulate_loop_keeps_orientation_and_area():
    # an L in the plane z = x (tilted), counter-clockwise seen from its normal
    l2 = np.array([[0, 0], [2, 0], [2, 1], [1, 1], [1, 2], [0, 2]], dtype=float)
    pts = np.column_stack([l2[:, 0], l2[:, 1], l2[:, 0]])
    tris, centre = intake.triangulate_loop(pts)
    assert not centre and len(tris) == 4
    cross = np.cross(pts[tris[:, 1]] - pts[tris[:, 0]], pts[tris[:, 2]] - pts[tris[:, 0]])
    normal = np.array([-1.0, 0.0, 1.0]) / np.sqrt(2)
    assert (cross @ normal > 0).all()  # same orientation as the loop
    assert 0.5 * np.linalg.norm(cross, axis=1).sum() == pytest.approx(3.0 * np.sqrt(2))


@pytest.mark.parametrize("suffix", [".obj", ".stl", ".ply", ".off", ".glb", ".3mf"])
def test_formats(shape_file, suffix):
    m = intake.load_mesh(shape_file("cone", suffix))
    assert closed_one_body(m)
    assert volume(m) == pytest.approx(trimesh.Trimesh(*_cone()).volume, rel=1e-4)


def _cone():
    from springcam.geometry import shapes

    c = shapes.cone()
    return c.vertices, c.faces


def test_gltf_with_its_buffers(tmp_path, shape):
    from trimesh.exchange.gltf import export_gltf

    for name, data in export_gltf(trimesh.Scene(shape("cone"))).items():
        (tmp_path / name).write_bytes(data)
    m = intake.load_mesh(tmp_path / "model.gltf")
    assert closed_one_body(m)


def _write_obj(path, v, f):
    lines = ["v " + " ".join(repr(float(c)) for c in p) for p in v]
    lines += ["f " + " ".join(str(int(i) + 1) for i in t) for t in f]
    path.write_text("\n".join(lines) + "\n")
    return path


@pytest.mark.parametrize("scale,offset", [(1e30, 0.0), (1e-30, 0.0), (1e300, 0.0),
                                          (1e-310, 0.0), (1.0, 1e9), (1e8, 0.0)])
def test_absurd_magnitudes_are_rescaled_to_the_same_shape(tmp_path, scale, offset):
    """A sphere at 1e30 (or 1e-30, or far from the origin) is the same sphere: rescaled by a
    power of two, it repairs like the unit sphere, and ``unit`` maps it back to the file."""
    sphere = trimesh.creation.icosphere(subdivisions=2)
    v = np.asarray(sphere.vertices) * scale + offset
    path = _write_obj(tmp_path / "s.obj", v, sphere.faces)
    mesh = intake.load_mesh(path)
    assert len(mesh.faces) == len(sphere.faces) and len(mesh.vertices) == len(sphere.vertices)
    assert any("rescaled by 2^" in r for r in mesh.repairs)
    assert 50 <= np.ptp(mesh.vertices, axis=0).max() <= 200  # NORMAL_EXTENT within 2x
    assert np.log2(mesh.unit) == int(np.log2(mesh.unit))  # a power of two: exact
    back = np.sort(mesh.vertices * mesh.unit, axis=0)
    want = np.sort(v - 0.5 * (v.min(axis=0) + v.max(axis=0)), axis=0)
    assert np.allclose(back, want, rtol=1e-6, atol=1e-6 * np.ptp(v))
    volume = abs(intake._signed_volume(mesh.vertices, mesh.faces))  # in stored units
    assert volume == pytest.approx(sphere.volume * (scale / mesh.unit) ** 3, rel=1e-6)


def test_ordinary_magnitudes_are_left_alone(shape):
    v = np.asarray(shape("cone").vertices)
    out, unit, origin, note = intake.normalize_magnitude(v, shape("cone").faces)
    assert unit == 1.0 and note == "" and out is not None and np.array_equal(out, v)


@pytest.mark.parametrize("scale,offset,error,words", [
    (0.0, 3.0, GeometryError, "one point (extent 0)"),
    (1.5e308, 0.0, InputError, "more than float64 holds"),
    (0.01, 1e13, InputError, "lost in rounding; move the model to the origin"),
    (1e-321, 0.0, InputError, "lost in rounding; scale the model up"),
])
def test_hopeless_magnitudes_are_refused_with_the_reason(tmp_path, scale, offset, error, words):
    sphere = trimesh.creation.icosphere(subdivisions=1)
    path = _write_obj(tmp_path / "s.obj", np.asarray(sphere.vertices) * scale + offset,
                      sphere.faces)
    with pytest.raises(error, match=words.replace("(", r"\(").replace(")", r"\)")):
        intake.load_mesh(path)


def test_unused_far_vertices_do_not_count(tmp_path):
    """A stray unreferenced vertex at 1e30 neither rescales nor refuses a normal mesh."""
    box = trimesh.creation.box(extents=(10, 20, 30))
    v = np.vstack([box.vertices, [[1e30, 1e30, 1e30]]])
    mesh = intake.load_mesh(_write_obj(tmp_path / "b.obj", v, box.faces))
    assert mesh.unit == 1.0 and np.ptp(mesh.vertices, axis=0).tolist() == [10, 20, 30]


# ---------------------------------------------------------------- fast readers, working copy


def _triangles(vertices, faces):
    return np.asarray(vertices, dtype=np.float64)[np.asarray(faces)]


@pytest.mark.parametrize("suffix", [".stl", ".ply", ".obj"])
def test_fast_readers_agree_with_trimesh(tmp_path, meshes_dir, suffix):
    m = intake.load_mesh(meshes_dir / "cow.obj")
    p = tmp_path / f"cow{suffix}"
    trimesh.Trimesh(m.vertices, m.faces, process=False).export(p)
    fast = intake._read_fast(p, suffix)
    assert fast is not None  # the direct reader took it, not the trimesh fallback
    ref = trimesh.load(p, process=False, force="mesh")
    v, f = intake.read_mesh(p)
    assert len(f) == len(ref.faces) == len(m.faces)
    # same triangles in the same order (STL stores float32 corners)
    assert np.allclose(_triangles(v, f), _triangles(ref.vertices, ref.faces), atol=1e-5)
    rv, rf, _ = intake.repair_mesh(v, f)
    assert len(rf) == len(m.faces) and len(rv) == len(m.vertices)
    assert np.isclose(volume(intake.InputMesh(rv, rf)), volume(m), rtol=1e-5)


def test_other_layouts_go_through_trimesh(tmp_path):
    box = trimesh.creation.box()
    ascii_stl = tmp_path / "box.stl"
    ascii_stl.write_text(trimesh.exchange.stl.export_stl_ascii(box))
    quads = tmp_path / "quads.obj"
    quads.write_text("v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nv 0 0 1\nf 1 2 3 4\nf 1 2 5\nf 2 3 5\n"
                     "f 3 4 5\nf 4 1 5\n")
    ascii_ply = tmp_path / "box.ply"
    ascii_ply.write_bytes(trimesh.exchange.ply.export_ply(box, encoding="ascii"))
    tabs = tmp_path / "tabs.obj"  # one vertex line the plain "v " reader would miss
    tabs.write_text("v 0 0 0\nv\t1 0 0\nv 0 1 0\nv 0 0 1\nf 1 3 2\nf 1 2 4\nf 2 3 4\nf 3 1 4\n")
    assert intake._read_fast(tabs, ".obj") is None  # never indices off by the missed line
    for p, faces in ((ascii_stl, 12), (quads, 6), (ascii_ply, 12)):
        assert intake._read_fast(p, p.suffix) is None
        v, f = intake.read_mesh(p)
        assert len(f) == faces
    assert closed_one_body(intake.load_mesh(quads))


def test_big_mesh_gets_a_working_copy_at_the_budget(tmp_path):
    from springcam import pipeline

    sphere = trimesh.creation.icosphere(subdivisions=6)  # 81,920 faces
    sphere.apply_scale((2.0, 1.0, 0.7))
    sphere = sphere.subdivide()  # 327,680 faces, the same ellipsoid
    p = tmp_path / "ellipsoid.stl"
    sphere.export(p)
    stages = pipeline.Stages()
    mesh = pipeline.load(p, stages=stages)
    assert len(mesh.faces) == len(sphere.faces)  # the full input is kept ...
    work = mesh.work  # ... next to a working copy at the budget, closed, one body, outward
    assert 0.9 * intake.WORKING_FACES <= len(work.faces) <= intake.WORKING_FACES
    assert closed_one_body(work) and volume(work) > 0
    assert abs(volume(work) - volume(mesh)) < 0.01 * volume(mesh)
    assert np.allclose(np.ptp(work.vertices, axis=0), np.ptp(mesh.vertices, axis=0), rtol=0.01)
    assert {"intake", "intake: read", "intake: repair", "working copy"} <= set(stages.timings_s)
    # the sample lies on the full surface (the ellipsoid) and covers it by area
    s = mesh.sample
    assert s.shape == (intake.SAMPLE_POINTS, 3)
    r = np.sqrt((s[:, 0] / 2.0) ** 2 + s[:, 1] ** 2 + (s[:, 2] / 0.7) ** 2)
    assert np.abs(r - 1).max() < 2e-3
    assert abs(np.mean(s[:, 0] > 0) - 0.5) < 0.01
    summary = working_copy_summary(pipeline.Analysis(mesh, None, None, None, None))
    assert summary["decimated"] and summary["input_faces"] == len(sphere.faces)
    assert summary["faces"] == len(work.faces)
    assert f"{len(work.faces) / 1000:.3g}k faces of 328k" in summary["text"]
    # a mesh under the budget is its own working copy
    small = pipeline.load(_write(tmp_path, "small.stl"))
    assert small.working is None and small.work is small
    a = pipeline.Analysis(small, SimpleFrame(), None, None, None)
    assert a.reference_points.shape == (intake.SAMPLE_POINTS, 3)
    assert np.abs(np.linalg.norm(a.reference_points, axis=1) - 2.0).max() < 0.02


class SimpleFrame:
    """Spring frame stand-in: scale 2, no rotation."""

    def to_spring(self, p):
        return 2.0 * np.asarray(p)


def _write(tmp_path, name):
    p = tmp_path / name
    trimesh.creation.icosphere(subdivisions=3).export(p)
    return p


def test_working_copy_survives_folded_decimation(monkeypatch):
    """A decimation that folds faces over is cut open around them and filled again."""
    import fast_simplification

    sphere = trimesh.creation.icosphere(subdivisions=4)
    real = fast_simplification.simplify

    def folding(v, f, **kw):
        dv, df = real(v, f, **kw)
        df = df.copy()
        df[0] = df[0][::-1]  # one face wound against its neighbours
        return dv, df

    monkeypatch.setattr(fast_simplification, "simplify", folding)
    mesh = intake.working_copy(intake.InputMesh(sphere.vertices, sphere.faces), 1000)
    assert mesh.working is not None and closed_one_body(mesh.work)
    assert len(mesh.work.faces) < 1100
