"""Kerf compensation and the narrow-gap check.

The laser removes a line of width ``kerf``; its centre must run ``kerf/2`` away from the
material kept: outward around an outline, into the hole for a hole. That is a round-joined
offset of the part polygon by +kerf/2 (the beam is a disc, so round joins are the exact
path around convex corners). Open cut lines (``single`` style) are cut as they are.
"""

from __future__ import annotations

import numpy as np
import shapely
from shapely.geometry import Polygon

from springcam import tol as tolerances
from springcam.errors import LayoutError
from springcam.geometry.gaps import min_gap
from springcam.geometry.gaps import polygon_rings as _rings

__all__ = ["QUAD_SEGS", "check_strip_gap", "cut_paths", "min_gap", "offset_shape"]

QUAD_SEGS = 16


def offset_shape(shape, kerf: float):
    """The part polygon grown by kerf/2 (its boundary is the beam's centre path)."""
    if kerf <= 0:
        return shape
    return shape.buffer(kerf / 2, quad_segs=QUAD_SEGS, join_style="round")




def cut_paths(shape, kerf: float) -> list[tuple[np.ndarray, bool]]:
    """Closed beam paths ((k, 2), first == last) for a part outline, each with ``is_hole``.

    Outer rings run counter-clockwise, holes clockwise (shapely's orientation after
    ``orient``), so every path keeps the material on the same (left/right) side.
    """
    grown = shapely.orient_polygons(offset_shape(shape, kerf)) if hasattr(
        shapely, "orient_polygons") else offset_shape(shape, kerf)
    return list(_rings(grown))


def check_strip_gap(part_id: str, strip: Polygon, profile, *, keep=None) -> None:
    """Refuse a strip whose windings are closer than kerf + min web (``LayoutError``).

    Checked on the strip polygon (width d) whatever the cut style: with ``strip`` the web
    left between two kerfs must hold, with ``single`` the strips must not be narrower than d.
    ``keep`` filters the pairs as in the springs' proof (``geometry.gaps.apart_along``:
    the sides of a notch in one winding are not a gap).
    """
    need = profile.min_gap_mm - tolerances.GAP_MM
    found = min_gap(strip, limit=need, keep=keep) if need > 0 else None
    if found is not None:
        gap, (x, y) = found
        raise LayoutError(
            f"part {part_id}: gap between windings is {gap:.2f} mm at ({x:.1f}, {y:.1f}) "
            f"(spring frame, mm), narrower than kerf + min web = {profile.kerf_mm:g} + "
            f"{profile.min_web_mm:g} mm ({profile.name}); raise the gap g or h, or use a "
            "profile with a narrower kerf"
        )
