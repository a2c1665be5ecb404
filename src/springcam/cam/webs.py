"""Thin webs: material of a cut part too narrow to survive the laser.

A web narrower than the profile's ``min_web_mm`` chars through or breaks off. The test is a
morphological opening: erode the part by r = (min_web + kerf)/2 and grow it back by r
(mitred, so rectangular notches and slots come back exactly); material the opening loses
is narrower than 2r. The kerf is added because both beams that bound a web heat it from
either side and a positioning error of half a kerf is usual on a hobby laser.

Lost components smaller than ``MIN_AREA_MM2`` or shorter than ``MIN_LENGTH_R`` · r (the
tip of a wedge, a cusp of a tightly curled polyline, a corner the mitre cannot restore)
are not webs: they char a little at the tip, nothing breaks off.

    from springcam.cam.webs import thin_webs, remove_thin_webs
    webs = thin_webs(part.shape, min_web=0.5, kerf=0.2)   # [] when the part is sound
    fixed, removed = remove_thin_webs(part.shape, min_web=0.5, kerf=0.2)
"""

from __future__ import annotations

from dataclasses import dataclass

import shapely

#: lost material below this area (mm²) is a rounding of a corner, not a web
MIN_AREA_MM2 = 0.01
#: lost material shorter than this many r is a tip or a cusp, not a web (4r = 1.4 mm for
#: 0.5 mm min web + 0.2 mm kerf)
MIN_LENGTH_R = 4.0


@dataclass(frozen=True)
class ThinWeb:
    """One web of a part narrower than the limit (part frame, mm).

    width : mean width (area / length); length : its long side; at : a point inside it
    """

    width: float
    length: float
    area: float
    at: tuple[float, float]

    def describe(self) -> str:
        return (f"{self.width:.3f} mm wide over {self.length:.1f} mm at "
                f"({self.at[0]:.1f}, {self.at[1]:.1f})")


def web_radius(min_web: float, kerf: float) -> float:
    """Half of the narrowest web the check accepts."""
    return 0.5 * (float(min_web) + max(float(kerf), 0.0))


def _opened(shape, r: float):
    """Erosion then dilation by r (mitred). It may reach a little outside ``shape`` (a mitre
    beyond a corner): what the opening loses is ``shape`` minus this, exactly as minus its
    part inside ``shape``, without that intersection (half of the test on a long strip)."""
    inner = shape.buffer(-r, join_style="mitre", mitre_limit=10.0)
    return inner.buffer(r, join_style="mitre", mitre_limit=10.0)


def _lost(shape, r: float, *, slack: float = 1.0) -> list:
    """(lost polygon, length) of every web narrower than 2r; ``slack`` < 1 lowers the size
    thresholds (the repair cuts a little more than the check refuses, so that numerical
    noise of the opening never lets a web the repair kept fail the check)."""
    if shape.is_empty or r <= 0:
        return []
    # each piece on its own: the grown-back core of a neighbour touching it at a point
    # must not refill a web of this one
    # (in a canonical vertex order: the buffer's rounding depends on it, and a piece must
    # test the same as the plate it was cut from)
    parts = [shapely.orient_polygons(shapely.normalize(g)) for g in shapely.get_parts(shape)
             if g.geom_type == "Polygon"]
    # the pieces' losses are disjoint and each difference is valid: their parts, not their
    # union (which only nodes them again: a third of the test on a long strip)
    lost = [p for g in parts for p in shapely.get_parts(g.difference(_opened(g, r)))]
    out = []
    for g in lost:
        if g.geom_type != "Polygon" or g.area < slack * MIN_AREA_MM2:
            continue
        rect = shapely.minimum_rotated_rectangle(g)
        xy = shapely.get_coordinates(rect)[:4]
        sides = sorted(
            float(((xy[(k + 1) % 4] - xy[k]) ** 2).sum() ** 0.5) for k in range(2)
        )
        length = sides[-1]
        if length < slack * MIN_LENGTH_R * r:
            continue
        out.append((g, length))
    return out


def thin_webs(shape, *, min_web: float, kerf: float) -> list[ThinWeb]:
    """Every web of ``shape`` narrower than min_web + kerf, widest last."""
    r = web_radius(min_web, kerf)
    webs = []
    for g, length in _lost(shape, r):
        p = g.representative_point()
        webs.append(ThinWeb(float(g.area / length), float(length), float(g.area),
                            (float(p.x), float(p.y))))
    return sorted(webs, key=lambda w: w.width)


def remove_thin_webs(shape, *, min_web: float, kerf: float):
    """``shape`` without its thin webs (the cut around them merges), and what was removed.

    Only the thin webs go; every other edge stays exactly where it was.
    """
    r = web_radius(min_web, kerf)
    webs = []
    for _ in range(4):  # cutting one web can leave a sliver beside it: until none is left
        found = _lost(shape, r, slack=0.5)
        if not found:
            break
        cut = shapely.union_all([g for g, _ in found]).buffer(1e-6, join_style="mitre")
        for g, length in found:
            p = g.representative_point()
            webs.append(ThinWeb(float(g.area / length), float(length), float(g.area),
                                (float(p.x), float(p.y))))
        shape = shape.difference(cut)
    return shape, webs



def narrowest_web(shape, *, upto: float = 3.0, steps: int = 7) -> float:
    """The narrowest web of ``shape`` by bisection of the opening test (mm, ±upto/2^steps);
    ``upto`` if every web is at least that wide. For reports and benchmarks (slow)."""
    lo, hi = 0.0, float(upto)
    if not _lost(shape, 0.5 * hi):
        return hi
    for _ in range(steps):
        mid = 0.5 * (lo + hi)
        if _lost(shape, 0.5 * mid):
            hi = mid
        else:
            lo = mid
    return lo


__all__ = ["MIN_AREA_MM2", "MIN_LENGTH_R", "ThinWeb", "narrowest_web", "remove_thin_webs",
           "thin_webs", "web_radius"]
