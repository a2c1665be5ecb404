"""Springs on the optimised shape (paper Sec. 5) and the computed proof that they pack.

A winding climbs h per turn: the point at height z sits at label frac(φ(z) + ψ) of the
contour Ω(z) (the shape sliced at z, restricted to the branch's faces), with
φ(z) = ∫ dz / h(z). In a layer whose smallest slope a_l = min f·n_z is flatter than
needed, h(z) shrinks to h_l = (d+g)·√(1−a_l²)/a_l (denser windings, better coverage), so
the horizontal offset between neighbouring windings, ∫ a/√(1−a²) dz over one turn, stays
≥ d + g everywhere.

Labels are carried up the surface (``_track_seam``): the seam (label 0) starts where the
ray from the contour's centroid along the start angle leaves it, reference points start
evenly spaced in arc length, and from one tracking height to the next every point moves
to the nearest point of the next contour (a path orthogonal to the contours), relaxing
toward even spacing more slowly than the winding moves along the contour. Arc-length
fractions measured afresh at every height from a ray's crossing slide back wherever the
contour lengthens fast before them (a near-flat shelf, a lobe growing out of it) or the
outermost crossing jumps, and the winding folds there; carried labels do not. Between two
tracking heights (≤ ``TRACK_MM`` apart, closer where the contour moves fast, and at every
layer bound) a winding point is the blend, linear in z, of its label's points on the two
contours; samples are added where it passes a contour corner.

Per spring, the seam starts at the turn of the start angle (``SEAM_CANDIDATES``) where it
moves least on the surface (probed cheaply before winding: a seam on an arm that grows
out or retracts is dragged along it, and every label with it). The phase ψ is 0 and the
labels relax slowly unless one of the spring's sub-springs does not pack (or fails the
caller's ``accept``: the pipeline passes CAM's kerf + web test); then the next of
``PHASES``, and then labels evenly spaced from the same seam (``RELAX_TRIES``), each
logged. A narrow finger of a contour wound where it is born, or a large part of the
contour retracting, is what those tries are for.

A layer's contours come as intervals inside which every contour point moves linearly with
z (``geometry.contours``: one per *critical interval* between two consecutive distinct
vertex heights, or, on a mesh with a distinct height at nearly every vertex such as the
projection's marching cubes, keyframe bands ≤ 0.25 mm apart).

Ends and cuts: one spring per branch (maximal chain of the layer graph); a floor or lid
(an end layer facing the other way than its neighbour) is not wound; caps are wound until
area/perimeter of the contour drops below d; next to a contour split or merge (a branch
slice, or a bump inside a layer) the loop has a neck narrower than the strip, so d/(d+g)
turns before a split / after a merge are left out and a new sub-spring starts; sub-springs
also end exactly where f switches.

Packability (``verify_springs``) is computed, not assumed: each sub-spring's flat curve is
simple, the union of its strip (half-turn pieces buffered by d toward the material) is one
polygon without holes, and every two non-adjacent pieces are ≥ g apart.
"""

from __future__ import annotations

import dataclasses
import functools
import logging
import math
from dataclasses import dataclass

import numpy as np

from springcam.errors import GeometryError
from springcam.forked import Beside, forked_map
from springcam.geometry.contours import QUICK_TREE, Interval, layer_contours
from springcam.geometry.gaps import apart_along, closest_pairs, min_gap
from springcam.geometry.model import ConeShape, Spring, SpringSet, SubSpring

log = logging.getLogger(__name__)

#: target chord length of the spring polyline, mm (sagitta ≈ chord²/(8r): 0.02 mm at r = 6)
CHORD_MM = 1.0
#: a stretch that leaves and comes back within d is cut across when it is shorter than this
#: many d (``cut_excursions``)
EXCURSION_WIDTHS = 40.0
#: labels closer than this are not split again (``_advance``)
DU_MIN = 1e-9
#: samples per turn, bounds
MIN_SAMPLES_PER_TURN, MAX_SAMPLES_PER_TURN = 64, 2048
#: a spring ends where area/perimeter of the contour drops below this many strip widths d:
#: a convex contour's inradius is ≥ area/perimeter, so the last winding's strip (offset d
#: inward) cannot fold onto itself, also for long thin contours near the top of a cap
END_WIDTHS = 1.0
#: turns left out next to a contour split or merge, in units of d/(d+g): the loop's neck
#: closes by ≥ 2(d+g) per turn on a shape with slope ≥ a_min, so d/(d+g) turns away from the
#: split it is ≥ 2d wide and the strip (offset d inward) no longer folds onto itself
NECK_FACTOR = 1.0
#: relaxed spacing h_l is this much above the bound (d+g)·√(1−a_l²)/a_l: room for the
#: polyline's discretisation and for a_l measured per layer while the slope varies inside it
#: (at 1.02 the bundled vase's first turn came 0.05 mm under g in the CAM's gap check)
RELAX_MARGIN = 1.10
#: sub-springs shorter than this many turns are left out (not worth a part)
MIN_SUB_TURNS = 0.25
#: a shape's layers have their contours solved by forked workers from this many faces on
#: (fewer: starting the workers costs more than they save)
FORK_FACES = 20_000
#: a sub-spring with at least this many points has CAM's test (``accept``) run by a forked
#: worker beside its proof (fandisk's 15 000-point strip: proof 0.6 s, CAM's test 1.2 s);
#: a smaller one's tests cost less than the fork
ACCEPT_BESIDE_POINTS = 4_000
#: accepted shortfall of a measured gap below g, mm: chords cut the contour's corners a
#: little (and the laser is not more precise than this anyway)
GAP_TOL_MM = 0.05
#: a crowded spring end is shortened in steps of this arc length (mm) …
TRIM_STEP_MM = 2.0
#: … by at most this many turns
TRIM_MAX_TURNS = 0.5
#: … judged on that stretch and this many turns before it (the winding it crowds is one
#: turn before, the proof's neighbours are up to two half-turns farther)
TRIM_WINDOW_TURNS = 1.5
#: the seam and the winding's reference points are carried up the surface in steps of at
#: most this height, mm (the keyframe bands of a marching-cubes shape are 0.25 mm apart)
TRACK_MM = 0.25
#: … halved where the contour moves more than this in one step (a near-flat shelf), mm …
TRACK_MOVE_MM = 1.0
#: … down to this height, mm
TRACK_MIN_MM = 0.02
#: reference points along a contour are at most this far apart (arc length), mm: between
#: two the winding's position is interpolated in arc length
TRACER_MM = 2.0
#: samples per turn follow the reference points' largest spread (arc per label over the
#: even spacing) up to this factor (beyond, the corners between samples are kept anyway)
MAX_STRETCH = 4.0
#: a tracking contour's vertices turning more than this get a sample where the winding
#: passes them (a chord across a corner of angle θ cuts ≈ chord·θ/4 off the gap: 0.02 mm
#: at 5°)
SHARP_DEG = 5.0
#: spacing of the points that find a contour's nearest segments, mm
NEAR_MM = 0.5
#: reference points relax toward even arc-length spacing by at most one perimeter per this
#: many turns (first try: a quarter as fast as the winding moves along the contour, so it
#: never turns back), or at once (0: second try, where a large part of the contour retracts)
RELAX_TRIES = (4.0, 0.0)
#: seam start directions compared per spring (turns of the start angle, degrees; the first
#: is the start angle itself) …
SEAM_CANDIDATES = (0.0, 45.0, 90.0, 135.0, 180.0, 225.0, 270.0, 315.0)
#: … by how far their seam moves, probed every this many mm of height …
SEAM_PROBE_MM = 0.5
#: … another replaces the start angle only where its seam moves less than this times as far
SEAM_PREFER = 0.8
#: phases (turns) tried for a spring's windings, in order, until every sub-spring packs
PHASES = (0.0, 0.25, 0.5, 0.75)
#: where neighbouring windings come closer than g, the layers around get the spacing the
#: gap asks for times this, at most this many times per relaxation (``_wind``'s widen)
WIDEN_MARGIN = 1.05
WIDEN_TRIES = 2
#: widest winding spacing a widen may give, in h: a layer the shape made exactly as steep as
#: a_min leaves its windings c·h − d ≈ g + 0.14 mm apart (the 0.01 slope margin), which a
#: winding not quite orthogonal to the contours uses up (branch lying down: 0.14-0.5 mm
#: short over z = 16-30 mm at every layout; it packed only after the whole shape was made
#: 0.05 steeper, and packs at its 4th layout with these layers up to 1.33 h apart)
MAX_WIDEN = 1.4
#: most turns a single spring may have (guards against a near-flat shape and a tiny h)
MAX_TURNS = 5000


# ----------------------------------------------------------------------------- contours


def _shape_stats(xy: np.ndarray):
    """Segments (k, E, 2), their lengths (k, E), perimeters (k,), area centroids (k, 2),
    signed areas (k,)."""
    nxt = np.concatenate([xy[:, 1:], xy[:, :1]], axis=1)
    seg = nxt - xy
    seglen = np.sqrt(seg[..., 0] ** 2 + seg[..., 1] ** 2)
    per = seglen.sum(axis=1)
    cross = xy[..., 0] * nxt[..., 1] - nxt[..., 0] * xy[..., 1]
    area = 0.5 * cross.sum(axis=1)
    c = _area_centroid(((xy[..., 0] + nxt[..., 0]) * cross).sum(axis=1),
                       ((xy[..., 1] + nxt[..., 1]) * cross).sum(axis=1), area, per,
                       xy.mean(axis=1))
    return seg, seglen, per, c, area


