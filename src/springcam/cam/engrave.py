"""Engraving: a single-stroke font (Hershey Roman Simplex), part labels and contact marks.

Every stroke is an open polyline the laser follows once (no outlines, no fills), so a label
costs a few centimetres of engraving. The glyph table ships as package data
(``data/fonts/hershey-simplex.json``: per character its advance width and strokes in font
units, cap height 21, baseline at y = 0).
"""

from __future__ import annotations

import functools
import json
from pathlib import Path

import numpy as np

from springcam.cam.curves import inward_sign

FONT_FILE = Path(__file__).resolve().parents[1] / "data" / "fonts" / "hershey-simplex.json"
CAP_UNITS = 21.0  # Hershey cap height in font units
MAX_TEXT_MM = 5.0
MIN_TEXT_MM = 0.8


@functools.cache
def _font() -> dict[str, tuple[float, tuple[np.ndarray, ...]]]:
    data = json.loads(FONT_FILE.read_text())
    return {
        ch: (float(w), tuple(np.asarray(s, dtype=np.float64) for s in strokes))
        for ch, (w, strokes) in data["glyphs"].items()
    }


def _glyph(ch: str):
    font = _font()
    return font.get(ch) or font.get(ch.upper()) or font["?"]


def text_width(text: str, height: float) -> float:
    """Advance width of ``text`` at cap height ``height`` (mm)."""
    return sum(_glyph(c)[0] for c in text) * height / CAP_UNITS


def text_strokes(text: str, *, height: float, origin=(0.0, 0.0), angle: float = 0.0,
                 centre: bool = False) -> list[np.ndarray]:
    """Strokes of ``text`` on a straight baseline.

    height : cap height, mm; origin : start of the baseline (or its middle with ``centre``,
    which also centres vertically); angle : baseline direction, rad.
    Returns a list of (k, 2) open polylines.
    """
    k = height / CAP_UNITS
    x0 = -text_width(text, height) / 2 if centre else 0.0
    y0 = -height / 2 if centre else 0.0
    out, x = [], x0
    for ch in text:
        w, strokes = _glyph(ch)
        for s in strokes:
            out.append(s * k + (x, y0))
        x += w * k
    c, s = np.cos(angle), np.sin(angle)
    rot = np.array([[c, s], [-s, c]])
    return [p @ rot + origin for p in out]


def arrow_strokes(length: float) -> list[np.ndarray]:
    """An arrow along +x from the origin: shaft and head, (k, 2) polylines."""
    head = 0.35 * length
    return [
        np.array([[0.0, 0.0], [length, 0.0]]),
        np.array([[length - head, head * 0.6], [length, 0.0], [length - head, -head * 0.6]]),
    ]


def strip_text_height(d: float) -> float:
    """Cap height that fits across a strip of width ``d`` with a margin."""
    return float(np.clip(0.55 * d, MIN_TEXT_MM, MAX_TEXT_MM))


def _arclength(line: np.ndarray) -> np.ndarray:
    return np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(line, axis=0), axis=1))]


def _frame_at(line, s_cum, s):
    """Point and unit tangent of ``line`` at arc length ``s``."""
    s = float(np.clip(s, 0.0, s_cum[-1]))
    i = int(np.clip(np.searchsorted(s_cum, s, side="right") - 1, 0, len(line) - 2))
    seg = line[i + 1] - line[i]
    ln = np.linalg.norm(seg)
    t = seg / ln if ln > 0 else np.array([1.0, 0.0])
    p = line[i] + t * (s - s_cum[i])
    return p, t


def text_along(line, text: str, *, height: float, start: float | None = None,
               arrow: int = 0) -> list[np.ndarray]:
    """Strokes of ``text`` following the polyline ``line`` ((k, 2), e.g. a strip's centre line),
    centred on it, each glyph rotated to the local tangent.

    start : arc length where the text begins (default: a little in from the start);
    arrow : +1 / −1 adds an arrow after the text pointing along / against the line.
    """
    line = np.asarray(line, dtype=np.float64)
    if len(line) < 2:
        return []
    s_cum = _arclength(line)
    need = text_width(text, height) + (3.5 * height if arrow else 0.0)
    if need > 0.8 * s_cum[-1]:  # a short strip: smaller text so it stays on the strip
        height = max(MIN_TEXT_MM, height * 0.8 * s_cum[-1] / need)
    k = height / CAP_UNITS
    s = min(2.0 * height, 0.1 * s_cum[-1]) if start is None else start
    out = []
    for ch in text:
        w, strokes = _glyph(ch)
        p, t = _frame_at(line, s_cum, s + w * k / 2)
        nrm = np.array([-t[1], t[0]])
        for st in strokes:
            local = st * k - (w * k / 2, height / 2)
            out.append(p + local[:, :1] * t + local[:, 1:] * nrm)
        s += w * k
    if arrow:
        ln = 2.5 * height
        a0, a1 = (s + 0.5 * height, s + 0.5 * height + ln)
        base, t = _frame_at(line, s_cum, a0)
        tip, _ = _frame_at(line, s_cum, a1)
        if arrow < 0:
            base, tip = tip, base
        axis = tip - base
        n = np.linalg.norm(axis)
        if n > 0:
            u = axis / n
            v = np.array([-u[1], u[0]])
            for st in arrow_strokes(n):
                out.append(base + st[:, :1] * u + st[:, 1:] * v)
    return out


