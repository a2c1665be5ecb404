"""Holder plates: vertical plates through each spring's axis that keep the spring in shape.

The paper (section 5, *Fabrication*) picks two or more orthogonal planes by hand; here they
are chosen automatically. For every spring:

1. an axis point c (``Spring.axis_xy``, or the area centroid of the branch's slices if it is
   zero),
2. n ≥ 2 plates through c at angles θ0 + k·180°/n, with n and θ0 searched so that every
   sub-spring's flat curve crosses the plate lines at ≥ 2 points per turn (largest angular
   gap between consecutive supports ≤ 180°),
3. each plate's outline = the optimised solid's cross-section in the plate's vertical plane,
   in plate coordinates (u along the plate from c, z), clipped to the spring's height band
   and reach (|u| ≤ largest winding radius + 2d + T), so plates of neighbouring springs
   (branches) do not run through each other; rotations whose plates would cross other
   springs' windings are avoided,
4. a rectangular notch at every winding crossing: from the curve point (the strip's outer
   edge, on the surface) inward by d, ``t + clearance`` tall and centred on the curve's z,
   so the strip (``z ± t/2``, from the curve inward by d) seats flush with the surface,
5. interlocking slots at the axis (u = 0): the plate height at the axis [z_lo, z_hi] is cut
   into n equal bands, plate k keeps band k and is slotted from the top down to it and from
   the bottom up to it; with two plates one is slotted from the top, the other from the
   bottom, each half deep. Slot width = T (1 + |cos Δ|) / sin Δ + clearance for plates Δ
   apart (T + clearance for perpendicular plates),
6. every connected piece of what is left becomes a ``Part(kind="holder")``.

Call (what ``pipeline.make_cam`` does)::

    from springcam.cam.holders import make_holders
    holders = make_holders(shape, springs, spring_profile=sp, holder_profile=hp)
    holders.parts                 # tuple[Part]   → layout / toolpaths (shape in (u, z) mm)
    holders.contact_points()      # {sub-spring id: (k, 2) xy on its flat curve} → strips
    holders.pieces[i].placement   # PlatePlacement: 3D plane of piece i → export.solids

This module only needs numpy, shapely and trimesh; the solids (build123d) live in
``springcam.export.solids``.
"""

from __future__ import annotations

import logging
import math
import string
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import shapely
from shapely.geometry import LineString, Point, Polygon, box

from springcam.cam.curves import inward_sign as inward_side
from springcam.cam.model import Part
from springcam.errors import GeometryError, InputError
from springcam.typed import FloatArray, frozen

log = logging.getLogger(__name__)

#: largest angular gap (deg) between consecutive supports of a sub-spring that still counts
#: as "≥ 2 supports per turn"
MAX_SUPPORT_GAP_DEG = 180.0
#: plate counts tried, in order, and rotations tried per count
PLATE_COUNTS = (2, 3, 4, 6)
ROTATION_STEPS = 12


# ----------------------------------------------------------------------------- values


@dataclass(frozen=True)
class PlatePlacement:
    """The vertical plane of one plate in the spring frame.

    A plate point (u, z) sits at ``origin + u · direction + z · ẑ``; the plate is ``thickness``
    thick, centred on the plane, along ``normal = direction × ẑ``. (u, z, w) is right-handed.
    """

    plate_id: str
    spring_id: str
    origin: FloatArray  # (3,) (cx, cy, 0)
    direction: FloatArray  # (3,) (cos θ, sin θ, 0)
    angle_deg: float
    thickness: float

    def __post_init__(self):
        object.__setattr__(self, "origin", frozen(self.origin, np.float64))
        object.__setattr__(self, "direction", frozen(self.direction, np.float64))

    @property
    def normal(self) -> np.ndarray:
        """(3,) unit normal of the plate's plane (direction × ẑ)."""
        dx, dy = self.direction[0], self.direction[1]
        return np.array([dy, -dx, 0.0])

    @property
    def matrix(self) -> np.ndarray:
        """(4, 4) plate frame (u, z, w) → spring frame (x, y, z)."""
        m = np.eye(4)
        m[:3, 0] = self.direction
        m[:3, 1] = (0.0, 0.0, 1.0)
        m[:3, 2] = self.normal
        m[:3, 3] = self.origin
        return m

    def to_world(self, uz) -> np.ndarray:
        """(k, 2) plate points (u, z) → (k, 3) spring-frame points on the mid-plane."""
        uz = np.atleast_2d(np.asarray(uz, dtype=np.float64))
        return self.origin + uz[:, :1] * self.direction + uz[:, 1:2] * np.array([0.0, 0.0, 1.0])

    def to_plate(self, xyz) -> np.ndarray:
        """(k, 3) spring-frame points → (k, 3) plate coordinates (u, z, w)."""
        p = np.atleast_2d(np.asarray(xyz, dtype=np.float64)) - self.origin
        return np.column_stack([p @ self.direction, p[:, 2], p @ self.normal])


