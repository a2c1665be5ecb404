"""``springcam plan MESH`` end to end: wall seconds per case and where they go (issue 12).

    .venv/bin/python benchmarks/bench_plan.py                 # every case, defaults
    .venv/bin/python benchmarks/bench_plan.py --mesh spot --cones 6

One row per case, run as ``pipeline.plan`` runs for the CLI (analysis, shape, springs,
CAM, every file written to a scratch folder): input faces, wall seconds, then the
seconds of each stage group (``analyze``, ``shape``, ``springs``, ``cam`` without its
file writing, ``write`` = every file: sheets, previews, guide, holder solids) and the
three slowest single stages. Goal: ≤ 60 s for every case, ≤ 20 s for inputs up to 20k
faces. Cases are those of ``bench_shape_opt``.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import trimesh
from bench_shape_opt import cases

from springcam.errors import SpringcamError
from springcam.pipeline import Stages, plan

GROUPS = ("analyze", "shape", "springs", "cam", "write")
HEADER = (f"{'case':<16}{'faces':>8}{'K':>3}{'wall s':>8}" + "".join(f"{g:>9}" for g in GROUPS)
          + "  slowest stages")


def _group(name: str) -> str:
    """A stage's group; ``cam: svg`` etc. happen inside ``write`` and are counted there."""
    for g in GROUPS:
        if name.startswith(g):
            return g
    return "analyze"  # intake, axis, layering, segmentation


def row(name, path, kw, K):
    faces = len(trimesh.load(path, force="mesh", process=False).faces)
    stages = Stages()
    out = Path(tempfile.mkdtemp(prefix="bench_plan_")) / "plan"
    t0 = time.perf_counter()
    try:
        plan(path, out_dir=out, cones=K, stages=stages, **kw)
    except SpringcamError as exc:
        print(f"{name:<16}{faces:>8}{K:>3}{time.perf_counter() - t0:>8.1f}  "
              f"{type(exc).__name__}: {str(exc)[:160]}", flush=True)
        return
    wall = time.perf_counter() - t0
    t = stages.timings_s
    write = t.get("write", 0.0)
    groups = dict.fromkeys(GROUPS, 0.0)
    for k, v in t.items():
        if k == "write" or k in _WRITE_STAGES:
            continue
        groups[_group(k)] += v
    groups["write"] = write
    slow = sorted(t.items(), key=lambda kv: -kv[1])
    slow = ", ".join(f"{k} {v:.1f}" for k, v in slow if k != "write")
    print(f"{name:<16}{faces:>8}{K:>3}{wall:>8.1f}" + "".join(f"{groups[g]:>9.1f}" for g in GROUPS)
          + f"  {slow[:150]}", flush=True)


#: CAM stages that run inside ``write`` (file export), so their seconds are in ``write``
_WRITE_STAGES = {"cam: export", "cam: time estimate", "cam: guide", "cam: solids"}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--mesh", action="append", help="only these cases (repeatable)")
    ap.add_argument("--cones", type=int, default=4, help="K (default 4, plan's default)")
    args = ap.parse_args()
    print(HEADER, flush=True)
    for name, path, kw in cases(args.mesh, False):
        row(name, path, kw, args.cones)


if __name__ == "__main__":
    main()
