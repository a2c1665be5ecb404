"""The energies of the shape optimisation (paper 4.2), as constant quadratic forms.

The variables are the x and y of every vertex, stacked as ``u = [x_0 … x_{n-1}, y_0 … y_{n-1}]``
(``(2n,)`` float, mm); z never moves. Every energy here is a quadratic form of the
displacement ``d = u − ū`` from the input ``ū``::

    E(u) = dᵀ Q d,   ∇E = 2 Q d,   ∇²E = 2 Q   (Q sparse, symmetric positive semidefinite)

so the whole objective is convex and its Hessian is exact and constant. Each energy is
normalised to be scale free — roughly "the mean of (relative distortion)²" — so that
weights of order 1 are comparable whatever the mesh size, units or resolution:

* ``E_prox`` — Σ_i A_i |Δxy_i|² / (A ℓ²): A_i mixed Voronoi area of the input (Meyer et al.),
  A = Σ A_i, ℓ = √(A / 4π) (the radius of a sphere of the same area).
* ``E_smooth`` — the Laplacian energy of the *displacement* with the cotan Laplacian L of the
  input: by default the membrane form dᵀ L d / A = mean |∇d|² (Botsch & Sorkine 2008);
  ``kind="thin_plate"`` gives Σ_i A_i |(M⁻¹ L d)_i|² · ℓ² / A instead, whose 2-ring sparsity
  made IPOPT's KKT factorisation (MUMPS) about 4× slower for the same shapes. It acts on
  displacements, not positions, because on positions it would be minimal for a flattened,
  shrunk shape and would fight E_prox even where the input needs no change; on the
  displacement it is zero for the input and for any translation, and penalises only
  deformations that are not smooth, which keeps the surface detail (paper Fig. 15).
* ``E_sim`` — the conformal (LSCM) distortion of each slice, measured in 2D: every plane's
  slice polygons (holes included) are triangulated without Steiner points and for every
  triangle the Jacobian J = [[a, b], [c, d]] of the affine map input slice → optimised slice
  costs A_t((a − d)² + (b + c)²) / Σ A_t; this is exactly zero when the slice only moves by
  a similarity (rotation, uniform scale, translation), so a cylinder may become a cone for
  free, and it is a convex quadratic (its Hessian is exact, no PSD proxy needed).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from springcam.typed import FloatArray, IntArray

log = logging.getLogger(__name__)

#: a face's cotangents are scaled down to this magnitude (slivers from plane cutting)
COT_CLIP = 1e2
#: lumped vertex areas are kept ≥ this fraction of the mean (M⁻¹ of a sliver vertex)
AREA_FLOOR = 1e-3


@dataclass(frozen=True)
class QuadraticEnergy:
    """E(u) = (u − ū)ᵀ Q (u − ū); Q is ``(2n, 2n)`` sparse CSR symmetric PSD."""

    name: str
    Q: sp.csr_matrix
    u0: FloatArray

    def value(self, u) -> float:
        d = np.asarray(u, dtype=np.float64) - self.u0
        return float(d @ (self.Q @ d))

    def gradient(self, u) -> np.ndarray:
        d = np.asarray(u, dtype=np.float64) - self.u0
        return 2.0 * (self.Q @ d)

    def hessian(self, u=None) -> sp.csr_matrix:
        """Constant: 2Q (``u`` is accepted for a uniform interface and ignored)."""
        return (2.0 * self.Q).tocsr()


def stack_xy(vertices) -> np.ndarray:
    """(n, 3) vertices → (2n,) variables [x…, y…]."""
    v = np.asarray(vertices, dtype=np.float64)
    return np.concatenate([v[:, 0], v[:, 1]])


def unstack_xy(u, z) -> np.ndarray:
    """(2n,) variables and (n,) fixed z → (n, 3) vertices."""
    n = len(z)
    return np.column_stack([u[:n], u[n:], z])


def _two_coords(Q1: sp.spmatrix) -> sp.csr_matrix:
    """Per-vertex form (n, n) → the same form on x and on y: blockdiag(Q1, Q1)."""
    return sp.block_diag([Q1, Q1], format="csr")


def face_areas(vertices, faces) -> np.ndarray:
    v, f = np.asarray(vertices, float), np.asarray(faces)
    return 0.5 * np.linalg.norm(np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]), axis=1)


def length_scale(vertices, faces) -> float:
    """ℓ = √(A / 4π): the scale every energy is normalised by (mm)."""
    area = float(face_areas(vertices, faces).sum())
    return float(np.sqrt(max(area, 1e-300) / (4 * np.pi)))


def mixed_areas(vertices, faces) -> np.ndarray:
    """(n,) mixed Voronoi area of every vertex (Meyer et al. 2003); Σ = total area.

    Non-obtuse triangles split by the Voronoi (circumcentre) rule, obtuse ones give half their
    area to the obtuse corner and a quarter to each other corner.
    """
    v, f = np.asarray(vertices, float), np.asarray(faces)
    n = len(v)
    p = v[f]  # (m, 3, 3)
    e = np.stack([p[:, 2] - p[:, 1], p[:, 0] - p[:, 2], p[:, 1] - p[:, 0]], axis=1)  # opposite
    l2 = np.einsum("mij,mij->mi", e, e)  # squared length of the edge opposite corner i
    area = 0.5 * np.linalg.norm(np.cross(e[:, 2], -e[:, 1]), axis=1)
    safe = np.maximum(area, 1e-300)
    # cot at corner i = (b·c) / (2A) with b, c the two edges at i
    dots = np.stack(
        [
            -np.einsum("ij,ij->i", e[:, 1], e[:, 2]),
            -np.einsum("ij,ij->i", e[:, 2], e[:, 0]),
            -np.einsum("ij,ij->i", e[:, 0], e[:, 1]),
        ],
        axis=1,
    )
    cot = dots / (2 * safe[:, None])
    # Voronoi part of corner i: (|e_ij|² cot k + |e_ik|² cot j) / 8
    vor = np.stack(
        [
            (l2[:, 2] * cot[:, 2] + l2[:, 1] * cot[:, 1]) / 8,
            (l2[:, 0] * cot[:, 0] + l2[:, 2] * cot[:, 2]) / 8,
            (l2[:, 1] * cot[:, 1] + l2[:, 0] * cot[:, 0]) / 8,
        ],
        axis=1,
    )
    obtuse = dots < 0
    any_obtuse = obtuse.any(axis=1)
    share = np.where(
        any_obtuse[:, None], np.where(obtuse, area[:, None] / 2, area[:, None] / 4), vor
    )
    return np.bincount(f.ravel(), weights=share.ravel(), minlength=n)


def cotan_laplacian(vertices, faces) -> sp.csr_matrix:
    """(n, n) cotan Laplacian, positive semidefinite sign: L_ij = −½(cot α + cot β), L_ii = −Σ_j L_ij."""
    v, f = np.asarray(vertices, float), np.asarray(faces)
    n = len(v)
    p = v[f]
    rows, cols, vals, cots = [], [], [], []
    for i in range(3):
        j, k = (i + 1) % 3, (i + 2) % 3
        a, b = p[:, j] - p[:, i], p[:, k] - p[:, i]
        cr = np.linalg.norm(np.cross(a, b), axis=1)
        cots.append(np.einsum("ij,ij->i", a, b) / np.maximum(cr, 1e-300))
    cots = np.stack(cots, axis=1)
    # slivers: shrink all three cotangents of a face by one factor, which keeps the face's
    # stiffness matrix PSD (Σ cot_i cot_j = 1 only scales), unlike clipping one of them
    big = np.abs(cots).max(axis=1)
    cots *= np.minimum(1.0, COT_CLIP / np.maximum(big, 1e-300))[:, None]
    for i in range(3):
        j, k = (i + 1) % 3, (i + 2) % 3
        cot = cots[:, i]
        rows += [f[:, j], f[:, k]]
        cols += [f[:, k], f[:, j]]
        vals += [-0.5 * cot, -0.5 * cot]
    rows, cols, vals = np.concatenate(rows), np.concatenate(cols), np.concatenate(vals)
    off = sp.coo_matrix((vals, (rows, cols)), shape=(n, n)).tocsr()
    diag = -np.asarray(off.sum(axis=1)).ravel()
    return (off + sp.diags(diag)).tocsr()


def e_prox(vertices, faces, *, scale: float | None = None) -> QuadraticEnergy:
    """E_prox = Σ_i A_i |Δxy_i|² / (A ℓ²) (paper eq. 7, in xy: z is fixed)."""
    areas = mixed_areas(vertices, faces)
    ell = length_scale(vertices, faces) if scale is None else scale
    Q1 = sp.diags(areas / (areas.sum() * ell**2))
    return QuadraticEnergy("prox", _two_coords(Q1), stack_xy(vertices))


def e_smooth(vertices, faces, *, scale: float | None = None,
             kind: str = "membrane") -> QuadraticEnergy:
    """Laplacian energy of the displacement d (see the module docstring).

    kind : ``"membrane"`` — dᵀ L d / A (mean |∇d|², 1-ring sparsity);
           ``"thin_plate"`` — (ℓ²/A) dᵀ L M⁻¹ L d (mean |Δd|² ℓ², 2-ring sparsity)
    """
    areas = mixed_areas(vertices, faces)
    total = areas.sum()
    L = cotan_laplacian(vertices, faces)
    if kind == "membrane":
        return QuadraticEnergy("smooth", _two_coords(L / total), stack_xy(vertices))
    if kind != "thin_plate":
        raise ValueError(f"kind must be 'membrane' or 'thin_plate', got {kind!r}")
    ell = length_scale(vertices, faces) if scale is None else scale
    mass = np.maximum(areas, AREA_FLOOR * total / max(len(areas), 1))
    Q1 = (L.T @ sp.diags(1.0 / mass) @ L) * (ell**2 / total)
    return QuadraticEnergy("smooth", _two_coords(Q1.tocsr()), stack_xy(vertices))


# ---------------------------------------------------------------- slices (E_sim)


def slice_polygons(layered) -> list[tuple[int, list[np.ndarray], list[list[np.ndarray]]]]:
    """Group the slice loops of every plane into polygons with holes (by orientation).

    Returns a list of ``(plane, [outer loop], [hole loops])`` entries, one per polygon; loops
    are ``(k,)`` int vertex indices. Counter-clockwise loops are outer boundaries, clockwise
    ones holes of the smallest outer loop around them (``regions.plane_polygons``).
    """
    from springcam.geometry import regions

    v = np.asarray(layered.vertices)
    by_plane: dict[int, list[np.ndarray]] = {}
    for s in layered.slices:
        if len(s.loop) >= 3:
            by_plane.setdefault(int(s.plane), []).append(np.asarray(s.loop))
    out = []
    for plane, loops in sorted(by_plane.items()):
        signs = regions.loop_signs(v, loops)
        out.extend((plane, outer, holes) for outer, holes in regions.plane_polygons(v, loops, signs))
    return out


def triangulate_polygon(points2d, outer: IntArray, holes) -> np.ndarray:
    """Constrained Delaunay triangles of one polygon with holes, no Steiner points.

    points2d : (n, 2) float, all vertex positions; outer, holes : vertex index loops
    Returns (t, 3) int vertex indices (counter-clockwise); empty if the polygon is invalid.
    """
    import shapely
    from scipy.spatial import cKDTree

    idx = np.concatenate([outer, *holes]) if holes else np.asarray(outer)
    poly = shapely.Polygon(points2d[outer], [points2d[h] for h in holes])
    if not poly.is_valid or poly.area <= 0:
        return np.zeros((0, 3), np.int64)
    tris = shapely.constrained_delaunay_triangles(poly)
    parts = shapely.get_parts(tris)
    if len(parts) == 0:
        return np.zeros((0, 3), np.int64)
    coords = shapely.get_coordinates(shapely.get_exterior_ring(parts)).reshape(len(parts), 4, 2)[:, :3]
    tree = cKDTree(points2d[idx])
    dist, near = tree.query(coords.reshape(-1, 2))
    tol = 1e-9 * max(1.0, float(np.abs(points2d[idx]).max()))
    if dist.max() > tol:  # a point the triangulator invented: should not happen
        log.warning("slice triangulation added points; skipping this slice in E_sim")
        return np.zeros((0, 3), np.int64)
    t = idx[near].reshape(-1, 3)
    q = points2d[t]
    cross = (q[:, 1, 0] - q[:, 0, 0]) * (q[:, 2, 1] - q[:, 0, 1]) - (q[:, 2, 0] - q[:, 0, 0]) * (
        q[:, 1, 1] - q[:, 0, 1]
    )
    t = np.where((cross < 0)[:, None], t[:, [0, 2, 1]], t)
    return t.astype(np.int64)


def slice_triangles(layered) -> np.ndarray:
    """(t, 3) int: every plane's slice polygons triangulated in 2D (vertex indices)."""
    pts = np.asarray(layered.vertices)[:, :2]
    tris = [triangulate_polygon(pts, outer, holes) for _, outer, holes in slice_polygons(layered)]
    tris = [t for t in tris if len(t)]
    return np.vstack(tris) if tris else np.zeros((0, 3), np.int64)


