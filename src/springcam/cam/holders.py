"""Holder plates: one structure of vertical plates that keeps every spring in shape.

The paper (section 5, *Fabrication*) picks "two or more orthogonal planes with their
intersection axis approximately in the center of the structure, such that all spring parts
are supported" by hand; here they are chosen automatically (``choose_plates``):

1. main plates through the structure's centre (area centroid of all slices): n = 2 (3, 4)
   evenly spread, rotation searched so that most sub-springs are supported ≥ 2× per turn
   (largest angular gap about the spring's own axis ≤ 180°, ≥ 2 plates of different
   angles); ``plates=`` / ``--holders`` override the angles,
2. while a spring (a branch: an ear, an arm) is not supported, a plate through its own
   axis is added (the one that supports most, never crossing another plate inside the
   object at < 20°),
3. each plate's outline = the solid's whole cross-section in its vertical plane (plate
   coordinates: u along the plate from its origin, z up), so a plate passes through every
   spring it meets, with a flat foot down to the table where its section ends higher,
4. a notch at every winding crossing: from the curve point (the strip's outer edge) inward
   by d, ``t + clearance`` tall; where the strip's exact footprint inside the plate slab
   (the same ribbon ``export.solids.strip_mesh`` sweeps) reaches beyond that by more than
   the clearance, the notch is that footprint + clearance/2, opened outward,
5. interlocking slots on every vertical line where plates cross: the solid's height there
   is cut into one band per plate (stacked in plate order); each plate keeps its band and
   is slotted from above and below it. Slot width = T (1 + |cos Δ|) / sin Δ + clearance,
6. webs narrower than the holder profile's min web + kerf are cut away (``cam.webs``,
   reported in ``Holders.repairs``), and every connected piece that carries a notch becomes
   a ``Part(kind="holder")`` "H<plate><letter>"; ``Holders.joints`` lists the pieces slotted
   together (the contact graph of ``cam.structure``).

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
from dataclasses import dataclass, field

import numpy as np
import shapely
from shapely.geometry import Point, Polygon, box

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
#: a plate whose section ends above the table gets a flat foot this many plate thicknesses
#: high (as wide as the section there), down to the table
FOOT_MM = 2.0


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
    spring_ids: tuple[str, ...] = ()  # every spring with a notch in this plate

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
    """One interlocking slot of a plate where other plates cross it (a vertical line).

    The plate keeps material at |u − u| ≤ width/2 only for z in [keep_lo, keep_hi]; the
    solid's height on that line is [axis_lo, axis_hi]. Top slot depth = axis_hi − keep_hi,
    bottom slot depth = keep_lo − axis_lo. u : where along the plate (0 = the plate's origin);
    xy : the crossing line in the spring frame; partners : the plates crossing there.
    """

    plate_id: str
    width: float
    axis_lo: float
    axis_hi: float
    keep_lo: float
    keep_hi: float
    u: float = 0.0
    xy: tuple[float, float] = (0.0, 0.0)
    partners: tuple[str, ...] = ()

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
    plates: int = 2  # plates (of different angles) that hold it

    @property
    def ok(self) -> bool:
        return (self.count >= 2 and self.plates >= 2
                and self.max_gap_deg <= MAX_SUPPORT_GAP_DEG + 1e-6)


@dataclass(frozen=True)
class Joint:
    """Two holder pieces slotted into each other on the vertical line at ``xy``.

    z_lo, z_hi : the solid's height there; the lower piece keeps [z_lo, z_mid], the upper
    [z_mid, z_hi] (with more plates in one line, bands stacked in plate order)
    """

    a: str  # piece id
    b: str
    xy: tuple[float, float]
    z_lo: float
    z_hi: float


@dataclass(frozen=True)
class WebRepair:
    """A web narrower than min web + kerf cut away from a holder piece (plate frame, mm)."""

    piece_id: str
    width: float
    length: float
    at: tuple[float, float]


@dataclass(frozen=True)
class HolderPiece:
    """One connected piece of a plate: its outline in plate coordinates and its 3D plane.

    spring_id : the spring with most notches on the piece; spring_ids : all of them
    """

    id: str  # "H1a"
    plate_id: str  # "H1"
    spring_id: str
    polygon: object  # shapely Polygon, (u, z) mm
    placement: PlatePlacement
    notches: tuple[Notch, ...]
    spring_ids: tuple[str, ...] = ()


@dataclass(frozen=True)
class Holders:
    """All holder plates of a spring set.

    parts : one ``Part(kind="holder", role="holder")`` per piece, shape in (u, z) mm (the
            piece's own frame: u along the plate from the spring axis, z up)
    pieces : geometry + 3D placement of every piece (same order as ``parts``)
    plates : every plate (several pieces may share one)
    slots : every interlocking slot (one per plate and crossing line)
    contacts : every point where a holder touches a strip
    supports : per sub-spring support summary
    axes : (spring id, (2,) axis point) of each spring (its windings' centre)
    joints : every pair of pieces slotted into each other
    centre : (2,) the structure's centre, where the main plates cross
    repairs : thin webs cut away from pieces (reported by the plan)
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
    joints: tuple[Joint, ...] = ()
    centre: FloatArray = field(default_factory=lambda: frozen(np.zeros(2)))
    repairs: tuple[WebRepair, ...] = ()
    feet: str = "low"  # "all": every plate got a flat foot (so that the object stands)
    foot_mm: float = 0.0  # how high above a section's bottom its foot starts

    @property
    def supported(self) -> bool:
        """True if every sub-spring has ≥ 2 supports per turn."""
        return all(s.ok for s in self.supports)

    def groups(self, strip_ids) -> list[list[str]]:
        """Connected groups of strips (``strip_ids``) and pieces, largest first: the edges
        are the contacts (a strip seated in a notch) and the joints (two pieces slotted)."""
        edges = {(c.sub_spring_id, c.holder_id) for c in self.contacts}
        edges |= {(j.a, j.b) for j in self.joints}
        return connected(list(strip_ids) + [p.id for p in self.pieces], sorted(edges))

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
                    "springs": list(p.spring_ids),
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
            "centre_mm": [round(float(x), 4) for x in self.centre],
            "feet": self.feet,
            "foot_mm": round(self.foot_mm, 3),
            "joints": [{"a": j.a, "b": j.b, "xy_mm": [round(float(x), 3) for x in j.xy],
                        "z_mm": [round(j.z_lo, 3), round(j.z_hi, 3)]} for j in self.joints],
            "web_repairs": [{"piece": r.piece_id, "width_mm": round(r.width, 4),
                             "length_mm": round(r.length, 3),
                             "at_mm": [round(r.at[0], 3), round(r.at[1], 3)]}
                            for r in self.repairs],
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




def winding_angle(flat, axis_xy) -> np.ndarray:
    """(n,) unwrapped angle of every flat-curve point about ``axis_xy`` (rad)."""
    p = np.asarray(flat, dtype=np.float64)[:, :2] - np.asarray(axis_xy, dtype=np.float64)
    return np.unwrap(np.arctan2(p[:, 1], p[:, 0]))


def winding_centres(springs, axes) -> dict:
    """{sub-spring id: the point its windings go round}: its spring's axis, or the middle
    of its own windings when they do not go round that axis by half their turns (a lobe far
    off it: cow's head at K = 4, a sub-spring 45 mm off its spring's axis that no plate
    through that axis crossed twice per turn, so the holders could not join it)."""
    def turns_round(flat, point) -> float:
        ang = winding_angle(flat, point)
        return abs(float(ang[-1] - ang[0])) / (2.0 * math.pi) if len(ang) else 0.0

    out = {}
    for spring in springs.springs:
        for sub in spring.sub_springs:
            flat = np.asarray(sub.flat, dtype=np.float64)[:, :2]
            axis = np.asarray(axes[spring.id], dtype=np.float64)
            out[sub.id] = axis
            round_axis = turns_round(flat, axis)
            if len(flat) and round_axis < 0.5 * float(sub.turns):
                middle = 0.5 * (flat.min(axis=0) + flat.max(axis=0))
                if turns_round(flat, middle) > round_axis:
                    out[sub.id] = middle
    return out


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
    centre = _slices_centroid(shape, layers)
    if centre is not None:
        return centre
    pts = np.vstack([np.asarray(s.flat)[:, :2] for s in spring.sub_springs])
    return pts.mean(axis=0)


def _slices_centroid(shape, layers=None) -> np.ndarray | None:
    """Area-weighted centroid (x, y) of the slice loops (those bounding ``layers`` when
    given); None when they enclose no area."""
    v = np.asarray(shape.vertices)
    area_sum, centroid = 0.0, np.zeros(2)
    for sl in getattr(shape.layered, "slices", ()):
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
    return centroid / area_sum if area_sum > 0 else None


# ----------------------------------------------------------------------------- sections


#: a plate's section drops the points within this of the line through their neighbours,
#: mm: a section of a marching-cubes shape has a point every grid step along smooth curves
#: (suzanne: 10k points on 26 pieces, a 41 MB STEP written in 8 s); the laser's kerf is 2-4
#: times wider
SECTION_TOL_MM = 0.05
#: ... and a piece, notches cut, those within this (a twentieth of the notch clearance)
PIECE_TOL_MM = 0.01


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
    simple = shapely.simplify(solid, SECTION_TOL_MM, preserve_topology=True)
    return _polygonal(simple if simple.is_valid else solid)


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


# ----------------------------------------------------------------------------- strip footprint


def ribbon_inner(flat, d: float, side: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The strip of a flat curve as the 3D model sweeps it: (keep mask (n,), inner edge (k, 2)).

    Repeated points are dropped (``keep``); the inner edge is every kept point moved by d
    along its vertex normal (mean of the neighbouring segments' normals) to the inside of
    the winding. ``export.solids.strip_mesh`` builds the strip from the same edge, so the
    notches below cover exactly the strip the assembly check intersects.
    """
    pts = np.asarray(flat, dtype=np.float64)[:, :2]
    keep = np.r_[True, np.linalg.norm(np.diff(pts, axis=0), axis=1) > 1e-9]
    p = pts[keep]
    if len(p) < 2:
        return keep, p.copy()
    seg = np.diff(p, axis=0)
    seg /= np.linalg.norm(seg, axis=1, keepdims=True)
    tan = np.vstack([seg[:1], seg[:-1] + seg[1:], seg[-1:]])
    tan /= np.maximum(np.linalg.norm(tan, axis=1, keepdims=True), 1e-12)
    sgn = inward_side(p) if side is None else side
    nrm = sgn * np.column_stack([-tan[:, 1], tan[:, 0]])
    return keep, p + d * nrm


@dataclass(frozen=True)
class _Footprint:
    """Where a strip passes through one plate's slab, per curve segment (kept points).

    seg : (k,) segment index into the ORIGINAL flat curve; u0, u1 : its extent along the
    plate; z0, z1 : the strip's height there (± t/2 included); run : (k,) run number
    (consecutive segments)
    """

    seg: np.ndarray
    u0: np.ndarray
    u1: np.ndarray
    z0: np.ndarray
    z1: np.ndarray
    run: np.ndarray


def _footprint(sub, d: float, t_strip: float, origin, e2, half: float) -> _Footprint:
    """The strip's extent inside the slab |w| ≤ half of the plate line (origin, e2)."""
    flat = np.asarray(sub.flat, dtype=np.float64)[:, :2]
    z = np.asarray(sub.points, dtype=np.float64)[:, 2]
    keep, inner = ribbon_inner(flat, d)
    idx = np.nonzero(keep)[0]
    outer = flat[keep]
    zk = z[keep]
    empty = _Footprint(*(np.zeros(0),) * 5, np.zeros(0, dtype=np.int64))
    if len(outer) < 2:
        return empty
    n2 = np.array([-e2[1], e2[0]])
    o = np.asarray(origin, dtype=np.float64)
    uo, wo = (outer - o) @ e2, (outer - o) @ n2
    ui, wi = (inner - o) @ e2, (inner - o) @ n2
    # quad corners per segment: P_i, P_i+1, Q_i+1, Q_i (Q = inner edge), with their z
    U = np.stack([uo[:-1], uo[1:], ui[1:], ui[:-1]], axis=1)
    W = np.stack([wo[:-1], wo[1:], wi[1:], wi[:-1]], axis=1)
    Z = np.stack([zk[:-1], zk[1:], zk[1:], zk[:-1]], axis=1)
    hit = (W.min(axis=1) <= half) & (W.max(axis=1) >= -half)
    if not hit.any():
        return empty
    U, W, Z = U[hit], W[hit], Z[hit]
    big = np.inf
    inside = np.abs(W) <= half
    umin = np.where(inside, U, big).min(axis=1)
    umax = np.where(inside, U, -big).max(axis=1)
    zmin = np.where(inside, Z, big).min(axis=1)
    zmax = np.where(inside, Z, -big).max(axis=1)
    Ua, Wa, Za = U, W, Z
    Ub, Wb, Zb = np.roll(U, -1, axis=1), np.roll(W, -1, axis=1), np.roll(Z, -1, axis=1)
    for level in (-half, half):
        da, db = Wa - level, Wb - level
        cross = (da * db) < 0
        with np.errstate(divide="ignore", invalid="ignore"):
            s = np.where(cross, da / (da - db), 0.0)
        uc = Ua + s * (Ub - Ua)
        zc = Za + s * (Zb - Za)
        umin = np.minimum(umin, np.where(cross, uc, big).min(axis=1))
        umax = np.maximum(umax, np.where(cross, uc, -big).max(axis=1))
        zmin = np.minimum(zmin, np.where(cross, zc, big).min(axis=1))
        zmax = np.maximum(zmax, np.where(cross, zc, -big).max(axis=1))
    ok = np.isfinite(umin) & np.isfinite(umax)
    seg_kept = np.nonzero(hit)[0][ok]
    seg = idx[seg_kept]
    run = np.r_[0, np.cumsum(np.diff(seg_kept) > 1)].astype(np.int64) if len(seg) else \
        np.zeros(0, dtype=np.int64)
    return _Footprint(seg, umin[ok], umax[ok], zmin[ok] - t_strip / 2, zmax[ok] + t_strip / 2,
                      run)


# ----------------------------------------------------------------------------- plate choice


@dataclass(frozen=True)
class _PlateSpec:
    origin: tuple[float, float]
    angle: float  # deg in [0, 180)
    owner: str  # the spring it was added for ("" for the structure's main plates)


@dataclass(frozen=True)
class _Layout:
    """The parsed ``plates`` option."""

    main_angles: tuple[float, ...] | None  # through the centre (None: choose)
    main_minimum: int
    centre: tuple[float, float] | None
    own: dict  # spring id → angles (tuple) or count (int) through its own axis
    auto: bool  # add plates for springs the given ones do not support


def _parse_layout(plates, springs) -> _Layout:
    """``plates`` → _Layout. None, a count, angles, or a mapping (see ``make_holders``)."""
    ids = {s.id for s in springs.springs}
    if plates is None:
        return _Layout(None, 2, None, {}, True)
    if isinstance(plates, Mapping):
        known = {"angles", "centre", "center", "springs", "auto", "count"}
        legacy = {k: v for k, v in plates.items() if k in ids}
        bad = set(plates) - known - ids
        if bad:
            raise InputError(f"plates: unknown key(s) {', '.join(sorted(map(str, bad)))}; use "
                             "angles, centre, springs, auto, count or spring ids")
        main = plates.get("angles")
        main = None if main is None else _one_plate_option(main)
        if isinstance(main, int):
            raise InputError("plates.angles: give a list of angles (deg); use count = N for a "
                             "number of plates")
        count = plates.get("count", 2)
        count = _one_plate_option(count) if count is not None else 2
        if not isinstance(count, int):
            raise InputError("plates.count: give a whole number ≥ 2")
        centre = plates.get("centre", plates.get("center"))
        if centre is not None:
            try:
                cx, cy = (float(c) for c in centre)
            except (TypeError, ValueError):
                raise InputError(f"plates.centre = {centre!r}: give [x, y] in mm") from None
            centre = (cx, cy)
        own_in = dict(plates.get("springs") or {})
        own_in.update(legacy)
        own = {}
        for k, v in own_in.items():
            if k not in ids:
                raise InputError(f"plates.springs: no spring {k!r} (springs: "
                                 f"{', '.join(sorted(ids))})")
            own[k] = _one_plate_option(v)
        auto = plates.get("auto", True)
        if not isinstance(auto, bool):
            raise InputError(f"plates.auto = {auto!r}: give true or false")
        if legacy and main is None and "count" not in plates:
            # the old per-spring form: those springs get exactly their own plates
            return _Layout((), 2, centre, own, auto and len(own) < len(ids))
        return _Layout(main, count, centre, own, auto)
    one = _one_plate_option(plates)
    if isinstance(one, int):
        return _Layout(None, one, None, {}, True)
    return _Layout(one, 2, None, {}, True)


def load_holder_layout(path) -> dict:
    """A small TOML file of holder plane angles → the ``plates`` mapping of ``make_holders``.

    ::

        angles = [0, 90]          # main plates through the centre (deg from +x)
        centre = [0.0, -5.0]      # optional, mm in the spring frame
        auto = true               # add plates for springs these do not support
        [springs]
        S2 = [30, 120]            # plates through spring S2's own axis
    """
    import tomllib
    from pathlib import Path

    p = Path(path)
    try:
        data = tomllib.loads(p.read_text())
    except FileNotFoundError:
        raise InputError(f"{p}: holder layout file not found") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise InputError(f"{p}: not a valid TOML file ({exc})") from None
    return data


def parse_holder_option(text):
    """The CLI's ``--holders`` value: "auto", "0,90" (angles) or a .toml file → ``plates``."""
    if text is None:
        return None
    t = str(text).strip()
    if t.lower() in ("", "auto"):
        return None
    if t.lower().endswith(".toml"):
        return load_holder_layout(t)
    try:
        angles = [float(a) for a in t.replace(";", ",").split(",") if a.strip()]
    except ValueError:
        raise InputError(f"--holders {text!r}: give angles in degrees like 0,90, 'auto', or a "
                         ".toml file") from None
    if len(angles) == 1:
        raise InputError(f"--holders {text!r}: give at least 2 plate angles, e.g. 0,90")
    return {"angles": angles}


def _structure_centre(shape, springs, mesh) -> np.ndarray:
    """The centre of the whole structure: area centroid of all slices (or of the solid)."""
    v = np.asarray(shape.vertices)
    centre = _slices_centroid(shape)
    if centre is not None:
        return centre
    try:
        if mesh.is_volume:
            return np.asarray(mesh.center_mass, dtype=np.float64)[:2]
    except Exception:  # noqa: BLE001 - an odd mesh: fall back to the windings
        pass
    pts = [np.asarray(s.flat)[:, :2] for s in springs.sub_springs]
    return np.vstack(pts).mean(axis=0) if pts else v[:, :2].mean(axis=0)


def _unit(angle_deg: float) -> np.ndarray:
    a = math.radians(angle_deg)
    return np.array([math.cos(a), math.sin(a)])


class _SupportModel:
    """Supports of every sub-spring by a set of plate lines (for choosing the plates)."""

    def __init__(self, springs, axes, centres=None):
        centres = winding_centres(springs, axes) if centres is None else centres
        self.centres = centres
        self.curves = []
        for spring in springs.springs:
            for sub in spring.sub_springs:
                flat = np.asarray(sub.flat)[:, :2]
                self.curves.append((sub.id, spring.id, flat, winding_angle(flat, centres[sub.id])))
        self._cache: dict = {}

    def hits(self, spec: _PlateSpec):
        """Per curve: (params, phis) of its crossings with the plate line."""
        key = (round(spec.origin[0], 6), round(spec.origin[1], 6), round(spec.angle, 6))
        if key not in self._cache:
            e = _unit(spec.angle)
            out = []
            for _, _, flat, phi in self.curves:
                seg, t = line_crossings(flat, spec.origin, e)
                out.append((seg + t, phi[seg] + t * (phi[seg + 1] - phi[seg])))
            self._cache[key] = out
        return self._cache[key]

    def stats(self, specs):
        """[(sub id, spring id, count, per_turn, gap_deg)] for plates ``specs``; a curve that
        fewer than 2 plates (of different angles) cross counts as 1 support at most."""
        per = [[] for _ in self.curves]
        angles = [set() for _ in self.curves]
        for spec in specs:
            for i, h in enumerate(self.hits(spec)):
                per[i].append(h)
                if len(h[0]):
                    angles[i].add(round(spec.angle, 3))
        out = []
        for i, (sid, spring_id, _, phi) in enumerate(self.curves):
            if per[i]:
                params = np.concatenate([p for p, _ in per[i]])
                phis = np.concatenate([q for _, q in per[i]])
            else:
                params = phis = np.zeros(0)
            n, pt, gap = _support_stats(params, phis, phi)
            if len(angles[i]) < 2:
                n = min(n, 1)
            out.append((sid, spring_id, n, pt, gap))
        return out

    @staticmethod
    def score(stats):
        ok = [n >= 2 and gap <= MAX_SUPPORT_GAP_DEG + 1e-6 for _, _, n, _, gap in stats]
        excess = sum(max(gap - MAX_SUPPORT_GAP_DEG, 0.0) for *_, gap in stats)
        short = sum(max(2 - n, 0) for _, _, n, _, _ in stats)
        worst = min((pt for _, _, _, pt, _ in stats), default=0)
        return sum(ok), -short, -round(excess, 3), worst


def _plates_through(axis, owner: str, towards) -> list[_PlateSpec]:
    """Candidate plates through a spring's ``axis``: towards each point of ``towards`` (the
    last one first), then every 15°."""
    axis = np.asarray(axis, dtype=np.float64)
    angles = [k * 15.0 for k in range(12)]
    for other in towards:
        v = np.subtract(other, axis)
        if np.linalg.norm(v) > 1e-6:
            angles.insert(0, math.degrees(math.atan2(v[1], v[0])) % 180.0)
    return [_PlateSpec((float(axis[0]), float(axis[1])), a % 180.0, owner) for a in angles]


def _too_parallel(spec: _PlateSpec, others, bounds, min_deg: float = 20.0,
                  min_gap: float = 0.0) -> bool:
    """True if ``spec`` crosses a plate of ``others`` inside ``bounds`` at < min_deg, or runs
    (nearly) parallel to one closer than ``min_gap`` anywhere inside them."""
    e = _unit(spec.angle)
    lo, hi = np.asarray(bounds[0]), np.asarray(bounds[1])
    for o in others:
        delta = abs((spec.angle - o.angle + 90.0) % 180.0 - 90.0)
        if delta >= min_deg:
            continue
        f = _unit(o.angle)
        # distance of the line of ``o`` from ``spec``'s line at the corners of the bounds
        corners = np.array([[lo[0], lo[1]], [hi[0], lo[1]], [lo[0], hi[1]], [hi[0], hi[1]]])
        along = (corners - np.asarray(spec.origin)) @ e
        pts = np.asarray(spec.origin) + np.array([along.min(), along.max()])[:, None] * e
        r = pts - np.asarray(o.origin)
        gaps = np.abs(f[0] * r[:, 1] - f[1] * r[:, 0])
        if gaps.min() < min_gap:
            return True
        den = e[0] * f[1] - e[1] * f[0]
        if abs(den) < 1e-9:
            continue
        r0 = np.subtract(o.origin, spec.origin)
        s = (r0[0] * f[1] - r0[1] * f[0]) / den
        p = np.asarray(spec.origin) + s * e
        if np.all(p >= lo) and np.all(p <= hi):
            return True
    return False


def choose_plates(springs, axes, centre, layout: _Layout, bounds, *,
                  min_gap: float = 0.0, centres=None) -> list[_PlateSpec]:
    """Plate lines for the whole object.

    1. main plates through the structure's centre (the paper's orthogonal planes): n = 2, 3
       or 4 evenly spread (≥ the requested count), rotation searched over 12 steps for the
       most sub-springs supported ≥ 2× per turn; or the given angles;
    2. plates a spring asks for by name (through its own axis);
    3. while a sub-spring is not supported: the plate through an unsupported spring's axis
       (at 15° steps, or towards the centre) that supports most, not crossing another
       plate inside the object at < 20° (a slot there would be very wide).
    Every plate is the solid's whole cross-section, so a plate added for one spring passes
    through the others it meets and is slotted with the plates it crosses.
    """
    model = _SupportModel(springs, axes, centres)
    c = (float(centre[0]), float(centre[1]))
    if layout.main_angles is not None:
        specs = [_PlateSpec(c, float(a) % 180.0, "") for a in layout.main_angles]
    else:
        best, best_key = None, None
        for n in [k for k in PLATE_COUNTS if k >= layout.main_minimum] or \
                [layout.main_minimum]:
            for k in range(ROTATION_STEPS):
                theta0 = k * (180.0 / n) / ROTATION_STEPS
                cand = [_PlateSpec(c, theta0 + i * 180.0 / n, "") for i in range(n)]
                ok, short, excess, worst = model.score(model.stats(cand))
                key = (ok, -n, short, excess, worst)
                if best_key is None or key > best_key:
                    best, best_key = cand, key
            if best_key[0] == len(model.curves):
                break
        specs = list(best)
    for sid, value in layout.own.items():
        axis = tuple(float(x) for x in axes[sid])
        if isinstance(value, tuple):
            specs += [_PlateSpec(axis, a, sid) for a in value]
        else:  # a count: evenly spread through the spring's axis, best rotation
            best, best_key = None, None
            for k in range(ROTATION_STEPS):
                theta0 = k * (180.0 / value) / ROTATION_STEPS
                cand = [_PlateSpec(axis, theta0 + i * 180.0 / value, sid) for i in range(value)]
                key = model.score(model.stats(specs + cand))
                if best_key is None or key > best_key:
                    best, best_key = cand, key
            specs += best
    if not layout.auto:
        return specs
    score = model.score(model.stats(specs))
    for _ in range(4 * max(len(springs.springs), 1)):
        stats = model.stats(specs)
        if score[0] == len(model.curves):
            break
        bad = {(sp, sub) for sub, sp, n, _, gap in stats
               if n < 2 or gap > MAX_SUPPORT_GAP_DEG + 1e-6}
        # through the unsupported spring's axis, and through the middle of a sub-spring's
        # windings where they do not go round that axis
        through = {(sp, tuple(np.round(model.centres[sub], 9))) for sp, sub in bad}
        through |= {(sp, tuple(np.round(axes[sp], 9))) for sp, _ in bad}
        cands = [cand for sid, pt in sorted(through) for cand in _plates_through(pt, sid, [c])]
        best, best_key = None, None
        for cand in cands:
            if _too_parallel(cand, specs, bounds, min_gap=min_gap):
                continue
            key = model.score(model.stats(specs + [cand]))
            if best_key is None or key > best_key:
                best, best_key = cand, key
        if best is None or best_key <= score:
            break
        specs.append(best)
        score = best_key
    return specs


# ----------------------------------------------------------------------------- main


def make_holders(
    shape,
    springs,
    *,
    spring_profile,
    holder_profile,
    clearance_mm: float = 0.2,
    plates=None,
    feet: str = "low",
    foot_mm: float | None = None,
) -> Holders:
    """One holder structure for all springs of ``springs`` on the optimised ``shape``.

    shape : ``ConeShape`` (its ``vertices`` and ``layered.faces`` are the solid)
    springs : ``SpringSet`` (d = strip width = notch depth)
    spring_profile : ``Profile`` of the strips (its ``thickness_mm`` + clearance = notch height)
    holder_profile : ``Profile`` of the plates (``thickness_mm`` = plate thickness; its kerf
                     and ``min_web_mm`` bound the webs left between cuts)
    clearance_mm : play added to the notch height and the slot width
    plates : None (choose), an int (at least that many main plates), a list of angles (deg,
             the main plates through the centre), or a mapping with keys ``angles``,
             ``count``, ``centre`` ([x, y] mm), ``springs`` ({spring id: angles or count}
             through that spring's own axis) and ``auto`` (add plates for unsupported
             springs, default true); spring ids as keys (the old form) mean ``springs``.
    feet : "low" (a flat foot where a plate ends above the table) or "all" (every plate's
           bottom widened to a flat foot: ``pipeline.make_cam`` retries with it when the
           object would tip over)
    foot_mm : how far above a section's bottom its foot starts (default ``FOOT_MM`` × T):
              a higher foot is a wider one

    Returns ``Holders``; ``holders.supported`` tells whether every sub-spring has ≥ 2
    supports per turn (a warning is logged if not). Raises ``GeometryError`` if no plate
    touches the windings.
    """
    import trimesh

    if clearance_mm < 0:
        raise InputError(f"clearance_mm = {clearance_mm} must be ≥ 0")
    if feet not in ("low", "all"):
        raise InputError(f"feet = {feet!r}: use 'low' or 'all'")
    d = float(springs.d)
    if d <= 0:
        raise InputError(f"strip width d = {d} must be > 0")
    mesh = trimesh.Trimesh(np.asarray(shape.vertices), np.asarray(shape.layered.faces),
                           process=False)
    layout = _parse_layout(plates, springs)
    all_subs = [(spring, sub) for spring in springs.springs for sub in spring.sub_springs]
    axes = {spring.id: _axis_point(shape, spring) for spring in springs.springs
            if spring.sub_springs}
    centres = winding_centres(springs, axes)
    t_strip = float(spring_profile.thickness_mm)
    thick = float(holder_profile.thickness_mm)
    st = _Setting(
        mesh=mesh, all_subs=all_subs, axes=axes,
        centre=np.asarray(layout.centre if layout.centre is not None else
                          _structure_centre(shape, springs, mesh), dtype=np.float64),
        sub_phi={sub.id: winding_angle(sub.flat, centres[sub.id]) for _, sub in all_subs},
        centres=centres,
        d=d, t_strip=t_strip, thick=thick, notch_h=t_strip + clearance_mm,
        clearance=float(clearance_mm), kerf=float(getattr(holder_profile, "kerf_mm", 0.0)),
        min_web=float(getattr(holder_profile, "min_web_mm", 0.0)),
        bounds=(mesh.bounds[0, :2], mesh.bounds[1, :2]), min_gap=2.0 * thick + 2.0 * d)
    specs = choose_plates(springs, axes, st.centre, layout, st.bounds, min_gap=st.min_gap,
                          centres=centres)
    hold = _build(st, specs, feet, foot_mm)
    if layout.auto:
        hold = _joined(st, specs, hold, feet, foot_mm)
    bad = [s.sub_spring_id for s in hold.supports if not s.ok]
    if bad:
        log.warning("sub-springs with < 2 holder supports per turn: %s", ", ".join(bad))
    return hold


def _joined(st: _Setting, specs, hold: Holders, feet: str, foot_mm) -> Holders:
    """``hold`` with plates added while a part is held but not joined to the rest (a leg or
    an ear whose plates' sections are cut off from the body): each round, the candidates
    ``_joining_plates`` ranks are built in turn (a notch where a strip runs along the plate
    can still cut a section apart) and the first that leaves fewer groups is kept."""
    strips = [sub.id for _, sub in st.all_subs]
    for _ in range(MAX_JOINING_PLATES):
        groups = hold.groups(strips)
        if len(groups) <= 1:
            break
        for cand in _joining_plates(st, specs, hold, groups)[:JOIN_TRIES]:
            trial = _build(st, specs + [cand], feet, foot_mm)
            if len(trial.groups(strips)) < len(groups):
                log.info("holders: a plate at %.0f° through %s's axis joins %s to the "
                         "structure", cand.angle, cand.owner, ", ".join(groups[1][:4]))
                specs, hold = specs + [cand], trial
                break
        else:
            break
    return hold


#: most plates ``make_holders`` adds to join parts the chosen plates leave apart, and the
#: candidates it builds for each (the best by ``_joining_plates``' estimate first)
MAX_JOINING_PLATES, JOIN_TRIES = 4, 4


@dataclass(frozen=True)
class _Setting:
    """What every build of one object's holders shares (``make_holders`` → ``_build``)."""

    mesh: object  # trimesh.Trimesh, the solid in the spring frame
    all_subs: list  # [(spring, sub-spring)]
    axes: dict  # spring id → (2,) axis point
    centre: np.ndarray  # (2,) where the main plates cross
    sub_phi: dict  # sub-spring id → winding angle per flat point (about its centre)
    d: float
    t_strip: float
    thick: float
    notch_h: float
    clearance: float
    kerf: float
    min_web: float
    bounds: tuple  # (lo, hi) xy of the solid
    min_gap: float  # plates (nearly) parallel keep this far apart
    centres: dict = field(default_factory=dict)  # sub id → ``winding_centres``

    @property
    def spring_of(self) -> dict:
        return {sub.id: spring.id for spring, sub in self.all_subs}


def _joining_plates(st: _Setting, specs, hold: Holders, groups) -> list[_PlateSpec]:
    """Plates through a loose group's spring axis whose section pieces would join groups,
    those joining most first (estimated on the plain section: a piece joins the groups whose
    windings it crosses and the pieces whose column it meets over ≥ 2 plate thicknesses)."""
    spring_of = st.spring_of
    group_of = {n: k for k, g in enumerate(groups) for n in g}
    loose = sorted({spring_of[n] for g in groups[1:] for n in g if n in spring_of})
    held = sorted({spring_of[n] for n in groups[0] if n in spring_of})
    towards = [st.centre] + [st.axes[s] for s in held]
    cands = [cand for sid in loose for cand in _plates_through(st.axes[sid], sid, towards)]
    # and through the middle of a loose sub-spring's windings that do not go round its
    # spring's axis
    off = sorted({(spring_of[n], tuple(np.round(st.centres[n], 9))) for g in groups[1:]
                  for n in g if n in spring_of and n in st.centres
                  and not np.allclose(st.centres[n], st.axes[spring_of[n]])})
    cands += [cand for sid, pt in off for cand in _plates_through(pt, sid, towards)]
    lim = max(0.5 * st.d, st.notch_h)
    ranked = []
    for cand in cands:
        if _too_parallel(cand, specs, st.bounds, min_gap=st.min_gap):
            continue
        e2 = _unit(cand.angle)
        origin = np.asarray(cand.origin)
        pieces = _pieces(cross_section(st.mesh, origin, e2), min_area=1e-6)
        if not pieces:
            continue
        touch = [set() for _ in pieces]
        crs = _plate_crossings(st.all_subs, st.axes, st.sub_phi, origin, e2,
                               end_band=st.thick / 2 + st.clearance, end_gap=st.thick + st.d)
        for cr in crs:
            pt = Point(cr.u, cr.z)
            for k, pc in enumerate(pieces):
                if pc.distance(pt) <= lim:
                    touch[k].add(group_of[cr.sub_id])
        for q in hold.pieces:
            other = _PlateSpec(tuple(q.placement.origin[:2]), q.placement.angle_deg, "")
            p = _line_meet(cand, other)
            if p is None:
                continue
            mine = float((p - origin) @ e2)
            theirs = _vertical_intervals(q.polygon, float((p - other.origin) @ q.placement.direction[:2]),
                                         st.thick)
            for k, pc in enumerate(pieces):
                ivs = _intersect_intervals(_vertical_intervals(pc, mine, st.thick), theirs)
                if any(hi - lo >= 2.0 * st.thick for lo, hi in ivs):
                    touch[k].add(group_of[q.id])
        merged = len(connected(range(len(groups)),
                               [(min(t), x) for t in touch for x in t]))
        if merged < len(groups):
            ranked.append((merged, len(ranked), cand))
    return [cand for *_, cand in sorted(ranked, key=lambda r: r[:2])]


def connected(nodes, edges) -> list[list]:
    """The connected groups of ``nodes`` joined by ``edges`` (pairs; others ignored), each
    sorted, largest first."""
    parent = {n: n for n in nodes}

    def find(x):
        while parent[x] != x:
            parent[x] = parent[parent[x]]
            x = parent[x]
        return x

    for a, b in edges:
        if a in parent and b in parent:
            parent[find(a)] = find(b)
    out: dict = {}
    for n in nodes:
        out.setdefault(find(n), []).append(n)
    return sorted((sorted(g) for g in out.values()), key=lambda g: (-len(g), g))


def _build(st: _Setting, specs, feet: str, foot_mm) -> Holders:
    """Sections, slots, notches and pieces of the plates ``specs`` (see ``make_holders``)."""
    from springcam.cam.webs import remove_thin_webs

    mesh, all_subs, axes, centre, sub_phi = st.mesh, st.all_subs, st.axes, st.centre, st.sub_phi
    d, t_strip, thick, notch_h = st.d, st.t_strip, st.thick, st.notch_h
    clearance_mm, kerf, min_web = st.clearance, st.kerf, st.min_web
    sub_by_id = {sub.id: sub for _, sub in all_subs}
    spring_of = st.spring_of
    play = 0.5 * clearance_mm
    # 1. every plate's section (the whole solid's cross-section in its plane), with a flat
    #    foot down to the table (the lowest strip's underside, if that hangs lower)
    z_table = _table_z(float(mesh.bounds[0, 2]), [sub for _, sub in all_subs], t_strip)
    sections = []
    for spec in specs:
        e2 = _unit(spec.angle)
        sections.append(_with_foot(_polygonal(cross_section(mesh, spec.origin, e2)), z_table,
                                   float(foot_mm) if foot_mm else FOOT_MM * thick,
                                   always=feet == "all"))

    # plates that meet no winding inside the solid go (before anything is slotted for them)
    useful = []
    for i, spec in enumerate(specs):
        sec = sections[i]
        if sec.is_empty:
            continue
        crs = _plate_crossings(all_subs, axes, sub_phi, np.asarray(spec.origin), _unit(spec.angle),
                               end_band=thick / 2 + clearance_mm, end_gap=thick + d)
        lim = max(0.5 * d, notch_h)
        if any(sec.distance(Point(cr.u, cr.z)) <= lim for cr in crs):
            useful.append(i)
    specs = [specs[i] for i in useful]
    sections = [sections[i] for i in useful]

    # 2. interlocking slots where plates cross (grouped by crossing line)
    cuts: list[list] = [[] for _ in specs]
    slot_rec: list[list[Slot]] = [[] for _ in specs]
    crossings_xy: list = []  # (xy, [plate idx], z_lo, z_hi)
    groups: dict = {}
    for i in range(len(specs)):
        for j in range(i + 1, len(specs)):
            p = _line_meet(specs[i], specs[j])
            if p is None:
                continue
            key = (round(float(p[0]), 3), round(float(p[1]), 3))
            groups.setdefault(key, (p, set()))[1].update((i, j))
    for p, members in groups.values():
        members = sorted(members)
        width = _slot_width([specs[i].angle for i in members], thick, clearance_mm)
        spans = {}
        for i in members:
            u = float((p - np.asarray(specs[i].origin)) @ _unit(specs[i].angle))
            spans[i] = _vertical_intervals(sections[i], u, width)
        ivs = _union_intervals([iv for i in members for iv in spans[i]])
        if not ivs:
            continue
        ids = [f"#{i}" for i in members]
        for lo, hi in ivs:
            # every stretch where two or more of the plates have material is banded among
            # them; one too short for bands stays whole in the first and is cut out of the
            # others
            here = [i for i in members
                    if any(a < hi - 1e-6 and b > lo + 1e-6 for a, b in spans[i])]
            if len(here) < 2:
                continue
            banded = hi - lo >= 2.0 * thick * len(here) / 2
            step = (hi - lo) / len(here)
            for k, i in enumerate(here):
                e2 = _unit(specs[i].angle)
                u = float((p - np.asarray(specs[i].origin)) @ e2)
                if banded:
                    keep_lo, keep_hi = lo + k * step, lo + (k + 1) * step
                elif k == 0:
                    keep_lo, keep_hi = lo, hi
                else:
                    keep_lo = keep_hi = hi
                # [lo, hi] is all the material of the column in this stretch (several
                # pieces of a non-convex section included): the slot clears it to its end
                if keep_hi < hi:
                    cuts[i].append(box(u - width / 2, keep_hi, u + width / 2, hi + 0.01))
                if keep_lo > lo:
                    cuts[i].append(box(u - width / 2, lo - 0.01, u + width / 2, keep_lo))
                if not banded and k > 0:
                    cuts[i].append(box(u - width / 2, lo - 0.01, u + width / 2, hi + 0.01))
                slot_rec[i].append(Slot("", float(width), float(lo), float(hi),
                                        float(keep_lo), float(keep_hi),
                                        u, (float(p[0]), float(p[1])),
                                        tuple(x for x in ids if x != f"#{i}")))
            if banded:
                crossings_xy.append((p, here, lo, hi, width))

    # 3. notches: every winding crossing of every plate
    plate_out = []  # per spec: (placement args, pieces info)
    for i, spec in enumerate(specs):
        section = sections[i]
        e2 = _unit(spec.angle)
        axis = np.asarray(spec.origin, dtype=np.float64)
        if section.is_empty:
            plate_out.append(None)
            continue
        comps = _pieces(section, min_area=1e-6)
        crossings = _plate_crossings(all_subs, axes, sub_phi, axis, e2,
                                     end_band=thick / 2 + clearance_mm, end_gap=thick + d)
        prints = {sid: _footprint(sub_by_id[sid], d, t_strip, axis, e2, 0.5 * thick + 0.02)
                for sid in {cr.sub_id for cr in crossings} | set(sub_by_id)}
        notch_geoms, notch_info, used_runs = [], [], set()
        for cr in crossings:
            pt = Point(cr.u, cr.z)
            dist = [c.distance(pt) for c in comps]
            j = int(np.argmin(dist))
            if dist[j] > max(0.5 * d, notch_h):
                continue
            s = _inward_dir(sub_by_id[cr.sub_id], cr.segment, e2, d)
            if s == 0:
                s = _inward(comps[j], cr.u, cr.z, d)
            fp = prints[cr.sub_id]
            ext = 2.0 * d + notch_h
            u0, u1 = sorted((cr.u - s * ext, cr.u + s * d))
            z_lo, z_hi = cr.z - notch_h / 2, cr.z + notch_h / 2
            geom = box(u0, z_lo, u1, z_hi)
            depth = d
            near = np.nonzero(np.abs(fp.seg - cr.segment) <= 1)[0]
            if len(near):
                run = int(fp.run[near[0]])
                sel = fp.run == run
                reach = float(np.max(np.maximum(s * (fp.u0[sel] - cr.u),
                                                s * (fp.u1[sel] - cr.u))))
                back = float(np.min(np.minimum(s * (fp.u0[sel] - cr.u),
                                               s * (fp.u1[sel] - cr.u))))
                zmin, zmax = float(fp.z0[sel].min()), float(fp.z1[sel].max())
                # within the clearance of the nominal notch: the strip seats (as designed)
                inside = (reach <= d + clearance_mm and back >= -ext
                          and zmin >= z_lo - clearance_mm and zmax <= z_hi + clearance_mm)
                if not inside:
                    used_runs.add((cr.sub_id, run))
                    boxes = [box(a - play, b - play, c + play, e + play) for a, b, c, e in
                             zip(fp.u0[sel], fp.z0[sel], fp.u1[sel], fp.z1[sel], strict=True)]
                    foot = shapely.union_all(boxes)
                    # open towards the outside: every box swept outward along u
                    sweep = [box(min(a - play, a - play - s * ext), b - play,
                                 max(c + play, c + play - s * ext), e + play) if s < 0 else
                             box(a - play - ext, b - play, c + play, e + play)
                             for a, b, c, e in zip(fp.u0[sel], fp.z0[sel], fp.u1[sel],
                                                   fp.z1[sel], strict=True)]
                    geom = shapely.union_all([geom, foot, *sweep])
                    depth = max(d, reach + play)
                    z_lo, z_hi = min(z_lo, zmin - play), max(z_hi, zmax + play)
            notch_geoms.append(geom)
            notch_info.append((cr, s, depth, z_lo, z_hi))
        # strips passing through the slab without crossing the plate's plane
        for sid, fp in prints.items():
            for run in np.unique(fp.run):
                if (sid, int(run)) in used_runs:
                    continue
                sel = fp.run == run
                segs = fp.seg[sel]
                if any(np.any(np.abs(segs - cr.segment) <= 1) for cr in crossings
                       if cr.sub_id == sid):
                    continue
                s = _inward_dir(sub_by_id[sid], int(segs[len(segs) // 2]), e2, d) or 1
                ext = 2.0 * d + notch_h
                geoms = [box(a - play - (ext if s > 0 else 0.0), b - play,
                             c + play + (ext if s < 0 else 0.0), e + play)
                         for a, b, c, e in zip(fp.u0[sel], fp.z0[sel], fp.u1[sel], fp.z1[sel],
                                               strict=True)]
                g = shapely.union_all(geoms)
                if g.intersects(section):
                    notch_geoms.append(g)
                    notch_info.append(None)
        plate_poly = section
        if notch_geoms:
            plate_poly = plate_poly.difference(shapely.union_all(notch_geoms))
        if cuts[i]:
            plate_poly = plate_poly.difference(shapely.union_all(cuts[i]))
        plate_out.append((comps, notch_geoms, notch_info, _polygonal(plate_poly)))

    # 4. pieces: thin webs cut away, notches assigned, pieces without notches dropped
    pieces: list[HolderPiece] = []
    plates_out: list[PlatePlacement] = []
    slots_out: list[Slot] = []
    contacts: list[Contact] = []
    repairs: list[WebRepair] = []
    crossings_by_sub: dict[str, list[_Crossing]] = {sub.id: [] for _, sub in all_subs}
    plate_id_of: dict[int, str] = {}
    plate_no = 0
    min_area = max(1.0, 0.5 * thick * thick)
    for i, spec in enumerate(specs):
        if plate_out[i] is None:
            continue
        _, notch_geoms, notch_info, plate_poly = plate_out[i]
        e2 = _unit(spec.angle)
        webs = []
        # drop near-collinear / repeated vertices (the staircases of the strips' footprints:
        # half of suzanne's edges were under 0.2 mm; short edges upset OCC and G-code), then
        # cut away every web too thin for the laser
        plate_poly = _polygonal(plate_poly.simplify(PIECE_TOL_MM))
        if min_web > 0 or kerf > 0:
            plate_poly, webs = remove_thin_webs(plate_poly, min_web=min_web, kerf=kerf)
        parts_here = _pieces(plate_poly, min_area=min_area)
        owner = []
        for geom, info in zip(notch_geoms, notch_info, strict=True):
            if info is None:
                owner.append(-1)
                continue
            near = geom.buffer(0.25 * d, join_style="mitre")
            touch = [p.intersection(near).area for p in parts_here] or [0.0]
            j = int(np.argmax(touch))
            owner.append(j if touch[j] > 0.0 else -1)
        keep = [k for k in range(len(parts_here)) if k in owner]
        if not keep:
            continue
        plate_no += 1
        plate_id = f"H{plate_no}"
        plate_id_of[i] = plate_id
        plate_springs = sorted({spring_of[info[0].sub_id] for o, info in
                                zip(owner, notch_info, strict=True) if o >= 0})
        placement = PlatePlacement(
            plate_id=plate_id, spring_id=spec.owner or _most(
                [spring_of[info[0].sub_id] for o, info in zip(owner, notch_info, strict=True)
                 if o >= 0]),
            origin=np.array([spec.origin[0], spec.origin[1], 0.0]),
            direction=np.array([e2[0], e2[1], 0.0]), angle_deg=float(spec.angle),
            thickness=thick, spring_ids=tuple(plate_springs))
        plates_out.append(placement)
        for sl in slot_rec[i]:
            slots_out.append(Slot(plate_id, sl.width, sl.axis_lo, sl.axis_hi, sl.keep_lo,
                                  sl.keep_hi, sl.u, sl.xy, sl.partners))
        for letter_idx, k in enumerate(keep):
            piece_id = f"{plate_id}{_letter(letter_idx)}"
            notches = []
            for o, info in zip(owner, notch_info, strict=True):
                if o != k or info is None:
                    continue
                cr, s, depth, z_lo, z_hi = info
                notches.append(Notch(piece_id, cr.sub_id, cr.u, cr.z, int(s), depth,
                                     z_hi - z_lo, z_lo, z_hi))
                contacts.append(Contact(cr.sub_id, piece_id, cr.xy, cr.z, cr.segment, cr.t, e2))
                crossings_by_sub[cr.sub_id].append(cr)
            poly = shapely.orient_polygons(parts_here[k])
            for w in webs:  # a web cut away belongs to the piece it was part of (nearest)
                near = int(np.argmin([parts_here[q].distance(Point(w.at)) for q in keep]))
                if keep[near] == k:
                    repairs.append(WebRepair(piece_id, w.width, w.length, w.at))
            sp_ids = sorted({spring_of[n.sub_spring_id] for n in notches})
            pieces.append(HolderPiece(piece_id, plate_id, _most(
                [spring_of[n.sub_spring_id] for n in notches]), poly, placement,
                tuple(notches), tuple(sp_ids)))
    if not pieces:
        raise GeometryError(
            f"no holder plate through the structure's centre ({centre[0]:.1f}, "
            f"{centre[1]:.1f}) touches the windings; check that the springs lie on the shape "
            "or give plate angles with --holders"
        )
    # partner names: plate ids instead of internal indices
    idx_name = {f"#{i}": pid for i, pid in plate_id_of.items()}
    slots_out = [Slot(s.plate_id, s.width, s.axis_lo, s.axis_hi, s.keep_lo, s.keep_hi, s.u,
                      s.xy, tuple(idx_name[x] for x in s.partners if x in idx_name))
                 for s in slots_out]
    for r in repairs:
        log.info("holder %s: cut away a web %.3f mm wide over %.1f mm at (%.1f, %.1f)",
                 r.piece_id, r.width, r.length, *r.at)

    joints = _joints(pieces, crossings_xy, plate_id_of)

    supports = []
    for _spring, sub in all_subs:
        crs = crossings_by_sub[sub.id]
        params = np.array([c.segment + c.t for c in crs])
        phis = np.array([c.phi for c in crs])
        n, per_turn, gap = _support_stats(params, phis, sub_phi[sub.id])
        n_plates = len({pc.plate_id for pc in pieces for nt in pc.notches
                        if nt.sub_spring_id == sub.id})
        supports.append(Support(sub.id, n, float(sub.turns), per_turn, gap, n_plates))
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
        joints=tuple(joints),
        centre=frozen(centre, np.float64),
        repairs=tuple(repairs),
        feet=feet,
        foot_mm=float(foot_mm) if foot_mm else FOOT_MM * thick,
    )


def _most(items) -> str:
    if not items:
        return ""
    vals, counts = np.unique(np.asarray(items, dtype=object).astype(str), return_counts=True)
    return str(vals[int(np.argmax(counts))])


def _table_z(z_bottom: float, subs, t_strip: float) -> float:
    """Where the table is: the solid's bottom, or the lowest strip's underside if that
    hangs lower."""
    return min([float(z_bottom)] +
               [float(np.asarray(sub.points)[:, 2].min()) - t_strip / 2 for sub in subs])


def footed(hold: Holders, shape, springs, *, strip_thickness: float, foot_mm: float) -> Holders:
    """``hold`` as it would stand with every plate on a flat foot ``foot_mm`` high
    (``make_holders(feet="all")``): the foot ``_with_foot`` adds to each plate's section is
    added to its lowest piece. A stand-in for choosing the foot height (``check_structure``
    of it: spot's margins came within 0.15 mm of the real builds') without building the
    plates again; the notches and webs cut into the foot are left out."""
    from dataclasses import replace

    import trimesh

    mesh = trimesh.Trimesh(np.asarray(shape.vertices), np.asarray(shape.layered.faces),
                           process=False)
    z_table = _table_z(float(mesh.bounds[0, 2]), springs.sub_springs, float(strip_thickness))
    pieces = list(hold.pieces)
    for plate in hold.plates:
        ks = [k for k, pc in enumerate(pieces) if pc.plate_id == plate.plate_id]
        section = _polygonal(cross_section(mesh, plate.origin[:2], plate.direction[:2]))
        if not ks or section.is_empty:
            continue
        foot = _with_foot(section, z_table, float(foot_mm), always=True).difference(section)
        low = min(ks, key=lambda k: pieces[k].polygon.bounds[1])
        pieces[low] = replace(pieces[low], polygon=_polygonal(pieces[low].polygon.union(foot)))
    return replace(hold, pieces=tuple(pieces), feet="all", foot_mm=float(foot_mm))


def _with_foot(section, z_table: float, height: float, *, always: bool = False):
    """``section`` with its lowest part extended straight down to ``z_table`` (a flat foot
    as wide as the section is ``height`` above its bottom) when it ends above the table
    (the lowest strip's underside hangs lower than the solid), or ``always`` (a wider
    stance for an object that would tip over on its rounded bottom)."""
    if section.is_empty:
        return section
    zb = section.bounds[1]
    if zb <= z_table + 1e-6 and not always:
        return section
    band = section.intersection(box(section.bounds[0] - 1, zb - 1, section.bounds[2] + 1,
                                    zb + height))
    feet = [box(g.bounds[0], z_table, g.bounds[2], g.bounds[3])
            for g in shapely.get_parts(band) if g.geom_type == "Polygon" and g.area > 0]
    if not feet:
        return section
    return _polygonal(shapely.union_all([section, *feet]))


def _line_meet(a: _PlateSpec, b: _PlateSpec):
    """(2,) where the plate lines meet in xy, or None if (nearly) parallel."""
    e, f = _unit(a.angle), _unit(b.angle)
    den = e[0] * f[1] - e[1] * f[0]
    if abs(den) < math.sin(math.radians(5.0)):
        return None
    r = np.subtract(b.origin, a.origin)
    s = (r[0] * f[1] - r[1] * f[0]) / den
    return np.asarray(a.origin, dtype=np.float64) + s * e


def _vertical_intervals(section, u: float, width: float) -> list[tuple[float, float]]:
    """Heights where a plate section has material within width/2 of the vertical line at
    u (where a plate crossing there would meet it), merged, bottom up."""
    if section.is_empty:
        return []
    minz, maxz = section.bounds[1], section.bounds[3]
    hit = section.intersection(box(u - width / 2, minz - 1.0, u + width / 2, maxz + 1.0))
    spans = sorted((float(g.bounds[1]), float(g.bounds[3])) for g in shapely.get_parts(hit)
                   if g.geom_type == "Polygon" and g.area > 1e-9)
    out: list[list[float]] = []
    for lo, hi in spans:
        if out and lo <= out[-1][1] + 1e-6:
            out[-1][1] = max(out[-1][1], hi)
        else:
            out.append([lo, hi])
    return [(a, b) for a, b in out]


def _union_intervals(spans) -> list[tuple[float, float]]:
    out: list[list[float]] = []
    for lo, hi in sorted(spans):
        if out and lo <= out[-1][1] + 1e-6:
            out[-1][1] = max(out[-1][1], hi)
        else:
            out.append([lo, hi])
    return [(a, b) for a, b in out]


def _intersect_intervals(a, b) -> list[tuple[float, float]]:
    out = []
    for lo1, hi1 in a:
        for lo2, hi2 in b:
            lo, hi = max(lo1, lo2), min(hi1, hi2)
            if hi - lo > 1e-6:
                out.append((lo, hi))
    return sorted(out)


def _inward_dir(sub, segment: int, e2, d: float) -> int:
    """+1 / −1: which way along the plate the strip lies from its outer edge (0: grazing)."""
    flat = np.asarray(sub.flat)[:, :2]
    j = min(max(segment, 0), len(flat) - 2)
    tan = flat[j + 1] - flat[j]
    nt = np.linalg.norm(tan)
    if nt < 1e-12:
        return 0
    tan = tan / nt
    nrm = inward_side(flat) * np.array([-tan[1], tan[0]])
    c = float(nrm @ e2)
    if abs(c) < 0.2:
        return 0
    return 1 if c > 0 else -1


def _joints(pieces, crossings_xy, plate_id_of) -> list[Joint]:
    """Piece pairs slotted together: both have material on the shared vertical line."""
    out = []
    by_plate: dict[str, list[HolderPiece]] = {}
    for p in pieces:
        by_plate.setdefault(p.plate_id, []).append(p)
    for p, members, lo, hi, width in crossings_xy:
        present = []
        for i in members:
            pid = plate_id_of.get(i)
            if pid is None:
                continue
            for piece in by_plate.get(pid, []):
                pl = piece.placement
                u = float((p - pl.origin[:2]) @ pl.direction[:2])
                col = box(u - width / 2 - 0.5, lo, u + width / 2 + 0.5, hi)
                inter = piece.polygon.intersection(col)
                if inter.area > 1e-6:
                    present.append((piece.id, inter.bounds[1], inter.bounds[3], pid))
        for a in range(len(present)):
            for b in range(a + 1, len(present)):
                ia, ib = present[a], present[b]
                if ia[3] == ib[3]:
                    continue  # two pieces of one plate
                if min(ia[2], ib[2]) - max(ia[1], ib[1]) >= -1e-6:
                    out.append(Joint(ia[0], ib[0], (float(p[0]), float(p[1])), float(lo),
                                     float(hi)))
    return out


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


__all__ = [
    "Contact",
    "HolderPiece",
    "Joint",
    "WebRepair",
    "Holders",
    "Notch",
    "PlatePlacement",
    "Slot",
    "Support",
    "choose_plates",
    "load_holder_layout",
    "parse_holder_option",
    "ribbon_inner",
    "cross_section",
    "inward_side",
    "line_crossings",
    "make_holders",
    "winding_angle",
]
