"""GRBL 1.1 planner simulation against hand-computed profiles and firmware measurements."""

import math
from dataclasses import replace

import numpy as np
import pytest

from springcam.machine.gcode import Move, Stop, interpret
from springcam.machine.planner import (
    Planner,
    block_times,
    junction_speed_sq,
    plan_job,
    simulate,
    simulate_items,
    solo_segments,
)
from springcam.params import load_machine

A = 1000.0  # $120/$121, mm/s²
DELAY = 0.025  # $1


@pytest.fixture(scope="module")
def machine():
    return load_machine("grbl")


def plan_of(lines, machine):
    return plan_job(interpret(lines, machine).items, machine)


def trapezoid(v0, v1, vn, a, L):
    """Hand formula: accelerate v0 → vn, cruise, decelerate vn → v1 (vn reachable)."""
    d_acc, d_dec = (vn**2 - v0**2) / (2 * a), (vn**2 - v1**2) / (2 * a)
    return (vn - v0) / a + (L - d_acc - d_dec) / vn + (vn - v1) / a


def run_incremental(items, machine, dt=0.01, planner=None):
    p = planner or Planner(machine)
    pending = list(items)
    finished = []

    def refill():
        while pending and p.push(*pending[0]):
            pending.pop(0)

    refill()
    while pending or not p.idle:
        finished += p.advance(dt, refill=refill)
    return p, finished


# ----------------------------------------------------------------------------- profiles


def test_long_line_accelerates_cruises_decelerates(machine):
    r = simulate(["G1 X100 F6000"], machine)
    # 0.1 s and 5 mm each ramp at 1000 mm/s², 90 mm at 100 mm/s, then the $1 delay
    assert r.time_s == pytest.approx(0.1 + 0.9 + 0.1 + DELAY, rel=1e-9)
    assert r.naive_s == pytest.approx(1.0)
    r = simulate(["G1 X100 F3000"], machine)
    assert r.time_s == pytest.approx(trapezoid(0, 0, 50, A, 100) + DELAY, rel=1e-9)


def test_triangle_and_trapezoid_profiles():
    # 4 mm from rest to rest cannot reach 100 mm/s: v_peak = √(a·L)
    assert block_times(0, 0, 100, A, 4) == pytest.approx(2 * math.sqrt(4 * A) / A)
    # v_peak² = (2aL + v0² + v1²) / 2
    vp = math.sqrt((2 * A * 2 + 20**2 + 40**2) / 2)
    assert block_times(20, 40, 100, A, 2) == pytest.approx((vp - 20) / A + (vp - 40) / A)
    assert block_times(10, 20, 50, A, 10) == pytest.approx(trapezoid(10, 20, 50, A, 10))
    # decelerate-only and accelerate-only blocks
    assert block_times(50, 0, 100, A, 1.25) == pytest.approx(0.05)
    assert block_times(0, 50, 100, A, 1.25) == pytest.approx(0.05)
    # an entry above nominal (override cut) first slows to nominal
    expect = (100 - 50) / A + (10 - 3.75 - 1.25) / 50 + 50 / A
    assert block_times(100, 0, 50, A, 10) == pytest.approx(expect)


def test_square_corners_at_junction_speed(machine):
    vj = math.sqrt(junction_speed_sq([1, 0, 0], [0, 1, 0], [A, A, A], 0.010)[0])
    assert vj == pytest.approx(5.84, abs=0.005)  # GRBL.md: 90° at $11=0.010, 1000 mm/s²
    lines = ["G1 X25 F6000", "Y25", "X0", "Y0"]
    plan = plan_of(lines, machine)
    assert np.allclose(plan.v_entry, [0, vj, vj, vj])
    assert np.allclose(plan.v_exit, [vj, vj, vj, 0])
    expect = 2 * trapezoid(0, vj, 100, A, 25) + 2 * trapezoid(vj, vj, 100, A, 25) + DELAY
    assert simulate(lines, machine).time_s == pytest.approx(expect, rel=1e-9)
    # a reversal stops, a straight junction does not limit
    assert junction_speed_sq([1, 0, 0], [-1, 0, 0], [A, A, A], 0.01)[0] == 0
    assert junction_speed_sq([1, 0, 0], [1, 0, 0], [A, A, A], 0.01)[0] > 1e30


