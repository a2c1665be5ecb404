from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from springcam.errors import InputError
from springcam.geometry import axis as A
from springcam.geometry.model import InputMesh

MESHES = Path(__file__).resolve().parents[2].parent / "shared" / "meshes"


def as_input(mesh, rotation=None) -> InputMesh:
    v = np.asarray(mesh.vertices)
    if rotation is not None:
        v = v @ np.asarray(rotation).T
    return InputMesh(v, mesh.faces)


def angle_deg(a, b) -> float:
    """Angle between two axes up to sign."""
    c = abs(float(np.dot(a, b)) / (np.linalg.norm(a) * np.linalg.norm(b)))
    return float(np.degrees(np.arccos(min(c, 1.0))))


def test_fibonacci_hemisphere_is_even_and_upper():
    d = A.fibonacci_hemisphere(128)
    assert d.shape == (128, 3)
    assert np.allclose(np.linalg.norm(d, axis=1), 1.0) and (d[:, 2] > 0).all()
    cos = d @ d.T
    np.fill_diagonal(cos, -1)
    nearest = np.degrees(np.arccos(np.clip(cos.max(axis=1), -1, 1)))
    # every direction has a neighbour within ~1.5 spacings and none is a duplicate
    spacing = np.degrees(np.sqrt(2 * np.pi / 128))
    assert nearest.max() < 1.5 * spacing and nearest.min() > 0.3 * spacing


@pytest.mark.parametrize("axis", [(0, 0, 1), (0, 0, -1), (1, 0, 0), (0.3, -0.5, 0.8), (1e-9, 0, -1)])
def test_rotation_to_z(axis):
    a = np.asarray(axis, dtype=float)
    a /= np.linalg.norm(a)
    r = A.rotation_to_z(a)
    assert np.allclose(r @ r.T, np.eye(3)) and np.linalg.det(r) == pytest.approx(1.0)
    assert np.allclose(r @ a, (0, 0, 1), atol=1e-9)


def test_spring_frame(shape):
    mesh = as_input(shape("hourglass"))
    axis = np.array([0.2, -0.4, 0.9])
    frame = A.spring_frame(mesh, axis, height_mm=150.0)
    p = frame.to_spring(mesh.vertices)
    assert p[:, 2].min() == pytest.approx(0.0, abs=1e-9)
    assert p[:, 2].max() == pytest.approx(150.0)
    lo, hi = p[:, :2].min(axis=0), p[:, :2].max(axis=0)
    assert np.allclose(lo + hi, 0.0, atol=1e-9)  # bbox centred on the axis
    assert np.allclose(frame.to_input(p), mesh.vertices, atol=1e-9)
    assert np.allclose(frame.rotation @ (axis / np.linalg.norm(axis)), (0, 0, 1))
    # lengths scale uniformly, orientation is kept (a rotation, not a reflection)
    assert np.linalg.det(frame.rotation) == pytest.approx(1.0)
    with pytest.raises(InputError):
        A.spring_frame(mesh, (0, 0, 0))
    with pytest.raises(InputError):
        A.spring_frame(mesh, (0, 0, 1), height_mm=-1)


def test_parse_axis():
    assert np.allclose(A.parse_axis("0,0,2"), (0, 0, 1))
    assert np.allclose(A.parse_axis("-y"), (0, -1, 0))
    assert np.allclose(A.parse_axis(" 1, 1, 0 "), np.array([1, 1, 0]) / np.sqrt(2))
    assert np.allclose(A.parse_axis([0, 3, 4]), (0, 0.6, 0.8))
    for bad in ("", "1,2", "a,b,c", "0,0,0", "nan,0,1", [1, 2]):
        with pytest.raises(InputError):
            A.parse_axis(bad)


def test_slab_heights_match_the_layering():
    h = A.slab_heights(0.0, 100.0, 4)
    assert np.allclose(h, [12.5, 37.5, 62.5, 87.5])
    layering = pytest.importorskip("springcam.geometry.layering")
    if hasattr(layering, "slice_heights"):
        assert np.allclose(layering.slice_heights(3.0, 50.0, 17), A.slab_heights(3.0, 50.0, 17))


