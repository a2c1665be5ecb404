"""Layer orientation: choose f_l ∈ {−1, +1} per layer with at most K−1 switches (paper 4.1).

The problem (paper eq. 1-2) is a pure binary linear program::

    min_f  −Σ_l f_l w_l        w_l = Σ_{t∈l} A_t n_t^z / A_total
    s.t.   #{(a, b) ∈ pairs : f_a ≠ f_b} ≤ K − 1

``segment_graph`` solves it for any layer graph with HiGHS (highspy); ``segment_chain`` is an
exact O(L·K) dynamic programme for chains and ``segment_tree`` an exact O(L·K²) one for
forests (layer graphs of genus-0 shapes are trees), used as fast paths and as cross-checks.
Ties are broken towards fewer switches, then towards f = +1.

*Caps.* A layer with a slice below it and none above (the top of a dome, of a horn) closes
the surface: its projection covers the area its slice loop encloses, counted positively, so
its faces cannot all face down — f = −1 there is infeasible for any x, y move, however small
its weight. Likewise a layer with a slice above and none below needs f = −1. These layers
are forced (``forced_orientation``, by a weight larger than all others together); when K − 1
switches cannot satisfy every one of them, K is raised to the smallest K that can
(``solve_oriented``), with a warning — the shape optimisation would fail otherwise. Layers
holding end-cap faces (below) are not forced: a flat base may carry faces either way.

*End caps.* Faces lying on the bottom or top plane of the shape (a flat base, a flat top)
carry no winding: a spring starts and ends on their rim. They are left out of the weights
and count as matched (their |A n_z| is credited to the mismatch whatever f their layer
gets), so a truncated cone is one part, not two. ``end_cap_faces`` says which faces these
are (``Segmentation.end_caps``); the shape optimisation must not put a slope constraint on
them (moving x, y cannot tilt a horizontal face).
"""

from __future__ import annotations

import logging
import os
import sys
from collections import deque

import numpy as np

from springcam.errors import InputError, SolverError
from springcam.geometry.model import LayeredMesh, Segmentation
from springcam.geometry.regions import loop_signs

log = logging.getLogger(__name__)

#: cost of one switch added to the mismatch to break ties towards fewer switches
TIE_EPS = 1e-9
#: relative height tolerance for a face to lie on the bottom/top plane (end caps)
CAP_REL = 1e-6

_NEG = -np.inf


def _budget(cones) -> int:
    try:
        k = int(cones)
    except (TypeError, ValueError):
        raise InputError(f"cones must be a whole number ≥ 1, got {cones!r}") from None
    if k < 1 or k != cones:
        raise InputError(f"cones must be a whole number ≥ 1, got {cones!r}")
    return k - 1


def _mismatch(f, weights) -> float:
    return float(-np.dot(f, weights))


def count_switches(f, pairs) -> int:
    """Number of pairs (a, b) with f_a ≠ f_b. f : (nl,) ±1, pairs : (p, 2) int."""
    pairs = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
    f = np.asarray(f)
    return int(np.count_nonzero(f[pairs[:, 0]] != f[pairs[:, 1]]))


# --------------------------------------------------------------------------- chains


def segment_chain(weights, *, cones: int) -> tuple[np.ndarray, float, int]:
    """Exact DP for a chain of layers (layer i adjacent to i+1).

    weights : (nl,) float, Σ A n_z per layer / A_total, bottom to top
    Returns f (nl,) int ±1, mismatch −Σ f w, switches.
    """
    w = np.asarray(weights, dtype=np.float64).ravel()
    budget = _budget(cones)
    n = w.size
    if n == 0:
        return np.zeros(0, dtype=np.int64), 0.0, 0
    nb = budget + 1
    sign = np.array([1.0, -1.0])  # state 0 ↔ f = +1, state 1 ↔ f = −1
    # best[s, c]: max Σ f w − ε·switches over layers 0..i, layer i in state s, c switches
    best = np.full((2, nb), _NEG)
    best[:, 0] = sign * w[0]
    came = np.zeros((n, 2, nb), dtype=np.int8)  # previous state
    for i in range(1, n):
        stay = best
        move = np.full((2, nb), _NEG)
        move[:, 1:] = best[::-1, :-1] - TIE_EPS
        came[i] = np.where(move > stay, 1, 0)
        best = np.maximum(stay, move) + (sign * w[i])[:, None]
    s, c = np.unravel_index(int(np.argmax(best)), best.shape)
    states = np.empty(n, dtype=np.int64)
    for i in range(n - 1, -1, -1):
        states[i] = s
        if i and came[i, s, c]:
            s, c = 1 - s, c - 1
    f = np.where(states == 0, 1, -1).astype(np.int64)
    return f, _mismatch(f, w), int(np.count_nonzero(np.diff(f)))


