"""Shared fixtures: the real test meshes beside the repository and a catalogue of shapes.

* ``meshes_dir`` — ``../shared/meshes`` (skips the test if it is absent)
* ``shape(name, **kw)`` — a fresh ``trimesh.Trimesh`` from ``geometry.shapes.CATALOGUE``
  (cone, hourglass, sphere, vase, two_hills, branch), built once per session
* ``shape_file(name, suffix=".stl", **kw)`` — that shape written to a file in ``tmp_path``
* ``quick_layering(vertices, faces, slices=30)`` — a ``LayeredMesh`` along z without the
  remesher (faces are not cut; slices are empty): fast stand-in for stages that only
  need layers, their adjacency and normals
"""

from __future__ import annotations

import os

os.environ.setdefault("SPRINGCAM_STRICT", "1")

from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
import pytest  # noqa: E402

MESHES_DIR = Path(__file__).resolve().parents[1].parent / "shared" / "meshes"


@pytest.fixture(scope="session")
def meshes_dir() -> Path:
    if not MESHES_DIR.is_dir():
        pytest.skip(f"test meshes not found at {MESHES_DIR}")
    return MESHES_DIR


@pytest.fixture(scope="session")
def shape():
    """Factory ``shape(name, **kwargs) -> trimesh.Trimesh`` (a copy; safe to modify)."""
    from springcam.geometry import shapes

    cache: dict = {}

    def make(name: str, **kwargs):
        key = (name, tuple(sorted(kwargs.items())))
        if key not in cache:
            cache[key] = shapes.CATALOGUE[name](**kwargs)
        return cache[key].copy()

    return make


@pytest.fixture
def shape_file(tmp_path, shape):
    """Factory ``shape_file(name, suffix=".stl", **kwargs) -> Path`` in ``tmp_path``."""

    def write(name: str, suffix: str = ".stl", **kwargs) -> Path:
        path = tmp_path / f"{name}{suffix}"
        shape(name, **kwargs).export(str(path))
        return path

    return write


@pytest.fixture(scope="session")
def quick_layering():
    """Factory ``quick_layering(vertices, faces, slices=30) -> LayeredMesh`` along +z."""
    from springcam.geometry.axis import coarse_layers, scoring_mesh, slab_heights
    from springcam.geometry.model import LayeredMesh

    def make(vertices, faces, slices: int = 30, **_ignored) -> LayeredMesh:
        v = np.asarray(vertices, dtype=np.float64)
        sm = scoring_mesh(v, faces, max_faces=10**9)
        layers = coarse_layers(sm, (0.0, 0.0, 1.0), slices=slices)
        return LayeredMesh(
            vertices=v,
            faces=np.asarray(faces),
            heights=slab_heights(float(v[:, 2].min()), float(v[:, 2].max()), slices),
            face_layer=layers.face_layer,
            layer_slab=layers.layer_slab,
            vertex_plane=np.full(len(v), -1),
            slices=(),
            layer_pairs=layers.pairs,
        )

    return make


@pytest.fixture(scope="session")
def solid_union():
    """``solid_union(*trimesh meshes) -> trimesh.Trimesh``: their boolean union (manifold3d)."""
    import manifold3d as m3d
    import trimesh

    def union(*meshes):
        out = None
        for m in meshes:
            man = m3d.Manifold(m3d.Mesh(np.asarray(m.vertices, np.float32),
                                        np.asarray(m.faces, np.uint32)))
            out = man if out is None else out + man
        mesh = out.to_mesh()
        return trimesh.Trimesh(np.asarray(mesh.vert_properties)[:, :3], np.asarray(mesh.tri_verts))

    return union


@pytest.fixture(scope="session")
def box_with_tail(solid_union):
    """A 40 × 40 × 120 box with a 1 mm thick, 10 mm long tail (``InputMesh``): the smallest
    shape the minimum-feature filter has something to remove from."""
    import trimesh

    from springcam.geometry.model import InputMesh

    box = trimesh.creation.box(extents=(40, 40, 120))
    tail = trimesh.creation.cylinder(radius=0.5, height=30, sections=12)
    tail.apply_transform(trimesh.geometry.align_vectors([0, 0, 1], [1, 0, 0]))
    tail.apply_translation((30, 0, 10))
    mesh = solid_union(box, tail)
    return InputMesh(mesh.vertices, mesh.faces, source="box-with-tail")
