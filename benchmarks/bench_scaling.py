"""Scaling benchmark: analyze and plan time and peak memory as the input mesh grows.

    .venv/bin/python benchmarks/bench_scaling.py [--mesh ../shared/meshes/cheburashka.obj]
        [--sizes 0.1,0.4,1.6] [--format stl|ply|obj] [--no-plan] [--keep DIR]

The shared mesh (or a generated shape: ``--mesh vase``) is decimated once to ``sizes[0]·10⁶ / 4^k`` faces, then subdivided (trimesh
``subdivide``: every face into 4, so the shape is identical) to ≈0.1M, 0.4M and 1.6M faces,
written as binary STL (or PLY/OBJ) to a temporary folder, and ``springcam analyze --json``
and ``springcam plan`` are run on each as subprocesses. Times are wall clock of the whole
command (Python start-up included) and its CPU time (user + system, less sensitive to
other load on a shared machine); peak memory is the child's max RSS
(``resource.getrusage(RUSAGE_CHILDREN)``, each command run from a fresh interpreter).
The machine is shared: numbers are noisy, compare ratios within one run.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
MESH = ROOT.parent / "shared" / "meshes" / "cheburashka.obj"


def make_meshes(mesh_path: Path, sizes_m: list[float], folder: Path, fmt: str) -> list[Path]:
    """Write the shared mesh at each size (millions of faces), same shape, into ``folder``."""
    import fast_simplification
    import numpy as np
    import trimesh

    from springcam.geometry import shapes
    from springcam.geometry.intake import load_mesh

    if str(mesh_path) in shapes.CATALOGUE:  # a generated shape
        g = shapes.CATALOGUE[str(mesh_path)]()
        v, f = np.array(g.vertices, dtype=np.float64), np.array(g.faces, dtype=np.int64)
    else:
        m = load_mesh(mesh_path)
        v, f = np.array(m.vertices), np.array(m.faces)
    base = int(round(sizes_m[0] * 1e6))
    steps = 0
    while base >= len(f) * 1.2:
        base //= 4
        steps += 1
    if len(f) > base:
        v, f = fast_simplification.simplify(v, f, target_reduction=1.0 - base / len(f))
    out = []
    mesh = trimesh.Trimesh(v, f, process=False)
    for size in sizes_m:
        while len(mesh.faces) < 0.8 * size * 1e6:
            mesh = mesh.subdivide()
        p = folder / f"{mesh_path.stem}-{len(mesh.faces)}.{fmt}"
        mesh.export(p, file_type=fmt)
        out.append(p)
    return out


def run(cmd: list[str]) -> tuple[float, float, float, subprocess.CompletedProcess]:
    """(wall seconds, CPU seconds, peak RSS GB, result) of one command, in a fresh child so RUSAGE_CHILDREN
    holds this command's peak only."""
    probe = (
        "import resource, subprocess, sys, time, json\n"
        "t = time.perf_counter()\n"
        "r = subprocess.run(sys.argv[1:], capture_output=True, text=True)\n"
        "dt = time.perf_counter() - t\n"
        "u = resource.getrusage(resource.RUSAGE_CHILDREN)\n"
        "print(json.dumps([dt, u.ru_utime + u.ru_stime, u.ru_maxrss, r.returncode, r.stdout,"
        " r.stderr]))\n"
    )
    out = subprocess.run([sys.executable, "-c", probe, *cmd], capture_output=True, text=True,
                         check=True)
    dt, cpu, rss_kb, code, so, se = json.loads(out.stdout)
    return dt, cpu, rss_kb / 1024**2, subprocess.CompletedProcess(cmd, code, so, se)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mesh", type=Path, default=MESH,
                    help="a mesh file or a generated shape name (geometry.shapes: vase, …)")
    ap.add_argument("--sizes", default="0.1,0.4,1.6", help="millions of faces, comma separated")
    ap.add_argument("--format", default="stl", choices=("stl", "ply", "obj"))
    ap.add_argument("--no-plan", action="store_true", help="analyze only")
    ap.add_argument("--keep", type=Path, help="write the meshes here (and keep them)")
    args = ap.parse_args(argv)
    sizes = [float(s) for s in args.sizes.split(",")]
    springcam = str(Path(sys.executable).with_name("springcam"))

    with tempfile.TemporaryDirectory() as tmp:
        folder = args.keep or Path(tmp)
        folder.mkdir(parents=True, exist_ok=True)
        t0 = time.perf_counter()
        paths = make_meshes(args.mesh, sizes, folder, args.format)
        print(f"{args.mesh.name}: wrote {len(paths)} meshes in {time.perf_counter() - t0:.1f} s "
              f"(shared machine: timings are noisy)")
        head = (f"{'faces':>10} {'MB':>4} {'analyze':>8} {'cpu':>6} {'intake':>7} {'work':>6}"
                f" {'axis':>6} {'layer':>6} {'peak GB':>8}  {'axis':<22}{'parts':>6}"
                f" {'plan':>7} {'cpu':>6} {'peak GB':>8}")
        print(head)
        print("-" * len(head))
        first = last = None
        notes = []
        for p in paths:
            dt, cpu, rss, r = run([springcam, "analyze", str(p), "--json", "--no-progress"])
            if r.returncode:
                print(f"{p.name}: analyze failed: {r.stderr.strip().splitlines()[-1:]}")
                continue
            s = json.loads(r.stdout)
            t = s["timings_s"]
            first, last = first or (dt, cpu), (dt, cpu)
            notes.append(f"{s['input']['faces']:,}: {s.get('working_copy', {}).get('text', '?')}")
            ax = ",".join(f"{x:+.3f}" for x in s["axis"])
            line = (f"{s['input']['faces']:>10,} {p.stat().st_size / 1e6:>4.0f} {dt:>8.1f}"
                    f" {cpu:>6.1f} {t.get('intake', 0):>7.1f} {t.get('working copy', 0):>6.1f}"
                    f" {t.get('axis', 0):>6.1f} {t.get('layering', 0):>6.1f} {rss:>8.2f}"
                    f"  {ax:<22}{s['parts_lower_bound']:>6}")
            if not args.no_plan:
                with tempfile.TemporaryDirectory() as out:
                    pdt, pcpu, prss, pr = run([springcam, "plan", str(p), "-o",
                                               str(Path(out) / "plan"), "--no-progress"])
                ok = "" if pr.returncode == 0 else " (failed: " + (
                    pr.stderr.strip().splitlines() or ["?"])[-1][:60] + ")"
                line += f" {pdt:>7.1f} {pcpu:>6.1f} {prss:>8.2f}{ok}"
            print(line)
            sys.stdout.flush()
        for n in notes:
            print("  " + n)
        if first and last:
            print(f"analyze largest/smallest: wall {last[0] / first[0]:.2f}×, "
                  f"CPU {last[1] / first[1]:.2f}×")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
