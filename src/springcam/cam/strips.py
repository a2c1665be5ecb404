"""Flat strips: every sub-spring's projected curve becomes a part of width d.

The flat curve (``SubSpring.flat``) is the strip's *outer* edge; the strip lies on the inside
of the winding (the side the spiral turns towards), so the spring's windings keep their
horizontal offset of d + g. Two cut styles:

``strip``  (default) the strip polygon's whole outline is cut: both edges, plus the ends.
``single`` one cut line runs in the middle of the gap between neighbouring windings, so the
           material between two passes of that line *is* the strip (no waste, about half
           the cut length); only the outermost turn's outer edge and the innermost turn's
           inner edge are cut as outline.
"""

from __future__ import annotations

import logging
from enum import StrEnum

import numpy as np
from shapely.geometry import LineString, Polygon

from springcam.cam import engrave
from springcam.cam.curves import inward_sign, turning
from springcam.cam.model import Part
from springcam.errors import GeometryError, InputError

log = logging.getLogger(__name__)


class OptionEnum(StrEnum):
    """An option that accepts its name or the enum and rejects anything else (shapely's
    ``ParamEnum``)."""

    @classmethod
    def parse(cls, value):
        if isinstance(value, cls):
            return value
        if isinstance(value, str):
            key = value.strip().lower()
            for member in cls:
                if member.value == key or member.name.lower() == key:
                    return member
        valid = ", ".join(m.value for m in cls)
        raise InputError(f"unknown {cls.__name__} {value!r}; valid: {valid}")


class CutStyle(OptionEnum):
    STRIP = "strip"
    SINGLE = "single"


# ----------------------------------------------------------------------------- curve helpers


def _clean(flat) -> np.ndarray:
    """(n, 2) curve without repeated points."""
    c = np.asarray(flat, dtype=np.float64)[:, :2]
    if len(c) < 2:
        raise GeometryError(f"a sub-spring curve needs ≥ 2 points, found {len(c)}")
    keep = np.r_[True, np.linalg.norm(np.diff(c, axis=0), axis=1) > 1e-9]
    return c[keep]


def _as_line(geom, what: str) -> np.ndarray:
    if geom.geom_type == "MultiLineString":
        geom = max(geom.geoms, key=lambda g: g.length)
    if geom.is_empty or geom.geom_type != "LineString":
        raise GeometryError(f"offsetting {what} failed; the winding is too tight for the strip")
    return np.asarray(geom.coords)


