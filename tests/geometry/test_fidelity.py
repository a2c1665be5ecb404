"""geometry.fidelity: two-sided surface distance, the same for any representation."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from springcam.geometry.fidelity import fidelity, surface_to_surface


def _sphere(r, subdivisions=4):
    m = trimesh.creation.icosphere(subdivisions=subdivisions, radius=r)
    return np.asarray(m.vertices), np.asarray(m.faces)


def test_a_surface_is_at_distance_zero_from_a_remesh_of_itself():
    v, f = _sphere(50, 4)
    v2, f2 = _sphere(50, 5)  # other triangles, (almost) the same surface
    fid = fidelity(v, f, v2, f2, samples=5000)
    assert fid.mean_mm < 0.1 and fid.max_mm < 0.5  # the two chord errors


def test_offset_spheres_measure_the_offset():
    v, f = _sphere(50)
    v2, f2 = _sphere(52)
    fid = fidelity(v, f, v2, f2, samples=5000)
    assert fid.mean_mm == pytest.approx(2.0, abs=0.1)
    assert fid.max_mm == pytest.approx(2.0, abs=0.15)
    assert fid.height_mm == pytest.approx(100.0, rel=1e-3)
    d = fid.to_dict()
    assert d["mean_rel_height"] == pytest.approx(0.02, abs=2e-3)
    assert "% of H" in fid.summary()


def test_two_sided_sees_a_lost_part():
    """A box with a spike vs the box alone: result → input is 0, input → result sees the
    spike (one-sided measures would miss it in one direction)."""
    box = trimesh.creation.box(extents=(40, 40, 40))
    spike = trimesh.creation.cone(radius=5, height=30)
    spike.apply_translation((0, 0, 20))
    both = trimesh.util.concatenate([box, spike])
    fid = fidelity(both.vertices, both.faces, box.vertices, box.faces, samples=8000)
    assert fid.result_to_input_mean_mm < 0.05
    assert fid.input_to_result_mean_mm > 0.3
    assert fid.max_mm == pytest.approx(30.0, abs=1.5)


def test_point_distances_are_exact_to_the_triangles():
    v = np.array([[0, 0, 0], [10, 0, 0], [0, 10, 0]], float)
    f = np.array([[0, 1, 2]])
    p = np.array([[1, 1, 3], [20, 0, 0], [-3, -4, 0]], float)
    d = surface_to_surface(p, v, f)
    assert np.allclose(d, [3.0, 10.0, 5.0], atol=1e-9)


def test_deviations_measured_with_the_fidelity_are_the_point_distances():
    """``fidelity_and_deviation`` measures extra points in the same search as the result's
    samples: the same statistics as ``fidelity`` and, for each point, its own distance."""
    from springcam.geometry.fidelity import fidelity_and_deviation

    v, f = _sphere(50)
    v2, f2 = _sphere(52, 3)
    fid, d = fidelity_and_deviation(v, f, v2, f2, samples=4000, points=v2)
    assert fid == fidelity(v, f, v2, f2, samples=4000)
    assert len(fidelity_and_deviation(v, f, v2, f2, samples=4000)[1]) == 0
    assert np.allclose(d, surface_to_surface(v2, v, f), atol=1e-12)
    assert d.min() > 1.5 and d.max() < 2.05  # the icosphere's vertices lie on r = 52
    p = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 60.0]])
    _, dp = fidelity_and_deviation(v, f, v2, f2, samples=4000, points=p)
    assert np.allclose(dp, [50.0, 10.0], atol=0.2)