# --------------------------------------------------------------------------- forests


_MAXPLUS_INDEX: dict[int, np.ndarray] = {}


def _maxplus_index(nb: int) -> np.ndarray:
    """(nb, nb) flat indices into an (nb+1)·nb table: [k, i] → (i, k−i), or the −inf slot."""
    idx = _MAXPLUS_INDEX.get(nb)
    if idx is None:
        k, i = np.meshgrid(np.arange(nb), np.arange(nb), indexing="ij")
        idx = np.where(i <= k, i * nb + (k - i), nb * nb)
        _MAXPLUS_INDEX[nb] = idx
    return idx


def _maxplus(a, b, nb):
    """Max-plus convolution per row: c[s, k] = max_{i+j=k} a[s, i] + b[s, j] for k < nb.

    a, b : (2, nb). Returns c (2, nb) and the argmax i (2, nb).
    """
    table = np.full((2, nb * nb + 1), _NEG)
    table[:, :-1] = (a[:, :, None] + b[:, None, :]).reshape(2, -1)
    vals = table[:, _maxplus_index(nb)]  # (2, nb, nb): [s, k, i]
    arg = vals.argmax(axis=2)
    return vals.max(axis=2), arg


def _adjacency(n, pairs):
    nbrs = [[] for _ in range(n)]
    for a, b in pairs:
        nbrs[a].append(b)
        nbrs[b].append(a)
    return nbrs


def segment_tree(weights, pairs, *, cones: int) -> tuple[np.ndarray, float, int]:
    """Exact DP for a forest layer graph (no cycles), O(nl·K²).

    weights : (nl,) float; pairs : (p, 2) int, adjacent layers (a forest)
    Raises ValueError if the graph has a cycle.
    """
    w = np.asarray(weights, dtype=np.float64).ravel()
    budget = _budget(cones)
    n = w.size
    pairs = _unique_pairs(pairs, n)
    if n == 0:
        return np.zeros(0, dtype=np.int64), 0.0, 0
    nb = budget + 1
    nbrs = _adjacency(n, pairs)
    sign = np.array([1.0, -1.0])

    parent = np.full(n, -1, dtype=np.int64)
    seen = np.zeros(n, dtype=bool)
    order: list[int] = []
    roots: list[int] = []
    for r in range(n):
        if seen[r]:
            continue
        roots.append(r)
        seen[r] = True
        queue = deque([r])
        while queue:
            v = queue.popleft()
            order.append(v)
            for u in nbrs[v]:
                if u == parent[v]:
                    continue
                if seen[u]:
                    raise ValueError("layer graph has a cycle")
                seen[u] = True
                parent[u] = v
                queue.append(u)

    dp = [None] * n  # dp[v]: (2, nb) best value in v's subtree, v in state s, c switches
    merges: list[list] = [[] for _ in range(n)]  # per v: (child, argtables) in merge order
    for v in reversed(order):
        table = np.full((2, nb), _NEG)
        table[:, 0] = sign * w[v]
        for u in nbrs[v]:
            if u == parent[v]:
                continue
            du = dp[u]
            # child contribution given parent state s, using c' switches incl. the edge
            flip = np.full((2, nb), _NEG)
            flip[:, 1:] = du[::-1, :-1] - TIE_EPS
            g = np.maximum(du, flip)
            g_state = np.where(flip > du, 1, 0)  # 1: child in the other state
            table, args = _maxplus(table, g, nb)
            merges[v].append((u, args, g_state))
        dp[v] = table

    # combine components
    total = np.full(nb, _NEG)
    total[0] = 0.0
    comp_args = []
    for r in roots:
        best_r = dp[r].max(axis=0)
        state_r = dp[r].argmax(axis=0)
        conv, arg = _maxplus(np.vstack([total, total]), np.vstack([best_r, best_r]), nb)
        comp_args.append((r, arg[0], state_r))
        total = conv[0]

    states = np.zeros(n, dtype=np.int64)
    c = int(np.argmax(total))
    stack = []
    for r, arg, state_r in reversed(comp_args):
        c_before = int(arg[c])
        c_r = c - c_before
        stack.append((r, int(state_r[c_r]), c_r))
        c = c_before
    while stack:
        v, s, c = stack.pop()
        states[v] = s
        for u, args, g_state in reversed(merges[v]):
            c_before = int(args[s, c])
            c_child = c - c_before
            flipped = int(g_state[s, c_child])
            s_child = 1 - s if flipped else s
            stack.append((u, s_child, c_child - flipped))
            c = c_before
    f = np.where(states == 0, 1, -1).astype(np.int64)
    return f, _mismatch(f, w), count_switches(f, pairs)