def _area_centroid(mx, my, area, per, mean) -> np.ndarray:
    """(k, 2) area centroids from the shoelace moments Σ(x_i + x_i+1)·cross_i (``mx``, ``my``)
    and signed areas; a polygon of (nearly) no area for its perimeter takes its ``mean``
    point."""
    ok = np.abs(area) > 1e-12 * np.maximum(1.0, per**2)
    safe = np.where(ok, area, 1.0)[:, None]
    return np.where(ok[:, None], np.column_stack([mx, my]) / (6 * safe), mean)


def points_at_fraction(xy: np.ndarray, frac: np.ndarray, seam_dir: np.ndarray, *,
                       clockwise: bool = False, full: bool = False):
    """Points at arc-length fraction ``frac`` (k,) of closed CCW polygons ``xy`` (k, E, 2).

    The seam is where the ray from each polygon's centroid along ``seam_dir`` (2,) leaves it
    (its outermost crossing), so it moves continuously with the contour; the fraction runs
    counter-clockwise from the seam (clockwise if asked).

    Returns (k, 2) points, (k,) perimeters, (k, 2) centroids, (k,) areas; with ``full``
    also (k,) segment index of each point, (k,) its arc position from vertex 0 and the
    (k, E) cumulative segment lengths (in traversal order: reversed when clockwise).
    """
    if clockwise:
        xy = xy[:, ::-1]
    seg, seglen, per, center, area = _shape_stats(xy)
    k, e, _ = xy.shape
    ux, uy = float(seam_dir[0]), float(seam_dir[1])
    rx = xy[..., 0] - center[:, 0:1]
    ry = xy[..., 1] - center[:, 1:2]
    denom = seg[..., 0] * uy - seg[..., 1] * ux
    okd = np.abs(denom) > 1e-15
    sd = np.where(okd, denom, 1.0)
    s = (ry * ux - rx * uy) / sd
    t = (rx + s * seg[..., 0]) * ux + (ry + s * seg[..., 1]) * uy
    hit = okd & (s >= 0) & (s < 1) & (t > 0)
    idx = np.argmax(np.where(hit, t, -np.inf), axis=1)
    rows = np.arange(k)
    s_hit = s[rows, idx]
    none = ~hit[rows, idx]
    if none.any():  # centroid outside the contour: seam at the vertex farthest along u
        idx[none] = np.argmax(rx[none] * ux + ry[none] * uy, axis=1)
        s_hit[none] = 0.0
    cum = np.cumsum(seglen, axis=1)  # cum[:, j] = arc length at the end of segment j
    start = cum[rows, idx] - seglen[rows, idx] + s_hit * seglen[rows, idx]
    target = np.mod(start + frac * per, np.where(per > 0, per, 1.0))
    j = np.minimum((cum <= target[:, None]).sum(axis=1), e - 1)
    lj = seglen[rows, j]
    w = np.where(lj > 0, (target - (cum[rows, j] - lj)) / np.where(lj > 0, lj, 1.0), 0.0)
    pts = xy[rows, j] + np.clip(w, 0.0, 1.0)[:, None] * seg[rows, j]
    if full:
        return pts, per, center, np.abs(area), j, target, cum
    return pts, per, center, np.abs(area)


# ----------------------------------------------------------------------------- the seam


def _at_arc(xy, seg, seglen, cum, target):
    """Points at arc positions ``target`` (k,) of closed polygons (k, E, 2) (from vertex 0, in
    the arrays' order): (k, 2) points and (k,) their segment index."""
    k, e = len(target), xy.shape[1]
    if len(xy) == 1:  # one polygon: a binary search per point
        j = np.minimum(np.searchsorted(cum[0], target, side="right"), e - 1)
    else:
        j = np.minimum((cum <= target[:, None]).sum(axis=1), e - 1)
    rows = np.arange(k) if len(xy) == k else np.zeros(k, dtype=np.int64)
    lj = seglen[rows, j]
    w = np.where(lj > 0, (target - (cum[rows, j] - lj)) / np.where(lj > 0, lj, 1.0), 0.0)
    return xy[rows, j] + np.clip(w, 0.0, 1.0)[:, None] * seg[rows, j], j


class _Nearest:
    """Nearest points of one closed polygon c (E, 2) to many points: candidate segments from
    a k-d tree over points every ``NEAR_MM`` along it (a long segment has many)."""

    def __init__(self, c, seglen, cum):
        from scipy.spatial import cKDTree

        self.c, self.seglen, self.cum = c, seglen, cum
        self.seg = np.roll(c, -1, axis=0) - c
        cnt = np.maximum(np.ceil(seglen / NEAR_MM).astype(np.int64), 1)
        self.sid = np.repeat(np.arange(len(c)), cnt)
        frac = (np.arange(int(cnt.sum())) - np.repeat(np.cumsum(cnt) - cnt, cnt)) / np.repeat(cnt, cnt)
        self.tree = cKDTree(c[self.sid] + frac[:, None] * self.seg[self.sid], **QUICK_TREE)
        # x and y apart: the candidates below are contiguous (k, 12) arrays, a third of the
        # time of (k, 12, 2) ones for the same sums of two products (one per tracking step)
        self.cx, self.cy = c[:, 0].copy(), c[:, 1].copy()
        self.sx, self.sy = self.seg[:, 0].copy(), self.seg[:, 1].copy()
        self.l2 = self.sx * self.sx + self.sy * self.sy
        self.l2_safe = np.where(self.l2 > 0, self.l2, 1.0)

    def __call__(self, q):
        """(k,) arc positions (from vertex 0) of the points nearest to q (k, 2)."""
        k = min(4, len(self.sid))
        _, near = self.tree.query(q, k=k)
        cand = self.sid[np.asarray(near).reshape(len(q), k)]
        cand = np.concatenate([cand, (cand - 1) % len(self.c), (cand + 1) % len(self.c)], axis=1)
        sx, sy = self.sx[cand], self.sy[cand]
        dx, dy = q[:, 0:1] - self.cx[cand], q[:, 1:2] - self.cy[cand]
        w = np.clip((dx * sx + dy * sy) / self.l2_safe[cand], 0.0, 1.0)
        rx, ry = dx - w * sx, dy - w * sy
        best = np.argmin(rx * rx + ry * ry, axis=1)
        rows = np.arange(len(q))
        j = cand[rows, best]
        return self.cum[j] - self.seglen[j] * (1.0 - w[rows, best])


def _unwrap(raw, expected, per):
    """``raw`` arc offsets (mod ``per``) taken nearest to ``expected``."""
    return expected + np.mod(raw - expected + 0.5 * per, per) - 0.5 * per


@dataclass(frozen=True)
class _Seam:
    """The seam and the winding's reference points, carried up the surface.

    At tracking height ``z[i]`` the reference points of step i have labels ``label`` (in
    [0, 1), the seam first, label 0) at arc ``rel`` from the seam along the contour
    (traversal order) and lie at ``xy``; rows ``off[i]:off[i + 1]`` of the flat arrays.
    """

    z: np.ndarray  # (T,)
    off: np.ndarray  # (T + 1,)
    label: np.ndarray
    rel: np.ndarray
    xy: np.ndarray
    per: np.ndarray  # (T,) contour length at each tracking height
    stretch: np.ndarray  # (T,) largest arc per label of the step, in units of its length
    width: np.ndarray  # (T,) area/perimeter of each step's contour
    cent: np.ndarray  # (T, 2) its centroid
    coff: np.ndarray  # (T + 1,) rows of each step's contour in the arrays below
    cxy: np.ndarray  # the step's contour from the seam round to the seam again
    crel: np.ndarray  # arc of each of its points from the seam
    ckey: np.ndarray  # step index + crel / per (sorted)
    csharp: np.ndarray  # its points that turn more than SHARP_DEG
    reset: np.ndarray  # (T,) bool: the step's points were spread anew

    def even(self, spacing_mm: float) -> _Seam:
        """The same seam and contours, with the points at every step evenly spaced in arc
        length from the seam (no carrying, no relaxation)."""
        import dataclasses

        labels, rels, xys, offs = [], [], [], [0]
        for a in range(len(self.z)):
            per = float(self.per[a])
            m = max(8, int(math.ceil(per / spacing_mm)))
            lab = np.arange(m) / m
            labels.append(lab)
            rels.append(lab * per)
            xys.append(self._on_contour(np.full(m, a), lab * per))
            offs.append(offs[-1] + m)
        return dataclasses.replace(self, off=np.array(offs), label=np.concatenate(labels),
                                   rel=np.concatenate(rels), xy=np.vstack(xys),
                                   stretch=np.ones(len(self.z)))

    def _cell(self, z):
        last = len(self.z) - 1
        a = np.clip(np.searchsorted(self.z, z, side="right") - 1, 0, last)
        b = np.minimum(a + 1, last)
        dz = self.z[b] - self.z[a]
        w = np.clip((z - self.z[a]) / np.where(dz > 0, dz, 1.0), 0.0, 1.0)
        # below a step whose points were spread anew the points of the step below hold
        # (the spring is cut there: the piece that ends there must not see the new ones)
        return a, b, np.where(self.reset[b] & (b > a), 0.0, w)

    def place(self, z, t):
        """(k, 2) points of the winding at heights z (k,) with labels t (k,).

        The two tracking heights around z each place label t on their contour (linear in
        arc length between its two reference points), and the point is their blend,
        linear in z: the ruled band between the two contours (0.25 mm apart), along
        which every point moves continuously with z and t.
        """
        a, b, w = self._cell(z)
        return (1.0 - w)[:, None] * self._point(a, t) + w[:, None] * self._point(b, t)

    def between(self, values, z):
        """Per-step ``values`` (T,) interpolated at heights z."""
        a, b, w = self._cell(z)
        return (1.0 - w) * values[a] + w * values[b]

    def breakpoints(self, phi_at_z):
        """φ where the winding passes a corner of a tracking step's contour (there the
        band's points turn: samples there keep the polyline on the band).

        phi_at_z : (T,) φ at the tracking heights.
        """
        step, lab = self._corner_labels
        out = []
        for cell in (step - 1, step):  # a step's contour bounds the cells below and above it
            ok = (cell >= 0) & (cell < len(self.z) - 1) & self.csharp
            c, u = cell[ok], lab[ok]
            lo, hi = phi_at_z[c], phi_at_z[c + 1]
            for k in (0, 1):
                ph = np.floor(lo - u) + 1 + k + u
                out.append(ph[(ph > lo) & (ph < hi)])
        return np.concatenate(out) if out else np.zeros(0)

    @functools.cached_property
    def _corner_labels(self):
        """Tracking step (the rows of ``cxy``) and label of every stored contour point: the
        same for every phase a spring's layout tries (one interpolation per step, a second
        of a 3000-step spring's tries)."""
        step = np.repeat(np.arange(len(self.z)), np.diff(self.coff))
        lab = np.empty(len(self.crel))
        for a in range(len(self.z)):
            r0, r1 = self.coff[a], self.coff[a + 1]
            o0, o1 = self.off[a], self.off[a + 1]
            lab[r0:r1] = np.interp(self.crel[r0:r1], np.append(self.rel[o0:o1], self.per[a]),
                                   np.append(self.label[o0:o1], 1.0))
        return step, lab

    @functools.cached_property
    def _label_key(self):
        """Step index + label of every reference point (sorted; searched by ``_point``)."""
        return np.repeat(np.arange(len(self.z)), np.diff(self.off)) + self.label

    def _point(self, a, t):
        """(k, 2) points of labels t on the contours of tracking steps a."""
        first = self.off[a]
        key = self._label_key
        i1 = np.maximum(np.searchsorted(key, a + t, side="right") - 1, first)
        wrap = i1 + 1 >= self.off[a + 1]
        i2 = np.where(wrap, first, i1 + 1)
        u1 = self.label[i1]
        u2 = np.where(wrap, 1.0, self.label[i2])
        r1 = self.rel[i1]
        r2 = np.where(wrap, self.per[a], self.rel[i2])
        f = np.clip((t - u1) / np.maximum(u2 - u1, 1e-12), 0.0, 1.0)
        r = r1 + f * (r2 - r1)  # arc from the seam on step a's contour
        # between two reference points the contour is the polyline through its vertices:
        # walk it (the step's stored contour vertices)
        return self._on_contour(a, r)

    def _on_contour(self, a, r):
        c0 = self.coff[a]
        n = self.coff[a + 1] - c0
        # arc from the seam of each stored vertex, per step: searchsorted on a global key
        key = self.ckey
        pos = a * 1.0 + r / np.where(self.per[a] > 0, self.per[a], 1.0)
        j = np.clip(np.searchsorted(key, pos, side="right") - 1, c0, c0 + n - 2)
        ra, rb = self.crel[j], self.crel[j + 1]
        f = np.clip((r - ra) / np.where(rb > ra, rb - ra, 1.0), 0.0, 1.0)[:, None]
        return self.cxy[j] + f * (self.cxy[j + 1] - self.cxy[j])


