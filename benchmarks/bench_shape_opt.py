"""Shape optimisation timings and quality (issue 3).

    .venv/bin/python benchmarks/bench_shape_opt.py            # synthetic + every shared mesh
    .venv/bin/python benchmarks/bench_shape_opt.py --synthetic # only the two synthetic sizes
    .venv/bin/python benchmarks/bench_shape_opt.py --mesh spot --cones 4

Synthetic: a bulged surface of revolution, layered by construction, ≈10k triangles on 30
slices (target ≤ 10 s) and ≈40k on 120 slices (target ≤ 60 s). Meshes: each closed mesh
in ../shared/meshes analysed once (axis search at K = 4, 30 slices, 10k faces), then
segmented and optimised at K = 2, 4, 6 with a_min = 0.2. Prints one row per run: status,
iterations, seconds of the shape stage, min f·n_z, max / mean deviation over the height.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from springcam.errors import SpringcamError
from springcam.geometry.segmentation import segment
from springcam.geometry.shape_opt import optimize_shape
from springcam.geometry.shapes import layered_revolution
from springcam.pipeline import Stages, analyze

MESHES = Path(__file__).resolve().parents[1].parent / "shared" / "meshes"
HEADER = (f"{'case':<24}{'K':>5}{'faces':>8}{'status':>17}{'iter':>6}{'time s':>9}"
          f"{'min fnz':>9}{'max/H':>8}{'mean/H':>8}{'surf/H':>8}")


def row(name, K, layered, seg, a_min=0.2):
    K = f"{K}" if seg.cones == K else f"{K}→{seg.cones}"
    stages = Stages()
    t0 = time.perf_counter()
    height = float(np.ptp(layered.vertices[:, 2]))
    try:
        s = optimize_shape(layered, seg, a_min=a_min, stages=stages)
    except SpringcamError as exc:
        dt = time.perf_counter() - t0
        print(f"{name:<24}{K:>5}{len(layered.faces):>8}{'SolverError':>17}{'':>6}{dt:>9.1f}  {exc}",
              flush=True)
        return
    dt = time.perf_counter() - t0
    print(f"{name:<24}{K:>5}{len(layered.faces):>8}{s.solver_status:>17}{s.iterations:>6}"
          f"{dt:>9.1f}{s.min_fnz:>9.4f}{s.max_deviation_mm / height:>8.4f}"
          f"{s.mean_deviation_mm / height:>8.4f}{s.surface_max_mm / height:>8.4f}", flush=True)


def synthetic():
    for slices, sections, target in ((30, 167, 10), (120, 167, 60)):
        layered = layered_revolution(lambda z: 40 + 12 * np.sin(z / 200 * 2 * np.pi) + 0.05 * z,
                                     height=200, slices=slices, sections=sections)
        seg = segment(layered, cones=4)
        row(f"bulge L={slices} (≤{target}s)", 4, layered, seg)


def meshes(names=None, cones=(2, 4, 6)):
    for path in sorted(MESHES.glob("*.obj")):
        if names and path.stem not in names:
            continue
        try:
            t0 = time.perf_counter()
            analysis = analyze(path, cones=4, slices=30, largest_body=True)
            print(f"# {path.stem}: axis {np.round(analysis.frame.axis, 3).tolist()}, "
                  f"analysis {time.perf_counter() - t0:.1f} s", flush=True)
        except SpringcamError as exc:
            print(f"{path.stem:<24}  analysis failed: {exc}", flush=True)
            continue
        for K in cones:
            seg = segment(analysis.layered, cones=K)
            row(path.stem, K, analysis.layered, seg)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--synthetic", action="store_true")
    ap.add_argument("--meshes-only", action="store_true")
    ap.add_argument("--mesh", action="append")
    ap.add_argument("--cones", type=int, action="append")
    args = ap.parse_args()
    print(HEADER)
    if args.synthetic or not (args.mesh or args.meshes_only):
        synthetic()
    if not args.synthetic:
        meshes(args.mesh, tuple(args.cones or (2, 4, 6)))


if __name__ == "__main__":
    main()