def test_polygon_circle_junctions(machine):
    n, r = 16, 5.0
    pts = [
        (r * math.cos(2 * math.pi * k / n), r * math.sin(2 * math.pi * k / n)) for k in range(n + 1)
    ]
    lines = [f"G0 X{pts[0][0]:.6f} Y{pts[0][1]:.6f}", "G1 F6000"]
    lines += [f"G1 X{x:.6f} Y{y:.6f}" for x, y in pts[1:]]
    fine = machine.with_settings({100: 1e6, 101: 1e6})  # no visible step rounding
    plan = plan_of(lines, fine)
    seg = plan.end - plan.start
    unit = seg / np.linalg.norm(seg, axis=1)[:, None]
    # by hand: s = cos(φ/2) for a turn φ = 22.5°, a_j along the direction difference
    phi = 2 * math.pi / n
    s = math.cos(phi / 2)
    diff = unit[2:] - unit[1:-1]
    diff /= np.linalg.norm(diff, axis=1)[:, None]
    a_j = A / np.abs(diff[:, :2]).max(axis=1)
    expect = np.sqrt(a_j * 0.010 * s / (1 - s))
    assert np.all(expect < 100)  # junction-limited, not feed-limited
    assert np.allclose(plan.v_entry[2:], expect, rtol=1e-4)  # block 1 starts after the G0


def fine_job(seg, total_mm=100.0):
    n = int(round(total_mm / seg))
    return ["G1 F6000"] + [f"G1 X{seg * i:.3f}" for i in range(1, n + 1)]


def test_fine_segments_limited_by_lookahead(machine):
    def planned(lines, m):  # every line there at once: the planner alone
        return simulate_items(interpret(lines, m).items, m).time_s

    unlimited = replace(machine, planner_blocks=100_000)
    t05 = planned(fine_job(0.5), machine)
    assert t05 == pytest.approx(1.125, rel=1e-9)  # not limited: one 100 mm trapezoid
    assert planned(fine_job(0.1), unlimited) == pytest.approx(t05, rel=1e-9)
    assert planned(fine_job(0.1), machine) > t05 + 0.7
    # steady speed: a stop must fit in the 14 blocks after the executing one
    plan = plan_of(fine_job(0.1), machine)
    assert np.median(plan.v_entry) == pytest.approx(math.sqrt(2 * A * 14 * 0.1), rel=1e-6)


# GRBL 1.1h compiled for a PC, streamed over a pseudo-terminal at 115200 baud (issue 14,
# GRBL.md 6): 100 mm of 0.1 mm segments at F6000 run 1.964 s (1000 mm/s²) and 4.352 s
# (200 mm/s²) of motion, Idle 25 ms ($1) later; one 100 mm line 1.101 s of motion.
FIRMWARE = [(1000.0, 1.964, 1.989), (200.0, 4.352, 4.377)]


@pytest.mark.parametrize(("accel", "motion_s", "idle_s"), FIRMWARE)
def test_dense_segments_match_the_firmware(machine, accel, motion_s, idle_s):
    m = machine.with_settings({120: accel, 121: accel})
    r = simulate(fine_job(0.1), m)
    assert r.time_s == pytest.approx(idle_s, rel=0.0025)  # the bound; it is ≈ 0.08 %
    assert r.time_s == pytest.approx(idle_s, rel=0.001)
    assert r.time_s - r.stop_s == pytest.approx(motion_s, rel=0.001)
    assert r.full_stops == 1  # the start-up stops below never let the stepper go idle


def test_one_line_matches_the_firmware(machine):
    r = simulate(["G1 X100 F6000"], machine)
    assert r.time_s - r.stop_s == pytest.approx(1.101, rel=0.001)


