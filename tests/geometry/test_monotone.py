import numpy as np
import pytest

from springcam.geometry.layering import check_layered, layer_mesh
from springcam.geometry.monotone import critical_vertices, monotone_heights
from springcam.geometry.shapes import _manifold, _trimesh, revolve


def _fan(ring_z):
    """One vertex at z = 0 surrounded by a ring at heights ``ring_z`` (counter-clockwise)."""
    k = len(ring_z)
    t = np.linspace(0, 2 * np.pi, k, endpoint=False)
    v = np.vstack([[0, 0, 0], np.column_stack([np.cos(t), np.sin(t), ring_z])])
    f = np.array([[0, 1 + i, 1 + (i + 1) % k] for i in range(k)])
    return v, f


@pytest.mark.parametrize(
    ("ring", "critical"),
    [
        ([1, 1, 1, -1, -1, -1], False),  # one arc up, one down: regular
        ([1, 1, 1, 1, 1, 1], True),  # minimum
        ([-1, -2, -1, -3, -1, -1], True),  # maximum
        ([1, -1, 1, -1, 1, -1], True),  # monkey saddle
        ([1, 1, -1, -1, 1, -1], True),  # saddle
        ([1, 0, 1, -1, -1, -1], False),  # a tie is ordered by index: regular
        ([0, 1, 1, 0, -1, -1], False),  # a row through the vertex: regular by index order
    ],
)
def test_critical_vertices_of_a_fan(ring, critical):
    v, f = _fan(np.array(ring, float))
    cand = np.zeros(len(v), bool)
    cand[0] = True
    assert critical_vertices(v, f, cand)[0] == critical
    assert not critical_vertices(v, f, cand)[1:].any()  # only candidates are reported


@pytest.fixture(scope="module")
def nosed_cylinder():
    """A cylinder with a small sphere (a nose) on its wall, thinner than one layer."""
    import manifold3d

    body = revolve(np.full(25, 40.0), np.linspace(0, 120, 25))
    # centred outside the wall so its top and bottom are points of the surface; planes 55, 65
    nose = manifold3d.Manifold.sphere(3.5, 48).translate((42.5, 0.0, 60.0))
    mesh = _trimesh(_manifold(body) + nose)
    return layer_mesh(np.asarray(mesh.vertices), np.asarray(mesh.faces), slices=12,
                      face_budget=8000)


def _two_sided(layered):
    lo = np.zeros(layered.n_layers, bool)
    hi = np.zeros(layered.n_layers, bool)
    for s in layered.slices:
        lo[max(s.above, 0)] |= s.above >= 0
        hi[max(s.below, 0)] |= s.below >= 0
    return lo & hi


def test_monotone_heights_remove_every_critical_vertex_between_slices(nosed_cylinder):
    lay = nosed_cylinder
    between = lay.vertex_plane < 0
    owner = np.full(len(lay.vertices), -1)
    owner[lay.faces.ravel()] = np.repeat(lay.face_layer, 3)
    two = _two_sided(lay)
    before = critical_vertices(lay.vertices, lay.faces, between) & two[owner]
    assert before.any()  # the nose has a top, a bottom and their saddles

    z, layers = monotone_heights(lay)
    assert set(owner[before]) <= set(layers.tolist())
    v = np.column_stack([lay.vertices[:, :2], z])
    after = critical_vertices(v, lay.faces, between) & two[owner]
    assert not after.any()
    # slice vertices and every untouched layer keep their heights exactly
    moved = z != lay.vertices[:, 2]
    assert not moved[~between].any()
    assert set(owner[moved]) <= set(layers.tolist())
    # every moved vertex stays strictly inside its slab, and the mesh is still layered
    slab = lay.layer_slab[owner[moved]]
    assert np.all(z[moved] > lay.heights[slab - 1]) and np.all(z[moved] < lay.heights[slab])
    from dataclasses import replace

    check_layered(replace(lay, vertices=v), min_angle_deg=0.0)


def test_monotone_heights_leave_a_clean_mesh_alone():
    zs = np.linspace(0, 120, 25)
    body = revolve(40.0 - 0.2 * zs, zs)
    lay = layer_mesh(np.asarray(body.vertices), np.asarray(body.faces), slices=12,
                     face_budget=4000)
    z, layers = monotone_heights(lay)
    assert len(layers) == 0
    assert np.array_equal(z, lay.vertices[:, 2])


def test_a_nose_thinner_than_a_layer_does_not_stop_the_shape_optimisation(nosed_cylinder):
    from springcam.geometry.segmentation import segment
    from springcam.geometry.shape_opt import optimize_shape, verify_shape

    lay = nosed_cylinder
    shape = optimize_shape(lay, segment(lay, cones=2), a_min=0.2)
    verify_shape(shape)  # slopes and nesting, measured again here
    assert shape.min_fnz >= 0.2 - 1e-6
    on_plane = lay.vertex_plane >= 0
    assert np.array_equal(shape.vertices[on_plane, 2], lay.vertices[on_plane, 2])
    owner = np.full(len(lay.vertices), -1)
    owner[lay.faces.ravel()] = np.repeat(lay.face_layer, 3)
    slab = lay.layer_slab[owner[~on_plane]]
    zb = shape.vertices[~on_plane, 2]
    inner = (slab > 0) & (slab < len(lay.heights))
    assert np.all(zb[inner] > lay.heights[slab[inner] - 1])
    assert np.all(zb[inner] < lay.heights[slab[inner]])
    # the deviation is measured in 3D, so the re-spread heights count in it
    assert shape.max_deviation_mm == pytest.approx(
        np.linalg.norm(shape.vertices - lay.vertices, axis=1).max())
