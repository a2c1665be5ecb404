import string

import numpy as np
import pytest
import shapely
from shapely.geometry import LineString, box

from springcam.cam import engrave


def test_font_has_printable_ascii_as_open_single_strokes():
    font = engrave._font()
    for ch in string.printable[:95]:
        assert ch in font, ch
        _w, strokes = font[ch]
        for s in strokes:
            assert s.ndim == 2 and s.shape[1] == 2 and len(s) >= 2
    # single strokes, not outlines: "I" is one straight line
    (stroke,) = font["I"][1]
    assert len(stroke) == 2


def test_text_height_and_width_scale():
    strokes = engrave.text_strokes("H", height=5.0)
    pts = np.vstack(strokes)
    assert pts[:, 1].min() == pytest.approx(0.0)
    assert pts[:, 1].max() == pytest.approx(5.0)
    assert engrave.text_width("S1.2", 4.0) == pytest.approx(2 * engrave.text_width("S1.2", 2.0))
    rotated = np.vstack(engrave.text_strokes("H", height=5.0, angle=np.pi / 2))
    assert rotated[:, 0].min() == pytest.approx(-5.0)


def test_text_along_follows_the_line():
    t = np.linspace(0, np.pi, 200)
    line = np.c_[40 * np.cos(t), 40 * np.sin(t)]
    strokes = engrave.text_along(line, "S1.1 UP", height=2.0, arrow=1)
    pts = np.vstack(strokes)
    d = shapely.distance(shapely.points(pts), LineString(line))
    assert d.max() <= 1.01 * 2.0 * 0.6 + 1e-6  # within about half the height of the line


def test_text_in_fits_the_polygon():
    poly = box(0, 0, 60, 12)
    strokes = engrave.text_in(poly, "H1a S1")
    assert strokes
    pts = np.vstack(strokes)
    assert shapely.contains_xy(poly, pts[:, 0], pts[:, 1]).all()
    assert engrave.text_in(box(0, 0, 0.5, 0.5), "H1a") == []


def test_contact_ticks_cross_the_strip():
    t = np.linspace(0, 2 * np.pi, 400)
    curve = np.c_[30 * np.cos(t), 30 * np.sin(t)]
    ticks = engrave.contact_ticks(curve, [[30.2, 0.0], [0.0, -29.9]], d=3.0)
    assert len(ticks) == 2
    a, b = ticks[0]
    assert np.linalg.norm(b - a) == pytest.approx(0.7 * 3.0, rel=1e-6)
    # radial (perpendicular to the curve) and on the inside
    assert abs(a[1]) < 0.05 and abs(b[1]) < 0.05
    assert 30 - 3 < b[0] < a[0] < 30