def test_coarse_layers_of_a_cone_are_a_chain(shape):
    mesh = as_input(shape("cone"))
    sm = A.scoring_mesh(mesh.vertices, mesh.faces, max_faces=10**9)
    layers = A.coarse_layers(sm, (0, 0, 1), slices=30)
    assert len(layers.weights) == 31
    assert layers.pairs.tolist() == [[i, i + 1] for i in range(30)] or sorted(
        layers.layer_slab[layers.pairs].tolist()
    ) == [[i, i + 1] for i in range(30)]
    assert (layers.weights > 0).all()  # the side faces up everywhere (caps left out)
    assert layers.cap_credit > 0


def test_coarse_layers_follow_the_topology(shape):
    # two hills on a slab: above the slab each slab of the hills has two layers
    mesh = as_input(shape("two_hills"))
    sm = A.scoring_mesh(mesh.vertices, mesh.faces)
    layers = A.coarse_layers(sm, (0, 0, 1), slices=30)
    per_slab = np.bincount(layers.layer_slab)
    assert per_slab.max() == 2 and per_slab[-2] == 2
    assert len(layers.pairs) == len(layers.weights) - 1  # a tree


def test_axis_of_a_cone_is_z(shape):
    choice = A.search_axis(as_input(shape("cone")), directions=64)
    assert angle_deg(choice.best.axis, (0, 0, 1)) < 1.0
    assert choice.best.switches == 0
    assert choice.directions_tried >= 64
    assert all(c.mismatch >= choice.best.mismatch for c in choice.runner_ups)
    for c in choice.runner_ups:
        assert angle_deg(c.axis, choice.best.axis) >= A.DISTINCT_DEG - 1e-6


def test_axis_of_a_rotated_elongated_shape_is_found(shape):
    # an hourglass twice as tall as wide, turned arbitrarily: its axis wins clearly
    rot = Rotation.from_euler("xyz", [37, -21, 64], degrees=True).as_matrix()
    mesh = as_input(shape("hourglass", height=160.0, radius=40.0, waist=16.0), rot)
    choice = A.search_axis(mesh, directions=100)
    assert angle_deg(choice.best.axis, rot @ (0, 0, 1)) < 3.0
    assert choice.best.axis[2] >= 0  # upper hemisphere
    assert choice.best.switches == 1


def test_directions_scored_by_forked_workers_choose_what_one_process_chooses(shape, monkeypatch):
    """The search scored batch by batch on two cores (seeds, then every start's ring of
    one radius) picks the same axis and runner-ups, in the same order, as one process
    walking each start's rings in turn."""
    from springcam import forked

    rot = Rotation.from_euler("xyz", [37, -21, 64], degrees=True).as_matrix()
    mesh = as_input(shape("hourglass", height=160.0, radius=40.0, waist=16.0), rot)
    monkeypatch.setenv(forked.JOBS_ENV, "1")
    alone = A.search_axis(mesh, directions=48)
    monkeypatch.delenv(forked.JOBS_ENV)
    monkeypatch.setattr(forked, "cores", lambda: 2)
    monkeypatch.setattr(A, "FORK_FACES", 0)
    spread = A.search_axis(mesh, directions=48)
    assert spread.directions_tried == alone.directions_tried
    for a, b in zip((spread.best,) + spread.runner_ups, (alone.best,) + alone.runner_ups,
                    strict=True):
        assert np.array_equal(a.axis, b.axis) and a.mismatch == b.mismatch


def test_search_axis_validates():
    box = InputMesh(*_box())
    with pytest.raises(InputError):
        A.search_axis(box, cones=0)
    with pytest.raises(InputError):
        A.search_axis(box, slices=0)


def _box():
    import trimesh

    b = trimesh.creation.box(extents=(1, 2, 3))
    return b.vertices, b.faces


