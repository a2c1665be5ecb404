"""Streaming whole jobs through ``grblsim://``: counting, checks, every stop path, resume.

Every stop test proves: the machine got hold + reset (laser off), the reported last
acknowledged line is right, every line before the resume line ran, and no line ran twice.
A ``hardware`` test runs against the real controller in ``SPRINGCAM_PORT`` (check mode).
"""

from __future__ import annotations

import json
import os
import re

import pytest

from springcam.errors import GrblAlarm, GrblError, InputError, MachineError
from springcam.machine import stream
from springcam.machine.gcode import clean_line
from springcam.machine.port import open_port
from springcam.params import load_machine

MACHINE = load_machine("grbl")
FAST = "grblsim://?speed=2000"


def job_lines(n: int = 200, *, feed: int = 3000, s: int = 800) -> list[str]:
    """A zig-zag of 0.5 mm cuts inside the bed, no comments (file line = controller line)."""
    out = ["G21 G90", f"M4 S{s}"]
    for i in range(n):
        row, col = divmod(i, 40)
        x = 10 + (col if row % 2 == 0 else 39 - col) * 0.5
        out.append(f"G1 X{x:.3f} Y{10 + row * 0.5:.3f} F{feed}")
    return out + ["M5", "G0 X0 Y0"]


@pytest.fixture
def sim():
    ports = []

    def open_(query: str = ""):
        port = open_port(FAST + ("&" + query if query else ""))
        ports.append(port)
        return port

    yield open_
    for p in ports:
        p.close()


def run(port, lines, **kw):
    job = stream.prepare_job(lines, MACHINE, source="job.gcode")
    kw.setdefault("idle_grace_s", 0.5)
    return job, stream.stream_job(port, job, MACHINE, **kw)


def executed_numbers(port) -> list[int]:
    """File line numbers the simulated controller completed (jobs without blank lines)."""
    return [e.seq for e in port.sim.executed]


def assert_safe_stop(port, exc: stream.StreamStopped, lines: list[str], *, reset=True,
                     dropped=()):  # fmt: skip
    """Laser off, reset sent, no line twice, and resuming at ``exc.resume_line`` leaves no
    gap. ``dropped``: lines GRBL refused (error:N) — the lines after one still run until
    the reset arrives, as on a real board."""
    sim = port.sim
    assert sim.wait_idle(5)
    assert sim.laser_s == 0, "laser still on after the stop"
    if reset:
        assert sim.resets >= 1, "no soft reset sent"
    done = executed_numbers(port)
    assert len(done) == len(set(done)), "a line ran twice"
    assert done == sorted(done)
    assert set(done) == set(range(1, max(done) + 1)) - set(dropped), "a line was skipped"
    first_missing = min(set(range(1, len(lines) + 2)) - set(done))
    assert 1 <= exc.resume_line <= first_missing, "resuming there would leave a gap"
    assert exc.resume_line >= exc.last_acked_line - 15 - 2, "resume line far too early"
    if exc.reason != "disconnected":
        assert exc.last_acked_line == 0 or exc.last_acked_line in sim.ok_lines
        assert exc.last_acked_line <= max(sim.ok_lines, default=0)
    assert not sim.laser_outside_bed and sim.overflows == 0


# ---------------------------------------------------------------- preparing a job


def test_prepare_job_cleans_counts_and_scans():
    lines = ["; material: plywood (plywood-3mm)", "; sheet: plywood-3mm-1", "", "g21 g90 ; mm",
             "M4 S0", "(move) G0 X5 Y5", "G1 X20 Y5 F1500 S800", "G1 X20 Y30", "M5", "G0 X0 Y0"]  # fmt: skip
    job = stream.prepare_job(lines, MACHINE, source="a.gcode")
    assert [(j.number, j.text) for j in job.lines] == [
        (4, "G21G90"), (5, "M4S0"), (6, "G0X5Y5"), (7, "G1X20Y5F1500S800"), (8, "G1X20Y30"),
        (9, "M5"), (10, "G0X0Y0")]  # fmt: skip
    assert [j.motion for j in job.lines] == [False, False, True, True, True, False, True]
    assert (
        job.header["material"] == "plywood (plywood-3mm)" and job.header["sheet"] == "plywood-3mm-1"
    )
    assert job.bounds_mm == ((0, 0), (20, 30)) and job.burn_bounds_mm == ((5, 5), (20, 30))
    assert job.generated_s_max is None
    assert job.max_s == 800 and job.total_lines == 10