#: a layer graph with at most this many independent cycles (a handle, a knot: one) is solved
#: by ``segment_cyclic``, up to 4^this tree DPs of about 1.5 ms each; more go to HiGHS
#: (0.16-0.25 s a solve: 23 of an axis search's 26 s on a trefoil knot)
CYCLIC_MAX = 3


def _spanning_forest(n: int, pairs) -> tuple[np.ndarray, np.ndarray]:
    """(tree pairs, the other pairs): a spanning forest of the graph and the edges that
    close its cycles."""
    root = np.arange(n)

    def find(a: int) -> int:
        while root[a] != a:
            root[a] = root[root[a]]
            a = root[a]
        return a

    tree = np.zeros(len(pairs), bool)
    for i, (a, b) in enumerate(pairs):
        ra, rb = find(int(a)), find(int(b))
        if ra != rb:
            root[ra] = rb
            tree[i] = True
    return pairs[tree], pairs[~tree]


def segment_cyclic(weights, pairs, *, cones: int) -> tuple[np.ndarray, float, int]:
    """Exact segmentation of a layer graph with few cycles: ``segment_tree`` on a spanning
    forest, once for every orientation of the ends of the edges left out (each held by a
    weight larger than all others together), with their switches taken off the budget;
    the best of those. Same optimum as ``segment_graph``; ties towards fewer switches, then
    towards more layers at f = +1."""
    w = np.asarray(weights, dtype=np.float64).ravel()
    budget = _budget(cones)
    n = w.size
    pairs = _unique_pairs(pairs, n)
    tree, rest = _spanning_forest(n, pairs)
    ends = np.unique(rest.ravel())
    if len(rest) > CYCLIC_MAX:
        raise ValueError(f"layer graph has {len(rest)} independent cycles")
    big = 2.0 * (1.0 + float(np.abs(w).sum()))
    best, key = None, None
    for bits in range(1 << len(ends)):
        held = np.where((bits >> np.arange(len(ends))) & 1, -1, 1)
        val = dict(zip(ends.tolist(), held.tolist(), strict=True))
        cut = sum(val[int(a)] != val[int(b)] for a, b in rest)
        if cut > budget:
            continue
        wh = w.copy()
        wh[ends] += big * held
        f, _, _ = segment_tree(wh, tree, cones=budget - cut + 1)
        if not np.array_equal(f[ends], held):
            continue  # the tree's budget cannot hold these ends
        mismatch, switches = _mismatch(f, w), count_switches(f, pairs)
        k = (mismatch + TIE_EPS * switches, -int(np.sum(f > 0)))
        if key is None or k[0] < key[0] - 1e-12 or (abs(k[0] - key[0]) <= 1e-12 and k[1] < key[1]):
            best, key = (f, mismatch, switches), k
    return best