def test_start_up_runs_short_first_blocks_from_rest(machine):
    """Why the dense job was 1.9 % short: at its start GRBL plans each line as it arrives
    (0.78 ms apart at 115200 baud) and the stepper prepares a lone 0.1 mm block whole (two
    10 ms segments at 1000 mm/s²), so that block leaves the planner before the next line
    comes: the next is planned into an empty planner and starts from rest. At 200 mm/s² a
    block is four segments; the second block is still in the planner when the third comes."""
    for accel, rest in ((1000.0, [0, 1, 2]), (200.0, [0, 1])):
        m = machine.with_settings({120: accel, 121: accel})
        prog = interpret(fine_job(0.1), m)
        plan = plan_job(prog.items, m, sent_through=prog.sent_through)
        assert np.flatnonzero(plan.v_entry[:10] == 0).tolist() == rest
        lone = 2 * math.sqrt(0.1 / accel)  # rest to rest over 0.1 mm
        assert plan.time[: len(rest) - 1] == pytest.approx([lone] * (len(rest) - 1))
        # without the serial line (all lines there at once) only the first starts from rest
        assert np.flatnonzero(plan_of(fine_job(0.1), m).v_entry[:10] == 0).tolist() == [0]
    # a long first block has many segments: never prepared whole, no start-up stop
    prog = interpret(["G1 F6000", "G1 X10", "G1 X10.1", "G1 X10.2"], machine)
    plan = plan_job(prog.items, machine, sent_through=prog.sent_through)
    assert np.flatnonzero(plan.v_entry == 0).tolist() == [0]


def test_solo_segments_as_the_stepper_cuts_them():
    # 0.1 mm from rest to rest at 1000 mm/s²: a triangle peaking at 10 mm/s after 10 ms
    assert solo_segments(0.1, 100, 1000, 80) == pytest.approx([0.01, 0.01])
    # at 200 mm/s² the first 10 ms cover 0.01 mm = 0.8 steps < 1.25: stretched to 20 ms
    segs = solo_segments(0.1, 100, 200, 80)
    assert segs[:3] == pytest.approx([0.02, 0.01, 0.01])
    assert sum(segs) == pytest.approx(2 * math.sqrt(0.1 / 200))
    # a long line: 10 ms segments, the time is the trapezoid's
    long = solo_segments(100, 100, 1000, 80)
    assert sum(long) == pytest.approx(1.1) and max(long) == pytest.approx(0.01)


def test_diagonal_rapid(machine):
    r = simulate(["G0 X400 Y400"], machine)
    v, a = 100 * math.sqrt(2), A * math.sqrt(2)  # both axes at their limit
    L = 400 * math.sqrt(2)
    assert r.time_s == pytest.approx(L / v + v / a + DELAY, rel=1e-9)
    assert r.naive_s == pytest.approx(L / 100)  # the naive estimate uses $110
    plan = plan_of(["G1 X100 Y100 F12000", "G0 X100 Y0"], machine)
    assert np.allclose(plan.nominal, [100 * math.sqrt(2), 100])  # G1 capped at the rapid rate


def test_full_stops_cost_idle_delay(machine):
    lines = ["M4 S0", "G1 X10 S500 F3000", "S600", "G1 X20", "M5", "M3 S100", "G1 X30", "M5", "M2"]
    r = simulate(lines, machine)
    assert r.full_stops == 3  # S-only line, M5, M5; the first M4 and the M2 find it idle
    no_delay = simulate(lines, machine.with_settings({1: 0})).time_s
    assert r.time_s - no_delay == pytest.approx(3 * DELAY)
    assert simulate(lines, machine.with_settings({1: 255})).time_s == pytest.approx(no_delay)
    each = trapezoid(0, 0, 50, A, 10)
    assert no_delay == pytest.approx(3 * each)
    # S on the motion lines and G0 travel: one run, one stop
    smooth = ["M4 S0", "G1 X10 S500 F3000", "G1 X20 S600", "G0 X0", "G1 X30 S100"]
    assert simulate(smooth, machine).full_stops == 1


def test_dwell(machine):
    base = simulate(["G1 X10 F3000"], machine).time_s
    r = simulate(["G1 X10 F3000", "G4 P1.5", "G1 X0"], machine)
    assert r.dwell_s == 1.5 and r.full_stops == 2
    assert r.time_s == pytest.approx(2 * base + 1.5)