@dataclass(frozen=True)
class Notch:
    """One indent: the strip of ``sub_spring_id`` seats here.

    (u, z) : the curve point (strip's outer edge) in plate coordinates
    inward : +1 if the notch goes towards +u from (u, z), −1 towards −u
    depth, height : d and t + clearance; larger only where the strip's footprint across the
        plate thickness (a tight curl near a pole, a steep or oblique crossing) reaches more
        than the clearance beyond them, then enlarged to that footprint + clearance/2
    """

    holder_id: str
    sub_spring_id: str
    u: float
    z: float
    inward: int
    depth: float
    height: float
    z_lo: float = float("nan")  # bottom and top of the notch (z ∓ height/2 unless enlarged)
    z_hi: float = float("nan")


@dataclass(frozen=True)
class Slot:
    """The interlocking slot of a plate at the axis (u = 0).

    The plate keeps material at |u| ≤ width/2 only for z in [keep_lo, keep_hi]; the plate
    height at the axis is [axis_lo, axis_hi]. Top slot depth = axis_hi − keep_hi, bottom slot
    depth = keep_lo − axis_lo.
    """

    plate_id: str
    width: float
    axis_lo: float
    axis_hi: float
    keep_lo: float
    keep_hi: float

    @property
    def top_depth(self) -> float:
        return self.axis_hi - self.keep_hi

    @property
    def bottom_depth(self) -> float:
        return self.keep_lo - self.axis_lo


@dataclass(frozen=True)
class Contact:
    """Where a holder touches a strip: a point on the sub-spring's FLAT curve.

    xy : (2,) the point on ``SubSpring.flat``; z its height in 3D
    segment, t : it lies at ``flat[segment] + t (flat[segment + 1] − flat[segment])``
    direction : (2,) the plate's direction in xy (the mark runs along it)
    """

    sub_spring_id: str
    holder_id: str
    xy: FloatArray
    z: float
    segment: int
    t: float
    direction: FloatArray

    def __post_init__(self):
        object.__setattr__(self, "xy", frozen(self.xy, np.float64))
        object.__setattr__(self, "direction", frozen(self.direction, np.float64))


@dataclass(frozen=True)
class Support:
    """How well the holders support one sub-spring.

    count : contacts on it; min_per_turn : fewest contacts in any full turn (all of them if
    the sub-spring makes less than a turn); max_gap_deg : largest winding angle between
    consecutive contacts (curve ends included)
    """

    sub_spring_id: str
    count: int
    turns: float
    min_per_turn: int
    max_gap_deg: float

    @property
    def ok(self) -> bool:
        return self.count >= 2 and self.max_gap_deg <= MAX_SUPPORT_GAP_DEG + 1e-6


@dataclass(frozen=True)
class HolderPiece:
    """One connected piece of a plate: its outline in plate coordinates and its 3D plane."""

    id: str  # "H1a"
    plate_id: str  # "H1"
    spring_id: str
    polygon: object  # shapely Polygon, (u, z) mm
    placement: PlatePlacement
    notches: tuple[Notch, ...]