def outer_to_inner(curve: np.ndarray) -> np.ndarray:
    """The curve oriented to start at its outer end (largest distance from its centroid)."""
    c = curve.mean(axis=0)
    k = max(2, len(curve) // 20)
    r0 = np.linalg.norm(curve[:k] - c, axis=1).mean()
    r1 = np.linalg.norm(curve[-k:] - c, axis=1).mean()
    return curve if r0 >= r1 else curve[::-1].copy()


def centreline(curve: np.ndarray, d: float) -> np.ndarray:
    """(k, 2) the strip's centre line (the curve moved d/2 to the inside)."""
    curve = _clean(curve)
    return _as_line(LineString(curve).offset_curve(inward_sign(curve) * d / 2), "the centre line")


# ----------------------------------------------------------------------------- polygons


def strip_polygon(flat, d: float) -> Polygon:
    """The strip of width ``d`` on the inside of the winding of ``flat`` ((n, 2) curve)."""
    curve = _clean(flat)
    if d <= 0:
        raise InputError(f"strip width d must be > 0, got {d}")
    poly = LineString(curve).buffer(inward_sign(curve) * d, single_sided=True, quad_segs=8)
    if poly.geom_type != "Polygon" or not poly.is_valid:
        poly = poly.buffer(0)
    if poly.geom_type != "Polygon":
        raise GeometryError(
            f"the strip of width {d} mm self-overlaps (got {poly.geom_type}); "
            "raise h or a_min so the windings are further apart"
        )
    return poly


def single_cut_geometry(flat, d: float, g: float) -> tuple[Polygon, tuple[np.ndarray, ...]]:
    """Footprint and interior cut line of the ``single`` cut style.

    Returns the footprint polygon (outer turn's outer edge + start cap, innermost turn's inner
    edge as a hole boundary) and the open mid-gap cut line between the windings. With less
    than one turn there is no neighbour: the strip polygon and no interior line.
    """
    curve = outer_to_inner(_clean(flat))
    s = inward_sign(curve)
    tau = np.abs(turning(curve))
    if tau[-1] < 2 * np.pi + 1e-6:
        return strip_polygon(curve, d), ()
    mid = _as_line(LineString(curve).offset_curve(-s * g / 2, quad_segs=8), "the gap line")
    inner = _as_line(LineString(curve).offset_curve(s * (d + g / 2), quad_segs=8), "the inner edge")
    mt, it = np.abs(turning(mid)), np.abs(turning(inner))
    k = int(np.searchsorted(mt, mt[0] + 2 * np.pi))
    j = int(np.searchsorted(it, it[-1] - 2 * np.pi))
    outer_ring = mid[: k + 1]
    hole = inner[j:]
    shell = Polygon(outer_ring)
    if not shell.is_valid:
        shell = shell.buffer(0)
    hole_poly = Polygon(np.vstack([hole, mid[-1:]]))
    if not hole_poly.is_valid:
        hole_poly = hole_poly.buffer(0)
    foot = shell.difference(hole_poly)
    if foot.geom_type != "Polygon":
        foot = max(getattr(foot, "geoms", [foot]), key=lambda p: p.area)
    line = mid[k:]
    return foot, (line,) if len(line) >= 2 else ()


# ----------------------------------------------------------------------------- parts


def make_strip(
    sub,
    *,
    d: float,
    g: float,
    style: CutStyle | str = CutStyle.STRIP,
    contacts=None,
    label: str | None = None,
    text_height: float | None = None,
) -> Part:
    """One sub-spring → a strip ``Part`` (kind "strip", role "spring").

    contacts : (k, 2) points on (or near) the flat curve where a holder touches the strip;
               each gets a tick mark engraved across the strip.
    """
    style = CutStyle.parse(style)
    curve = _clean(sub.flat)
    strip = strip_polygon(curve, d)
    if style is CutStyle.SINGLE:
        shape, lines = single_cut_geometry(curve, d, g)
    else:
        shape, lines = strip, ()
    label = label if label is not None else f"{sub.id} UP"
    marks = engrave.contact_ticks(curve, contacts, d=d) if contacts is not None else []
    cl = centreline(curve, d)
    up_dir = 1 if _rises(sub) else -1
    text = engrave.text_along(cl, label, height=text_height or engrave.strip_text_height(d),
                              arrow=up_dir)
    return Part(
        id=sub.id,
        kind="strip",
        role="spring",
        shape=shape,
        cut_lines=lines,
        engrave=tuple(marks) + tuple(text),
        label=label,
    )


def _rises(sub) -> bool:
    """True if z increases along ``flat`` (the engraved arrow points to the top)."""
    pts = np.asarray(sub.points)
    return len(pts) < 2 or pts[-1, 2] >= pts[0, 2]


def make_strips(springs, *, style=CutStyle.STRIP, contacts=None) -> tuple[Part, ...]:
    """Every sub-spring of a ``SpringSet`` → strip parts (in sub-spring order).

    contacts : optional mapping sub-spring id → (k, 2) contact points for tick marks.
    """
    contacts = contacts or {}
    return tuple(
        make_strip(s, d=springs.d, g=springs.g, style=style, contacts=contacts.get(s.id))
        for s in springs.sub_springs
    )


def cut_length(part: Part) -> float:
    """Length of everything cut for ``part`` (outline rings + open cut lines), mm, no kerf."""
    rings = [part.shape.exterior, *part.shape.interiors] if part.shape.geom_type == "Polygon" else [
        r for p in part.shape.geoms for r in (p.exterior, *p.interiors)
    ]
    total = sum(r.length for r in rings)
    total += sum(float(np.linalg.norm(np.diff(c, axis=0), axis=1).sum()) for c in part.cut_lines)
    return float(total)


def cut_lengths_by_style(springs, made=(), made_style=None) -> dict[str, float]:
    """Total strip cut length for each cut style (mm), for the plan's comparison.

    made : strip parts already cut in ``made_style`` (CAM's own): their lengths are taken
        as they are, the other styles' shapes are made here
    """
    done = {p.id: p for p in made} if made_style is not None else {}
    made_style = CutStyle.parse(made_style) if made_style is not None else None
    out = {}
    for style in CutStyle:
        total = 0.0
        for s in springs.sub_springs:
            if style is made_style and s.id in done:
                total += cut_length(done[s.id])
                continue
            curve = _clean(s.flat)
            if style is CutStyle.SINGLE:
                shape, lines = single_cut_geometry(curve, springs.d, springs.g)
            else:
                shape, lines = strip_polygon(curve, springs.d), ()
            total += cut_length(Part(id=s.id, kind="strip", role="spring", shape=shape,
                                     cut_lines=lines))
        out[style.value] = round(total, 3)
    return out


__all__ = [
    "CutStyle",
    "OptionEnum",
    "centreline",
    "cut_length",
    "cut_lengths_by_style",
    "make_strip",
    "make_strips",
    "single_cut_geometry",
    "strip_polygon",
]
