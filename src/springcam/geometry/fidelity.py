"""How much a shape still looks like its input, whatever the shape is made of.

Two-sided distance between two triangle surfaces: points sampled evenly (by area) on each are
measured to the other one — exactly, to the closest of the triangles whose own samples lie
nearest (cKDTree on dense samples, then point–triangle distance). The same numbers for every
optimiser: a moved copy of the input (IPOPT) and a derived mesh (projection) alike.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: points sampled on each surface for the statistics
SAMPLES = 20_000
#: most area-weighted samples a surface gets for the candidate search (plus one centroid a face)
MAX_DENSE = 1_000_000
#: candidate triangles per query point (from the nearest dense samples)
CANDIDATES = 8


@dataclass(frozen=True)
class Fidelity:
    """Two-sided surface distance input ↔ result, mm and as a fraction of the height."""

    mean_mm: float
    p95_mm: float
    max_mm: float
    height_mm: float
    input_to_result_mean_mm: float
    result_to_input_mean_mm: float

    def rel(self, mm: float) -> float:
        return mm / self.height_mm if self.height_mm > 0 else float("nan")

    def to_dict(self) -> dict:
        r = lambda x: round(float(x), 4)  # noqa: E731
        return {"mean_mm": r(self.mean_mm), "p95_mm": r(self.p95_mm), "max_mm": r(self.max_mm),
                "mean_rel_height": r(self.rel(self.mean_mm)),
                "p95_rel_height": r(self.rel(self.p95_mm)),
                "max_rel_height": r(self.rel(self.max_mm)),
                "input_to_result_mean_mm": r(self.input_to_result_mean_mm),
                "result_to_input_mean_mm": r(self.result_to_input_mean_mm),
                "height_mm": r(self.height_mm)}

    def summary(self) -> str:
        pct = lambda x: 100 * self.rel(x)  # noqa: E731
        return (f"fidelity: mean {self.mean_mm:.2f} / p95 {self.p95_mm:.2f} / max "
                f"{self.max_mm:.2f} mm ({pct(self.mean_mm):.1f} / {pct(self.p95_mm):.1f} / "
                f"{pct(self.max_mm):.1f} % of H)")


def sample_surface(vertices, faces, n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """(n, 3) points spread by area over the surface and the face of each (seeded)."""
    v = np.asarray(vertices, float)
    f = np.asarray(faces, np.int64)
    tri = v[f]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    rng = np.random.default_rng(seed)
    total = float(area.sum())
    if total <= 0:
        return tri[:, 0][:0], np.zeros(0, np.int64)
    fid = rng.choice(len(f), size=n, p=area / total)
    r1, r2 = rng.random(n), rng.random(n)
    s = np.sqrt(r1)
    w = np.column_stack([1 - s, s * (1 - r2), s * r2])
    return np.einsum("ij,ijk->ik", w, tri[fid]), fid


def surface_to_surface(points, vertices, faces, *, dense: int | None = None) -> np.ndarray:
    """(k,) distance of every point to the surface (vertices, faces), mm."""
    import trimesh
    from scipy.spatial import cKDTree

    from springcam.geometry.contours import QUICK_TREE

    p = np.asarray(points, float)
    v = np.asarray(vertices, float)
    f = np.asarray(faces, np.int64)
    if len(p) == 0:
        return np.zeros(0)
    # area-weighted samples find the big faces, centroids every face; the samples are capped
    # so a scan of millions of faces costs no more than memory for its centroids
    n_dense = dense or min(max(4 * len(f), 50_000), MAX_DENSE)
    samples, fid = sample_surface(v, f, n_dense, seed=1)
    # every face is a candidate of its own centroid too (small faces may get no sample)
    samples = np.vstack([samples, v[f].mean(axis=1)])
    fid = np.concatenate([fid, np.arange(len(f))])
    _, idx = cKDTree(samples, **QUICK_TREE).query(p, k=CANDIDATES)
    cand = fid[idx]  # (k, C)
    tri = v[f[cand.ravel()]]
    q = np.repeat(p, CANDIDATES, axis=0)
    closest = trimesh.triangles.closest_point(tri, q)
    d = np.linalg.norm(closest - q, axis=1).reshape(-1, CANDIDATES)
    return d.min(axis=1)


def fidelity(input_vertices, input_faces, result_vertices, result_faces, *,
             samples: int = SAMPLES, dense: int | None = None) -> Fidelity:
    """Two-sided distance statistics between the input and the result surface (``dense``:
    ``surface_to_surface``'s candidate samples a surface, default from its faces)."""
    return fidelity_and_deviation(input_vertices, input_faces, result_vertices, result_faces,
                                  samples=samples, dense=dense)[0]


def fidelity_and_deviation(input_vertices, input_faces, result_vertices, result_faces, *,
                           samples: int = SAMPLES, points=None,
                           dense: int | None = None) -> tuple[Fidelity, np.ndarray]:
    """(``fidelity``, distance of each of ``points`` to the input surface): the points are
    measured in the same search as the result's samples (one sampling and one tree of the
    input; a point's distance does not depend on the others measured with it). No
    ``points``: none measured (an empty array)."""
    a, _ = sample_surface(input_vertices, input_faces, samples, seed=2)
    b, _ = sample_surface(result_vertices, result_faces, samples, seed=3)
    p = np.zeros((0, 3)) if points is None else np.asarray(points, float).reshape(-1, 3)
    d_ab = surface_to_surface(a, result_vertices, result_faces, dense=dense)
    d_both = surface_to_surface(np.vstack([b, p]), input_vertices, input_faces, dense=dense)
    d_ba, d_p = d_both[:len(b)], d_both[len(b):]
    both = np.concatenate([d_ab, d_ba])
    z = np.asarray(input_vertices, float)[:, 2]
    return Fidelity(mean_mm=float(both.mean()), p95_mm=float(np.percentile(both, 95)),
                    max_mm=float(both.max()), height_mm=float(np.ptp(z)) if len(z) else 0.0,
                    input_to_result_mean_mm=float(d_ab.mean()),
                    result_to_input_mean_mm=float(d_ba.mean())), d_p