def test_line_too_long_is_refused_before_streaming():
    long = "G1 X1.000000000 Y1.000000000 F1000 " + "S1000 " * 0 + "X" + "0" * 60
    with pytest.raises(InputError, match=r"line 3: \d+ significant characters.*79"):
        stream.prepare_job(["G21", "G90", long], MACHINE)


def test_line_that_cannot_fit_the_rx_buffer_is_refused():
    small = MACHINE.__class__(**{**MACHINE.__dict__, "rx_buffer": 20})
    with pytest.raises(InputError, match=r"line 2: needs 22 bytes, the RX buffer allows 19"):
        stream.prepare_job(["G21", "G1 X10.123 Y20.456 F1000"], small)


def test_line_grbl_would_refuse_is_refused():
    with pytest.raises(InputError, match=r"line 2: GRBL would refuse it with error:20"):
        stream.prepare_job(["G21", "G5 X1"], MACHINE)


def test_resume_preamble_restores_modal_state():
    lines = ["G21 G90", "M4 S600", "G1 X10 Y10 F1200", "G91", "G1 X5 F900 S700", "G1 Y5", "M5"]
    pre = stream.resume_preamble(lines, 6, MACHINE)
    assert pre == ["M5", "G90 G21", "G0 X15.0000 Y10.0000", "G91", "F900", "M4 S700"]
    job = stream.prepare_job(lines, MACHINE, start_line=6)
    assert [j.number for j in job.lines] == [0] * 6 + [6, 7]
    with pytest.raises(InputError, match="outside"):
        stream.prepare_job(lines, MACHINE, start_line=99)


def test_frame_lines():
    job = stream.prepare_job(["G21 G90", "G0 X1 Y1", "M4 S800", "G1 X50 Y20 F1000", "G1 X30 Y60",
                              "M5", "G0 X0 Y0"], MACHINE)  # fmt: skip
    off = stream.frame_lines(job, MACHINE)
    assert not any(c in line for line in off for c in ("M3", "M4")) and "G0 X1.000 Y1.000" in off
    assert all("S0" in line for line in off if line.startswith("G1"))
    low = stream.frame_lines(job, MACHINE, power_pct=2)
    assert "M4 S20" in low and low[-1] == "M5"
    with pytest.raises(InputError, match="not a low power"):
        stream.frame_lines(job, MACHINE, power_pct=50)


def test_lost_connection_counts_arc_moves(sim):
    port = sim("disconnect_at=8")
    lines = ["G21 G90", "M4 S0", "G0 X50 Y50", "G1 X60 F3000 S500"]
    lines += ["G2 X60 Y70 I0 J10", "G3 X60 Y50 I0 J-10"] * 4
    with pytest.raises(stream.StreamStopped) as info:
        run(port, lines)
    msg = str(info.value)
    assert "arc line(s) among them" in msg and "could NOT send" in msg
    moves = int(re.search(r"up to (\d+) move", msg).group(1))
    assert moves > 100  # a 10 mm half circle alone is ≈ 78 planner blocks


# ---------------------------------------------------------------- clean runs


PAUSED_JOB = ["G21 G90", "M4 S0", "G1 X5 F3000 S500", "M0", "G1 X10", "M5", "G0 X0 Y0"]