def text_in(shape, text: str, *, max_height: float = MAX_TEXT_MM, arrow: bool = True):
    """Straight strokes of ``text`` (plus an "up" arrow along +y) placed inside the polygon
    ``shape`` at its pole of inaccessibility, shrunk until the text's box fits."""
    from shapely import box, contains
    from shapely.ops import polylabel

    poly = shape if shape.geom_type == "Polygon" else max(shape.geoms, key=lambda p: p.area)
    centre = polylabel(poly, tolerance=0.1)
    height = max_height
    while height >= MIN_TEXT_MM:
        w = text_width(text, height) + (1.2 * height if arrow else 0.0)
        h = height * (2.2 if arrow else 1.0)
        cx, cy = centre.x, centre.y
        if contains(poly, box(cx - w / 2 - 0.3, cy - h / 2 - 0.3, cx + w / 2 + 0.3,
                              cy + h / 2 + 0.3)):
            x0 = cx - w / 2
            out = text_strokes(text, height=height, origin=(x0, cy - height / 2))
            if arrow:
                ax = x0 + text_width(text, height) + 0.6 * height
                for st in arrow_strokes(1.8 * height):
                    out.append(st[:, ::-1] + (ax, cy - 0.9 * height))
            return out
        height *= 0.8
    return []


def contact_ticks(curve, points, *, d: float, inset: float = 0.15) -> list[np.ndarray]:
    """Ticks across a strip at the curve points nearest ``points`` ((k, 2)).

    The strip lies on the inside of ``curve`` (its outer edge); each tick is a straight
    segment along the inward normal from ``inset·d`` to ``(1 − inset)·d``.
    """
    curve = np.asarray(curve, dtype=np.float64)
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    if len(pts) == 0 or len(curve) < 2:
        return []
    side = inward_sign(curve)
    a, b = curve[:-1], curve[1:]
    ab = b - a
    l2 = np.maximum((ab**2).sum(axis=1), 1e-18)
    out = []
    for p in pts:
        t = np.clip(((p - a) * ab).sum(axis=1) / l2, 0.0, 1.0)
        foot = a + t[:, None] * ab
        i = int(np.argmin(((foot - p) ** 2).sum(axis=1)))
        tan = ab[i] / np.sqrt(l2[i])
        nrm = side * np.array([-tan[1], tan[0]])
        out.append(np.array([foot[i] + inset * d * nrm, foot[i] + (1 - inset) * d * nrm]))
    return out


def strokes_length(strokes) -> float:
    return float(sum(np.linalg.norm(np.diff(s, axis=0), axis=1).sum() for s in strokes))


def notch_labels(shape, notches, *, height: float = 2.0, gap: float = 1.0) -> list[np.ndarray]:
    """Sub-spring ids engraved on a holder beside the lowest notch of each sub-spring.

    shape : the holder polygon in its (u, z) frame; notches : ``cam.holders.Notch`` values
    (u, z = the strip's outer edge, ``inward`` = ±1 the direction the notch goes, depth).
    The text sits ``gap`` beyond the notch's bottom, centred on its z, read left to right;
    it is left out (or drawn smaller) where it would not fit inside the plate.
    """
    from shapely import box, contains

    lowest: dict[tuple[str, int], object] = {}
    for n in notches:
        key = (n.sub_spring_id, int(n.inward))
        if key not in lowest or n.z < lowest[key].z:
            lowest[key] = n
    poly = shape if shape.geom_type == "Polygon" else shape.buffer(0)
    out: list[np.ndarray] = []
    for (sid, inward), n in sorted(lowest.items()):
        for h in (height, 0.7 * height, 0.5 * height):
            w = text_width(sid, h)
            near = n.u + inward * (n.depth + gap)
            x0 = near if inward > 0 else near - w
            if contains(poly, box(x0 - 0.3, n.z - h / 2 - 0.3, x0 + w + 0.3, n.z + h / 2 + 0.3)):
                out += text_strokes(sid, height=h, origin=(x0, n.z - h / 2))
                break
    return out
