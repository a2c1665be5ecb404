"""Minimum feature size: parts of the shape a spring cannot carry go before the layering.

A winding needs d + g of horizontal room (strip width plus the flat-sheet gap), and the
cone slopes then ask every branch to change its radius by ≥ 0.2 per unit of height. A
part thinner than one winding pitch (the cow's tail, its horns) or a slot narrower than it
(suzanne's ear against her head) cannot become such a cone without folding. Along the axis
the limit is the slab: a fin or ledge thinner than one slab has its upper and lower faces
in the same layer, pointing opposite ways, and that whole layer would have to turn over
(IPOPT stalls on the whole shape because of it). So the solid is opened and then closed by
an axis-aligned ellipsoid (diameter ``size_mm`` across the axis, ``layer_mm`` along it) on
a voxel grid (z-ray parity inside test, binary morphology), the biggest body is kept, and
marching cubes gives it back as a surface. Shapes with nothing that deep to remove or fill
are returned untouched, so smooth or blocky inputs keep their own triangles.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from springcam.errors import GeometryError, InputError

log = logging.getLogger(__name__)

#: voxels across the feature size (opening radius = half of them)
VOXELS_PER_FEATURE = 3.0
#: grid points at most; the voxel grows when a big shape would need more
MAX_VOXELS = 12_000_000
#: material removed or gap filled deeper than this many ellipsoid diameters counts as a real
#: feature (opening and closing trim or fill corners by ≤ 0.37 diameter, voxels add ≈ 0.3)
ADOPT_DEPTH = 1.0


@dataclass(frozen=True)
class FeatureReport:
    """What the minimum-feature filter did, in the spring frame's millimetres.

    size_mm, layer_mm : smallest thickness kept across and along the spring axis
    removed_mm : deepest material taken away (distance of a removed voxel to what stays)
    filled_mm : deepest gap filled (distance of a filled voxel to the new outside)
    bodies_dropped : pieces the opening cut loose (only the biggest body is kept)
    applied : False when nothing went or came deeper than ADOPT_DEPTH sizes (input kept)
    """

    size_mm: float
    layer_mm: float
    voxel_mm: float
    removed_mm: float
    filled_mm: float
    bodies_dropped: int
    applied: bool

    def summary(self) -> str:
        if self.size_mm <= 0:
            return "off"
        what = (f"removed up to {self.removed_mm:.1f} mm deep, filled gaps up to "
                f"{self.filled_mm:.1f} mm deep")
        if self.bodies_dropped:
            what += f", dropped {self.bodies_dropped} loose piece(s)"
        sizes = f"{self.size_mm:g} mm across / {self.layer_mm:.3g} mm along the axis"
        if not self.applied:
            return f"nothing thinner than {sizes} (input kept)"
        return f"thinner than {sizes}: {what}"


def _grid(vertices, size_mm: float, layer_mm: float):
    """Grid axes and voxel sizes (xy, z): VOXELS_PER_FEATURE across each size."""
    lo, hi = vertices.min(axis=0), vertices.max(axis=0)
    step = np.array([size_mm, size_mm, layer_mm]) / VOXELS_PER_FEATURE
    pad = 3
    while True:
        counts = np.ceil((hi - lo) / step).astype(int) + 2 * pad + 1
        if int(np.prod(counts.astype(np.int64))) <= MAX_VOXELS:
            break
        step *= 1.25
    axes = [lo[i] - pad * step[i] + step[i] * np.arange(counts[i]) for i in range(3)]
    return axes, step


def inside_grid(vertices, faces, axes) -> np.ndarray:
    """Voxel centres inside a closed mesh, by the parity of z-ray crossings per column.

    Every triangle marks where it crosses the vertical lines through the (x, y) centres it
    covers; a cumulative sum along z then counts crossings below each centre (odd = inside).
    Vectorised over triangles and 10-100× faster than a winding number on millions of
    points. The columns are nudged by a tiny irrational fraction of a voxel so that no line
    meets an edge or a vertex of the mesh.
    """
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    ax, ay, az = (np.asarray(a, dtype=np.float64) for a in axes)
    step = float(ax[1] - ax[0]) if len(ax) > 1 else 1.0
    x0, y0 = ax[0] + 1e-4 * np.sqrt(2.0) * step, ay[0] + 1e-4 * np.sqrt(3.0) * step
    p = v[f]  # (m, 3, 3)
    gx, gy = (p[..., 0] - x0) / step, (p[..., 1] - y0) / step  # column coordinates
    i0 = np.clip(np.ceil(gx.min(axis=1)), 0, len(ax)).astype(np.int64)
    i1 = np.clip(np.floor(gx.max(axis=1)), -1, len(ax) - 1).astype(np.int64)
    j0 = np.clip(np.ceil(gy.min(axis=1)), 0, len(ay)).astype(np.int64)
    j1 = np.clip(np.floor(gy.max(axis=1)), -1, len(ay) - 1).astype(np.int64)
    ni, nj = np.maximum(i1 - i0 + 1, 0), np.maximum(j1 - j0 + 1, 0)
    counts = ni * nj
    tri = np.repeat(np.arange(len(f)), counts)
    local = np.arange(int(counts.sum())) - np.repeat(np.cumsum(counts) - counts, counts)
    ci = i0[tri] + local // nj[tri]
    cj = j0[tri] + local % nj[tri]
    # barycentric coordinates of the column centre in the projected triangle
    qx, qy = ci.astype(np.float64), cj.astype(np.float64)
    ax_, ay_ = gx[tri, 0], gy[tri, 0]
    e1x, e1y = gx[tri, 1] - ax_, gy[tri, 1] - ay_
    e2x, e2y = gx[tri, 2] - ax_, gy[tri, 2] - ay_
    det = e1x * e2y - e1y * e2x
    flat = det == 0  # a triangle seen edge-on covers no column
    det = np.where(flat, 1.0, det)
    s = ((qx - ax_) * e2y - (qy - ay_) * e2x) / det
    t = (e1x * (qy - ay_) - e1y * (qx - ax_)) / det
    hit = ~flat & (s >= 0) & (t >= 0) & (s + t <= 1)
    tri, ci, cj, s, t = tri[hit], ci[hit], cj[hit], s[hit], t[hit]
    z = p[tri, 0, 2] + s * (p[tri, 1, 2] - p[tri, 0, 2]) + t * (p[tri, 2, 2] - p[tri, 0, 2])
    k = np.clip(np.ceil((z - az[0]) / (az[1] - az[0])), 0, len(az)).astype(np.int64)
    marks = np.zeros((len(ax), len(ay), len(az) + 1), dtype=np.int32)
    np.add.at(marks, (ci, cj, k), 1)
    return (np.cumsum(marks, axis=2)[:, :, :-1] % 2).astype(bool)


def ellipsoid(radii_vox) -> np.ndarray:
    """Structuring element: the voxel offsets inside an ellipsoid with these semi-axes."""
    r = np.broadcast_to(np.asarray(radii_vox, dtype=np.float64), (3,))
    n = np.ceil(r).astype(int)
    g = np.meshgrid(*[np.arange(-k, k + 1) for k in n], indexing="ij")
    return sum((gi / ri) ** 2 for gi, ri in zip(g, r, strict=True)) <= 1.0 + 1e-9


def open_close(inside: np.ndarray, radii_vox) -> tuple[np.ndarray, int]:
    """Opening then closing of a boolean grid by an axis-aligned ellipsoid with semi-axes
    ``radii_vox`` (voxels; one number for a ball), biggest body kept. Returns the new grid
    and the number of bodies dropped."""
    from scipy import ndimage

    ball = ellipsoid(radii_vox)
    opened = ndimage.binary_dilation(ndimage.binary_erosion(inside, ball), ball)
    closed = ndimage.binary_erosion(ndimage.binary_dilation(opened, ball), ball)
    labels, n = ndimage.label(closed)
    if n == 0:
        return closed, 0
    sizes = np.bincount(labels.ravel())
    sizes[0] = 0
    return labels == int(sizes.argmax()), int(n - 1)


def filter_features(vertices, faces, size_mm: float, *, layer_mm: float | None = None
                    ) -> tuple[np.ndarray, np.ndarray, FeatureReport]:
    """The shape without parts thinner or slots narrower than ``size_mm`` across the axis and
    ``layer_mm`` along it (default: ``size_mm``); ``size_mm`` = 0 turns it off.

    vertices are in mm (the spring frame). Returns the new (or the same) vertices and faces
    and a ``FeatureReport``. Raises ``GeometryError`` when nothing is left.
    """
    from scipy import ndimage

    from springcam.geometry.intake import grid_surface

    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    size = float(size_mm)
    if not np.isfinite(size) or size < 0:
        raise InputError(f"--min-feature must be ≥ 0 mm (0 turns it off), got {size_mm!r}")
    if size == 0:
        return v, f, FeatureReport(0.0, 0.0, 0.0, 0.0, 0.0, 0, False)
    layer = size if layer_mm is None else float(layer_mm)
    if not np.isfinite(layer) or layer <= 0:
        raise InputError(f"the feature size along the axis must be > 0 mm, got {layer_mm!r}")
    axes, step = _grid(v, size, layer)
    inside = inside_grid(v, f, axes)
    radii = 0.5 * np.array([size, size, layer]) / step
    kept, dropped = open_close(inside, radii)
    if not kept.any():
        raise GeometryError(
            f"the whole shape is thinner than --min-feature {size:g} mm; use a smaller "
            "--min-feature (or 0 to turn it off) or a larger --height"
        )
    removed = inside & ~kept
    filled = kept & ~inside

    def depth(mask, where) -> tuple[float, float]:
        """Deepest voxel of ``where`` from the nearest voxel outside ``mask``: (mm, sizes)."""
        if not where.any():
            return 0.0, 0.0
        idx = ndimage.distance_transform_edt(mask, sampling=tuple(step), return_distances=False,
                                             return_indices=True)
        off = np.stack([idx[i][where] - np.nonzero(where)[i] for i in range(3)], axis=1)
        return (float(np.linalg.norm(off * step, axis=1).max()),
                float(np.linalg.norm(off / (2.0 * radii), axis=1).max()))

    (removed_mm, removed_rel), (filled_mm, filled_rel) = depth(~kept, removed), depth(kept, filled)
    # adopted when something deeper than ADOPT_DEPTH ellipsoid diameters went or came
    applied = dropped > 0 or max(removed_rel, filled_rel) > ADOPT_DEPTH
    report = FeatureReport(size, layer, float(step[0]), removed_mm, filled_mm, dropped, applied)
    if not applied:
        return v, f, report
    field = ndimage.gaussian_filter(kept.astype(np.float64), sigma=0.7)
    nv, nf = grid_surface(field, [a[0] for a in axes], step)
    log.info("min feature %.2f mm: %s", size, report.summary())
    return nv, nf, report
