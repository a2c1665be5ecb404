"""Layered remesh (paper 4.1): a mesh whose vertices sit on evenly spaced horizontal planes.

``layer_mesh`` turns a closed, outward, single-body mesh in the spring frame into a
``LayeredMesh``: every face lies in one slab between two consecutive planes (or in a cap
below the first / above the last one), every vertex lies exactly on a plane or strictly
between two, and no edge crosses a plane. The route (paper: adaptive remeshing [DVBB13]
with the slice polygons as constraints):

1. *resolution*: a target edge length ``e`` from the surface area and the face budget,
   never above ``2·Δz`` (a triangle spanning one slab of a vertical wall then keeps angles
   ≥ 45°); a curvature-adaptive sizing field (chord error ≤ TOLERANCE·H, Dunyach et al.
   2013) shortens it where the surface bends, and ``e`` is raised again until the expected
   face count meets the budget. Much finer inputs are decimated first (quadric error,
   fast-simplification); coarse ones (long skinny CAD triangles) are remeshed once before
   slicing. Sharp creases (dihedral > FEATURE_ANGLE) and tips are features that stay;
2. *conditioning*: vertices closer than ``1e-6·Δz`` to a plane are pushed off it, tiny caps
   and dimples (surface poking less than ``0.1·min(e, Δz)`` through a plane) are pushed back,
   and crease / tip vertices are moved a little off nearby planes, so that no plane cuts a
   sliver loop or a sliver band;
3. *slicing*: every face is split exactly along every plane (``slice_mesh``), which makes the
   plane sections into closed loops of mesh edges (``vertex_plane`` marks their vertices);
4. *constrained remeshing* (``_Remesher``, vectorised numpy): split long / collapse short
   edges, flip towards the max-min angle, tangential smoothing with projection onto the
   input. Loop and crease edges are never flipped, loop vertices only slide along their
   plane section (z stays exact), crease vertices along their crease, free vertices never
   leave their slab, and no operation creates a horizontal chord or a face flat on a plane;
5. *labelling and checks* (``label_layers``, ``check_layered``): slabs, layers (connected
   faces of one slab), slices (ordered loops), layer pairs; every invariant is verified and
   a ``GeometryError`` raised if one fails (also if a triangle ends up below 1°).

Plane heights: ``z_k = z_min + (k + ½)·H/L`` for ``k = 0 … L-1`` (``H`` = height of the
input): evenly spaced, strictly inside, and the two caps are half a layer high.
"""

from __future__ import annotations

import logging
import math
import warnings
from dataclasses import dataclass

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from springcam.errors import GeometryError
from springcam.geometry.model import LayeredMesh, Slice

log = logging.getLogger(__name__)

#: largest edge length allowed, in layer heights (see module doc), on a vertical wall: a
#: face sloped by s = sin(angle from horizontal) may be 1/s times longer (it rises as
#: much), up to FLAT_STRETCH times, when the face budget asks for it
EDGE_PER_LAYER = 2.0
#: how much longer than EDGE_PER_LAYER layer heights an edge of a flat part may grow (an
#: object flat along its axis, a terrain slab analysed 40 mm high, has its caps made of
#: triangles this much longer: 71k faces on a 10k budget before, layered in 14 s a time)
FLAT_STRETCH = 8.0
#: split above, collapse below these fractions of the target edge length (Botsch-Kobbelt)
SPLIT_FRACTION = 4.0 / 3.0
COLLAPSE_FRACTION = 4.0 / 5.0
#: quality floor that collapses must not go below (unless the region was already worse)
COLLAPSE_MIN_ANGLE = math.radians(20.0)
#: a flip may not move the surface by more than this fraction of the target edge length
FLIP_DEVIATION = 0.08
#: dihedral angle (degrees) above which an edge is a crease to keep, and the distance
#: (fraction of the local target) within which a free vertex may snap onto a slice loop
FEATURE_ANGLE = 60.0
SNAP_FRACTION = 0.2
#: inputs with more than DECIMATE_ABOVE × the expected faces are first decimated to DECIMATE_TO ×
DECIMATE_ABOVE = 2.0
DECIMATE_TO = 1.0
#: approximation tolerance of the adaptive sizing, as a fraction of the height
TOLERANCE = 0.003
#: vertices whose angle defect exceeds this (radians) are sharp tips, kept in place
CORNER_DEFECT = 1.0
#: a round of collapses or flips that changes fewer than this share of the faces is the last
MIN_BATCH = 0.002
#: a triangle with a smaller angle (radians) has no trustworthy normal; one below POOR is
#: bad already and a collapse may change it freely (it is what clean-up collapses remove)
SLIVER = math.radians(1.0)
POOR = math.radians(3.0)
#: edges shorter than this fraction of the target are collapsed whatever the quality around
CLEANUP_FRACTION = 0.1
#: ... and may lower no triangle's smallest angle below this
CLEANUP_MIN_ANGLE = math.radians(10.0)
#: a remeshed surface has about this many times the faces of ideal equilateral triangles
FACE_EXCESS = 1.15
#: an input is coarse when faces with an edge over twice the target cover this share of it
COARSE_SHARE = 0.1
#: remeshing rounds on a coarse input before it is sliced, splitting edges above this fraction
PRE_ITERATIONS = 2
PRE_SPLIT_FRACTION = 1.8
#: final clean-up rounds while some triangle has an angle below POLISH_ANGLE_DEG
POLISH_ROUNDS = 4
POLISH_ANGLE_DEG = 3.0
#: every triangle of the result must have its smallest angle at least this (degrees)
MIN_ANGLE_DEG = 1.0
#: and this share of triangles should have a smallest angle ≥ 15° (a warning, not an error)
GOOD_SHARE = 0.95


# ----------------------------------------------------------------------------- small utilities


def _gpytoolbox():
    """``import gpytoolbox`` without the DeprecationWarning its import chain emits."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        import gpytoolbox
    return gpytoolbox


def slice_heights(z_min: float, z_max: float, slices: int) -> np.ndarray:
    """(L,) plane heights ``z_min + (k + ½)·H/L``: evenly spaced, strictly inside (z_min, z_max)."""
    if slices < 1:
        raise GeometryError(f"expected at least 1 slice plane, got {slices}")
    height = float(z_max - z_min)
    return z_min + (np.arange(slices) + 0.5) * height / slices


def target_edge_length(area: float, face_budget: int, layer_height: float) -> float:
    """Edge length giving ≈ ``face_budget`` equilateral faces on ``area``, ≤ 2 layer heights."""
    if face_budget < 20:
        raise GeometryError(f"expected a face budget of at least 20, got {face_budget}")
    e_budget = math.sqrt(FACE_EXCESS * 4.0 * area / (math.sqrt(3.0) * face_budget))
    return min(e_budget, EDGE_PER_LAYER * layer_height)


def triangle_min_angles(vertices, faces) -> np.ndarray:
    """(m,) smallest interior angle of every triangle, in degrees (0 for degenerate ones)."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    return np.degrees(_min_angles(v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]))


def _min_angles(a, b, c) -> np.ndarray:
    """(m,) smallest angle (radians) of triangles given by corner arrays (m, 3)."""
    u, v, w = b - c, c - a, a - b
    la2 = np.einsum("ij,ij->i", u, u)
    lb2 = np.einsum("ij,ij->i", v, v)
    lc2 = np.einsum("ij,ij->i", w, w)
    cr = np.cross(w, v)
    area2 = np.sqrt(np.einsum("ij,ij->i", cr, cr))
    # the smallest angle is opposite the shortest side: sin = 2A / (product of the other two)
    shortest2 = np.minimum(np.minimum(la2, lb2), lc2)
    prod = la2 * lb2 * lc2
    with np.errstate(invalid="ignore", divide="ignore"):
        s = area2 / np.sqrt(prod / shortest2)
    return np.where(prod > 0, np.arcsin(np.clip(np.nan_to_num(s), 0.0, 1.0)), 0.0)


def hausdorff(
    a_vertices, a_faces, b_vertices, b_faces, *, samples: int = 20_000, seed: int = 0
) -> float:
    """Two-sided Hausdorff distance between two triangle meshes (approximate from below).

    Measured at the vertices of each mesh plus ``samples`` area-uniform random surface points
    of each, with exact closest points on the other mesh (libigl AABB via gpytoolbox).
    """
    squared_distance = _gpytoolbox().squared_distance

    def one_side(v, f, ov, of):
        pts = np.vstack([v, _sample_surface(v, f, samples, seed)])
        d2, _, _ = squared_distance(pts, ov, F=of.astype(np.int32), use_cpp=True)
        return float(np.sqrt(np.max(d2)))

    av = np.asarray(a_vertices, dtype=np.float64)
    af = np.asarray(a_faces, dtype=np.int64)
    bv = np.asarray(b_vertices, dtype=np.float64)
    bf = np.asarray(b_faces, dtype=np.int64)
    return max(one_side(av, af, bv, bf), one_side(bv, bf, av, af))


