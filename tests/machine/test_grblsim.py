"""The simulated GRBL behind ``grblsim://``: protocol, buffers, real-time commands, alarms."""

from __future__ import annotations

import subprocess
import sys
import time

import pytest

import springcam.machine  # noqa: F401  (registers grblsim:// with pyserial)
from springcam.machine import grbl
from springcam.machine.urlhandler import protocol_grblsim as gs

serial = pytest.importorskip("serial")


@pytest.fixture
def sim_port():
    opened = []

    def open_(query: str = "speed=1000", **kw):
        port = serial.serial_for_url(f"grblsim://?{query}", baudrate=115200, timeout=0.02, **kw)
        opened.append(port)
        read_until(port, "Grbl 1.1h")
        return port

    yield open_
    for port in opened:
        port.close()


_BUF: dict[int, bytes] = {}


def _next_line(port, deadline: float) -> str | None:
    buf = _BUF.get(id(port), b"")
    while b"\n" not in buf:
        if time.monotonic() > deadline:
            _BUF[id(port)] = buf
            return None
        buf += port.read(port.in_waiting or 1)
    line, rest = buf.split(b"\n", 1)
    _BUF[id(port)] = rest
    return line.decode("ascii", "replace").strip()


def read_until(port, needle: str, timeout: float = 3.0) -> list[str]:
    """Non-empty lines read until one contains ``needle`` (fails after ``timeout``)."""
    deadline, lines = time.monotonic() + timeout, []
    while (text := _next_line(port, deadline)) is not None:
        if text:
            lines.append(text)
            if needle in text:
                return lines
    raise AssertionError(f"{needle!r} not received; got {lines}")


def reply(port, line: str) -> list[str]:
    """Send one line, read until its ok/error (feedback lines included)."""
    port.write(line.encode() + b"\n")
    deadline, out = time.monotonic() + 3, []
    while (text := _next_line(port, deadline)) is not None:
        if text:
            out.append(text)
            if text == "ok" or text.startswith("error:"):
                return out
    raise AssertionError(out)


def status(port) -> grbl.StatusReport:
    port.write(b"?")
    while True:
        for line in read_until(port, "<"):
            r = grbl.parse_line(line)
            if isinstance(r, grbl.StatusReport):
                return r


# ---------------------------------------------------------------- URL handling


