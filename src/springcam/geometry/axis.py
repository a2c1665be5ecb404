"""Spring axis search (paper 4.1, "spring orientation optimization") and the spring frame.

Each candidate direction is scored without a remesh: for a direction d, the pieces of faces
between consecutive slice planes (L+1 slabs along d) are linked through shared edges
(``coarse_layers``), a layer is a connected set of pieces of one slab, layers touching
across a plane are adjacent, and w_l = Σ A_t (n_t · d) / A_total over the faces whose
centroid lies in l. The score is the slope deficit of the optimal segmentation
(``segmentation.solve``: exact, DP for trees, HiGHS otherwise) plus a price per part.
z and −z give the same segmentation, so only the upper hemisphere is searched.

Directions are scored on the mesh handed in (the working copy), not on a further
decimation: the part count is exact for the mesh it is counted on, and a decimation to a
few thousand faces changes it by a median of 2-4 parts per direction (cow, cheburashka),
so the winner among near-ties depended on the triangulation (up to 72° apart between a
mesh and its own subdivision). Undecimated, a mesh, its subdivision and its quadric
working copy choose the same axis.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from springcam.errors import GeometryError, InputError
from springcam.forked import forked_map
from springcam.geometry import segmentation as seg
from springcam.geometry.model import AxisCandidate, AxisChoice, InputMesh, SpringFrame
from springcam.typed import frozen

log = logging.getLogger(__name__)

#: faces directions are scored on at most (the working copy has 40,000: all of them; a
#: bigger mesh, from a large --face-budget, is decimated to this)
SCORING_FACES = 60_000
#: a scoring mesh from this many faces has its directions scored by forked workers (on
#: fewer, starting them costs more than they save; from the queue ``forked_map`` deals,
#: even small ones gain: branch, 1 702 faces, 1.05 → 0.57 s; suzanne, 876, 0.69 → 0.50 s)
FORK_FACES = 500
#: distinct best seeds refined by rings of directions around them: the score has many
#: local minima, and with 3 a mesh and its own subdivision could refine different seeds
#: (bunny: 5 vs 8 parts, 35.7° apart); with 5 the shared meshes, their subdivisions and
#: the working copies of those agree exactly (0.0°, same parts) for 48 more directions
REFINED = 5
#: candidates closer than this (degrees, up to sign) count as the same axis in the report
DISTINCT_DEG = 15.0
#: how many runner-ups AxisChoice keeps
RUNNER_UPS = 4
#: price of each packable part beyond the first, in slope-deficit units (see score_direction)
PART_WEIGHT = 0.02
#: slope bound the deficit is measured against (the default spring a_min)
A_MIN = 0.2


def slab_heights(zmin: float, zmax: float, slices: int) -> np.ndarray:
    """(L,) slice planes ``zmin + (k + ½)·H/L``, as ``layering.slice_heights`` places them
    (strictly inside; the two end caps are half a layer high)."""
    return zmin + (np.arange(slices) + 0.5) * (zmax - zmin) / slices


def canonical(direction) -> np.ndarray:
    """Unit vector in the upper hemisphere (z ≥ 0; on the equator y ≥ 0, then x ≥ 0)."""
    d = np.asarray(direction, dtype=np.float64).reshape(3)
    n = np.linalg.norm(d)
    if not np.isfinite(n) or n == 0:
        raise InputError(f"an axis must be a non-zero finite vector, got {d.tolist()}")
    d = d / n
    for c in (2, 1, 0):
        if abs(d[c]) > 1e-12:
            return d if d[c] > 0 else -d
    return d


_NAMED = {"x": (1.0, 0.0, 0.0), "y": (0.0, 1.0, 0.0), "z": (0.0, 0.0, 1.0)}


def parse_axis(value) -> np.ndarray:
    """A unit axis from "x,y,z" text, a name ("x", "-y", "+z") or a sequence of 3 numbers."""
    if isinstance(value, str):
        text = value.strip().lower().replace(" ", "")
        sign = -1.0 if text.startswith("-") else 1.0
        name = text.lstrip("+-")
        if name in _NAMED:
            return sign * np.array(_NAMED[name])
        try:
            value = [float(t) for t in text.split(",")]
        except ValueError:
            raise InputError(
                f"cannot read axis {value!r}: expected three numbers 'x,y,z' (e.g. 0,0,1) or x, y, z"
            ) from None
    try:
        a = np.asarray(value, dtype=np.float64).ravel()
    except (TypeError, ValueError):
        raise InputError(f"cannot read axis {value!r}: expected three numbers") from None
    if a.shape != (3,) or not np.isfinite(a).all() or np.linalg.norm(a) == 0:
        raise InputError(f"an axis must be three finite numbers, not all zero; got {value!r}")
    return a / np.linalg.norm(a)


def fibonacci_hemisphere(n: int) -> np.ndarray:
    """(n, 3) nearly uniform unit directions over the upper hemisphere (z > 0)."""
    i = np.arange(n) + 0.5
    z = 1.0 - i / n  # uniform in z on (0, 1] ↔ uniform area on the hemisphere
    r = np.sqrt(np.clip(1.0 - z * z, 0.0, None))
    phi = i * np.pi * (3.0 - np.sqrt(5.0))
    return np.column_stack([r * np.cos(phi), r * np.sin(phi), z])


def rotation_to_z(axis) -> np.ndarray:
    """(3, 3) proper rotation taking the unit vector ``axis`` to +z (the smallest one)."""
    a = np.asarray(axis, dtype=np.float64)
    a = a / np.linalg.norm(a)
    z = np.array([0.0, 0.0, 1.0])
    v = np.cross(a, z)
    s = np.linalg.norm(v)
    c = float(a @ z)
    if s < 1e-12:
        return np.eye(3) if c > 0 else np.diag([1.0, -1.0, -1.0])
    k = np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])
    return np.eye(3) + k + k @ k * ((1.0 - c) / (s * s))


def spring_frame(mesh: InputMesh, axis, *, height_mm: float = 200.0) -> SpringFrame:
    """Frame that maps ``axis`` to +z, scales the extent along it to ``height_mm`` and puts the
    bottom at z = 0 with the bounding box centred on the z axis."""
    try:
        height = float(height_mm)
    except (TypeError, ValueError):
        raise InputError(f"height must be a number of millimetres, got {height_mm!r}") from None
    if not np.isfinite(height) or height <= 0:
        raise InputError(f"height must be > 0 mm, got {height_mm!r}")
    a = np.asarray(axis, dtype=np.float64).reshape(3)
    if not np.isfinite(a).all() or np.linalg.norm(a) == 0:
        raise InputError(f"an axis must be a non-zero finite vector, got {a.tolist()}")
    a = a / np.linalg.norm(a)
    rot = rotation_to_z(a)
    p = np.asarray(mesh.vertices) @ rot.T
    lo, hi = p.min(axis=0), p.max(axis=0)
    extent = float(hi[2] - lo[2])
    if not extent > 0:
        raise GeometryError("the mesh has no extent along the chosen axis; choose another axis")
    scale = height / extent
    centre = 0.5 * (lo + hi)
    offset = -scale * np.array([centre[0], centre[1], lo[2]])
    return SpringFrame(axis=a, rotation=rot, scale=scale, offset=offset)


# --------------------------------------------------------------------------- scoring


@dataclass(frozen=True)
class ScoringMesh:
    """The (decimated) mesh the axis search scores directions on.

    vertices : (n, 3); faces : (m, 3); cross : (m, 3) = 2 A_t n_t; centroids : (m, 3);
    adjacency : (p, 2) faces sharing an edge; adjacency_edges : (p, 2) that edge's vertices;
    total_area : Σ A_t
    """

    vertices: np.ndarray
    faces: np.ndarray
    cross: np.ndarray
    centroids: np.ndarray
    adjacency: np.ndarray
    adjacency_edges: np.ndarray
    total_area: float
    decimated_from: int


def scoring_mesh(vertices, faces, *, max_faces: int = SCORING_FACES) -> ScoringMesh:
    """Decimate (if bigger than ``max_faces``: quadric, as the working copy) and precompute
    what scoring a direction needs. Scoring needs no repair: only faces and their edges."""
    import trimesh

    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    n_in = len(f)
    if n_in > max_faces:
        from springcam.geometry.intake import _simplify, compact

        try:
            dv, df = compact(*_simplify(v, f, int(max_faces)))
            if len(df) >= 4:
                v, f = dv, df
        except Exception as exc:  # decimation only saves time
            log.warning("decimation failed (%s); scoring %d faces (slower)", exc, n_in)
    cross = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    area = 0.5 * np.linalg.norm(cross, axis=1)
    adjacency, edges = trimesh.graph.face_adjacency(faces=f, return_edges=True)
    return ScoringMesh(
        vertices=frozen(v),
        faces=frozen(f),
        cross=frozen(cross),
        centroids=frozen(v[f].mean(axis=1)),
        adjacency=frozen(np.asarray(adjacency, dtype=np.int64).reshape(-1, 2)),
        adjacency_edges=frozen(np.asarray(edges, dtype=np.int64).reshape(-1, 2)),
        total_area=float(area.sum()),
        decimated_from=n_in,
    )


@dataclass(frozen=True)
class CoarseLayers:
    """Layers of a direction found without a remesh (see ``coarse_layers``).

    face_layer : (m,) layer holding each face's centroid; layer_slab : (nl,);
    pairs : (p, 2) adjacent layers, lower first; weights : (nl,) segmentation weights (end
    caps left out); cap_credit : the end caps' Σ A|n_z| / A_total. A face's weight is
    shared among the slabs it spans by its exact area in each (``_area_below``), so that
    the weights are the surface's, whatever its triangulation.
    """

    face_layer: np.ndarray
    layer_slab: np.ndarray
    pairs: np.ndarray
    weights: np.ndarray
    cap_credit: float
    cap: np.ndarray  # (m,) bool, faces on the bottom/top plane (not wound)
    # the pieces of faces in slabs: (k,) face, layer and the share of the face's area
    node_face: np.ndarray
    node_layer: np.ndarray
    node_share: np.ndarray


def _slab_of(h, lo: float, hi: float, slices: int) -> np.ndarray:
    """Slab index of heights ``h``: how many of ``slab_heights(lo, hi, slices)`` lie below
    (``np.searchsorted`` of those planes, in closed form: the planes are evenly spaced)."""
    step = (hi - lo) / slices if hi > lo else 1.0
    k = np.ceil((h - lo) / step - 0.5)
    return np.clip(k, 0, slices).astype(np.int64)


def _area_below(x, lo, mid, hi):
    """Share of a flat triangle's area below height ``x``, its vertices at heights lo ≤ mid
    ≤ hi: its cross-section grows linearly from lo to mid and shrinks to hi, so the share is
    the triangular distribution's CDF (a horizontal triangle: all of it above lo)."""
    span = hi - lo
    flat = span <= 0
    span = np.where(flat, 1.0, span)
    x = np.clip(x, lo, hi)
    up = (x - lo) ** 2 / (span * np.where(mid > lo, mid - lo, 1.0))
    down = 1.0 - (hi - x) ** 2 / (span * np.where(hi > mid, hi - mid, 1.0))
    out = np.where(x <= mid, np.where(mid > lo, up, 0.0), np.where(hi > mid, down, 1.0))
    return np.where(flat, (x >= hi).astype(float), np.clip(out, 0.0, 1.0))


