"""Layered remesh: invariants on generated shapes and real meshes, known answers, checks."""

from __future__ import annotations

import dataclasses
from functools import cache
from pathlib import Path

import numpy as np
import pytest
import trimesh

from springcam.errors import GeometryError
from springcam.geometry import shapes
from springcam.geometry.layering import (
    check_layered,
    hausdorff,
    layer_graph,
    layer_mesh,
    section_segments,
    slice_heights,
    slice_mesh,
    triangle_min_angles,
)

MESHES = Path(__file__).resolve().parents[2].parent / "shared" / "meshes"
#: the closed test meshes and the axis that is "up" in each file
REAL = {"cheburashka": 1, "cow": 1, "fandisk": 1, "spot": 1, "stanford-bunny": 1}
SLOW_SHAPES = {"branch", "two_hills"}


# ----------------------------------------------------------------------------- inputs


def shape_mesh(name):
    mesh = shapes.CATALOGUE[name]()
    v = np.asarray(mesh.vertices, dtype=float)
    v[:, 2] -= v[:, 2].min()
    return v, np.asarray(mesh.faces, dtype=np.int64)


def real_mesh(name, height=150.0):
    """A real test mesh repaired by intake (or simply, without it), up along z, 150 mm tall."""
    path = MESHES / f"{name}.obj"
    if not path.exists():
        pytest.skip(f"{path} not found")
    try:
        from springcam.geometry.intake import load_mesh

        repaired = load_mesh(path)
        v, f = np.array(repaired.vertices, dtype=float), np.array(repaired.faces)
    except ImportError:
        mesh = trimesh.load(path, process=False, force="mesh")
        mesh.merge_vertices(merge_tex=True, merge_norm=True)
        mesh.update_faces(mesh.nondegenerate_faces())
        trimesh.repair.fix_normals(mesh)
        if not mesh.is_watertight:
            pytest.skip(f"{name} needs intake's hole filling")
        v, f = np.array(mesh.vertices, dtype=float), np.array(mesh.faces)
    up = REAL[name]
    v = v[:, [(up + 1) % 3, (up + 2) % 3, up]]
    v -= v.min(axis=0)
    v *= height / v[:, 2].max()
    return v, np.asarray(f, dtype=np.int64)


@cache
def layered(kind, name, slices=30, budget=10_000):
    v, f = shape_mesh(name) if kind == "shape" else real_mesh(name)
    return v, f, layer_mesh(v, f, slices=slices, face_budget=budget)


# ----------------------------------------------------------------------------- the invariants


def assert_layered(v_in, f_in, lm, *, slices, budget):
    V, F, h = lm.vertices, lm.faces, lm.heights
    H = np.ptp(v_in[:, 2])
    assert len(h) == slices
    assert (
        np.allclose(np.diff(h), H / slices) and h[0] > v_in[:, 2].min() and h[-1] < v_in[:, 2].max()
    )
    # closed, oriented outward
    mesh = trimesh.Trimesh(V, F, process=False)
    assert mesh.is_watertight and mesh.is_winding_consistent and mesh.volume > 0
    # vertices exactly on a plane or strictly between two
    vp = lm.vertex_plane
    on = vp >= 0
    assert np.array_equal(V[on, 2], h[vp[on]])
    assert not np.isin(V[~on, 2], h).any()
    # every face inside the slab of its layer (so no edge crosses a plane)
    assert lm.face_layer.shape == (len(F),) and lm.face_layer.min() >= 0
    assert lm.face_layer.max() == lm.n_layers - 1
    slab = lm.layer_slab[lm.face_layer]
    bounds = np.concatenate([[-np.inf], h, [np.inf]])
    z = V[F, 2]
    assert np.all(z >= bounds[slab][:, None]) and np.all(z <= bounds[slab + 1][:, None])
    free = vp[F] < 0
    assert np.all(((z > bounds[slab][:, None]) & (z < bounds[slab + 1][:, None])) | ~free)
    # a layer is one connected set of faces of one slab
    adj = mesh.face_adjacency
    same = lm.face_layer[adj[:, 0]] == lm.face_layer[adj[:, 1]]
    g = trimesh.graph.connected_components(adj[same], nodes=np.arange(len(F)), min_len=1)
    assert len(g) == lm.n_layers
    assert np.all(
        (lm.layer_slab[lm.face_layer[adj[:, 0]]] == lm.layer_slab[lm.face_layer[adj[:, 1]]]) | ~same
    )
    # slices: closed loops of mesh edges on their plane, between a layer below and one above
    edges = {tuple(e) for e in np.sort(mesh.edges_unique, axis=1).tolist()}
    loop_edges = set()
    pairs = {tuple(p) for p in lm.layer_pairs.tolist()}
    for s in lm.slices:
        assert len(s.loop) >= 3 and len(set(s.loop.tolist())) == len(s.loop)
        assert np.all(V[s.loop, 2] == h[s.plane]) and np.all(vp[s.loop] == s.plane)
        ring = np.stack([s.loop, np.roll(s.loop, -1)], axis=1)
        for e in np.sort(ring, axis=1).tolist():
            assert tuple(e) in edges
            loop_edges.add(tuple(e))
        assert lm.layer_slab[s.below] == s.plane and lm.layer_slab[s.above] == s.plane + 1
        assert (s.below, s.above) in pairs
    horizontal = {e for e in edges if vp[e[0]] >= 0 and vp[e[0]] == vp[e[1]]}
    assert horizontal == loop_edges  # every horizontal edge on a plane is on exactly one slice
    assert sum(len(s.loop) for s in lm.slices) == len(loop_edges)
    assert np.all(lm.layer_slab[lm.layer_pairs[:, 0]] + 1 == lm.layer_slab[lm.layer_pairs[:, 1]])
    assert len(pairs) == len(lm.layer_pairs)
    # quality, size, fidelity
    ang = triangle_min_angles(V, F)
    assert ang.min() >= 1.0
    assert np.mean(ang >= 15.0) >= 0.95
    assert 0.5 * budget <= len(F) <= 2.5 * budget
    assert hausdorff(v_in, f_in, V, F, samples=5000) <= 0.01 * H
    check_layered(lm)


