"""GRBL planner simulation: naive vs simulated times on the jobs GRBL.md measured, and speed.

Run: ``.venv/bin/python benchmarks/bench_planner.py``

GRBL.md gives the firmware-measured deviation of the naive estimate (length ÷ F, rapids at
``$110``) for four kinds of job, but not the jobs themselves; the jobs below are rebuilt
from those descriptions in the shape springcam exports (one M4, S on the motion lines, G0
travel), so only the direction and the rough size of each deviation can be compared.
The sizes (5 mm squares, 1 mm circles at F1500) were picked from the sensitivity table
this script prints: one size reproduces both squares measurements at once.
"""

from __future__ import annotations

import math
import time

from springcam.machine.planner import simulate
from springcam.params import load_machine

#: (naive − firmware) / firmware, measured on GRBL 1.1h (GRBL.md)
MEASURED_PCT = {"spiral": +0.8, "squares": -11.0, "squares_a200": -38.0, "circles_a200": -51.0}


def _header(title: str) -> list[str]:
    return [f"; {title}", "G21 G90 G94", "M4 S0", f"; operation: {title}"]


def spiral_job(segments: int = 1500, turns: float = 10, r0: float = 5.0, r1: float = 100.0,
               centre=(200.0, 200.0), feed: float = 1500, s: int = 800) -> list[str]:  # fmt: skip
    """An Archimedean spiral of ``segments`` G1 lines, reached by a diagonal G0."""
    cx, cy = centre
    lines = _header("spiral") + [f"G0 X{cx + r0:.3f} Y{cy:.3f}"]
    for i in range(1, segments + 1):
        t = i / segments
        a = 2 * math.pi * turns * t
        r = r0 + (r1 - r0) * t
        word = f" S{s} F{feed:g}" if i == 1 else ""
        lines.append(f"G1 X{cx + r * math.cos(a):.3f} Y{cy + r * math.sin(a):.3f}{word}")
    return lines + ["M5", "G0 X0 Y0"]


def squares_job(n: int = 200, size: float = 5.0, pitch: float = 10.0, cols: int = 20,
                feed: float = 1500, s: int = 800) -> list[str]:  # fmt: skip
    """``n`` small squares on a grid, G0 hops between them."""
    lines = _header("squares")
    for k in range(n):
        x, y = 10 + (k % cols) * pitch, 10 + (k // cols) * pitch
        lines.append(f"G0 X{x:.3f} Y{y:.3f}")
        lines.append(f"G1 X{x + size:.3f} S{s} F{feed:g}")
        lines += [f"G1 Y{y + size:.3f}", f"G1 X{x:.3f}", f"G1 Y{y:.3f}"]
    return lines + ["M5", "G0 X0 Y0"]


def circles_job(n: int = 200, radius: float = 1.0, pitch: float = 5.0, cols: int = 20,
                feed: float = 1500, s: int = 800) -> list[str]:  # fmt: skip
    """``n`` small full circles (one G2 each, cut into chords by ``$12``), G0 hops."""
    lines = _header("circles")
    for k in range(n):
        x, y = 10 + (k % cols) * pitch, 10 + (k // cols) * pitch
        lines.append(f"G0 X{x:.3f} Y{y:.3f}")
        lines.append(f"G2 X{x:.3f} Y{y:.3f} I{radius:g} J0 S{s} F{feed:g}")
    return lines + ["M5", "G0 X0 Y0"]


def segments_job(seg: float, length: float = 100.0, feed: float = 6000) -> list[str]:
    """``length`` mm straight, in ``seg`` mm G1 segments (GRBL.md planner item 6)."""
    n = int(round(length / seg))
    return ["G21 G90", "M4 S0"] + [
        f"G1 X{seg * i:.3f} S500" + (f" F{feed:g}" if i == 1 else "") for i in range(1, n + 1)
    ]


def _dev(r) -> float:
    return 100 * (r.naive_s - r.time_s) / r.time_s


def main() -> None:
    machine = load_machine("grbl")
    slow = machine.with_settings({120: 200, 121: 200})
    jobs = {
        "spiral": (spiral_job(), machine),
        "squares": (squares_job(), machine),
        "squares_a200": (squares_job(), slow),
        "circles_a200": (circles_job(), slow),
    }
    print(f"{'job':14} {'lines':>6} {'blocks':>7} {'naive s':>9} {'sim s':>9} "
          f"{'naive dev %':>11} {'GRBL.md %':>9} {'sim ms':>7}")  # fmt: skip
    for name, (lines, mach) in jobs.items():
        t0 = time.perf_counter()
        r = simulate(lines, mach)
        dt = (time.perf_counter() - t0) * 1000
        dev = _dev(r)
        print(f"{name:14} {r.lines:6d} {r.blocks:7d} {r.naive_s:9.2f} {r.time_s:9.2f} "
              f"{dev:+11.1f} {MEASURED_PCT[name]:+9.1f} {dt:7.1f}")  # fmt: skip

    print("\nsensitivity (naive deviation %, at 1000 / 200 mm/s²):")
    for size in (5.0, 10.0, 20.0):
        for feed in (1500, 3000):
            job = squares_job(size=size, pitch=size + 5, feed=feed)
            devs = [_dev(simulate(job, m)) for m in (machine, slow)]
            print(f"  squares {size:4.0f} mm F{feed}: {devs[0]:+6.1f} {devs[1]:+6.1f}")
    for radius in (1.0, 2.0, 5.0):
        job = circles_job(radius=radius, pitch=2 * radius + 3)
        devs = [_dev(simulate(job, m)) for m in (machine, slow)]
        print(f"  circles r {radius:3.0f} mm F1500: {devs[0]:+6.1f} {devs[1]:+6.1f}")

    print("\n100 mm straight at F6000, to Idle ($1 = 25 ms) (GRBL 1.1h, issue 14: 0.1 mm "
          "1.989 s; one 100 mm line 1.101 s of motion)")  # fmt: skip
    from dataclasses import replace

    unlimited = replace(machine, planner_blocks=100_000)
    for seg in (1.0, 0.5, 0.2, 0.1, 0.05, 0.01):
        r = simulate(segments_job(seg), machine)
        u = simulate(segments_job(seg), unlimited)
        print(f"  {seg:5.2f} mm segments: {r.time_s:6.3f} s (unlimited look-ahead "
              f"{u.time_s:6.3f} s, serial {r.serial_s:5.2f} s)")  # fmt: skip

    print("\nspeed: 10,000-line jobs")
    big = squares_job(n=2000)
    t0 = time.perf_counter()
    r = simulate(big, machine)
    print(f"  squares   {r.lines} lines, {r.blocks} blocks: {time.perf_counter() - t0:.3f} s")
    big = circles_job(n=5000)
    t0 = time.perf_counter()
    r = simulate(big, machine)
    print(f"  circles   {r.lines} lines, {r.blocks} blocks: {time.perf_counter() - t0:.3f} s")


if __name__ == "__main__":
    main()
