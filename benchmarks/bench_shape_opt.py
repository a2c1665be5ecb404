"""Shape stage: verified or not, optimiser, fallbacks, time and fidelity per mesh (issue 12).

    .venv/bin/python benchmarks/bench_shape_opt.py                       # everything, K = 2, 4, 6
    .venv/bin/python benchmarks/bench_shape_opt.py --cones 4 --mesh cow --mesh spot
    .venv/bin/python benchmarks/bench_shape_opt.py --optimizer ipopt --generated

One row per (case, K), run the way ``springcam plan MESH --cones K`` runs its geometry half
(``pipeline.plan_geometry``: analysis, shape, springs and their packability proof; CAM is
not included): verified (the shape's own check and the springs' proof passed), the
optimiser that produced the shape, the fallbacks that fired (retries inside the shape stage,
seam turns, the thin-part filter, runner-up axes; a height lowered to fit the sheet is a
note, not a fallback), seconds, the two-sided surface distance
input ↔ shape as mean / p95 / max in % of the height (and the shape stage's own seconds,
every attempt of it, springs not included), and the number of spring parts
(sub-springs). Cases: every closed mesh in ../shared/meshes (teapot through --solidify;
the flat woody and alligator are refused by intake and left out) and the generated vase,
two hills and branch of ``geometry.shapes``.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from springcam.errors import SpringcamError
from springcam.geometry import shapes
from springcam.pipeline import Stages, plan_geometry

MESHES = Path(__file__).resolve().parents[1].parent / "shared" / "meshes"
#: shared meshes and their intake options (teapot: 3 open bodies → rebuilt solid)
SHARED = {"cheburashka": {}, "cow": {}, "fandisk": {}, "spot": {}, "stanford-bunny": {},
          "suzanne": {"largest_body": True}, "teapot": {"solidify": 96}}
GENERATED = ("vase", "two_hills", "branch")
HEADER = (f"{'case':<16}{'K':>3}{'verified':>9}{'optimiser':>11}{'fallbacks':>10}{'time s':>8}"
          f"{'shape s':>8}{'mean%H':>8}{'p95%H':>7}{'max%H':>7}{'parts':>6}  notes")


def cases(names, generated_only: bool):
    tmp = Path(tempfile.mkdtemp(prefix="bench_shape_"))
    if not generated_only:
        for name, kw in SHARED.items():
            if not names or name in names:
                yield name, MESHES / f"{name}.obj", kw
    for name in GENERATED:
        if not names or name in names:
            path = tmp / f"{name}.stl"
            shapes.CATALOGUE[name]().export(path)
            yield name, path, {}


def row(name, path, kw, K, optimizer):
    t0 = time.perf_counter()
    stages = Stages()

    def shape_s():  # the shape stage's own seconds (every attempt), springs excluded
        return sum(v for k, v in stages.timings_s.items() if k.startswith("shape"))

    try:
        geo = plan_geometry(path, cones=K, optimizer=optimizer, stages=stages, **kw)
    except SpringcamError as exc:
        print(f"{name:<16}{K:>3}{'no':>9}{optimizer:>11}{'':>10}{time.perf_counter() - t0:>8.1f}"
              f"{shape_s():>8.1f}{'':>28}  {type(exc).__name__}: {str(exc)[:160]}", flush=True)
        return
    s = geo.shape
    fid = s.fidelity
    pct = [100 * fid.rel(x) for x in (fid.mean_mm, fid.p95_mm, fid.max_mm)]
    fb = "; ".join([f[:70] for f in s.fallbacks] + [n[:40] for n in geo.notes])
    print(f"{name:<16}{K:>3}{'yes':>9}{s.optimizer:>11}{len(s.fallbacks):>10}"
          f"{time.perf_counter() - t0:>8.1f}{shape_s():>8.1f}{pct[0]:>8.2f}{pct[1]:>7.2f}{pct[2]:>7.2f}"
          f"{len(geo.springs.sub_springs):>6}  {fb}", flush=True)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--mesh", action="append", help="only these cases (repeatable)")
    ap.add_argument("--cones", type=int, action="append", help="K (repeatable; default 2, 4, 6)")
    ap.add_argument("--optimizer", default="projection", choices=("projection", "ipopt"))
    ap.add_argument("--generated", action="store_true", help="only the generated shapes")
    args = ap.parse_args()
    print(HEADER, flush=True)
    for name, path, kw in cases(args.mesh, args.generated):
        for K in args.cones or (2, 4, 6):
            row(name, path, kw, K, args.optimizer)


if __name__ == "__main__":
    main()
