"""Shape stage that is feasible by construction: signed-distance projection over the layer DAG.

Every slice loop s gets a 2D signed distance field φ_s on one xy grid (negative in the
material; a hole loop's field is negated, so its material is outside it): the Euclidean
distance transform of the rasterised loop (a scanline fill in a window around it; the
inside's transform in that window too, the outside's over the grid). A layer
without a slice on one side gets a virtual apex node there (distance to its apex point, or
the signed distance of its flat end face; a face with holes through it, a rim, is a filled
node and a hole node per hole). Each layer gives difference constraints
φ'_inner ≥ φ'_outer + c·Δz, c = a/√(1−a²), between its inner side (upper when it contracts,
lower when it expands) and the outer loop it overlaps most (and that loop's holes: each
against the inner side's hole that covers it, or else against the inner loop). These
constraints form one DAG for every grid column, so the L∞-nearest feasible fields are
closed-form: ``carve`` (max pass in topological order) and ``fill`` (min pass in reverse),
blended as φ' = w·fill + (1 − w)·carve. Max, min and averages of 1-Lipschitz fields shifted by
constants stay 1-Lipschitz, so every layer's inner side lies inside its outer side inset by
c·Δz, up to the grid. The loops of one plane, and the layers of one slab (a contracting and
an expanding cone side by side, a post under an overhang), are kept a gap apart by
construction (see "separation" below): Voronoi barriers on the nodes before blending (carved
again to stay feasible) and, at the grid levels between two planes, a raise of each layer's
field bounded by what its inner side allows. One Gaussian on all fields then rounds their
creases (it keeps every difference constraint, every pair sum and the Lipschitz bound). The
wall of a hole along the axis is a layer of hole loops only (its floor or ceiling apex is a
hole too): it is constrained hole against hole and cuts into the layer it lies in.

Between two planes a layer is the zero set of its two sides' fields interpolated in z (monotone
in z, so nested); the union of all layers is meshed by marching cubes with grid levels exactly
on the planes, so every derived face lies in one slab and the slices are the mesh's own
horizontal edges. The faces whose chords cross a crease of the fields, or cut a wall that
the projection made exactly as steep as allowed, and tilt below the bound are touched up by
moves in x and y well under the nesting tolerance. That mesh is layered again (slices can
vanish, split or merge), checked (slope, nesting, no layer of both directions, the fields'
constraints) and returned as a ``ConeShape``, so springs, holders and exports read it like
an optimised mesh. The fields are projected for the bound itself first and for slightly
steeper ones (SLOPE_PADS) only when that mesh does not verify: a steeper bound moves every
column that violates it by more, and was most of the deviation from the input.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from dataclasses import dataclass

import numpy as np

from springcam.errors import GeometryError, SolverError
from springcam.forked import Beside
from springcam.geometry.model import ConeShape, LayeredMesh, Segmentation

log = logging.getLogger(__name__)

#: default grid spacing of the distance fields, mm
GRID_MM = 0.5
#: default blend weight w of fill against carve (½ is the L∞ fit; more keeps thin parts)
BLEND = 0.6
#: the fields are projected with a slope bound this much steeper than asked, so the faces of
#: the marching-cubes mesh (chords of the surface, tilted most across creases of the fields)
#: keep f·n_z ≥ a_min (vase: 0.02 left 0.35 % of the area below, 0.05 none). The largest pad
#: of SLOPE_PADS; the pipeline's own fallback is twice it.
SLOPE_PAD = 0.05
#: pads tried in turn (the input fields are computed once for all): the smallest whose derived
#: mesh verifies wins. Every pad moves each violating column by pad·Δz more per layer, so the
#: pad, not the grid or the mesh, was most of the deviation (vase at K = 4, mean % of H: pad
#: 0.05 → 0.23, 0.02 → 0.17, 0.01 → 0.155, 0 → 0.139; the unprojected fields meshed: 0.038);
#: with pad 0 the few faces a marching-cubes chord tilts below the bound are lifted by the
#: slope touch-up (moves ≤ TOUCH_MM)
SLOPE_PADS = (0.0, 0.01, 0.02, SLOPE_PAD)
#: marching cubes runs on the field nodes about MESH_MM apart in x and y (faces ∝ 1/MESH_MM²;
#: vase on a 0.5 mm grid: 1 mm → 109k faces, mean deviation 0.41 mm; 1.5 mm → 55k, 0.40 mm;
#: 2 mm → 34k, 0.42 mm)
MESH_MM = 1.5
#: the derived mesh is made coarser until it has at most this many faces (the springs' time
#: grows with it; fandisk at 1.5 mm: 214k faces, mostly its flat top and bottom)
MAX_FACES = 60_000
#: the loops of one plane, and the layers of one slab at each grid level and the next, are
#: kept this many marching-cubes cells apart (more than √2: then no cell holds the material
#: of two of them, so marching cubes cannot join them, however it resolves ambiguous cells)
SEPARATION_CELLS = 1.5


@dataclass(frozen=True)
class _Node:
    plane: int  # plane index, -1 for an apex node
    z: float
    hole: bool  # material outside the loop
    polygon: object  # shapely geometry of the loop's inside (apex: flat face or a small disc)
    slice_index: int = -1  # index into LayeredMesh.slices (-1: apex)


@dataclass(frozen=True)
class _LayerSides:
    layer: int
    f: int
    lower: tuple[int, ...]  # node ids
    upper: tuple[int, ...]
    z_lo: float
    z_hi: float
    apex_lo: bool
    apex_hi: bool
    slab: int
    hole_wall: bool = False  # all its nodes are holes: the wall of a hole along the axis


@dataclass(frozen=True)
class Grid:
    """The xy lattice every field lives on: x = x0 + j·h, y = y0 + i·h, shape (ny, nx)."""

    x0: float
    y0: float
    h: float
    nx: int
    ny: int

    def points(self) -> tuple[np.ndarray, np.ndarray]:
        return np.meshgrid(self.x0 + self.h * np.arange(self.nx),
                           self.y0 + self.h * np.arange(self.ny))

    def window(self, bounds, margin: float) -> tuple[slice, slice]:
        x0, y0, x1, y1 = bounds
        j0 = max(int(math.floor((x0 - margin - self.x0) / self.h)), 0)
        j1 = min(int(math.ceil((x1 + margin - self.x0) / self.h)) + 1, self.nx)
        i0 = max(int(math.floor((y0 - margin - self.y0) / self.h)), 0)
        i1 = min(int(math.ceil((y1 + margin - self.y0) / self.h)) + 1, self.ny)
        return slice(i0, i1), slice(j0, j1)


# ----------------------------------------------------------------------------- fields


def _rings(geom) -> list[np.ndarray]:
    """Coordinates (k, 2) of every exterior and interior ring of a (multi)polygon."""
    out = []
    for poly in getattr(geom, "geoms", [geom]):
        if poly.is_empty or poly.geom_type != "Polygon":
            continue
        out.append(np.asarray(poly.exterior.coords)[:, :2])
        out += [np.asarray(r.coords)[:, :2] for r in poly.interiors]
    return out


def _boundary_samples(geom, spacing: float) -> np.ndarray:
    """(k, 2) points along every ring of ``geom`` no farther than ``spacing`` apart."""
    import shapely

    rings = _rings(geom)
    if not rings:
        c = shapely.centroid(geom)
        return np.array([[c.x, c.y]])
    out = []
    for r in rings:
        seg = np.diff(r, axis=0)
        lens = np.hypot(seg[:, 0], seg[:, 1])
        n = np.maximum(np.ceil(lens / spacing).astype(int), 1)
        t = np.concatenate([np.arange(k) / k for k in n])
        idx = np.repeat(np.arange(len(seg)), n)
        out.append(r[idx] + t[:, None] * seg[idx])
    return np.concatenate(out)


def rasterize(geom, grid: Grid, wi: slice, wj: slice) -> np.ndarray:
    """(rows, cols) bool: the grid nodes of the window (wi, wj) inside ``geom``, the same as
    ``shapely.contains_xy`` at those nodes. A scanline fill: every ring edge toggles the node
    right of where it crosses each row, and a running sum along the rows gives the even-odd
    parity; only the nodes where it changes within 3 × 3 (the band a node exactly on the boundary
    lies in: fandisk's straight walls run through grid columns) are asked shapely again.
    Linear in the window and the number of crossings, where point-in-polygon tests cost the
    window times the ring size (branch: 4 s of its 15 s of fields)."""
    import shapely
    from scipy.ndimage import maximum_filter, minimum_filter

    ni, nj = wi.stop - wi.start, wj.stop - wj.start
    toggle = np.zeros(ni * (nj + 1), np.int64)
    h = grid.h
    for r in _rings(geom):
        p, q = r[:-1], r[1:]
        lo = np.floor((np.minimum(p[:, 1], q[:, 1]) - grid.y0) / h).astype(np.int64) - wi.start
        hi = np.ceil((np.maximum(p[:, 1], q[:, 1]) - grid.y0) / h).astype(np.int64) - wi.start
        lo, hi = np.clip(lo, 0, ni - 1), np.clip(hi, 0, ni - 1)
        n = np.maximum(hi - lo + 1, 0)
        e = np.repeat(np.arange(len(p)), n)
        i = lo[e] + (np.arange(len(e)) - np.repeat(np.cumsum(n) - n, n))
        y = grid.y0 + h * (wi.start + i)  # as Grid.points computes it
        cross = (p[e, 1] > y) != (q[e, 1] > y)
        e, i, y = e[cross], i[cross], y[cross]
        xc = p[e, 0] + (y - p[e, 1]) * (q[e, 0] - p[e, 0]) / (q[e, 1] - p[e, 1])
        j = np.clip(np.ceil((xc - grid.x0) / h) - wj.start, 0, nj).astype(np.int64)
        toggle += np.bincount(i * (nj + 1) + j, minlength=len(toggle))
    inside = (np.cumsum(toggle.reshape(ni, nj + 1), axis=1)[:, :nj] & 1).astype(bool)
    # the 3 × 3 neighbourhood: a node on a hole's corner has edge nodes on both sides
    band = maximum_filter(inside, size=3) != minimum_filter(inside, size=3)
    bi, bj = np.nonzero(band)
    inside[bi, bj] = shapely.contains_xy(geom, grid.x0 + h * (wj.start + bj),
                                         grid.y0 + h * (wi.start + bi))
    return inside


def signed_distance(geom, grid: Grid) -> np.ndarray:
    """(ny, nx) signed distance to the region ``geom`` (negative inside), float32.

    Euclidean distance transform of the rasterised region (grid nodes inside ``geom``),
    moved by h/2 so the zero set lies between inside and outside nodes: 1-Lipschitz on the
    grid, within h/2 of the true distance. Windowed where that is exact: the region is
    rasterised in a window around it, and the distance inside it (to the nearest outside
    node, never farther than the window's frame) is transformed in that window only; the
    distance outside it (to the nearest inside node) needs the whole grid.
    """
    import shapely
    from scipy.ndimage import distance_transform_edt

    if geom.is_empty or not geom.area > 0:  # a loop with no inside: no material anywhere
        return np.full((grid.ny, grid.nx), 1e3, np.float32)
    wi, wj = grid.window(geom.bounds, 2 * grid.h)
    inside = np.zeros((grid.ny, grid.nx), bool)
    inside[wi, wj] = rasterize(geom, grid, wi, wj)
    if not inside.any():  # smaller than a grid cell: distance to its centre
        c = shapely.centroid(geom)
        return point_distance([[c.x, c.y]], grid)
    h = grid.h
    out = distance_transform_edt(~inside, sampling=h).astype(np.float32)
    out -= np.float32(0.5 * h)
    # the window's frame lies outside (2 cells beyond the bounds), so within it every inside
    # node's nearest outside node is found
    sub = inside[wi, wj]
    d_in = distance_transform_edt(sub, sampling=h).astype(np.float32) - np.float32(0.5 * h)
    out[wi, wj][sub] = -d_in[sub]
    return out


def point_distance(points, grid: Grid) -> np.ndarray:
    """(ny, nx) distance to the nearest of ``points`` (k, 2)."""
    from scipy.spatial import cKDTree

    X, Y = grid.points()
    d, _ = cKDTree(np.asarray(points, float)).query(np.column_stack([X.ravel(), Y.ravel()]))
    return d.reshape(X.shape).astype(np.float32)


# ----------------------------------------------------------------------------- graph


def _loop_polygon(vertices, loop):
    import shapely

    xy = np.asarray(vertices)[np.asarray(loop), :2]
    poly = shapely.Polygon(xy)
    area = 0.5 * float(np.sum(xy[:, 0] * np.roll(xy[:, 1], -1) - np.roll(xy[:, 0], -1) * xy[:, 1]))
    if not poly.is_valid:
        poly = shapely.make_valid(poly)
        poly = shapely.union_all([g for g in getattr(poly, "geoms", [poly])
                                  if g.geom_type in ("Polygon", "MultiPolygon")])
    return poly, area < 0


def _apex(layered: LayeredMesh, layer: int, top: bool, h: float):
    """(z, polygon or None, points) of a layer's virtual apex node on its missing side."""
    import shapely

    v, f = layered.vertices, layered.faces[layered.face_layer == layer]
    zf = v[f, 2]
    z = float(zf.max() if top else zf.min())
    eps = 1e-6 * max(1.0, abs(z))
    at = np.abs(zf - z) <= eps
    flat = f[at.all(axis=1)]
    if len(flat):
        tris = [shapely.Polygon(v[t, :2]) for t in flat]
        poly = shapely.union_all([t for t in tris if t.area > 0])
        if not poly.is_empty and poly.area > h * h:
            return z, poly, None
    pts = v[np.unique(f[at]), :2]
    return z, shapely.Point(pts.mean(axis=0)).buffer(h), pts


#: apex heights are rounded to this fraction of the slab height (from the layer's plane),
#: so no two grid levels are closer: marching cubes in a very thin level gap makes
#: near-vertical slivers whose normals are noise (spot: f·n_z = 0 between 194.35 and 194.38)
APEX_STEP = 0.25


def _snap_apex(z: float, layered: LayeredMesh, layer: int, top: bool) -> float:
    """``z`` on the lattice plane ± j·APEX_STEP·Δz of the layer's slab (1 ≤ j < 1/APEX_STEP:
    an apex off the far plane, so it does not touch the slices of that plane)."""
    hs = layered.heights
    k = int(layered.layer_slab[layer])  # slab k lies between heights[k-1] and heights[k]
    # the slab's own height (planes added where a layer joins both ways make thinner ones);
    # the caps' lattice steps by the thinnest slab
    if 1 <= k < len(hs):
        dz = float(hs[k] - hs[k - 1])
    else:
        dz = float(np.diff(hs).min()) if len(hs) > 1 else float(np.ptp(layered.vertices[:, 2]))
    q = APEX_STEP * dz
    jmax = round(1 / APEX_STEP) - 1
    if top:
        base = float(hs[k - 1]) if k >= 1 else float(hs[0]) - dz * math.ceil(
            (hs[0] - z) / dz + 1e-9)
        return base + q * min(max(1, round((z - base) / q)), jmax if k < len(hs) else 10**6)
    base = float(hs[k]) if k < len(hs) else float(hs[-1]) + dz * math.ceil(
        (z - hs[-1]) / dz + 1e-9)
    return base - q * min(max(1, round((base - z) / q)), jmax if k >= 1 else 10**6)


def _apex_nodes(nodes: list, z: float, hole: bool, poly) -> list[int]:
    """Append a cap's apex to ``nodes``; its ids. A flat end cap with holes through it (a
    bowl's or a cup's rim, the top of a plate with holes) is one filled outer node and one
    hole node per hole, like the slices it caps: its outer loops are then bounded by the
    filled face, and its holes by the holes under them (``_edges``). One ring node bounded the
    outer loop under it to the ring inset c·Δz, the loop under that to the inset again, until
    the outer loops vanished (a bowl's bottom, carved away)."""
    import shapely

    parts = [g for g in getattr(poly, "geoms", [poly]) if isinstance(g, shapely.Polygon)]
    rings = [r for g in parts for r in g.interiors]
    if hole or not rings:
        nodes.append(_Node(-1, z, hole, poly))
        return [len(nodes) - 1]
    ids = [len(nodes)]
    nodes.append(_Node(-1, z, False, shapely.union_all([shapely.Polygon(g.exterior)
                                                         for g in parts])))
    for r in rings:
        ids.append(len(nodes))
        nodes.append(_Node(-1, z, True, shapely.Polygon(r)))
    return ids


def _build_graph(layered: LayeredMesh, seg: Segmentation, h: float):
    """Nodes (loops + apexes), per-layer sides, and per-side hole → outer-loop assignment."""
    nodes: list[_Node] = []
    apex_pts: dict[int, np.ndarray] = {}
    lower: dict[int, list[int]] = {}
    upper: dict[int, list[int]] = {}
    for si, s in enumerate(layered.slices):
        poly, hole = _loop_polygon(layered.vertices, s.loop)
        nid = len(nodes)
        nodes.append(_Node(int(s.plane), float(layered.heights[s.plane]), hole, poly, si))
        if s.above >= 0:
            lower.setdefault(int(s.above), []).append(nid)
        if s.below >= 0:
            upper.setdefault(int(s.below), []).append(nid)
    sides = []
    for lid in range(layered.n_layers):
        if not np.any(layered.face_layer == lid):
            continue
        lo, hi = list(lower.get(lid, [])), list(upper.get(lid, []))
        apex_lo, apex_hi = not lo, not hi
        # the apex of a cap whose other side is hole loops only (the floor or ceiling of a
        # blind hole along the axis) is a hole too: the material lies outside it
        if apex_lo:
            z, poly, pts = _apex(layered, lid, False, h)
            z = _snap_apex(z, layered, lid, False)
            hole = bool(hi) and all(nodes[n].hole for n in hi)
            lo = _apex_nodes(nodes, z, hole, poly)
            if pts is not None:
                apex_pts[lo[0]] = pts
        if apex_hi:
            z, poly, pts = _apex(layered, lid, True, h)
            z = _snap_apex(z, layered, lid, True)
            hole = bool(lo) and all(nodes[n].hole for n in lo)
            hi = _apex_nodes(nodes, z, hole, poly)
            if pts is not None:
                apex_pts[hi[0]] = pts
        z_lo, z_hi = nodes[lo[0]].z, nodes[hi[0]].z
        if not z_hi > z_lo:
            continue
        sides.append(_LayerSides(lid, int(seg.f[lid]), tuple(lo), tuple(hi), z_lo, z_hi,
                                 apex_lo, apex_hi, int(layered.layer_slab[lid]),
                                 all(nodes[n].hole for n in lo + hi)))
    return nodes, sides, apex_pts


def _components(nodes, side) -> dict[int, list[int]]:
    """{outer-loop node: its hole nodes} of one layer side (a hole goes to the outer loop it
    overlaps most; a side of holes only has the key -1)."""
    outers = [n for n in side if not nodes[n].hole]
    comp: dict[int, list[int]] = {n: [] for n in outers}
    for n in side:
        if not nodes[n].hole:
            continue
        if not outers:
            comp.setdefault(-1, []).append(n)
            continue
        ov = [nodes[n].polygon.intersection(nodes[o].polygon).area for o in outers]
        comp[outers[int(np.argmax(ov))]].append(n)
    return comp


def _edges(nodes, sides, c: float):
    """Difference constraints (outer node, inner node, d): φ'_inner ≥ φ'_outer + d."""
    edges = []
    for ly in sides:
        inner, outer = (ly.upper, ly.lower) if ly.f > 0 else (ly.lower, ly.upper)
        d = c * (ly.z_hi - ly.z_lo)
        comp = _components(nodes, outer)
        outers = [o for o in comp if o >= 0]
        if ly.hole_wall:  # a hole's wall on its own: each inner hole against every outer one
            edges += [(a, b, d) for b in inner for a in outer]
            continue
        own = _components(nodes, inner)
        for b in inner:
            if nodes[b].hole:
                continue
            pb = nodes[b].polygon
            if outers:
                score = [(pb.intersection(nodes[o].polygon).area, -pb.distance(nodes[o].polygon))
                         for o in outers]
                best = outers[max(range(len(outers)), key=lambda k: score[k])]
                holes = comp[best]
            else:
                best, holes = -1, comp.get(-1, [])
            edges += [(best, b, d)] if best >= 0 else []
            # a hole of the outer side bounds the hole of b that covers it (hole against hole:
            # both regions are an outer field cut by hole fields, so that keeps them nested);
            # one that no hole of b covers carves b itself
            for a in holes:
                pa = nodes[a].polygon
                ov = [(pa.intersection(nodes[k].polygon).area, k) for k in own.get(b, [])]
                area, k = max(ov, default=(0.0, -1))
                edges.append((a, k if area > 0 else b, d))
    return edges


def _topological(n: int, edges) -> list[int]:
    from collections import deque

    indeg = np.zeros(n, int)
    out: dict[int, list[int]] = {}
    for a, b, _ in edges:
        indeg[b] += 1
        out.setdefault(a, []).append(b)
    queue = deque(int(i) for i in np.flatnonzero(indeg == 0))
    order = []
    while queue:
        a = queue.popleft()
        order.append(a)
        for b in out.get(a, []):
            indeg[b] -= 1
            if indeg[b] == 0:
                queue.append(b)
    if len(order) != n:
        raise GeometryError("the layer constraints form a cycle; this layered mesh is invalid")
    return order


def carve(phi: list[np.ndarray], edges, order) -> list[np.ndarray]:
    """Smallest feasible fields ≥ ``phi`` (material only removed): max pass along the DAG."""
    out = [p.copy() for p in phi]
    parents: dict[int, list] = {}
    for a, b, d in edges:
        parents.setdefault(b, []).append((a, d))
    for b in order:
        for a, d in parents.get(b, ()):
            np.maximum(out[b], out[a] + np.float32(d), out=out[b])
    return out


def fill(phi: list[np.ndarray], edges, order) -> list[np.ndarray]:
    """Largest feasible fields ≤ ``phi`` (material only added): min pass against the DAG."""
    out = [p.copy() for p in phi]
    children: dict[int, list] = {}
    for a, b, d in edges:
        children.setdefault(a, []).append((b, d))
    for a in reversed(order):
        for b, d in children.get(a, ()):
            np.minimum(out[a], out[b] - np.float32(d), out=out[a])
    return out


def constraint_violation(phi: list[np.ndarray], edges) -> float:
    """Largest φ_outer + d − φ_inner over all constraints and columns (≤ 0: feasible)."""
    worst = -np.inf
    for a, b, d in edges:
        worst = max(worst, float(np.max(phi[a] + np.float32(d) - phi[b])))
    return worst



# ----------------------------------------------------------------------------- separation
#
# Different layers of one slab must stay apart in the derived mesh (a contracting and an
# expanding cone joined in one slab are no stack of cones), and so must the loops of one
# plane. Marching cubes sees the fields only at the grid levels, so "apart" has to hold
# between the material of two layers at one level and at the next: no cell may hold both,
# which a gap of SEPARATION_CELLS cells guarantees for 1-Lipschitz fields. At the planes
# and apexes the fields are the nodes' own, so the nodes get a Voronoi barrier against
# each other before they are blended; at the levels between, a layer's field is raised
# (material taken away) only as far as its inner side allows without moving (``_separate``),
# and the node barrier leaves room for that by the slope offset c·(distance to the inner side).


def _slab_levels(sides, levels, heights) -> dict[int, np.ndarray]:
    """{slab: indices into ``levels`` of the levels in it (its planes included)}."""
    hs = np.asarray(heights, float)
    eps = 1e-9 * max(1.0, float(np.abs(levels).max(initial=1.0)))
    out = {}
    for ly in sides:
        k = ly.slab
        if k in out:
            continue
        lo = hs[k - 1] if k >= 1 else -np.inf
        hi = hs[k] if k < len(hs) else np.inf
        out[k] = np.flatnonzero((levels >= lo - eps) & (levels <= hi + eps))
    return out


def _in_range(ly, z: float) -> bool:
    eps = 1e-9 * max(1.0, abs(z))
    return ly.z_lo - eps <= z <= ly.z_hi + eps


def _anchor(nodes, ly, z: float, c: float) -> tuple[list[int], float]:
    """(outer nodes, offset) that bound a layer's field at level ``z`` from above once its
    nodes are fixed: at its two sides the side's own loops; between them its inner side less
    c·(distance to it), the most the field there can be raised without moving that side."""
    eps = 1e-9 * max(1.0, abs(z))
    if abs(z - ly.z_lo) <= eps:
        side, off = ly.lower, 0.0
    elif abs(z - ly.z_hi) <= eps:
        side, off = ly.upper, 0.0
    else:
        side = ly.upper if ly.f > 0 else ly.lower
        off = c * abs((ly.z_hi if ly.f > 0 else ly.z_lo) - z)
    return [n for n in side if not nodes[n].hole], off


def separation_gaps(nodes, sides, heights, c: float, gap: float) -> dict[tuple[int, int], float]:
    """{(node a, node b): G}: φ'_a + φ'_b ≥ G keeps the loops of one plane ``gap`` apart and
    leaves ``_separate`` room to keep every two layers of a slab ``gap`` apart at each grid
    level and the next."""
    out: dict[tuple[int, int], float] = {}

    def put(a: int, b: int, g: float) -> None:
        key = (min(a, b), max(a, b))
        out[key] = max(out.get(key, -np.inf), g)

    by_plane: dict[int, list[int]] = {}
    for nid, nd in enumerate(nodes):
        if nd.plane >= 0 and not nd.hole:
            by_plane.setdefault(nd.plane, []).append(nid)
    for ids in by_plane.values():
        for i, a in enumerate(ids):
            for b in ids[i + 1:]:
                put(a, b, gap)
    levels, _ = _levels(sides, heights, gap / SEPARATION_CELLS)
    slab_levels = _slab_levels(sides, levels, heights)
    by_slab: dict[int, list] = {}
    for ly in sides:
        if not ly.hole_wall:
            by_slab.setdefault(ly.slab, []).append(ly)
    for k, lys in by_slab.items():
        lv = levels[slab_levels[k]]
        for p, la in enumerate(lys):
            for lb in lys[p + 1:]:
                ia = [i for i, z in enumerate(lv) if _in_range(la, z)]
                ib = [j for j, z in enumerate(lv) if _in_range(lb, z)]
                for i in ia:
                    na, oa = _anchor(nodes, la, float(lv[i]), c)
                    for j in ib:
                        if abs(i - j) > 1:
                            continue
                        nb, ob = _anchor(nodes, lb, float(lv[j]), c)
                        for a in na:
                            for b in nb:
                                if a != b:
                                    put(a, b, gap + oa + ob)
    return out


def node_barriers(phi, gaps: dict, projections) -> list:
    """Per node the Voronoi barrier max_b ½(φ_a − φ_b) + G_ab/2 of the input fields ``phi``
    (None: no pair of it needs one): 1-Lipschitz, and the barriers of two partners sum to
    ≥ G_ab, so fields raised above them keep the pair apart. A pair that every one of
    ``projections`` (lists of fields) already keeps apart needs none (raising other nodes
    and carving again only raise fields, so it stays apart)."""
    out = [None] * len(phi)
    for (a, b), g in gaps.items():
        if all(float(np.min(f[a] + f[b])) >= g for f in projections):
            continue
        for n, m in ((a, b), (b, a)):
            val = np.float32(0.5) * (phi[n] - phi[m]) + np.float32(0.5 * g)
            out[n] = val if out[n] is None else np.maximum(out[n], val)
    return out


def _raise(fields, barriers):
    return [f if b is None else np.maximum(f, b) for f, b in zip(fields, barriers, strict=True)]


# ----------------------------------------------------------------------------- projection


@dataclass(frozen=True)
class Projection:
    """The projected fields and the graph they satisfy (before meshing)."""

    grid: Grid
    nodes: tuple
    sides: tuple
    edges: tuple
    fields: tuple  # φ' per node
    c: float
    gap: float = 0.0  # mm kept between the loops of one plane and the layers of one slab


def input_fields(layered: LayeredMesh, seg: Segmentation, *, c: float, blend: float,
                 grid_mm: float) -> tuple:
    """(nodes, sides, grid, φ per node): the graph and the input's signed distance fields,
    on a grid wide enough for the fill to grow a cone's base by c·(its height) around its
    top. They do not depend on the separation gap or the smoothing, so a projection done
    again (a coarser mesh) reuses them."""
    v = layered.vertices
    height = float(np.ptp(v[:, 2]))
    h = float(grid_mm)
    nodes, sides, apex_pts = _build_graph(layered, seg, h)
    margin = c * height * max(blend, 0.5) + 4 * h
    lo, hi = v[:, :2].min(axis=0) - margin, v[:, :2].max(axis=0) + margin
    nx, ny = (np.ceil((hi - lo) / h).astype(int) + 1)
    grid = Grid(float(lo[0]), float(lo[1]), h, int(nx), int(ny))
    phi = []
    for nid, nd in enumerate(nodes):
        if nid in apex_pts:
            field = point_distance(apex_pts[nid], grid)
        else:
            field = signed_distance(nd.polygon, grid)
        phi.append(-field if nd.hole else field)
    return nodes, sides, grid, phi


def project_fields(layered: LayeredMesh, seg: Segmentation, *, a_min: float,
                   grid_mm: float = GRID_MM, blend: float = BLEND, gap: float | None = None,
                   barrier: bool = True, smooth: float | None = None,
                   raw: tuple | None = None, sample: int = 1) -> Projection:
    """Fields, graph and the blended projection (module docstring); ``gap`` (mm, default
    SEPARATION_CELLS marching-cubes cells of MESH_MM) keeps the loops of one plane and the
    layers of one slab apart; ``barrier=False`` lets the fill grow them into each other (for
    tests that show why it is there);
    ``smooth`` is the σ (mm) of the Gaussian on the result (default: one grid spacing;
    hourglass carved at w = 0: min f·n_z 0.198 without, 0.227 with σ = 0.5 mm); ``raw``:
    ``input_fields`` of the same analysis, slope and grid (computed when not given);
    ``sample``: the fields are returned on every sample-th node in x and y only (their grid
    then has sample·h spacing; the nodes marching cubes reads with that stride, smoothed at
    the full resolution all the same: the second Gaussian pass runs on the kept rows only)."""
    if not 0.0 < a_min < 1.0:
        raise SolverError(f"a_min must lie in (0, 1), got {a_min:g}; try 0.05-0.3")
    if not 0.0 <= blend <= 1.0:
        raise SolverError(f"blend weight must lie in [0, 1], got {blend:g}")
    c = a_min / math.sqrt(1.0 - a_min * a_min)
    h = float(grid_mm)
    if gap is None:
        gap = SEPARATION_CELLS * max(1, round(MESH_MM / h)) * h
    nodes, sides, grid, phi = raw if raw is not None else input_fields(layered, seg, c=c,
                                                                     blend=blend, grid_mm=h)
    edges = _edges(nodes, sides, c)
    order = _topological(len(nodes), edges)
    carved = carve(phi, edges, order)
    filled = fill(phi, edges, order)
    if barrier:
        # loops of one plane and layers of one slab kept ``gap`` apart (see separation_gaps):
        # both projections are raised to the barriers and carved again to stay feasible, so
        # their blend and its Gaussian (pair sums are linear) keep every pair apart
        gaps = separation_gaps(nodes, sides, layered.heights, c, gap)
        bars = node_barriers(phi, gaps, (carved, filled))
        carved = carve(_raise(carved, bars), edges, order)
        filled = carve(_raise(filled, bars), edges, order)
    w = np.float32(blend)
    fields = [w * f + (np.float32(1) - w) * k for f, k in zip(filled, carved, strict=True)]
    smooth = h if smooth is None else float(smooth)
    if smooth > 0:
        # one Gaussian for every field: a probability kernel keeps each difference
        # constraint (linear, shift-invariant) and 1-Lipschitz, and rounds the creases of
        # max / min whose marching-cubes chords would tilt below the slope bound
        # (separable: rows filtered, every sample-th kept, then columns: the full-resolution
        # Gaussian at the kept nodes exactly, for about half its cost when sample > 1)
        from scipy.ndimage import gaussian_filter1d

        sig, k = smooth / h, max(int(sample), 1)
        fields = [gaussian_filter1d(gaussian_filter1d(f, sig, axis=0, mode="nearest")[::k],
                                    sig, axis=1, mode="nearest")[:, ::k] for f in fields]
    k = max(int(sample), 1)
    if k > 1:
        fields = [f if smooth > 0 else f[::k, ::k] for f in fields]
        ny, nx = fields[0].shape
        grid = Grid(grid.x0, grid.y0, grid.h * k, nx, ny)
    return Projection(grid, tuple(nodes), tuple(sides), tuple(edges), tuple(fields), c,
                      float(gap) if barrier else 0.0)


def _side_field(proj: Projection, side) -> np.ndarray:
    comp = _components(proj.nodes, side)
    parts = []
    for outer, holes in comp.items():
        ids = ([outer] if outer >= 0 else []) + holes
        parts.append(np.max(np.stack([proj.fields[i] for i in ids]), axis=0))
    return np.min(np.stack(parts), axis=0)


# ----------------------------------------------------------------------------- meshing


def _hole_owner(nodes, sides) -> dict[int, int]:
    """{side index of a layer made of hole loops only: side index of the layer of its slab
    whose loops it overlaps most}. The wall of a hole along the axis is a layer of its own
    (it meets the outer wall only in a cap), and its material is outside it, so it cuts
    into that layer's material (max) instead of adding to the union (min)."""
    import shapely

    def region(ly):
        return shapely.union_all([nodes[n].polygon for n in ly.lower + ly.upper])

    owner = {}
    for i, ly in enumerate(sides):
        if not ly.hole_wall:
            continue
        hole = region(ly)
        best, score = -1, 0.0
        for j, other in enumerate(sides):
            if j == i or other.slab != ly.slab or other.hole_wall:
                continue
            ov = hole.intersection(region(other)).area
            if ov > score:
                best, score = j, ov
        if best >= 0:
            owner[i] = best
        else:
            log.warning("hole wall layer %d lies in no layer of its slab; left out", ly.layer)
    return owner


def _levels(sides, heights, cell: float) -> tuple[np.ndarray, float]:
    """Grid levels: the planes, the apexes and one lattice step beyond each apex (where the
    field is empty, so a flat lid or floor closes flat), and in a slab that a hole wall cuts
    steps of the apex lattice between its planes, at least ``cell`` (the mesh spacing) apart.

    Marching cubes interpolates the union's field between two levels, but where a hole cuts
    its layer that field is the larger of two; across a whole slab the interpolated maximum
    is not the maximum of the interpolated fields, and a wall thinner than the slab came out
    with flat steps joining its two sides (a 4 mm bowl in 5 mm slabs: a layer of both
    directions). Levels closer than the mesh spacing tilt the chords' normals instead (a
    torus along its hole, in 2.5 mm slabs on 1.5 mm cells: 1470 faces below the bound)."""
    hs = np.asarray(heights, float)
    pad = APEX_STEP * (float(np.diff(hs).min()) if len(hs) > 1 else 1.0)  # thinnest slab
    zs = set(float(z) for z in heights)
    lattice = round(1 / APEX_STEP)
    for k in {ly.slab for ly in sides if ly.hole_wall}:
        if not 1 <= k < len(hs):
            continue
        dz = float(hs[k] - hs[k - 1])
        steps = max((n for n in range(1, lattice + 1) if lattice % n == 0 and dz / n >= cell),
                    default=1)
        zs |= {float(hs[k - 1] + j * dz / steps) for j in range(1, steps)}
    for ly in sides:
        zs |= {ly.z_lo, ly.z_hi}
        if ly.apex_lo:
            zs.add(ly.z_lo - pad)
        if ly.apex_hi:
            zs.add(ly.z_hi + pad)
    levels = np.array(sorted(zs))
    keep = np.concatenate([[True], np.diff(levels) > 1e-6 * pad])
    return levels[keep], pad


def _level_fields(proj: Projection, levels, heights, sub) -> dict[tuple[int, int], np.ndarray]:
    """{(side index, level index): the layer's field at that level} (on the ``sub`` nodes):
    its two sides' fields interpolated in z, then the layers of each slab kept apart at the
    levels between its planes (``_separate``)."""
    side_lo = [_side_field(proj, ly.lower)[sub] for ly in proj.sides]
    side_hi = [_side_field(proj, ly.upper)[sub] for ly in proj.sides]
    vals: dict[tuple[int, int], np.ndarray] = {}
    for i, ly in enumerate(proj.sides):
        for k in np.flatnonzero((levels >= ly.z_lo - 1e-12) & (levels <= ly.z_hi + 1e-12)):
            t = np.float32((levels[k] - ly.z_lo) / (ly.z_hi - ly.z_lo))
            vals[i, int(k)] = (1 - t) * side_lo[i] + t * side_hi[i]
    if proj.gap > 0:
        by_slab: dict[int, list[int]] = {}
        for i, ly in enumerate(proj.sides):
            if not ly.hole_wall:
                by_slab.setdefault(ly.slab, []).append(i)
        slab_levels = _slab_levels(proj.sides, levels, heights)
        for k, idx in by_slab.items():
            if len(idx) > 1:
                _separate(proj, idx, levels, slab_levels[k], vals, side_lo, side_hi)
    return vals


def _separate(proj: Projection, idx, levels, lv, vals, side_lo, side_hi) -> None:
    """Keep the layers ``idx`` of one slab proj.gap apart at each of its levels ``lv`` and
    the next, in place: a layer's field between its sides is raised (never above what its
    inner side allows: U = inner − c·distance), A first by half the overlap and all that B
    cannot take, then B by what is left; each layer is then carved along its levels again.
    ``separation_gaps`` gave the nodes room, so U_A + U_B ≥ gap and nothing is left over."""
    c, g = np.float32(proj.c), np.float32(proj.gap)
    cap: dict[tuple[int, int], np.ndarray] = {}
    free: dict[int, list[int]] = {}  # interior levels (index into levels) of each layer
    for i in idx:
        ly = proj.sides[i]
        inner, z_in = (side_hi[i], ly.z_hi) if ly.f > 0 else (side_lo[i], ly.z_lo)
        for k in lv:
            if (i, int(k)) not in vals:
                continue
            z = float(levels[k])
            node = abs(z - ly.z_lo) <= 1e-9 * max(1, abs(z)) or \
                abs(z - ly.z_hi) <= 1e-9 * max(1, abs(z))
            cap[i, int(k)] = vals[i, int(k)] if node else inner - c * np.float32(abs(z_in - z))
            if not node:
                free.setdefault(i, []).append(int(k))

    def chain(i: int) -> None:  # φ(inner-ward level) ≥ φ(outer-ward level) + c·Δz
        ks = [int(k) for k in lv if (i, int(k)) in vals]
        if proj.sides[i].f < 0:
            ks = ks[::-1]
        for prev, k in zip(ks, ks[1:], strict=False):
            if k in free.get(i, ()):
                dz = np.float32(abs(levels[k] - levels[prev]))
                np.maximum(vals[i, k], vals[i, prev] + c * dz, out=vals[i, k])

    def near(i: int, k: int, j: int) -> list[int]:
        return [m for m in (k - 1, k, k + 1) if (j, m) in vals and m in lv]

    for p, a in enumerate(idx):
        for b in idx[p + 1:]:
            for k in free.get(a, ()):
                adj = near(a, k, b)
                if not adj:
                    continue
                low_b = np.min(np.stack([vals[b, m] for m in adj]), axis=0)
                low_cap = np.min(np.stack([cap[b, m] for m in adj]), axis=0)
                need = np.maximum(np.float32(0.5) * (vals[a, k] - low_b) + g / 2, g - low_cap)
                np.maximum(vals[a, k], np.minimum(need, cap[a, k]), out=vals[a, k])
            chain(a)
            for k in free.get(b, ()):
                adj = near(b, k, a)
                if not adj:
                    continue
                need = g - np.min(np.stack([vals[a, m] for m in adj]), axis=0)
                np.maximum(vals[b, k], np.minimum(need, cap[b, k]), out=vals[b, k])
            chain(b)


def derived_mesh(proj: Projection, heights, *, stride: int = 1
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Marching cubes of the union of the layers' interpolated fields (on every
    ``stride``-th grid node in x and y; the levels are the planes and apexes).

    Returns vertices (n, 3), outward faces (m, 3), the levels (z of every grid level) and
    the origin layer of every face (the layer whose field is nearest zero at its centroid).
    """
    from skimage.measure import marching_cubes

    g = proj.grid
    s = max(int(stride), 1)
    hm = g.h * s
    levels, _ = _levels(proj.sides, heights, hm)
    if proj.gap > 0 and proj.gap < math.sqrt(2) * hm * (1 + 1e-6):
        raise SolverError(f"layers kept {proj.gap:.3g} mm apart cannot be meshed {hm:.3g} mm "
                          "apart (they could join); project with a larger gap")
    sub = (slice(None, None, s), slice(None, None, s))
    vals = _level_fields(proj, levels, heights, sub)
    # no layer at a level: far outside, so a flat lid or floor next to it stays flat
    empty = np.float32(1e6 * hm)
    ny, nx = proj.fields[0][sub].shape
    vol = np.full((len(levels) + 2, ny, nx), empty, np.float32)
    owner = _hole_owner(proj.nodes, proj.sides)
    for k in range(len(levels)):
        val = {i: vals[i, k] for i in range(len(proj.sides)) if (i, k) in vals}
        for i, j in owner.items():
            if i in val and j in val:
                val[j] = np.maximum(val[j], val[i])
        for i, v in val.items():
            if i not in owner:
                np.minimum(vol[k + 1], v, out=vol[k + 1])
    # no crossing on or next to a grid node (that would leave slivers with no direction)
    snap = np.float32(0.05 * hm)
    near = np.abs(vol) < snap
    vol[near] = np.where(vol[near] < 0, -snap, snap)
    vol[:, :, [0, -1]] = empty
    vol[:, [0, -1], :] = empty
    if not vol.min() < 0:
        raise SolverError("the projected shape is empty (every slice vanished); try a larger "
                          "blend, more cones or a smaller --a-min")
    verts, faces, _, _ = marching_cubes(vol, level=0.0, allow_degenerate=False)
    zl = np.concatenate([[levels[0] - 1.0], levels, [levels[-1] + 1.0]])
    z = np.interp(verts[:, 0], np.arange(len(zl)), zl)
    # a vertex on a level sits exactly on it (marching cubes returns float32-rounded indices)
    kz = np.rint(verts[:, 0])
    on = np.abs(verts[:, 0] - kz) < 1e-4
    z[on] = zl[kz[on].astype(int)]
    xyz = np.column_stack([g.x0 + hm * verts[:, 2], g.y0 + hm * verts[:, 1], z])
    faces = np.asarray(faces, np.int64)
    a, b, cc = xyz[faces[:, 0]], xyz[faces[:, 1]], xyz[faces[:, 2]]
    if np.einsum("ij,ij->i", a, np.cross(b, cc)).sum() < 0:
        faces = faces[:, ::-1].copy()
    origin = _face_origin(proj, xyz, faces, levels, vals, hm, heights, owner, empty)
    return xyz, faces, levels, origin


def one_body(xyz, faces, origin) -> tuple[np.ndarray, np.ndarray, np.ndarray, str, float]:
    """The derived mesh's largest body (by area), what was left out ("" if nothing) and its
    share of the area.

    The input is one body, but the projection can cut what holds a part: a layer whose
    loops on both sides are apart and join only between the two planes (cow along its K = 2
    axis: two hoof tips, 412 faces, left hanging in the air). Nothing could hold such a
    piece, and its springs would make a plan whose holders do not join into one object.
    (A join the segmentation turned the wrong way, cow's tail and suzanne's ears at K = 6,
    is no longer made: ``segmentation.forced_orientation``.)"""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    m = len(faces)
    if m == 0:
        return xyz, faces, origin, "", 0.0
    rows = np.repeat(np.arange(m), 3)
    graph = coo_matrix((np.ones(3 * m), (rows, faces.ravel() + m)),
                       shape=(m + len(xyz), m + len(xyz)))
    n, label = connected_components(graph, directed=False)
    label = label[:m]
    if len(np.unique(label)) <= 1:
        return xyz, faces, origin, "", 0.0
    tri = xyz[faces]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    per = np.bincount(label, weights=area, minlength=n)
    keep = label == int(np.argmax(per))
    used = np.unique(faces[keep])
    remap = np.full(len(xyz), -1, np.int64)
    remap[used] = np.arange(len(used))
    lost = ~keep
    at = tri[lost].reshape(-1, 3).mean(axis=0) + 0.0  # no "-0"
    note = (f"the projected shape came apart: {len(np.unique(label[lost]))} piece(s) of "
            f"{int(lost.sum())} faces ({100 * area[lost].sum() / area.sum():.1f} % of the "
            f"area) around ({at[0]:.0f}, {at[1]:.0f}, {at[2]:.0f}) mm are left out: nothing "
            "could hold them")
    return xyz[used], remap[faces[keep]], origin[keep], note, float(area[lost].sum() / area.sum())


def _face_origin(proj, xyz, faces, levels, vals, hm, heights, owner, empty) -> np.ndarray:
    """Layer (index into proj.sides) of the face's slab that is lowest at the grid node under
    its centroid on the two levels around it: the layer whose material the face bounds
    (the layers of a slab are apart, so no other one comes near zero in that cell; between an
    apex and the next level the face is the apex layer's, whatever lies above it). A hole
    wall's face is the hole's where the hole cuts."""
    g = proj.grid
    cen = xyz[faces].mean(axis=1)
    slab = np.searchsorted(np.asarray(heights, float), cen[:, 2])
    fz = np.interp(cen[:, 2], levels, np.arange(len(levels)))
    k0 = np.clip(np.floor(fz).astype(int), 0, len(levels) - 1)
    k1 = np.clip(k0 + 1, 0, len(levels) - 1)
    any_f = next(iter(vals.values()))
    j = np.clip(np.rint((cen[:, 0] - g.x0) / hm).astype(int), 0, any_f.shape[1] - 1)
    i = np.clip(np.rint((cen[:, 1] - g.y0) / hm).astype(int), 0, any_f.shape[0] - 1)

    def value(s: int) -> np.ndarray:
        out = np.full(len(faces), np.inf, np.float32)
        sel = np.flatnonzero(slab == proj.sides[s].slab)
        a = np.full(len(sel), empty, np.float32)
        b = np.full(len(sel), empty, np.float32)
        for kk in np.unique(np.concatenate([k0[sel], k1[sel]])):
            if (s, int(kk)) not in vals:
                continue
            f = vals[s, int(kk)]
            m0, m1 = k0[sel] == kk, k1[sel] == kk
            a[m0] = f[i[sel][m0], j[sel][m0]]
            b[m1] = f[i[sel][m1], j[sel][m1]]
        out[sel] = np.minimum(a, b)
        return out

    n = len(proj.sides)
    raw = {s: value(s) for s in range(n)}
    holes_of: dict[int, list[int]] = {}
    for h, o in owner.items():
        holes_of.setdefault(o, []).append(h)
    best = np.full(len(faces), np.inf, np.float32)
    origin = np.full(len(faces), -1, np.int64)
    for s in range(n):
        if s in owner:
            continue
        eff = raw[s]
        for h in holes_of.get(s, ()):
            eff = np.maximum(eff, raw[h])
        better = eff < best
        best[better] = eff[better]
        origin[better] = s
    for s, hs in holes_of.items():  # where a hole cuts its layer, the face is the hole's
        mine = origin == s
        for h in hs:
            # (only on the levels the hole spans: beyond its floor it has no field, and
            # "empty" there is no hole; credited to it, the outer wall under a cup's floor
            # became end caps, which no slope check sees)
            cut = mine & (raw[h] > raw[s]) & (raw[h] < empty)
            origin[cut] = h
    return origin


# ----------------------------------------------------------------------------- re-layering


def relayer(vertices, faces, heights) -> LayeredMesh:
    """The ``LayeredMesh`` of a mesh whose faces each lie between two consecutive planes
    and whose plane crossings are its own edges (``derived_mesh``): layers are the
    edge-connected face sets of each slab, slices the loops of edges on each plane."""
    import trimesh
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    v = np.asarray(vertices, float)
    f = np.asarray(faces, np.int64)
    heights = np.asarray(heights, float)
    zc = v[f, 2].mean(axis=1)
    slab = np.searchsorted(heights, zc)
    vp = np.full(len(v), -1, np.int64)
    k = np.searchsorted(heights, v[:, 2])
    kk = np.clip(k, 0, len(heights) - 1)
    vp[heights[kk] == v[:, 2]] = kk[heights[kk] == v[:, 2]]
    adj = trimesh.graph.face_adjacency(faces=f)
    same = slab[adj[:, 0]] == slab[adj[:, 1]]
    m = len(f)
    graph = coo_matrix((np.ones(int(same.sum())), (adj[same, 0], adj[same, 1])), shape=(m, m))
    _, face_layer = connected_components(graph, directed=False)
    nl = int(face_layer.max()) + 1 if m else 0
    layer_slab = np.zeros(nl, np.int64)
    layer_slab[face_layer] = slab
    # directed edges of every face; an edge on plane p between a face below and one above
    e = np.stack([f, np.roll(f, -1, axis=1)], axis=2).reshape(-1, 2)
    ef = np.repeat(np.arange(m), 3)
    on = (vp[e[:, 0]] >= 0) & (vp[e[:, 0]] == vp[e[:, 1]])
    below = on & (slab[ef] == vp[e[:, 0]])
    # the face below the plane runs along the loop with the material on its left (seen
    # from +z the loop then turns counter-clockwise around an outer boundary)
    nxt = dict(zip(e[below, 0].tolist(), e[below, 1].tolist(), strict=True))
    face_of = dict(zip(e[below, 0].tolist(), ef[below].tolist(), strict=True))
    twin = {}
    above = on & (slab[ef] == vp[e[:, 0]] + 1)
    for (a, b), fi in zip(e[above].tolist(), ef[above].tolist(), strict=True):
        twin[(b, a)] = fi
    from springcam.geometry.model import Slice

    slices, pairs, seen = [], [], set()
    for start in list(nxt):
        if start in seen:
            continue
        loop, cur = [], start
        while cur not in seen:
            seen.add(cur)
            loop.append(cur)
            cur = nxt.get(cur)
            if cur is None:
                raise GeometryError("derived mesh has an open slice loop; try a finer --grid")
        lb = int(face_layer[face_of[start]])
        fa = twin.get((start, nxt[start]))
        la = int(face_layer[fa]) if fa is not None else -1
        xy = v[loop, :2]
        area = np.sum(xy[:, 0] * np.roll(xy[:, 1], -1) - np.roll(xy[:, 0], -1) * xy[:, 1])
        if area == 0:
            continue
        # chained along the face below, an outer loop runs clockwise: turn it round
        slices.append(Slice(int(vp[start]), np.array(loop[::-1]), lb, la))
        if la >= 0:
            pairs.append((lb, la))
    lp = np.unique(np.array(pairs, np.int64).reshape(-1, 2), axis=0)
    return LayeredMesh(vertices=v, faces=f, heights=heights, face_layer=face_layer,
                       layer_slab=layer_slab, vertex_plane=vp, slices=tuple(slices),
                       layer_pairs=lp)


# ----------------------------------------------------------------------------- slope touch-up

#: the few derived faces that a crease of the fields tilts below the bound (a marching-cubes
#: chord across it) are straightened by moving their corners in x and y at most this far
#: (mm; well under tol.NESTING_MM, so the slices stay nested)
TOUCH_MM = 0.08
#: the touch-up gives up after this many sweeps without fewer faces below the bound (the
#: next slope pad is cheaper than sweeping on: fandisk at pad 0 sat at ~700 faces)
STALL_SWEEPS = 80
#: ... and, from this many sweeps on, when the rate at which faces have left the bound over
#: the last half of its sweeps would not bring the last one up within the sweeps it has
#: (at pad 0 most shapes end with tens to hundreds of faces below after all 400 sweeps:
#: 1.6 s of fandisk's 3 s shape stage; those that verify at pad 0 halve their count every
#: ~15-25 sweeps)
RATE_SWEEPS = 40
#: ... while more than this many faces are below: the last few dozen creep up at a pace of
#: their own (bunny K = 2: 25 faces below at sweep 40, 13 at 100, none at 247)
TAIL_FACES = 50


def touch_up_slope(vertices, faces, face_f, free, a: float, *, max_mm: float = TOUCH_MM,
                   sweeps: int = 400, omega: float = 1.9, band: float = 0.02
                   ) -> tuple[np.ndarray, int]:
    """Vertices with the faces ``free`` (not end caps) below f·n_z = ``a`` lifted to it by
    small moves in x and y (z stays: every vertex keeps its plane or level), each corner
    at most ``max_mm`` from where it was. Gauss-Newton steps on g = f·n_z − a of the faces
    still below (a projection onto each one's constraint, averaged over shared corners and
    over-relaxed by ``omega``: a wall projected tight to the bound has thousands of faces
    around it, and plain averaging pushes neighbours below as often as it lifts; 1.9 needs
    ~140 sweeps where 1 needed ~460 on spot) until none is below ``a`` (or STALL_SWEEPS in
    a row bring no fewer faces below, or the pace of the last half of the sweeps, kept up,
    would not finish within ``sweeps``: see ``_too_slow``). Only the faces
    within ``band`` of the bound and their neighbours are evaluated per sweep (the rest
    cannot move); the result is checked by the caller like any other shape. Returns
    (vertices, faces still below)."""
    v0 = np.asarray(vertices, float)
    v = v0.copy()
    f = np.asarray(faces, np.int64)
    sign = np.asarray(face_f, float)
    target = a + 1e-4
    free = np.asarray(free, bool)

    def slope(ids):
        p0, p1, p2 = v[f[ids, 0]], v[f[ids, 1]], v[f[ids, 2]]
        n = np.cross(p1 - p0, p2 - p0)
        norm = np.linalg.norm(n, axis=1)
        with np.errstate(invalid="ignore", divide="ignore"):
            g = sign[ids] * n[:, 2] / norm
        return n, norm, g

    every = np.arange(len(f))
    _, norm, g = slope(every)
    near = free & (norm > 0) & (g < a + band)
    if not np.any(near & (g < a)):
        return v, 0
    touched = np.zeros(len(v), bool)
    touched[f[near].ravel()] = True
    region = np.flatnonzero(free & touched[f].any(axis=1))
    n, norm, g = slope(region)
    best, since = np.inf, 0
    counts = []  # faces below, every sweep
    for _ in range(sweeps):
        sel = (norm > 0) & (g < target)
        below = int(np.count_nonzero(sel & (g < a)))
        counts.append(below)
        if not below:
            break
        best, since = (below, 0) if below < best else (best, since + 1)
        if since > STALL_SWEEPS:  # no fewer faces below for a while: moves ≤ max_mm won't do
            break
        if _too_slow(counts, sweeps):
            break
        bad = region[sel]
        tri = v[f[bad]]
        N, L, sg = n[sel], norm[sel][:, None], sign[bad][:, None]
        grad = np.zeros((len(bad), 3, 2))
        for i in range(3):
            E = tri[:, (i + 1) % 3] - tri[:, (i + 2) % 3]  # dN = δ × E
            for k, dN in enumerate((np.stack([np.zeros(len(E)), -E[:, 2], E[:, 1]], 1),
                                    np.stack([E[:, 2], np.zeros(len(E)), -E[:, 0]], 1))):
                dn = dN[:, 2:3] / L - N[:, 2:3] * np.sum(N * dN, axis=1, keepdims=True) / L**3
                grad[:, i, k] = (sg * dn)[:, 0]
        gg = np.sum(grad**2, axis=(1, 2))
        ok = gg > 0
        step = np.where(ok, (target - g[sel]) / np.where(ok, gg, 1.0), 0.0)
        move = np.zeros((len(v), 2))
        count = np.zeros(len(v))
        np.add.at(move, f[bad].ravel(), (grad * step[:, None, None]).reshape(-1, 2))
        np.add.at(count, f[bad].ravel(), 1.0)
        has = np.flatnonzero(count > 0)
        v[has, :2] += omega * move[has] / count[has, None]
        off = v[has, :2] - v0[has, :2]
        dist = np.hypot(off[:, 0], off[:, 1])
        far = dist > max_mm
        v[has[far], :2] = v0[has[far], :2] + off[far] * (max_mm / dist[far])[:, None]
        n, norm, g = slope(region)
    _, norm, g = slope(every)  # a face outside the region may have lost a corner's support
    return v, int(np.count_nonzero(free & (norm > 0) & (g < a)))


def _too_slow(counts: list, sweeps: int) -> bool:
    """Whether the faces below the bound (``counts``, one per sweep so far) leave too slowly
    to reach none within ``sweeps``: checked every 20 sweeps from RATE_SWEEPS on, with the
    geometric rate of the last half of them (a stalled count is STALL_SWEEPS' to judge, a
    count of TAIL_FACES or fewer is left to finish)."""
    k = len(counts) - 1
    if k < RATE_SWEEPS or k % 20:
        return False
    start, now = counts[k // 2], counts[k]
    if now >= start or now <= TAIL_FACES:
        return False
    per_sweep = math.log(now / start) / (k - k // 2)  # < 0
    return k + math.log(2.0 * now) / -per_sweep > sweeps


# ----------------------------------------------------------------------------- verification


@dataclass(frozen=True)
class ProjectionCheck:
    """What ``check_projection`` measured on the derived shape."""

    min_fnz: float  # over non-degenerate, non-end-cap faces
    slope_faces: int  # faces below a_min − tol (a marching-cubes face across a crease of the
    # fields tilts by up to √2 more than the surface: hence SLOPE_PAD)
    nesting_layers: tuple[int, ...]  # layers whose inner side leaves the outer side inset
    nesting_excess_mm: float  # how far (worst), mm
    mixed_layers: int  # derived layers with faces that face up and faces that face down
    constraint_mm: float  # worst field constraint violation (≤ 0 feasible)


def _side_region(vertices, loops, box):
    import shapely

    outer, holes = [], []
    for lp in loops:
        poly, hole = _loop_polygon(vertices, lp)
        (holes if hole else outer).append(poly)
    region = shapely.union_all(outer) if outer else box
    if holes:
        region = region.difference(shapely.union_all(holes))
    return region


def nesting_excess(layered: LayeredMesh, f, c: float) -> tuple[list[int], float, dict]:
    """Per layer with slices on both sides: how far (mm) its inner side leaves its outer side
    inset by c·Δz (hole loops count with their orientation). Returns (layers, worst, all)."""
    import shapely

    v = layered.vertices
    lo = v[:, :2].min(axis=0) - 1e3
    hi = v[:, :2].max(axis=0) + 1e3
    box = shapely.box(lo[0], lo[1], hi[0], hi[1])
    lower: dict[int, list] = {}
    upper: dict[int, list] = {}
    for s in layered.slices:
        if s.above >= 0:
            lower.setdefault(int(s.above), []).append(s)
        if s.below >= 0:
            upper.setdefault(int(s.below), []).append(s)
    excess = {}
    for lid in sorted(set(lower) & set(upper)):
        r_lo = _side_region(v, [s.loop for s in lower[lid]], box)
        r_hi = _side_region(v, [s.loop for s in upper[lid]], box)
        dz = float(layered.heights[upper[lid][0].plane] - layered.heights[lower[lid][0].plane])
        inner, outer = (r_hi, r_lo) if f[lid] > 0 else (r_lo, r_hi)
        if inner.is_empty:
            continue
        outside = inner.difference(outer)
        if outside.area > 1e-9:
            pts = _boundary_samples(outside, 0.05)
            gap = float(np.max(shapely.distance(shapely.points(pts), outer.boundary))) + c * dz
        else:
            inset = outer.buffer(-c * dz)
            # a side of holes only is the box minus them: the box's own edge is no wall
            left = inner.difference(inset).intersection(box.buffer(-2 * c * dz - 1.0))
            if left.area <= 1e-9:
                excess[lid] = 0.0
                continue
            pts = _boundary_samples(left, 0.05)
            d = shapely.distance(shapely.points(pts), outer.boundary)
            gap = float(max(c * dz - np.min(d), 0.0))
        excess[lid] = gap
    return [k for k, x in excess.items() if x > 0], max(excess.values(), default=0.0), excess


def check_projection(shape: ConeShape, c: float, constraint_mm: float,
                     mixed_layers: int) -> ProjectionCheck:
    """Measure the derived shape without trusting the construction."""
    from springcam import tol
    from springcam.geometry.shape_opt import face_fnz

    layered = shape.layered
    fnz = face_fnz(shape.vertices, layered.faces, shape.face_f)
    ok = np.isfinite(fnz)
    if len(shape.segmentation.end_caps):
        ok[shape.segmentation.end_caps] = False
    min_fnz = float(np.min(fnz[ok])) if ok.any() else float("nan")
    slope_faces = int(np.sum(fnz[ok] < shape.a_min - tol.FEASIBILITY))
    bad, worst, excess = nesting_excess(layered, shape.segmentation.f, c)
    over = tuple(k for k in bad if excess[k] > tol.NESTING_MM)
    return ProjectionCheck(min_fnz, slope_faces, over, worst, mixed_layers, constraint_mm)


# ----------------------------------------------------------------------------- public API


def _stage(stages, name: str):
    """``stages.stage(name)`` of the caller's stage timer, or nothing when none was given."""
    from contextlib import nullcontext

    return stages.stage(name) if stages is not None else nullcontext()


def _new_segmentation(layered: LayeredMesh, seg: Segmentation, proj: Projection, origin,
                      levels) -> tuple[Segmentation, int]:
    """f of every derived layer, its branches, and the number of derived layers that hold
    faces of both directions.

    A derived layer's f is the sign of its faces' area-weighted n_z (end caps left out): every
    face of a cone has f·n_z ≥ a_min, so on a layer that can verify this is its f whatever
    input layer each face is credited to. The credit (``origin``) decides only layers without
    a sloped face. Credited by its field, a face of a hole's wide, nearly flat floor went to
    the layer the hole cuts (a bowl's shell, expanding) and made its layer "of both
    directions" although every face of it faced up."""
    from springcam.geometry.segmentation import branches

    sides = proj.sides
    side_f = np.array([ly.f for ly in sides] + [1], np.int64)
    ff = side_f[origin]  # origin -1 → last entry (+1)
    nl = layered.n_layers
    pos = np.bincount(layered.face_layer, weights=(ff > 0), minlength=nl)
    tot = np.bincount(layered.face_layer, minlength=nl)
    # end caps: the flat lid / floor of an apex node (between the apex and its pad level)
    v, fc = layered.vertices, layered.faces
    zmin, zmax = v[fc, 2].min(axis=1), v[fc, 2].max(axis=1)
    z_hi = np.array([ly.z_hi if ly.apex_hi else np.inf for ly in sides] + [np.inf])[origin]
    z_lo = np.array([ly.z_lo if ly.apex_lo else -np.inf for ly in sides] + [-np.inf])[origin]
    caps = np.flatnonzero((zmin >= z_hi - 1e-9) | (zmax <= z_lo + 1e-9))
    tri = v[fc]
    cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    norm = np.linalg.norm(cross, axis=1)
    sloped = np.ones(len(fc), bool)
    sloped[caps] = False
    az = np.where(sloped, cross[:, 2], 0.0)  # 2·area·n_z
    up = np.bincount(layered.face_layer, weights=az, minlength=nl)
    f = np.where(up > 0, 1, np.where(up < 0, -1, np.where(pos * 2 >= tot, 1, -1)))
    f = f.astype(np.int64)
    # both directions: on both sides faces tilted more than half the fields' bound (only
    # the other f could hold them)
    a = 0.5 * proj.c / math.sqrt(1.0 + proj.c * proj.c)
    nz = np.divide(cross[:, 2], norm, out=np.zeros(len(fc)), where=norm > 0)
    hi_ = np.bincount(layered.face_layer, weights=sloped & (nz > a), minlength=nl)
    lo_ = np.bincount(layered.face_layer, weights=sloped & (nz < -a), minlength=nl)
    mixed = int(np.sum((hi_ > 0) & (lo_ > 0)))
    pairs = layered.layer_pairs
    switches = int(np.count_nonzero(f[pairs[:, 0]] != f[pairs[:, 1]])) if len(pairs) else 0
    br = branches(nl, pairs)
    parts = sum(1 + int(np.count_nonzero(np.diff(f[list(b)]))) for b in br)
    out = Segmentation(f=f, cones=seg.cones, mismatch=seg.mismatch, switches=switches,
                       branches=br, parts_lower_bound=parts, end_caps=caps,
                       cones_asked=seg.cones_asked)
    return out, mixed


def project_shape(layered: LayeredMesh, segmentation: Segmentation, *, a_min: float = 0.2,
                  grid_mm: float = GRID_MM, blend: float = BLEND, stride: int | None = None,
                  slope_pad=SLOPE_PADS, stages=None, input_mesh=None, refuse=None,
                  measure: bool = True) -> ConeShape:
    """The nearest stack of nested slice regions (module docstring) as a verified ``ConeShape``.

    layered, segmentation : the analysis (spring frame, mm)
    a_min : slope bound the result must satisfy (f·n_z on its faces, inset c·Δz per layer)
    grid_mm : field grid spacing (with the default stride: coarser where the face budget
        makes the mesh coarser than MESH_MM, one third of its cells); blend : w of fill
        against carve; stride : marching cubes on every stride-th field node (default:
        nodes about MESH_MM apart, fewer for MAX_FACES); slope_pad : the
        fields are projected for a_min + this (a number, or pads tried in turn: the first
        whose shape verifies is returned; default SLOPE_PADS)
    input_mesh : (vertices, faces) of the surface deviations are measured to (default: the
        layered input)
    refuse : optional ``refuse(vertices, layered)`` called on the first derived mesh, before
        it is checked (the plan's sheet test: what it raises ends the run, and a shape too
        wide for the sheet costs no touch-up, check or second pad)
    measure : False leaves the deviations (``displacement``, ``surface_*``) at 0 for the
        caller to set with ``with_deviation`` (the pipeline measures them beside the springs)

    A shape that fails its own check at every pad is projected once more with the layers
    that hole walls cut into turned to the walls' f (``_holes_turned``; named in its
    ``fallbacks``). Raises ``SolverError`` when that fails too, or turns nothing (not
    expected; it says what was measured at the last pad of the segmentation as given).
    A shape that leaves out more than ``REFILL_LOST`` of its area is projected again with
    fill only (blend 1), which is taken, and named, if it leaves out less.
    """
    kw = dict(a_min=a_min, grid_mm=grid_mm, stride=stride, slope_pad=slope_pad, stages=stages,
              input_mesh=input_mesh, refuse=refuse, measure=measure)
    shape = _project_turned(layered, segmentation, blend=blend, **kw)
    if shape.lost_area <= REFILL_LOST or blend >= 1.0:
        return shape
    # carve took away what held a part (a thin tube leaning far, as in a knot): fill only
    # adds material, so its shape is the input's one body with cones grown onto it
    try:
        filled = _project_turned(layered, segmentation, blend=1.0, **kw)
    except SolverError:
        return shape
    if not filled.lost_area < shape.lost_area:
        return shape
    note = (f"filled only (blend 1 instead of {blend:g}): blended, the projected shape came "
            f"apart ({100 * shape.lost_area:.1f} % of its area left out)")
    log.info("%s", note)
    return dataclasses.replace(filled, fallbacks=tuple(filled.fallbacks) + (note,))


#: a projection that leaves out more than this share of its area (pieces that nothing could
#: hold) is projected again with fill only (blend 1): beyond about 5 % the pieces decide the
#: p95 of the fidelity (a trefoil-knot tube at w = 0.6: 59 % left out, p95 38 % of H; filled:
#: one body, p95 13 %)
REFILL_LOST = 0.05


def _project_turned(layered: LayeredMesh, segmentation: Segmentation, **kw) -> ConeShape:
    """``_project_pads``, and once more with ``_holes_turned`` when that fails."""
    grid_mm = kw["grid_mm"]
    try:
        return _project_pads(layered, segmentation, **kw)
    except SolverError as exc:
        turned = _holes_turned(layered, segmentation, grid_mm)
        if turned is None:
            raise
        seg, n = turned
        note = (f"{n} layer(s) turned to the direction of the hole walls they hold (the "
                f"shape did not verify as segmented: {exc})")
        log.info("%s", note)
        try:
            shape = _project_pads(layered, seg, **kw)
        except SolverError:
            raise exc from None
        return dataclasses.replace(shape, fallbacks=tuple(shape.fallbacks) + (note,))


def _holes_turned(layered: LayeredMesh, seg: Segmentation, h: float):
    """(``seg`` with every layer that a hole wall cuts into (``_hole_owner``) turned to that
    wall's f, how many turned), or None when every such pair already agrees.

    A hole wall and the layer around it meet in the derived mesh where the material between
    them ends (a cup's floor, a thin wall that the slope bound eats away): of opposite f they
    make one layer of both directions, which is no stack of cones (an 8 mm cup upright, a
    5 mm mug along a tilted axis). Of one f the two walls are one cone's two sides."""
    if len(seg.f) != layered.n_layers:
        return None
    nodes, sides, _ = _build_graph(layered, seg, h)
    f = np.array(seg.f, dtype=np.int64, copy=True)
    for i, j in _hole_owner(nodes, sides).items():
        f[sides[j].layer] = sides[i].f
    n = int(np.count_nonzero(f != np.asarray(seg.f)))
    return (dataclasses.replace(seg, f=f), n) if n else None


def _project_pads(layered: LayeredMesh, segmentation: Segmentation, *, a_min: float,
                  grid_mm: float, blend: float, stride: int | None, slope_pad, stages,
                  input_mesh, refuse, measure: bool) -> ConeShape:
    """``project_shape`` of one segmentation: its pads in turn."""
    from springcam.geometry.fidelity import surface_to_surface

    if len(segmentation.f) != layered.n_layers:
        raise SolverError(
            f"segmentation has {len(segmentation.f)} layers but the mesh has {layered.n_layers}; "
            "segment this layered mesh again"
        )
    pads = tuple(float(p) for p in np.atleast_1d(np.asarray(slope_pad, float)))
    if not pads or not all(0.0 <= p for p in pads) or not 0.0 < a_min < 1.0 - max(pads):
        raise SolverError(f"a_min must lie in (0, {1 - max(pads, default=0):g}) and slope pads "
                          f"be ≥ 0, got {a_min:g} and {pads}; try 0.05-0.3")
    if stride is None:
        # a mesh that must be coarser than MESH_MM (the face budget) reads the fields every
        # stride-th node only: fields finer than a third of its cells cost time for nothing
        # (branch lying down, 4.5 mm cells: input fields 15 s at 0.5 mm, 0.5 s at 1.5 mm;
        # mean deviation 0.81 → 0.83 mm)
        stride0 = max(1, round(MESH_MM / grid_mm))
        coarse = _first_stride(layered, grid_mm, stride0)
        if coarse > stride0:
            log.info("derived mesh needs %.2f mm cells: fields on a %.2f mm grid",
                     coarse * grid_mm, coarse * grid_mm / stride0)
            grid_mm = coarse * grid_mm / stride0
    # the input fields depend on the pad only through the grid's margin: the widest serves all
    c_max = (a_min + max(pads)) / math.sqrt(1 - (a_min + max(pads)) ** 2)
    with _stage(stages, "shape: fields"):
        raw = input_fields(layered, segmentation, blend=blend, grid_mm=grid_mm, c=c_max)
    first = None
    memo = {"stride": stride}  # the mesh stride the first pad settled on serves the next ones
    ahead = None  # the next pad, projected by a worker while this one is checked

    def project(k: int) -> ConeShape:
        def next_beside(settled: int) -> None:
            # once pad k's mesh is made (and fits the sheet), pad k + 1 is projected by a
            # background worker, on the core this stage leaves idle, while pad k is checked
            # (fandisk and teapot verify at the second pad only: its 0.3 s not waited for)
            nonlocal ahead
            if k + 1 < len(pads):
                ahead = Beside(lambda: _project_once(
                    layered, segmentation, raw, a_min=a_min, grid_mm=grid_mm, blend=blend,
                    memo={"stride": settled}, slope_pad=pads[k + 1], stages=None),
                    background=True)

        return _project_once(layered, segmentation, raw, a_min=a_min, grid_mm=grid_mm,
                             blend=blend, memo=memo, slope_pad=pads[k], stages=stages,
                             refuse=refuse if k == 0 else None, on_meshed=next_beside)

    try:
        for k, pad in enumerate(pads):
            try:
                if ahead is not None:  # projected beside the pad before
                    job, ahead = ahead, None
                    with _stage(stages, "shape: next pad"):  # what is left of it
                        shape = job.result()
                else:
                    shape = project(k)
            except SolverError as exc:
                first = first or exc
                if k + 1 < len(pads):
                    log.info("projection with slope pad %g did not verify (%s); pad %g", pad,
                             exc, pads[k + 1])
                    continue
                raise exc from None
            if k:
                log.info("projection verified with slope pad %g", pad)
            if not measure:
                return shape
            with _stage(stages, "shape: verify"):
                src = input_mesh if input_mesh is not None else (layered.vertices, layered.faces)
                return with_deviation(shape, surface_to_surface(shape.vertices, src[0], src[1]))
    finally:
        if ahead is not None:  # a pad that verified first: the next one is not needed
            ahead.cancel()
    raise first  # pragma: no cover (the loop returns or raises)


#: marching-cubes faces per cell the input surface crosses (cells hm × hm × Δz; measured
#: 2.12-2.29 on vase, spot, cheburashka, two hills and branch at hm = 1.5 mm)
FACES_PER_CELL = 2.2


def _first_stride(layered: LayeredMesh, grid_mm: float, stride0: int) -> int:
    """The finest stride ≥ ``stride0`` whose derived mesh is expected to stay within
    MAX_FACES, from the input's area seen along z (lids, floors: ∝ 1/hm²) and across it
    (walls: ∝ 1/(hm·Δz)), so that a big flat input is not projected once only to count its
    faces (branch lying down: 332k faces at 1.5 mm, 20 s of its shape stage)."""
    v, f = layered.vertices, layered.faces
    n = 0.5 * np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    hs = np.asarray(layered.heights, float)
    dz = float(np.median(np.diff(hs))) if len(hs) > 1 else float(np.ptp(v[:, 2])) or 1.0
    flat = float(np.sum(np.abs(n[:, 2])))
    wall = float(np.sum(np.hypot(n[:, 0], n[:, 1]))) / dz
    stride = stride0
    while FACES_PER_CELL * (flat / (stride * grid_mm) ** 2 + wall / (stride * grid_mm)) \
            > MAX_FACES and stride < 64 * stride0:
        stride += 1
    return stride


def _project_once(layered: LayeredMesh, segmentation: Segmentation, raw, *, a_min: float,
                  grid_mm: float, blend: float, memo: dict, slope_pad: float, stages,
                  refuse=None, on_meshed=None) -> ConeShape:
    """One projection of the input fields ``raw`` at one slope pad → the verified shape
    (its deviations not yet measured: ``project_shape``). ``memo["stride"]``: the mesh
    stride (None: chosen here, then kept in memo for the next pad; the face count hardly
    depends on the pad); ``refuse``: the sheet test, asked of the first pad's derived mesh
    (``project_shape``); ``on_meshed(stride)``: called once the derived mesh is made and
    has passed ``refuse``, before it is checked."""
    from springcam import tol
    from springcam.geometry.shape_opt import face_fnz

    stride0 = max(1, round(MESH_MM / grid_mm))
    auto = memo.get("stride") is None
    stride = _first_stride(layered, grid_mm, stride0) if auto else int(memo["stride"])

    def fields(stride: int) -> Projection:
        # layers kept apart by SEPARATION_CELLS cells of the mesh; coarser chords need rounder
        # creases, so σ grows with the spacing (a Gaussian keeps the fields feasible)
        sigma = grid_mm * math.sqrt(1 + max(stride**2 - stride0**2, 0) / 4)
        with _stage(stages, "shape: fields"):
            return project_fields(layered, segmentation, a_min=a_min + slope_pad,
                                  grid_mm=grid_mm, blend=blend, smooth=sigma,
                                  gap=SEPARATION_CELLS * stride * grid_mm, raw=raw,
                                  sample=stride)

    proj = fields(stride)
    with _stage(stages, "shape: mesh"):
        xyz, faces, levels, origin = derived_mesh(proj, layered.heights)
    while auto and len(faces) > MAX_FACES:  # big flat lids and floors: a coarser mesh
        # faces go as 1/spacing² on lids and floors but as 1/spacing on walls between two
        # levels: the power between makes one projection again enough (cow upright: 4 with ½)
        stride = int(math.ceil(stride * (len(faces) / MAX_FACES) ** 0.75))
        log.info("derived mesh: %d faces, more than %d: projected again for %.2f mm",
                 len(faces), MAX_FACES, stride * grid_mm)
        proj = fields(stride)
        with _stage(stages, "shape: mesh"):
            xyz, faces, levels, origin = derived_mesh(proj, layered.heights)
    memo["stride"] = stride
    with _stage(stages, "shape: mesh"):
        xyz, faces, origin, apart, lost = one_body(xyz, faces, origin)
        log.info("derived mesh: %d faces at %.2f mm", len(faces), stride * grid_mm)
        out = relayer(xyz, faces, layered.heights)
    if refuse is not None:
        refuse(out.vertices, out)
    if on_meshed is not None:
        on_meshed(stride)
    with _stage(stages, "shape: mesh"):
        seg, mixed = _new_segmentation(out, segmentation, proj, origin, levels)
    with _stage(stages, "shape: verify"):
        face_f = seg.face_f(out)
        fnz = face_fnz(out.vertices, out.faces, face_f)
        ok = np.isfinite(fnz)
        ok[seg.end_caps] = False
        if np.any(fnz[ok] < a_min):
            v, left = touch_up_slope(out.vertices, out.faces, face_f, ok, a_min)
            log.info("slope touch-up: %d faces below %.3g, %d left after moves ≤ %.2g mm",
                     int(np.sum(fnz[ok] < a_min)), a_min, left, TOUCH_MM)
            out = dataclasses.replace(out, vertices=v)
            fnz = face_fnz(out.vertices, out.faces, face_f)
            ok = np.isfinite(fnz)
            ok[seg.end_caps] = False
        dist = np.zeros(len(out.vertices))  # measured once the shape has verified (with_deviation)
        shape = ConeShape(
            layered=out, segmentation=seg, vertices=out.vertices, face_f=face_f,
            a_min=float(a_min), min_fnz=float(np.min(fnz[ok])) if ok.any() else float("nan"),
            displacement=dist, max_deviation_mm=float(dist.max(initial=0.0)),
            mean_deviation_mm=float(dist.mean()) if len(dist) else 0.0, iterations=0,
            solver_status="projection", optimizer="projection",
            surface_max_mm=float(dist.max(initial=0.0)),
            surface_mean_mm=float(dist.mean()) if len(dist) else 0.0, slope_pad=float(slope_pad),
            lost_area=lost,
        )
        if apart:
            log.info("%s", apart)
            shape = dataclasses.replace(shape, fallbacks=(apart,))
        c = a_min / math.sqrt(1.0 - a_min * a_min)
        check = check_projection(shape, c, constraint_violation(list(proj.fields), proj.edges),
                                 mixed)
    log.info("projection: %d nodes, %d constraints, %d derived faces, %d layers, min f·n_z "
             "%.4f (%d faces below), nesting excess %.3f mm, %d mixed layers", len(proj.nodes),
             len(proj.edges), len(out.faces), out.n_layers, check.min_fnz, check.slope_faces,
             check.nesting_excess_mm, check.mixed_layers)
    problems = []
    if check.slope_faces:
        problems.append(f"{check.slope_faces} faces below f·n_z = {a_min:g} "
                        f"(min {check.min_fnz:.4f})")
    if check.constraint_mm > 1e-3:
        problems.append(f"the fields break a layer constraint by {check.constraint_mm:.4f} mm")
    if check.nesting_layers:
        problems.append(f"{len(check.nesting_layers)} layers not nested within "
                        f"{tol.NESTING_MM} mm (worst {check.nesting_excess_mm:.3f} mm)")
    if check.mixed_layers:
        problems.append(f"{check.mixed_layers} layers join cones of both directions")
    if problems:
        raise SolverError("projected shape failed its check: " + "; ".join(problems)
                          + f"; try another --grid than {grid_mm:g} mm")
    return shape


def with_deviation(shape: ConeShape, dist) -> ConeShape:
    """A projected ``shape`` with its deviations: ``dist`` (one per vertex) the distance of
    each derived vertex to the input surface."""
    dist = np.asarray(dist, float)
    return dataclasses.replace(shape, displacement=dist, max_deviation_mm=float(dist.max(initial=0.0)),
                               mean_deviation_mm=float(dist.mean()) if len(dist) else 0.0,
                               surface_max_mm=float(dist.max(initial=0.0)),
                               surface_mean_mm=float(dist.mean()) if len(dist) else 0.0)
