"""Assembly guide benchmark: time to render ``assembly.pdf`` for multi-spring plans.

Issue 13 asks for a guide with a picture per step that stays fast (a few seconds for a
multi-spring plan). Prints, per plan: parts, pages, pictures' polygons, wall and CPU seconds
for the whole PDF, and its size. Run: ``.venv/bin/python benchmarks/bench_guide.py``.
"""

from __future__ import annotations

import re
import sys
import time

from springcam import pipeline
from springcam.cam.samples import cone_row, spiral_spring_set
from springcam.export import guide, guide_render


def run(name, cam) -> float:
    t0, c0 = time.perf_counter(), time.process_time()
    scene = guide_render.build_scene(cam.holders, cam.springs)
    t1, c1 = time.perf_counter(), time.process_time()
    pdf = guide.assembly_pdf(cam)
    t2, c2 = time.perf_counter(), time.process_time()
    pages = len(re.findall(rb"/Type\s*/Page\b", pdf))
    n_s = sum(p.kind == "strip" for p in cam.parts)
    n_h = sum(p.kind == "holder" for p in cam.parts)
    print(f"{name}: {n_s} strips + {n_h} holder pieces, {pages} pages, "
          f"{len(scene.paths)} polygons per full picture; scene {t1 - t0:.2f} s "
          f"(cpu {c1 - c0:.2f}), pdf {t2 - t1:.2f} s (cpu {c2 - c1:.2f}), "
          f"{len(pdf) / 1e6:.2f} MB")
    return c2 - c1


def main() -> int:
    run("warm-up", pipeline.make_cam(spiral_spring_set(1)))  # imports, fonts
    run("10 spiral sub-springs, no holders", pipeline.make_cam(spiral_spring_set(10)))
    worst = 0.0
    for n in (2, 3):
        shape, springs = cone_row(n)
        cam = pipeline.make_cam(springs, shape, spring_profile="plywood-3mm")
        worst = max(worst, run(f"{n} cones, {n} springs", cam))
    print(f"slowest multi-spring guide: {worst:.2f} s CPU")
    return 0


if __name__ == "__main__":
    sys.exit(main())