@dataclass(frozen=True)
class Holders:
    """All holder plates of a spring set.

    parts : one ``Part(kind="holder", role="holder")`` per piece, shape in (u, z) mm (the
            piece's own frame: u along the plate from the spring axis, z up)
    pieces : geometry + 3D placement of every piece (same order as ``parts``)
    plates : every plate (several pieces may share one)
    slots : the interlocking slot of every plate (one per plate; width 0 if it has none)
    contacts : every point where a holder touches a strip
    supports : per sub-spring support summary
    axes : (spring id, (2,) axis point) used for each spring's plates
    """

    parts: tuple[Part, ...]
    pieces: tuple[HolderPiece, ...]
    plates: tuple[PlatePlacement, ...]
    slots: tuple[Slot, ...]
    contacts: tuple[Contact, ...]
    supports: tuple[Support, ...]
    axes: tuple[tuple[str, FloatArray], ...]
    thickness: float
    notch_depth: float
    notch_height: float
    clearance: float

    @property
    def supported(self) -> bool:
        """True if every sub-spring has ≥ 2 supports per turn."""
        return all(s.ok for s in self.supports)

    def contact_points(self) -> dict[str, np.ndarray]:
        """Sub-spring id → (k, 2) contact points on its flat curve (for engraved marks)."""
        out: dict[str, list] = {}
        for c in self.contacts:
            out.setdefault(c.sub_spring_id, []).append(c.xy)
        return {k: np.asarray(v, dtype=np.float64) for k, v in out.items()}

    def to_dict(self) -> dict:
        """Summary for plan.json: plates (angle, axis point, pieces), support, contacts."""
        return {
            "thickness_mm": self.thickness,
            "notch_mm": [self.notch_depth, round(self.notch_height, 4)],
            "clearance_mm": self.clearance,
            "plates": [
                {
                    "id": p.plate_id,
                    "spring": p.spring_id,
                    "angle_deg": round(p.angle_deg, 4),
                    "origin_mm": [round(float(x), 4) for x in p.origin[:2]],
                    "pieces": [q.id for q in self.pieces if q.plate_id == p.plate_id],
                }
                for p in self.plates
            ],
            "supported": self.supported,
            "min_supports_per_turn": min((s.min_per_turn for s in self.supports), default=0),
            "max_support_gap_deg": round(max((s.max_gap_deg for s in self.supports),
                                             default=0.0), 3),
            "contacts": len(self.contacts),
        }

    def axis_of(self, spring_id: str) -> np.ndarray:
        for sid, xy in self.axes:
            if sid == spring_id:
                return np.asarray(xy)
        raise KeyError(spring_id)

    def piece(self, piece_id: str) -> HolderPiece:
        for p in self.pieces:
            if p.id == piece_id:
                return p
        raise KeyError(piece_id)


# ----------------------------------------------------------------------------- curve helpers


@dataclass(frozen=True)
class _Crossing:
    sub_id: str
    spring_id: str
    segment: int
    t: float
    xy: np.ndarray
    z: float
    u: float
    phi: float  # unwrapped winding angle about the sub-spring's own axis


def _footprint(sub, side, axis, e2, seg, u_p, z_cross, inward, d, thick):
    """Strip extent across the plate slab near one crossing: (reach along u, z min, z max).

    reach : how far (≥ 0) the strip's inside edge gets from the curve point along the notch
    direction within |w| ≤ thick/2; z min/max : the curve's heights within the slab.
    """
    flat = np.asarray(sub.flat)[:, :2]
    z = np.asarray(sub.points)[:, 2]
    n2 = np.array([-e2[1], e2[0]])
    w = (flat - axis) @ n2
    lim = 0.5 * thick + 2.0 * d
    lo, hi, n = seg, seg + 1, len(flat)
    while lo > 0 and abs(w[lo - 1]) <= lim:
        lo -= 1
    while hi < n - 1 and abs(w[hi + 1]) <= lim:
        hi += 1
    lo, hi = max(lo - 1, 0), min(hi + 1, n - 1)
    run = flat[lo:hi + 1]
    inside = np.abs(w[lo:hi + 1]) <= 0.5 * thick
    zs = z[lo:hi + 1][inside]
    zmin = min(float(zs.min()), z_cross) if len(zs) else z_cross
    zmax = max(float(zs.max()), z_cross) if len(zs) else z_cross
    if len(run) < 2:
        return d, zmin, zmax
    strip = LineString(run).buffer(side * d, single_sided=True, quad_segs=2)
    half = 0.5 * thick
    corners = np.array([[-4 * d, -half], [4 * d, -half], [4 * d, half], [-4 * d, half]])
    corners[:, 0] += u_p
    slab = Polygon(axis + corners[:, :1] * e2 + corners[:, 1:] * n2)
    hit = strip.intersection(slab)
    if hit.is_empty:
        return d, zmin, zmax
    coords = shapely.get_coordinates(hit)
    reach = float((inward * ((coords - axis) @ e2 - u_p)).max())
    return max(reach, 0.0), zmin, zmax


def winding_angle(flat, axis_xy) -> np.ndarray:
    """(n,) unwrapped angle of every flat-curve point about ``axis_xy`` (rad)."""
    p = np.asarray(flat, dtype=np.float64)[:, :2] - np.asarray(axis_xy, dtype=np.float64)
    return np.unwrap(np.arctan2(p[:, 1], p[:, 0]))


def line_crossings(flat, origin_xy, direction_xy) -> tuple[np.ndarray, np.ndarray]:
    """Where a polyline crosses an infinite line.

    flat : (n, 2) polyline; origin_xy, direction_xy : (2,) a point of the line and its unit
    direction. Returns (segment (k,) int, t (k,) float in [0, 1)): crossing j lies at
    ``flat[seg] + t (flat[seg+1] − flat[seg])``.
    """
    p = np.asarray(flat, dtype=np.float64)[:, :2]
    nrm = np.array([-direction_xy[1], direction_xy[0]])
    s = (p - np.asarray(origin_xy)) @ nrm
    side = s >= 0.0
    seg = np.nonzero(side[:-1] != side[1:])[0]
    a, b = s[seg], s[seg + 1]
    t = a / (a - b)
    return seg.astype(np.int64), t