@dataclass(frozen=True)
class _Step:
    """One tracking height: the contour there and the reference points on it."""

    z: float
    c: np.ndarray  # (E, 2) contour, traversal order
    seglen: np.ndarray
    cum: np.ndarray
    per: float
    width: float  # area / perimeter
    cent: np.ndarray
    nloops: int
    small: bool
    s_seam: float  # arc of the seam from vertex 0
    lab: np.ndarray
    rel: np.ndarray
    pts: np.ndarray
    moved: float  # how far the contour moved since the step below, mm
    reset: bool  # the points were spread anew (not carried from the step below)


def _advance(prev: _Step | None, contour_at, z: float, seam_dir, spacing_mm: float,
             min_width: float, relax_mm) -> _Step:
    c, nloops = contour_at(z)
    xy = c[None]
    seg, seglen, per_a, cen, area = _shape_stats(xy)
    cum = np.cumsum(seglen, axis=1)
    per = float(per_a[0])
    width = abs(float(area[0])) / per if per > 0 else 0.0
    small = per <= 0 or width < min_width
    moved = 0.0
    # (a reset blends into the step below: only between two steps too small to wind)
    reset = prev is None or (small and prev.small) or nloops != prev.nloops or per <= 0
    if reset:  # the seam where the ray along seam_dir leaves the contour
        s_seam = float(points_at_fraction(xy, np.zeros(1), seam_dir, full=True)[5][0])
    else:
        near = _Nearest(c, seglen[0], cum[0])
        arc = near(prev.pts)
        s_seam = float(arc[0])
    if reset:
        m = max(8, int(math.ceil(per / spacing_mm)))
        lab = np.arange(m) / m
        rel = lab * per
    else:
        lab = prev.lab
        scale = per / prev.per if prev.per > 0 else 1.0
        rel = np.clip(_unwrap(np.mod(arc - s_seam, per), prev.rel * scale, per), 0.0, per)
        rel[0] = 0.0
        rel = np.maximum.accumulate(rel)
        # how far the contour moved: the points' own moves, and arc that opened between two
        moved_pts, _ = _at_arc(xy, seg, seglen, cum, np.mod(s_seam + rel, per))
        gap_old = np.diff(np.append(prev.rel, prev.per)) * scale
        gap_new = np.diff(np.append(rel, per))
        moved = max(float(np.max(np.linalg.norm(moved_pts - prev.pts, axis=1))),
                    float(np.max(np.abs(gap_new - gap_old))))
        # relax toward even spacing, each point by at most one perimeter per relax_mm of
        # height: slower than the winding moves along the contour, so it never turns back
        rm = relax_mm(z)
        if rm > 0:
            step = per * (z - prev.z) / rm
            rel = np.clip(lab * per, rel - step, rel + step)
        else:
            rel = lab * per
        # add points where neighbours drifted apart, drop every other where they crowd
        gap = np.diff(np.append(rel, per))
        du = np.diff(np.append(lab, 1.0))
        extra = np.maximum(np.ceil(gap / spacing_mm).astype(np.int64) - 1, 0)
        # a label interval split so often that its halves would round to its ends stays
        # whole (a lobe growing out between two labels, split at every step: equal labels
        # then sorted the arcs out of order, and the winding jumped across the contour)
        extra[du < DU_MIN * (extra + 1)] = 0
        if extra.any():
            rep = np.repeat(np.arange(len(rel)), extra)
            frac = (np.arange(int(extra.sum())) - np.repeat(np.cumsum(extra) - extra, extra) + 1) \
                / np.repeat(extra + 1, extra)
            lab = np.concatenate([lab, lab[rep] + frac * du[rep]])
            rel = np.concatenate([rel, rel[rep] + frac * gap[rep]])
            order = np.argsort(lab, kind="stable")
            lab, rel = lab[order], rel[order]
        span = np.append(rel[1:], per) - np.concatenate([[0.0], rel[:-1]])
        drop = (span < 0.5 * spacing_mm) & (np.arange(len(rel)) % 2 == 1)
        if drop.any() and len(rel) - drop.sum() >= 8:
            lab, rel = lab[~drop], rel[~drop]
    pts, _ = _at_arc(xy, seg, seglen, cum, np.mod(s_seam + rel, per if per > 0 else 1.0))
    return _Step(z=z, c=c, seglen=seglen[0], cum=cum[0], per=per, width=width, cent=cen[0],
                 nloops=nloops, small=small, s_seam=s_seam, lab=lab, rel=rel, pts=pts, moved=moved,
                 reset=reset)


def _steady_seam(contour_at, z0: float, z1: float, seam_dir, *, min_width: float,
                 spring_id: str = "") -> np.ndarray:
    """The start direction, among ``SEAM_CANDIDATES`` turns of ``seam_dir``, whose seam
    moves least on its way up (summed xy steps of the carried seam point, every
    ``SEAM_PROBE_MM``): a seam on a part of the contour that grows out or retracts (an
    arm, a lobe) is dragged along it and every label with it, while one on a steady part
    only moves across. ``seam_dir`` itself is kept unless another moves less than
    ``SEAM_PREFER`` times as much."""
    base = math.atan2(float(seam_dir[1]), float(seam_dir[0]))
    angles = base + np.radians(np.asarray(SEAM_CANDIDATES, dtype=np.float64))
    dirs = np.column_stack([np.cos(angles), np.sin(angles)])
    n = max(1, int(math.ceil((z1 - z0) / SEAM_PROBE_MM)))
    length = np.zeros(len(dirs))
    pts = None
    prev_small, prev_loops = True, None
    for zi in np.linspace(z0, z1, n + 1):
        c, nloops = contour_at(float(zi))
        xy = c[None]
        seg, seglen, per_a, _, area = _shape_stats(xy)
        per = float(per_a[0])
        small = per <= 0 or abs(float(area[0])) / per < min_width
        cum = np.cumsum(seglen, axis=1)
        if pts is None or (small and prev_small) or nloops != prev_loops or per <= 0:
            rays = np.stack([points_at_fraction(xy, np.zeros(1), u)[0][0] for u in dirs])
            pts = rays
        else:
            arc = _Nearest(c, seglen[0], cum[0])(pts)
            new, _ = _at_arc(xy, seg, seglen, cum, np.mod(arc, per))
            length += np.linalg.norm(new - pts, axis=1)
            pts = new
        prev_small, prev_loops = small, nloops
    k = int(np.argmin(length))
    if length[k] < SEAM_PREFER * length[0]:
        log.info("%s: seam started %g° from the start angle (it moves %.0f mm on the surface "
                 "there, %.0f mm at the start angle)", spring_id, SEAM_CANDIDATES[k], length[k],
                 length[0])
        return dirs[k]
    return dirs[0]


