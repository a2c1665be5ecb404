"""Procedural test and example shapes with known answers (closed, one body, z up).

Used by the tests' shape catalogue, the benchmarks and ``examples/``. Units are mm.
"""

from __future__ import annotations

import numpy as np
import trimesh


def revolve(radius, z, *, sections: int = 96) -> trimesh.Trimesh:
    """Closed surface of revolution of the profile r(z) about the z axis.

    radius, z : (k,) profile, z ascending; the ends are closed with flat caps
    (a zero radius end becomes a pole).
    """
    r = np.asarray(radius, dtype=float)
    z = np.asarray(z, dtype=float)
    line = np.column_stack([r, z])
    if r[0] > 0:
        line = np.vstack([[0.0, z[0]], line])
    if r[-1] > 0:
        line = np.vstack([line, [0.0, z[-1]]])
    mesh = trimesh.creation.revolve(line, sections=sections)
    mesh.merge_vertices()
    mesh.update_faces(mesh.nondegenerate_faces())
    mesh.remove_unreferenced_vertices()
    trimesh.repair.fix_normals(mesh)
    return mesh


def cone(height: float = 120.0, radius: float = 60.0, *, top_radius: float = 8.0) -> trimesh.Trimesh:
    """A truncated cone: one contracting generalized cone (f = +1 on the side)."""
    z = np.linspace(0.0, height, 25)
    return revolve(radius + (top_radius - radius) * z / height, z)


def hourglass(height: float = 120.0, radius: float = 50.0, waist: float = 20.0) -> trimesh.Trimesh:
    """Contracting below the waist, expanding above: two cones."""
    z = np.linspace(0.0, height, 41)
    t = (z / height - 0.5) * 2.0
    return revolve(waist + (radius - waist) * np.abs(t) ** 1.3, z)


def sphere(radius: float = 60.0) -> trimesh.Trimesh:
    """Expanding bottom half, contracting top half."""
    return trimesh.creation.icosphere(subdivisions=4, radius=radius)


def vase(height: float = 160.0) -> trimesh.Trimesh:
    """A vase of revolution: narrow foot, belly, neck, lip (four cones)."""
    z = np.linspace(0.0, height, 61)
    t = z / height
    r = 28 + 30 * np.sin(np.pi * t) ** 1.5 - 14 * np.exp(-(((t - 0.82) / 0.08) ** 2)) + 8 * t**6
    return revolve(r, z)


def _manifold(mesh: trimesh.Trimesh):
    import manifold3d

    return manifold3d.Manifold(
        manifold3d.Mesh(
            vert_properties=np.asarray(mesh.vertices, dtype=np.float32),
            tri_verts=np.asarray(mesh.faces, dtype=np.uint32),
        )
    )


def _trimesh(manifold) -> trimesh.Trimesh:
    out = manifold.to_mesh()
    mesh = trimesh.Trimesh(np.asarray(out.vert_properties)[:, :3], np.asarray(out.tri_verts))
    mesh.merge_vertices()
    trimesh.repair.fix_normals(mesh)
    return mesh


def two_hills(width: float = 160.0) -> trimesh.Trimesh:
    """Two rounded hills on one slab: branches into two springs above the base."""
    base = trimesh.creation.box(extents=(width, width * 0.5, 20.0))
    base.apply_translation((0, 0, 10.0))
    z = np.linspace(0.0, 70.0, 30)
    hill = revolve(32.0 * np.cos(0.5 * np.pi * z / 72.0) ** 0.8 + 1.0, z, sections=64)
    a = hill.copy()
    a.apply_translation((-width * 0.25, 0, 10.0))
    b = hill.copy()
    b.apply_translation((width * 0.25, 0, 10.0))
    return _trimesh(_manifold(base) + _manifold(a) + _manifold(b))


def branch(height: float = 160.0) -> trimesh.Trimesh:
    """A trunk that forks into two arms (a tree/graph of layers)."""
    trunk = trimesh.creation.cylinder(radius=22.0, height=height * 0.5, sections=64)
    trunk.apply_translation((0, 0, height * 0.25))
    arms = []
    for side in (-1, 1):
        arm = trimesh.creation.cylinder(radius=14.0, height=height * 0.6, sections=48)
        tilt = trimesh.transformations.rotation_matrix(side * np.radians(28), (0, 1, 0))
        arm.apply_transform(tilt)
        arm.apply_translation((side * height * 0.14, 0, height * 0.66))
        arms.append(arm)
    blob = trimesh.creation.icosphere(subdivisions=3, radius=24.0)
    blob.apply_translation((0, 0, height * 0.45))
    m = _manifold(trunk) + _manifold(blob) + _manifold(arms[0]) + _manifold(arms[1])
    return _trimesh(m)


CATALOGUE = {
    "cone": cone,
    "hourglass": hourglass,
    "sphere": sphere,
    "vase": vase,
    "two_hills": two_hills,
    "branch": branch,
}


def layered_revolution(radius, *, height: float = 120.0, slices: int = 30, sections: int = 64):
    """A ``LayeredMesh`` of a surface of revolution, layered by construction.

    For tests and examples of the later stages that should not depend on the remesher:
    one ring of vertices on each slice plane z_k = (k + ½)·H/L, a pole at z = 0 and at
    z = H (the caps), so slab k holds exactly one layer k (caps are layers 0 and L).

    radius : callable r(z) (vectorised) or a float (a cylinder)
    """
    from springcam.geometry.model import LayeredMesh, Slice

    heights = (np.arange(slices) + 0.5) * height / slices
    r = radius(heights) if callable(radius) else np.full(slices, float(radius))
    r = np.asarray(r, dtype=float)
    theta = 2 * np.pi * np.arange(sections) / sections
    ring = np.stack(
        [r[:, None] * np.cos(theta), r[:, None] * np.sin(theta), np.repeat(heights[:, None], sections, 1)],
        axis=-1,
    ).reshape(-1, 3)
    bottom, top = slices * sections, slices * sections + 1
    vertices = np.vstack([ring, [[0.0, 0.0, 0.0], [0.0, 0.0, height]]])
    j = np.arange(sections)
    jn = (j + 1) % sections
    faces, face_layer = [], []
    # bottom cap (layer 0): fan from the pole to ring 0, outward = facing down
    faces.append(np.column_stack([np.full(sections, bottom), jn, j]))
    face_layer.append(np.zeros(sections, int))
    for k in range(slices - 1):
        a, b = k * sections + j, k * sections + jn
        c, d = (k + 1) * sections + j, (k + 1) * sections + jn
        faces.append(np.column_stack([a, b, d]))
        faces.append(np.column_stack([a, d, c]))
        face_layer.append(np.full(2 * sections, k + 1))
    k = slices - 1
    faces.append(np.column_stack([k * sections + j, k * sections + jn, np.full(sections, top)]))
    face_layer.append(np.full(sections, slices))
    faces = np.vstack(faces)
    face_layer = np.concatenate(face_layer)
    vertex_plane = np.concatenate([np.repeat(np.arange(slices), sections), [-1, -1]])
    slice_list = tuple(
        Slice(plane=k, loop=k * sections + j, below=k, above=k + 1) for k in range(slices)
    )
    pairs = np.column_stack([np.arange(slices), np.arange(1, slices + 1)])
    return LayeredMesh(
        vertices=vertices,
        faces=faces,
        heights=heights,
        face_layer=face_layer,
        layer_slab=np.arange(slices + 1),
        vertex_plane=vertex_plane,
        slices=slice_list,
        layer_pairs=pairs,
    )
