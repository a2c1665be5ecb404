"""CAM benchmark: a 10-part plan (10 sub-springs) → strips, layout, toolpaths, files.

Target (issue 5): CAM for a 10-part plan ≤ 5 s. Prints the stage timings, sheets, cut
lengths and G-code size. Run: ``.venv/bin/python benchmarks/bench_cam.py``.
"""

from __future__ import annotations

import sys
import tempfile
import time

import numpy as np

from springcam import pipeline
from springcam.cam.samples import spiral_spring_set


def _cone_with_holders():
    """A cone (ConeShape without optimisation) and H4's springs on it: strips + holders."""
    from springcam.geometry.model import ConeShape, Segmentation
    from springcam.geometry.shapes import layered_revolution
    from springcam.geometry.springs import make_springs
    from springcam.params import spring_params

    layered = layered_revolution(lambda z: 60.0 - 40.0 * np.asarray(z) / 120.0, height=120.0,
                                 slices=30)
    v, f = layered.vertices, layered.faces
    nz = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])[:, 2]
    lf = np.where(layered.layer_normal_z() >= 0, 1, -1)
    seg = Segmentation(f=lf, cones=1, mismatch=-1.0, switches=0,
                       branches=(tuple(range(layered.n_layers)),), parts_lower_bound=1)
    shape = ConeShape(layered=layered, segmentation=seg, vertices=v,
                      face_f=np.where(nz >= 0, 1, -1), a_min=0.25, min_fnz=0.25,
                      displacement=np.zeros(len(v)), max_deviation_mm=0.0,
                      mean_deviation_mm=0.0, iterations=0, solver_status="bench")
    return make_springs(shape, spring_params(d=3.0, a_min=0.25)), shape


def run(name, springs, shape=None, **kw):
    stages = pipeline.Stages()
    t0 = time.perf_counter()
    cam = pipeline.make_cam(springs, shape, stages=stages, **kw)
    t1 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        ex = pipeline.export_cam(cam, tmp, stages=stages)
    t2 = time.perf_counter()
    n_s = sum(p.role == "spring" for p in cam.parts)
    n_h = sum(p.role == "holder" for p in cam.parts)
    print(f"{name}: {n_s} strips + {n_h} holder pieces → {len(cam.sheets)} sheet(s); "
          f"make_cam {t1 - t0:.2f} s, export {t2 - t1:.2f} s, total {t2 - t0:.2f} s")
    for k, v in stages.timings_s.items():
        print(f"    {k:<22} {v:7.3f} s")
    for st, sh in zip(cam.stats, cam.sheets, strict=True):
        info = ex["sheets"][sh.id]
        print(f"    {sh.id}: {len(sh.placements)} parts, utilisation {sh.utilisation:.1%}, cut "
              f"{st.cut_length_mm / 1000:.2f} m, engrave {st.engrave_length_mm / 1000:.2f} m, "
              f"travel {st.travel_mm / 1000:.2f} m, "
              f"~{info.get('estimated_s', st.estimated_s) / 60:.1f} min (GRBL planner), G-code "
              f"{info['gcode_lines']} lines / {info['gcode_bytes']} B")
    print(f"    strip cut length by style: {cam.cut_length_by_style}")
    return t2 - t0


def main() -> int:
    # warm the heavy imports once (matplotlib, ezdxf) so the numbers are the CAM's own
    run("warm-up", spiral_spring_set(1))
    total = run("10 spiral sub-springs, strip style", spiral_spring_set(10))
    run("10 spiral sub-springs, single style", spiral_spring_set(10), cut_style="single")
    springs, shape = _cone_with_holders()
    run("cone: H4 springs + H6 holders", springs, shape)
    ok = total <= 5.0
    print(f"target CAM for a 10-part plan ≤ 5 s: {total:.2f} s {'OK' if ok else 'MISSED'}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