def test_m0_pause_is_reported_live_and_resumable(sim):
    import threading
    import time

    port = sim("speed=50")
    holds, states = [], []

    def on_progress(p):
        if p.status is not None:
            states.append((p.status.label, p.status.mpos, p.line))

    def on_hold(event):
        holds.append(event)
        threading.Timer(0.4, port.sim.press, args=("start",)).start()  # the operator, later
        return False

    t0 = time.monotonic()
    job, res = run(port, PAUSED_JOB, on_progress=on_progress, on_hold=on_hold)
    assert time.monotonic() - t0 > 0.4  # it waited in the hold, then finished
    assert [h.kind for h in holds] == ["pause"] and holds[0].line == 4
    msg = holds[0].message
    assert "paused at line 4 (M0" in msg and "press Enter" in msg and "Ctrl-C" in msg
    assert "X5.0" in msg
    # the progress showed the machine's state, not the last ok's: Hold:0 at X5 while the
    # M0 line was still unanswered (GRBL answers it only at cycle start)
    held = [s for s in states if s[0] == "Hold:0" and s[2] == 3]
    assert len(held) >= 2 and all(m[0] == pytest.approx(5.0) for _, m, _ in held)
    assert res.last_line == len(PAUSED_JOB)
    assert [e.text for e in port.sim.executed] == [clean_line(x) for x in PAUSED_JOB]
    assert port.sim.laser_s == 0


def test_m0_resumed_at_once_when_on_hold_says_so(sim):
    port = sim()
    holds = []
    job, res = run(port, PAUSED_JOB, on_hold=lambda e: holds.append(e) or True)
    assert [h.kind for h in holds] == ["pause"] and res.last_line == len(PAUSED_JOB)


@pytest.mark.parametrize(("query", "kind", "state"), [("hold_at=30", "hold", "Hold"),
                                                      ("door_at=30", "door", "Door")])  # fmt: skip
def test_machine_button_hold_and_door_are_reported(sim, query, kind, state):
    import threading

    port = sim("speed=50&" + query)
    holds = []

    def on_hold(event):
        holds.append(event)
        threading.Timer(0.3, port.sim.press, args=("start",)).start()
        return False

    lines = job_lines(60)
    job, res = run(port, lines, on_hold=on_hold)
    assert [h.kind for h in holds] == [kind] and holds[0].status.state == state
    assert "laser off" in holds[0].message and "'~'" in holds[0].message
    if kind == "door":
        assert "close the door" in holds[0].message
    assert [e.text for e in port.sim.executed] == [clean_line(x) for x in lines]


def test_ctrl_c_in_a_pause_stops_safely(sim):
    port = sim("speed=50")

    def on_hold(event):
        raise KeyboardInterrupt

    with pytest.raises(stream.StreamStopped) as info:
        run(port, PAUSED_JOB, on_hold=on_hold)
    exc = info.value
    assert exc.reason == "interrupted" and exc.last_acked_line == 3
    assert_safe_stop(port, exc, PAUSED_JOB)


def test_whole_job_no_line_lost_or_duplicated(sim, tmp_path):
    port = sim("s10=3")
    lines = job_lines(300)
    resume = tmp_path / "job.resume.json"
    seen = []
    job, res = run(port, lines, resume_path=resume, on_progress=lambda p: seen.append(p.acked))
    sim_ = port.sim
    assert [e.text for e in sim_.executed] == [clean_line(x) for x in lines]
    # one call per ok, and more as status reports arrive (the live state)
    steps = [a for i, a in enumerate(seen) if a and (i == 0 or a != seen[i - 1])]
    assert steps == list(range(1, len(lines) + 1)) and seen == sorted(seen)
    assert res.last_line == len(lines) and res.status.state == "Idle"
    assert res.max_buffered <= MACHINE.rx_buffer - 1 and sim_.rx_high_water <= 127
    assert sim_.overflows == 0 and sim_.laser_s == 0 and not sim_.laser_outside_bed
    assert sim_.planner.idle  # finished = Idle after the last ok
    assert not resume.exists()  # removed after a clean end
    assert sim_.received[0] == "$$" and sim_.received[1:] == [clean_line(x) for x in lines]