def _track_seam(contour_at, z0: float, z1: float, seam_dir, *, knots, step_mm: float,
                spacing_mm: float, min_width: float, relax_mm) -> _Seam:
    """Carry the seam and reference points from z0 up to z1 along the surface.

    The seam starts where the ray from the contour's centroid along ``seam_dir`` leaves it
    (the outermost crossing), at the bottom and again wherever the points are spread anew
    (below); reference points start evenly spaced in arc length from it. Each step moves
    every point to the nearest point of the next contour (a path orthogonal to the
    contours: the steepest ascent on the surface), keeps their order, relaxes them toward
    even spacing by at most one perimeter per ``relax_mm(z)`` of height, and adds points where two drift more than
    ``spacing_mm`` apart (drops some where they crowd). So the seam moves continuously, and
    where the contour changes fast (a near-flat shelf, a lobe that grows out of it) the
    winding's position along it changes gradually instead of sliding back and folding.
    Steps are ``step_mm`` high, halved (down to ``TRACK_MIN_MM``) where the contour moves
    more than ``TRACK_MOVE_MM`` in one. Where the contour is too small to be wound
    (area/perimeter < min_width) or its number of loops changes (the spring is cut there
    anyway), the points are spread evenly in arc length again, from the ray's seam.

    contour_at(z) -> (E, 2) the followed contour at z, in traversal order, and its number
    of loops that count. knots: heights that are tracking heights too (the layers' bounds,
    where the contour's motion changes abruptly), so that between two tracking
    heights the band is as straight as the surface.
    """
    steps = [_advance(None, contour_at, z0, seam_dir, spacing_mm, min_width, relax_mm)]
    knots = np.append(np.unique(np.clip(np.asarray(knots, dtype=np.float64), z0, z1)), z1)
    dz = step_mm
    while steps[-1].z < z1:
        zl = steps[-1].z
        zn = min(zl + dz, float(knots[np.searchsorted(knots, zl, side="right")]))
        nxt = _advance(steps[-1], contour_at, zn, seam_dir, spacing_mm, min_width, relax_mm)
        # the next step from this one's motion (the contour moves about linearly in z):
        # aim at 0.8 × the limit, at most halving or doubling
        aim = 0.8 * TRACK_MOVE_MM / max(nxt.moved, 1e-9) * (zn - zl)
        if nxt.moved > TRACK_MOVE_MM and zn - zl > 2 * TRACK_MIN_MM:
            dz = max(min(aim, 0.5 * (zn - zl)), TRACK_MIN_MM)
            continue
        steps.append(nxt)
        took = zn - zl  # (less than dz where a knot cut the step short)
        dz = min(float(np.clip(aim, max(0.5 * took, TRACK_MIN_MM), max(2 * took, dz))), step_mm)
    labels, rels, xys, pers, stretch, offs = [], [], [], [], [], [0]
    cxys, crels, ckeys, coffs, sharps = [], [], [], [0], []
    for k, st in enumerate(steps):
        per, lab, rel = st.per, st.lab, st.rel
        gap = np.diff(np.append(rel, per))
        du = np.diff(np.append(lab, 1.0))
        stretch.append(float(np.max(gap / np.maximum(du, 1e-12))) / per if per > 0 else 1.0)
        labels.append(lab)
        rels.append(rel)
        xys.append(st.pts)
        pers.append(per)
        offs.append(offs[-1] + len(lab))
        # the contour from the seam round to it again, with each vertex's arc from the seam
        safe = per if per > 0 else 1.0
        vrel = np.mod(st.cum - st.seglen - st.s_seam, safe)
        order = np.argsort(vrel, kind="stable")
        c = st.c
        seg = np.roll(c, -1, axis=0) - c
        seam_pt = _at_arc(c[None], seg[None], st.seglen[None], st.cum[None],
                          np.array([np.mod(st.s_seam, safe)]))[0]
        cc = np.vstack([seam_pt, c[order], seam_pt])
        cxys.append(cc)
        e_in = cc[1:-1] - cc[:-2]
        e_out = cc[2:] - cc[1:-1]
        turn = np.arctan2(e_in[:, 0] * e_out[:, 1] - e_in[:, 1] * e_out[:, 0], (e_in * e_out).sum(axis=1))
        sharps.append(np.concatenate([[False], np.abs(turn) > math.radians(SHARP_DEG), [False]]))
        crel = np.concatenate([[0.0], vrel[order], [per]])
        crels.append(crel)
        ckeys.append(k + crel / safe)
        coffs.append(coffs[-1] + len(crel))
    return _Seam(z=np.array([st.z for st in steps]), off=np.array(offs),
                 label=np.concatenate(labels), rel=np.concatenate(rels), xy=np.vstack(xys),
                 per=np.array(pers), stretch=np.array(stretch),
                 width=np.array([st.width for st in steps]),
                 cent=np.array([st.cent for st in steps]), coff=np.array(coffs),
                 cxy=np.vstack(cxys), crel=np.concatenate(crels), csharp=np.concatenate(sharps),
                 ckey=np.concatenate(ckeys), reset=np.array([st.reset for st in steps]))


# ----------------------------------------------------------------------------- springs


@dataclass(frozen=True)
class _Layer:
    lid: int
    f: int
    z0: float
    z1: float
    a: float  # smallest f·n_z of the layer's faces
    h: float  # local winding spacing
    intervals: tuple[Interval, ...]
    vertices: np.ndarray  # (n, 3) points the intervals' loops index


def _face_fnz(vertices, faces, face_f) -> np.ndarray:
    cross = np.cross(vertices[faces[:, 1]] - vertices[faces[:, 0]], vertices[faces[:, 2]] - vertices[faces[:, 0]])
    norm = np.linalg.norm(cross, axis=1)
    nz = np.where(norm > 0, cross[:, 2] / np.where(norm > 0, norm, 1.0), 0.0)
    return face_f * nz, norm > 0


def _branches(shape: ConeShape) -> list[tuple[int, ...]]:
    branches = [tuple(b) for b in shape.segmentation.branches if len(b)]
    if branches:
        return branches
    layered = shape.layered
    order = np.argsort(layered.layer_slab, kind="stable")
    return [tuple(int(x) for x in order)]