def _support_stats(params: np.ndarray, phis: np.ndarray, phi_curve: np.ndarray):
    """(count, min_per_turn, max_gap_deg) of supports at curve parameters ``params``."""
    order = np.argsort(params)
    a = phis[order]
    lo, hi = float(phi_curve.min()), float(phi_curve.max())
    span = hi - lo
    n = len(a)
    if n == 0:
        return 0, 0, math.degrees(span) if span > 0 else 360.0
    ends = np.r_[phi_curve[0], a, phi_curve[-1]]
    gap = float(np.abs(np.diff(ends)).max())
    # fewest supports in any full turn of winding angle lying inside the curve's range
    if span < 2 * math.pi:
        per_turn = n
    else:
        srt = np.sort(a)
        starts = np.r_[lo, srt + 1e-9]
        starts = starts[starts + 2 * math.pi <= hi + 1e-9]
        if len(starts) == 0:
            per_turn = n
        else:
            right = np.searchsorted(srt, starts + 2 * math.pi, side="left")
            left = np.searchsorted(srt, starts, side="left")
            per_turn = int((right - left).min())
    return n, per_turn, math.degrees(gap)


def _axis_point(shape, spring) -> np.ndarray:
    """The point a spring winds around: ``axis_xy`` or the centroid of its branch's slices."""
    axis = np.asarray(spring.axis_xy, dtype=np.float64)
    if np.any(axis != 0.0):
        return axis
    layers = {lay for sub in spring.sub_springs for lay in sub.layers}
    v = np.asarray(shape.vertices)
    area_sum, centroid = 0.0, np.zeros(2)
    for sl in shape.layered.slices:
        if layers and sl.below not in layers and sl.above not in layers:
            continue
        ring = v[sl.loop, :2]
        if len(ring) < 3:
            continue
        poly = Polygon(ring)
        a = abs(poly.area)
        if a > 0:
            c = poly.centroid
            centroid += a * np.array([c.x, c.y])
            area_sum += a
    if area_sum > 0:
        return centroid / area_sum
    pts = np.vstack([np.asarray(s.flat)[:, :2] for s in spring.sub_springs])
    return pts.mean(axis=0)


# ----------------------------------------------------------------------------- sections


def cross_section(mesh, origin_xy, direction_xy):
    """The solid's cross-section in the vertical plane through ``origin_xy`` along
    ``direction_xy``, as a shapely (Multi)Polygon in plate coordinates (u, z).

    mesh : closed ``trimesh.Trimesh`` (spring frame, mm)
    """
    from trimesh.intersections import mesh_plane

    c = np.asarray(origin_xy, dtype=np.float64)
    e = np.asarray(direction_xy, dtype=np.float64)
    normal = np.array([-e[1], e[0], 0.0])
    segs = mesh_plane(mesh, normal, np.array([c[0], c[1], 0.0]))
    if len(segs) == 0:
        return Polygon()
    u = (segs[..., :2] - c) @ e
    uz = np.round(np.stack([u, segs[..., 2]], axis=-1), 7)
    keep = np.linalg.norm(uz[:, 0] - uz[:, 1], axis=1) > 1e-7
    lines = shapely.linestrings(uz[keep].reshape(-1, 2), indices=np.repeat(np.arange(keep.sum()), 2))
    noded = shapely.union_all(lines)
    faces = shapely.get_parts(shapely.polygonize(shapely.get_parts(noded)))
    if len(faces) == 0:
        return Polygon()
    # even-odd fill: a face is solid if an odd number of loops surround it
    shells = shapely.polygons(shapely.get_exterior_ring(faces))
    reps = shapely.point_on_surface(faces)
    inside, _ = shapely.STRtree(shells).query(reps, predicate="within")
    depth = np.bincount(inside, minlength=len(faces))
    solid = shapely.union_all(faces[depth % 2 == 1])
    if not solid.is_valid:
        solid = shapely.make_valid(solid)
    return _polygonal(solid)


def _polygonal(geom):
    """Only the polygons of a geometry (drops stray lines/points), as Polygon/MultiPolygon."""
    parts = [g for g in shapely.get_parts(geom) if g.geom_type == "Polygon" and not g.is_empty]
    if not parts:
        return Polygon()
    return parts[0] if len(parts) == 1 else shapely.MultiPolygon(parts)


def _pieces(geom, min_area: float) -> list[Polygon]:
    parts = [g for g in shapely.get_parts(_polygonal(geom)) if g.area >= min_area]
    return sorted(parts, key=lambda g: (g.bounds[0], g.bounds[1]))