# --------------------------------------------------------------------------- graphs (HiGHS)

_highs_banner_done = False


def _new_highs():
    """A silent highspy.Highs (its first construction prints a banner on C stdout)."""
    global _highs_banner_done
    import highspy

    if _highs_banner_done:
        h = highspy.Highs()
    else:
        import ctypes

        sys.stdout.flush()
        saved, null = os.dup(1), os.open(os.devnull, os.O_WRONLY)
        try:
            os.dup2(null, 1)
            h = highspy.Highs()
            h.setOptionValue("output_flag", False)
            try:
                ctypes.CDLL(None).fflush(None)
            except (OSError, AttributeError):  # pragma: no cover - non-POSIX libc
                pass
        finally:
            os.dup2(saved, 1)
            os.close(saved)
            os.close(null)
        _highs_banner_done = True
    h.setOptionValue("output_flag", False)
    h.setOptionValue("mip_rel_gap", 0.0)
    h.setOptionValue("mip_abs_gap", 1e-12)
    # HiGHS 1.16's MIP presolve returns a wrong "optimal" point on some of these models when
    # the switch costs are tiny (seen on an 8-layer cyclic graph); the models are small, so
    # solve them without presolve.
    h.setOptionValue("presolve", "off")
    return h


def segment_graph(weights, pairs, *, cones: int) -> tuple[np.ndarray, float, int]:
    """Exact segmentation of any layer graph as a binary program solved by HiGHS.

    x_l ∈ {0, 1} (f = 2x − 1), s_p ∈ {0, 1} with s_p ≥ |x_a − x_b|, Σ s_p ≤ K − 1;
    minimise −Σ 2 w_l x_l + ε Σ s_p.

    weights : (nl,) float; pairs : (p, 2) int
    Returns f (nl,) int ±1, mismatch, switches.
    """
    import highspy

    w = np.asarray(weights, dtype=np.float64).ravel()
    budget = _budget(cones)
    n = w.size
    pairs = _unique_pairs(pairs, n)
    p = len(pairs)
    if n == 0:
        return np.zeros(0, dtype=np.int64), 0.0, 0
    inf = highspy.kHighsInf
    lp = highspy.HighsLp()
    lp.num_col_ = n + p
    lp.num_row_ = 2 * p + 1
    lp.col_cost_ = np.concatenate([-2.0 * w, np.full(p, TIE_EPS)])
    lp.col_lower_ = np.zeros(n + p)
    lp.col_upper_ = np.ones(n + p)
    # rows: s_p − x_a + x_b ≥ 0 ; s_p + x_a − x_b ≥ 0 ; Σ s_p ≤ budget
    a, b = pairs[:, 0], pairs[:, 1]
    s = n + np.arange(p)
    idx = np.concatenate([np.column_stack([s, a, b]).ravel(), np.column_stack([s, a, b]).ravel(), s])
    val = np.concatenate(
        [np.tile([1.0, -1.0, 1.0], p), np.tile([1.0, 1.0, -1.0], p), np.ones(p)]
    )
    start = np.concatenate([np.arange(0, 6 * p + 1, 3), [6 * p + p]]) if p else np.array([0, 0])
    lp.row_lower_ = np.concatenate([np.zeros(2 * p), [-inf]])
    lp.row_upper_ = np.concatenate([np.full(2 * p, inf), [float(budget)]])
    lp.a_matrix_.format_ = highspy.MatrixFormat.kRowwise
    lp.a_matrix_.start_ = start.astype(np.int32)
    lp.a_matrix_.index_ = idx.astype(np.int32)
    lp.a_matrix_.value_ = val
    lp.a_matrix_.num_col_ = n + p
    lp.a_matrix_.num_row_ = 2 * p + 1
    lp.integrality_ = [highspy.HighsVarType.kInteger] * (n + p)
    h = _new_highs()
    h.passModel(lp)
    h.run()
    status = h.getModelStatus()
    if status != highspy.HighsModelStatus.kOptimal:
        raise SolverError(
            f"HiGHS could not solve the segmentation ({h.modelStatusToString(status)}); "
            "try fewer slices"
        )
    x = np.asarray(h.getSolution().col_value[:n])
    f = np.where(x > 0.5, 1, -1).astype(np.int64)
    return f, _mismatch(f, w), count_switches(f, pairs)