def test_character_counting_keeps_the_buffer_full(sim):
    port = sim("speed=1&rx_buffer=128")  # real time: the planner fills, the RX buffer fills
    lines = ["G21 G90", "M4 S500"] + [f"G1 X{10 + i % 2 * 0.2:.1f} Y{10 + i * 0.2:.1f} F6000"
                                      for i in range(60)] + ["M5"]  # fmt: skip
    _, res = run(port, lines)
    assert res.max_buffered > 100  # several lines in flight, not send-response
    assert port.sim.rx_high_water <= 127 and port.sim.overflows == 0


def test_send_response_sends_one_line_at_a_time(sim):
    port = sim()
    lines = job_lines(40)
    job, res = run(port, lines, send_response=True)
    assert res.max_buffered == max(len(j.text) + 1 for j in job.lines)
    assert [e.text for e in port.sim.executed] == [clean_line(x) for x in lines]


def test_settings_writes_mid_job_wait_for_idle(sim):
    port = sim()
    lines = job_lines(30)[:-2] + ["$110=6000", "G10 L20 P1 X0 Y0"] + job_lines(10)[2:]
    _, res = run(port, lines)  # a $ write while moving would get error:8
    assert res.last_line == len(lines) and "$110=6000" in port.sim.received


def test_a_too_small_controller_buffer_overflows_without_the_right_machine(sim):
    port = sim("rx_buffer=48")
    with pytest.raises(stream.StreamStopped):
        run(port, job_lines(100), response_timeout=2)
    assert port.sim.overflows > 0  # visible to tests, silent on a real board
    small = MACHINE.__class__(**{**MACHINE.__dict__, "rx_buffer": 48})
    port2 = sim("rx_buffer=48")
    job = stream.prepare_job(job_lines(100), small)
    stream.stream_job(port2, job, small)
    assert port2.sim.overflows == 0 and port2.sim.rx_high_water <= 47


# ---------------------------------------------------------------- refusals


@pytest.mark.parametrize(
    "query, match",
    [("s32=0", r"laser mode is off.*\$32=0"), ("s30=255", r"S max \$30=255.*made for S max 1000")],
)
def test_settings_refusals_send_nothing(sim, query, match):
    port = sim(query)
    with pytest.raises(MachineError, match=match):
        run(port, job_lines(20))
    assert port.sim.received == ["$$"] and not port.sim.executed


def test_header_s_max_is_what_counts(sim):
    port = sim()  # controller $30=1000, machine 1000, but the file says it was made for 255
    lines = ["; machine: grbl-k40, $30=255 $31=0", *job_lines(10)]
    with pytest.raises(MachineError, match=r"made for S max 255 \(its '; machine:' header\)"):
        run(port, lines)


def test_motion_off_the_bed_is_refused(sim):
    port = sim()
    lines = job_lines(10)[:-1] + ["G1 X410 Y10 F1000", "G0 X0 Y0"]
    with pytest.raises(MachineError, match=r"line 14 moves to X410.000 Y10.000, outside the bed"):
        run(port, lines)
    port2 = sim("s130=300")  # the controller's own travel is smaller than the machine file
    with pytest.raises(MachineError, match=r"outside the bed 0..300"):
        run(port2, ["G21 G90", "G0 X350 Y10"])
    assert port.sim.received == ["$$"] and port2.sim.received == ["$$"]


def test_alarm_state_is_refused(sim):
    port = sim("s22=1")
    with pytest.raises(MachineError, match=r"Alarm.*\$H"):
        run(port, job_lines(5))


# ---------------------------------------------------------------- stop paths


def test_error_reply_stops_with_hold_reset(sim, tmp_path):
    port = sim("error_at=120&error_code=33")
    lines = job_lines(200)
    resume = tmp_path / "r.json"
    with pytest.raises(stream.StreamStopped) as info:
        run(port, lines, resume_path=resume)
    exc = info.value
    assert exc.reason == "error" and isinstance(exc.cause, GrblError) and exc.cause.code == 33
    assert exc.last_acked_line == 119 and "last acknowledged line 119" in str(exc)
    assert "feed hold and soft reset" in str(exc) and "--start-line" in str(exc)
    assert 120 not in executed_numbers(port)
    assert_safe_stop(port, exc, lines, dropped=(120,))
    data = json.loads(resume.read_text())
    assert data["last_acked_line"] == 119 and data["resume_line"] == exc.resume_line
    assert stream.read_resume(resume).resume_line == exc.resume_line