# ----------------------------------------------------------------------------- plate angles


def _normalise_plates(plates, springs) -> dict[str, tuple[float, ...] | int | None]:
    """``plates`` option → spring id → fixed angles (deg), a minimum count, or None."""
    out: dict[str, tuple[float, ...] | int | None] = {}
    for spring in springs.springs:
        if plates is None:
            out[spring.id] = None
        elif isinstance(plates, Mapping):
            value = plates.get(spring.id)
            out[spring.id] = _one_plate_option(value)
        else:
            out[spring.id] = _one_plate_option(plates)
    return out


def _one_plate_option(value):
    if value is None:
        return None
    if isinstance(value, bool):
        raise InputError(f"plates = {value!r}: give a plate count ≥ 2 or a list of angles (deg)")
    if isinstance(value, int | np.integer):
        if value < 2:
            raise InputError(f"plates = {value}: a spring needs at least 2 holder plates")
        return int(value)
    if isinstance(value, Sequence | np.ndarray) and not isinstance(value, str | bytes):
        try:
            angles = tuple(float(a) % 180.0 for a in value)
        except (TypeError, ValueError):
            raise InputError(f"plates = {value!r}: plate angles must be numbers (deg)") from None
        if len(angles) < 2:
            raise InputError(f"plates = {list(value)}: give at least 2 plate angles (deg)")
        if len(set(np.round(angles, 6))) != len(angles):
            raise InputError(f"plates = {list(value)}: two plates have the same angle (mod 180°)")
        return angles
    raise InputError(f"plates = {value!r}: give a plate count ≥ 2 or a list of angles (deg)")


def _score(sub_curves, axis, angles_deg):
    """Support statistics of a spring's sub-springs for plates at ``angles_deg`` (line only)."""
    stats = []
    for flat, phi in sub_curves:
        params, phis = [], []
        for ang in angles_deg:
            e = np.array([math.cos(math.radians(ang)), math.sin(math.radians(ang))])
            seg, t = line_crossings(flat, axis, e)
            params.append(seg + t)
            phis.append(phi[seg] + t * (phi[seg + 1] - phi[seg]))
        params = np.concatenate(params)
        phis = np.concatenate(phis)
        stats.append(_support_stats(params, phis, phi))
    return stats


def _foreign_hits(others, axis_xy, angles_deg, reach: float, band) -> int:
    """Crossings of other springs' curves with the plates (within ``reach`` and ``band``)."""
    hits = 0
    for flat, z in others:
        for ang in angles_deg:
            e = np.array([math.cos(math.radians(ang)), math.sin(math.radians(ang))])
            seg, t = line_crossings(flat, axis_xy, e)
            if len(seg) == 0:
                continue
            xy = flat[seg] + t[:, None] * (flat[seg + 1] - flat[seg])
            zz = z[seg] + t * (z[seg + 1] - z[seg])
            u = (xy - axis_xy) @ e
            hits += int(np.count_nonzero((np.abs(u) <= reach) & (zz >= band[0])
                                         & (zz <= band[1])))
    return hits


def choose_plate_angles(spring, axis_xy, *, minimum: int = 2, others=(),
                        reach: float = np.inf, band=(-np.inf, np.inf)) -> tuple[float, ...]:
    """Plate angles (deg, in [0, 180)) that support every sub-spring ≥ 2× per turn.

    Tries n = 2, 3, 4, 6 plates evenly spread (≥ ``minimum``), each rotated by 12 offsets in
    [0, 180°/n); keeps the fewest plates that satisfy the support rule, then the rotation
    whose plates cross the fewest windings of *other* springs (``others``: ((k, 2) flat,
    (k,) z) curves; counted within ``reach`` of the axis and the height ``band``), then the
    most supports in the worst turn and the smallest worst gap. If nothing satisfies the
    rule, returns the best found (the caller reports it).
    """
    axis_xy = np.asarray(axis_xy, dtype=np.float64)
    sub_curves = [
        (np.asarray(s.flat)[:, :2], winding_angle(s.flat, axis_xy)) for s in spring.sub_springs
    ]
    best, best_key = None, None
    for n in [c for c in PLATE_COUNTS if c >= minimum] or [minimum]:
        for k in range(ROTATION_STEPS):
            theta0 = k * (180.0 / n) / ROTATION_STEPS
            angles = tuple(theta0 + i * 180.0 / n for i in range(n))
            stats = _score(sub_curves, axis_xy, angles)
            ok = all(cnt >= 2 and gap <= MAX_SUPPORT_GAP_DEG for cnt, _, gap in stats)
            worst_turn = min(pt for _, pt, _ in stats)
            worst_gap = max(gap for _, _, gap in stats)
            foreign = _foreign_hits(others, axis_xy, angles, reach, band) if others else 0
            key = (ok, -n if ok else 0, -foreign, worst_turn, -round(worst_gap, 6))
            if best_key is None or key > best_key:
                best, best_key = angles, key
        if best_key[0]:
            return best
    return best