def _neighbours(pairs: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """(n,) bool: layer has a layer below / above it."""
    has_below = np.zeros(n, dtype=bool)
    has_above = np.zeros(n, dtype=bool)
    if len(pairs):
        has_below[pairs[:, 1]] = True
        has_above[pairs[:, 0]] = True
    return has_below, has_above


def make_springs(shape: ConeShape, params, *, clockwise: bool = False, start_angle_deg: float = 0.0,
                 relax: bool = True, chord_mm: float = CHORD_MM, accept=None,
                 contours: dict | None = None) -> SpringSet:
    """One spring per branch of the layer graph, split into sub-springs where f switches.

    shape : the optimised shape (``ConeShape.vertices`` are used, z unchanged)
    params : ``params.SpringParams`` (d, g, h, a_min)
    clockwise : winding direction seen from +z (counter-clockwise by default)
    start_angle_deg : where each spring's seam starts: the ray from the centroid of its
        first contour wide enough to wind (and of the first after a split or merge) along
        this direction (0 = +x); from there the seam follows the surface, orthogonal to
        the contours, and the windings cross it once per turn
    relax : shrink h in layers flatter than a_min to h_l = (d+g)·√(1−a_l²)/a_l
    chord_mm : target chord length of the polylines
    accept : optional test a sub-spring must also pass before a spring's try is kept
        (the pipeline passes CAM's kerf + web test; the proof itself is always run); it may
        run in a forked worker (ACCEPT_BESIDE_POINTS, the next phase laid ahead), so it
        must not count on state kept between its calls
    contours : a dict kept by the caller between calls on the same ``shape`` and params
        (another seam): each layer's contours (``layer_contours``) and each branch's loop
        plans are computed once into it (branch: 5 s of each 13 s try)

    End layers of a branch whose f differs from the next layer's (a flat floor or lid) are
    not wound; caps with the same f are wound until area/perimeter of the contour falls
    below d. At a branch slice the spring stops d/(d+g) turns before the contour splits
    (starts as much after a merge); a split inside a branch starts a new sub-spring there.
    Sub-springs shorter than ``MIN_SUB_TURNS`` are left out. Spring ids are ``S<k>``,
    sub-spring ids ``S<k>.<j>`` bottom to top.
    """
    layered = shape.layered
    vertices = np.asarray(shape.vertices, dtype=np.float64)
    faces = layered.faces
    seg = shape.segmentation
    nl = layered.n_layers
    layer_f = np.asarray(seg.f, dtype=np.int64)
    fnz, valid = _face_fnz(vertices, faces, np.asarray(shape.face_f))
    valid &= np.abs(fnz) < 1.0 - 1e-9  # horizontal faces (flat end caps) span no height
    a_layer = np.full(nl, np.inf)
    np.minimum.at(a_layer, layered.face_layer[valid], fnz[valid])
    has_below, has_above = _neighbours(layered.layer_pairs, nl)
    pitch = params.d + params.g
    seam = math.radians(start_angle_deg)
    seam_dir = np.array([math.cos(seam), math.sin(seam)])
    order = np.argsort(layered.face_layer, kind="stable")
    bounds = np.searchsorted(layered.face_layer[order], np.arange(nl + 1))

    cache: dict[int, _Layer] = {}

    def solve(lid: int):
        # on the layer's own vertices (numbered in the same order: the same loops), so that
        # a forked worker sends back only those
        fl = faces[order[bounds[lid]:bounds[lid + 1]]]
        used, local = np.unique(fl, return_inverse=True)
        return layer_contours(vertices[used], local.reshape(fl.shape))

    # every layer's contours at once, on the machine's cores (they are independent: a
    # third of a projected fandisk's springs stage)
    contours = {} if contours is None else contours
    missing = np.array([lid for lid in range(nl) if lid not in contours], dtype=np.int64)
    sizes = bounds[missing + 1] - bounds[missing]
    if len(missing) > 1 and int(sizes.sum()) >= FORK_FACES:
        solved = forked_map(lambda k: solve(int(missing[k])), len(missing),
                            order=np.argsort(-sizes, kind="stable"))
        contours.update(zip(missing.tolist(), solved, strict=True))

    def layer(lid: int) -> _Layer:
        if lid not in cache:
            fl = faces[order[bounds[lid]:bounds[lid + 1]]]
            zs = vertices[fl, 2]
            a = float(a_layer[lid])
            h = params.h
            if relax and math.isfinite(a) and a > params.a_min:
                h = min(params.h, max(RELAX_MARGIN * params.local_h(a), 1e-3 * params.h))
            if lid not in contours:
                contours[lid] = solve(lid)
            pts, ivs = contours[lid]
            cache[lid] = _Layer(lid, int(layer_f[lid]), float(zs.min()), float(zs.max()), a, h,
                                tuple(ivs), pts)
        return cache[lid]

    jobs = []  # (spring id, its layers, whether it splits below, above)
    for bi, chain in enumerate(_branches(shape)):
        spring_id = f"S{bi + 1}"
        layers = [layer(lid) for lid in chain]
        layers = [ly for ly in layers if ly.intervals and ly.z1 > ly.z0]
        # floors and lids: an end layer facing the other way than its neighbour
        if len(layers) > 1 and not has_below[layers[0].lid] and layers[0].f != layers[1].f:
            log.info("%s: bottom layer %d is a floor (f=%d); not wound", spring_id, layers[0].lid, layers[0].f)
            layers = layers[1:]
        if len(layers) > 1 and not has_above[layers[-1].lid] and layers[-1].f != layers[-2].f:
            log.info("%s: top layer %d is a lid (f=%d); not wound", spring_id, layers[-1].lid, layers[-1].f)
            layers = layers[:-1]
        if not layers:
            continue
        jobs.append((spring_id, layers, bool(has_below[layers[0].lid]),
                     bool(has_above[layers[-1].lid])))

    def wind(k: int):
        """The k-th spring wound, and what it added to ``contours`` (its loop plans: a
        forked worker sends them back for the next seam)."""
        spring_id, layers, below, above = jobs[k]
        before = set(contours)
        wound = _wind(spring_id, layers, params, pitch, seam_dir, clockwise, chord_mm, accept,
                      split_below=below, split_above=above, cache=contours)
        return wound, {key: contours[key] for key in set(contours) - before}

    # the springs are independent: several are wound on the machine's cores at once
    if len(jobs) > 1 and len(faces) >= FORK_FACES:
        work = [sum(len(ly.vertices) for ly in layers) for _, layers, _, _ in jobs]
        results = forked_map(wind, len(jobs), order=np.argsort(work, kind="stable")[::-1])
    else:
        results = [wind(k) for k in range(len(jobs))]
    springs = []
    for wound, added in results:
        contours.update(added)
        if wound is not None:
            springs.append(wound)
    proof = tuple(c for _, checks, _ in springs for c in checks)
    accepted = all(ok for _, _, ok in springs) if accept is not None else None
    return SpringSet(springs=tuple(sp for sp, _, _ in springs), d=params.d, g=params.g, h=params.h,
                     a_min=params.a_min, proof=proof, accepted=accepted)


#: most (sample, contour point) pairs evaluated in one numpy batch
_BATCH = 1_500_000


@dataclass(frozen=True)
class _LayerPlan:
    za: np.ndarray  # (n_int,) interval bottoms
    # (Σ points, 4): the followed loop of every interval, one after the other (interval i
    # in rows start[i]:start[i + 1]); contour point x, y = lin[:, :2] + z·lin[:, 2:]
    # (ragged, not padded to the longest loop: padded, fandisk's plans were 111 MB)
    lin: np.ndarray
    start: np.ndarray  # (n_int + 1,)
    n_big: np.ndarray  # (n_int,) loops at least as long as an end contour
    lmax: float
    exit_centroid: np.ndarray


def _loop_stats(vertices: np.ndarray, loops: list, zs: np.ndarray):
    """(perimeters (k,), area centroids (k, 2)) of the loops (each (E_i, 2) vertex pairs)
    at their heights ``zs`` (k,), all in one pass: ``_shape_stats`` of each ``loop_xy``."""
    counts = np.array([len(lp) for lp in loops], dtype=np.int64)
    pairs = np.concatenate(loops)
    owner = np.repeat(np.arange(len(loops)), counts)
    p, q = vertices[pairs[:, 0]], vertices[pairs[:, 1]]
    t = np.clip((zs[owner] - p[:, 2]) / (q[:, 2] - p[:, 2]), 0.0, 1.0)
    return _ring_stats(p[:, :2] + t[:, None] * (q - p)[:, :2], counts)


def _ring_stats(xy: np.ndarray, counts: np.ndarray):
    """(perimeters (k,), area centroids (k, 2)) of k closed polygons given one after the
    other: ``xy`` (Σ counts, 2), polygon i its next ``counts[i]`` points (as ``_shape_stats``,
    without padding them to one length)."""
    k = len(counts)
    owner = np.repeat(np.arange(k), counts)
    nxt_i = np.arange(1, len(xy) + 1)
    ends = np.cumsum(counts)
    nxt_i[ends - 1] = ends - counts  # each polygon closes on its first point
    nxt = xy[nxt_i]
    seg = nxt - xy
    per = np.bincount(owner, np.sqrt(seg[:, 0] ** 2 + seg[:, 1] ** 2), k)
    cross = xy[:, 0] * nxt[:, 1] - nxt[:, 0] * xy[:, 1]
    area = 0.5 * np.bincount(owner, cross, k)
    mean = np.column_stack([np.bincount(owner, xy[:, 0], k),
                            np.bincount(owner, xy[:, 1], k)]) / counts[:, None]
    return per, _area_centroid(np.bincount(owner, (xy[:, 0] + nxt[:, 0]) * cross, k),
                               np.bincount(owner, (xy[:, 1] + nxt[:, 1]) * cross, k), area,
                               per, mean)


def _layer_plan(ly: _Layer, ref, lmin: float) -> _LayerPlan:
    vertices = ly.vertices
    # every loop of the intervals with several, at its interval's mid-height, at once
    multi = [iv for iv in ly.intervals if len(iv.loops) > 1]
    if multi:
        loops = [lp for iv in multi for lp in iv.loops]
        zm = np.repeat([0.5 * (iv.za + iv.zb) for iv in multi], [len(iv.loops) for iv in multi])
        lens_all, cents_all = _loop_stats(vertices, loops, zm)
    picks, n_big, at = [], [], 0
    for iv in ly.intervals:
        if len(iv.loops) == 1:
            picks.append(iv.loops[0])
            n_big.append(1)
            continue
        lens, cents = lens_all[at:at + len(iv.loops)], cents_all[at:at + len(iv.loops)]
        at += len(iv.loops)
        n_big.append(int(np.count_nonzero(lens >= lmin)))
        if ref is None:
            k = int(np.argmax(lens))
        else:
            k = int(np.argmin(np.sum((cents - ref) ** 2, axis=1)))
        picks.append(iv.loops[k])
        ref = cents[k]
    n_pts = np.array([len(pk) for pk in picks])
    flat = np.concatenate(picks)
    za = np.array([iv.za for iv in ly.intervals])
    zb = np.array([iv.zb for iv in ly.intervals])
    p, q = vertices[flat[:, 0]], vertices[flat[:, 1]]
    slope = (q[:, :2] - p[:, :2]) / (q[:, 2] - p[:, 2])[:, None]
    lin_flat = np.concatenate([p[:, :2] - p[:, 2:3] * slope, slope], axis=-1)
    # the longest contour at the intervals' ends and middles, and where the layer is left
    row = np.repeat(np.arange(len(za)), n_pts)
    per, cen = [], None
    for zq in (za, 0.5 * (za + zb), zb):
        got = _ring_stats(lin_flat[:, :2] + zq[row][:, None] * lin_flat[:, 2:], n_pts)
        per.append(got[0])
        cen = got[1]
    return _LayerPlan(za=za, lin=lin_flat, start=np.concatenate([[0], np.cumsum(n_pts)]),
                      n_big=np.array(n_big), lmax=float(np.concatenate(per).max()),
                      exit_centroid=cen[-1])


def _turns_at(zb: np.ndarray, hs: np.ndarray) -> np.ndarray:
    """φ at the layer bounds ``zb``: each layer winds at its spacing ``hs``."""
    return np.concatenate([[0.0], np.cumsum(np.diff(zb) / hs)])


def _wind(spring_id, layers, params, pitch, seam_dir, clockwise, chord_mm, accept,
          *, split_below, split_above, cache=None) -> tuple[Spring, list, bool] | None:
    """(spring, the proof of its sub-springs, whether each packs and passed ``accept``):
    the first layout that does, else the first one tried (None: nothing to wind)."""
    # φ(z) piecewise linear over the layers' z ranges
    zb = np.array([layers[0].z0] + [ly.z1 for ly in layers])
    zb = np.maximum.accumulate(zb)
    hs = base_hs = np.array([ly.h for ly in layers])  # each layer's winding spacing (widen)
    phib = _turns_at(zb, hs)
    total = float(phib[-1])
    if total <= 0:
        return None
    if total > MAX_TURNS:
        raise GeometryError(
            f"spring {spring_id} would need {total:.0f} turns (> {MAX_TURNS}); the shape is "
            f"nearly flat along the axis; raise h or choose another axis"
        )
    lmin = 2 * math.pi * pitch  # loops shorter than a circle of radius d + g do not count
    # which loop of every interval the spring follows: where a contour splits, the one that
    # leads to the next layer (or continues from the previous one)
    key = ("plans", tuple(ly.lid for ly in layers), lmin)  # the same on another seam
    plans = None if cache is None else cache.get(key)
    if plans is None:
        # each layer's plan aims at the next layer's entry (a layer without one, and the top
        # one, continue from the plan below). In this process: forked workers sent back more
        # than they saved (fandisk: 55 MB of plans for 0.4 s of work)
        targets = [_entry_centroid(layers[li + 1]) for li in range(len(layers) - 1)]
        plans, prev_c = [], None
        for li in range(len(targets)):
            plans.append(_layer_plan(layers[li], targets[li] if targets[li] is not None
                                     else prev_c, lmin))
            prev_c = plans[-1].exit_centroid
        plans.append(_layer_plan(layers[-1], plans[-1].exit_centroid if plans else None, lmin))
        if cache is not None:
            cache[key] = plans

    def contour_at(zq: float):
        li = int(np.clip(np.searchsorted(zb, zq, side="right") - 1, 0, len(layers) - 1))
        plan = plans[li]
        iv = int(np.clip(np.searchsorted(plan.za, zq, side="right") - 1, 0, len(plan.za) - 1))
        lin = plan.lin[plan.start[iv]:plan.start[iv + 1]]
        c = lin[:, :2] + zq * lin[:, 2:]
        return (c[::-1] if clockwise else c), int(plan.n_big[iv])

    knots = zb
    seam_dir = _steady_seam(contour_at, float(zb[0]), float(zb[-1]), seam_dir,
                            min_width=END_WIDTHS * params.d, spring_id=spring_id)
    tracked = {}

    def layout(tau: float):
        """``lay`` on labels carried with relaxation ``tau`` (turns per perimeter; 0: even
        in arc length from the same carried seam, derived from any tracking)."""
        if tau in tracked:
            seam = tracked[tau]
        elif tau == 0 and tracked:
            seam = tracked[tau] = next(iter(tracked.values())).even(TRACER_MM)
        else:
            seam = _track_seam(contour_at, float(zb[0]), float(zb[-1]), seam_dir, knots=knots,
                               step_mm=TRACK_MM, spacing_mm=TRACER_MM, min_width=END_WIDTHS * params.d,
                               relax_mm=lambda zq: tau * hs[int(np.clip(
                                   np.searchsorted(zb, zq, side="right") - 1, 0, len(layers) - 1))])
            tracked[tau] = seam
        # samples per turn from each layer's longest contour (chords of about chord_mm, also
        # where the reference points have spread apart)
        grids = [phib]
        for li, plan in enumerate(plans):
            in_layer = (seam.z >= zb[li]) & (seam.z <= zb[li + 1])
            stretch = float(seam.stretch[in_layer].max()) if in_layer.any() else 1.0
            n_turn = int(np.clip(math.ceil(plan.lmax * min(max(stretch, 1.0), MAX_STRETCH) / chord_mm),
                                 MIN_SAMPLES_PER_TURN, MAX_SAMPLES_PER_TURN))
            grids.append(np.arange(math.ceil(phib[li] * n_turn), phib[li + 1] * n_turn) / n_turn)
        grid = np.unique(np.concatenate(grids))
        phi_z = np.interp(seam.z, zb, phib)

        def lay(psi: float) -> Spring | None:
            """The spring whose windings cross the seam at φ + psi ∈ ℤ."""
            phi = np.unique(np.concatenate([grid, seam.breakpoints(phi_z + psi) - psi]))
            z = np.interp(phi, phib, zb)
            which = np.clip(np.searchsorted(zb, z, side="right") - 1, 0, len(layers) - 1)
            pts = np.column_stack([seam.place(z, np.mod(phi + psi, 1.0)), z])
            width = seam.between(seam.width, z)  # area/perimeter: ≤ the inradius of a convex contour
            cent = np.column_stack([seam.between(seam.cent[:, 0], z), seam.between(seam.cent[:, 1], z)])
            nloops = np.zeros(len(z), dtype=np.int64)
            for li, plan in enumerate(plans):
                sel = np.flatnonzero(which == li)
                iv_of = np.clip(np.searchsorted(plan.za, z[sel], side="right") - 1, 0, len(plan.za) - 1)
                nloops[sel] = plan.n_big[iv_of]
            # drop points that coincide with their predecessor (GEOS dislikes them)
            step_len = np.linalg.norm(np.diff(pts, axis=0), axis=1)
            keep_pt = np.concatenate([[True], step_len > 1e-6])
            pts, phi, z = pts[keep_pt], phi[keep_pt], z[keep_pt]
            which, width, cent, nloops = which[keep_pt], width[keep_pt], cent[keep_pt], nloops[keep_pt]
            n = len(z)
            keep = np.isfinite(pts[:, 0])
            # clean ends: wind into caps until the contour is too small
            good = keep & (width >= END_WIDTHS * params.d)
            # where the contour splits or merges, the loop has a neck narrower than the strip just
            # before the split (after a merge): leave ``neck`` turns out and start a new
            # sub-spring; at a branch slice the spring ends there
            cut = np.zeros(n, dtype=bool)
            neck = NECK_FACTOR * params.d / pitch
            multi = nloops > 1
            top_multi = multi & (which == len(layers) - 1)
            if split_above and top_multi.any():
                good &= phi < phi[np.flatnonzero(top_multi)[0]] - neck
            bottom_multi = multi & (which == 0)
            if split_below and bottom_multi.any():
                good &= phi > phi[np.flatnonzero(bottom_multi)[-1]] + neck
            for i in np.flatnonzero(np.diff(nloops) != 0) + 1:
                if not (good[i - 1] or good[i]):
                    continue
                if nloops[i] > nloops[i - 1]:  # split going up
                    good &= ~((phi > phi[i] - neck) & (phi < phi[i]))
                else:  # merge going up
                    good &= ~((phi >= phi[i - 1]) & (phi < phi[i - 1] + neck))
                cut[i] = True
            if not good.any():
                return None
            idx = np.flatnonzero(good)
            axis_xy = np.nanmean(cent[idx], axis=0)

            # sub-springs: runs of consecutive kept samples with one f, also cut at the splits
            fs = np.array([ly.f for ly in layers])
            run_of_layer = np.concatenate([[0], np.cumsum(fs[1:] != fs[:-1])])
            runs = run_of_layer[which]
            start = np.zeros(n, dtype=bool)
            start[idx[0]] = True
            start[1:] |= good[1:] & (~good[:-1] | (runs[1:] != runs[:-1]) | cut[1:])
            piece = np.cumsum(start)
            subs = []
            for k in np.unique(piece[idx]):
                rows = idx[piece[idx] == k]
                a, b = int(rows[0]), int(rows[-1])
                # the sample at an f switch ends the lower piece and starts the upper one (it lies
                # on the shared slice)
                lids = tuple(dict.fromkeys(int(layers[w].lid) for w in which[a:b + 1]))
                if b + 1 < n and good[b + 1] and runs[b + 1] != runs[b] and not cut[b + 1]:
                    b += 1
                p = pts[a:b + 1]
                if len(p) < 2 or phi[b] - phi[a] < MIN_SUB_TURNS:
                    if len(p) >= 2:
                        log.info("%s: dropped a %.2f-turn piece at z = %.1f mm (too short to be a part)",
                                 spring_id, phi[b] - phi[a], z[a])
                    continue
                ph = phi[a:b + 1]
                p, ph, cuts = cut_excursions(p, ph, params.d, longest=EXCURSION_WIDTHS * params.d)
                if cuts:
                    log.info("%s: %d stretch(es) narrower than the strip cut across at "
                             "z = %.1f-%.1f mm", spring_id, cuts, p[0, 2], p[-1, 2])
                p, ph = trim_crowded_ends(p, ph, params.d, params.g - GAP_TOL_MM, clockwise)
                if len(p) < 2 or ph[-1] - ph[0] < MIN_SUB_TURNS:
                    continue
                subs.append(SubSpring(
                    id=f"{spring_id}.{len(subs) + 1}", spring_id=spring_id, points=p, flat=p[:, :2],
                    f=int(fs[which[a]]), turns=float(ph[-1] - ph[0]),
                    length_mm=float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum()),
                    z_range=(float(p[0, 2]), float(p[-1, 2])), layers=lids, min_gap_mm=math.nan, phi=ph,
                ))
            if not subs:
                return None
            return Spring(id=spring_id, sub_springs=tuple(subs), axis_xy=axis_xy, clockwise=clockwise)
        return lay

    def widen(check) -> bool:
        """Relax less where neighbouring windings came closer than g: the layers around
        the gap get the spacing that gap asks for (at most MAX_WIDEN·h). Relaxation only adds turns
        for the shape's sake; where the labels drift along a contour that loses a lobe (a
        lying cylinder's top), the next winding passes a place less than a turn later."""
        nonlocal phib, hs
        if not check.simple or not math.isfinite(check.min_gap_mm) or check.ok:
            return False
        grow = WIDEN_MARGIN * pitch / max(params.d + check.min_gap_mm, 0.1 * pitch)
        li = int(np.clip(np.searchsorted(zb, check.at_z, side="right") - 1, 0, len(layers) - 1))
        near = (zb[1:] >= check.at_z - 2 * hs[li]) & (zb[:-1] <= check.at_z + 2 * hs[li])
        cap = MAX_WIDEN * params.h
        near &= hs < cap
        if not near.any():
            return False
        hs = np.where(near, np.minimum(hs * grow, cap), hs)
        phib = _turns_at(zb, hs)
        log.info("%s: windings %.3f mm apart at z = %.1f mm; relaxed less there (spacing ×%.2f)",
                 spring_id, check.min_gap_mm, check.at_z, grow)
        return True

    # the winding's phase: where its windings cross the seam. A narrow finger of a contour
    # (narrower than the strip is wide on both sides) that is wound where it is born folds
    # the strip; one quarter turn later it has grown wide enough, or the windings pass it
    # before it exists: the first phase whose every sub-spring packs (same proof as
    # verify_springs) is kept
    # the relaxation: slow first (labels stay with their places), then none (labels evenly
    # spaced in arc length from the seam at every height: where a large part of the contour
    # retracts, carried labels crowd at its base and the windings dwell there)
    def attempt(lay, psi):
        """(the spring laid at phase psi, the proof of its sub-springs up to the first that
        fails, whether all pass), or None (nothing to wind)."""
        spring = lay(psi)
        if spring is None:
            return None
        checks = []
        for sub in spring.sub_springs:
            side = None  # CAM's test of a long strip, beside its proof (both must pass)
            if accept is not None and len(sub.points) >= ACCEPT_BESIDE_POINTS:
                side = Beside(functools.partial(accept, sub))
            try:
                checks.append(check_sub_spring(sub, params.d, params.g, clockwise))
                if not checks[-1].ok:
                    return spring, checks, False
                if accept is not None and not (side.result() if side is not None else accept(sub)):
                    return spring, checks, False
            finally:
                if side is not None:
                    side.cancel()
        return spring, checks, True

    # once a layout has failed, the next phase is laid and proven by a forked worker while
    # this process tries the current one: the tries, and what is kept, stay those of trying
    # them in turn (the worker's layout is dropped when a gap relaxes φ(z) in between)
    first, tries, ahead = None, 0, None
    try:
        for tau in RELAX_TRIES:
            lay = layout(tau)
            k = 0
            widened = 0
            while k < len(PHASES):
                psi = PHASES[k]
                if ahead is not None:  # this phase, laid beside the one before
                    got, ahead = ahead.result(), None
                else:
                    if first is not None and k + 1 < len(PHASES):
                        ahead = Beside(functools.partial(attempt, lay, PHASES[k + 1]))
                    got = attempt(lay, psi)
                if got is None:
                    return None
                spring, checks, ok = got
                tries += 1
                spring = dataclasses.replace(spring, phase_turns=float(psi),
                                             relax_turns=float(tau), tries=tries)
                if ok:
                    less = int(np.count_nonzero(hs > base_hs))
                    if tries > 1:
                        log.info("%s: layout %d packs: windings cross the seam %g turn later, "
                                 "labels relaxed over %g turns, %d layer(s) relaxed less",
                                 spring_id, tries, psi, tau, less)
                    widest = float(hs[hs > base_hs].max()) if less else 0.0
                    return _proven(dataclasses.replace(spring, widened=less, widest_mm=widest),
                                   checks), checks, True
                if first is None:
                    first = (spring, checks)
                # a gap short of g: first relax less around it (same phase), then the next phase
                if widened < WIDEN_TRIES and widen(checks[-1]):
                    widened += 1
                    if ahead is not None:  # laid on the φ(z) before
                        ahead.cancel()
                        ahead = None
                    lay = layout(tau)  # the same tracked seam, the new φ(z)
                    continue
                k += 1
    finally:
        if ahead is not None:
            ahead.cancel()
    spring, checks = first  # none packs: the first layout, with its whole (failing) proof
    checks = checks + [check_sub_spring(sub, params.d, params.g, clockwise)
                       for sub in spring.sub_springs[len(checks):]]
    return _proven(dataclasses.replace(spring, tries=tries), checks), checks, False


