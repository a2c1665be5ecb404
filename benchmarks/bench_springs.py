"""Spring stage benchmark.

1. springs for a 30-slice, ≈10k-triangle shape of revolution (target ≤ 2 s);
2. with the full pipeline (``pipeline.analyze``/``optimize``): for every closed mesh in
   ../shared/meshes at K = 4: springs, sub-springs (= packable parts), total strip length,
   min gap between windings, and the stage times.

    .venv/bin/python benchmarks/bench_springs.py [--meshes] [--only NAME ...] [--json OUT]
        [--optimizer ipopt|projection]

``springs_s`` adds up every seam the plan tried (``seams``: 1 when the first one packed).
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import numpy as np

from springcam import pipeline
from springcam.geometry.shapes import layered_revolution
from springcam.geometry.springs import as_cone_shape, make_springs, verify_springs
from springcam.params import spring_params

MESHES = Path(__file__).resolve().parents[1].parent / "shared" / "meshes"


def synthetic(repeats: int = 3) -> dict:
    height = 120.0
    lay = layered_revolution(
        # widest on the plane z = 54 so that no layer is a vertical band
        lambda z: 60.0 * np.maximum(1 - np.abs(z - 54.0) / np.where(z < 54.0, 54.0, 66.0), 1e-3) ** 0.6,
        height=height, slices=30, sections=166,
    )
    shape = as_cone_shape(lay)
    params = spring_params(a_min=0.3)
    times, vtimes = [], []
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = make_springs(shape, params)
        times.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        rep = verify_springs(out)
        vtimes.append(time.perf_counter() - t0)
    return {
        "shape": "spindle of revolution, 30 slices, 166 sections", "triangles": int(len(lay.faces)),
        "springs_s": round(min(times), 3), "verify_s": round(min(vtimes), 3),
        "sub_springs": len(out.sub_springs), "turns": [round(s.turns, 2) for s in out.sub_springs],
        "min_gap_mm": round(rep.min_gap_mm, 3), "g_mm": params.g,
    }


def real_meshes(only: list[str] | None, cones: int = 4, **extra) -> list[dict]:
    if not hasattr(pipeline, "analyze"):
        print("pipeline.analyze not available yet: skipping the real meshes")
        return []
    rows = []
    for mesh in sorted(MESHES.glob("*.obj")):
        if only and mesh.stem not in only:
            continue
        stages = pipeline.Stages()
        t0 = time.perf_counter()
        try:
            geo = pipeline.plan_geometry(mesh, cones=cones, stages=stages, **extra)
        except Exception as exc:  # noqa: BLE001 - a benchmark reports every failure and goes on
            rows.append({"mesh": mesh.stem, "error": f"{type(exc).__name__}: {exc}"[:200],
                         "total_s": round(time.perf_counter() - t0, 1)})
            print(rows[-1])
            continue
        ss = geo.springs
        subs = ss.sub_springs
        rows.append({
            "mesh": mesh.stem,
            "springs": len(ss.springs),
            "sub_springs": len(subs),
            "strip_length_mm": round(sum(s.length_mm for s in subs), 1),
            "turns": round(sum(s.turns for s in subs), 1),
            "min_gap_mm": round(min((s.min_gap_mm for s in subs), default=math.inf), 3),
            "h_mm": round(ss.h, 2), "g_mm": ss.g,
            "springs_s": stages.timings_s.get("springs"),
            "seams": 1 + sum("seam turned" in f for f in geo.shape.fallbacks),
            "verify_s": stages.timings_s.get("springs: verify"),
            "total_s": round(time.perf_counter() - t0, 1),
        })
        print(rows[-1])
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--meshes", action="store_true", help="also run the shared meshes")
    ap.add_argument("--only", nargs="*", help="mesh names (stems) to run")
    ap.add_argument("--json", type=Path, help="write the results here")
    ap.add_argument("--optimizer", choices=pipeline.OPTIMIZERS, default=pipeline.OPTIMIZERS[0],
                    help="shape stage of the real meshes")
    args = ap.parse_args()
    res = {"synthetic": synthetic()}
    print(res["synthetic"])
    if args.meshes or args.only:
        res["meshes"] = real_meshes(args.only, optimizer=args.optimizer)
    if args.json:
        args.json.write_text(json.dumps(res, indent=2))


if __name__ == "__main__":
    main()