# ----------------------------------------------------------------------------- generated shapes


@pytest.mark.parametrize(
    "name",
    [pytest.param(n, marks=pytest.mark.slow) if n in SLOW_SHAPES else n for n in shapes.CATALOGUE],
)
def test_generated_shapes_are_layered(name):
    v, f, lm = layered("shape", name)
    assert_layered(v, f, lm, slices=30, budget=10_000)


def test_cone_gives_a_chain():
    _, _, lm = layered("shape", "cone")
    assert lm.n_layers == 31 and len(lm.slices) == 30
    assert np.array_equal(lm.layer_slab, np.arange(31))
    _, indices, degree = layer_graph(lm)
    assert degree.max() == 2 and degree[0] == 1 and degree[-1] == 1
    assert np.array_equal(lm.layer_pairs, np.stack([np.arange(30), np.arange(1, 31)], axis=1))
    # outer loops run counter-clockwise seen from +z
    for s in lm.slices:
        x, y = lm.vertices[s.loop, 0], lm.vertices[s.loop, 1]
        assert np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y) > 0


@pytest.mark.slow
def test_branch_has_a_fork():
    _, _, lm = layered("shape", "branch")
    _, _, degree = layer_graph(lm)
    assert degree.max() >= 3


def test_layer_graph_matches_pairs():
    _, _, lm = layered("shape", "hourglass")
    indptr, indices, degree = layer_graph(lm)
    assert indptr[-1] == 2 * len(lm.layer_pairs) and np.array_equal(np.diff(indptr), degree)
    for a, b in lm.layer_pairs:
        assert b in indices[indptr[a] : indptr[a + 1]] and a in indices[indptr[b] : indptr[b + 1]]


def test_sphere_faces_point_the_right_way():
    # the lower half of a sphere faces down, the upper half up
    _, _, lm = layered("shape", "sphere")
    nz = lm.layer_normal_z()
    assert np.all(nz[lm.layer_slab < 15] < 0) and np.all(nz[lm.layer_slab > 15] > 0)


# ----------------------------------------------------------------------------- real meshes


@pytest.mark.slow
@pytest.mark.parametrize("name", list(REAL))
def test_real_meshes_are_layered(name):
    v, f, lm = layered("real", name)
    assert_layered(v, f, lm, slices=30, budget=10_000)
    if name == "cow":  # four legs, a head: the layer graph branches
        assert layer_graph(lm)[2].max() >= 3


@pytest.mark.slow
def test_many_slices():
    v, f, lm = layered("real", "spot", slices=120, budget=40_000)
    assert_layered(v, f, lm, slices=120, budget=40_000)


def _terrain(n: int = 40):
    """A landscape model: a 300 × 200 mm height field 20-40 mm high on a flat base."""
    x, y = np.meshgrid(np.linspace(-150, 150, n), np.linspace(-100, 100, n))
    z = 20 + 12 * np.exp(-((x - 40) ** 2 + (y - 10) ** 2) / 3000) + 2 * np.sin(x / 25)
    top = np.column_stack([x.ravel(), y.ravel(), z.ravel()])
    ids = np.arange(n * n).reshape(n, n)
    a, b, c, d = ids[:-1, :-1].ravel(), ids[:-1, 1:].ravel(), ids[1:, :-1].ravel(), ids[1:, 1:].ravel()
    up = np.vstack([np.column_stack([a, b, d]), np.column_stack([a, d, c])])
    ring = np.concatenate([ids[0, :], ids[1:, -1], ids[-1, -2::-1], ids[-2:0:-1, 0]])
    nxt = np.roll(ring, -1)
    m = n * n
    sides = np.vstack([np.column_stack([ring, ring + m, nxt]),
                       np.column_stack([nxt, ring + m, nxt + m])])
    base = top * [1, 1, 0]
    mesh = trimesh.Trimesh(np.vstack([top, base]), np.vstack([up, up[:, ::-1] + m, sides]))
    trimesh.repair.fix_normals(mesh)
    assert mesh.is_watertight
    return np.asarray(mesh.vertices, float), np.asarray(mesh.faces, np.int64)