def _proven(spring: Spring, checks) -> Spring:
    """``spring`` whose sub-springs carry the gaps their proof measured."""
    subs = tuple(dataclasses.replace(sub, min_gap_mm=float(c.min_gap_mm))
                 for sub, c in zip(spring.sub_springs, checks, strict=True))
    return dataclasses.replace(spring, sub_springs=subs)


def cut_excursions(points: np.ndarray, phi: np.ndarray, reach: float, *,
                   longest: float) -> tuple[np.ndarray, np.ndarray, int]:
    """(points, phi, how many stretches were cut): every stretch of the polyline that leaves
    and comes back within ``reach`` of where it left (a contour's finger narrower than the
    strip, a zigzag where the winding turned back) replaced by the short chord across it.
    The strip, buffered by d to one side, would fold over itself there: a web a few hundredths
    of a millimetre wide that CAM must refuse (branch's top: fingers 10 mm long, 2 mm wide).
    Only stretches shorter than ``longest`` and than half a turn are local enough to be one
    (two windings closer than d are the proof's to report, not a finger)."""
    from scipy.spatial import cKDTree

    flat = points[:, :2]
    if len(flat) < 4 or reach <= 0:
        return points, phi, 0
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(flat, axis=0), axis=1))])
    pairs = cKDTree(flat).query_pairs(reach, output_type="ndarray")
    if not len(pairs):
        return points, phi, 0
    i, j = pairs.min(axis=1), pairs.max(axis=1)
    chord = np.linalg.norm(flat[j] - flat[i], axis=1)
    path = arc[j] - arc[i]
    out = (path > 2.0 * reach + 2.0 * chord) & (path < longest) & (phi[j] - phi[i] < 0.5)
    if not out.any():
        return points, phi, 0
    i, j = i[out], j[out]
    # the union of the stretches: a point strictly inside one goes
    order = np.argsort(i, kind="stable")
    i, j = i[order], np.maximum.accumulate(j[order])
    start = np.concatenate([[True], i[1:] >= j[:-1]])
    lo, hi = i[start], np.maximum.reduceat(j, np.flatnonzero(start))
    drop = np.zeros(len(flat), dtype=np.int64)
    np.add.at(drop, lo + 1, 1)
    np.add.at(drop, hi, -1)
    keep = np.cumsum(drop) == 0
    return points[keep], phi[keep], int(len(lo))