# --------------------------------------------------------------------------- dispatch


def _unique_pairs(pairs, n) -> np.ndarray:
    """Sorted unique undirected pairs (a < b), self pairs dropped."""
    pairs = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
    if pairs.size and (pairs.min() < 0 or pairs.max() >= n):
        raise ValueError(f"layer pair index out of range 0..{n - 1}")
    lo, hi = pairs.min(axis=1), pairs.max(axis=1)
    keep = lo != hi
    key = np.unique(lo[keep] * n + hi[keep])
    return np.column_stack([key // n, key % n]) if len(key) else np.zeros((0, 2), dtype=np.int64)


def solve(weights, pairs, *, cones: int) -> tuple[np.ndarray, float, int]:
    """Exact segmentation by the fastest exact method for the graph's shape.

    Chains → ``segment_chain``; forests → ``segment_tree``; up to ``CYCLIC_MAX`` independent
    cycles → ``segment_cyclic``; more → HiGHS.
    """
    w = np.asarray(weights, dtype=np.float64).ravel()
    n = w.size
    pairs = _unique_pairs(pairs, n)
    if len(pairs) == max(n - 1, 0) and np.array_equal(pairs[:, 1] - pairs[:, 0], np.ones(len(pairs))) and (
        not len(pairs) or (pairs[0, 0] == 0 and np.array_equal(pairs[:, 0], np.arange(n - 1)))
    ):
        return segment_chain(w, cones=cones)
    if len(pairs) < n:
        try:
            return segment_tree(w, pairs, cones=cones)
        except ValueError:  # a cycle
            pass
    if len(pairs) - n <= CYCLIC_MAX:  # (cycles = edges − nodes + components)
        try:
            return segment_cyclic(w, pairs, cones=cones)
        except ValueError:  # more cycles than that
            pass
    return segment_graph(w, pairs, cones=cones)


def outer_loops(layered: LayeredMesh) -> tuple[np.ndarray, np.ndarray]:
    """(below, above): per layer, how many of its slice loops on its lower and its upper
    side bound material inside them (counter-clockwise seen from +z; hole loops left out).
    A loop shorter than the slab height is not counted: a feature under the layering's
    resolution, born within about a slab (a subdivided cheburashka had one of 3 mm at a
    plane where its decimated working copy had none yet)."""
    n = layered.n_layers
    below, above = np.zeros(n, np.int64), np.zeros(n, np.int64)
    counted = _counted(layered.vertices, [s.loop for s in layered.slices], _slab_mm(layered))
    for s, outer in zip(layered.slices, counted, strict=True):
        if not outer:
            continue
        if s.above >= 0:
            below[s.above] += 1
        if s.below >= 0:
            above[s.below] += 1
    return below, above


def _slab_mm(layered: LayeredMesh) -> float:
    hs = np.asarray(layered.heights, float)
    return float(np.median(np.diff(hs))) if len(hs) > 1 else float(np.ptp(layered.vertices[:, 2]))


def _counted(points, loops, slab_mm: float) -> np.ndarray:
    """(k,) bool: which ``loops`` (index arrays into ``points``) ``outer_loops`` counts: they
    bound material and are at least a slab long."""
    signs = loop_signs(points, loops)
    lengths = np.array([float(np.linalg.norm(points[lp, :2] - np.roll(points[lp, :2], -1, axis=0),
                                             axis=1).sum()) for lp in loops])
    return (signs > 0) & (lengths >= slab_mm)


def unorientable_layers(layered: LayeredMesh) -> np.ndarray:
    """Layers that neither orientation keeps in one piece: two or more outer loops on each
    side (``outer_loops``). Expanding, the layer lies inside its upper loops, which are apart;
    contracting, inside its lower ones (cow along its length: two legs below, the body and
    the two hoof tips above, joined only between the planes)."""
    below, above = outer_loops(layered)
    return np.flatnonzero((below >= 2) & (above >= 2))


#: a plane added inside a slab stays this share of the slab height away from its planes
JOIN_PLANE_MARGIN = 0.2


def join_planes(layered: LayeredMesh) -> np.ndarray:
    """Heights of planes that make every ``unorientable_layers`` layer orientable: one per
    such layer, inside its slab where its contour is a single outer loop (between the
    heights where its parts join and where they part again), so that the lower half has
    one loop above (it expands) and the upper half one loop below (it contracts). A layer
    whose contour is nowhere one loop (its parts part before they have all joined) gets
    none; the projection then leaves out what it cannot hold, as before."""
    from springcam.geometry.contours import layer_intervals

    bad = unorientable_layers(layered)
    hs = np.asarray(layered.heights, float)
    v, faces = layered.vertices, layered.faces
    slab_mm = _slab_mm(layered)
    out = []
    for lid in bad:
        k = int(layered.layer_slab[lid])
        if not 1 <= k < len(hs):  # a cap slab: its open end is no plane
            continue
        z0, z1 = float(hs[k - 1]), float(hs[k])
        margin = JOIN_PLANE_MARGIN * (z1 - z0)
        fl = faces[layered.face_layer == lid]
        used, local = np.unique(fl, return_inverse=True)
        lv, lf = v[used], local.reshape(fl.shape)
        # runs of critical intervals where the contour is one outer loop; the longest, clipped
        runs: list[list[float]] = []
        for iv in layer_intervals(lv, lf):
            if _outer_count(lv, iv, slab_mm) != 1:
                runs.append([])
                continue
            if runs and runs[-1] and abs(runs[-1][1] - iv.za) < 1e-9:
                runs[-1][1] = iv.zb
            else:
                runs.append([iv.za, iv.zb])
        best = (0.0, None)
        for run in runs:
            if run:
                lo, hi = max(run[0], z0 + margin), min(run[1], z1 - margin)
                if hi - lo > best[0]:
                    best = (hi - lo, 0.5 * (lo + hi))
        if best[1] is None:
            log.info("layer %d joins several outer loops below and above and is nowhere "
                     "one loop in between", lid)
            continue
        out.append(best[1])
    return np.array(sorted(out))


def _outer_count(vertices, interval, slab_mm: float) -> int:
    """Outer loops of a critical interval's contour at its mid-height, counted as
    ``outer_loops`` counts a plane's."""
    from springcam.geometry.contours import loop_xy

    zm = np.array([0.5 * (interval.za + interval.zb)])
    xys = [loop_xy(vertices, lp, zm)[0] for lp in interval.loops]
    if not xys:
        return 0
    ends = np.cumsum([0] + [len(xy) for xy in xys])
    loops = [np.arange(a, b) for a, b in zip(ends[:-1], ends[1:], strict=True)]
    return int(_counted(np.vstack(xys), loops, slab_mm).sum())


def hole_sides(layered: LayeredMesh) -> tuple[np.ndarray, np.ndarray]:
    """(below, above): per layer, whether its lower / upper side has slices and all of them
    are hole loops (material outside them: the layer lies in the wall of a hole)."""
    n = layered.n_layers
    count = [np.zeros(n, np.int64) for _ in range(4)]  # below, above; holes below, above
    signs = loop_signs(layered.vertices[:, :2], [s.loop for s in layered.slices])
    for s, sign in zip(layered.slices, signs, strict=True):
        for side, lid in ((0, s.above), (1, s.below)):
            if lid >= 0:
                count[side][lid] += 1
                count[side + 2][lid] += sign < 0
    return ((count[0] > 0) & (count[2] == count[0]), (count[1] > 0) & (count[3] == count[1]))


def forced_orientation(n_layers: int, pairs, face_layer=None, cap_faces=None,
                       loops=None, holes=None) -> np.ndarray:
    """(nl,) int: −1 for bottom caps, +1 for top caps, 0 for free layers (see module doc).

    pairs : (p, 2) adjacent layers, lower first. face_layer (m,) and cap_faces (m,) bool
    (the end caps): a layer holding an end-cap face is never forced. loops : optional
    ``outer_loops`` counts. A layer that joins two outer loops below into one above (a tail
    or an ear grown into the body) must expand: a surface whose faces all point up is a graph
    over its outer side minus its inner side, which cannot be connected when the outer side
    is two loops apart (cow's tail, suzanne's ears at K = 6: the projection cut them off).
    A layer that splits one loop into two above must contract, for the same reason.
    holes : optional ``hole_sides``. A cap whose slices are all hole loops is the floor of a
    hole open upwards (a cup's, a bowl's cavity) or the ceiling of one open downwards: its
    faces look into the hole, up from a floor, so a floor must contract and a ceiling expand
    (forced the other way, a bowl's cavity floor was carved through).
    """
    pairs = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
    has_above = np.bincount(pairs[:, 0], minlength=n_layers) > 0
    has_below = np.bincount(pairs[:, 1], minlength=n_layers) > 0
    out = np.zeros(n_layers, dtype=np.int64)
    if loops is not None:
        below, above = (np.asarray(x, np.int64) for x in loops)
        out[(below >= 2) & (above <= 1)] = -1
        out[(above >= 2) & (below <= 1)] = 1
    floor, ceiling = has_above & ~has_below, has_below & ~has_above
    out[floor] = -1
    out[ceiling] = 1
    if holes is not None:
        below_holes, above_holes = (np.asarray(x, bool) for x in holes)
        out[floor & above_holes] = 1
        out[ceiling & below_holes] = -1
    if face_layer is not None and cap_faces is not None:
        out[np.asarray(face_layer)[np.asarray(cap_faces, dtype=bool)]] = 0
    return out


def solve_oriented(weights, pairs, *, cones: int, forced) -> tuple[np.ndarray, float, int, int]:
    """``solve`` with the layers of ``forced`` (±1) held at their sign; raise K if needed.

    Returns f, mismatch (of the true weights), switches and the K used (≥ ``cones``).
    """
    w = np.asarray(weights, dtype=np.float64).ravel()
    forced = np.asarray(forced, dtype=np.int64).ravel()
    big = 2.0 * (1.0 + float(np.abs(w).sum()))
    held = forced != 0
    k = int(cones)
    _budget(k)
    while True:
        f, _, switches = solve(w + big * forced, pairs, cones=k)
        if np.all(f[held] == forced[held]) or k > len(w) + 1:
            return f, _mismatch(f, w), switches, k
        k += 1


def end_cap_faces(vertices, faces, *, rel: float = CAP_REL) -> np.ndarray:
    """(m,) bool: faces that carry no winding and no slope constraint.

    The faces lying on the bottom or the top plane of the shape (z = min or max), and any
    other exactly horizontal face (the flat top of a bump, a terrace): z is fixed, so no
    x, y move can tilt it, and a face pointing against its layer's f would otherwise make
    the whole shape optimisation infeasible (cheburashka at 30 slices had one).

    vertices : (n, 3) float (spring frame, or any frame with the axis along z)
    faces : (m, 3) int
    """
    z = np.asarray(vertices, dtype=np.float64)[:, 2]
    faces = np.asarray(faces, dtype=np.int64)
    if not len(z) or not len(faces):
        return np.zeros(len(faces), dtype=bool)
    lo, hi = z.min(), z.max()
    tol = rel * max(hi - lo, 1e-300)
    fz = z[faces]
    flat = np.ptp(fz, axis=1) <= 0.0
    return (fz <= lo + tol).all(axis=1) | (fz >= hi - tol).all(axis=1) | flat


def layer_weights(vertices, faces, face_layer, n_layers: int) -> tuple[np.ndarray, float]:
    """Segmentation weights w (nl,) = Σ A n_z / A_total without end caps, and the caps' credit.

    Returns (w, cap_credit) with cap_credit = Σ_caps A |n_z| / A_total ≥ 0.
    """
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    cross = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    area = 0.5 * np.linalg.norm(cross, axis=1)
    total = float(area.sum()) or 1.0
    az = 0.5 * cross[:, 2]
    cap = end_cap_faces(v, f)
    w = np.bincount(face_layer, weights=np.where(cap, 0.0, az), minlength=n_layers) / total
    return w, float(np.abs(az[cap]).sum() / total)


def branches(n_layers: int, layer_pairs) -> tuple[tuple[int, ...], ...]:
    """Maximal chains of the layer graph, each bottom to top.

    A chain goes on from layer a to layer b above it while a has exactly one neighbour
    above (b) and b exactly one neighbour below (a). layer_pairs : (p, 2), lower first.
    """
    pairs = np.asarray(layer_pairs, dtype=np.int64).reshape(-1, 2)
    pairs = pairs[pairs[:, 0] != pairs[:, 1]]
    if len(pairs):
        pairs = np.unique(pairs, axis=0)
    n_above = np.bincount(pairs[:, 0], minlength=n_layers)
    n_below = np.bincount(pairs[:, 1], minlength=n_layers)
    nxt = np.full(n_layers, -1, dtype=np.int64)
    has_prev = np.zeros(n_layers, dtype=bool)
    for a, b in pairs:
        if n_above[a] == 1 and n_below[b] == 1:
            nxt[a] = b
            has_prev[b] = True
    out = []
    for start in range(n_layers):
        if has_prev[start]:
            continue
        chain = [start]
        while nxt[chain[-1]] >= 0:
            chain.append(int(nxt[chain[-1]]))
        out.append(tuple(chain))
    return tuple(out)


def parts_lower_bound(f, branch_list) -> int:
    """One part per run of equal f along each branch."""
    f = np.asarray(f)
    total = 0
    for br in branch_list:
        fb = f[list(br)]
        total += 1 + int(np.count_nonzero(np.diff(fb)))
    return total


def segment(layered: LayeredMesh, *, cones: int = 4) -> Segmentation:
    """Segment a layered mesh into ≤ ``cones`` generalized cones (paper eq. 1-2).

    The mismatch is −Σ_l f_l w_l − cap_credit (see the module docstring on end caps).
    """
    n = layered.n_layers
    cap_mask = end_cap_faces(layered.vertices, layered.faces)
    caps = np.nonzero(cap_mask)[0]
    w, cap_credit = layer_weights(layered.vertices, layered.faces, layered.face_layer, n)
    forced = forced_orientation(n, layered.layer_pairs, layered.face_layer, cap_mask,
                                loops=outer_loops(layered), holes=hole_sides(layered))
    f, mismatch, switches, used = solve_oriented(w, layered.layer_pairs, cones=cones,
                                                 forced=forced)
    if used > cones:
        log.warning("K = %d cones cannot close this shape's %d caps and joins (tops and "
                    "bottoms of its parts, where they meet); using K = %d", cones,
                    int(np.count_nonzero(forced)), used)
    order = np.argsort(layered.layer_slab, kind="stable")
    rank = np.empty(n, dtype=np.int64)
    rank[order] = np.arange(n)
    br = tuple(sorted(branches(n, layered.layer_pairs), key=lambda c: (rank[c[0]], c)))
    return Segmentation(
        f=f,
        cones=int(used),
        cones_asked=int(cones),
        mismatch=float(mismatch - cap_credit),
        switches=int(switches),
        branches=br,
        parts_lower_bound=parts_lower_bound(f, br),
        end_caps=caps,
    )