# ----------------------------------------------------------------------------- main


def make_holders(
    shape,
    springs,
    *,
    spring_profile,
    holder_profile,
    clearance_mm: float = 0.2,
    plates=None,
) -> Holders:
    """Holder plates for every spring of ``springs`` on the optimised ``shape``.

    shape : ``ConeShape`` (its ``vertices`` and ``layered.faces`` are the solid)
    springs : ``SpringSet`` (d = strip width = notch depth)
    spring_profile : ``Profile`` of the strips (its ``thickness_mm`` + clearance = notch height)
    holder_profile : ``Profile`` of the plates (``thickness_mm`` = plate thickness)
    clearance_mm : play added to the notch height and the slot width
    plates : None (choose automatically), an int (at least that many plates per spring),
             a list of angles in degrees (the same for every spring) or a mapping spring id →
             count or angles

    Returns ``Holders``; ``holders.supported`` tells whether every sub-spring has ≥ 2
    supports per turn (a warning is logged if not). Raises ``GeometryError`` if a spring's
    plates cut no material.
    """
    import trimesh

    if clearance_mm < 0:
        raise InputError(f"clearance_mm = {clearance_mm} must be ≥ 0")
    d = float(springs.d)
    t_strip = float(spring_profile.thickness_mm)
    thick = float(holder_profile.thickness_mm)
    notch_h = t_strip + clearance_mm
    if d <= 0:
        raise InputError(f"strip width d = {d} must be > 0")
    mesh = trimesh.Trimesh(np.asarray(shape.vertices), np.asarray(shape.layered.faces), process=False)
    z_min, z_max = float(mesh.bounds[0, 2]), float(mesh.bounds[1, 2])
    options = _normalise_plates(plates, springs)
    all_subs = [(spring, sub) for spring in springs.springs for sub in spring.sub_springs]
    axes = {spring.id: _axis_point(shape, spring) for spring in springs.springs
            if spring.sub_springs}
    sub_phi = {
        sub.id: winding_angle(sub.flat, axes[spring.id]) for spring, sub in all_subs
    }
    sub_by_id = {sub.id: sub for _, sub in all_subs}
    sides = {sub.id: inward_side(sub.flat) for _, sub in all_subs}
    play = 0.5 * clearance_mm

    pieces: list[HolderPiece] = []
    plates_out: list[PlatePlacement] = []
    slots_out: list[Slot] = []
    contacts: list[Contact] = []
    crossings_by_sub: dict[str, list[_Crossing]] = {sub.id: [] for _, sub in all_subs}
    plate_no = 0

    for spring in springs.springs:
        if not spring.sub_springs:
            continue
        axis = axes[spring.id]
        opt = options[spring.id]
        # the spring's height band (whole shape for the lowest / highest spring) and reach
        zs = [z for sub in spring.sub_springs for z in sub.z_range]
        band_lo, band_hi = min(zs) - notch_h, max(zs) + notch_h
        if band_lo - springs.h <= z_min:
            band_lo = z_min - 1.0
        if band_hi + springs.h >= z_max:
            band_hi = z_max + 1.0
        reach = max(float(np.linalg.norm(np.asarray(sub.flat)[:, :2] - axis, axis=1).max())
                    for sub in spring.sub_springs) + 2.0 * d + thick
        if isinstance(opt, tuple):
            angles = tuple(sorted(opt))
        else:
            others = [(np.asarray(sub.flat)[:, :2], np.asarray(sub.points)[:, 2])
                      for other, sub in all_subs if other.id != spring.id]
            angles = choose_plate_angles(spring, axis, minimum=opt or 2, others=others,
                                         reach=reach, band=(band_lo, band_hi))
        width = _slot_width(angles, thick, clearance_mm)
        spring_pieces = 0
        for k, ang in enumerate(angles):
            plate_no += 1
            plate_id = f"H{plate_no}"
            e2 = np.array([math.cos(math.radians(ang)), math.sin(math.radians(ang))])
            placement = PlatePlacement(
                plate_id=plate_id,
                spring_id=spring.id,
                origin=np.array([axis[0], axis[1], 0.0]),
                direction=np.array([e2[0], e2[1], 0.0]),
                angle_deg=float(ang),
                thickness=thick,
            )
            section = cross_section(mesh, axis, e2)
            section = _polygonal(section.intersection(box(-reach, band_lo, reach, band_hi)))
            if section.is_empty:
                log.warning("plate %s of spring %s cuts no material", plate_id, spring.id)
                continue
            comps = _pieces(section, min_area=1e-6)
            if not comps:
                continue
            crossings = _plate_crossings(all_subs, axes, sub_phi, axis, e2,
                                         end_band=thick / 2 + clearance_mm,
                                         end_gap=thick + d)
            notch_geoms, notch_info = [], []
            for cr in crossings:
                pt = Point(cr.u, cr.z)
                dist = [c.distance(pt) for c in comps]
                j = int(np.argmin(dist))
                if dist[j] > max(0.5 * d, notch_h):
                    continue
                comp = comps[j]
                s = _inward(comp, cr.u, cr.z, d)
                foot, zmin, zmax = _footprint(sub_by_id[cr.sub_id], sides[cr.sub_id], axis,
                                              e2, cr.segment, cr.u, cr.z, s, d, thick)
                depth = d if foot - d <= clearance_mm else foot + play
                z_lo, z_hi = cr.z - notch_h / 2, cr.z + notch_h / 2
                if z_lo - (zmin - t_strip / 2) > clearance_mm:
                    z_lo = zmin - t_strip / 2 - play
                if (zmax + t_strip / 2) - z_hi > clearance_mm:
                    z_hi = zmax + t_strip / 2 + play
                ext = 2.0 * d + notch_h
                u0, u1 = sorted((cr.u - s * ext, cr.u + s * depth))
                notch_geoms.append(box(u0, z_lo, u1, z_hi))
                notch_info.append((cr, s, depth, z_lo, z_hi))
            plate_poly = section
            if notch_geoms:
                plate_poly = plate_poly.difference(shapely.union_all(notch_geoms))
            slot = _slot(plate_id, section, k, len(angles), width)
            if slot.width > 0:
                cut = [
                    box(-slot.width / 2, band_lo - 1.0, slot.width / 2, slot.keep_lo),
                    box(-slot.width / 2, slot.keep_hi, slot.width / 2, band_hi + 1.0),
                ]
                plate_poly = plate_poly.difference(shapely.union_all(cut))
            min_area = max(1.0, 0.5 * thick * thick)
            parts_here = _pieces(plate_poly, min_area=min_area)
            # assign every notch to the piece it is cut into (most material around the notch)
            owner: list[int] = []
            for notch_box in notch_geoms:
                near = notch_box.buffer(0.25 * d, join_style="mitre")
                touch = [p.intersection(near).area for p in parts_here] or [0.0]
                j = int(np.argmax(touch))
                owner.append(j if touch[j] > 0.0 else -1)
            keep = [
                i for i in range(len(parts_here))
                if any(o == i and info[0].spring_id == spring.id
                       for o, info in zip(owner, notch_info, strict=True))
            ]
            if keep:
                plates_out.append(placement)
                slots_out.append(slot)
            for letter_idx, i in enumerate(keep):
                piece_id = f"{plate_id}{_letter(letter_idx)}"
                notches = []
                for o, (cr, s, depth, z_lo, z_hi) in zip(owner, notch_info, strict=True):
                    if o != i:
                        continue
                    notches.append(Notch(piece_id, cr.sub_id, cr.u, cr.z, int(s), depth,
                                         z_hi - z_lo, z_lo, z_hi))
                    contacts.append(
                        Contact(cr.sub_id, piece_id, cr.xy, cr.z, cr.segment, cr.t, e2)
                    )
                    crossings_by_sub[cr.sub_id].append(cr)
                # drop collinear / repeated vertices (short edges upset OCC and G-code)
                poly = shapely.orient_polygons(parts_here[i].simplify(1e-4))
                pieces.append(HolderPiece(piece_id, plate_id, spring.id, poly, placement,
                                          tuple(notches)))
                spring_pieces += 1
        if spring_pieces == 0:
            raise GeometryError(
                f"spring {spring.id}: no holder plate through its axis "
                f"({axis[0]:.1f}, {axis[1]:.1f}) touches its windings; check that the spring "
                "lies on the shape or give plate angles with plates=..."
            )

    supports = []
    for _spring, sub in all_subs:
        crs = crossings_by_sub[sub.id]
        params = np.array([c.segment + c.t for c in crs])
        phis = np.array([c.phi for c in crs])
        n, per_turn, gap = _support_stats(params, phis, sub_phi[sub.id])
        supports.append(Support(sub.id, n, float(sub.turns), per_turn, gap))
    bad = [s.sub_spring_id for s in supports if not s.ok]
    if bad:
        log.warning("sub-springs with < 2 holder supports per turn: %s", ", ".join(bad))

    parts = tuple(
        Part(id=p.id, kind="holder", role="holder", shape=p.polygon,
             label=f"{p.id} {p.spring_id}")
        for p in pieces
    )
    return Holders(
        parts=parts,
        pieces=tuple(pieces),
        plates=tuple(plates_out),
        slots=tuple(slots_out),
        contacts=tuple(contacts),
        supports=tuple(supports),
        axes=tuple((sid, frozen(xy, np.float64)) for sid, xy in axes.items()),
        thickness=thick,
        notch_depth=d,
        notch_height=notch_h,
        clearance=float(clearance_mm),
    )