def trim_crowded_ends(points: np.ndarray, phi: np.ndarray, d: float, need: float,
                      clockwise: bool, *, step_mm: float = TRIM_STEP_MM,
                      max_turns: float = TRIM_MAX_TURNS) -> tuple[np.ndarray, np.ndarray]:
    """Shorten a sub-spring whose end runs closer than ``need`` to its neighbouring winding.

    Where a spring ends (at a cap, or where f switches) its last stretch can curl in beside
    the winding before it, closer than the cut needs (kerf + web) although every winding
    pair is far enough apart. Such an end is shortened in ``step_mm`` steps, by at most
    ``max_turns``, first at the end, then at the start, until the end's last ``max_turns``
    + ``TRIM_WINDOW_TURNS`` (cut into the same half-turn pieces as the whole curve) are
    clear; if that does not clear them the end is kept as it was (the proof then reports
    it). Only the ends are looked at: a gap elsewhere is not one trimming can clear (on a
    13 m strip an end's window costs 1/6 of the whole).
    """
    flat = points[:, :2]
    n = len(flat)
    if need <= 0 or n < 2:
        return points, phi
    apart = apart_along(flat, phi, d)

    def crowded(lo: int, hi: int, origin: float):
        return min_gap(_strip(flat[lo:hi], phi[lo:hi], d, clockwise, origin), limit=need,
                       keep=apart)

    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(flat, axis=0), axis=1))])
    span = max_turns + TRIM_WINDOW_TURNS
    lo, hi = 0, n
    for from_end in (True, False):
        if from_end:  # rows [lo, stop) kept; the window starts span turns before the end
            window = int(np.searchsorted(phi, phi[hi - 1] - span, side="left"))
            window = max(window, lo)
            found = crowded(window, hi, phi[lo])
            loose = (phi >= phi[hi - 1] - max_turns) & (np.arange(n) < hi)
        else:  # rows [start, hi) kept; the window ends span turns after the start
            window = int(np.searchsorted(phi, phi[lo] + span, side="right"))
            window = min(window, hi)
            found = crowded(lo, window, phi[lo])
            loose = (phi <= phi[lo] + max_turns) & (np.arange(n) >= lo)
        if found is None:
            continue
        # the narrowest gap lies between two strip edges (each within d of its curve) less
        # than need apart: shortening cannot clear it farther than d + need from this end
        if np.min(np.linalg.norm(flat[loose] - np.asarray(found[1]), axis=1)) > d + need:
            continue
        k = 1
        while True:
            if from_end:
                a_, b_ = lo, int(np.searchsorted(arc, arc[hi - 1] - k * step_mm, side="right"))
                lost = phi[hi - 1] - phi[b_ - 1] if b_ - a_ >= 2 else math.inf
            else:
                a_, b_ = int(np.searchsorted(arc, arc[lo] + k * step_mm, side="left")), hi
                lost = phi[a_] - phi[lo] if b_ - a_ >= 2 else math.inf
            if lost > max_turns:
                break
            w_lo, w_hi = (max(a_, window), b_) if from_end else (a_, min(b_, window))
            if w_hi - w_lo >= 2 and crowded(w_lo, w_hi, phi[a_]) is None:
                lo, hi = a_, b_
                break
            k += 1
    if lo == 0 and hi == n:
        return points, phi
    return points[lo:hi], phi[lo:hi]


def _entry_centroid(ly: _Layer) -> np.ndarray:
    """Centroid of a layer's largest contour loop at its bottom."""
    iv = ly.intervals[0]
    per, cen = _loop_stats(ly.vertices, list(iv.loops), np.full(len(iv.loops), iv.za))
    return cen[int(np.argmax(per))]


# ----------------------------------------------------------------------------- packability