def _spans(lo, hi):
    """Expand integer ranges [lo, hi] (inclusive): (owner index, value) of every member."""
    count = hi - lo + 1
    owner = np.repeat(np.arange(len(lo)), count)
    first = np.repeat(np.cumsum(count) - count, count)
    return owner, lo[owner] + np.arange(len(owner)) - first


def coarse_layers(sm: ScoringMesh, direction, *, slices: int) -> CoarseLayers:
    """Layers, their adjacency and their weights for one direction (unit vector).

    Topologically exact without cutting faces: the piece of face t in slab s is a node
    when t's height range reaches s; pieces of two faces in slab s are connected when
    their shared edge reaches s, and the pieces of one face in slabs s and s+1 touch
    across plane s (an adjacency of their layers). Each face's weight A_t (n_t · d) goes
    to the piece holding its centroid.
    """
    from scipy.sparse import csr_matrix
    from scipy.sparse.csgraph import connected_components

    d = np.asarray(direction, dtype=np.float64)
    hv = sm.vertices @ d
    lo, hi = float(hv.min()), float(hv.max())
    vslab = _slab_of(hv, lo, hi, slices)
    a, b, c = vslab[sm.faces[:, 0]], vslab[sm.faces[:, 1]], vslab[sm.faces[:, 2]]
    f_lo = np.minimum(np.minimum(a, b), c)
    f_hi = np.maximum(np.maximum(a, b), c)
    count = f_hi - f_lo + 1
    base = np.cumsum(count) - count  # node id of (face, f_lo[face])
    n_nodes = int(count.sum())
    node_slab = np.repeat(f_lo, count) + np.arange(n_nodes) - np.repeat(base, count)

    # same-slab links between pieces of adjacent faces, through their shared edge
    ea, eb = vslab[sm.adjacency_edges[:, 0]], vslab[sm.adjacency_edges[:, 1]]
    e_owner, e_slab = _spans(np.minimum(ea, eb), np.maximum(ea, eb))
    fa, fb = sm.adjacency[e_owner, 0], sm.adjacency[e_owner, 1]
    na, nb = base[fa] + e_slab - f_lo[fa], base[fb] + e_slab - f_lo[fb]
    # links between the pieces of one face in consecutive slabs
    multi = np.nonzero(count > 1)[0]
    c_owner, c_slab = _spans(f_lo[multi], f_hi[multi] - 1)
    ca = base[multi[c_owner]] + c_slab - f_lo[multi[c_owner]]
    graph = csr_matrix((np.ones(len(na), dtype=np.int8), (na, nb)), shape=(n_nodes, n_nodes))
    n_layers, label = connected_components(graph, directed=False)
    layer_slab = np.zeros(n_layers, dtype=np.int64)
    layer_slab[label] = node_slab
    lo_l, hi_l = label[ca], label[ca + 1]
    keep = lo_l != hi_l
    key = np.unique(lo_l[keep] * n_layers + hi_l[keep])
    pairs = np.column_stack([key // n_layers, key % n_layers])

    cslab = np.clip(_slab_of(sm.centroids @ d, lo, hi, slices), f_lo, f_hi)
    face_layer = label[base + cslab - f_lo]
    az = 0.5 * (sm.cross @ d)
    tol = seg.CAP_REL * max(hi - lo, 1e-300)
    h0, h1, h2 = hv[sm.faces[:, 0]], hv[sm.faces[:, 1]], hv[sm.faces[:, 2]]
    fh_lo = np.minimum(np.minimum(h0, h1), h2)
    fh_hi = np.maximum(np.maximum(h0, h1), h2)
    fh_mid = h0 + h1 + h2 - fh_lo - fh_hi
    cap = (fh_hi <= lo + tol) | (fh_lo >= hi - tol)
    # each face's piece in each slab it spans gets its share of the face's area
    node_face = np.repeat(np.arange(len(count)), count)
    if len(multi):
        planes = slab_heights(lo, hi, slices)
        below = np.concatenate([[-np.inf], planes])[node_slab]  # slab s: planes s-1 .. s
        above = np.concatenate([planes, [np.inf]])[node_slab]
        args = (fh_lo[node_face], fh_mid[node_face], fh_hi[node_face])
        share = _area_below(above, *args) - _area_below(below, *args)
    else:
        share = np.ones(n_nodes)
    total = sm.total_area or 1.0
    node_w = np.where(cap, 0.0, az)[node_face] * share
    weights = np.bincount(label, weights=node_w, minlength=n_layers) / total
    return CoarseLayers(
        face_layer=face_layer.astype(np.int64),
        layer_slab=layer_slab,
        pairs=pairs.astype(np.int64),
        weights=weights,
        cap_credit=float(np.abs(az[cap]).sum() / total),
        cap=cap,
        node_face=node_face,
        node_layer=label.astype(np.int64),
        node_share=share,
    )


def score_direction(
    sm: ScoringMesh, direction, *, slices: int = 30, cones: int = 4,
    part_weight: float = PART_WEIGHT, a_min: float = A_MIN,
) -> AxisCandidate:
    """Score of one direction (lower is better): slope deficit plus a price per extra part.

    The segmentation is the paper's (minimum mismatch for ≤ K cones). The paper then ranks
    directions by that mismatch, which favours the direction in which a shape is thinnest
    (a vase lying down or tilted, a cow on its side): more of the surface faces up or down,
    but the faces that point against their cone must be turned over, which deforms the
    shape most (bundled vase: 27 mm max deviation on the mismatch-best axis, 1.6 mm
    upright), and the slices break into branches, each a spring of its own. So a direction
    is scored by ``slope_deficit`` plus ``part_weight`` per packable part beyond the first.
    """
    d = canonical(direction)
    layers = coarse_layers(sm, d, slices=slices)
    n = len(layers.weights)
    forced = seg.forced_orientation(n, layers.pairs, layers.face_layer, layers.cap)
    f, mismatch, switches, _ = seg.solve_oriented(layers.weights, layers.pairs, cones=cones,
                                                  forced=forced)
    parts = seg.parts_lower_bound(f, seg.branches(len(layers.weights), layers.pairs))
    mismatch = float(mismatch - layers.cap_credit)
    return AxisCandidate(
        axis=d,
        mismatch=mismatch,
        switches=int(switches),
        parts=int(parts),
        score=slope_deficit(sm, d, layers, f, a_min=a_min) + float(part_weight) * (parts - 1),
    )


def slope_deficit(sm: ScoringMesh, direction, layers: CoarseLayers, f, *, a_min: float) -> float:
    """Σ_t A_t·max(0, a_min − f_t n_t·d) / A: how far the faces must tilt to become packable.

    A better predictor of the shape optimiser's deformation than the mismatch: a steep wall
    (n·d ≈ 0) needs a small tilt to reach a_min, a face pointing against its layer's f must
    be turned over, which moves it far. End caps carry no winding and cost nothing.
    """
    area2 = np.linalg.norm(sm.cross, axis=1)
    nz = (sm.cross @ np.asarray(direction, float)) / np.where(area2 > 0, area2, 1.0)
    t = layers.node_face  # each piece of a face with its own layer's f
    short = np.maximum(0.0, float(a_min) - np.asarray(f)[layers.node_layer] * nz[t])
    short[layers.cap[t]] = 0.0
    return float((0.5 * area2[t] * layers.node_share * short).sum() / (sm.total_area or 1.0))


def _key(c: AxisCandidate):
    return (round(c.score, 9), c.parts, c.switches, -float(c.axis[2]))


def _ring(center, radius: float, count: int) -> np.ndarray:
    """``count`` unit directions at angle ``radius`` (rad) around ``center``."""
    c = np.asarray(center, dtype=np.float64)
    helper = np.array([1.0, 0.0, 0.0]) if abs(c[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    u = np.cross(c, helper)
    u /= np.linalg.norm(u)
    w = np.cross(c, u)
    t = 2 * np.pi * np.arange(count) / count
    dirs = np.cos(radius) * c + np.sin(radius) * (np.cos(t)[:, None] * u + np.sin(t)[:, None] * w)
    return dirs / np.linalg.norm(dirs, axis=1, keepdims=True)


def _distinct(cands, count: int, min_deg: float) -> list[AxisCandidate]:
    cos_min = np.cos(np.radians(min_deg))
    out: list[AxisCandidate] = []
    for c in sorted(cands, key=_key):
        if all(abs(float(c.axis @ o.axis)) < cos_min for o in out):
            out.append(c)
            if len(out) == count:
                break
    return out


def principal_axes(vertices, faces) -> np.ndarray:
    """(3, 3) rows: the surface's principal directions (area-weighted, so that they do not
    depend on how the surface is triangulated), largest spread first."""
    v, f = np.asarray(vertices, float), np.asarray(faces, np.int64)
    tri = v[f]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    w = area / max(float(area.sum()), 1e-300)
    c = tri.mean(axis=1)
    mean = w @ c
    # second moment of each triangle about the mean (vertices + centroid rule, exact)
    d = tri - mean
    cov = np.einsum("m,mki,mkj->ij", w, d, d) / 12.0 + 0.75 * np.einsum(
        "m,mi,mj->ij", w, c - mean, c - mean)
    vals, vecs = np.linalg.eigh(cov)
    return vecs[:, np.argsort(vals)[::-1]].T


def search_axis(
    mesh: InputMesh,
    *,
    cones: int = 4,
    slices: int = 30,
    directions: int = 128,
    refine: bool = True,
    part_weight: float = PART_WEIGHT,
) -> AxisChoice:
    """Find the spring axis with the smallest score (``score_direction``).

    Tries ``directions`` Fibonacci directions over the upper hemisphere plus the input's
    coordinate axes and principal axes, then (``refine``) searches small rings of
    directions around the ``REFINED`` best. Returns the best and up to ``RUNNER_UPS``
    distinct runner-ups (best first).
    """
    if int(directions) < 1:
        raise InputError(f"directions must be ≥ 1, got {directions}")
    if int(slices) < 1:
        raise InputError(f"slices must be ≥ 1, got {slices}")
    seg._budget(cones)
    sm = scoring_mesh(mesh.vertices, mesh.faces, max_faces=SCORING_FACES)

    def scores(dirs) -> list[AxisCandidate]:
        # every direction of a batch at once, on the machine's cores for a big mesh
        dirs = np.asarray(dirs, dtype=np.float64).reshape(-1, 3)

        def one(i):
            return score_direction(sm, dirs[i], slices=slices, cones=cones,
                                   part_weight=part_weight)

        if len(sm.faces) < FORK_FACES:
            return [one(i) for i in range(len(dirs))]
        return forked_map(one, len(dirs))

    seeds = np.vstack([fibonacci_hemisphere(int(directions)), np.eye(3),
                       principal_axes(sm.vertices, sm.faces)])
    tried = scores(seeds)
    if refine:
        # each start walks its own rings: all starts' rings of one radius form one batch,
        # and ``tried`` keeps the order of walking them one start after the other
        spacing = float(np.sqrt(2 * np.pi / max(int(directions), 1)))
        bests = _distinct(tried, REFINED, np.degrees(spacing))
        walked = [[] for _ in bests]
        for radius in (0.5 * spacing, 0.25 * spacing, 0.125 * spacing):
            got = scores([_ring(b.axis, radius, 8) for b in bests])
            for k in range(len(bests)):
                ring = got[8 * k:8 * (k + 1)]
                walked[k].extend(ring)
                top = min(ring, key=_key)
                if _key(top) < _key(bests[k]):
                    bests[k] = top
        for ring in walked:
            tried.extend(ring)
    ranked = _distinct(tried, 1 + RUNNER_UPS, DISTINCT_DEG)
    log.info(
        "axis search: %d directions on %d faces, best %s mismatch %.4f",
        len(tried),
        len(sm.faces),
        np.round(ranked[0].axis, 4).tolist(),
        ranked[0].mismatch,
    )
    return AxisChoice(best=ranked[0], runner_ups=tuple(ranked[1:]), directions_tried=len(tried),
                      scored_faces=int(len(sm.faces)), searched_faces=int(len(mesh.faces)))
