"""Kerf compensation and the narrow-gap check.

The laser removes a line of width ``kerf``; its centre must run ``kerf/2`` away from the
material kept: outward around an outline, into the hole for a hole. That is a round-joined
offset of the part polygon by +kerf/2 (the beam is a disc, so round joins are the exact
path around convex corners). Open cut lines (``single`` style) are cut as they are.
"""

from __future__ import annotations

import numpy as np
import shapely
from scipy.spatial import cKDTree
from shapely.geometry import Polygon

from springcam import tol as tolerances
from springcam.errors import LayoutError

QUAD_SEGS = 16


def offset_shape(shape, kerf: float):
    """The part polygon grown by kerf/2 (its boundary is the beam's centre path)."""
    if kerf <= 0:
        return shape
    return shape.buffer(kerf / 2, quad_segs=QUAD_SEGS, join_style="round")


def _rings(geom):
    polys = [geom] if geom.geom_type == "Polygon" else list(geom.geoms)
    for p in polys:
        yield np.asarray(p.exterior.coords), False
        for r in p.interiors:
            yield np.asarray(r.coords), True


def cut_paths(shape, kerf: float) -> list[tuple[np.ndarray, bool]]:
    """Closed beam paths ((k, 2), first == last) for a part outline, each with ``is_hole``.

    Outer rings run counter-clockwise, holes clockwise (shapely's orientation after
    ``orient``), so every path keeps the material on the same (left/right) side.
    """
    grown = shapely.orient_polygons(offset_shape(shape, kerf)) if hasattr(
        shapely, "orient_polygons") else offset_shape(shape, kerf)
    return list(_rings(grown))


def min_gap(shape, *, limit: float, spacing: float | None = None):
    """Narrowest gap *outside* the polygon between two non-neighbouring boundary parts.

    Looks only for gaps narrower than ``limit``; returns (gap_mm, (x, y)) of the worst
    one, or None. Boundary points are sampled every ``spacing`` (default limit/4); a pair
    counts as a gap when the segment joining them runs outside the material and the two
    points are far apart along the boundary (not just either side of a corner).
    """
    spacing = spacing or max(limit / 4, 0.02)
    worst = None
    for ring, _ in _rings(shape):
        cum = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(ring, axis=0), axis=1))]
        length = float(cum[-1])
        n = max(int(np.ceil(length / spacing)), 8)
        s = np.linspace(0.0, length, n, endpoint=False)
        pts = np.c_[np.interp(s, cum, ring[:, 0]), np.interp(s, cum, ring[:, 1])]
        tree = cKDTree(pts)
        pairs = tree.query_pairs(limit, output_type="ndarray")
        if len(pairs) == 0:
            continue
        along = np.abs(s[pairs[:, 0]] - s[pairs[:, 1]])
        along = np.minimum(along, length - along)
        pairs = pairs[along > 2.5 * limit + 2 * spacing]
        if len(pairs) == 0:
            continue
        a, b = pts[pairs[:, 0]], pts[pairs[:, 1]]
        mids = np.vstack([(3 * a + b) / 4, (a + b) / 2, (a + 3 * b) / 4])
        outside = ~shapely.contains_xy(shape, mids[:, 0], mids[:, 1]).reshape(3, -1).any(axis=0)
        if not outside.any():
            continue
        dist = np.linalg.norm(a - b, axis=1)
        dist[~outside] = np.inf
        i = int(np.argmin(dist))
        if worst is None or dist[i] < worst[0]:
            worst = (float(dist[i]), tuple(np.round((a[i] + b[i]) / 2, 2)))
    return worst


def check_strip_gap(part_id: str, strip: Polygon, profile) -> None:
    """Refuse a strip whose windings are closer than kerf + min web (``LayoutError``).

    Checked on the strip polygon (width d) whatever the cut style: with ``strip`` the web
    left between two kerfs must hold, with ``single`` the strips must not be narrower than d.
    """
    need = profile.min_gap_mm - tolerances.GAP_MM
    found = min_gap(strip, limit=need) if need > 0 else None
    if found is not None:
        gap, (x, y) = found
        raise LayoutError(
            f"part {part_id}: gap between windings is {gap:.2f} mm at ({x:.1f}, {y:.1f}) "
            f"(spring frame, mm), narrower than kerf + min web = {profile.kerf_mm:g} + "
            f"{profile.min_web_mm:g} mm ({profile.name}); raise the gap g or h, or use a "
            "profile with a narrower kerf"
        )
