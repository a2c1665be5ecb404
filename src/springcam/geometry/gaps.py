"""The narrowest gap outside a flat part: one measure for the springs' proof and for CAM.

The springs stage proves packability on the flat strip polygon, the CAM stage refuses a
part whose windings leave less than kerf + min web: both ask the same question of the same
polygon, so both use ``min_gap`` (else a proof passes that CAM then rejects).
"""

from __future__ import annotations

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


def min_gap(shape, *, limit: float, spacing: float | None = None):
    """Narrowest gap *outside* the polygon between two non-neighbouring boundary parts.

    Looks only for gaps narrower than ``limit``; returns (gap_mm, (x, y)) of the worst
    one, or None. Boundary points are sampled every ``spacing`` (default limit/4); a pair
    counts as a gap when the segment joining them runs outside the material and the two
    points are far apart along the boundary (not just either side of a corner).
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
        dist = np.linalg.norm(a - b, axis=1)
        dist[~outside] = np.inf
        i = int(np.argmin(dist))
        if worst is None or dist[i] < worst[0]:
            worst = (float(dist[i]), tuple(np.round((a[i] + b[i]) / 2, 2)))
    return worst
