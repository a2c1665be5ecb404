"""Minimum feature size: thin parts go, narrow slots close, plain shapes stay untouched."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from springcam.errors import GeometryError, InputError
from springcam.geometry import features as F


def _box(extents, centre=(0, 0, 0)):
    b = trimesh.creation.box(extents=extents)
    b.apply_translation(centre)
    return b


def _rod(radius, length, centre, axis=(1, 0, 0)):
    r = trimesh.creation.cylinder(radius=radius, height=length, sections=16)
    r.apply_transform(trimesh.geometry.align_vectors([0, 0, 1], axis))
    r.apply_translation(centre)
    return r


def test_inside_grid_matches_a_sphere():
    sphere = trimesh.creation.icosphere(subdivisions=4, radius=20.0)
    axes = [np.arange(-24, 24.01, 0.8)] * 3
    inside = F.inside_grid(sphere.vertices, sphere.faces, axes)
    g = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1)
    r = np.linalg.norm(g, axis=-1)
    assert inside[r < 19.5].all()
    assert not inside[r > 20.1].any()


def test_inside_grid_counts_cavities_as_outside():
    shell = _box((30, 30, 30))
    cavity = _box((10, 10, 10))
    cavity.invert()  # a hollow box: inner surface faces inward
    both = trimesh.util.concatenate([shell, cavity])
    axes = [np.arange(-18, 18.01, 1.0)] * 3
    inside = F.inside_grid(both.vertices, both.faces, axes)
    g = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1)
    m = np.abs(g).max(axis=-1)
    assert inside[(m > 5.5) & (m < 14.5)].all()
    assert not inside[m < 4.5].any()
    assert not inside[m > 15.5].any()


def test_a_thin_tail_is_removed(solid_union):
    body = _box((40, 40, 40))
    tail = _rod(0.6, 24, centre=(30, 0, 0))  # 1.2 mm thick, 10 mm sticking out + inside
    mesh = solid_union(body, tail)
    assert mesh.bounds[1][0] > 40
    v, f, rep = F.filter_features(mesh.vertices, mesh.faces, 2.7)
    assert rep.applied
    assert rep.removed_mm > 8.0
    out = trimesh.Trimesh(v, f)
    assert out.is_watertight and out.body_count == 1
    assert out.volume > 0
    assert v[:, 0].max() < 21.0  # the tail is gone; the box face is at x = 20
    assert abs(out.volume - body.volume) / body.volume < 0.03


def test_a_narrow_slot_is_filled_and_a_wide_one_kept(solid_union):
    for gap, filled in ((1.2, True), (8.0, False)):
        half = 10 + gap / 2
        left = _box((20, 40, 40), centre=(-half, 0, 0))
        right = _box((20, 40, 40), centre=(half, 0, 0))
        bottom = _box((40 + gap, 40, 10), centre=(0, 0, -25))
        mesh = solid_union(left, right, bottom)
        v, f, rep = F.filter_features(mesh.vertices, mesh.faces, 2.7)
        assert rep.applied == filled, (gap, rep)
        probe = np.array([[0.0, 0.0, 5.0]])  # in the middle of the slot
        out = trimesh.Trimesh(v, f)
        assert bool(out.contains(probe)[0]) == filled
        if filled:
            assert rep.filled_mm > 10.0


def test_a_smooth_shape_is_returned_unchanged():
    sphere = trimesh.creation.icosphere(subdivisions=3, radius=30.0)
    v, f, rep = F.filter_features(sphere.vertices, sphere.faces, 2.7)
    assert not rep.applied
    assert rep.removed_mm <= F.ADOPT_DEPTH * 2.7 and rep.filled_mm <= F.ADOPT_DEPTH * 2.7
    assert np.array_equal(v, sphere.vertices) and np.array_equal(f, sphere.faces)


def test_loose_pieces_are_dropped(solid_union):
    a = trimesh.creation.icosphere(subdivisions=3, radius=15.0)
    b = trimesh.creation.icosphere(subdivisions=3, radius=8.0)
    b.apply_translation((30, 0, 0))
    neck = _rod(0.5, 20, centre=(15, 0, 0))  # 1 mm neck between them
    mesh = solid_union(a, b, neck)
    v, f, rep = F.filter_features(mesh.vertices, mesh.faces, 2.7)
    assert rep.applied and rep.bodies_dropped == 1
    out = trimesh.Trimesh(v, f)
    assert out.body_count == 1
    assert v[:, 0].max() < 16.0  # the big sphere stays, the small one and the neck go


def test_off_and_bad_sizes():
    sphere = trimesh.creation.icosphere(subdivisions=2, radius=10.0)
    v, f, rep = F.filter_features(sphere.vertices, sphere.faces, 0)
    assert not rep.applied and rep.size_mm == 0 and rep.summary() == "off"
    with pytest.raises(InputError, match="min-feature"):
        F.filter_features(sphere.vertices, sphere.faces, -1)
    with pytest.raises(InputError, match="min-feature"):
        F.filter_features(sphere.vertices, sphere.faces, float("nan"))


def test_a_shape_thinner_than_the_size_everywhere_is_refused():
    plate = _box((40, 40, 1.0))
    with pytest.raises(GeometryError, match="thinner than --min-feature"):
        F.filter_features(plate.vertices, plate.faces, 2.7)


def test_analysis_reports_the_filter(box_with_tail):
    from springcam import pipeline

    src = box_with_tail
    an = pipeline.analyze(src, cones=2, slices=12, axis="z", face_budget=3000,
                          min_feature_mm=2.7)
    assert an.features.applied and an.features.size_mm == pytest.approx(2.7)
    assert an.features.layer_mm == pytest.approx(200 / 12)  # one slab along the axis
    # the layered mesh has no tail: its footprint is the box's (scaled to 200 mm)
    s = an.frame.scale
    assert np.ptp(an.layered.vertices[:, 0]) < 41 * s
    off = pipeline.analyze(src, cones=2, slices=12, axis="z", face_budget=3000,
                           min_feature_mm=0)
    assert not off.features.applied and off.features.summary() == "off"
    assert np.ptp(off.layered.vertices[:, 0]) > 50 * s