def test_steps_rounding(machine):
    assert plan_of(["G1 X0.0062 F100"], machine).blocks == 0  # 0.496 steps → 0
    plan = plan_of(["G1 X0.0063 F100"], machine)  # 0.504 → 1 step
    assert plan.length == pytest.approx([1 / 80])
    assert plan_of(["G1 X10.004 F100"], machine).length == pytest.approx([10.0])
    coarse = machine.with_settings({100: 10})
    assert plan_of(["G1 X10.04 F100"], coarse).length == pytest.approx([10.0])
    # the naive estimate keeps the programmed length
    assert simulate(["G1 X10.004 F600"], machine).naive_s == pytest.approx(1.0004)


def test_arc_blocks(machine):
    plan = plan_of(["G2 X0 Y0 I10 J0 F1000"], machine)
    assert plan.blocks == 157  # ⌊π·10 / √($12·(2r − $12))⌋ at $12 = 0.002
    coarse = plan_of(["G2 X0 Y0 I10 J0 F1000"], machine.with_settings({12: 0.02}))
    assert coarse.blocks == math.floor(math.pi * 10 / math.sqrt(0.02 * (20 - 0.02)))


def test_result_summary(machine):
    lines = ["M4 S0", "; operation: cut", "G0 X10 Y10", "G1 X50 S800 F1500", "G1 Y30",
             "; operation: engrave", "G0 X0 Y0", "G1 X5 S100 F3000", "M5"]  # fmt: skip
    r = simulate(lines, machine)
    assert r.bounds_mm == ((0, 0), (50, 30))
    assert r.cut_bounds_mm == ((0, 0), (50, 30))
    assert r.cut_length_mm == pytest.approx(40 + 20 + 5)
    assert r.travel_length_mm == pytest.approx(math.hypot(10, 10) + math.hypot(50, 30))
    assert set(r.operations) == {"cut", "engrave"}
    assert sum(r.operations.values()) == pytest.approx(r.time_s)
    assert r.cut_s + r.travel_s + r.stop_s == pytest.approx(r.time_s)
    plain = simulate([ln for ln in lines if "operation" not in ln], machine)
    assert set(plain.operations) == {"cut", "travel"}
    assert sum(plain.operations.values()) == pytest.approx(plain.time_s)
    js = r.to_json()
    assert js["bounds_mm"] == [[0, 0], [50, 30]] and js["time_s"] == r.time_s


def test_feed_override(machine):
    slow = simulate(["G1 X100 F3000"], machine).time_s
    fast = simulate(["G1 X100 F1500"], machine, overrides={"feed": 200}).time_s
    assert fast == pytest.approx(slow)
    rapid = simulate(["G0 X100"], machine, overrides={"rapid": 50}).time_s
    assert rapid == pytest.approx(trapezoid(0, 0, 50, A, 100) + DELAY)


def test_ten_thousand_lines_fast(machine):
    rng = np.random.default_rng(0)
    pts = rng.uniform(0, 300, (10_000, 2))
    lines = ["M4 S0"] + [
        (f"G0 X{x:.3f} Y{y:.3f}" if i % 20 == 0 else f"G1 X{x:.3f} Y{y:.3f} S700 F3000")
        for i, (x, y) in enumerate(pts)
    ]
    r = simulate(lines, machine)  # its speed: benchmarks/bench_planner.py
    assert r.blocks == 10_000


# ----------------------------------------------------------------------------- incremental


def mixed_job():
    return [
        "G21 G90", "M4 S0", "G0 X10 Y10", "G1 X40 S800 F1500", "G2 X60 Y10 I10 J0",
        "G1 Y30 S300", "G3 X40 Y30 R10", "S500", "G1 X10 Y30 F3000", "G0 X0 Y0",
        "G1 X0.0001", "G4 P0.25", "G1 X5 Y5 F6000", "M5", "G0 X100 Y100", "M2",
    ]  # fmt: skip


@pytest.mark.parametrize("dt", [0.003, 0.05, 1.0])
def test_incremental_matches_batch(machine, dt):
    prog = interpret(mixed_job(), machine)
    batch = simulate(mixed_job(), machine)
    p, finished = run_incremental(prog.items, machine, dt=dt)
    assert p.busy_s == pytest.approx(batch.time_s, rel=1e-7)
    assert p.full_stops == batch.full_stops
    assert p.position == pytest.approx((100, 100, 0))
    moving = sorted({ln for ln, _ in prog.items})
    assert finished == sorted(finished) and set(finished) == set(moving)


