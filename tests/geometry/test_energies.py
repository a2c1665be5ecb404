"""Energies of the shape optimisation: derivatives, invariances, known answers."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
import trimesh

from springcam.geometry import energies as en
from springcam.geometry.model import Slice
from springcam.geometry.shapes import layered_revolution


def _noisy_revolution(seed=0, slices=5, sections=7):
    rng = np.random.default_rng(seed)
    lm = layered_revolution(lambda z: 30 + 8 * np.sin(z / 20), height=60, slices=slices,
                            sections=sections)
    v = np.array(lm.vertices)
    v[:, :2] += rng.normal(scale=0.8, size=(len(v), 2))
    return lm, v


def _fd_gradient(fun, u, h=1e-6):
    eye = np.eye(len(u))
    return np.array([(fun(u + h * e) - fun(u - h * e)) / (2 * h) for e in eye])


def _energies(lm):
    v, f = lm.vertices, lm.faces
    return [en.e_prox(v, f), en.e_smooth(v, f), en.e_smooth(v, f, kind="thin_plate"), en.e_sim(lm)]


@pytest.mark.parametrize("index", range(4))
def test_gradient_and_hessian_match_finite_differences(index):
    lm, v = _noisy_revolution()
    energy = _energies(lm)[index]
    rng = np.random.default_rng(1)
    u = en.stack_xy(v) + rng.normal(scale=0.5, size=2 * len(v))
    g = energy.gradient(u)
    scale = max(np.abs(g).max(), 1e-12)
    assert np.abs(g - _fd_gradient(energy.value, u)).max() < 1e-6 * scale
    H = energy.hessian(u).toarray()
    H_fd = _fd_gradient(energy.gradient, u).T
    assert np.abs(H - H_fd).max() < 1e-6 * max(np.abs(H).max(), 1e-12)
    assert np.allclose(H, H.T)
    assert np.linalg.eigvalsh(H).min() > -1e-9 * np.abs(H).max()  # convex


def test_energies_zero_at_input_and_positive_elsewhere():
    lm, _ = _noisy_revolution()
    u0 = en.stack_xy(lm.vertices)
    rng = np.random.default_rng(2)
    for energy in _energies(lm):
        assert energy.value(u0) == pytest.approx(0.0, abs=1e-14)
        assert energy.value(u0 + rng.normal(size=u0.shape)) > 0


def test_smoothness_ignores_translation_and_prox_does_not():
    lm, _ = _noisy_revolution()
    u = en.stack_xy(lm.vertices)
    n = len(lm.vertices)
    shifted = u + np.concatenate([np.full(n, 3.0), np.full(n, -1.0)])
    v, f = lm.vertices, lm.faces
    assert en.e_smooth(v, f).value(shifted) == pytest.approx(0.0, abs=1e-12)
    assert en.e_smooth(v, f, kind="thin_plate").value(shifted) == pytest.approx(0.0, abs=1e-10)
    assert en.e_sim(lm).value(shifted) == pytest.approx(0.0, abs=1e-12)
    # prox is the area-mean of |d|²/ℓ² exactly
    ell = en.length_scale(v, f)
    assert en.e_prox(v, f).value(shifted) == pytest.approx(10.0 / ell**2, rel=1e-9)


def test_energies_are_scale_free():
    lm, _ = _noisy_revolution()
    rng = np.random.default_rng(3)
    d = rng.normal(size=2 * len(lm.vertices))
    big = SimpleNamespace(vertices=np.array(lm.vertices) * 10.0, slices=lm.slices)
    for small_e, big_e in zip(
        _energies(lm),
        [en.e_prox(big.vertices, lm.faces), en.e_smooth(big.vertices, lm.faces),
         en.e_smooth(big.vertices, lm.faces, kind="thin_plate"), en.e_sim(big)],
        strict=True,
    ):
        a = small_e.value(small_e.u0 + d)
        b = big_e.value(big_e.u0 + 10.0 * d)
        assert a == pytest.approx(b, rel=1e-9)


def test_mixed_areas_sum_to_surface_area():
    mesh = trimesh.creation.icosphere(subdivisions=2, radius=3.0)
    rng = np.random.default_rng(4)
    v = mesh.vertices + rng.normal(scale=0.05, size=mesh.vertices.shape)
    a = en.mixed_areas(v, mesh.faces)
    assert (a > 0).all()
    assert a.sum() == pytest.approx(en.face_areas(v, mesh.faces).sum(), rel=1e-12)


def test_cotan_laplacian_is_psd_with_zero_rows():
    mesh = trimesh.creation.icosphere(subdivisions=2)
    L = en.cotan_laplacian(mesh.vertices, mesh.faces)
    assert np.abs(L @ np.ones(L.shape[0])).max() < 1e-12
    assert np.linalg.eigvalsh(L.toarray()).min() > -1e-10


def _rotate_scale(points, angle, scale, shift):
    c, s = np.cos(angle), np.sin(angle)
    return scale * points @ np.array([[c, -s], [s, c]]).T + shift


def test_similarity_of_a_slice_costs_nothing_other_maps_do():
    lm, v = _noisy_revolution(slices=4, sections=9)
    lm = SimpleNamespace(vertices=v, slices=lm.slices)  # noisy (non-round) slices
    energy = en.e_sim(lm)
    u = v.copy()
    for k, s in enumerate(lm.slices):  # every slice its own similarity
        u[s.loop, :2] = _rotate_scale(v[s.loop, :2], 0.3 * k + 0.1, 0.5 + 0.2 * k, (k, -2 * k))
    assert energy.value(en.stack_xy(u)) == pytest.approx(0.0, abs=1e-12)
    mirrored = v.copy()
    mirrored[:, 0] *= -1  # a reflection is not a (direct) similarity
    assert energy.value(en.stack_xy(mirrored)) > 1.0
    stretched = v.copy()
    stretched[:, 0] *= 1.2  # anisotropic scale: (a − d)² = 0.04 on every triangle
    assert energy.value(en.stack_xy(stretched)) == pytest.approx(0.04, rel=1e-9)


def _annulus(n_out=24, n_in=12, r_out=10.0, r_in=4.0):
    t_out = 2 * np.pi * np.arange(n_out) / n_out
    t_in = -2 * np.pi * np.arange(n_in) / n_in  # clockwise hole
    pts = np.vstack([
        np.column_stack([r_out * np.cos(t_out), r_out * np.sin(t_out), np.zeros(n_out)]),
        np.column_stack([r_in * np.cos(t_in), r_in * np.sin(t_in), np.zeros(n_in)]),
    ])
    slices = (
        Slice(plane=0, loop=np.arange(n_out), below=0, above=1),
        Slice(plane=0, loop=n_out + np.arange(n_in), below=0, above=1),
    )
    return SimpleNamespace(vertices=pts, slices=slices)


def test_slice_with_a_hole_is_triangulated_without_steiner_points():
    ring = _annulus()
    polys = en.slice_polygons(ring)
    assert len(polys) == 1 and len(polys[0][2]) == 1  # one polygon, one hole
    tris = en.slice_triangles(ring)
    assert len(tris) == 24 + 12  # n − 2 + 2·holes
    assert tris.max() < 36
    area = en.face_areas(ring.vertices, tris).sum()
    expected = 0.5 * 24 * 100 * np.sin(2 * np.pi / 24) - 0.5 * 12 * 16 * np.sin(2 * np.pi / 12)
    assert area == pytest.approx(expected, rel=1e-9)
    # no triangle covers the hole
    centroids = ring.vertices[tris].mean(axis=1)
    assert (np.hypot(centroids[:, 0], centroids[:, 1]) > 4.0 * np.cos(np.pi / 12) - 1e-9).all()
    energy = en.e_sim(ring)
    u = ring.vertices.copy()
    u[:, :2] = _rotate_scale(u[:, :2], 1.0, 2.0, (5, 5))
    assert energy.value(en.stack_xy(u)) == pytest.approx(0.0, abs=1e-12)


def test_scaffold_fills_the_gap_between_two_loops_only():
    t = 2 * np.pi * np.arange(12) / 12
    ring = np.column_stack([10 * np.cos(t), 10 * np.sin(t), np.zeros(12)])
    pts = np.vstack([ring - (15, 0, 0), ring + (15, 0, 0)])
    slices = (Slice(plane=0, loop=np.arange(12), below=0, above=1),
              Slice(plane=0, loop=12 + np.arange(12), below=0, above=2))
    two = SimpleNamespace(vertices=pts, slices=slices)
    tris = en.scaffold_triangles(two)
    assert len(tris) > 0
    centroids = pts[tris].mean(axis=1)
    # every scaffold triangle lies outside both discs, i.e. in the gap or the hull pockets
    assert (np.hypot(centroids[:, 0] + 15, centroids[:, 1]) > 10 * np.cos(np.pi / 12) - 1e-9).all()
    assert (np.hypot(centroids[:, 0] - 15, centroids[:, 1]) > 10 * np.cos(np.pi / 12) - 1e-9).all()
    q = pts[tris]
    cross = (q[:, 1, 0] - q[:, 0, 0]) * (q[:, 2, 1] - q[:, 0, 1]) - (q[:, 2, 0] - q[:, 0, 0]) * (
        q[:, 1, 1] - q[:, 0, 1])
    assert (cross > 0).all()  # counter-clockwise