@pytest.mark.parametrize("code", [1, 2])
def test_alarm_stops_the_job(sim, code):
    port = sim(f"alarm_at=90&alarm_code={code}")
    lines = job_lines(200)
    with pytest.raises(stream.StreamStopped) as info:
        run(port, lines)
    exc = info.value
    assert exc.reason == "alarm" and isinstance(exc.cause, GrblAlarm) and exc.cause.code == code
    assert exc.last_acked_line <= 89 and exc.position_lost == (code == 1)
    assert port.sim.alarms == [code] and max(executed_numbers(port)) < 90
    assert_safe_stop(port, exc, lines)


def test_lost_connection(sim):
    port = sim("disconnect_at=100")
    lines = job_lines(200)
    with pytest.raises(stream.StreamStopped) as info:
        run(port, lines)
    exc = info.value
    assert exc.reason == "disconnected" and exc.position_lost
    assert "could NOT send feed hold" in str(exc) and exc.last_acked_line < 100
    # what may still run, from the streamer's own bookkeeping: not "≤ 15 moves"
    m = re.search(r"up to (\d+) move\(s\) of file lines (\d+)–(\d+): (\d+) line\(s\) sent "
                  r"without an ok \((\d+) bytes in its serial buffer\)", str(exc))  # fmt: skip
    assert m, str(exc)
    moves, first, last, unacked, nbytes = map(int, m.groups())
    assert first == exc.resume_line and last >= 99 and moves == last - first + 1
    assert unacked == last - exc.last_acked_line and 0 < nbytes <= 127
    assert "≤ 15" not in str(exc)
    assert max(executed_numbers(port)) == 99  # the board ran what it had
    assert_safe_stop(port, exc, lines, reset=False)


def test_lost_ok_times_out(sim):
    port = sim("lose_ok_at=50")
    lines = job_lines(120)
    with pytest.raises(stream.StreamStopped) as info:
        run(port, lines, idle_grace_s=0.3)
    exc = info.value
    assert exc.reason == "timeout" and "got no ok" in str(exc)
    # one ok missing: the streamer counts one line fewer than GRBL took (never more)
    assert exc.last_acked_line == len(lines) - 1
    assert_safe_stop(port, exc, lines)


def test_no_answer_at_all_times_out(sim):
    port = sim("lose_ok_at=1")
    with pytest.raises(stream.StreamStopped) as info:
        run(port, ["G21"], response_timeout=0.5, idle_grace_s=60)
    assert info.value.reason == "timeout" and "no reply" in str(info.value)
    assert info.value.last_acked_line == 0 and "no line acknowledged" in str(info.value)
    assert port.sim.resets == 1


@pytest.mark.parametrize("boom", [KeyboardInterrupt, RuntimeError])
def test_interrupt_and_our_own_exception(sim, boom):
    port = sim("speed=20")
    lines = job_lines(200)

    def progress(p):
        if p.line == 80:
            raise boom("injected")

    with pytest.raises(stream.StreamStopped) as info:
        run(port, lines, on_progress=progress)
    exc = info.value
    assert isinstance(exc.cause, boom) and exc.last_acked_line == 80
    if boom is KeyboardInterrupt:
        assert exc.reason == "interrupted" and exc.exit_code == 130
    else:
        assert exc.reason == "internal" and "RuntimeError: injected" in str(exc)
    assert 3 not in port.sim.alarms  # hold first: the reset came at rest, position kept
    assert_safe_stop(port, exc, lines)


def test_garbage_and_slow_replies_do_not_lose_lines(sim):
    port = sim("garbage=5,60,61&slow_ok=1")
    lines = job_lines(80)
    run(port, lines)
    assert [e.text for e in port.sim.executed] == [clean_line(x) for x in lines]