def _strip_side(clockwise: bool) -> float:
    """Sign for shapely's single-sided buffer: the material lies left of a CCW spring."""
    return -1.0 if clockwise else 1.0


def _pieces(flat: np.ndarray, phi: np.ndarray, origin: float | None = None) -> list[np.ndarray]:
    """Half-turn pieces of a flat curve (index arrays), φ relative to ``origin`` (default:
    the start; a stretch of a longer curve is cut as that curve is).

    Consecutive pieces share two segments, so that their strips overlap (not just touch
    at a point) and their union is the strip of the whole curve.
    """
    rel = phi - (phi[0] if origin is None else origin)
    half = np.floor(rel * 2.0 + 1e-9).astype(np.int64)
    half[-1] = half[-2] if len(half) > 1 else half[-1]
    out = []
    for j in range(int(half.min()), int(half.max()) + 1):
        rows = np.flatnonzero(half == j)
        if len(rows) == 0:
            continue
        lo, hi = max(rows[0] - 1, 0), min(rows[-1] + 2, len(flat) - 1)
        if hi > lo:
            out.append(np.arange(lo, hi + 1))
    return out


def strip_polygon(flat: np.ndarray, phi: np.ndarray, d: float, *, clockwise: bool = False):
    """The flat strip: the curve (n, 2) offset toward the material by d, as one geometry.

    Built as the union of half-turn pieces buffered single-sided (one buffer of a long
    spiral is fragile in GEOS); a packable strip is one Polygon without holes.
    """
    return _strip(flat, phi, d, clockwise)


def _strip(flat, phi, d, clockwise, origin=None):
    import shapely

    _, strips, _ = _piece_strips(flat, phi, d, clockwise, origin)
    return shapely.union_all(strips)


def _piece_strips(flat, phi, d, clockwise, origin=None):
    import shapely

    pieces = _pieces(flat, phi, origin)
    if not pieces:
        pieces = [np.arange(len(flat))]
    lines = np.array([shapely.LineString(flat[p]) for p in pieces], dtype=object)
    strips = shapely.buffer(lines, _strip_side(clockwise) * d, single_sided=True, cap_style="flat",
                            join_style="mitre", mitre_limit=4.0)
    return lines, strips, pieces


def _min_gap(flat, phi, z, d, clockwise, *, full: bool = False):
    """(smallest gap between neighbouring windings' strips, height where it is, simple).

    Strips are the half-turn pieces of the curve buffered single-sided by d toward the
    material; a piece's winding neighbour is the piece one turn later (two pieces on).
    ``simple`` (only computed when ``full``): the curve does not cross itself and the union
    of the strips is one polygon without holes; with ``full`` that union (the strip polygon)
    is returned fourth.
    """
    import shapely

    lines, strips, pieces = _piece_strips(flat, phi, d, clockwise)
    simple = True
    union = None
    if full:
        union = shapely.union_all(strips)
        # slivers where two consecutive pieces' strips join are not holes: a real one (two
        # windings touching) encloses a stretch of the gap channel, far more than d²/100
        holes = [] if union.geom_type != "Polygon" else [
            r for r in union.interiors if shapely.Polygon(r).area > 0.01 * d * d]
        simple = (bool(shapely.is_simple(shapely.linestrings(flat)))
                  and union.geom_type == "Polygon" and bool(union.is_valid) and not holes)
    if len(pieces) < 3:
        return (math.inf, float(z[0]), simple) + ((union,) if full else ())
    # the winding neighbour (one turn on) of every piece, and the pieces half a turn before
    # and after it (arc-length windings on changing contours need not line up); overlaps
    # farther away also break the union checked by ``full``
    ia = np.concatenate([np.arange(len(pieces) - k) for k in (2, 3, 4)])
    ib = np.concatenate([np.arange(k, len(pieces)) for k in (2, 3, 4)])
    # only the closest pair counts: the others are bounded, not measured
    rows, dist = closest_pairs(strips[ia], strips[ib])
    if (dist <= 0).any():  # strips overlap (a failing try): the overlaps are compared by depth
        rows, dist = np.arange(len(ia)), shapely.distance(strips[ia], strips[ib])
    # overlapping strips are 0 apart; say by how much they overlap (curve distance − d < 0)
    over = dist <= 0
    if over.any():
        dist[over] = shapely.distance(lines[ia[over]], lines[ib[over]]) - d
    k = int(np.argmin(dist))
    out = float(dist[k]), float(np.median(z[pieces[ia[rows[k]]]])), simple
    return out + ((union,) if full else ())


@dataclass(frozen=True)
class SubSpringCheck:
    id: str
    simple: bool  # flat curve does not cross itself and its strip is one simple polygon
    min_gap_mm: float  # smallest distance between neighbouring windings' strips
    at_z: float  # height of that gap
    ok: bool


@dataclass(frozen=True)
class SpringReport:
    """Packability proof: one check per sub-spring."""

    checks: tuple[SubSpringCheck, ...]
    g: float

    @property
    def ok(self) -> bool:
        return all(c.ok for c in self.checks)

    @property
    def min_gap_mm(self) -> float:
        return min((c.min_gap_mm for c in self.checks), default=math.inf)


def check_sub_spring(sub: SubSpring, d: float, g: float, clockwise: bool) -> SubSpringCheck:
    """One sub-spring's packability: its flat strip is one simple polygon and no two parts
    of it are closer than g (less ``GAP_TOL_MM``)."""
    flat = np.asarray(sub.flat)
    z = np.asarray(sub.points)[:, 2]
    phi = np.asarray(sub.phi) if sub.phi is not None else _phi_of(sub)
    gap, at_z, simple, strip = _min_gap(flat, phi, z, d, clockwise, full=True)
    if simple:
        # any two parts of the strip closer than g (not only neighbouring windings: a
        # strip's end beside the next turn too), measured as CAM measures parts
        found = min_gap(strip, limit=g - GAP_TOL_MM, keep=apart_along(flat, phi, d))
        if found is not None and found[0] < gap:
            gap = found[0]
            at_z = float(z[int(np.argmin(np.linalg.norm(flat - found[1], axis=1)))])
    return SubSpringCheck(sub.id, simple, gap, at_z, simple and gap >= g - GAP_TOL_MM)


def verify_springs(springs: SpringSet, *, raise_on_failure: bool = True) -> SpringReport:
    """Check every sub-spring's flat strip: a simple polygon, no two parts of it < g apart.

    Raises ``GeometryError`` naming the first failing sub-spring, the height and the
    shortfall (unless ``raise_on_failure`` is false: then the report says what failed).
    """
    proof = springs.proof if springs.proof is not None and \
        len(springs.proof) == len(springs.sub_springs) else None  # computed while winding
    checks = []
    for spring in springs.springs:
        for sub in spring.sub_springs:
            check = proof[len(checks)] if proof is not None else \
                check_sub_spring(sub, springs.d, springs.g, spring.clockwise)
            checks.append(check)
            gap, at_z, ok = check.min_gap_mm, check.at_z, check.ok
            gap_ok = gap >= springs.g - GAP_TOL_MM
            if not ok and raise_on_failure:
                if gap_ok:
                    raise GeometryError(
                        f"sub-spring {sub.id} is not packable: its flat strip crosses itself near "
                        f"z = {at_z:.1f} mm; raise h or a_min, or optimise the shape with more cones"
                    )
                raise GeometryError(
                    f"sub-spring {sub.id} is not packable: windings {gap:.3f} mm apart at "
                    f"z = {at_z:.1f} mm, {springs.g - gap:.3f} mm short of the gap g = {springs.g:g} mm; "
                    "raise h (or a_min) or the shape's slope bound"
                )
    return SpringReport(checks=tuple(checks), g=springs.g)


def _phi_of(sub: SubSpring) -> np.ndarray:
    """Winding parameter along a sub-spring, recovered from its turns and angular progress.

    The sub-spring stores points, not φ; unwrapped angle about the curve's mean point
    measures turns well for windings around an axis.
    """
    flat = np.asarray(sub.flat)
    c = flat.mean(axis=0)
    ang = np.unwrap(np.arctan2(flat[:, 1] - c[1], flat[:, 0] - c[0]))
    ang = np.abs(ang - ang[0]) / (2 * np.pi)
    return np.maximum.accumulate(ang)


# ----------------------------------------------------------------------------- helpers


def as_cone_shape(layered, *, status: str = "as-is") -> ConeShape:
    """A layered mesh that is already a stack of cones, taken as it is (no optimisation).

    f of a layer = sign of its area-weighted normal z; the branches are the layer graph's
    maximal chains. For tests, benchmarks and examples of the spring stage on analytic
    shapes (``shapes.layered_revolution``).
    """
    from springcam.geometry.model import Segmentation
    from springcam.geometry.segmentation import branches

    lf = np.where(layered.layer_normal_z() >= 0, 1, -1).astype(np.int64)
    face_f = lf[layered.face_layer]
    fnz, valid = _face_fnz(layered.vertices, layered.faces, face_f)
    pairs = layered.layer_pairs
    switches = int(np.count_nonzero(lf[pairs[:, 0]] != lf[pairs[:, 1]])) if len(pairs) else 0
    br = branches(layered.n_layers, pairs)
    seg = Segmentation(f=lf, cones=switches + 1, mismatch=float("nan"), switches=switches,
                       branches=br, parts_lower_bound=sum(1 + int(np.count_nonzero(np.diff(lf[list(b)]))) for b in br))
    return ConeShape(
        layered=layered, segmentation=seg, vertices=layered.vertices, face_f=face_f,
        a_min=0.0, min_fnz=float(fnz[valid].min()) if valid.any() else float("nan"),
        displacement=np.zeros(len(layered.vertices)), max_deviation_mm=0.0,
        mean_deviation_mm=0.0, iterations=0, solver_status=status,
    )