def _letter(i: int) -> str:
    letters = string.ascii_lowercase
    return letters[i] if i < 26 else letters[i // 26 - 1] + letters[i % 26]


def _plate_crossings(all_subs, axes, sub_phi, axis, e2, *, end_band: float,
                     end_gap: float) -> list[_Crossing]:
    """Every crossing of every sub-spring's flat curve with the plate line, plus each curve
    END lying within ``end_band`` of the line (a strip ending inside a plate needs a notch
    too) unless a crossing is already within ``end_gap`` (arc length) of that end."""
    nrm = np.array([-e2[1], e2[0]])
    out = []
    for spring, sub in all_subs:
        flat = np.asarray(sub.flat)[:, :2]
        pts = np.asarray(sub.points)
        if len(flat) < 2:
            continue
        seg, t = line_crossings(flat, axis, e2)
        arc = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(flat, axis=0), axis=1))]
        at = arc[seg] + t * (arc[np.minimum(seg + 1, len(arc) - 1)] - arc[seg])
        w_end = (flat[[0, -1]] - axis) @ nrm
        extra_seg, extra_t = [], []
        if abs(w_end[0]) <= end_band and not np.any(at <= end_gap):
            extra_seg.append(0)
            extra_t.append(0.0)
        if abs(w_end[1]) <= end_band and not np.any(at >= arc[-1] - end_gap):
            extra_seg.append(len(flat) - 2)
            extra_t.append(1.0)
        if extra_seg:
            seg = np.r_[seg, np.asarray(extra_seg, dtype=np.int64)]
            t = np.r_[t, extra_t]
        if len(seg) == 0:
            continue
        xy = flat[seg] + t[:, None] * (flat[seg + 1] - flat[seg])
        z = pts[seg, 2] + t * (pts[seg + 1, 2] - pts[seg, 2])
        u = (xy - axis) @ e2
        phi = sub_phi[sub.id]
        ph = phi[seg] + t * (phi[seg + 1] - phi[seg])
        for j in range(len(seg)):
            out.append(_Crossing(sub.id, spring.id, int(seg[j]), float(t[j]), xy[j], float(z[j]),
                                 float(u[j]), float(ph[j])))
    return out


