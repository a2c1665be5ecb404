"""Contours Ω(z) of one layer's faces at every height, as intervals of linear motion.

The springs need the contour of a layer at thousands of heights. Between two consecutive
distinct vertex heights (a *critical interval*) the crossed edges and their cyclic order do
not change and every contour point moves linearly with z, so a layer is solved once per
interval (all intervals at once, ordered by pointer doubling) and every sample height is
evaluated in one numpy broadcast.

That is exact and cheap when the vertices lie on few heights (a layered remesh: a few
dozen per layer). A marching-cubes mesh (the projection optimiser's derived shape) has a
distinct height at nearly every vertex: hundreds to thousands of intervals per layer, each
a full contour. Such a layer is sliced exactly at *keyframes* at most ``KEY_MM`` apart, and
between two keyframes the contour is the ruled band between their two contours: rungs that
join the keyframes' points in arc-length order (a zipper), along which every contour point
again moves linearly with z. That holds only where the contour keeps its topology: a gap
between keyframes that holds a critical vertex of the height function (a loop is born,
dies, splits or merges there) keeps the mesh's exact intervals. And it is checked, not
assumed: every band is compared with the mesh's exact contour at its mid-height; a band
off by more than ``KEY_TOL_MM`` (a flat stretch, where the contour moves fast and unevenly)
is halved, and after ``KEY_ROUNDS`` halvings keeps the exact intervals.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from springcam.errors import GeometryError

#: keyframes of a layer with many critical heights are at most this far apart, mm (between
#: two, the band is ruled; windings to the marching-cubes surface, 99th percentile / max:
#: projected vase 0.008 / 0.03 mm, fandisk 0.008 / 0.06 mm, branch 0.007 / 0.02 mm)
KEY_MM = 0.25
#: a band must match the mesh's exact contour at its mid-height within this, mm; a gap
#: that does not (a flat stretch: the contour moves fast and unevenly there, 0.8 mm off on
#: the branch's arms) is halved, up to KEY_ROUNDS times, then keeps its exact intervals
KEY_TOL_MM = 0.1
KEY_ROUNDS = 3
#: keyframe contours drop the points this close to the line through their neighbours, mm (a
#: marching-cubes contour is ~60 % nearly collinear points; each costs every sample)
KEY_SIMPLIFY_MM = 0.01
#: a layer is sliced exactly at every critical height while it has at most this many
#: intervals per keyframe gap (a layered remesh: ≤ 3; marching cubes: 10-200)
EXACT_PER_GAP = 4
#: options of a k-d tree built for one batch of queries (a tracking step, a band check, a
#: fidelity search): midpoint splits and bigger leaves build in half the time or less and
#: find the same neighbours
QUICK_TREE = {"balanced_tree": False, "compact_nodes": False, "leafsize": 32}
#: ``_solve`` ranks its (interval, edge) nodes with a mark array (one flag per possible
#: node) while that has at most this many entries per node (else by sorting them)
_MARK_PER_NODE = 64


@dataclass(frozen=True)
class Interval:
    """Heights (za, zb) of one layer within which the contour's edge cycle is fixed.

    loops : list of (E, 2) int vertex pairs (below, above) in contour order (CCW seen from +z)
    """

    za: float
    zb: float
    loops: tuple[np.ndarray, ...]


def edge_table(faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Undirected edges of ``faces``: (e, 2) vertex pairs and (m, 3) edge id of face edge k→k+1."""
    directed = np.stack([faces, np.roll(faces, -1, axis=1)], axis=-1).reshape(-1, 2)
    lo, hi = directed.min(axis=1), directed.max(axis=1)
    n = int(hi.max()) + 1 if len(hi) else 1
    # one integer per pair: sorted like the pairs, and far cheaper to unique than rows
    keys, inverse = np.unique(lo * n + hi, return_inverse=True)
    return np.column_stack([keys // n, keys % n]), inverse.reshape(-1, 3)


def layer_intervals(vertices: np.ndarray, faces: np.ndarray) -> list[Interval]:
    """Critical intervals of one layer's faces, each with its ordered contour loops.

    vertices : (n, 3) float; faces : (m, 3) int, outward. The contour at height z runs
    counter-clockwise seen from +z around the material for an outward-oriented surface:
    inside a face it goes from the edge crossed downward to the edge crossed upward.
    """
    faces = np.asarray(faces, dtype=np.int64)
    if len(faces) == 0:
        return []
    levels = np.unique(vertices[faces, 2])
    if len(levels) < 2:
        return []
    loops = _solve(vertices, faces, levels, np.arange(len(levels) - 1))
    return [Interval(float(levels[i]), float(levels[i + 1]), loops[i]) for i in sorted(loops)]


def _solve(vertices, faces, levels, only) -> dict[int, tuple[np.ndarray, ...]]:
    """{interval index: its contour loops} for the intervals ``only`` (sorted, unique) of
    ``levels``; intervals without a closed loop are left out.

    All intervals are solved at once: every (interval, crossed edge) is a node, each crossed
    face links its down-crossing node to its up-crossing node, and the cycles of that
    permutation are ordered by pointer doubling (no Python loop over edges).
    """
    z = vertices[:, 2]
    fz = z[faces]
    n_int = len(levels) - 1
    only = np.asarray(only, np.int64)
    n_act = len(only)
    if n_act == 0:
        return {}
    # cum[i] = active intervals below interval i: an edge crossing [i0, i1) crosses the
    # active ones cum[i0] … cum[i1] - 1 (compact indices)
    cum = np.searchsorted(only, np.arange(n_int + 1))
    edges, face_edge = edge_table(faces)
    ne = len(edges)
    za_, zb_ = fz, np.roll(fz, -1, axis=1)
    face_id = np.repeat(np.arange(len(faces)), 3).reshape(-1, 3)

    def crossings(mask, lo, hi):
        """(face, active interval, edge) of every face edge in ``mask`` crossing [lo, hi)."""
        c0 = cum[np.searchsorted(levels, lo[mask])]
        c1 = cum[np.searchsorted(levels, hi[mask])]
        cnt = c1 - c0
        rep = np.repeat(np.arange(len(cnt)), cnt)
        offs = np.arange(int(cnt.sum())) - np.repeat(np.cumsum(cnt) - cnt, cnt)
        return face_id[mask][rep], c0[rep] + offs, face_edge[mask][rep]

    fu, iu, eu = crossings(za_ < zb_, za_, zb_)
    fd, idn, ed = crossings(za_ > zb_, zb_, za_)
    ku, kd = fu * n_act + iu, fd * n_act + idn
    ou, od = np.argsort(ku, kind="stable"), np.argsort(kd, kind="stable")
    if len(ku) != len(kd) or not np.array_equal(ku[ou], kd[od]):
        raise GeometryError("a layer's faces are not a closed strip (a crossed face has one "
                            "crossed edge); check the layering")
    if len(ku) == 0:
        return {}
    node_up = iu[ou] * ne + eu[ou]
    node_down = idn[od] * ne + ed[od]
    if n_act * ne <= _MARK_PER_NODE * len(node_up):
        # the same sorted node set and ranks as unique + searchsorted, by marking the node
        # ids (sorting them was a sixth of a marching-cubes layer's contours)
        mark = np.zeros(n_act * ne, dtype=bool)
        mark[node_up] = True
        mark[node_down] = True
        nodes = np.flatnonzero(mark)
        rank = np.empty(n_act * ne, dtype=np.int64)  # only the nodes' entries are read
        rank[nodes] = np.arange(len(nodes))
        up_c, down_c = rank[node_up], rank[node_down]
    else:
        nodes = np.unique(np.concatenate([node_up, node_down]))
        up_c = np.searchsorted(nodes, node_up)
        down_c = np.searchsorted(nodes, node_down)
    n = len(nodes)
    succ = np.arange(n)
    succ[down_c] = up_c
    terminal = succ == np.arange(n)  # open chain ends (a boundary): dropped below
    # a cycle lies in one interval: as many doubling steps as its most crossed interval needs
    longest = int(np.bincount(nodes // ne).max())
    steps = max(1, int(math.ceil(math.log2(max(longest, 2)))) + 1)
    label, nxt = np.arange(n), succ.copy()
    for _ in range(steps):
        label = np.minimum(label, label[nxt])
        nxt = nxt[nxt]
    closed = ~terminal[nxt]
    # break every cycle just before its smallest node, then rank by distance to the break
    brk = succ.copy()
    at_min = closed & (succ == label) & (label[succ] == succ)
    brk[at_min] = np.flatnonzero(at_min)
    brk[~closed] = np.flatnonzero(~closed)
    dist = (brk != np.arange(n)).astype(np.int64)
    nxt = brk.copy()
    for _ in range(steps):
        dist = dist + dist[nxt]
        nxt = nxt[nxt]
    keep = np.flatnonzero(closed)
    order = keep[np.lexsort((-dist[keep], label[keep]))]
    lab = label[order]
    cuts = np.flatnonzero(np.diff(lab)) + 1
    node = nodes[order]
    iv_of = only[node // ne]
    pair = edges[node % ne]
    lower_first = z[pair[:, 0]] < z[pair[:, 1]]
    lu = np.where(lower_first[:, None], pair, pair[:, ::-1])
    loops_by_iv: dict[int, list[np.ndarray]] = {}
    for seg in np.split(np.arange(len(order)), cuts):
        if len(seg) >= 3:
            loops_by_iv.setdefault(int(iv_of[seg[0]]), []).append(lu[seg])
    return {i: tuple(lps) for i, lps in loops_by_iv.items()}


def loop_xy(vertices: np.ndarray, loop: np.ndarray, zs: np.ndarray) -> np.ndarray:
    """(k, E, 2) contour points of ``loop`` at heights ``zs`` (k,)."""
    p, q = vertices[loop[:, 0]], vertices[loop[:, 1]]
    t = (zs[:, None] - p[None, :, 2]) / (q[:, 2] - p[:, 2])[None, :]
    np.clip(t, 0.0, 1.0, out=t)
    return p[None, :, :2] + t[..., None] * (q - p)[None, :, :2]


# ----------------------------------------------------------------------------- keyframes


def critical_heights(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Sorted heights strictly inside the layer where its contour can change topology.

    A vertex is regular when the heights around its link change sign exactly twice (one
    lower and one upper arc: the contour passes it as one strand); an extremum (no change),
    a saddle (four or more) or a vertex with an open link is critical.
    """
    f = np.asarray(faces, np.int64)
    z = vertices[:, 2]
    if len(f) == 0:
        return np.zeros(0)
    zf = z[f]
    z0, z1 = float(zf.min()), float(zf.max())
    corner = f.ravel()  # corner (v, p, q): v = f[k], p = f[k+1], q = f[k+2]
    p = np.roll(f, -1, axis=1).ravel()
    q = np.roll(f, -2, axis=1).ravel()
    # equal heights are ordered by vertex index (a consistent perturbation of z: marching
    # cubes on a symmetric field puts neighbours at one height)
    sp = np.where(z[p] != z[corner], np.sign(z[p] - z[corner]), np.sign(p - corner))
    sq = np.where(z[q] != z[corner], np.sign(z[q] - z[corner]), np.sign(q - corner))
    n = len(vertices)
    changes = np.bincount(corner, weights=(sp != sq), minlength=n)
    # a closed link has every neighbour as often as p as q
    links = np.zeros(n)
    np.add.at(links, corner, p.astype(float) - q.astype(float))
    used = np.bincount(corner, minlength=n) > 0
    inner = used & (z > z0) & (z < z1)
    crit = inner & ((changes != 2) | (links != 0))
    return np.unique(z[crit])


def layer_contours(vertices: np.ndarray, faces: np.ndarray, *, key_mm: float | None = None
                   ) -> tuple[np.ndarray, list[Interval]]:
    """(vertices, intervals) of one layer: its exact critical intervals when it has few,
    else keyframe bands where its contour keeps its topology (module docstring).

    The intervals cover the layer's height range in order; their loops index the returned
    vertex array (the mesh's own when exact, else the points they need).
    """
    key_mm = KEY_MM if key_mm is None else float(key_mm)
    faces = np.asarray(faces, dtype=np.int64)
    vertices = np.asarray(vertices, dtype=np.float64)
    if len(faces) == 0:
        return vertices, []
    levels = np.unique(vertices[faces, 2])
    n_int = len(levels) - 1
    if n_int < 1:
        return vertices, []
    z0, z1 = float(levels[0]), float(levels[-1])
    n_gap = max(1, int(math.ceil((z1 - z0) / key_mm - 1e-9)))
    if n_int <= EXACT_PER_GAP * n_gap:
        return vertices, layer_intervals(vertices, faces)
    keys = np.linspace(z0, z1, n_gap + 1)
    crit = critical_heights(vertices, faces)

    def at(zq):  # interval holding height zq (the top one for the top)
        return np.clip(np.searchsorted(levels, zq, side="right") - 1, 0, n_int - 1)

    # every band is checked at its mid-height against the exact contour there; a gap that
    # fails is halved (its mid becomes a keyframe) and checked again, KEY_ROUNDS times
    loops_at: dict[float, list] = {}

    def slice_at(zs) -> None:
        new = np.array(sorted({float(z) for z in zs} - set(loops_at)))
        if len(new):
            ivs = at(new)
            solved = _solve(vertices, faces, levels, np.unique(ivs))
            for z, i in zip(new, ivs, strict=True):
                loops_at[float(z)] = _key_loops(vertices, solved.get(int(i), ()), float(z))

    band_of: dict[tuple[float, float], list | None] = {}
    good: set[tuple[float, float]] = set()
    slice_at(keys)
    for rnd in range(KEY_ROUNDS + 1):
        gaps = list(zip(keys[:-1].tolist(), keys[1:].tolist(), strict=True))
        for g in gaps:
            if g not in band_of:
                band_of[g] = _band(loops_at[g[0]], loops_at[g[1]], crit, g)
        todo = [g for g in gaps if band_of[g] is not None and g not in good]
        mids = [0.5 * (za + zb) for za, zb in todo]
        slice_at(mids)
        bad = []
        for g, zm in zip(todo, mids, strict=True):
            if _band_error(loops_at[g[0]], loops_at[g[1]], band_of[g], loops_at[zm]) <= KEY_TOL_MM:
                good.add(g)
            else:
                bad.append(zm)
        if not bad or rnd == KEY_ROUNDS:
            break
        keys = np.unique(np.concatenate([keys, bad]))
    key_loops = [loops_at[float(z)] for z in keys]
    bands = {k: band_of[g] for k, g in enumerate(zip(keys[:-1].tolist(), keys[1:].tolist(),
                                                     strict=True)) if g in good}
    n_gap = len(keys) - 1
    # exact gap [a, b]: the intervals i with levels[i] < b and levels[i + 1] > a
    first = at(keys[:-1])
    last = np.searchsorted(levels, keys[1:], side="left") - 1
    slow = [k for k in range(n_gap) if k not in bands]
    solved: dict[int, tuple[np.ndarray, ...]] = {}
    if slow:
        solved = _solve(vertices, faces, levels,
                        np.unique(np.concatenate([np.arange(first[k], last[k] + 1) for k in slow])))

    points, out = [], []
    base = [0]

    def add(xyz: np.ndarray) -> int:
        points.append(xyz)
        base[0] += len(xyz)
        return base[0] - len(xyz)

    used: list[np.ndarray] = []  # mesh vertices of the exact intervals (renumbered below)
    key_at: dict[tuple[int, int], int] = {}
    exact_ivs = []
    for k in range(n_gap):
        if k not in bands:
            for i in range(int(first[k]), int(last[k]) + 1):
                if i in solved:
                    za, zb = max(float(levels[i]), keys[k]), min(float(levels[i + 1]), keys[k + 1])
                    if zb > za:
                        exact_ivs.append((len(out), solved[i]))
                        used += list(solved[i])
                        out.append(Interval(za, zb, ()))
            continue
        loops = []
        for a, b, r in bands[k]:
            for kk, li in ((k, a), (k + 1, b)):
                if (kk, li) not in key_at:
                    xy = key_loops[kk][li].xy
                    key_at[(kk, li)] = add(np.column_stack([xy, np.full(len(xy), keys[kk])]))
            loops.append(r + np.array([key_at[(k, a)], key_at[(k + 1, b)]]))
        out.append(Interval(float(keys[k]), float(keys[k + 1]), tuple(loops)))
    if used:  # the mesh vertices the exact intervals use, after the keyframe points
        ids = np.unique(np.concatenate([u.ravel() for u in used]))
        off = add(vertices[ids])
        for j, lps in exact_ivs:
            out[j] = Interval(out[j].za, out[j].zb,
                              tuple(off + np.searchsorted(ids, lp) for lp in lps))
    pts = np.concatenate(points) if points else np.zeros((0, 3))
    return pts, [iv for iv in out if iv.loops]


def _band(lower, upper, crit, gap):
    """[(lower loop, upper loop, (E, 2) rungs as local point indices)] of the band over
    ``gap`` (za, zb), or None where a critical vertex lies in it or the loops do not pair
    up."""
    za, zb = gap
    if np.searchsorted(crit, zb, side="right") > np.searchsorted(crit, za):
        return None
    pairs = _match(lower, upper)
    if pairs is None:
        return None
    return [(a, b, _zipper(lower[a], upper[b], shift)[0]) for a, b, shift in pairs]


def _band_error(lower, upper, band, want) -> float:
    """Largest distance (mm) between the band's contour at mid-height and ``want``, the
    exact contour there, both ways (inf when their loops do not pair up)."""
    if len(want) != len(band):
        return math.inf
    worst = 0.0
    mids = []
    for a, b, r in band:
        xy = 0.5 * (lower[a].xy[r[:, 0]] + upper[b].xy[r[:, 1]])
        nxt = np.roll(xy, -1, axis=0)
        d = nxt - xy
        area = 0.5 * float(np.sum(xy[:, 0] * nxt[:, 1] - nxt[:, 0] * xy[:, 1]))
        mids.append(_KeyLoop(xy, np.sqrt(np.einsum("ij,ij->i", d, d)), area, xy.mean(axis=0)))
    pairs = _match(mids, want)
    if pairs is None:
        return math.inf
    for a, b, _ in pairs:
        worst = max(worst, float(_along(mids[a], want[b].xy)[1].max()),
                    float(_along(want[b], mids[a].xy)[1].max()))
    return worst


@dataclass(frozen=True)
class _KeyLoop:
    xy: np.ndarray  # (E, 2) points in contour order
    seg: np.ndarray  # (E,) length of the segment from point i to point i + 1
    area: float  # signed (> 0: counter-clockwise)
    centre: np.ndarray  # (2,) mean point


def _key_loops(vertices, loops, zk: float) -> list[_KeyLoop]:
    """Each loop at height zk, without repeated points (several edges from one vertex meet
    there when zk is a vertex height) and without the points that lie within
    ``KEY_SIMPLIFY_MM`` of the line through their neighbours (Douglas-Peucker)."""
    import shapely

    out = []
    for lp in loops:
        xy = loop_xy(vertices, lp, np.array([zk]))[0]
        d = xy - np.roll(xy, 1, axis=0)
        xy = xy[np.einsum("ij,ij->i", d, d) > 1e-18]
        if len(xy) < 3:
            continue
        if KEY_SIMPLIFY_MM > 0:
            ring = shapely.simplify(shapely.LinearRing(xy), KEY_SIMPLIFY_MM, preserve_topology=False)
            simple = shapely.get_coordinates(ring)[:-1]
            xy = simple if len(simple) >= 3 else xy
        nxt = np.roll(xy, -1, axis=0)
        d = nxt - xy
        area = 0.5 * float(np.sum(xy[:, 0] * nxt[:, 1] - nxt[:, 0] * xy[:, 1]))
        out.append(_KeyLoop(xy, np.sqrt(np.einsum("ij,ij->i", d, d)), area, xy.mean(axis=0)))
    return out


def _match(lower: list[_KeyLoop], upper: list[_KeyLoop]):
    """[(lower loop, upper loop, index on the upper loop nearest the lower loop's point 0)]
    pairing every loop with the nearest of the same orientation, or None when that is not
    one-to-one (the gap then keeps its exact intervals)."""
    if not lower or len(lower) != len(upper):
        return None
    pairs, taken = [], set()
    for a, lo in enumerate(lower):
        cand = [(float(np.sum((hi.centre - lo.centre) ** 2)), b) for b, hi in enumerate(upper)
                if (hi.area > 0) == (lo.area > 0)]
        if not cand:
            return None
        b = min(cand)[1] if len(cand) > 1 else cand[0][1]
        if b in taken:
            return None
        taken.add(b)
        d = upper[b].xy - lo.xy[0]
        pairs.append((a, b, int(np.argmin(np.einsum("ij,ij->i", d, d)))))
    return pairs


def _along(lo: _KeyLoop, pts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(k,) arc position on the loop ``lo`` of the point of it nearest each of ``pts``, and
    (k,) the distance to it."""
    from scipy.spatial import cKDTree

    n = len(lo.xy)
    start = np.concatenate([[0.0], np.cumsum(lo.seg)[:-1]])
    k = min(2, n)
    _, near = cKDTree(lo.xy, **QUICK_TREE).query(pts, k=k)
    near = near.reshape(len(pts), k)
    # the segments before and after the two nearest vertices (one of them ends the nearest
    # segment also where simplified segments are long)
    cand = np.concatenate([near, (near - 1) % n], axis=1)
    # x and y apart (contiguous (k, 4) arrays: a third of the time of (k, 4, 2) ones, the
    # same sums of two products)
    x, y = lo.xy[:, 0].copy(), lo.xy[:, 1].copy()
    ax, ay = x[cand], y[cand]
    nb = (cand + 1) % n
    dx, dy = x[nb] - ax, y[nb] - ay
    px, py = pts[:, 0:1], pts[:, 1:2]
    ln2 = np.maximum(dx * dx + dy * dy, 1e-30)
    t = np.clip(((px - ax) * dx + (py - ay) * dy) / ln2, 0.0, 1.0)
    fx, fy = ax + t * dx - px, ay + t * dy - py
    dist = fx * fx + fy * fy
    best = np.argmin(dist, axis=1)
    rows = np.arange(len(pts))
    return (start[cand[rows, best]] + t[rows, best] * lo.seg[cand[rows, best]],
            np.sqrt(dist[rows, best]))


def _zipper(lo: _KeyLoop, hi: _KeyLoop, shift: int) -> tuple[np.ndarray, float]:
    """(n_lo + n_hi, 2) rungs (lower point, upper point: indices into the two loops) of the
    band between two loops, in contour order, from the rung (lower point 0, upper point
    ``shift``), and how far the upper loop lies from the lower one at most (mm).

    Both loops are walked along the lower one, each step advancing the one whose next point
    comes first: a lower point at its arc position, an upper point at the position of its
    foot on the lower loop (rungs then run across the band, not along it, where one part of
    the contour grows faster than the rest). Where the feet do not run once round in order
    (loops far apart) the upper loop is walked by its own arc-length fraction instead.
    """
    n_lo, n_hi = len(lo.xy), len(hi.xy)
    per = float(lo.seg.sum())
    key_lo = np.cumsum(lo.seg)  # position of lower point i + 1 (the last: once round)
    hi_xy = np.roll(hi.xy, -shift, axis=0)
    u, move = _along(lo, hi_xy)
    du = np.diff(u)
    du = du - per * np.round(du / per)  # steps along the loop, unwrapped
    pos = np.concatenate([[0.0], np.cumsum(du)])
    if pos[-1] < 0.9 * per or np.any(du < -0.05 * per):
        seg_hi = np.roll(hi.seg, -shift)
        key_hi = np.cumsum(seg_hi) / seg_hi.sum() * per
    else:
        key_hi = np.concatenate([np.clip(np.maximum.accumulate(pos[1:]), 0.0, per), [per]])
    step_lo = np.concatenate([np.ones(n_lo, bool), np.zeros(n_hi, bool)])
    order = np.argsort(np.concatenate([key_lo, key_hi]), kind="stable")
    adv_lo = step_lo[order][:-1]  # the last step closes the loop back to rung 0
    i = np.concatenate([[0], np.cumsum(adv_lo)]) % n_lo
    j = np.concatenate([[0], np.cumsum(~adv_lo)]) % n_hi
    return np.column_stack([i, (j + shift) % n_hi]), float(move.max())
