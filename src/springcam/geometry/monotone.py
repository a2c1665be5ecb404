"""Monotone heights between slices: no spurious bumps inside a layer.

The remesher leaves vertices between the slice planes where the input asks for them. Where
such a vertex is *critical* — a local minimum, maximum or saddle of z inside its layer (a
dent or a small bump thinner than a layer) — every path across the layer goes up and down,
and with f·n_z ≥ a_min each of those rises and falls needs its own horizontal run
(≥ a_min·|Δz|/√(1 − a_min²)). Where the layer is narrow (the tip of a nose, a pinched
loop) the sum no longer fits and the shape optimisation stalls with a cluster of folded
faces (cheburashka at K = 4: 17 faces in one layer, IPOPT at its iteration limit).

The shape cannot keep such sub-layer detail anyway (the windings are h ≈ 2 layers apart),
so in every layer that has slices on both sides and a critical vertex between them, the z of
its between-slice vertices is replaced by the discrete harmonic interpolation (uniform
weights) of the slice heights around it. A harmonic function has no interior extrema
(maximum principle), so the dents and bumps go, while the saddles a branching layer needs
stay. Slice vertices keep their z exactly; caps (a layer with slices on one side only) keep
theirs: a dome needs its top. Vertices connected to one plane only (a tent on a slice) would
fall onto the plane; they keep their own z.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.sparse.linalg import spsolve

from springcam.geometry.model import LayeredMesh

#: a harmonic height closer than this fraction of the layer to a plane means "held by that
#: plane only": the vertex keeps its own z
PLANE_CLEARANCE = 1e-3


def critical_vertices(vertices, faces, candidates) -> np.ndarray:
    """(n,) bool: ``candidates`` whose z is not regular in their one-ring.

    A vertex is regular when its ring splits into one arc above and one arc below it (two
    sign changes of z − z_v around it); minima, maxima and saddles are critical. Equal
    heights are ordered by vertex index (simulation of simplicity), so a row of vertices at
    one height — a structured band — is regular.
    """
    z = np.asarray(vertices, float)[:, 2]
    f = np.asarray(faces, np.int64)
    n = len(z)
    a, b, c = f.ravel(), np.roll(f, -1, axis=1).ravel(), np.roll(f, -2, axis=1).ravel()

    def above(j):
        return (z[j] > z[a]) | ((z[j] == z[a]) & (j > a))

    changes = np.bincount(a, weights=(above(b) != above(c)), minlength=n)
    return np.asarray(candidates, bool) & (changes != 2)


def _two_sided_layers(layered: LayeredMesh) -> np.ndarray:
    lower = np.zeros(layered.n_layers, bool)
    upper = np.zeros(layered.n_layers, bool)
    for s in layered.slices:
        if s.above >= 0:
            lower[s.above] = True
        if s.below >= 0:
            upper[s.below] = True
    return lower & upper


def _uniform_laplacian(faces, n) -> sp.csr_matrix:
    e = np.vstack([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    e = np.unique(np.sort(e, axis=1), axis=0)
    w = sp.coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n, n))
    w = (w + w.T).tocsr()
    return (sp.diags(np.asarray(w.sum(axis=1)).ravel()) - w).tocsr()


def monotone_heights(layered: LayeredMesh) -> tuple[np.ndarray, np.ndarray]:
    """Heights with no critical between-slice vertex in two-sided layers.

    Returns ``(z (n,), layers (k,))``: the new z of every vertex (slice vertices and all
    other layers unchanged) and the ids of the layers whose heights were re-spread.
    """
    v, f = layered.vertices, layered.faces
    n = len(v)
    z = np.array(v[:, 2], float)
    between = layered.vertex_plane < 0
    vertex_layer = np.full(n, -1, np.int64)
    vertex_layer[f.ravel()] = np.repeat(layered.face_layer, 3)  # unique for between-slice ones
    crit = critical_vertices(v, f, between)
    target = np.zeros(layered.n_layers, bool)
    target[vertex_layer[crit]] = True
    target &= _two_sided_layers(layered)
    free = between & target[np.maximum(vertex_layer, 0)]
    if not free.any():
        return z, np.zeros(0, np.int64)
    lap = _uniform_laplacian(f, n)
    heights = layered.heights
    for _ in range(8):  # each round releases the vertices held by one plane only
        solved = np.nonzero(free)[0]
        if not len(solved):
            return z, np.zeros(0, np.int64)
        held = np.nonzero(~free)[0]
        zh = spsolve(lap[solved][:, solved].tocsc(), -(lap[solved][:, held] @ z[held]))
        slab = layered.layer_slab[vertex_layer[solved]]
        lo, hi = heights[slab - 1], heights[slab]
        gap = PLANE_CLEARANCE * (hi - lo)
        stuck = (zh - lo < gap) | (hi - zh < gap)
        if not stuck.any():
            z[solved] = zh
            return z, np.nonzero(target)[0]
        free[solved[stuck]] = False
    return z, np.zeros(0, np.int64)  # pathological nesting of one-plane clusters: keep z