def lscm_rows(points2d, tris) -> tuple[sp.csr_matrix, np.ndarray]:
    """Linear map u ↦ (a − d, b + c) per triangle, and the triangles' input areas.

    For triangle t with input corners p1, p2, p3 and optimised q1, q2, q3 the Jacobian is
    J = [q2 − q1, q3 − q1] · [p2 − p1, p3 − p1]⁻¹, linear in q. Returns ``G`` of shape
    ``(2t, 2n)`` (rows: a − d of every triangle, then b + c) and ``(t,)`` areas.
    """
    p = np.asarray(points2d, float)
    n = len(p)
    t = np.asarray(tris)
    e1 = p[t[:, 1]] - p[t[:, 0]]
    e2 = p[t[:, 2]] - p[t[:, 0]]
    det = e1[:, 0] * e2[:, 1] - e2[:, 0] * e1[:, 1]
    area = 0.5 * np.abs(det)
    keep = area > 1e-12 * max(1.0, float(area.max(initial=0.0)))
    t, e1, e2, det, area = t[keep], e1[keep], e2[keep], det[keep], area[keep]
    # P = [[e1x, e2x], [e1y, e2y]], P⁻¹ = [[e2y, −e2x], [−e1y, e1x]] / det
    p00, p01 = e2[:, 1] / det, -e2[:, 0] / det
    p10, p11 = -e1[:, 1] / det, e1[:, 0] / det
    alpha = np.stack([-(p00 + p10), p00, p10], axis=1)  # ∂a/∂x_i = ∂c/∂y_i
    beta = np.stack([-(p01 + p11), p01, p11], axis=1)  # ∂b/∂x_i = ∂d/∂y_i
    k = len(t)
    r = np.arange(k)
    rows = np.concatenate([np.repeat(r, 6), np.repeat(r + k, 6)])
    cx, cy = t, t + n
    cols = np.concatenate(
        [np.hstack([cx, cy]).ravel(), np.hstack([cx, cy]).ravel()]
    )
    vals = np.concatenate([np.hstack([alpha, -beta]).ravel(), np.hstack([beta, alpha]).ravel()])
    G = sp.csr_matrix((vals, (rows, cols)), shape=(2 * k, 2 * n))
    return G, area


