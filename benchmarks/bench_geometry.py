"""Geometry benchmark: per-stage times and results of ``pipeline.analyze`` on the test meshes.

    .venv/bin/python benchmarks/bench_geometry.py [--meshes DIR] [--slices 30] [--cones 4]
                                                  [--solidify 96] [NAME ...]

For every mesh in ../shared/meshes: intake (repair), axis search, layering and segmentation
times, then the axis, mismatch, layers, branches and the lower bound on packable parts.
Meshes that are refused (flat ones) are listed with their one-line message; meshes refused
as open or as several bodies are retried with ``--solidify RES``. A mesh that takes longer
than ``--timeout`` seconds is stopped (SIGALRM) and reported with the stage it was in.
"""

from __future__ import annotations

import argparse
import signal
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
MESHES = ROOT.parent / "shared" / "meshes"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("names", nargs="*", help="mesh file names (default: all)")
    ap.add_argument("--meshes", type=Path, default=MESHES)
    ap.add_argument("--slices", type=int, default=30)
    ap.add_argument("--cones", type=int, default=4)
    ap.add_argument("--solidify", type=int, default=96, help="resolution for the open / multi-body retry")
    ap.add_argument("--timeout", type=int, default=300, help="seconds per mesh (0: none)")
    args = ap.parse_args(argv)

    class Timeout(Exception):
        pass

    def alarm(signum, frame):
        raise Timeout()

    signal.signal(signal.SIGALRM, alarm)

    from springcam import pipeline
    from springcam.errors import SpringcamError

    paths = sorted(p for p in args.meshes.iterdir() if p.suffix.lower() in {".obj", ".stl", ".ply", ".off", ".glb", ".3mf"})
    if args.names:
        paths = [p for p in paths if p.name in args.names or p.stem in args.names]
    header = (f"{'mesh':<24}{'faces':>7}{'intake':>8}{'axis':>7}{'layer':>7}{'seg':>7}"
              f"  {'axis (x, y, z)':<25}{'mismatch':>9}{'layers':>7}{'branch':>7}{'parts':>6}")
    print(f"slices {args.slices}, cones {args.cones}")
    print(header)
    print("-" * len(header))
    total = time.perf_counter()
    for path in paths:
        attempts = [(path.name, None)]
        while attempts:
            label, solidify = attempts.pop(0)
            running: list[str] = []
            stages = pipeline.Stages(
                reporter=lambda event, name, seen=running: seen.append(name) if event == "start" else None
            )
            signal.alarm(max(int(args.timeout), 0))
            try:
                a = pipeline.analyze(path, slices=args.slices, cones=args.cones, solidify=solidify, stages=stages)
            except Timeout:
                where = running[-1] if running else "?"
                print(f"{label:<24}timed out after {args.timeout} s in stage {where!r}")
                continue
            except SpringcamError as exc:
                t = stages.timings_s
                stage_times = " ".join(f"{k} {v:.2f}s" for k, v in t.items())
                print(f"{label:<24}refused: {exc}" + (f"  [{stage_times}]" if stage_times else ""))
                text = str(exc)
                if solidify is None and ("open after repair" in text or "separate bodies" in text
                                         or "non-manifold" in text):
                    attempts.append((f"{path.name} (solidify {args.solidify})", args.solidify))
                continue
            finally:
                signal.alarm(0)
            t = stages.timings_s
            s = a.segmentation
            ax = ", ".join(f"{x:+.3f}" for x in a.axis)
            print(f"{label:<24}{len(a.input.faces):>7}{t.get('intake', 0):>8.2f}{t.get('axis', 0):>7.2f}"
                  f"{t.get('layering', 0):>7.2f}{t.get('segmentation', 0):>7.3f}  ({ax}){'':<2}"
                  f"{s.mismatch:>9.4f}{a.layered.n_layers:>7}{len(s.branches):>7}{s.parts_lower_bound:>6}")
            sys.stdout.flush()
    print(f"total {time.perf_counter() - total:.1f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