def test_incremental_matches_batch_on_fine_segments(machine):
    lines = ["G1 F6000"] + [
        f"G1 X{0.1 * i:.1f} Y{0.05 * math.sin(i / 5):.4f}" for i in range(1, 800)
    ]
    prog = interpret(lines, machine)
    p, _ = run_incremental(prog.items, machine, dt=0.02)
    batch = simulate_items(prog.items, machine)  # every line there at once, as pushed here
    assert p.busy_s == pytest.approx(batch.time_s, rel=1e-7)


def test_incremental_start_up_follows_the_serial_line(machine):
    """Lines pushed as they arrive at 115200 baud: the same start-up as the batch model."""
    prog = interpret(fine_job(0.1, 20.0), machine)
    arrival = np.asarray(prog.sent_through) * 10 / machine.baud
    p, pending, dt = Planner(machine), list(prog.items), 1e-4

    def refill():
        while pending and arrival[pending[0][0] - 1] <= p.clock_s and p.push(*pending[0]):
            pending.pop(0)

    speeds = []
    while pending or not p.idle:
        refill()
        p.advance(dt, refill=refill)
        speeds.append(p.speed)
    batch = simulate(fine_job(0.1, 20.0), machine)
    # the first blocks run rest to rest: the speed drops to 0 twice in the first 40 ms
    early = np.asarray(speeds[: int(0.045 / dt)])
    low = early < 0.05 * 600  # below 5 % of the 10 mm/s peak of a lone block
    assert early.max() == pytest.approx(600, rel=0.01) and np.sum(low[1:] & ~low[:-1]) >= 2
    assert p.busy_s == pytest.approx(batch.time_s, rel=2e-3)


def test_push_refuses_when_full(machine):
    p = Planner(machine)
    moves = [Move((i + 1.0, 0, 0), 3000.0) for i in range(20)]
    accepted = [p.push(i, mv) for i, mv in enumerate(moves)]
    assert accepted == [True] * 15 + [False] * 5
    assert p.blocks_queued == 15 and p.blocks_free == 0 and not p.idle
    done = []
    while not done:
        done = p.advance(0.01)
    assert done == [0] and p.blocks_queued == 14
    assert p.push(15, moves[15]) and not p.push(16, moves[16])


def test_stop_is_accepted_once_done(machine):
    p = Planner(machine)
    assert p.push(1, Move((10.0, 0, 0), 3000.0))
    dwell = Stop("dwell", dwell_s=0.5, spindle=0)
    assert not p.push(2, dwell)
    assert not p.push(3, Move((20.0, 0, 0), 3000.0))  # the parser waits behind the Stop
    expected = trapezoid(0, 0, 50, A, 10) + DELAY + 0.5
    finished, t = [], 0.0
    while 2 not in finished:
        finished += p.advance(0.001)
        t += 0.001
        assert not p.idle or 2 in finished
    assert t == pytest.approx(expected, abs=0.0015)
    assert finished == [1, 2] and p.idle
    assert p.push(2, dwell)  # now GRBL answers ok
    assert p.push(3, Move((20.0, 0, 0), 3000.0))
    assert Planner(machine).push(9, Stop("spindle", spindle=4))  # idle: at once


def test_status_while_running(machine):
    p = Planner(machine)
    p.push(1, Move((100.0, 0, 0), 3000.0, spindle=4, s=1000))
    p.advance(0.025)  # accelerating: v = 25 mm/s of 50
    assert p.speed == pytest.approx(1500)
    assert p.laser_s == pytest.approx(500)  # M4 scales the power with speed
    assert p.position[0] == pytest.approx(0.5 * A * 0.025**2)
    assert p.feed == 3000 and p.state == "Run" and p.blocks_queued == 1
    p.advance(1.0)
    assert p.laser_s == pytest.approx(1000)
    q = Planner(machine)
    q.push(1, Move((100.0, 0, 0), 0.0, rapid=True, spindle=4, s=0))
    q.advance(0.2)
    assert q.laser_s == 0 and q.speed == pytest.approx(6000)
    m3 = Planner(machine)
    m3.push(1, Move((100.0, 0, 0), 3000.0, spindle=3, s=700))
    m3.advance(0.01)
    assert m3.laser_s == 700