@pytest.mark.slow
def test_bunny_axis_search(meshes_dir):
    # its time is measured in benchmarks/bench_geometry.py, not asserted here
    from springcam.geometry.intake import load_mesh

    mesh = load_mesh(meshes_dir / "stanford-bunny.obj")
    choice = A.search_axis(mesh, directions=100)
    assert choice.directions_tried >= 100
    # the score ranks (slope deficit + part price); the mismatch of its best is still
    # strongly negative: most of the surface faces along its cone
    assert -1.0 <= choice.best.mismatch < -0.25
    assert all(choice.best.score <= c.score for c in choice.runner_ups)


@pytest.mark.parametrize("name", ["vase", "cone", "hourglass"])
def test_upright_shapes_of_revolution_stand_upright(name):
    """Mismatch alone would tilt a vase; slope deficit + part price keeps it upright."""
    from springcam.geometry import axis as axis_mod
    from springcam.geometry.model import InputMesh
    from springcam.geometry.shapes import CATALOGUE

    m = CATALOGUE[name]()
    mesh = InputMesh(vertices=m.vertices, faces=m.faces)
    choice = axis_mod.search_axis(mesh, directions=100)
    assert abs(choice.best.axis[2]) > 0.99
    sm = axis_mod.scoring_mesh(mesh.vertices, mesh.faces)
    tried = [axis_mod.score_direction(sm, d) for d in axis_mod.fibonacci_hemisphere(100)]
    by_mismatch = min(tried, key=lambda c: c.mismatch)
    assert by_mismatch.score > choice.best.score
    # the score is the slope deficit plus the part price
    layers = axis_mod.coarse_layers(sm, choice.best.axis, slices=30)
    f, _, _ = axis_mod.seg.solve(layers.weights, layers.pairs, cones=4)
    deficit = axis_mod.slope_deficit(sm, choice.best.axis, layers, f, a_min=axis_mod.A_MIN)
    assert choice.best.score == pytest.approx(
        deficit + axis_mod.PART_WEIGHT * (choice.best.parts - 1)
    )


def test_principal_axes_do_not_depend_on_the_triangulation():
    """Area-weighted: refining one side of a box (many vertices there) moves no axis."""
    import trimesh

    box = trimesh.creation.box(extents=(1.0, 2.0, 3.0))
    fine = box
    for _ in range(4):
        side = np.flatnonzero(fine.triangles_center[:, 0] > 0.49)
        fine = fine.subdivide(face_index=side)
    for mesh in (box, fine):
        axes = A.principal_axes(mesh.vertices, mesh.faces)
        assert np.allclose(np.abs(axes), np.eye(3)[[2, 1, 0]], atol=1e-6)


@pytest.mark.parametrize("name", ["branch", "two_hills"])
def test_scores_do_not_depend_on_the_triangulation(name):
    """A direction's layers, and so its part count, come from the shape: a mesh and its
    subdivision (the same surface) score alike, so the search picks the same axis."""
    import trimesh

    from springcam.geometry.shapes import CATALOGUE

    m = CATALOGUE[name]()
    sub = trimesh.Trimesh(m.vertices, m.faces, process=False).subdivide()
    a = A.scoring_mesh(m.vertices, m.faces)
    b = A.scoring_mesh(sub.vertices, sub.faces)
    dirs = A.fibonacci_hemisphere(24)
    ca = [A.score_direction(a, d) for d in dirs]
    cb = [A.score_direction(b, d) for d in dirs]
    # each face's weight is split among its slabs by exact area, so the layers' weights
    # (and parts) are the surface's, not the triangulation's
    assert [x.parts for x in ca] == [y.parts for y in cb]
    assert np.allclose([x.score for x in ca], [y.score for y in cb], atol=1e-9)
    best_a = A.search_axis(as_input(m), directions=48).best
    best_b = A.search_axis(InputMesh(sub.vertices, sub.faces), directions=48).best
    assert angle_deg(best_a.axis, best_b.axis) < 3.0 and best_a.parts == best_b.parts
