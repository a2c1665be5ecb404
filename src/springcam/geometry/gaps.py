"""The narrowest gap outside a flat part: one measure for the springs' proof and for CAM.

The springs stage proves packability on the flat strip polygon, the CAM stage refuses a
part whose windings leave less than kerf + min web: both ask the same question of the same
polygon, so both use ``min_gap`` (else a proof passes that CAM then rejects).
"""

from __future__ import annotations

import math

import numpy as np
import shapely
from scipy.spatial import cKDTree


def polygon_rings(geom):
    """(ring (k, 2), is_hole) of every ring of a Polygon or MultiPolygon."""
    polys = [geom] if geom.geom_type == "Polygon" else list(geom.geoms)
    for p in polys:
        yield np.asarray(p.exterior.coords), False
        for r in p.interiors:
            yield np.asarray(r.coords), True


def apart_along(flat, phi, d: float, *, turns: float = 0.5, spacing: float = 0.25):
    """``keep`` for ``min_gap`` on the strip (width ``d``, either side) of the curve
    ``flat`` (n, 2) with winding parameter ``phi``: a pair of boundary points counts when
    the windings they lie on are at least ``turns`` apart.

    Two windings, or a strip's end and the winding beside it, are a turn apart. A sharp
    concave crease of a contour (the crotch between two arms) gives a V-notch in one
    winding whose sides are closer than g near its apex: that wedge is waste beside one
    winding, it lifts with it and the laser cuts it as a rounded corner. Where two
    windings' strips run into each other the outline has such a wedge too, but its sides
    are a turn apart: it stays a gap. A boundary point lies on the curve or on its offset
    by d, so it takes the φ of the nearest point of those (resampled every ``spacing``).
    """
    flat = np.asarray(flat, dtype=np.float64)
    phi = np.asarray(phi, dtype=np.float64)
    cum = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(flat, axis=0), axis=1))]
    s = np.linspace(0.0, cum[-1], max(int(np.ceil(cum[-1] / spacing)), 2) + 1)
    pts = np.c_[np.interp(s, cum, flat[:, 0]), np.interp(s, cum, flat[:, 1])]
    ph = np.interp(s, cum, phi)
    tangent = np.gradient(pts, axis=0)
    tangent /= np.maximum(np.linalg.norm(tangent, axis=1, keepdims=True), 1e-12)
    normal = np.c_[-tangent[:, 1], tangent[:, 0]] * float(d)
    tree = cKDTree(np.vstack([pts, pts + normal, pts - normal]))
    tags = np.concatenate([ph, ph, ph])

    def keep(a, b):
        return np.abs(tags[tree.query(a)[1]] - tags[tree.query(b)[1]]) >= turns

    return keep


def min_gap(shape, *, limit: float, spacing: float | None = None, keep=None):
    """Narrowest gap *outside* the polygon between two non-neighbouring boundary parts.

    Looks only for gaps narrower than ``limit``; returns (gap_mm, (x, y)) of the worst
    one, or None. Boundary points are sampled every ``spacing`` (default limit/4); a pair
    counts as a gap when the segment joining them runs outside the material and the two
    points are far apart along the boundary (not just either side of a corner) and, given
    ``keep`` ((k, 2) points, (k, 2) points → (k,) bool, e.g. ``apart_along``), kept by it.
    """
    spacing = spacing or max(limit / 4, 0.02)
    worst = None
    for ring, _ in polygon_rings(shape):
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
        if keep is not None:
            outside[outside] = keep(a[outside], b[outside])
            if not outside.any():
                continue
        dist = np.linalg.norm(a - b, axis=1)
        dist[~outside] = np.inf
        i = int(np.argmin(dist))
        if worst is None or dist[i] < worst[0]:
            worst = (float(dist[i]), tuple(np.round((a[i] + b[i]) / 2, 2)))
    return worst


def closest_pairs(a, b, *, guess: float = 1.0, measured: int = 4):
    """(rows, distances): ``shapely.distance(a[rows], b[rows])`` for the only pairs
    (a[i], b[i]) of polygons that can be the closest one; every other pair is farther
    apart than all of these, so the argmin over ``rows`` is the argmin over all.

    GEOS measures polygon to polygon by every pair of segments (a long strip against the
    next winding: 3-5 ms a pair), but answers "within t?" on prepared geometries from an
    index of segments (0.2 ms). So a threshold t, from ``guess`` (mm), is raised or
    bisected until 1 to ``measured`` pairs lie within it, and only those are measured.
    The geometries of ``a`` are prepared in place.
    """
    a = np.asarray(a, dtype=object)
    b = np.asarray(b, dtype=object)
    n = len(a)
    if n <= measured or shapely.is_empty(np.concatenate([a, b])).any():
        return np.arange(n), shapely.distance(a, b)
    shapely.prepare(a)
    lo, hi, t, within = 0.0, math.inf, float(guess), None
    for _ in range(12):
        w = shapely.dwithin(a, b, t)
        count = int(w.sum())
        if 0 < count <= measured:
            within = w
            break
        if count == 0:
            lo = t
        else:
            hi, within = t, w
        t = 4.0 * t if math.isinf(hi) else 0.5 * (lo + hi)
    else:
        t = hi
    if within is None:  # nothing within any threshold tried
        return np.arange(n), shapely.distance(a, b)
    rows = np.flatnonzero(within)
    dist = shapely.distance(a[rows], b[rows])
    if dist.min() >= t * (1.0 - 1e-9):  # the closest is at t itself: "within" could round
        return np.arange(n), shapely.distance(a, b)
    return rows, dist