def _sample_surface(v, f, count, seed) -> np.ndarray:
    rng = np.random.default_rng(seed)
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    area = np.linalg.norm(np.cross(b - a, c - a), axis=1)
    if count <= 0 or area.sum() <= 0:
        return np.zeros((0, 3))
    pick = rng.choice(len(f), size=count, p=area / area.sum())
    r1, r2 = rng.random(count), rng.random(count)
    flip = r1 + r2 > 1
    r1[flip], r2[flip] = 1 - r1[flip], 1 - r2[flip]
    return a[pick] + r1[:, None] * (b[pick] - a[pick]) + r2[:, None] * (c[pick] - a[pick])


# ----------------------------------------------------------------------------- topology


@dataclass
class _Topology:
    """Edges of a closed oriented manifold triangle mesh (built afresh after every change).

    Half-edge ``h = 3·f + j`` runs from ``F[f, j]`` to ``F[f, (j+1) % 3]``.
    """

    E: np.ndarray  # (ne, 2) vertex pairs, E[:, 0] < E[:, 1]
    EH: np.ndarray  # (ne, 2) the two half-edges of each edge
    he_edge: np.ndarray  # (3m,) edge of every half-edge
    ekey: np.ndarray  # (ne,) sorted keys E0·n + E1
    F: np.ndarray
    n: int
    _vf: tuple | None = None

    def keys(self, u, w) -> np.ndarray:
        return np.minimum(u, w) * self.n + np.maximum(u, w)

    def has_edge(self, u, w) -> np.ndarray:
        return _member(self.keys(u, w), self.ekey)

    def faces_of(self, items):
        """(owner, face) pairs: every face incident to the vertices ``items``."""
        if self._vf is None:
            src = self.F.ravel()
            ptr = np.concatenate([[0], np.cumsum(np.bincount(src, minlength=self.n))])
            self._vf = (ptr, np.argsort(src) // 3)
        return _ragged(self._vf[0], self._vf[1], items)


def _member(keys, sorted_keys) -> np.ndarray:
    if len(sorted_keys) == 0:
        return np.zeros(len(keys), dtype=bool)
    pos = np.minimum(np.searchsorted(sorted_keys, keys), len(sorted_keys) - 1)
    return sorted_keys[pos] == keys


def _ragged(ptr, idx, items):
    counts = ptr[items + 1] - ptr[items]
    owner = np.repeat(np.arange(len(items)), counts)
    start = np.repeat(ptr[items] - np.cumsum(counts) + counts, counts)
    return owner, idx[start + np.arange(counts.sum())]


def _topology(F: np.ndarray, n: int) -> _Topology:
    m = len(F)
    src = F.ravel()
    dst = F[:, [1, 2, 0]].ravel()
    lo = np.minimum(src, dst)
    hi = np.maximum(src, dst)
    key = lo * n + hi
    order = np.argsort(key)
    ks = key[order]
    if (
        len(ks) % 2
        or np.any(ks[0::2] != ks[1::2])
        or np.any(ks[1:-1:2] == ks[2::2])
        or np.any(src[order[0::2]] != dst[order[1::2]])
    ):
        raise GeometryError(
            "expected a closed, consistently oriented manifold mesh, found an open, "
            "non-manifold or flipped edge; repair the mesh first (springcam intake)"
        )
    EH = order.reshape(-1, 2)
    E = np.stack([lo[EH[:, 0]], hi[EH[:, 0]]], axis=1)
    he_edge = np.empty(3 * m, dtype=np.int64)
    he_edge[order] = np.repeat(np.arange(len(E)), 2)
    return _Topology(E, EH, he_edge, ks[0::2], F, n)


def _angle_defect(V, F) -> np.ndarray:
    """(n,) 2π minus the sum of the triangle angles at each vertex."""
    total = np.zeros(len(V))
    for j in range(3):
        p, q, r = V[F[:, j]], V[F[:, (j + 1) % 3]], V[F[:, (j + 2) % 3]]
        u, w = q - p, r - p
        ang = np.arctan2(np.linalg.norm(np.cross(u, w), axis=1), np.einsum("ij,ij->i", u, w))
        total += np.bincount(F[:, j], weights=ang, minlength=len(V))
    return 2.0 * math.pi - total


def _crease_edges(V, F, angle_deg: float, min_chain: float) -> np.ndarray:
    """(k, 2) sorted vertex pairs of the sharp edges (dihedral > angle) on chains ≥ min_chain long."""
    t = _topology(F, len(V))
    fn = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    fn /= np.maximum(np.linalg.norm(fn, axis=1, keepdims=True), 1e-300)
    cosang = np.einsum("ij,ij->i", fn[t.EH[:, 0] // 3], fn[t.EH[:, 1] // 3])
    sharp = np.flatnonzero(cosang < math.cos(math.radians(angle_deg)))
    if len(sharp) == 0:
        return np.zeros((0, 2), dtype=np.int64)
    E = t.E[sharp]
    g = coo_matrix((np.ones(len(E)), (E[:, 0], E[:, 1])), shape=(len(V), len(V)))
    _, comp = connected_components(g, directed=False)
    length = np.linalg.norm(V[E[:, 0]] - V[E[:, 1]], axis=1)
    chain = np.bincount(comp[E[:, 0]], weights=length, minlength=comp.max() + 1)
    return E[chain[comp[E[:, 0]]] >= min_chain]


# ----------------------------------------------------------------------------- slicing


def slice_mesh(vertices, faces, heights, crease=None):
    """Split every face exactly along every plane z = heights[k].

    No vertex may lie on a plane (push them off first). Returns ``(V, F, vertex_plane,
    crease)``: new vertices on plane k have ``z == heights[k]`` exactly and ``vertex_plane ==
    k``, the old ones -1; ``crease`` (sorted vertex pairs) has its cut edges replaced by their
    halves. Every plane section becomes a set of closed loops of edges, and every face lies in
    one slab. Orientation is kept.
    """
    V = np.array(vertices, dtype=np.float64)
    F = np.array(faces, dtype=np.int64)
    C = (
        np.zeros((0, 2), dtype=np.int64)
        if crease is None
        else np.array(crease, dtype=np.int64).reshape(-1, 2)
    )
    heights = np.asarray(heights, dtype=np.float64)
    if np.any(np.isin(V[:, 2], heights)):
        raise GeometryError("internal: slice_mesh needs every vertex off the slice planes")
    vplane = np.full(len(V), -1, dtype=np.int64)
    for k, h in enumerate(heights):
        up = V[:, 2] > h
        fu = up[F]
        count = fu.sum(axis=1)
        cross = (count == 1) | (count == 2)
        if not cross.any():
            continue
        Fc = F[cross]
        fuc = fu[cross]
        lone = np.where(count[cross] == 1, np.argmax(fuc, axis=1), np.argmin(fuc, axis=1))
        roll = (np.arange(3)[None, :] + lone[:, None]) % 3
        a, b, c = np.take_along_axis(Fc, roll, axis=1).T
        n = len(V)
        keys = np.concatenate(
            [np.minimum(a, b) * n + np.maximum(a, b), np.minimum(a, c) * n + np.maximum(a, c)]
        )
        ukeys, inv = np.unique(keys, return_inverse=True)
        p, q = ukeys // n, ukeys % n
        t = (h - V[p, 2]) / (V[q, 2] - V[p, 2])
        P = V[p] + t[:, None] * (V[q] - V[p])
        P[:, 2] = h
        newv = n + np.arange(len(P))
        V = np.vstack([V, P])
        vplane = np.concatenate([vplane, np.full(len(P), k, dtype=np.int64)])
        if len(C):
            ckeys = C[:, 0] * n + C[:, 1]
            hit = np.isin(ukeys, ckeys)
            if hit.any():
                C = C[~np.isin(ckeys, ukeys[hit])]
                halves = np.concatenate(
                    [np.stack([p[hit], newv[hit]], 1), np.stack([q[hit], newv[hit]], 1)]
                )
                C = np.vstack([C, np.sort(halves, axis=1)])
        pab = n + inv[: len(a)]
        pac = n + inv[len(a) :]
        # the quad (pab, b, c, pac) is cut along its shorter diagonal
        short1 = np.linalg.norm(V[pab] - V[c], axis=1) <= np.linalg.norm(V[b] - V[pac], axis=1)
        t1 = np.stack([a, pab, pac], axis=1)
        t2 = np.where(
            short1[:, None], np.stack([pab, b, c], axis=1), np.stack([pab, b, pac], axis=1)
        )
        t3 = np.where(
            short1[:, None], np.stack([pab, c, pac], axis=1), np.stack([b, c, pac], axis=1)
        )
        F = np.vstack([F[~cross], t1, t2, t3])
    return V, F, vplane, C


def section_segments(vertices, faces, heights):
    """Plane sections of a mesh as segments: ``(A (s, 3), B (s, 3), plane (s,))``.

    Vertices lying exactly on a plane are treated as slightly above it.
    """
    V = np.asarray(vertices, dtype=np.float64)
    F = np.asarray(faces, dtype=np.int64)
    heights = np.asarray(heights, dtype=np.float64)
    z = V[F, 2]
    lo = np.searchsorted(heights, z.min(axis=1), side="right")
    hi = np.searchsorted(heights, z.max(axis=1), side="right")
    count = np.maximum(hi - lo, 0)
    face = np.repeat(np.arange(len(F)), count)
    plane = np.repeat(lo - np.cumsum(count) + count, count) + np.arange(count.sum())
    h = heights[plane]
    corners = V[F[face]]  # (s, 3, 3)
    up = corners[:, :, 2] >= h[:, None]
    mask = np.zeros((len(face), 3), dtype=bool)
    pts = np.zeros((len(face), 3, 3))
    for j in range(3):
        p0, p1 = corners[:, j], corners[:, (j + 1) % 3]
        crosses = up[:, j] != up[:, (j + 1) % 3]
        dz = np.where(crosses, p1[:, 2] - p0[:, 2], 1.0)
        t = np.where(crosses, (h - p0[:, 2]) / dz, 0.0)
        pts[:, j] = p0 + t[:, None] * (p1 - p0)
        pts[:, j, 2] = h
        mask[:, j] = crosses
    keep = mask.sum(axis=1) == 2
    idx = np.argsort(~mask[keep], axis=1, kind="stable")[:, :2]
    two = np.take_along_axis(pts[keep], idx[:, :, None], axis=1)
    return two[:, 0], two[:, 1], plane[keep]


class _SegmentProjector:
    """Closest points on a set of labelled segments (plane sections, crease lines)."""

    def __init__(self, A, B, label, spacing):
        A = np.asarray(A, dtype=np.float64).reshape(-1, 3)
        B = np.asarray(B, dtype=np.float64).reshape(-1, 3)
        length = np.linalg.norm(B - A, axis=1)
        pieces = np.maximum(1, np.ceil(length / spacing).astype(np.int64))
        owner = np.repeat(np.arange(len(A)), pieces)
        step = np.arange(pieces.sum()) - np.repeat(np.cumsum(pieces) - pieces, pieces)
        t0 = (step / pieces[owner])[:, None]
        t1 = ((step + 1) / pieces[owner])[:, None]
        self.A = A[owner] + t0 * (B[owner] - A[owner])
        self.B = A[owner] + t1 * (B[owner] - A[owner])
        self.label = np.asarray(label, dtype=np.int64)[owner]
        self.tree = cKDTree(0.5 * (self.A + self.B)) if len(self.A) else None

    def project(self, points, label, reach=np.inf):
        """(k, 3) closest points among the segments with the same label, within ``reach``
        (points with none are returned unchanged)."""
        out = np.array(points, dtype=np.float64)
        if self.tree is None or len(out) == 0:
            return out
        kk = min(8, len(self.A))
        _, nearest = self.tree.query(out, k=kk)
        nearest = nearest.reshape(len(out), kk)
        a, d = self.A[nearest], self.B[nearest] - self.A[nearest]
        dd = np.einsum("kij,kij->ki", d, d)
        t = np.einsum("kij,kij->ki", out[:, None, :] - a, d) / np.where(dd > 0, dd, 1.0)
        q = a + np.clip(t, 0.0, 1.0)[:, :, None] * d
        dist = np.linalg.norm(q - out[:, None, :], axis=2)
        dist[self.label[nearest] != np.asarray(label)[:, None]] = np.inf
        best = np.argmin(dist, axis=1)
        rows = np.arange(len(out))
        found = dist[rows, best] <= reach
        out[found] = q[rows, best][found]
        return out


class _SurfaceProjector:
    """Closest points on the input surface (libigl AABB tree, built once)."""

    def __init__(self, vertices, faces):
        gpy = _gpytoolbox()
        self._squared_distance = gpy.squared_distance
        self.V = np.asarray(vertices, dtype=np.float64)
        self.F = np.asarray(faces, dtype=np.int32)
        self.tree = gpy.squared_distance_precompute(self.V, self.F)

    def project(self, points):
        if len(points) == 0:
            return np.zeros((0, 3))
        _, idx, bary = self._squared_distance(
            points, self.V, F=self.F, use_cpp=True, cpp_aabb=self.tree
        )
        return np.einsum("ki,kij->kj", bary, self.V[self.F[idx]])


# ----------------------------------------------------------------------------- conditioning


def _condition(V, F, heights, tau, delta, fixed=None, gap=None):
    """Push vertices off the planes, and small caps / dimples back through them.

    ``fixed`` vertices (on creases, sharp tips: they only slide along their feature while
    remeshing) closer than ``gap`` (n,) to a plane are moved to ``gap`` from it, when their
    edges are long enough for that: no remeshing move could otherwise clear the sliver
    between them and the slice loop.

    A *cap* is a connected set of vertices just above plane k (z − h_k ∈ (0, τ)) with no
    neighbour at z ≥ h_k + τ: the surface pokes less than τ through the plane there and would
    make a tiny loop. Caps are moved to h_k − delta, dimples (the mirror case) to h_k + delta.
    Vertices closer than delta to a plane go to delta above it.
    """
    V = V.copy()
    z = V[:, 2]
    k = np.clip(np.searchsorted(heights, z), 0, len(heights) - 1)
    below = np.maximum(k - 1, 0)
    k = np.where((k > 0) & (np.abs(z - heights[below]) < np.abs(z - heights[k])), below, k)
    on = np.abs(z - heights[k]) < delta
    z[on] = heights[k[on]] + delta
    d = z - heights[k]
    E = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    E = E[E[:, 0] < E[:, 1]]  # every edge once (closed, oriented mesh)
    a, b = E[:, 0], E[:, 1]
    moved = 0
    if fixed is not None and fixed.any():
        shortest = np.full(len(V), np.inf)
        length = np.linalg.norm(V[a] - V[b], axis=1)
        np.minimum.at(shortest, a, length)
        np.minimum.at(shortest, b, length)
        push = fixed & (np.abs(d) < gap) & (shortest > 3.0 * gap)
        z[push] = heights[k[push]] + np.where(d[push] >= 0, 1.0, -1.0) * gap[push]
        d = z - heights[k]
        moved += int(push.sum())
    for side in (1.0, -1.0):
        band = (side * d > 0) & (side * d < tau)
        if not band.any():
            continue
        inner = band[a] & band[b] & (k[a] == k[b])
        g = coo_matrix((np.ones(inner.sum()), (a[inner], b[inner])), shape=(len(V), len(V)))
        _, comp = connected_components(g, directed=False)
        anchored = np.zeros(comp.max() + 1, dtype=bool)
        for u, w in ((a, b), (b, a)):
            hit = band[u] & (side * (z[w] - heights[k[u]]) >= tau)
            anchored[comp[u[hit]]] = True
        push = band & ~anchored[comp]
        z[push] = heights[k[push]] - side * delta
        moved += int(push.sum())
    V[:, 2] = z
    return V, moved


# ----------------------------------------------------------------------------- the remesher


class _Sizing:
    """Curvature-adaptive target edge length (Dunyach et al. 2013), capped by ``e``.

    ``L = sqrt(6ε/κ − 3ε²)`` keeps the distance between a chord and a surface of curvature κ
    below ε; κ at a vertex is the largest dihedral angle of its edges divided by the distance
    between the centroids of the two faces (creases excluded, they are kept as lines),
    L is clamped to [min_fraction·e, e] and graded so that it grows at most ``gradation`` per
    unit of distance. Looked up at the nearest vertex of the mesh it was computed on.
    """

    def __init__(self, V, F, crease, e, eps, *, min_fraction=0.25, gradation=0.5,
                 rise=None):
        self.min_fraction, self.gradation, self.eps = min_fraction, gradation, eps
        t = _topology(F, len(V))
        fn = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
        area = np.linalg.norm(fn, axis=1) / 2
        un = fn / np.maximum(2 * area, 1e-300)[:, None]
        # rise: the longest edge a vertex may have on a vertical wall; on a face sloped by
        # s it may be rise / s (the edge rises as much), the smallest over its faces
        self.cap = np.full(len(V), np.inf)
        if rise is not None:
            s = np.sqrt(np.clip(1.0 - un[:, 2] ** 2, 0.0, 1.0))
            np.minimum.at(self.cap, F.ravel(), np.repeat(rise / np.maximum(s, 1e-12), 3))
        cent = V[F].mean(axis=1)
        f0, f1 = t.EH[:, 0] // 3, t.EH[:, 1] // 3
        theta = np.arccos(np.clip(np.einsum("ij,ij->i", un[f0], un[f1]), -1.0, 1.0))
        smooth = ~_member(t.ekey, np.sort(crease[:, 0] * len(V) + crease[:, 1]))
        a, b = t.E[smooth, 0], t.E[smooth, 1]
        kappa_e = theta[smooth] / np.maximum(
            np.linalg.norm(cent[f0] - cent[f1], axis=1)[smooth], 1e-300
        )
        d2 = np.einsum("ij,ij->i", V[b] - V[a], V[b] - V[a])
        self.kappa = np.zeros(len(V))
        np.maximum.at(self.kappa, a, kappa_e)
        np.maximum.at(self.kappa, b, kappa_e)
        self.a, self.b, self.length = a, b, np.sqrt(d2)
        self.vertex_area = np.bincount(F.ravel(), weights=np.repeat(area, 3), minlength=len(V)) / 3
        self.tree = cKDTree(V)
        self.set_edge(e)

    def set_edge(self, e):
        """Use ``e`` as the largest target length."""
        eps = self.eps
        with np.errstate(divide="ignore", invalid="ignore"):
            L = np.sqrt(np.maximum(6.0 * eps / self.kappa - 3.0 * eps * eps, 0.0))
        L = np.clip(np.nan_to_num(L, nan=e, posinf=e), self.min_fraction * e, e)
        L = np.minimum(L, self.cap)
        a, b, step = self.a, self.b, self.gradation * self.length
        for _ in range(30):
            before = L.copy()
            np.minimum.at(L, a, L[b] + step)
            np.minimum.at(L, b, L[a] + step)
            if np.array_equal(L, before):
                break
        self.L = L
        self.e = e
        self.uniform = bool(np.all(L >= e))

    def expected_faces(self) -> float:
        """Faces of an ideal mesh following this sizing (equilateral triangles)."""
        return float(np.sum(self.vertex_area * 4.0 / (math.sqrt(3.0) * self.L**2)))

    def __call__(self, points) -> np.ndarray:
        if self.uniform or len(points) == 0:
            return np.full(len(points), self.e)
        _, idx = self.tree.query(points)
        return self.L[idx]


def _refine(F, mid, V):
    """Red-green refinement: ``mid[f, j]`` is the new vertex on half-edge j of face f, or -1."""
    marked = mid >= 0
    count = marked.sum(axis=1)
    out = [F[count == 0]]
    # one marked edge: rotate it to position 0
    f1 = np.flatnonzero(count == 1)
    if len(f1):
        r = np.argmax(marked[f1], axis=1)
        roll = (np.arange(3)[None, :] + r[:, None]) % 3
        u = np.take_along_axis(F[f1], roll, axis=1)
        m0 = mid[f1, r]
        out += [np.stack([u[:, 0], m0, u[:, 2]], 1), np.stack([m0, u[:, 1], u[:, 2]], 1)]
    # two marked edges: rotate the unmarked one to position 2
    f2 = np.flatnonzero(count == 2)
    if len(f2):
        r = (np.argmin(marked[f2], axis=1) + 1) % 3
        roll = (np.arange(3)[None, :] + r[:, None]) % 3
        u = np.take_along_axis(F[f2], roll, axis=1)
        mm = np.take_along_axis(mid[f2], roll, axis=1)
        m0, m1 = mm[:, 0], mm[:, 1]
        diag = np.linalg.norm(V[u[:, 0]] - V[m1], axis=1) <= np.linalg.norm(
            V[m0] - V[u[:, 2]], axis=1
        )
        out.append(np.stack([m0, u[:, 1], m1], 1))
        out.append(
            np.where(
                diag[:, None], np.stack([u[:, 0], m0, m1], 1), np.stack([u[:, 0], m0, u[:, 2]], 1)
            )
        )
        out.append(
            np.where(
                diag[:, None], np.stack([u[:, 0], m1, u[:, 2]], 1), np.stack([m0, m1, u[:, 2]], 1)
            )
        )
    f3 = np.flatnonzero(count == 3)
    if len(f3):
        u, m = F[f3], mid[f3]
        out += [
            np.stack([u[:, 0], m[:, 0], m[:, 2]], 1),
            np.stack([m[:, 0], u[:, 1], m[:, 1]], 1),
            np.stack([m[:, 2], m[:, 1], u[:, 2]], 1),
            np.stack([m[:, 0], m[:, 1], m[:, 2]], 1),
        ]
    return np.vstack(out)


class _Remesher:
    """Constrained isotropic remeshing of a sliced mesh (every operation keeps the layering).

    vp : (n,) plane of a vertex on a plane, -1 for a free vertex
    vs : (n,) slab of a free vertex (number of planes below it)
    crease : (k, 2) sorted vertex pairs of sharp edges that must stay

    Vertex *rank*: 0 free; 1 on one feature line (a slice loop, or a crease with two crease
    edges), which it may only slide along; 2 fixed (a crease crossing a plane, a crease end or
    junction, a sharp tip of the input). A vertex is only collapsed into one of at least its rank, along its feature.
    """

    def __init__(
        self, V, F, vp, crease, corner, heights, sizing, surface, sections, features, margin
    ):
        self.V, self.F, self.vp = V, F, vp
        self.corner = np.asarray(corner, dtype=bool)
        self.crease = np.unique(np.sort(crease, axis=1), axis=0).reshape(-1, 2)
        self.heights = heights
        self.vs = np.where(vp < 0, np.searchsorted(heights, V[:, 2]), 0)
        self.sizing = sizing
        self.e = sizing.e
        self.size = sizing(V)
        self.surface, self.sections, self.features = surface, sections, features
        self.margin = margin
        bounds = np.concatenate([[-np.inf], heights, [np.inf]])
        self.slab_lo, self.slab_hi = bounds[:-1], bounds[1:]

    # -- bookkeeping
    def compact(self):
        used = np.zeros(len(self.V), dtype=bool)
        used[self.F.ravel()] = True
        remap = np.cumsum(used) - 1
        self.F = remap[self.F]
        self.V, self.vp, self.vs, self.corner = (
            self.V[used],
            self.vp[used],
            self.vs[used],
            self.corner[used],
        )
        self.size = self.size[used]
        keep = used[self.crease].all(axis=1)
        self.crease = np.sort(remap[self.crease[keep]], axis=1).reshape(-1, 2)

    def crease_keys(self, n):
        return np.sort(self.crease[:, 0] * n + self.crease[:, 1])

    def ranks(self):
        n = len(self.V)
        cdeg = np.bincount(self.crease.ravel(), minlength=n)
        onp = self.vp >= 0
        rank = np.zeros(n, dtype=np.int64)
        rank[onp | (cdeg == 2)] = 1
        rank[(onp & (cdeg > 0)) | ((cdeg > 0) & (cdeg != 2)) | self.corner] = 2
        return rank

    def in_slab(self, z, slab):
        return (z > self.slab_lo[slab]) & (z < self.slab_hi[slab])

    # -- split long edges
    def split(self, fraction=SPLIT_FRACTION, rounds=20, flips=0):
        """Split edges longer than ``fraction`` × the local target length (many at once,
        red-green patterns per face)."""
        total = 0
        for _ in range(rounds):
            t = _topology(self.F, len(self.V))
            V, vp, vs = self.V, self.vp, self.vs
            a, b = t.E[:, 0], t.E[:, 1]
            length = np.linalg.norm(V[a] - V[b], axis=1)
            loop = (vp[a] >= 0) & (vp[a] == vp[b])
            mid = 0.5 * (V[a] + V[b])
            slab = np.where(vp[a] < 0, vs[a], np.where(vp[b] < 0, vs[b], np.maximum(vp[a], vp[b])))
            size = self.size
            long = length > fraction * np.minimum(size[a], size[b])
            # longest-edge bisection (Rivara): only an edge that is the longest of one of its
            # faces is split, which keeps skinny triangles from being refined into slivers
            he_len = length[t.he_edge].reshape(-1, 3)
            longest = np.zeros(len(t.E), dtype=bool)
            longest[t.he_edge.reshape(-1, 3)[np.arange(len(self.F)), np.argmax(he_len, axis=1)]] = (
                True
            )
            sel = np.flatnonzero(long & longest & (loop | self.in_slab(mid[:, 2], slab)))
            if len(sel) == 0:
                break
            P = mid[sel]
            lp = loop[sel]
            P[lp, 2] = self.heights[vp[a[sel][lp]]]
            self._split_edges(t, sel, P, lp, slab[sel])
            total += len(sel)
            if flips:
                self.flip(rounds=flips)  # bisecting a flat sliver leaves slivers: flip them away
        return total

    # -- split the base of flat slivers under their apex
    def split_caps(self, angle=math.radians(POLISH_ANGLE_DEG)):
        """Split the long edge of every flat sliver (an apex almost on its longest edge) at
        the foot of the apex, so that a clean-up collapse can then merge the two. Needed where
        that edge is a loop or crease edge, which no flip may remove."""
        t = _topology(self.F, len(self.V))
        V, F, vp = self.V, self.F, self.vp
        q = _min_angles(V[F[:, 0]], V[F[:, 1]], V[F[:, 2]])
        bad = np.flatnonzero(q < angle)
        if len(bad) == 0:
            return 0
        lens = np.linalg.norm(V[F[bad]] - V[F[bad][:, [1, 2, 0]]], axis=2)
        j = np.argmax(lens, axis=1)
        u, w, o = F[bad, j], F[bad, (j + 1) % 3], F[bad, (j + 2) % 3]
        d = V[w] - V[u]
        s_ = np.einsum("ij,ij->i", V[o] - V[u], d) / np.maximum(np.einsum("ij,ij->i", d, d), 1e-300)
        foot = V[u] + s_[:, None] * d
        height = np.linalg.norm(V[o] - foot, axis=1)
        edge = t.he_edge[3 * bad + j]
        loop = (vp[u] >= 0) & (vp[u] == vp[w])
        ok = (s_ > 0.05) & (s_ < 0.95) & (height < CLEANUP_FRACTION * self.size[o])
        ok &= ~loop | (vp[o] < 0)  # an apex on another plane could not join the loop
        edge, foot, loop = edge[ok], foot[ok], loop[ok]
        edge, first = np.unique(edge, return_index=True)
        foot, loop = foot[first], loop[first]
        if len(edge) == 0:
            return 0
        a, b = t.E[edge, 0], t.E[edge, 1]
        foot[loop, 2] = self.heights[vp[a[loop]]]
        slab = np.where(
            vp[a] < 0, self.vs[a], np.where(vp[b] < 0, self.vs[b], np.maximum(vp[a], vp[b]))
        )
        keep = loop | self.in_slab(foot[:, 2], slab)
        return self._split_edges(t, edge[keep], foot[keep], loop[keep], slab[keep])

    def _split_edges(self, t, sel, P, loop, slab):
        """Split the edges ``sel`` at the points ``P`` (on their plane where ``loop``)."""
        n = len(self.V)
        a, b = t.E[sel, 0], t.E[sel, 1]
        newv = np.full(len(t.E), -1, dtype=np.int64)
        newv[sel] = n + np.arange(len(sel))
        on_crease = _member(t.ekey[sel], self.crease_keys(n))
        if on_crease.any():
            cut = np.sort(t.ekey[sel][on_crease])
            self.crease = self.crease[~_member(self.crease[:, 0] * n + self.crease[:, 1], cut)]
            s2 = sel[on_crease]
            halves = np.concatenate(
                [np.stack([a[on_crease], newv[s2]], 1), np.stack([b[on_crease], newv[s2]], 1)]
            )
            self.crease = np.vstack([self.crease, np.sort(halves, axis=1)])
        self.V = np.vstack([self.V, P])
        self.vp = np.concatenate([self.vp, np.where(loop, self.vp[a], -1)])
        self.vs = np.concatenate([self.vs, np.where(loop, 0, slab)])
        self.corner = np.concatenate([self.corner, np.zeros(len(sel), dtype=bool)])
        self.size = np.concatenate([self.size, self.sizing(P)])
        self.F = _refine(self.F, newv[t.he_edge].reshape(-1, 3), self.V)
        return len(sel)

    # -- collapse short edges
    def collapse(
        self, fraction=COLLAPSE_FRACTION, rounds=12, floor=COLLAPSE_MIN_ANGLE, min_batch=MIN_BATCH
    ):
        """Collapse edges shorter than ``fraction`` × the local target length.

        A free vertex closer than SNAP_FRACTION × that length to a plane vertex may join it
        (a crease then runs along the plane). Resulting edges must stay shorter than
        SPLIT_FRACTION × the target unless ``fraction`` is a clean-up one (≤ CLEANUP_FRACTION):
        those collapses move a vertex by a small step only."""
        total = 0
        n = len(self.V)
        blocked = np.zeros(0, dtype=np.int64)
        for _ in range(rounds):
            t = _topology(self.F, n)
            V, vp = self.V, self.vp
            a, b = t.E[:, 0], t.E[:, 1]
            length = np.linalg.norm(V[a] - V[b], axis=1)
            size = self.size
            local = np.minimum(size[a], size[b])
            cand = np.flatnonzero((length < fraction * local) & ~_member(t.ekey, blocked))
            if len(cand) == 0:
                break
            rank = self.ranks()
            ca, cb = a[cand], b[cand]
            # a free vertex very close to a plane vertex snaps onto it, whatever its rank
            snap = ((vp[ca] >= 0) != (vp[cb] >= 0)) & (length[cand] < SNAP_FRACTION * local[cand])
            score_a = np.where(snap, vp[ca] >= 0, 2 * rank[ca] + (vp[ca] >= 0))
            score_b = np.where(snap, vp[cb] >= 0, 2 * rank[cb] + (vp[cb] >= 0))
            swap = score_b > score_a
            keep = np.where(swap, cb, ca)
            rem = np.where(swap, ca, cb)
            loop = (vp[keep] >= 0) & (vp[keep] == vp[rem])
            crs = _member(t.ekey[cand], self.crease_keys(n))
            rr = rank[rem]
            ok = (rr < 2) & ~((vp[keep] >= 0) & (vp[rem] >= 0) & ~loop)
            ok &= ~((rr == 1) & (vp[rem] >= 0)) | loop  # a loop vertex moves along its loop
            ok &= ~((rr == 1) & (vp[rem] < 0)) | crs  # a crease vertex along its crease
            ok |= snap
            # two feature points (corners, tips) a hair apart become one
            hair = (length[cand] < CLEANUP_FRACTION * local[cand]) & (
                loop | ((vp[keep] < 0) & (vp[rem] < 0))
            )
            ok |= hair
            cand, keep, rem, snap = cand[ok], keep[ok], rem[ok], snap[ok]
            if len(cand) == 0:
                break
            same = (2 * rank[keep] + (vp[keep] >= 0)) == (2 * rank[rem] + (vp[rem] >= 0))
            same &= ~snap
            P = np.where(same[:, None], 0.5 * (V[keep] + V[rem]), V[keep])
            onp = vp[keep] >= 0
            P[onp, 2] = self.heights[vp[keep][onp]]
            short_step = snap | (fraction <= CLEANUP_FRACTION)
            valid = self._collapse_links(t, keep, rem, P, size, short_step)
            blocked = np.sort(np.concatenate([blocked, t.ekey[cand[~valid]]]))
            cand, keep, rem, P, short_step = (
                cand[valid],
                keep[valid],
                rem[valid],
                P[valid],
                short_step[valid],
            )
            if len(cand) == 0:
                break
            # independent set: endpoints of two collapses at graph distance ≥ 2
            prio = np.empty(len(cand), dtype=np.int64)
            prio[np.argsort(length[cand], kind="stable")] = np.arange(len(cand))[::-1]
            m1 = np.full(n, -1, dtype=np.int64)
            np.maximum.at(m1, keep, prio)
            np.maximum.at(m1, rem, prio)
            m2 = m1.copy()
            np.maximum.at(m2, a, m1[b])
            np.maximum.at(m2, b, m1[a])
            sel = (m2[keep] == prio) & (m2[rem] == prio)
            cand, keep, rem, P, short_step = cand[sel], keep[sel], rem[sel], P[sel], short_step[sel]
            valid = self._collapse_geometry(t, keep, rem, P, size, floor, short_step)
            blocked = np.sort(np.concatenate([blocked, t.ekey[cand[~valid]]]))
            keep, rem, P = keep[valid], rem[valid], P[valid]
            if len(keep) == 0:
                continue
            # candidates next to a change get another chance
            touched = np.zeros(n, dtype=bool)
            touched[np.concatenate([keep, rem])] = True
            touched[self.F[touched[self.F].any(axis=1)].ravel()] = True
            blocked = blocked[~(touched[blocked // n] | touched[blocked % n])]
            self.V = V.copy()
            self.V[keep] = P
            remap = np.arange(n)
            remap[rem] = keep
            F = remap[self.F]
            degenerate = (F[:, 0] == F[:, 1]) | (F[:, 1] == F[:, 2]) | (F[:, 2] == F[:, 0])
            self.F = F[~degenerate]
            if len(self.crease):
                C = np.sort(remap[self.crease], axis=1)
                self.crease = np.unique(C[C[:, 0] != C[:, 1]], axis=0).reshape(-1, 2)
            # blocked keys refer to vertex ids, which stay valid until the final compaction
            total += len(keep)
            if len(keep) < min_batch * len(self.F):
                break
        self.compact()
        return total

    def _collapse_links(self, t, keep, rem, P, size, short_step):
        """(k,) bool: the topological and length conditions of collapsing rem → keep at P."""
        V, F, vp = self.V, self.F, self.vp
        k = len(keep)
        valid = np.ones(k, dtype=bool)
        if k == 0:
            return valid
        # link condition: `rem` and `keep` have exactly two common neighbours; the neighbours
        # of `rem` are the corners that follow it in its faces (each once)
        own_r, fr = t.faces_of(rem)
        fr_old = F[fr]
        j = np.argmax(fr_old == rem[own_r][:, None], axis=1)
        nb = fr_old[np.arange(len(fr)), (j + 1) % 3]
        other = nb != keep[own_r]
        nb_own, nb = own_r[other], nb[other]
        common = t.has_edge(keep[nb_own], nb)
        valid &= np.bincount(nb_own[common], minlength=k) == 2
        # the new edges from `keep` to the neighbours of `rem` must not be long (a clean-up or
        # snap collapse moves a vertex by a tiny step: its edges keep their lengths)
        long = np.linalg.norm(P[nb_own] - V[nb], axis=1) > SPLIT_FRACTION * np.minimum(
            size[keep[nb_own]], size[nb]
        )
        valid[nb_own[long & ~short_step[nb_own]]] = False
        # no new horizontal chord: a new neighbour of `keep` on its plane must come along a
        # same-plane edge of `rem`
        chord = ~common & (vp[nb] >= 0) & (vp[nb] == vp[keep[nb_own]]) & (vp[rem[nb_own]] != vp[nb])
        valid[nb_own[chord]] = False
        return valid

    def _collapse_geometry(self, t, keep, rem, P, size, floor, short_step):
        """(k,) bool: no folded face, no face spoilt below ``floor``, no long edge, none flat on a plane."""
        V, F, vp = self.V, self.F, self.vp
        k = len(keep)
        valid = np.ones(k, dtype=bool)
        if k == 0:
            return valid
        # faces around both ends (the two faces of the edge are counted once)
        own_r, fr = t.faces_of(rem)
        own_k, fk = t.faces_of(keep)
        fk_old = F[fk]
        only_k = ~(fk_old == rem[own_k][:, None]).any(axis=1)
        own_f = np.concatenate([own_r, own_k[only_k]])
        old = np.vstack([F[fr], fk_old[only_k]])
        new = np.where(old == rem[own_f][:, None], keep[own_f][:, None], old)
        live = ~((new[:, 0] == new[:, 1]) | (new[:, 1] == new[:, 2]) | (new[:, 2] == new[:, 0]))
        own_f, old, new = own_f[live], old[live], new[live]
        pos_old = V[old]
        is_k = new == keep[own_f][:, None]
        pos_new = np.where(is_k[:, :, None], P[own_f][:, None, :], pos_old)
        q_old = _min_angles(pos_old[:, 0], pos_old[:, 1], pos_old[:, 2])
        q_new = _min_angles(pos_new[:, 0], pos_new[:, 1], pos_new[:, 2])
        n_old = np.cross(pos_old[:, 1] - pos_old[:, 0], pos_old[:, 2] - pos_old[:, 0])
        n_new = np.cross(pos_new[:, 1] - pos_new[:, 0], pos_new[:, 2] - pos_new[:, 0])
        avg = np.zeros((k, 3))
        np.add.at(avg, own_f, n_old)
        # orientation against the old face, or the neighbourhood where the old face was a sliver
        ref = np.where((q_old > SLIVER)[:, None], n_old, avg[own_f])
        a_new = np.linalg.norm(n_new, axis=1)
        flipped = np.einsum("ij,ij->i", n_new, ref) <= 1e-3 * a_new * np.linalg.norm(ref, axis=1)
        flipped &= q_new > SLIVER  # a new sliver has no normal to judge; the angle rule decides
        # a face may get worse only down to about `floor` (a sliver may stay a sliver, and a
        # tiny face is on its way out anyway)
        nxt = [1, 2, 0]
        old_len = np.linalg.norm(pos_old - pos_old[:, nxt], axis=2).max(axis=1)
        tiny = old_len < 2.0 * CLEANUP_FRACTION * size[keep[own_f]]
        bad = flipped | ((q_new < 0.9 * np.minimum(floor, q_old)) & ~tiny & (q_old > POOR))
        lens = np.linalg.norm(pos_new - pos_new[:, nxt], axis=2)
        touches = is_k | is_k[:, nxt]
        sz = size[new]
        max_len = SPLIT_FRACTION * np.minimum(sz, sz[:, nxt])
        bad |= np.any(touches & (lens > max_len), axis=1) & ~short_step[own_f]
        pv = vp[new]
        bad |= (pv[:, 0] >= 0) & (pv[:, 0] == pv[:, 1]) & (pv[:, 1] == pv[:, 2])
        valid[own_f[bad]] = False
        return valid

    # -- flips towards the max-min angle
    def flip(self, rounds=8):
        total = 0
        for _ in range(rounds):
            t = _topology(self.F, len(self.V))
            V, F, vp = self.V, self.F, self.vp
            h0, h1 = t.EH[:, 0], t.EH[:, 1]
            f0, j0 = h0 // 3, h0 % 3
            f1, j1 = h1 // 3, h1 % 3
            a, b, c = F[f0, j0], F[f0, (j0 + 1) % 3], F[f0, (j0 + 2) % 3]
            d = F[f1, (j1 + 2) % 3]
            loop = (vp[a] >= 0) & (vp[a] == vp[b])
            chord = (vp[c] >= 0) & (vp[c] == vp[d])
            crs = _member(t.ekey, self.crease_keys(len(V)))
            idx = np.flatnonzero(~loop & ~chord & ~crs & (c != d))
            idx = idx[~t.has_edge(c[idx], d[idx])]
            if len(idx) == 0:
                break
            A, B, C, D = V[a[idx]], V[b[idx]], V[c[idx]], V[d[idx]]
            q_old = np.minimum(_min_angles(A, B, C), _min_angles(B, A, D))
            q_new = np.minimum(_min_angles(A, D, C), _min_angles(D, B, C))
            gain = q_new - q_old
            keep = gain > 1e-3
            idx, gain, A, B, C, D = idx[keep], gain[keep], A[keep], B[keep], C[keep], D[keep]
            ns = np.cross(B - A, C - A) + np.cross(A - B, D - B)
            m1 = np.cross(D - A, C - A)
            m2 = np.cross(B - D, C - D)
            no_fold = (np.einsum("ij,ij->i", m1, ns) > 0) & (np.einsum("ij,ij->i", m2, ns) > 0)
            # the flip may not move the surface much (keeps creases and shape)
            vol = np.abs(np.einsum("ij,ij->i", np.cross(B - A, C - A), D - A))
            cross_len = np.linalg.norm(np.cross(B - A, D - C), axis=1)
            dev = vol / np.maximum(cross_len, 1e-300)
            local = np.minimum(self.size[a[idx]], self.size[b[idx]])
            good = no_fold & (dev <= FLIP_DEVIATION * local)
            score = np.full(len(t.E), -1.0)
            score[idx[good]] = gain[good]
            if not (score > 0).any():
                break
            best = t.he_edge.reshape(-1, 3)[
                np.arange(len(F)), np.argmax(score[t.he_edge].reshape(-1, 3), axis=1)
            ]
            sel = np.flatnonzero((score > 0) & (np.bincount(best, minlength=len(t.E)) == 2))
            # two flips in one round must not create the same edge
            _, first = np.unique(t.keys(c[sel], d[sel]), return_index=True)
            sel = sel[np.sort(first)]
            if len(sel) == 0:
                break
            F = F.copy()
            F[f0[sel]] = np.stack([a[sel], d[sel], c[sel]], axis=1)
            F[f1[sel]] = np.stack([d[sel], b[sel], c[sel]], axis=1)
            self.F = F
            total += len(sel)
            if len(sel) < MIN_BATCH * len(F):
                break
        return total

    # -- tangential smoothing with projection
    def smooth(self, lam=0.5):
        t = _topology(self.F, len(self.V))
        V, F, vp = self.V, self.F, self.vp
        n = len(V)
        rank = self.ranks()
        fn = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
        vn = np.zeros((n, 3))
        for j in range(3):
            np.add.at(vn, F[:, j], fn)
        vn /= np.maximum(np.linalg.norm(vn, axis=1, keepdims=True), 1e-300)
        a, b = t.E[:, 0], t.E[:, 1]
        new = V.copy()
        # free vertices: towards the centroid of their neighbours, in the tangent plane, then
        # onto the input surface, staying inside their slab
        free = np.flatnonzero(rank == 0)
        cent = np.zeros((n, 3))
        np.add.at(cent, a, V[b])
        np.add.at(cent, b, V[a])
        cent /= np.maximum(np.bincount(t.E.ravel(), minlength=n), 1)[:, None]
        move = cent[free] - V[free]
        move -= np.einsum("ij,ij->i", move, vn[free])[:, None] * vn[free]
        pos = self.surface.project(V[free] + lam * move)
        slab = self.vs[free]
        pos[:, 2] = np.clip(
            pos[:, 2], self.slab_lo[slab] + self.margin, self.slab_hi[slab] - self.margin
        )
        ok = self.in_slab(pos[:, 2], slab)
        new[free[ok]] = pos[ok]
        # vertices on one feature line: along it (its two feature neighbours), then back onto it
        loop_e = (vp[a] >= 0) & (vp[a] == vp[b])
        crs_e = _member(t.ekey, self.crease_keys(n))
        for on, line, project in (
            (
                (rank == 1) & (vp >= 0),
                loop_e,
                lambda p, idx: self.sections.project(p, vp[idx], 0.5 * self.size[idx]),
            ),
            (
                (rank == 1) & (vp < 0),
                crs_e,
                lambda p, idx: self.features.project(
                    p, np.zeros(len(idx), np.int64), 0.5 * self.size[idx]
                ),
            ),
        ):
            idx = np.flatnonzero(on)
            if len(idx) == 0:
                continue
            owner = np.concatenate([a[line], b[line]])
            other = np.concatenate([b[line], a[line]])
            sel = on[owner]
            owner, other = owner[sel], other[sel]
            if np.any(np.bincount(owner, minlength=n)[idx] != 2):
                raise GeometryError(
                    "internal: a vertex on a feature line does not have two line neighbours"
                )
            order = np.argsort(owner, kind="stable")
            pair = other[order].reshape(-1, 2)
            prev, nxt = V[pair[:, 0]], V[pair[:, 1]]
            tang = nxt - prev
            tang /= np.maximum(np.linalg.norm(tang, axis=1, keepdims=True), 1e-300)
            step = np.einsum("ij,ij->i", 0.5 * (prev + nxt) - V[idx], tang)
            pos = project(V[idx] + lam * step[:, None] * tang, idx)
            if (vp[idx] >= 0).all():
                pos[:, 2] = self.heights[vp[idx]]
                new[idx] = pos
            else:
                ok = self.in_slab(pos[:, 2], self.vs[idx])
                new[idx[ok]] = pos[ok]
        # undo moves that fold or spoil triangles
        q_old = _min_angles(V[F[:, 0]], V[F[:, 1]], V[F[:, 2]])
        while True:
            nf = np.cross(new[F[:, 1]] - new[F[:, 0]], new[F[:, 2]] - new[F[:, 0]])
            q_new = _min_angles(new[F[:, 0]], new[F[:, 1]], new[F[:, 2]])
            bad = (np.einsum("ij,ij->i", nf, fn) <= 0) | (
                q_new < np.minimum(q_old, math.radians(2.0))
            )
            if not bad.any():
                break
            back = np.unique(F[bad].ravel())
            back = back[np.any(new[back] != V[back], axis=1)]
            if len(back) == 0:  # bad where they were already (a degenerate face): not ours
                break
            new[back] = V[back]
        self.V = new
        self.size = self.sizing(new)


# ----------------------------------------------------------------------------- labelling & checks


def label_layers(vertices, faces, heights, vertex_plane) -> LayeredMesh:
    """Build the ``LayeredMesh`` of a mesh that is already layered, and check it.

    vertices : (n, 3) float; faces : (m, 3) int, closed and outward
    heights : (L,) ascending plane heights; vertex_plane : (n,) int, plane of each vertex or -1
    """
    V = np.asarray(vertices, dtype=np.float64)
    F = np.asarray(faces, dtype=np.int64)
    heights = np.asarray(heights, dtype=np.float64)
    vp = np.asarray(vertex_plane, dtype=np.int64)
    n, m = len(V), len(F)
    t = _topology(F, n)
    _check_vertices(V, heights, vp)
    slab_v = np.where(vp >= 0, -1, np.searchsorted(heights, V[:, 2]))
    # slab of a face: the slab of any free corner, else the one above the lowest plane corner
    sf = slab_v[F]
    free_any = (sf >= 0).any(axis=1)
    face_slab = np.where(free_any, sf.max(axis=1), vp[F].min(axis=1) + 1)
    if np.any(
        free_any & (np.where(sf >= 0, sf, face_slab[:, None]) != face_slab[:, None]).any(axis=1)
    ):
        raise GeometryError("layering failed: a face spans two slabs; try fewer slices")
    pf = vp[F]
    on_bounds = (pf < 0) | (pf == face_slab[:, None] - 1) | (pf == face_slab[:, None])
    if not on_bounds.all():
        raise GeometryError("layering failed: an edge crosses a slice plane; try fewer slices")
    if np.any(~free_any & (pf.min(axis=1) == pf.max(axis=1))):
        raise GeometryError("layering failed: a face lies flat on a slice plane")
    # layers: faces of one slab connected through edges
    f0, f1 = t.EH[:, 0] // 3, t.EH[:, 1] // 3
    same = face_slab[f0] == face_slab[f1]
    g = coo_matrix((np.ones(same.sum()), (f0[same], f1[same])), shape=(m, m))
    nl, comp = connected_components(g, directed=False)
    # number layers bottom to top (by slab, then by first face)
    first = np.full(nl, m, dtype=np.int64)
    np.minimum.at(first, comp, np.arange(m))
    comp_slab = face_slab[first]
    order = np.lexsort((first, comp_slab))
    rank = np.empty(nl, dtype=np.int64)
    rank[order] = np.arange(nl)
    face_layer = rank[comp]
    layer_slab = comp_slab[order]
    # slices: edges between faces of different slabs, oriented by the face above
    cut = ~same
    lower_first = face_slab[f0] < face_slab[f1]
    h_above = np.where(lower_first, t.EH[:, 1], t.EH[:, 0])[cut]
    f_above = h_above // 3
    f_below = np.where(lower_first, f0, f1)[cut]
    src = F[f_above, h_above % 3]
    dst = F[f_above, (h_above % 3 + 1) % 3]
    ev = t.E[cut]
    if np.any((vp[ev[:, 0]] < 0) | (vp[ev[:, 0]] != vp[ev[:, 1]])):
        raise GeometryError("layering failed: faces of two slabs meet along a non-horizontal edge")
    horizontal = (vp[t.E[:, 0]] >= 0) & (vp[t.E[:, 0]] == vp[t.E[:, 1]])
    if np.any(horizontal & same):
        raise GeometryError(
            "layering failed: a horizontal edge inside a layer (a chord on a plane)"
        )
    nxt = np.full(n, -1, dtype=np.int64)
    if np.any(np.bincount(src, minlength=n) > 1) or np.any(np.bincount(dst, minlength=n) > 1):
        raise GeometryError("layering failed: two slice loops touch at a vertex")
    nxt[src] = dst
    edge_of = np.full(n, -1, dtype=np.int64)
    edge_of[src] = np.arange(len(src))
    slices = []
    pairs = set()
    seen = np.zeros(n, dtype=bool)
    for start in src:
        if seen[start]:
            continue
        loop = []
        v = start
        while not seen[v]:
            seen[v] = True
            loop.append(v)
            v = nxt[v]
            if v < 0:
                raise GeometryError("layering failed: an open slice loop")
        if v != start:
            raise GeometryError("layering failed: a slice loop does not close")
        loop = np.asarray(loop, dtype=np.int64)
        es = edge_of[loop]
        above = np.unique(face_layer[f_above[es]])
        below = np.unique(face_layer[f_below[es]])
        if len(above) != 1 or len(below) != 1:
            raise GeometryError(
                "layering failed: a slice loop borders more than one layer on a side"
            )
        if len(loop) < 3:
            raise GeometryError("layering failed: a slice loop with fewer than 3 vertices")
        slices.append(
            Slice(plane=int(vp[loop[0]]), loop=loop, below=int(below[0]), above=int(above[0]))
        )
        pairs.add((int(below[0]), int(above[0])))
    if np.any((vp >= 0) & ~seen):
        raise GeometryError("layering failed: a vertex on a plane is not on a slice loop")
    slices.sort(key=lambda s: (s.plane, s.below, int(s.loop.min())))
    layer_pairs = np.array(sorted(pairs), dtype=np.int64).reshape(-1, 2)
    return LayeredMesh(
        vertices=V,
        faces=F,
        heights=heights,
        face_layer=face_layer,
        layer_slab=layer_slab,
        vertex_plane=vp,
        slices=tuple(slices),
        layer_pairs=layer_pairs,
    )


def _check_vertices(V, heights, vp):
    L = len(heights)
    if np.any(vp >= L) or np.any(vp < -1):
        raise GeometryError("layering failed: a vertex refers to a plane that does not exist")
    onp = vp >= 0
    if np.any(V[onp, 2] != heights[vp[onp]]):
        raise GeometryError("layering failed: a vertex marked on a plane is not exactly on it")
    if np.any(np.isin(V[~onp, 2], heights)):
        raise GeometryError("layering failed: an unmarked vertex lies on a slice plane")


def check_layered(layered: LayeredMesh, *, min_angle_deg: float = MIN_ANGLE_DEG) -> None:
    """Verify every invariant of a ``LayeredMesh``; raise ``GeometryError`` on the first failure."""
    fresh = label_layers(layered.vertices, layered.faces, layered.heights, layered.vertex_plane)
    if fresh.n_layers != layered.n_layers:
        raise GeometryError("layering failed: the layer count does not match the faces")
    # layer ids may be numbered differently: compare the partitions
    pair = np.unique(np.stack([fresh.face_layer, layered.face_layer], axis=1), axis=0)
    if len(pair) != fresh.n_layers:
        raise GeometryError(
            "layering failed: face_layer is not the partition into connected layers"
        )
    relabel = np.empty(fresh.n_layers, dtype=np.int64)
    relabel[pair[:, 0]] = pair[:, 1]
    if np.any(layered.layer_slab[relabel] != fresh.layer_slab):
        raise GeometryError("layering failed: layer_slab does not match the faces")
    mapped = {tuple(sorted(relabel[p])) for p in fresh.layer_pairs}
    given = {tuple(sorted(p)) for p in layered.layer_pairs.tolist()}
    if mapped != given:
        raise GeometryError("layering failed: layer_pairs do not match the slices")
    if len(fresh.slices) != len(layered.slices):
        raise GeometryError("layering failed: the slice count does not match the mesh")
    for s in layered.slices:
        z = layered.vertices[s.loop, 2]
        if np.any(z != layered.heights[s.plane]):
            raise GeometryError("layering failed: a slice vertex is not on its plane")
        if s.below >= 0 and layered.layer_slab[s.below] != s.plane:
            raise GeometryError("layering failed: the layer below a slice is in the wrong slab")
        if s.above >= 0 and layered.layer_slab[s.above] != s.plane + 1:
            raise GeometryError("layering failed: the layer above a slice is in the wrong slab")
    ang = triangle_min_angles(layered.vertices, layered.faces)
    if ang.min() < min_angle_deg:
        raise GeometryError(
            f"layering failed: a triangle has a {ang.min():.2f}° angle (need ≥ {min_angle_deg}°); "
            "try fewer slices or a larger face budget"
        )


def layer_graph(layered: LayeredMesh):
    """Adjacency of the layer graph as CSR arrays ``(indptr (nl+1,), indices, degree (nl,))``.

    Layers are adjacent when they share a slice; ``indices[indptr[l]:indptr[l+1]]`` are the
    neighbours of layer l (sorted).
    """
    nl = layered.n_layers
    p = layered.layer_pairs
    a = np.concatenate([p[:, 0], p[:, 1]])
    b = np.concatenate([p[:, 1], p[:, 0]])
    order = np.lexsort((b, a))
    degree = np.bincount(a, minlength=nl)
    indptr = np.concatenate([[0], np.cumsum(degree)])
    return indptr, b[order], degree


# ----------------------------------------------------------------------------- the stage


def layer_mesh(
    vertices,
    faces,
    *,
    slices: int = 30,
    face_budget: int = 10_000,
    iterations: int = 4,
    heights=None,
) -> LayeredMesh:
    """Remesh a closed mesh into horizontal layers (paper 4.1).

    vertices : (n, 3) float, spring frame (mm), z from 0 to H
    faces : (m, 3) int, closed, outward, one body
    slices : L, the number of planes (at ``z_min + (k + ½)·H/L``)
    face_budget : the face count to aim for (the layer height may ask for more)
    iterations : rounds of split / collapse / flip / smooth
    heights : the planes' heights instead (ascending, strictly inside the mesh's z range):
        the even planes with a few added where a layer cannot be oriented
        (``segmentation.join_planes``); ``slices`` is then their number

    Returns a new, checked ``LayeredMesh``.
    """
    V0 = np.asarray(vertices, dtype=np.float64)
    F0 = np.asarray(faces, dtype=np.int64)
    if V0.ndim != 2 or V0.shape[1] != 3 or F0.ndim != 2 or F0.shape[1] != 3 or len(F0) < 4:
        raise GeometryError(
            f"expected (n, 3) vertices and (m, 3) faces, got {V0.shape} and {F0.shape}"
        )
    if not np.isfinite(V0).all():
        raise GeometryError("expected finite vertex coordinates, found NaN or inf")
    _topology(F0, len(V0))  # closed, oriented, manifold
    z_min, z_max = float(V0[:, 2].min()), float(V0[:, 2].max())
    H = z_max - z_min
    if not H > 0:
        raise GeometryError("expected a mesh with some height along z, found a flat one")
    if heights is None:
        heights = slice_heights(z_min, z_max, slices)
    else:
        heights = np.asarray(heights, dtype=np.float64).ravel()
        if (len(heights) < 1 or not np.all(np.diff(heights) > 0) or heights[0] <= z_min
                or heights[-1] >= z_max):
            raise GeometryError("expected ascending plane heights strictly inside the mesh's "
                                f"height range ({z_min:g}, {z_max:g})")
        slices = len(heights)
    dz = H / slices
    # the thinnest slab bounds what is pushed off a plane (an added plane halves a slab)
    dz_min = min(dz, float(np.diff(heights).min())) if len(heights) > 1 else dz
    area = float(
        np.linalg.norm(
            np.cross(V0[F0[:, 1]] - V0[F0[:, 0]], V0[F0[:, 2]] - V0[F0[:, 0]]), axis=1
        ).sum()
        / 2
    )
    e = target_edge_length(area, face_budget, dz)
    expected = int(4.0 * area / (math.sqrt(3.0) * e * e))
    log.info(
        "layering: %d faces in, L=%d, dz=%.4g, target edge %.4g (≈%d faces)",
        len(F0),
        slices,
        dz,
        e,
        expected,
    )

    # 1. resolution: very fine inputs are decimated first (quadric error, keeps creases)
    V, F = V0, F0
    if len(F) > DECIMATE_ABOVE * expected:
        import fast_simplification

        keep = DECIMATE_TO * expected / len(F)
        Vd, Fd = fast_simplification.simplify(V, F, target_reduction=1.0 - keep, agg=7)
        Vd, Fd = np.asarray(Vd, dtype=np.float64), np.asarray(Fd, dtype=np.int64)
        try:
            _topology(Fd, len(Vd))
            V, F = Vd, Fd
        except GeometryError:
            log.info("layering: decimation broke the mesh, working on the full input")
    crease = _crease_edges(V, F, FEATURE_ANGLE, 2.0 * e)

    e_max = EDGE_PER_LAYER * dz
    sizing = _Sizing(V, F, crease, e, TOLERANCE * H, rise=e_max)
    for _ in range(
        6
    ):  # curvature refinement costs faces: coarsen the flat parts to keep the budget (on a
        # slope, up to what rises one layer pair; flat, up to FLAT_STRETCH times that)
        ratio = FACE_EXCESS * sizing.expected_faces() / face_budget
        if ratio < 1.1 or sizing.e >= FLAT_STRETCH * e_max:
            break
        sizing.set_edge(min(FLAT_STRETCH * e_max, sizing.e * math.sqrt(ratio)))
    log.info(
        "layering: adaptive sizing %.4g … %.4g, ≈%d faces expected",
        sizing.L.min(),
        sizing.e,
        sizing.expected_faces(),
    )
    corner = _angle_defect(V, F) > CORNER_DEFECT
    delta = 1e-6 * dz_min
    surface = _SurfaceProjector(V0, F0)
    # crease vertices slide along the creases of the mesh we start from (the input's, or the
    # decimated one's: those are what the crease edges we carry follow)
    features = _SegmentProjector(
        V[crease[:, 0]], V[crease[:, 1]], np.zeros(len(crease)), spacing=0.25 * e
    )

    # coarse inputs (long, skinny CAD triangles) are refined before slicing: slicing them
    # would make long strips of slivers
    size = sizing(V)
    longest = np.max(np.linalg.norm(V[F] - V[F[:, [1, 2, 0]]], axis=2), axis=1)
    coarse = longest > 2.0 * size[F].min(axis=1)
    face_area = np.linalg.norm(np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]), axis=1)
    if face_area[coarse].sum() > COARSE_SHARE * face_area.sum():
        free = np.full(len(V), -1, dtype=np.int64)
        pre = _Remesher(
            V, F, free, crease, corner, np.zeros(0), sizing, surface, None, features, delta
        )
        for _ in range(PRE_ITERATIONS):
            pre.collapse(CLEANUP_FRACTION, rounds=40, floor=CLEANUP_MIN_ANGLE, min_batch=0.0)
            pre.split(fraction=PRE_SPLIT_FRACTION, flips=2)
            pre.collapse()
            pre.flip()
            pre.smooth()
        pre.compact()
        V, F, crease, corner = pre.V, pre.F, pre.crease, pre.corner
        log.info("layering: coarse input refined to %d faces before slicing", len(F))

    # 2. conditioning, 3. slicing
    on_feature = corner | (np.bincount(crease.ravel(), minlength=len(V)) > 0)
    V, moved = _condition(
        V, F, heights, 0.1 * min(e, dz_min), delta, on_feature, SNAP_FRACTION * sizing(V)
    )
    if moved:
        log.info("layering: %d vertices of small caps or features pushed off a plane", moved)
    n_before = len(V)
    V, F, vp, crease = slice_mesh(V, F, heights, crease)
    corner = np.concatenate([corner, np.zeros(len(V) - n_before, dtype=bool)])

    # 4. constrained remeshing, projecting onto the input
    ref = V0.copy()
    ref[np.isin(ref[:, 2], heights), 2] += delta
    sections = _SegmentProjector(*section_segments(ref, F0, heights), spacing=0.25 * e)
    rm = _Remesher(V, F, vp, crease, corner, heights, sizing, surface, sections, features, delta)
    for _ in range(iterations):
        rm.collapse(CLEANUP_FRACTION, rounds=40, floor=CLEANUP_MIN_ANGLE, min_batch=0.0)
        rm.split()
        rm.collapse()
        rm.flip()
        rm.smooth()
    for _ in range(POLISH_ROUNDS):  # last slivers: clean-up collapses and flips until none
        rm.split_caps()
        rm.collapse(CLEANUP_FRACTION, rounds=40, floor=CLEANUP_MIN_ANGLE, min_batch=0.0)
        rm.flip()
        if triangle_min_angles(rm.V, rm.F).min() >= POLISH_ANGLE_DEG:
            break
    rm.compact()

    # 5. labels and checks
    out = label_layers(rm.V, rm.F, heights, rm.vp)
    ang = triangle_min_angles(out.vertices, out.faces)
    if ang.min() < MIN_ANGLE_DEG:
        raise GeometryError(
            f"layering failed: a triangle has a {ang.min():.2f}° angle (need ≥ {MIN_ANGLE_DEG}°); "
            "try fewer slices or a larger face budget"
        )
    good = float(np.mean(ang >= 15.0))
    if good < GOOD_SHARE:
        log.warning("layering: only %.1f%% of triangles have all angles ≥ 15°", 100 * good)
    log.info(
        "layering: %d faces, %d layers, %d slices, min angle %.1f°, %.1f%% ≥ 15°",
        len(out.faces),
        out.n_layers,
        len(out.slices),
        ang.min(),
        100 * good,
    )
    return out