def test_url_works_after_importing_springcam_machine_and_stays_light():
    code = (
        "import sys, springcam, springcam.machine\n"
        "assert 'serial' not in sys.modules, 'springcam.machine imported pyserial'\n"
        "import serial\n"
        "p = serial.serial_for_url('grblsim://?speed=100')\n"
        "print(type(p).__module__); p.close()\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "springcam.machine.urlhandler.protocol_grblsim"


def test_unknown_option_lists_the_valid_ones():
    with pytest.raises(ValueError, match="valid options: .*speed.*error_at.*disconnect_at"):
        serial.serial_for_url("grblsim://?sped=100")
    with pytest.raises(ValueError, match="not a number"):
        gs.parse_url("grblsim://?speed=fast")
    with pytest.raises(ValueError, match="> 0"):
        gs.parse_url("grblsim://?speed=0")
    o = gs.parse_url(
        "grblsim://?speed=5&s32=0&s30=255&garbage=3,7&garbage=9&error_at=4&error_code=33"
    )
    assert o.speed == 5 and dict(o.settings) == {32: 0.0, 30: 255.0}
    assert o.garbage == {3, 7, 9} and (o.error_at, o.error_code) == (4, 33)


# ---------------------------------------------------------------- protocol


def test_banner_ok_and_grbl_error_codes(sim_port):
    p = sim_port()
    assert reply(p, "") == ["ok"]  # empty line: ok (a sync point)
    assert reply(p, "(only a comment)") == ["ok"]
    assert reply(p, "G1 X1") == ["error:22"]  # feed undefined
    assert reply(p, "G5 X1") == ["error:20"]
    assert reply(p, "G90 G91") == ["error:21"]  # one modal group twice
    assert reply(p, "G0 G1 X1") == ["error:24"]  # two motion commands
    assert reply(p, "G1 X1 X2 F100") == ["error:25"]
    assert reply(p, "G1 X" + "1" * 80) == ["error:11"]  # > 79 significant characters
    assert reply(p, "g21 g90 (mm) ; absolute") == ["ok"]
    assert reply(p, "$Q") == ["error:3"]
    assert reply(p, "$130=-1") == ["error:4"]
    p.write(b"\x18")
    lines = read_until(p, "Grbl 1.1h")
    assert "ALARM:3" not in lines  # not moving: no alarm


def test_settings_listing_and_writes(sim_port):
    p = sim_port("speed=1000&s30=255")
    got = grbl.parse_settings(reply(p, "$$"))
    assert got[30] == 255 and got[32] == 1 and got[130] == 400 and got[11] == 0.01
    assert reply(p, "$30=1000") == ["ok"]
    assert grbl.parse_settings(reply(p, "$$"))[30] == 1000
    info = reply(p, "$I")
    assert "[VER:1.1h.20190830:]" in info and "[OPT:V,15,128]" in info
    assert reply(p, "$G")[0].startswith("[GC:G0 G54 G17 G21 G90 G94 M5")
    assert any(x.startswith("[HLP:") for x in reply(p, "$"))
    assert "[TLO:0.000]" in reply(p, "$#")


def test_status_fields_follow_dollar_10(sim_port):
    p = sim_port("speed=1000")
    r = status(p)
    assert r.state == "Idle" and r.mpos == (0, 0, 0) and r.planner_free is None
    assert r.feed == 0 and r.spindle == 0 and r.overrides == (100, 100, 100)
    p2 = sim_port("speed=1000&s10=2")
    r2 = status(p2)
    assert r2.mpos is None and r2.wpos == (0, 0, 0) and (r2.planner_free, r2.rx_free) == (15, 128)


def test_rx_overflow_is_recorded(sim_port):
    p = sim_port("speed=1")  # real time: a 40 mm move keeps the planner busy
    assert reply(p, "G1 X40 F600") == ["ok"]
    burst = b"".join(f"G1 X{i % 2 * 10 + 1} Y{i} F600\n".encode() for i in range(40))
    p.write(burst)  # ≈ 640 bytes at once, no counting
    time.sleep(0.3)
    sim = p.sim
    assert sim.overflows > 0 and len(sim.lost_bytes) == sim.overflows
    assert sim.rx_high_water <= sim.rx_capacity == 128


def test_planner_holds_the_ok_back_when_full(sim_port):
    p = sim_port("speed=1")
    for i in range(15):
        assert reply(p, f"G1 X{(i + 1) * 2} F300") == ["ok"]  # 2 mm at 5 mm/s each
    p.write(b"G1 X40 F300\n")
    time.sleep(0.2)
    assert p.read(p.in_waiting) == b""  # 16th block: no ok while the planner is full
    p.write(b"\x18")
    lines = read_until(p, "unlock")
    assert "ALARM:3" in lines  # reset while moving


def test_feed_hold_and_resume(sim_port):
    p = sim_port("speed=20")
    reply(p, "M4 S500")
    reply(p, "G1 X50 F3000")
    time.sleep(0.05)
    assert p.sim.laser_s > 0
    p.write(b"!")
    time.sleep(0.02)
    deadline = time.monotonic() + 2
    while (r := status(p)).label != "Hold:0" and time.monotonic() < deadline:
        assert r.label in ("Run", "Hold:1", "Hold:0")
    assert r.label == "Hold:0" and p.sim.laser_s == 0  # laser off in hold
    x = r.mpos[0]
    time.sleep(0.05)
    assert status(p).mpos[0] == x
    p.write(b"~")
    lines = read_until(p, "Restoring spindle")
    assert any("Restoring spindle" in x for x in lines)
    assert p.sim.wait_idle(5)
    assert status(p).mpos[0] == 50


def test_reset_while_moving_alarm3_locks_gcode_until_unlock(sim_port):
    p = sim_port("speed=1")
    reply(p, "G1 X100 F600")
    time.sleep(0.05)
    p.write(b"\x18")
    lines = read_until(p, "'$H'|'$X' to unlock")
    assert lines.index("ALARM:3") < lines.index("Grbl 1.1h ['$' for help]")
    assert status(p).state == "Alarm"
    assert reply(p, "G1 X1 F100") == ["error:9"]
    assert reply(p, "$X") == ["[MSG:Caution: Unlocked]", "ok"]
    assert status(p).state == "Idle" and reply(p, "G1 X1 F100") == ["ok"]
    assert p.sim.laser_s == 0 and p.sim.alarms == [3]


def test_bytes_before_the_banner_are_flushed(sim_port):
    p = sim_port("speed=1000&boot_ms=200")
    p.write(b"\x18")
    time.sleep(0.02)
    p.write(b"G1 X5 F100\n")  # sent while booting: lost, as on a real board
    read_until(p, "Grbl 1.1h")
    assert p.sim.flushed_bytes == len(b"G1 X5 F100\n")
    assert reply(p, "G1 X5 F100") == ["ok"]


def test_check_mode_parses_without_moving(sim_port):
    p = sim_port()
    assert reply(p, "$C") == ["[MSG:Enabled]", "ok"]
    assert status(p).state == "Check"
    assert reply(p, "G1 X10 F100") == ["ok"] and reply(p, "G5") == ["error:20"]
    assert p.sim.position == (0, 0, 0) and not p.sim.executed
    lines = reply(p, "$C")
    assert lines[:2] == ["[MSG:Disabled]", "ok"]
    read_until(p, "Grbl 1.1h")  # leaving check mode resets
    assert status(p).state == "Idle"


def test_homing(sim_port):
    p = sim_port()
    assert reply(p, "$H") == ["error:5"]  # homing disabled ($22=0)
    p2 = sim_port("speed=1000&s22=1")
    assert status(p2).state == "Alarm"  # homing enabled: powers up locked
    assert reply(p2, "G0 X1") == ["error:9"]
    assert reply(p2, "$H") == ["ok"]
    assert status(p2).state == "Idle"


def test_overrides_reach_the_report_and_the_planner(sim_port):
    p = sim_port()
    status(p)
    p.write(grbl.override_bytes("feed", 150) + grbl.override_bytes("spindle", 50) + b"\x96")
    time.sleep(0.02)
    r = status(p)
    assert r.overrides == (150, 50, 50)
    assert p.sim.planner.overrides.feed == 150 and p.sim.planner.overrides.spindle == 50
    p.write(b"\x90" + bytes([0x91] * 20))  # clamps at 200 %
    time.sleep(0.02)
    assert status(p).overrides[0] == 200


def test_executed_log_and_laser(sim_port):
    p = sim_port()
    job = ["G21 G90", "M4 S800", "G1 X10 Y10 F3000", "G2 X20 Y10 I5 J0", "G0 X0 Y0", "M5"]
    for line in job:
        assert reply(p, line) == ["ok"]
    assert p.sim.wait_idle(5)
    ex = p.sim.executed
    assert [e.text for e in ex] == [grbl_clean(x) for x in job]
    assert [e.laser for e in ex] == [False, False, True, True, False, False]
    assert ex[3].s == 800 and ex[3].position == (20, 10, 0)
    assert p.sim.laser_s == 0 and not p.sim.laser_outside_bed


def test_speed_factor_runs_simulated_time_faster(sim_port):
    p = sim_port("speed=50")
    reply(p, "G1 X100 F6000")  # ≈ 1.1 s of motion
    t = time.monotonic()
    assert p.sim.wait_idle(5)
    real = time.monotonic() - t
    assert 0.005 < real < 0.5
    assert p.sim.clock_s > 1.0


def test_fault_injection_lines(sim_port):
    p = sim_port("speed=1000&error_at=2&error_code=33&lose_ok_at=3&garbage=4")
    assert reply(p, "G0 X1") == ["ok"]
    assert reply(p, "G0 X2") == ["error:33"]
    p.write(b"G0 X3\nG0 X4\n")
    lines = read_until(p, "ok")
    assert lines[0].startswith("\ufffd") or "n0ise" in lines[0]
    assert lines[-1] == "ok" and len([x for x in lines if x == "ok"]) == 1  # line 3 lost its ok
    q = sim_port("speed=1000&disconnect_at=2")
    reply(q, "G0 X1")
    q.write(b"G0 X2\n")
    time.sleep(0.05)
    with pytest.raises(serial.SerialException):
        q.read(1)
    with pytest.raises(serial.SerialException):
        q.write(b"?")


def grbl_clean(line: str) -> str:
    from springcam.machine.gcode import clean_line

    return clean_line(line)


@pytest.mark.parametrize(
    ("accel", "idle_s"),
    [(1000.0, 1.989), pytest.param(200.0, 4.377, marks=pytest.mark.slow)],
)
def test_dense_segments_run_as_long_as_on_the_firmware(accel, idle_s):
    """Issue 14: 100 mm of 0.1 mm segments at F6000, streamed at 115200 baud; GRBL 1.1h
    took 1.989 s (200 mm/s²: 4.377 s) from the first motion to Idle. The simulated
    controller plans each line as it arrives, so its start-up is the firmware's."""
    from springcam.machine import stream
    from springcam.machine.port import open_port
    from springcam.params import load_machine

    machine = load_machine("grbl").with_settings({120: accel, 121: accel})
    lines = ["G1 F6000"] + [f"G1 X{0.1 * i:.3f}" for i in range(1, 1001)]
    port = open_port(f"grblsim://?speed=3&s120={accel:g}&s121={accel:g}")
    try:
        job = stream.prepare_job(lines, machine, source="dense.gcode")
        stream.stream_job(port, job, machine, idle_grace_s=0.5)
        sim = port.sim
        assert sim.planner.full_stops == 1  # never starved by the serial line
        assert sim.planner.busy_s == pytest.approx(idle_s, rel=0.0025)
    finally:
        port.close()
