"""Layered remesh benchmark: every test mesh at L=30 (10k faces) and L=120 (40k faces).

    .venv/bin/python benchmarks/bench_layering.py [names…] [--slices 30,120]

Prints one row per mesh and L: faces in/out, layers, wall time of ``layer_mesh``, smallest
angle, share of triangles with all angles ≥ 15°, and the two-sided Hausdorff distance to
the input as a fraction of the height. Real meshes come from ../shared/meshes (the closed
ones, repaired by springcam.geometry.intake), scaled to a
150 mm height with their "up" axis along z.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import trimesh

from springcam.geometry import shapes
from springcam.geometry.layering import hausdorff, layer_mesh, triangle_min_angles

MESHES = Path(__file__).resolve().parents[1].parent / "shared" / "meshes"
#: real meshes with their up axis (0 x, 1 y, 2 z)
REAL = {"cheburashka": 1, "cow": 1, "fandisk": 1, "spot": 1, "stanford-bunny": 1}
BUDGET = {30: 10_000, 120: 40_000}


def load_real(name: str, height: float = 150.0):
    """(vertices, faces) of a test mesh, repaired by intake (or, without it, just enough to
    be closed and outward), scaled and turned into a spring frame."""
    try:
        from springcam.geometry.intake import load_mesh

        repaired = load_mesh(MESHES / f"{name}.obj")
        v, faces = np.array(repaired.vertices, dtype=float), np.array(repaired.faces)
    except ImportError:
        mesh = trimesh.load(MESHES / f"{name}.obj", process=False, force="mesh")
        mesh.merge_vertices(merge_tex=True, merge_norm=True)
        mesh.update_faces(mesh.nondegenerate_faces())
        mesh.remove_unreferenced_vertices()
        if not mesh.is_watertight:
            mesh = _fan_fill(mesh)
        trimesh.repair.fix_normals(mesh)
        v, faces = np.array(mesh.vertices, dtype=float), np.array(mesh.faces)
    up = REAL.get(name, 2)
    v = v[:, [(up + 1) % 3, (up + 2) % 3, up]]  # cyclic: keeps the orientation
    v -= v.min(axis=0)
    v *= height / v[:, 2].max()
    v[:, :2] -= v[:, :2].mean(axis=0)
    return v, np.asarray(faces, dtype=np.int64)


def _fan_fill(mesh):
    from gpytoolbox import boundary_loops

    V, F = [np.asarray(mesh.vertices)], [np.asarray(mesh.faces)]
    n = len(mesh.vertices)
    for loop in boundary_loops(np.asarray(mesh.faces)):
        V.append(mesh.vertices[loop].mean(axis=0)[None])
        F.append(np.stack([np.roll(loop, -1), loop, np.full(len(loop), n)], axis=1))
        n += 1
    return trimesh.Trimesh(np.vstack(V), np.vstack(F), process=False)


def load_shape(name: str):
    mesh = shapes.CATALOGUE[name]()
    v = np.asarray(mesh.vertices, dtype=float)
    v[:, 2] -= v[:, 2].min()
    return v, np.asarray(mesh.faces, dtype=np.int64)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("names", nargs="*", default=[*shapes.CATALOGUE, *REAL])
    parser.add_argument("--slices", default="30,120")
    args = parser.parse_args()
    header = f"{'mesh':15s} {'L':>4s} {'faces in':>9s} {'faces out':>9s} {'layers':>6s} {'time s':>7s} {'min °':>6s} {'≥15°':>7s} {'Haus/H':>7s}"
    print(header)
    print("-" * len(header))
    for name in args.names:
        v, f = load_shape(name) if name in shapes.CATALOGUE else load_real(name)
        height = float(np.ptp(v[:, 2]))
        for slices in (int(s) for s in args.slices.split(",")):
            t0 = time.perf_counter()
            try:
                out = layer_mesh(v, f, slices=slices, face_budget=BUDGET.get(slices, 10_000))
            except Exception as exc:  # noqa: BLE001 - a benchmark reports and goes on
                print(f"{name:15s} {slices:4d} {len(f):9d}  FAILED: {exc}")
                continue
            dt = time.perf_counter() - t0
            ang = triangle_min_angles(out.vertices, out.faces)
            hd = hausdorff(v, f, out.vertices, out.faces) / height
            print(
                f"{name:15s} {slices:4d} {len(f):9d} {len(out.faces):9d} {out.n_layers:6d} {dt:7.2f} "
                f"{ang.min():6.2f} {100 * np.mean(ang >= 15):6.1f}% {100 * hd:6.2f}%",
                flush=True,
            )


if __name__ == "__main__":
    main()