def test_hold_and_resume(machine):
    p = Planner(machine)
    p.push(1, Move((100.0, 0, 0), 6000.0, spindle=4, s=800))
    p.advance(0.5)  # cruising at 100 mm/s
    x_hold = p.position[0]
    p.hold()
    assert p.laser_s == 0
    p.advance(0.05)
    assert p.state == "Hold:1" and p.speed == pytest.approx(3000)
    p.advance(0.2)
    assert p.state == "Hold:0" and p.speed == 0
    assert p.position[0] == pytest.approx(x_hold + 100**2 / (2 * A))
    p.advance(1.0)  # nothing moves in hold
    assert p.position[0] == pytest.approx(x_hold + 5)
    p.resume()
    t = 0.0
    while not p.idle:
        p.advance(0.001)
        t += 0.001
    rest = 100 - x_hold - 5
    assert t == pytest.approx(trapezoid(0, 0, 100, A, rest) + DELAY, abs=0.002)
    assert p.position == (100.0, 0.0, 0.0)


def test_override_while_running(machine):
    p = Planner(machine)
    p.push(1, Move((100.0, 0, 0), 6000.0))
    p.advance(0.5)
    p.set_overrides(feed=50)
    p.advance(0.2)
    assert p.speed == pytest.approx(3000)
    assert p.overrides.feed == 50


def test_pause_and_reset(machine):
    p = Planner(machine)
    p.push(1, Move((10.0, 0, 0), 3000.0))
    assert not p.push(2, Stop("pause"))  # M0
    while not p.holding:
        p.advance(0.01)
    # GRBL answers the M0 line's ok only at cycle start (the parser waits in the hold)
    assert not p.push(2, Stop("pause")) and p.state == "Hold:0"
    p.advance(1.0)
    assert not p.push(2, Stop("pause")) and p.state == "Hold:0"
    p.resume()
    assert p.push(2, Stop("pause")) and p.state == "Idle"
    p.push(3, Move((50.0, 0, 0), 3000.0))
    p.advance(0.3)
    x = p.position[0]
    p.reset()
    assert p.idle and p.blocks_queued == 0 and p.position[0] == pytest.approx(x, abs=1 / 80)


def test_serial_floor_for_dense_jobs(machine):
    # GRBL.md 9: 0.01 mm segments at F1500 took 13.1 s per 100 mm, the time to send 151 kB
    lines = ["G1 F1500"] + [f"G1X{0.01 * i:07.3f}Y1.0" for i in range(1, 10_001)]
    r = simulate(lines, machine)
    sent = sum(len(line.replace(" ", "")) + 1 for line in lines)
    assert sent == pytest.approx(151_000, rel=0.01)
    assert r.serial_s == pytest.approx(sent * 10 / 115200)
    assert r.time_s < r.serial_s == r.expected_s == pytest.approx(13.1, rel=0.01)


def test_module_docstring_example_runs():
    import springcam.machine.planner as mod

    doc = mod.__doc__
    block = doc.split("::\n", 1)[1].split("\n\n``push", 1)[0]
    code = "\n".join(line[4:] for line in block.splitlines())
    scope: dict = {}
    exec(compile(code, "planner-docstring", "exec"), scope)  # noqa: S102
    planner = scope["planner"]
    assert planner.idle and planner.position[0] == pytest.approx(20, abs=1e-9)


def test_zero_length_move_in_m3_syncs(machine):
    lines = ["M3 S100", "G1 X10 F1000", "G1 X10", "G1 X20"]
    r = simulate(lines, machine)
    assert r.full_stops == 2  # GRBL syncs on the zero-length M3 move (mc_line)
    p, finished = run_incremental(interpret(lines, machine).items, machine)
    assert p.busy_s == pytest.approx(r.time_s, rel=1e-7) and p.full_stops == 2
    assert finished == [1, 2, 3, 4]
    m4 = simulate(["M4 S100", "G1 X10 F1000", "G1 X10", "G1 X20"], machine)
    assert m4.full_stops == 1
