"""The narrowest gap of a flat strip: windings too close are a gap, a notch's sides are not."""

import numpy as np
import pytest
import shapely

from springcam.geometry.gaps import apart_along, closest_pairs, min_gap
from springcam.geometry.springs import strip_polygon


def _spiral(pitch: float, *, dent_mm: float = 0.0, turns: float = 2.25):
    """A CCW Archimedean spiral (material on its left, inside) whose every winding has a
    V-dent of depth ``dent_mm`` pointing into the material at angle π: the crease of a
    contour at the crotch between two arms."""
    t = np.linspace(0, turns * 2 * np.pi, int(turns * 6000))
    r = 60 - pitch * t / (2 * np.pi)
    u = np.abs(np.angle(-np.exp(1j * t)))  # angle from the dent (at π), rad
    r -= dent_mm * np.clip(1 - u / 0.008, 0, None)
    return np.c_[r * np.cos(t), r * np.sin(t)], t / (2 * np.pi)


@pytest.mark.parametrize("dent", [2.0, 3.0])
def test_the_sides_of_a_notch_in_one_winding_are_not_a_gap(dent):
    flat, phi = _spiral(8.0, dent_mm=dent)  # windings 6 mm apart: only the V is narrow
    strip = strip_polygon(flat, phi, 2.0)
    assert strip.geom_type == "Polygon"
    found = min_gap(strip, limit=0.65)
    assert found is not None  # the sides of the V near its apex
    assert min_gap(strip, limit=0.65, keep=apart_along(flat, phi, 2.0)) is None


@pytest.mark.parametrize("g", [0.3, 0.5])
def test_windings_too_close_are_still_a_gap(g):
    """Neighbouring windings g apart (pitch d + g)."""
    flat, phi = _spiral(2.0 + g)
    strip = strip_polygon(flat, phi, 2.0)
    found = min_gap(strip, limit=0.65, keep=apart_along(flat, phi, 2.0))
    assert found is not None and found[0] == pytest.approx(g, abs=0.06)


def test_a_strip_end_run_into_its_neighbour_is_still_a_gap():
    """The end of a spiral swings out into the winding before it: the two strips merge
    and the outline has a wedge whose sides are a turn apart."""
    t = np.linspace(0, 3 * 2 * np.pi, 600)
    r = 60 - 4 * t / (2 * np.pi)
    curl = t > t[-1] - np.radians(40)
    r[curl] += np.linspace(0, 3.7, curl.sum())
    flat, phi = np.c_[r * np.cos(t), r * np.sin(t)], t / (2 * np.pi)
    strip = strip_polygon(flat, phi, 2.0)
    assert min_gap(strip, limit=0.65, keep=apart_along(flat, phi, 2.0)) is not None


def _rings(rng, n, *, overlap=False):
    """n pairs of wavy annular strips (many segments each), some farther apart than others."""
    t = np.linspace(0.0, np.pi, 600)
    out = []
    for k in range(n):
        r = 50.0 + 0.3 * k + rng.uniform(0, 0.2)
        wave = 1.0 + 0.01 * np.sin(7 * t + rng.uniform(0, 6))
        line = shapely.LineString(np.c_[r * wave * np.cos(t), r * wave * np.sin(t)])
        out.append(line.buffer(-1.0 if overlap else 0.1, single_sided=True, cap_style="flat"))
    return out


@pytest.mark.parametrize("seed", range(4))
def test_closest_pairs_finds_the_closest_pair_of_polygons_and_measures_it_exactly(seed):
    rng = np.random.default_rng(seed)
    polys = _rings(rng, 30)
    a = np.array([polys[i] for i in range(28)], dtype=object)
    b = np.array([polys[i + 2] for i in range(28)], dtype=object)
    full = shapely.distance(a, b)
    rows, dist = closest_pairs(a, b)
    assert np.array_equal(dist, full[rows])  # the same floats as GEOS measures
    assert int(rows[np.argmin(dist)]) == int(np.argmin(full))
    others = np.setdiff1d(np.arange(len(a)), rows)
    assert len(rows) < len(a) and (full[others] > dist.min()).all()


def test_closest_pairs_of_overlapping_or_nested_polygons_are_zero_apart():
    outer = shapely.box(0, 0, 100, 100)
    inner = shapely.box(40, 40, 60, 60)  # inside, its boundary far from the outer one
    far = [shapely.box(200 + 20 * k, 0, 210 + 20 * k, 10) for k in range(8)]
    a = np.array([far[k] for k in range(7)] + [inner], dtype=object)
    b = np.array([far[k + 1] for k in range(7)] + [outer], dtype=object)
    rows, dist = closest_pairs(a, b)
    assert int(rows[np.argmin(dist)]) == 7 and dist.min() == 0.0