def test_unexpected_controller_reset_is_a_stop(sim):
    port = sim("speed=20")
    lines = job_lines(200)

    def progress(p):
        if p.line == 50:
            port.write(b"\x18")  # someone pressed reset on the board while it moved

    with pytest.raises(stream.StreamStopped) as info:
        run(port, lines, on_progress=progress)
    exc = info.value
    assert exc.reason == "alarm" and exc.cause.code == 3 and exc.position_lost
    assert "re-home" in str(exc)
    assert_safe_stop(port, exc, lines)


# ---------------------------------------------------------------- resume


def test_resume_from_the_reported_line_completes_the_job(sim):
    lines = job_lines(200)
    first = sim("error_at=130")
    with pytest.raises(stream.StreamStopped) as info:
        run(first, lines)
    exc = info.value
    done_first = executed_numbers(first)
    second = sim()
    job = stream.prepare_job(lines, MACHINE, start_line=exc.resume_line)
    stream.stream_job(second, job, MACHINE)
    pre = len(job.lines) - (len(lines) - exc.resume_line + 1)
    ex2 = second.sim.executed
    assert [e.text for e in ex2[pre:]] == [clean_line(x) for x in lines[exc.resume_line - 1 :]]
    assert ex2[0].text == "M5" and any(e.text.startswith("G0X") for e in ex2[:pre])
    assert ex2[pre - 1].text == "M4S800"  # laser mode and power restored before the first cut
    covered = set(done_first) | set(range(exc.resume_line, len(lines) + 1))
    assert covered == set(range(1, len(lines) + 1))  # nothing left uncut
    overlap = set(done_first) & set(range(exc.resume_line, len(lines) + 1))
    # ≤ 15 planner blocks re-cut, plus the lines GRBL ran after the refused one before the
    # reset arrived (what the RX buffer held: ≤ 127 bytes)
    assert len(overlap) <= 15 + 127 // 20


def test_soft_reset_waits_for_the_banner(sim):
    port = sim("boot_ms=150")
    conn = stream.start_session(port, MACHINE)
    try:
        assert conn.soft_reset(timeout=2.0)
        reply, _ = conn.command("G21")  # sent after the banner: not flushed
        assert reply.raw == "ok" and port.sim.flushed_bytes == 0
    finally:
        conn.close()


def test_status_polling_is_at_most_5_hz(sim):
    port = sim("speed=1")
    conn = stream.start_session(port, MACHINE)
    try:
        n0 = conn.polls_sent
        import time

        time.sleep(1.0)
        assert conn.polls_sent - n0 <= 6
    finally:
        conn.close()


def test_no_grbl_on_the_port():
    port = open_port("loop://")  # an echo, not GRBL
    try:
        with pytest.raises(MachineError, match="no GRBL answered"):
            stream.start_session(port, MACHINE, banner_timeout=0.3)
    finally:
        port.close()


def check_mode_job(port) -> None:
    """Read $$, run a job in check mode ($C: parsed, nothing moves), leave check mode."""
    conn = stream.start_session(port, MACHINE)
    try:
        settings = conn.settings()
        assert 30 in settings and 32 in settings and 130 in settings
        conn.command("$C")
        job = stream.prepare_job(job_lines(50), MACHINE)
        res = stream.Streamer(conn, job, MACHINE).run()
        assert res.last_line == len(job.lines) and res.status.state == "Check"
    finally:
        before = conn.banners
        conn.command("$C", check=False)  # leave check mode (GRBL resets)
        assert conn.wait_banner(before, 3.0)
        conn.close()


def test_check_mode_job_on_the_simulator(sim):
    port = sim()
    check_mode_job(port)
    assert not port.sim.executed and port.sim.position == (0, 0, 0)


@pytest.mark.hardware
@pytest.mark.skipif(not os.environ.get("SPRINGCAM_PORT"), reason="SPRINGCAM_PORT not set")
def test_real_controller_check_mode():
    """Against the controller on SPRINGCAM_PORT, in check mode only: nothing moves."""
    port = open_port(os.environ["SPRINGCAM_PORT"], baud=MACHINE.baud)
    try:
        check_mode_job(port)
    finally:
        port.close()