def _inward(comp, u: float, z: float, d: float) -> int:
    """Which way along u the solid lies behind the curve point (u, z): +1 or −1."""
    probe = 0.5 * d
    plus = comp.contains(Point(u + probe, z))
    minus = comp.contains(Point(u - probe, z))
    if plus != minus:
        return 1 if plus else -1
    # fall back: towards the axis (u = 0)
    return -1 if u > 0 else 1


def _slot_width(angles, thick: float, clearance: float) -> float:
    """Slot width that clears every other plate crossing at the axis."""
    if len(angles) < 2:
        return 0.0
    widest = 0.0
    for i, a in enumerate(angles):
        for b in angles[i + 1:]:
            delta = math.radians(abs(a - b) % 180.0)
            sin = abs(math.sin(delta))
            if sin < 1e-6:
                continue
            widest = max(widest, thick * (1.0 + abs(math.cos(delta))) / sin)
    return widest + clearance


def _slot(plate_id: str, section, k: int, n: int, width: float) -> Slot:
    """The band plate k of n keeps at the axis (u = 0)."""
    minz, maxz = section.bounds[1], section.bounds[3]
    axis_line = LineString([(0.0, minz - 1.0), (0.0, maxz + 1.0)])
    hit = section.intersection(axis_line)
    if hit.is_empty or width <= 0 or n < 2:
        return Slot(plate_id, 0.0, 0.0, 0.0, 0.0, 0.0)
    lo, hi = hit.bounds[1], hit.bounds[3]
    step = (hi - lo) / n
    return Slot(plate_id, float(width), float(lo), float(hi), float(lo + k * step),
                float(lo + (k + 1) * step))


__all__ = [
    "Contact",
    "HolderPiece",
    "Holders",
    "Notch",
    "PlatePlacement",
    "Slot",
    "Support",
    "choose_plate_angles",
    "cross_section",
    "inward_side",
    "line_crossings",
    "make_holders",
    "winding_angle",
]