def e_sim(layered, *, tris=None) -> QuadraticEnergy:
    """E_sim = Σ_t A_t((a − d)² + (b + c)²) / Σ_t A_t over the triangulated slices."""
    v = np.asarray(layered.vertices)
    if tris is None:
        tris = slice_triangles(layered)
    n = len(v)
    if len(tris) == 0:
        return QuadraticEnergy("sim", sp.csr_matrix((2 * n, 2 * n)), stack_xy(v))
    G, area = lscm_rows(v[:, :2], tris)
    w = np.concatenate([area, area]) / area.sum()
    Q = (G.T @ sp.diags(w) @ G).tocsr()
    return QuadraticEnergy("sim", Q, stack_xy(v))


def combined(energies, weights) -> QuadraticEnergy:
    """Σ w_k E_k as one quadratic energy (all share ū)."""
    energies = list(energies)
    Q = sum((w * e.Q for e, w in zip(energies, weights, strict=True)), sp.csr_matrix(energies[0].Q.shape))
    return QuadraticEnergy("total", Q.tocsr(), energies[0].u0)


def scaffold_triangles(layered, *, max_edge: float | None = None) -> np.ndarray:
    """(t, 3) int: triangles *between* the slice polygons of every plane (a scaffold).

    The Delaunay triangles of a plane's slice vertices that lie outside all of its slice
    polygons (holes count as outside): the gaps between the loops of one plane and the
    pockets of its convex hull. Keeping these oriented stops two loops of a plane (or two
    parts of one loop) from sliding over each other, which the face slopes alone allow.
    No Steiner points; gaps where Delaunay edges would cross a loop are left uncovered.
    ``max_edge`` keeps only triangles with every edge at most that long (mm): the narrow
    gaps, where loops could cross, without tying distant parts together.
    """
    import shapely
    from scipy.spatial import Delaunay, QhullError

    v = np.asarray(layered.vertices)[:, :2]
    polys_by_plane: dict[int, list] = {}
    for plane, outer, holes in slice_polygons(layered):
        polys_by_plane.setdefault(plane, []).append(
            shapely.Polygon(v[outer], [v[h] for h in holes])
        )
    loops_by_plane: dict[int, list[np.ndarray]] = {}
    for s in layered.slices:
        loops_by_plane.setdefault(int(s.plane), []).append(np.asarray(s.loop))
    out = []
    for plane, loops in loops_by_plane.items():
        idx = np.unique(np.concatenate(loops))
        if len(idx) < 4:
            continue
        try:
            simplices = Delaunay(v[idx]).simplices
        except (QhullError, ValueError):
            continue
        t = idx[simplices]
        region = shapely.union_all([p if p.is_valid else shapely.make_valid(p)
                                    for p in polys_by_plane.get(plane, [])])
        q = v[t]
        area = 0.5 * np.abs((q[:, 1, 0] - q[:, 0, 0]) * (q[:, 2, 1] - q[:, 0, 1])
                            - (q[:, 2, 0] - q[:, 0, 0]) * (q[:, 1, 1] - q[:, 0, 1]))
        tri_polys = shapely.polygons(np.concatenate([q, q[:, :1]], axis=1))
        inside = shapely.area(shapely.intersection(tri_polys, region))
        keep = (inside <= 1e-9 * np.maximum(area, 1e-300)) & (area > 1e-12 * area.max(initial=0))
        if max_edge is not None:
            longest = np.linalg.norm(q - np.roll(q, 1, axis=1), axis=2).max(axis=1)
            keep &= longest <= max_edge
        out.append(t[keep])
    if not out:
        return np.zeros((0, 3), np.int64)
    t = np.vstack(out)
    q = v[t]
    cross = (q[:, 1, 0] - q[:, 0, 0]) * (q[:, 2, 1] - q[:, 0, 1]) - (q[:, 2, 0] - q[:, 0, 0]) * (
        q[:, 1, 1] - q[:, 0, 1]
    )
    return np.where((cross < 0)[:, None], t[:, [0, 2, 1]], t).astype(np.int64)