def test_a_landscape_flat_along_the_axis_is_layered_with_longer_flat_edges(monkeypatch):
    """A terrain slab's layers are 1.4 mm apart: with every edge at most two layer heights,
    its base and its gentle top took thousands of faces more than its budget (a 14k-face
    landscape became 71k, layered in 14 s). Edges on flat and gentle faces may be longer
    (a face sloped by s rises as much as a wall's edge when it is 1/s longer, up to
    ``FLAT_STRETCH`` times): far fewer faces, and no edge rises more than two layers."""
    from springcam.geometry import layering

    v, f = _terrain()
    lm = layer_mesh(v, f, slices=30, face_budget=10_000)
    check_layered(lm)
    dz = float(np.ptp(v[:, 2])) / 30
    edges = lm.vertices[lm.faces] - lm.vertices[lm.faces[:, [1, 2, 0]]]
    assert np.abs(edges[..., 2]).max() <= layering.EDGE_PER_LAYER * dz * 1.5
    monkeypatch.setattr(layering, "FLAT_STRETCH", 1.0)  # the flat parts as short as walls
    walls = layer_mesh(v, f, slices=30, face_budget=10_000)
    assert len(lm.faces) < 0.6 * len(walls.faces)


# ----------------------------------------------------------------------------- building blocks


def test_slice_heights_are_even_and_inside():
    h = slice_heights(0.0, 120.0, 30)
    assert np.allclose(h, (np.arange(30) + 0.5) * 4.0)
    with pytest.raises(GeometryError):
        slice_heights(0.0, 1.0, 0)


def test_slice_mesh_cuts_exactly_along_the_planes():
    sphere = trimesh.creation.icosphere(subdivisions=3, radius=10.0)
    heights = np.linspace(-9.0, 9.0, 7) + 0.0123
    V, F, vp, _ = slice_mesh(sphere.vertices, sphere.faces, heights)
    cut = trimesh.Trimesh(V, F, process=False)
    assert cut.is_watertight and cut.is_winding_consistent
    assert np.isclose(cut.area, sphere.area) and np.isclose(cut.volume, sphere.volume)
    assert np.array_equal(V[vp >= 0, 2], heights[vp[vp >= 0]])
    z = V[F, 2]
    for h in heights:  # no face has corners on both sides of a plane
        assert not np.any((z.min(axis=1) < h) & (z.max(axis=1) > h))
    A, B, plane = section_segments(sphere.vertices, sphere.faces, heights)
    assert np.all(A[:, 2] == heights[plane]) and np.all(B[:, 2] == heights[plane])


def test_triangle_min_angles_known_answers():
    v = np.array(
        [[0, 0, 0], [1, 0, 0], [0.5, np.sqrt(3) / 2, 0], [0, 1, 0], [2, 0, 0]], dtype=float
    )
    ang = triangle_min_angles(v, np.array([[0, 1, 2], [0, 1, 3], [0, 1, 4]]))
    assert np.allclose(ang, [60.0, 45.0, 0.0])


def test_hausdorff_of_a_shifted_copy():
    sphere = trimesh.creation.icosphere(subdivisions=3, radius=10.0)
    moved = sphere.vertices + [0.0, 0.0, 0.5]
    d = hausdorff(sphere.vertices, sphere.faces, moved, sphere.faces, samples=2000)
    assert 0.45 <= d <= 0.5 + 1e-9


def test_open_or_flat_meshes_are_refused():
    sphere = trimesh.creation.icosphere(subdivisions=2)
    with pytest.raises(GeometryError, match="closed"):
        layer_mesh(sphere.vertices, sphere.faces[1:])
    square = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], dtype=float)
    with pytest.raises(GeometryError):
        layer_mesh(square, np.array([[0, 1, 2], [0, 2, 3], [0, 2, 1], [0, 3, 2]]))


def test_check_layered_catches_broken_results():
    _, _, lm = layered("shape", "sphere")
    check_layered(lm)
    on = np.flatnonzero(lm.vertex_plane >= 0)[0]
    moved = lm.vertices.copy()
    moved[on, 2] = np.nextafter(moved[on, 2], np.inf)
    with pytest.raises(GeometryError, match="plane"):
        check_layered(dataclasses.replace(lm, vertices=moved))
    wrong = lm.face_layer.copy()
    wrong[0] = (wrong[0] + 1) % lm.n_layers
    with pytest.raises(GeometryError):
        check_layered(dataclasses.replace(lm, face_layer=wrong))
    with pytest.raises(GeometryError):
        check_layered(dataclasses.replace(lm, slices=lm.slices[1:]))
    with pytest.raises(GeometryError):
        check_layered(dataclasses.replace(lm, layer_pairs=lm.layer_pairs[1:]))
