"""Plane-curve helpers shared by strips, engraving and holders (which side a winding is on).

One owner for the rule "the strip lies on the side the curve turns towards": strips build
the strip there, engraving puts its ticks across it, holders cut their notches to fit it.
"""

from __future__ import annotations

import numpy as np


def turning(curve) -> np.ndarray:
    """(n,) cumulative signed turning of the tangent along ``curve`` (rad, 0 at the start).

    curve : (n, 2) float without repeated points
    """
    seg = np.diff(np.asarray(curve, dtype=np.float64), axis=0)
    ang = np.unwrap(np.arctan2(seg[:, 1], seg[:, 0]))
    ang = ang - ang[0]
    return np.r_[ang[:1], 0.5 * (ang[:-1] + ang[1:]), ang[-1:]]


def inward_sign(curve) -> float:
    """+1 if the inside of the winding is to the left of the curve's direction, else −1.

    curve : (n, 2+) float (only x, y are used; repeated points are skipped). The inside is
    the side the curve turns towards overall; a straight curve uses its chord's side of the
    centroid.
    """
    c = np.asarray(curve, dtype=np.float64)[:, :2]
    seg = np.diff(c, axis=0)
    seg = seg[np.linalg.norm(seg, axis=1) > 1e-12]
    ang = np.unwrap(np.arctan2(seg[:, 1], seg[:, 0]))
    total = ang[-1] - ang[0] if len(ang) else 0.0
    if abs(total) < 1e-9:
        m = c.mean(axis=0)
        dv = c[-1] - c[0]
        cross = dv[0] * (m[1] - c[0, 1]) - dv[1] * (m[0] - c[0, 0])
        return 1.0 if cross >= 0 else -1.0
    return 1.0 if total > 0 else -1.0
