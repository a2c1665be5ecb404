"""Stream a 10,000-line job of 0.5 mm segments through ``grblsim://`` and report throughput.

    .venv/bin/python benchmarks/bench_stream.py [--lines 10000] [--speed 100] [--feed 1500]

Reports lines/s streamed, the job's wall time against the planner's simulated time divided
by ``speed`` (the floor a perfect host reaches), the simulated time the controller spent
against the planner's estimate, how often the simulated planner ran empty while lines were
still to come (starvation: the host could not keep up), RX overflows, and the largest
number of unacknowledged bytes (character counting keeps it ≤ 127).
"""

from __future__ import annotations

import argparse
import json
import time

import springcam.machine  # noqa: F401  (grblsim://)
from springcam.machine import stream
from springcam.machine.planner import simulate
from springcam.machine.port import open_port
from springcam.params import load_machine


def job(n: int, feed: float, seg: float = 0.5) -> list[str]:
    """A serpentine of ``n`` cuts of ``seg`` mm: rows of 100 segments, 0.5 mm apart."""
    out = ["G21 G90", "G0 X10 Y10", "M4 S600"]
    per_row = 100
    for i in range(n):
        row, col = divmod(i, per_row)
        if col == per_row - 1:  # step to the next row
            x = 10 + (per_row - 1 if row % 2 == 0 else 0) * seg
            out.append(f"G1 X{x:.3f} Y{10 + (row + 1) * seg:.3f} F{feed:g}")
            continue
        c = col + 1 if row % 2 == 0 else per_row - 2 - col
        out.append(f"G1 X{10 + c * seg:.3f} Y{10 + row * seg:.3f} F{feed:g}")
    return out + ["M5", "G0 X0 Y0"]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--lines", type=int, default=10_000)
    ap.add_argument("--speed", type=float, default=100.0)
    ap.add_argument("--feed", type=float, default=1500.0)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()

    machine = load_machine("grbl")
    lines = job(args.lines, args.feed)
    t = time.perf_counter()
    prepared = stream.prepare_job(lines, machine, source="bench")
    prep_s = time.perf_counter() - t
    planned = simulate(lines, machine)
    port = open_port(f"grblsim://?speed={args.speed:g}")
    sim = port.sim
    t0 = {}

    def progress(p):
        if "t" not in t0 and p.acked:  # the first ok (status reports call it too)
            t0["t"], t0["sim"] = time.perf_counter(), sim.clock_s

    try:
        t = time.perf_counter()
        result = stream.stream_job(port, prepared, machine, on_progress=progress)
        wall = time.perf_counter() - t
        stream_s = time.perf_counter() - t0["t"]
        total = len(prepared.lines)
        sim_job_s = sim.clock_s - t0["sim"]
        # the planner empties by design at the M4 (line 3) and the M5 (line total − 1) syncs;
        # any other empty planner means the host did not keep up
        starved = [(ts, n) for ts, n in sim.empty_events if 3 < n < total - 1]
        report = {
            "lines": total,
            "bytes": result.bytes_sent,
            "prepare_s": round(prep_s, 3),
            "wall_s": round(wall, 3),
            "streaming_s": round(stream_s, 3),
            "lines_per_s": round(total / stream_s),
            "simulated_job_s": round(planned.time_s, 2),
            "ideal_wall_s": round(planned.time_s / args.speed, 3),
            "sim_time_while_streaming_s": round(sim_job_s, 2),
            "planner_ran_empty_mid_job": bool(starved),
            "planner_empty_events_mid_job": len(starved),
            "rx_overflows": sim.overflows,
            "max_unacked_bytes": result.max_buffered,
            "rx_high_water": sim.rx_high_water,
            "lines_executed": len(sim.executed),
            "laser_off_at_end": sim.laser_s == 0,
        }
    finally:
        port.close()
    if args.json:
        print(json.dumps(report, indent=2))
        return
    print(f"bench_stream: {args.lines} segments of 0.5 mm at F{args.feed:g}, speed={args.speed:g}")
    for k, v in report.items():
        print(f"  {k:30s} {v}")


if __name__ == "__main__":
    main()
