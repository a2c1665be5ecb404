"""Sheet layout: place parts of one material on as few sheets as possible.

Bottom-left fill over candidate positions with rotations. Big parts go first; a candidate
position is the sheet corner, a spot right of / above a placed part, or the free space
inside a placed part (the middle of a spiral is empty, small parts fit there). The first
feasible candidate of every rotation is slid down and left while it stays feasible; the
rotation whose top edge ends lowest wins. Collision tests use each placed part grown by the
spacing (prepared, so ``intersects`` is fast) and bounding boxes to skip far parts.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np
import shapely
from shapely import affinity
from shapely.ops import polylabel

from springcam.cam.model import Part, Placement, Sheet
from springcam.errors import PartTooBigError

log = logging.getLogger(__name__)

#: web left between the kerfs of two neighbouring parts (mm); spacing = kerf + this
PART_MARGIN_MM = 1.0
#: simplification of the collision geometry (mm); compensated in the spacing
SIMPLIFY_MM = 0.05
BASE_ANGLES = (0.0, 90.0, 180.0, 270.0)


def placed_geometry(geom, placement: Placement):
    """``geom`` (part frame) moved onto the sheet by ``placement``."""
    g = affinity.rotate(geom, placement.angle_deg, origin=(0.0, 0.0))
    return affinity.translate(g, *placement.offset)


def place_points(points, placement: Placement) -> np.ndarray:
    """(k, 2) part-frame points → sheet frame."""
    a = math.radians(placement.angle_deg)
    c, s = math.cos(a), math.sin(a)
    p = np.asarray(points, dtype=np.float64)
    return p @ np.array([[c, s], [-s, c]]) + np.asarray(placement.offset)


class _Movable:
    """A geometry that can be shifted cheaply: one private copy whose coordinates are
    overwritten in place (3× faster than ``affinity.translate`` in the candidate loop)."""

    def __init__(self, geom):
        self.geom = geom
        self._coords = shapely.get_coordinates(geom)
        self._work = np.array([shapely.from_wkb(shapely.to_wkb(geom))], dtype=object)

    def at(self, dx: float, dy: float):
        shapely.set_coordinates(self._work, self._coords + (dx, dy))
        return self._work[0]


@dataclass
class _Open:
    """A sheet being filled."""

    index: int
    placements: list
    grown: list  # prepared collision geometries (placed part grown by spacing)
    bounds: list  # their bounds
    free: list  # [region, its bounds, its pole of inaccessibility or None]: free regions
    # inside placed parts (hole candidates)
    area: float = 0.0
    tree: object = None  # STRtree of ``grown`` (rebuilt after each placement)


def _angles(shape) -> list[float]:
    out = list(BASE_ANGLES)
    try:
        mrr = shape.minimum_rotated_rectangle
        xy = np.asarray(mrr.exterior.coords)
        e = xy[1] - xy[0]
        a = math.degrees(math.atan2(e[1], e[0])) % 90.0
        if 1e-3 < a < 90 - 1e-3:
            out += [(-a + k) % 360.0 for k in BASE_ANGLES]
    except Exception:  # degenerate shapes: the base angles do
        pass
    return out


def fit_scale(shapes, profile) -> float:
    """The largest factor ≤ 1 by which every shape (shapely geometry, mm) fits an empty
    sheet of ``profile`` inside its margins at one of the angles ``layout_sheets`` tries
    (1.0: they all fit as they are). The pipeline sizes an object with it."""
    W, H = profile.sheet_mm
    m = profile.margin_mm + profile.kerf_mm / 2
    uw, uh = W - 2 * m, H - 2 * m
    scale = 1.0
    for shape in shapes:
        if shape.is_empty:
            continue
        need = min(max((b[2] - b[0]) / uw, (b[3] - b[1]) / uh) for b in
                   (affinity.rotate(shape, a, origin=(0.0, 0.0)).bounds for a in _angles(shape)))
        if need > 0:
            scale = min(scale, 1.0 / need)
    return scale


def _fits(b, W, H, m) -> bool:
    return (b[2] - b[0]) <= W - 2 * m + 1e-9 and (b[3] - b[1]) <= H - 2 * m + 1e-9


def layout_sheets(
    parts,
    profile,
    *,
    spacing_mm: float | None = None,
    model_height_mm: float | None = None,
    first_index: int = 1,
) -> tuple[Sheet, ...]:
    """Place ``parts`` on sheets of ``profile`` (sheet size, margin, kerf).

    spacing_mm : least distance between two parts (default kerf + ``PART_MARGIN_MM``)
    model_height_mm : height of the object, used to suggest a smaller ``--height`` when a
                      part is too big for the sheet
    Returns sheets "<profile>-<n>", n from ``first_index``.
    """
    parts = list(parts)
    if not parts:
        return ()
    W, H = profile.sheet_mm
    kerf = profile.kerf_mm
    spacing = kerf + PART_MARGIN_MM if spacing_mm is None else float(spacing_mm)
    m = profile.margin_mm + kerf / 2
    tol = SIMPLIFY_MM

    def collision(shape):
        return shape.simplify(tol, preserve_topology=True)

    order = sorted(parts, key=lambda p: -_bbox_area(p.shape))
    sheets: list[_Open] = []
    for part in order:
        base = collision(part.shape)
        variants = []
        for ang in _angles(part.shape):
            g = _Movable(affinity.rotate(base, ang, origin=(0.0, 0.0)))
            variants.append((ang, g, g.geom.bounds))
        if not any(_fits(b, W, H, m) for _, _, b in variants):
            _too_big(part, profile, model_height_mm, m)
        best = None
        for sh in sheets:
            best = _best_on(sh, variants, W, H, m, spacing, tol)
            if best is not None:
                target = sh
                break
        if best is None:
            target = _Open(index=first_index + len(sheets), placements=[], grown=[], bounds=[],
                           free=[])
            best = _best_on(target, variants, W, H, m, spacing, tol)
            if best is None:  # cannot happen: it fits the empty usable area
                _too_big(part, profile, model_height_mm, m)
            sheets.append(target)
        ang, g, dx, dy = best
        target.placements.append(Placement(part.id, float(ang), (float(dx), float(dy))))
        moved = affinity.translate(g.geom, dx, dy)
        grown = moved.buffer(spacing + 2 * tol, quad_segs=4)
        shapely.prepare(grown)
        target.grown.append(grown)
        target.tree = None
        target.bounds.append(grown.bounds)
        target.area += part.shape.area
        hull_free = moved.convex_hull.difference(grown)
        for piece in getattr(hull_free, "geoms", [hull_free]):
            if piece.geom_type == "Polygon" and piece.area > 4.0:
                target.free.append([piece, piece.bounds, None])
    by_id = {p.id: p for p in parts}
    out = []
    for sh in sheets:
        out.append(
            Sheet(
                id=f"{profile.name}-{sh.index}",
                profile=profile.name,
                material=profile.material,
                size_mm=(float(W), float(H)),
                placements=tuple(sorted(sh.placements, key=lambda p: _natural(p.part_id))),
                utilisation=round(sum(by_id[p.part_id].shape.area for p in sh.placements)
                                  / (W * H), 4),
            )
        )
    log.info("laid out %d %s parts on %d sheets", len(parts), profile.name, len(out))
    return tuple(out)


def _natural(s: str):
    import re

    return [int(t) if t.isdigit() else t for t in re.split(r"(\d+)", s)]


def _bbox_area(shape) -> float:
    b = shape.bounds
    return (b[2] - b[0]) * (b[3] - b[1])


def _too_big(part: Part, profile, model_height_mm, m) -> None:
    b = part.shape.bounds
    w, h = b[2] - b[0], b[3] - b[1]
    W, H = profile.sheet_mm
    uw, uh = W - 2 * m, H - 2 * m
    ratio = fit_scale([part.shape], profile) * 0.95
    hint = (
        f"try --height {model_height_mm * ratio:.0f} (now {model_height_mm:.0f} mm)"
        if model_height_mm
        else f"scale the object down by {ratio:.2f}×"
    )
    raise PartTooBigError(
        f"part {part.id} is {w:.1f} × {h:.1f} mm and does not fit the {profile.name} sheet "
        f"{W:g} × {H:g} mm ({uw:.1f} × {uh:.1f} mm inside the margins); {hint}, "
        "or use a profile with bigger sheets", scale=ratio
    )


def _feasible(sh: _Open, g, bounds, dx, dy, W, H, m) -> bool:
    x0, y0, x1, y1 = bounds[0] + dx, bounds[1] + dy, bounds[2] + dx, bounds[3] + dy
    if x0 < m - 1e-9 or y0 < m - 1e-9 or x1 > W - m + 1e-9 or y1 > H - m + 1e-9:
        return False
    moved = None
    for grown, b in zip(sh.grown, sh.bounds, strict=True):
        if x0 > b[2] or x1 < b[0] or y0 > b[3] or y1 < b[1]:
            continue
        if moved is None:
            moved = g.at(dx, dy)
        if grown.intersects(moved):
            return False
    return True


def _candidates(sh: _Open, g, bounds, W, H, m, spacing):
    w, h = bounds[2] - bounds[0], bounds[3] - bounds[1]
    xs = {m}
    ys = {m}
    for b in sh.bounds:
        xs.update((b[2] + 1e-3, b[0] + spacing))  # grown bounds: touching is not free
        ys.update((b[3] + 1e-3, b[1] + spacing))
    pts = [(x, y) for x in xs for y in ys]  # lower-left corners of the part's box
    c = g.geom.centroid
    for free in sh.free:
        piece, fb, p = free
        if fb[2] - fb[0] < w or fb[3] - fb[1] < h:
            continue
        if p is None:  # found once, the first time a part fits its bounds
            p = free[2] = polylabel(piece, tolerance=0.5)
        pts.append((p.x - (c.x - bounds[0]), p.y - (c.y - bounds[1])))
        pts.append((fb[0], fb[1]))
    out = []
    for x, y in pts:
        if x + w <= W - m + 1e-9 and y + h <= H - m + 1e-9 and x >= m - 1e-9 and y >= m - 1e-9:
            out.append((y + h, x + w, x - bounds[0], y - bounds[1]))
    out.sort()
    return out


def _slide(sh, g, bounds, dx, dy, W, H, m):
    """Move a feasible placement down, then left, as far as it stays feasible (bisection)."""
    for _ in range(2):
        for axis in (1, 0):
            lo_limit = (m - bounds[1]) if axis else (m - bounds[0])
            cur = dy if axis else dx
            lo, hi = lo_limit, cur
            if hi - lo < 0.05:
                continue
            if _feasible(sh, g, bounds, *( (dx, lo) if axis else (lo, dy) ), W, H, m):
                cur = lo
            else:
                for _ in range(12):
                    mid = 0.5 * (lo + hi)
                    if _feasible(sh, g, bounds, *((dx, mid) if axis else (mid, dy)), W, H, m):
                        hi = mid
                    else:
                        lo = mid
                    if hi - lo < 0.05:
                        break
                cur = hi
            if axis:
                dy = cur
            else:
                dx = cur
    return dx, dy


def _box_hits(sh: _Open, cands, bounds):
    """For every candidate: the placed parts whose grown shape meets the candidate's box
    (one vectorised STRtree query); a candidate with none is free."""
    if not sh.grown or not cands:
        return [()] * len(cands)
    if sh.tree is None:
        sh.tree = shapely.STRtree(sh.grown)
    c = np.asarray([(dx, dy) for _t, _r, dx, dy in cands])
    boxes = shapely.box(c[:, 0] + bounds[0], c[:, 1] + bounds[1], c[:, 0] + bounds[2],
                        c[:, 1] + bounds[3])
    ic, ig = sh.tree.query(boxes, predicate="intersects")
    hits = [[] for _ in cands]
    for a, b in zip(ic.tolist(), ig.tolist(), strict=True):
        hits[a].append(b)
    return hits


def _best_on(sh: _Open, variants, W, H, m, spacing, tol):
    best, best_key = None, None
    for ang, g, bounds in variants:
        if not _fits(bounds, W, H, m):
            continue
        cands = _candidates(sh, g, bounds, W, H, m, spacing)
        hits = _box_hits(sh, cands, bounds)
        boxy = g.geom.area >= 0.999 * (bounds[2] - bounds[0]) * (bounds[3] - bounds[1])
        for (_top, _right, dx, dy), hit in zip(cands, hits, strict=True):
            if best_key is not None and (_top, _right) >= best_key:
                break
            if hit and boxy:  # the part is its box: a box hit is a real overlap
                continue
            moved = g.at(dx, dy) if hit else None
            if not hit or not any(sh.grown[i].intersects(moved) for i in hit):
                dx, dy = _slide(sh, g, bounds, dx, dy, W, H, m)
                key = (bounds[3] + dy, bounds[2] + dx)
                if best_key is None or key < best_key:
                    best, best_key = (ang, g, dx, dy), key
                break
    return best


def sheet_geometry(sheet: Sheet, parts_by_id) -> dict[str, object]:
    """Part id → its shape placed on ``sheet``."""
    return {p.part_id: placed_geometry(parts_by_id[p.part_id].shape, p) for p in sheet.placements}


__all__ = ["PART_MARGIN_MM", "layout_sheets", "place_points", "placed_geometry", "sheet_geometry"]


def check_sheet(sheet: Sheet, parts_by_id, profile, *, spacing_mm: float | None = None
                ) -> list[str]:
    """Problems of a laid-out sheet: parts outside the margins or closer than the spacing
    (the self-check ``tol.STRICT`` runs after every layout)."""
    spacing = profile.kerf_mm + PART_MARGIN_MM if spacing_mm is None else spacing_mm
    W, H = sheet.size_mm
    m = profile.margin_mm
    inner = shapely.box(m, m, W - m, H - m)
    geoms = sheet_geometry(sheet, parts_by_id)
    problems = [f"{pid} crosses the sheet margin" for pid, g in geoms.items()
                if not inner.contains(g)]
    ids = list(geoms)
    tree = shapely.STRtree([geoms[i] for i in ids])
    a, b = tree.query([geoms[i] for i in ids], predicate="dwithin", distance=spacing - 1e-6)
    for i, j in zip(a.tolist(), b.tolist(), strict=True):
        if i < j:
            problems.append(f"{ids[i]} and {ids[j]} are closer than {spacing:g} mm")
    return problems
