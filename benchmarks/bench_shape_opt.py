"""Shape optimisation timings and quality (issue 3).

    .venv/bin/python benchmarks/bench_shape_opt.py            # synthetic + every shared mesh
    .venv/bin/python benchmarks/bench_shape_opt.py --synthetic # only the two synthetic sizes
    .venv/bin/python benchmarks/bench_shape_opt.py --mesh spot --cones 4

Synthetic: a bulged surface of revolution, layered by construction, ≈10k triangles on 30
slices (target ≤ 10 s) and ≈40k on 120 slices (target ≤ 60 s). Meshes: each closed mesh
in ../shared/meshes at K = 2, 4, 6 and a_min = 0.2 the way ``springcam optimize MESH
--cones K`` runs it (axis search at K, 30 slices, 10k faces, runner-up axes when the shape
fails verification). One row per run: K (asked→used), status, iterations, seconds (shape
stage for synthetic rows; analysis + every attempt for meshes), min f·n_z, max / mean
deviation and max distance to the input surface over the height.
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
from springcam.pipeline import Stages, analyze, with_axis_fallback

MESHES = Path(__file__).resolve().parents[1].parent / "shared" / "meshes"
HEADER = (f"{'case':<24}{'K':>5}{'faces':>8}{'status':>17}{'iter':>6}{'time s':>9}"
          f"{'min fnz':>9}{'max/H':>8}{'mean/H':>8}{'surf/H':>8}")


def _print(name, K, seg, faces, height, shape=None, seconds=0.0, error=None):
    K = f"{K}" if seg is None or seg.cones == K else f"{K}→{seg.cones}"
    if error is not None:
        print(f"{name:<24}{K:>5}{faces:>8}{'SolverError':>17}{'':>6}{seconds:>9.1f}  {error}",
              flush=True)
        return
    s = shape
    print(f"{name:<24}{K:>5}{faces:>8}{s.solver_status:>17}{s.iterations:>6}"
          f"{seconds:>9.1f}{s.min_fnz:>9.4f}{s.max_deviation_mm / height:>8.4f}"
          f"{s.mean_deviation_mm / height:>8.4f}{s.surface_max_mm / height:>8.4f}", flush=True)


def row(name, K, layered, seg, a_min=0.2):
    """One optimisation of a given layered mesh and segmentation (no axis fallback)."""
    height = float(np.ptp(layered.vertices[:, 2]))
    t0 = time.perf_counter()
    try:
        s = optimize_shape(layered, seg, a_min=a_min, stages=Stages())
    except SpringcamError as exc:
        _print(name, K, seg, len(layered.faces), height, seconds=time.perf_counter() - t0,
               error=exc)
        return
    _print(name, K, seg, len(layered.faces), height, s, time.perf_counter() - t0)


def synthetic():
    for slices, sections, target in ((30, 167, 10), (120, 167, 60)):
        layered = layered_revolution(lambda z: 40 + 12 * np.sin(z / 200 * 2 * np.pi) + 0.05 * z,
                                     height=200, slices=slices, sections=sections)
        seg = segment(layered, cones=4)
        row(f"bulge L={slices} (≤{target}s)", 4, layered, seg)


def meshes(names=None, cones=(2, 4, 6)):
    """What ``springcam optimize MESH --cones K`` does: axis search at K, runner-up axes
    when the shape fails verification; the time column covers analysis and shape."""
    for path in sorted(MESHES.glob("*.obj")):
        if names and path.stem not in names:
            continue
        for K in cones:
            t0 = time.perf_counter()
            kw = dict(cones=K, slices=30, largest_body=True)
            try:
                analysis = analyze(path, **kw)
            except SpringcamError as exc:
                print(f"{path.stem:<24}{K:>5}  analysis failed: {exc}", flush=True)
                break
            tried = []

            def attempt(an, tried=tried):
                tried.append(an)
                return optimize_shape(an.layered, an.segmentation, a_min=0.2, stages=Stages())

            try:
                an, s = with_axis_fallback(analysis, attempt, analyze_kw=kw, stages=Stages())
            except SpringcamError as exc:
                an = tried[-1] if tried else analysis
                _print(path.stem, K, an.segmentation, len(an.layered.faces),
                       float(np.ptp(an.layered.vertices[:, 2])),
                       seconds=time.perf_counter() - t0, error=exc)
                continue
            axis = np.round(an.frame.axis, 3).tolist()
            _print(path.stem, K, an.segmentation, len(an.layered.faces),
                   float(np.ptp(an.layered.vertices[:, 2])), s, time.perf_counter() - t0)
            axes = []  # distinct axes tried, in order
            for t in tried:
                if not any(np.allclose(t.frame.axis, a) for a in axes):
                    axes.append(np.asarray(t.frame.axis))
            notes = [f"runner-up {len(axes) - 1}"] if len(axes) > 1 else []
            if an.features is not None and an.features.applied:
                notes.append(f"without thin parts: {an.features.summary()}")
            print(f"#   axis {axis}" + (f" ({'; '.join(notes)})" if notes else ""), flush=True)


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
