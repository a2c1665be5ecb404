import numpy as np
import pytest
import shapely
from hypothesis import given, settings
from hypothesis import strategies as st
from shapely.geometry import Polygon, box

from springcam.cam import kerf, strips
from springcam.cam.samples import spiral_sub_spring
from springcam.errors import LayoutError
from springcam.params import load_profile

KERF = 0.2


def _square_with_hole():
    return Polygon(box(0, 0, 40, 30).exterior.coords, [box(10, 10, 20, 20).exterior.coords])


@pytest.mark.parametrize("shape", [
    _square_with_hole(),
    strips.strip_polygon(spiral_sub_spring(r0=40, turns=2).flat, 3.0),
    strips.single_cut_geometry(spiral_sub_spring(r0=40, turns=3).flat, 3.0, 1.0)[0],
])
def test_cut_paths_are_exactly_half_a_kerf_from_the_part(shape):
    rings = kerf.cut_paths(shape, KERF)
    assert len(rings) == 1 + len(shape.interiors)
    boundary = shape.boundary
    for ring, _is_hole in rings:
        d = shapely.distance(shapely.points(ring), boundary)
        assert np.allclose(d, KERF / 2, atol=1e-6), (d.min(), d.max())
        # away from the material: never inside the part
        assert not shapely.contains_xy(shape, ring[:, 0], ring[:, 1]).any()
        # densely sampled path too (no chord cuts into the part)
        line = shapely.LineString(ring)
        s = shapely.line_interpolate_point(line, np.linspace(0, line.length, 400))
        assert shapely.distance(s, boundary).min() > KERF / 2 - 1e-3
    holes = [r for r, h in rings if h]
    for r in holes:  # a hole's path runs inside the hole
        assert Polygon(shape.interiors[0]).contains(Polygon(r))


def test_no_kerf_leaves_the_outline():
    shape = box(0, 0, 10, 10)
    ((ring, hole),) = kerf.cut_paths(shape, 0.0)
    assert not hole and Polygon(ring).equals(shape)


def test_narrow_gap_is_refused_with_part_and_place():
    prof = load_profile("plywood-3mm")  # kerf 0.2 + web 0.5 = 0.7 mm
    ok = spiral_sub_spring("S1.1", r0=40, turns=3, d=3.0, g=1.0)
    kerf.check_strip_gap(ok.id, strips.strip_polygon(ok.flat, 3.0), prof)
    bad = spiral_sub_spring("S1.2", r0=40, turns=3, d=3.0, g=0.5)
    with pytest.raises(LayoutError, match=r"part S1\.2: gap between windings is 0\.5\d mm at \("):
        kerf.check_strip_gap(bad.id, strips.strip_polygon(bad.flat, 3.0), prof)


def test_min_gap_finds_the_gap_and_ignores_the_strip_itself():
    sub = spiral_sub_spring(r0=40, turns=3, d=3.0, g=1.2)
    poly = strips.strip_polygon(sub.flat, 3.0)
    gap, _where = kerf.min_gap(poly, limit=1.5)
    assert gap == pytest.approx(1.2, abs=0.03)
    assert kerf.min_gap(poly, limit=1.0) is None  # the 3 mm across the strip is not a gap


@settings(max_examples=40, deadline=None)
@given(
    w=st.floats(2.0, 200.0), h=st.floats(2.0, 200.0), angle=st.floats(0.0, 360.0),
    k=st.floats(0.05, 0.5), hole=st.booleans(),
)
def test_offset_is_half_a_kerf_for_any_rectangle(w, h, angle, k, hole):
    import shapely.affinity

    shape = box(0, 0, w, h)
    if hole and min(w, h) > 4 * k + 1.0:
        shape = shape.difference(box(w / 4, h / 4, 3 * w / 4, 3 * h / 4))
    shape = shapely.affinity.rotate(shape, angle, origin=(0, 0))
    for ring, _ in kerf.cut_paths(shape, k):
        d = shapely.distance(shapely.points(ring), shape.boundary)
        assert np.allclose(d, k / 2, atol=1e-6)
