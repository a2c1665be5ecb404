"""Slice loops → material regions in xy, by loop orientation (the one place for the rule).

The layering orients every slice loop by the face above it, so seen from +z a loop runs
counter-clockwise around material (an outer boundary) and clockwise around a hole. The
material a set of loops bounds is therefore *the outer loops minus the hole loops*. An
even–odd fill cannot say this: it reads a lone hole loop (the wall of a bore along the
axis, the inside of a torus lying flat) as a disk of material, which turns every
containment test on that layer around.

Orientation is a property of a loop's role, so callers take it from the input positions
(``LayeredMesh.vertices``) and may apply it to moved ones.
"""

from __future__ import annotations

import logging

import numpy as np

from springcam.typed import FloatArray

log = logging.getLogger(__name__)


def signed_areas(points2d, loops) -> FloatArray:
    """(k,) float: shoelace area of every loop, > 0 counter-clockwise seen from +z.

    points2d : (n, 2+) float, vertex positions (only x, y are used)
    loops : k sequences of vertex indices (closed: the last connects to the first)
    """
    p = np.asarray(points2d, float)
    lens = np.array([len(lp) for lp in loops], dtype=np.int64)
    out = np.zeros(len(lens))
    ok = lens >= 3
    if not ok.any():
        return out
    idx = np.concatenate([np.asarray(lp, np.int64) for lp, k in zip(loops, ok, strict=True) if k])
    starts = np.r_[0, np.cumsum(lens[ok])[:-1]]
    nxt = np.arange(1, len(idx) + 1)
    nxt[np.cumsum(lens[ok]) - 1] = starts  # every loop closes on its first vertex
    q = p[idx, :2]
    cross = q[:, 0] * q[nxt, 1] - q[nxt, 0] * q[:, 1]
    out[ok] = 0.5 * np.add.reduceat(cross, starts)
    return out


def loop_signs(points2d, loops) -> np.ndarray:
    """(k,) int: +1 for an outer loop (material inside), −1 for a hole loop, 0 if degenerate."""
    return np.sign(signed_areas(points2d, loops)).astype(np.int64)


def _polygon(points):
    import shapely

    poly = shapely.Polygon(points)
    return poly if poly.is_valid else shapely.make_valid(poly)


def _group(p, loops, signs) -> tuple[dict[int, list[int]], list[int]]:
    """Every hole loop's owner, the smallest outer loop around it: ``({outer: [holes]},
    orphans)``, orphans being holes inside no outer loop of the set."""
    from shapely import Point, prepared

    outer = [i for i, s in enumerate(signs) if s > 0 and len(loops[i]) >= 3]
    area = np.abs(signed_areas(p, [loops[i] for i in outer]))
    order = [outer[k] for k in np.argsort(area, kind="stable")]  # smallest: innermost owner
    prep = {i: prepared.prep(_polygon(p[loops[i], :2])) for i in order}
    owned: dict[int, list[int]] = {i: [] for i in outer}
    orphans = []
    for h, s in enumerate(signs):
        if s >= 0 or len(loops[h]) < 3:
            continue
        probe = Point(p[loops[h][0], :2])
        owner = next((i for i in order if prep[i].contains(probe)), None)
        (orphans if owner is None else owned[owner]).append(h)
    return owned, orphans


def loops_region(points2d, loops, signs, *, frame=None):
    """The material bounded by ``loops`` in xy: every outer loop minus the holes it owns
    (islands inside holes stay material), plus, for holes inside no outer loop, ``frame``
    minus those holes.

    points2d : (n, 2+) float, positions to build the polygons from
    loops : vertex index loops; signs : (k,) int from ``loop_signs`` (their roles)
    frame : shapely polygon standing for "everywhere" around holes that no outer loop of the
        set encloses (a side of a layer bounded by hole loops alone: material all around
        them); regions compared with each other must share it
    Returns a shapely geometry, or None if there is nothing to bound.
    """
    import shapely

    p = np.asarray(points2d, float)
    loops = [np.asarray(lp, np.int64) for lp in loops]
    signs = np.asarray(signs)
    owned, orphans = _group(p, loops, signs)

    def cut(base, holes):
        if not holes:
            return base
        return shapely.difference(base, shapely.union_all([_polygon(p[loops[h], :2]) for h in holes]))

    parts = [cut(_polygon(p[loops[i], :2]), hs) for i, hs in owned.items()]
    if orphans and frame is not None:
        parts.append(cut(frame, orphans))
    return shapely.union_all(parts) if parts else None


def plane_polygons(points2d, loops, signs) -> list[tuple[np.ndarray, list[np.ndarray]]]:
    """Group the loops of one plane into polygons with holes: ``[(outer, [holes…]), …]``.

    Every hole loop belongs to the smallest outer loop that contains it; a hole inside no
    outer loop (impossible for a whole plane of a closed, outward mesh) is left out.
    """
    p = np.asarray(points2d, float)
    loops = [np.asarray(lp, np.int64) for lp in loops]
    owned, orphans = _group(p, loops, np.asarray(signs))
    if orphans:
        log.debug("%d hole loops lie inside no outer loop of their plane; left out", len(orphans))
    return [(loops[i], [loops[h] for h in hs]) for i, hs in owned.items()]
