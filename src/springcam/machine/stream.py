"""Stream a G-code job to GRBL 1.1 with character counting, safely.

Transport-free: everything here talks to a ``Port`` (``read``, ``write``, ``in_waiting``),
so a pyserial port, ``grblsim://`` or a test double all work. Layers:

* ``GrblConnection``: a background reader thread that parses every line GRBL sends
  (``grbl.parse_line``) and a poller sending ``?`` at ≤ 5 Hz; responses (``ok``/``error``)
  are queued in order, status, alarms and banners are kept.
* ``Job`` / ``prepare_job``: the file's lines cleaned (``gcode.clean_line``), checked against
  the 79-character limit and the RX buffer *before* anything is sent, scanned for modal
  state, motion and bounds.
* ``check_machine``: ``$$`` against the machine the G-code was generated for ($32 laser
  mode, $30 S max, $130/$131 bed).
* ``Streamer``: character counting (Σ(len+1) of unacknowledged lines ≤ rx_buffer − 1),
  send-response for settings writes; every way out of a job that is not a clean finish
  (``error:``, ``ALARM``, lost connection, lost ``ok``, Ctrl-C, an exception in our code)
  sends feed hold ``!`` then soft reset 0x18 (laser off) and raises ``StreamStopped``
  naming the last acknowledged line; a resume file is kept up to date while streaming.
  Every status report reaches ``on_progress`` (the live state); a hold (M0 — GRBL answers
  its line only at cycle start —, the safety door, the machine's feed-hold button) is
  reported once through ``on_hold`` with what to do, and the job waits in it.
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
import re
import threading
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol, runtime_checkable

import numpy as np

from springcam.errors import GrblAlarm, GrblError, InputError, MachineError
from springcam.machine import grbl
from springcam.machine.grbl import (
    Alarm,
    Banner,
    Realtime,
    Reply,
    StatusReport,
    Unknown,
)
from springcam.options import RANGES
from springcam.params import Machine
from springcam.typed import BoolArray, FloatArray, IntArray, frozen

log = logging.getLogger(__name__)

#: status poll rate limit (GRBL.md: poll ≤ 5 Hz)
MAX_POLL_HZ = 5.0
#: slack when comparing job bounds with the bed, mm
BED_TOL_MM = 1e-3


@runtime_checkable
class Port(Protocol):
    """What the streamer needs from a serial port (pyserial's ``Serial`` has all three).

    ``read(size)`` returns up to ``size`` bytes and should return (possibly empty) within a
    short timeout so the reader thread can stop; it raises on a lost connection.
    """

    def read(self, size: int = 1) -> bytes: ...

    def write(self, data: bytes) -> int | None: ...

    @property
    def in_waiting(self) -> int: ...


# ============================================================================ connection


class GrblConnection:
    """A running conversation with one GRBL controller over ``port``.

    Parameters
    ----------
    port : Port
    poll_hz : status poll rate, clamped to ≤ 5 Hz; 0 disables polling
    clock : monotonic clock (seconds), replaceable in tests
    """

    def __init__(self, port: Port, *, poll_hz: float = MAX_POLL_HZ, clock=time.monotonic):
        self.port = port
        self.poll_interval = 1.0 / min(MAX_POLL_HZ, poll_hz) if poll_hz > 0 else 0.0
        self.clock = clock
        self._wlock = threading.Lock()
        self._cv = threading.Condition()
        self._responses: deque[tuple[Reply, float]] = deque()
        self._info: list[Reply] = []
        self.alarms: list[Alarm] = []
        self.banners = 0
        self.banner: Banner | None = None
        self.status: StatusReport | None = None
        self.status_time = -math.inf
        self.status_count = 0
        self.wco: tuple[float, ...] | None = None
        self.lost: BaseException | None = None
        self.last_poll_time = -math.inf
        self.polls_sent = 0
        self.bytes_written = 0
        self.unknown_lines = 0
        self.connected = False
        self.listeners: list[Callable[[Reply], None]] = []
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []

    # ------------------------------------------------------------------ lifecycle

    def start(self) -> GrblConnection:
        if self._threads:
            return self
        reader = threading.Thread(target=self._read_loop, name="grbl-reader", daemon=True)
        self._threads.append(reader)
        if self.poll_interval:
            poller = threading.Thread(target=self._poll_loop, name="grbl-poller", daemon=True)
            self._threads.append(poller)
        for t in self._threads:
            t.start()
        return self

    def close(self) -> None:
        """Stop the threads (the port itself stays open: its owner closes it)."""
        self._stop.set()
        for t in self._threads:
            t.join(timeout=1.0)
        self._threads.clear()

    def __enter__(self) -> GrblConnection:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.close()

    # ------------------------------------------------------------------ threads

    def _read_loop(self) -> None:
        buf = bytearray()
        while not self._stop.is_set():
            try:
                waiting = self.port.in_waiting
                chunk = self.port.read(waiting if waiting > 0 else 1)
            except Exception as exc:  # pyserial raises SerialException/OSError/TypeError
                if not self._stop.is_set():
                    self._set_lost(exc)
                return
            if not chunk:
                continue
            buf += chunk
            while True:
                i = buf.find(b"\n")
                if i < 0:
                    break
                line = bytes(buf[:i]).strip(b"\r")
                del buf[: i + 1]
                if line.strip():
                    self._dispatch(grbl.parse_line(line))
            if len(buf) > 4096:  # noise without newlines: drop it rather than grow forever
                log.warning("dropped %d bytes of noise without a newline", len(buf))
                buf.clear()

    def _poll_loop(self) -> None:
        while not self._stop.wait(self.poll_interval):
            if self.lost is not None:
                return
            try:
                self.realtime(Realtime.STATUS)
            except MachineError:
                return

    def _set_lost(self, exc: BaseException) -> None:
        with self._cv:
            if self.lost is None:
                self.lost = exc
                log.info("connection lost: %s", exc)
            self._cv.notify_all()

    def _dispatch(self, reply: Reply) -> None:
        now = self.clock()
        with self._cv:
            if isinstance(reply, StatusReport):
                self.status, self.status_time = reply, now
                self.status_count += 1
                if reply.wco is not None:
                    self.wco = reply.wco
            elif reply.is_response:
                self._responses.append((reply, now))
            elif isinstance(reply, Alarm):
                self.alarms.append(reply)
                log.info("GRBL %s: %s", reply.raw, reply.message)
            elif isinstance(reply, Banner):
                self.banners += 1
                self.banner = reply
                log.info("GRBL banner: %s", reply.raw)
            else:
                self._info.append(reply)
                if isinstance(reply, Unknown):
                    self.unknown_lines += 1
                    log.warning("ignored a line GRBL should not send: %r", reply.raw)
                else:
                    log.debug("GRBL: %s", reply.raw)
            self._cv.notify_all()
        for listener in list(self.listeners):
            listener(reply)

    # ------------------------------------------------------------------ writing

    def _write(self, data: bytes) -> None:
        if self.lost is not None:
            raise MachineError(f"connection to the controller lost ({self.lost}); nothing sent")
        try:
            with self._wlock:
                self.port.write(data)
        except Exception as exc:
            self._set_lost(exc)
            raise MachineError(f"connection to the controller lost while writing ({exc})") from exc
        self.bytes_written += len(data)

    def write_line(self, clean: str) -> None:
        """Send one cleaned line followed by a newline."""
        self._write(clean.encode("ascii") + b"\n")

    def realtime(self, command: Realtime | int | bytes) -> None:
        """Send real-time byte(s) (``?``, ``!``, ``~``, 0x18, overrides): never counted."""
        data = command if isinstance(command, bytes) else bytes([int(command)])
        self._write(data)
        if data == b"?":
            self.last_poll_time = self.clock()
            self.polls_sent += 1

    # ------------------------------------------------------------------ waiting

    def wait(self, predicate: Callable[[], bool], timeout: float) -> bool:
        """Wait until ``predicate()`` (evaluated under the lock) is true; False on timeout."""
        deadline = self.clock() + timeout
        with self._cv:
            while not predicate():
                remaining = deadline - self.clock()
                if remaining <= 0:
                    return False
                self._cv.wait(min(remaining, 0.05))
        return True

    def pop_response(self, timeout: float) -> tuple[Reply, float] | None:
        """The oldest unread ``ok``/``error`` and when it arrived, or None after ``timeout``."""
        with self._cv:
            if not self._responses:
                deadline = self.clock() + timeout
                while not self._responses:
                    remaining = deadline - self.clock()
                    if remaining <= 0 or self.lost is not None or self.alarms:
                        return None
                    self._cv.wait(min(remaining, 0.05))
            return self._responses.popleft()

    def clear(self) -> None:
        """Forget queued responses, alarms and feedback (after a reset, before a command)."""
        with self._cv:
            self._responses.clear()
            self._info.clear()
            self.alarms.clear()

    def wait_banner(self, after: int, timeout: float) -> bool:
        """Wait until more than ``after`` banners have been seen."""
        return self.wait(lambda: self.banners > after or self.lost is not None, timeout) and (
            self.banners > after
        )

    def wait_status(self, after: float, timeout: float) -> StatusReport | None:
        """The first status report received after time ``after``, or None."""
        ok = self.wait(lambda: self.status_time > after or self.lost is not None, timeout)
        return self.status if ok and self.status_time > after else None

    def request_status(self, timeout: float = 1.0) -> StatusReport | None:
        """Send ``?`` now (when the poll rate allows it) and return the report it brings."""
        now = self.clock()
        since = now - self.last_poll_time
        if since < 1.0 / MAX_POLL_HZ:
            time.sleep(1.0 / MAX_POLL_HZ - since)
        t = self.clock()
        self.realtime(Realtime.STATUS)
        return self.wait_status(t, timeout)

    # ------------------------------------------------------------------ commands

    def connect(self, *, banner_timeout: float = 2.5, status_timeout: float = 1.5) -> None:
        """Make sure a GRBL answers: a banner (boards reset when the port opens) or a status.

        Raises ``MachineError`` when nothing GRBL-like answers.
        """
        self.start()
        if self.connected:
            return
        if self.wait_banner(0, banner_timeout):
            # GRBL may still print [MSG:…] after the banner; it is ready to read now
            self.connected = True
            return
        self._raise_if_lost()
        if self.request_status(status_timeout) is None:
            self._raise_if_lost()
            raise MachineError(
                "no GRBL answered on the port (no banner, no status report); check the port "
                "name, the baud rate (115200) and that the controller is powered"
            )
        self.connected = True

    def _raise_if_lost(self) -> None:
        if self.lost is not None:
            raise MachineError(f"connection to the controller lost ({self.lost})")

    def command(
        self, line: str, *, timeout: float = 10.0, check: bool = True
    ) -> tuple[Reply, list[Reply]]:
        """Send one line and wait for its answer (send-response); return it and the feedback
        lines (``$N=V``, ``[GC:…]``, ``[MSG:…]``…) GRBL printed before it.

        Raises ``GrblError`` on ``error:N`` when ``check``, ``GrblAlarm`` on an alarm,
        ``MachineError`` on a timeout or lost connection.
        """
        from springcam.machine import gcode

        clean = gcode.clean_line(line)
        with self._cv:
            self._info.clear()
        self.write_line(clean)
        got = self.pop_response(timeout)
        if got is None:
            self._raise_if_lost()
            if self.alarms:
                a = self.alarms[-1]
                raise GrblAlarm(a.code, f"GRBL {a.raw} ({a.message}) after {clean!r}")
            raise MachineError(f"no answer to {clean!r} within {timeout:g} s")
        reply = got[0]
        with self._cv:
            info = list(self._info)
        if check and isinstance(reply, grbl.Error):
            raise GrblError(
                reply.code, f"GRBL answered {clean!r} with {reply.raw}: {reply.message}"
            )
        return reply, info

    def settings(self, timeout: float = 5.0) -> dict[int, float]:
        """Read ``$$``."""
        _, info = self.command("$$", timeout=timeout)
        return grbl.parse_settings(info)

    def soft_reset(self, *, timeout: float = 3.0) -> bool:
        """Send 0x18 and wait for the banner (bytes sent before it would be flushed)."""
        before = self.banners
        self.realtime(Realtime.SOFT_RESET)
        ok = self.wait_banner(before, timeout)
        self.clear()
        return ok


# ============================================================================ jobs


@dataclass(frozen=True)
class JobLine:
    """One line to send: ``number`` is its 1-based line in the file (0: added by us)."""

    number: int
    text: str
    motion: bool = False


@dataclass(frozen=True)
class Job:
    """A G-code job ready to stream: cleaned non-empty lines plus what the checks need.

    lines : every line to send, in order (from ``start_line`` on, after a resume preamble)
    total_lines : lines in the file
    bounds_mm : ((xmin, ymin), (xmax, ymax)) of all motion targets, work mm, or None
    burn_bounds_mm : same for moves with the laser on (what ``frame`` traces)
    max_s : largest S of a laser-on move
    header : ``; key: value`` comments at the top (``material``, ``sheet``…)
    move_line : (k,) int file line of each planner move · move_xy : (k, 2) float target
    move_burn : (k,) bool laser on · move_len : (k,) float length, mm (for progress)
    """

    lines: tuple[JobLine, ...]
    total_lines: int
    bounds_mm: tuple[tuple[float, float], tuple[float, float]] | None
    burn_bounds_mm: tuple[tuple[float, float], tuple[float, float]] | None
    max_s: float
    move_line: IntArray
    move_xy: FloatArray
    move_burn: BoolArray
    move_len: FloatArray
    header: dict[str, str] = field(default_factory=dict, hash=False)
    source: str = ""
    sha256: str = ""
    start_line: int = 1

    @property
    def generated_s_max(self) -> float | None:
        """S max the G-code was generated for, from a ``; machine: …, $30=V`` header."""
        m = re.search(r"\$30=([0-9.]+)", self.header.get("machine", ""))
        return float(m.group(1)) if m else None

    @property
    def last_line(self) -> int:
        return self.lines[-1].number if self.lines else 0


_HEADER = re.compile(
    r"^\s*(?:;\s*([A-Za-z][\w \-]*?)\s*:\s*(.*?)|\(\s*([A-Za-z][\w \-]*?)\s*:\s*(.*?)\))\s*$"
)


def read_header(lines: Sequence[str], *, max_lines: int = 60) -> dict[str, str]:
    """``; key: value`` (or ``(key: value)``) comments of the first lines, keys lower-case."""
    out: dict[str, str] = {}
    for raw in list(lines)[:max_lines]:
        m = _HEADER.match(raw)
        if m:
            key, value = (m.group(1), m.group(2)) if m.group(1) else (m.group(3), m.group(4))
            if value:
                out.setdefault(key.strip().lower(), value.strip())
    return out


def _box(xy: np.ndarray):
    if xy.size == 0:
        return None
    lo, hi = xy.min(axis=0), xy.max(axis=0)
    return ((float(lo[0]), float(lo[1])), (float(hi[0]), float(hi[1])))


def prepare_job(
    lines: Sequence[str],
    machine: Machine,
    *,
    start_line: int = 1,
    source: str = "",
    sha256: str = "",
) -> Job:
    """Clean, check and scan a job before anything is sent.

    Raises ``InputError`` naming the line for a line GRBL would refuse: more than 79
    significant characters, longer than the RX buffer allows, or a G-code error (GRBL's
    code). ``start_line`` > 1 sends a preamble that restores the modal state at that line
    (``resume_preamble``) and then the file from that line on.
    """
    from springcam.machine import gcode

    name = source or "G-code"
    raw_lines = [r.rstrip("\r\n") for r in lines]
    total = len(raw_lines)
    if not 1 <= start_line <= max(total, 1):
        raise InputError(f"{name}: start line {start_line} is outside 1..{total}")
    limit = machine.rx_buffer - 1
    cleaned: list[tuple[int, str]] = []
    for n, raw in enumerate(raw_lines, 1):
        clean = gcode.clean_line(raw)
        if not clean:
            continue
        if len(clean) > gcode.MAX_LINE:
            raise InputError(
                f"{name} line {n}: {len(clean)} significant characters, GRBL takes at most "
                f"{gcode.MAX_LINE} (error:11); split the line"
            )
        if len(clean) + 1 > limit:
            raise InputError(
                f"{name} line {n}: needs {len(clean) + 1} bytes, the RX buffer allows {limit}; "
                "split the line or check rx_buffer in the machine file"
            )
        cleaned.append((n, clean))
    program = gcode.interpret(raw_lines, machine)
    if program.errors:
        n, code, message = program.errors[0]
        raise InputError(
            f"{name} line {n}: GRBL would refuse it with {message}; fix the G-code "
            f"({len(program.errors)} such line(s))"
        )
    moves = [(n, it) for n, it in program.items if isinstance(it, gcode.Move)]
    move_line = np.array([n for n, _ in moves], np.int64)
    xyz = np.array([it.target for _, it in moves], float).reshape(-1, 3)
    burn = np.array([(not it.rapid) and it.spindle != 0 and it.s > 0 for _, it in moves], bool)
    prev = np.vstack([np.zeros((1, 3)), xyz[:-1]]) if len(moves) else xyz
    length = np.linalg.norm(xyz - prev, axis=1)
    # boxes of the segments: start (previous target; the first starts at 0,0) and end
    seg = np.concatenate([prev[:, :2], xyz[:, :2]])
    seg_burn = np.concatenate([burn, burn])
    max_s = float(max((it.s for _, it in moves if it.spindle and not it.rapid), default=0.0))
    motion_lines = set(move_line.tolist())
    out = [JobLine(n, c, n in motion_lines) for n, c in cleaned if n >= start_line]
    if start_line > 1:
        out = [JobLine(0, c) for c in resume_preamble(raw_lines, start_line, machine)] + out
    return Job(
        lines=tuple(out),
        total_lines=total,
        bounds_mm=_box(seg),
        burn_bounds_mm=_box(seg[seg_burn]),
        max_s=max_s,
        move_line=frozen(move_line),
        move_xy=frozen(xyz[:, :2]),
        move_burn=frozen(burn),
        move_len=frozen(length),
        header=read_header(raw_lines),
        source=source,
        sha256=sha256,
        start_line=start_line,
    )


def load_job(path: str | Path, machine: Machine, *, start_line: int = 1) -> Job:
    """``prepare_job`` on a file (``InputError`` when it cannot be read)."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise InputError(f"cannot read G-code file {path}: {exc.strerror or exc}") from None
    try:
        text = data.decode("ascii")
    except UnicodeDecodeError as exc:
        raise InputError(
            f"{path}: byte {exc.start} is not ASCII; GRBL only takes ASCII G-code"
        ) from None
    return prepare_job(
        text.splitlines(),
        machine,
        start_line=start_line,
        source=str(path),
        sha256=hashlib.sha256(data).hexdigest(),
    )


def resume_preamble(lines: Sequence[str], start_line: int, machine: Machine) -> list[str]:
    """Lines that put GRBL in the modal state the file has just before ``start_line``.

    Laser off (M5) while moving to the last position with G0 (never lit in laser mode),
    then the file's distance mode, units, feed, and spindle mode with its S.
    """
    from springcam.machine import gcode

    interp = gcode.Interpreter(machine)
    for raw in lines[: start_line - 1]:
        if gcode.clean_line(raw).startswith("$"):
            continue
        try:
            interp.execute(raw)
        except Exception:  # noqa: BLE001 (prepare_job reports bad lines)
            continue
    st = interp.state
    inch = bool(st.units)
    scale = 25.4 if inch else 1.0
    wco = interp.work_offset
    x, y, z = (p - o for p, o in zip(interp.position, wco, strict=True))
    out = ["M5", "G90 " + ("G20" if inch else "G21")]
    out.append(f"G0 X{x / scale:.4f} Y{y / scale:.4f}")
    if st.distance:
        out.append("G91")
    if st.feed > 0:
        out.append(f"F{st.feed / scale if inch else st.feed:g}")
    if st.spindle:
        out.append(f"M{st.spindle} S{st.s:g}")
    elif st.s > 0:
        out.append(f"S{st.s:g}")
    return out


# ============================================================================ checks


def check_machine(settings: dict[int, float], machine: Machine, job: Job) -> None:
    """Refuse a job the controller would run wrongly: laser mode off, another S max than the
    G-code was generated for, or motion outside the bed ($130/$131 and the machine file).

    settings : ``$$`` as read from the controller. Raises ``MachineError``.
    """
    if 32 not in settings or 30 not in settings:
        raise MachineError(
            "the controller's $$ lacks $30/$32; is it GRBL 1.1 (see $I)? springcam needs laser mode"
        )
    if not settings[32]:
        raise MachineError(
            "laser mode is off on the controller ($32=0): GRBL would stop at every corner "
            "with the laser on and burn the part; send $32=1 (needs a PWM laser) and retry"
        )
    made_for = job.generated_s_max if job.generated_s_max is not None else machine.s_max
    if abs(settings[30] - made_for) > 1e-6:
        why = (
            "its '; machine:' header"
            if job.generated_s_max is not None
            else (f"machine {machine.name!r}")
        )
        raise MachineError(
            f"the controller has S max $30={settings[30]:g} but the G-code was made for "
            f"S max {made_for:g} ({why}): every power "
            f"would be wrong; regenerate with --setting 30={settings[30]:g} or send "
            f"$30={made_for:g}"
        )
    bx = min(settings.get(130, math.inf), machine.settings[130])
    by = min(settings.get(131, math.inf), machine.settings[131])
    xy = job.move_xy
    if xy.size:
        tol = BED_TOL_MM
        out = (xy[:, 0] < -tol) | (xy[:, 0] > bx + tol) | (xy[:, 1] < -tol) | (xy[:, 1] > by + tol)
        if out.any():
            k = int(np.flatnonzero(out)[0])
            (x0, y0), (x1, y1) = job.bounds_mm
            what = "cuts" if job.move_burn[k] else "moves"
            raise MachineError(
                f"line {int(job.move_line[k])} {what} to X{xy[k, 0]:.3f} Y{xy[k, 1]:.3f}, "
                f"outside the bed 0..{bx:g} × 0..{by:g} mm ($130/$131 and machine "
                f"{machine.name!r}); the job spans X{x0:.1f}..{x1:.1f} Y{y0:.1f}..{y1:.1f}: "
                "move the parts onto the sheet or pick the right --machine"
            )
    if job.max_s > settings[30] + 1e-6:
        log.warning("the job asks S%g, above $30=%g: GRBL clamps it", job.max_s, settings[30])


def frame_lines(
    job: Job, machine: Machine, *, power_pct: float = 0.0, feed_mm_min: float = 3000.0
) -> list[str]:
    """G-code tracing the rectangle around the job's laser-on moves (all moves if none).

    power_pct 0 (default) traces with the laser off (M5, G1 … S0); otherwise at that % of
    S max with M4, at most ``MAX_FRAME_POWER_PCT``.
    """
    box = job.burn_bounds_mm or job.bounds_mm
    if box is None:
        raise InputError(f"{job.source or 'the job'} has no motion to frame")
    if not 0 <= power_pct <= MAX_FRAME_POWER_PCT:
        raise InputError(
            f"frame power {power_pct:g} % is not a low power; give 0..{MAX_FRAME_POWER_PCT:g} %"
        )
    (x0, y0), (x1, y1) = box
    s = round(machine.s_max * power_pct / 100.0, 1)
    corners = [(x1, y0), (x1, y1), (x0, y1), (x0, y0)]
    out = ["G90 G21", "M5", f"G0 X{x0:.3f} Y{y0:.3f}"]
    if s > 0:
        out.append(f"M4 S{s:g}")
    out += [f"G1 X{x:.3f} Y{y:.3f} F{feed_mm_min:g} S{s:g}" for x, y in corners]
    out.append("M5")
    return out


#: ``frame --power`` at most this % of S max (it is for positioning, not cutting)
MAX_FRAME_POWER_PCT = float(RANGES["frame_power_pct"].hi)  # one range for CLI and API


# ============================================================================ streaming


class StreamStopped(MachineError):
    """A job stopped before its end; the machine got feed hold + soft reset (laser off).

    reason : "error", "alarm", "disconnected", "timeout", "reset", "interrupted", "internal"
    last_acked_line : file line of the last ``ok`` (0: none)
    resume_line : first file line that may not have run (safe ``--start-line``)
    position_lost : GRBL cannot vouch for its position (ALARM 1/3/…, lost connection)
    cause : the exception that stopped the job
    """

    def __init__(
        self,
        message,
        *,
        reason,
        last_acked_line,
        resume_line,
        position_lost,
        cause=None,
        exit_code=2,
    ):
        self.reason = reason
        self.last_acked_line = last_acked_line
        self.resume_line = resume_line
        self.position_lost = position_lost
        self.cause = cause
        self.exit_code = exit_code
        super().__init__(message)


@dataclass(frozen=True)
class Progress:
    """Handed to ``on_progress`` after each ``ok`` (in the streaming thread)."""

    acked: int  # job lines acknowledged
    total: int  # job lines
    line: int  # file line of the last acknowledged line
    buffered: int  # bytes sent, not yet acknowledged
    status: StatusReport | None
    elapsed_s: float


@dataclass(frozen=True)
class StreamResult:
    """A job that ran to its end (Idle after the last ``ok``)."""

    lines_sent: int
    last_line: int
    elapsed_s: float
    bytes_sent: int
    max_buffered: int
    status: StatusReport | None


@dataclass(frozen=True)
class HoldEvent:
    """The controller stopped in a hold mid-job (handed to ``on_hold`` once per hold).

    kind : "pause" (an M0 in the job: GRBL waits for cycle start), "door" (safety door),
           "hold" (feed hold: the machine's button or a ``!`` from elsewhere)
    line : file line of the M0, else of the last acknowledged line
    status : the status report that showed the hold
    """

    kind: str
    line: int
    status: StatusReport

    @property
    def message(self) -> str:
        """What happened and how to go on (one sentence for the user)."""
        st = self.status
        pos = st.mpos or st.wpos
        at = f" at X{pos[0]:.1f} Y{pos[1]:.1f}" if pos else ""
        what = {
            "pause": f"the job paused at line {self.line} (M0, program pause){at}",
            "door": f"the safety door opened{at} (GRBL {st.label}, laser off)",
            "hold": f"the controller is in feed hold{at} (GRBL {st.label}, laser off; "
            "the machine's hold button or a '!')",
        }[self.kind]
        how = "close the door, then " if self.kind == "door" else ""
        return (
            f"{what}: {how}press Enter (sends '~', cycle start) or the machine's cycle-start "
            "button to resume; Ctrl-C aborts safely (feed hold, soft reset, laser off)"
        )


#: an M0 (program pause) word in a cleaned line (M00 too; not M01…M09)
_M0 = re.compile(r"M0*0(?![\d.])")


class _LostOk(MachineError):
    pass


def _dwell_s(text: str) -> float:
    m = re.search(r"G0*4(?!\d|\.\d).*?P([-+]?\d*\.?\d+)", text)
    return float(m.group(1)) if m else 0.0


class Streamer:
    """Stream one ``Job`` over a started ``GrblConnection`` (see ``stream_job``).

    Parameters
    ----------
    conn, job, machine : the connection, the prepared job, the machine it was made for
    send_response : wait for each ``ok`` before the next line (slow, for difficult links)
    on_progress : called with a ``Progress`` after every ``ok``; an exception in it stops
                  the job like any other (hold + reset)
    resume_path : JSON file kept up to date while streaming, removed after a clean end
    response_timeout : seconds without an ``ok`` *and* without visible motion before the
                       link counts as broken
    idle_grace_s : seconds the controller may be Idle with lines unanswered (a lost ``ok``)
    on_hold : called with a ``HoldEvent`` when the controller enters a hold (M0, door, feed
              hold) mid-job; return True to send cycle start ``~`` at once (``resume()``
              does the same later, from any thread). The job waits in the hold meanwhile.
    """

    def __init__(
        self,
        conn: GrblConnection,
        job: Job,
        machine: Machine,
        *,
        send_response: bool = False,
        on_progress: Callable[[Progress], None] | None = None,
        resume_path: str | Path | None = None,
        response_timeout: float = 30.0,
        idle_grace_s: float = 2.0,
        on_hold: Callable[[HoldEvent], bool | None] | None = None,
    ):
        self.conn, self.job, self.machine = conn, job, machine
        self.on_hold = on_hold
        self.holds: list[HoldEvent] = []
        self._in_hold = False
        self.send_response = send_response
        self.on_progress = on_progress
        self.resume_path = Path(resume_path) if resume_path else None
        self.response_timeout = response_timeout
        self.idle_grace_s = idle_grace_s
        self.limit = machine.rx_buffer - 1
        self.usable_blocks = machine.planner_blocks - 1
        self.acked = 0
        self.last_acked_line = 0
        self.acked_motion: list[int] = []  # job indices of acknowledged motion lines
        self.ack_times: list[float] = []  # when each of those was acknowledged
        self.max_buffered = 0
        self.buffered = 0
        self._pending: deque[tuple[int, int]] = deque()
        self._t0 = 0.0
        self._last_progress = 0.0
        self._seen_status = 0
        self._prev_sig = None
        self._banners = 0
        self._resume_written = 0.0

    # ------------------------------------------------------------------ public

    def resume(self) -> None:
        """Send cycle start ``~`` (resume after a hold or an M0); safe from any thread."""
        self.conn.realtime(Realtime.CYCLE_START)

    def run(self) -> StreamResult:
        conn = self.conn
        self._t0 = self._last_progress = conn.clock()
        self._banners = conn.banners
        conn.clear()
        try:
            self._stream()
            status = self._wait_finished()
        except BaseException as exc:  # every stop path: Ctrl-C, GRBL, link, our own bugs
            raise self._stopped(exc) from exc
        if self.resume_path is not None:
            self.resume_path.unlink(missing_ok=True)
        return StreamResult(
            lines_sent=len(self.job.lines),
            last_line=self.last_acked_line,
            elapsed_s=conn.clock() - self._t0,
            bytes_sent=sum(len(j.text) + 1 for j in self.job.lines),
            max_buffered=self.max_buffered,
            status=status,
        )

    # ------------------------------------------------------------------ the loop

    def _stream(self) -> None:
        for idx, jl in enumerate(self.job.lines):
            n = len(jl.text) + 1
            sync = self.send_response or grbl.is_settings_write(jl.text)
            while self._pending and (sync or self.buffered + n > self.limit):
                self._await_ack()
            if sync and jl.text.startswith("$"):
                self._wait_finished()  # $ commands need Idle (else error:8)
            self.conn.write_line(jl.text)
            self._pending.append((idx, n))
            self.buffered += n
            self.max_buffered = max(self.max_buffered, self.buffered)
            if sync:
                while self._pending:
                    self._await_ack()
        while self._pending:
            self._await_ack()

    def _await_ack(self) -> None:
        conn = self.conn
        while True:
            self._check_health()
            got = conn.pop_response(0.05)
            if got is not None:
                break
        self._check_health()
        reply, t = got
        idx, n = self._pending.popleft()
        self.buffered -= n
        jl = self.job.lines[idx]
        if isinstance(reply, grbl.Error):
            where = f"line {jl.number}" if jl.number else "resume preamble"
            raise GrblError(
                reply.code,
                f"GRBL answered {where} `{jl.text}` with error:{reply.code} ({reply.message})",
            )
        self.acked = idx + 1
        self._last_progress = t
        if jl.number:
            self.last_acked_line = jl.number
        if jl.motion:
            self.acked_motion.append(idx)
            self.ack_times.append(t)
        if self.resume_path is not None and t - self._resume_written > 0.5:
            self._write_resume("streaming", "")
        if self.on_progress is not None:
            self.on_progress(self._progress())

    def _progress(self) -> Progress:
        return Progress(
            acked=self.acked,
            total=len(self.job.lines),
            line=self.last_acked_line,
            buffered=self.buffered,
            status=self.conn.status,
            elapsed_s=self.conn.clock() - self._t0,
        )

    def _check_health(self) -> None:
        """Raise when the controller alarmed, reset, vanished or stopped answering."""
        conn = self.conn
        if conn.lost is not None:
            raise MachineError(f"connection to the controller lost ({conn.lost})")
        if conn.alarms:
            a = conn.alarms[0]
            raise GrblAlarm(a.code, f"GRBL {a.raw}: {a.message}")
        if conn.banners > self._banners:
            raise MachineError(
                "the controller restarted mid-job (banner received): everything buffered is lost"
            )
        now = conn.clock()
        if conn.status_count != self._seen_status:
            self._seen_status = conn.status_count
            st = conn.status
            sig = (st.label, st.mpos, st.wpos)
            if sig != self._prev_sig or st.state in ("Hold", "Door", "Home"):
                self._last_progress = max(self._last_progress, conn.status_time)
            self._prev_sig = sig
            self._note_hold(st)
            if self.on_progress is not None:  # the live state, not the last ok's
                self.on_progress(self._progress())
            if (
                self._pending
                and self._looks_idle(st)
                and (
                    conn.status_time - self._last_progress
                    > self.idle_grace_s + self._pending_dwell()
                )
            ):
                raise _LostOk(
                    f"the controller is Idle but {len(self._pending)} line(s) got no ok "
                    f"(first: line {self.job.lines[self._pending[0][0]].number}); an ok or "
                    "bytes were lost on the serial line"
                )
        if now - self._last_progress > self.response_timeout:
            first = self.job.lines[self._pending[0][0]].number if self._pending else None
            raise _LostOk(
                f"no reply from the controller for {self.response_timeout:g} s"
                + (f" (waiting for the ok of line {first})" if first else "")
            )

    def _note_hold(self, st: StatusReport) -> None:
        """Tell ``on_hold`` once when the controller enters a hold (M0, door, feed hold)."""
        held = st.state in ("Hold", "Door")
        if not held:
            self._in_hold = False
            return
        if self._in_hold:
            return
        self._in_hold = True
        first = self.job.lines[self._pending[0][0]] if self._pending else None
        planner_empty = st.planner_free is None or st.planner_free >= self.usable_blocks
        if st.state == "Door":
            kind, line = "door", self.last_acked_line
        elif first is not None and _M0.search(first.text) and planner_empty:
            kind, line = "pause", first.number
        else:
            kind, line = "hold", self.last_acked_line
        event = HoldEvent(kind, line, st)
        self.holds.append(event)
        log.info("%s", event.message)
        if self.on_hold is not None and self.on_hold(event):
            self.resume()

    def _looks_idle(self, st: StatusReport) -> bool:
        if st.state not in ("Idle", "Check"):  # check mode ($C) parses without moving
            return False
        if st.planner_free is not None and st.planner_free < self.usable_blocks:
            return False
        return not (st.rx_free is not None and st.rx_free < self.machine.rx_buffer)

    def _pending_dwell(self) -> float:
        return sum(_dwell_s(self.job.lines[i].text) for i, _ in self._pending)

    def _wait_finished(self) -> StatusReport:
        """Wait for Idle in a status report asked for after the last ``ok``.

        Two reports must arrive after the ``ok``: the first may answer a ``?`` sent before
        it (taken while GRBL had not started the last block yet).
        """
        conn = self.conn
        t_ok = conn.clock()
        seen = conn.status_count
        fresh = 0
        while True:
            self._check_health()
            conn.wait(lambda s=seen: conn.status_count != s or conn.lost is not None, 0.1)
            with conn._cv:
                st, t_st, count = conn.status, conn.status_time, conn.status_count
            if count == seen:
                continue
            if t_st > t_ok:
                fresh += count - seen
            seen = count
            if fresh >= 2 and self._looks_idle(st):
                return st

    # ------------------------------------------------------------------ stopping

    def resume_line(self) -> int:
        """First file line that may not have run: acknowledged motion still in the planner
        (≤ 15 blocks; fewer when a status report's ``Bf`` said so) is not trusted."""
        bound = self.usable_blocks
        st, t_st = self.conn.status, self.conn.status_time
        if st is not None and st.planner_free is not None:
            queued = max(0, self.usable_blocks - st.planner_free)
            later = sum(1 for t in self.ack_times if t > t_st)
            bound = min(bound, queued + later)
        if bound > 0 and self.acked_motion:
            k = max(0, len(self.acked_motion) - bound)
            idx = self.acked_motion[k]
        else:
            idx = self.acked
        for jl in self.job.lines[idx:]:
            if jl.number:
                return jl.number
        return self.job.total_lines + 1

    def may_still_run(self, resume: int | None = None) -> str:
        """What a controller we can no longer reach may still execute, from our bookkeeping:
        the acknowledged lines whose moves may still be in its planner (from ``resume``)
        and every line sent without an ``ok`` (in its RX buffer or being parsed). Moves are
        counted from the job's own planner moves: an arc line is many of them."""
        resume = self.resume_line() if resume is None else resume
        upto = self._pending[-1][0] + 1 if self._pending else self.acked
        numbers = [jl.number for jl in self.job.lines[:upto] if jl.number]
        last = numbers[-1] if numbers else 0
        if last < resume:
            return "nothing more (everything it acknowledged had run)"
        ml = self.job.move_line
        span = ml[(ml >= resume) & (ml <= last)]
        _, per_line = np.unique(span, return_counts=True)
        arcs = int((per_line > 1).sum())
        what = (
            f"up to {span.size} move(s) of file lines {resume}–{last}: "
            f"{len(self._pending)} line(s) sent without an ok ({self.buffered} bytes in its "
            "serial buffer) and acknowledged lines whose moves may still be in its planner"
        )
        if arcs:
            what += f" ({arcs} arc line(s) among them, {int(per_line.max())} moves the longest)"
        return what

    def _emergency_stop(self) -> tuple[bool, bool]:
        """Feed hold, wait for the stop (≤ 1 s), soft reset, wait for the banner.

        Returns (reset sent, banner seen). A second Ctrl-C only shortens the waits.
        """
        conn = self.conn
        if conn.lost is not None:
            return False, False
        reset_sent = banner = False
        before = conn.banners
        try:
            try:
                conn.realtime(Realtime.FEED_HOLD)
                t = conn.clock()
                conn.wait(
                    lambda: conn.lost is not None
                    or (conn.status_time > t and conn.status.label in ("Hold:0", "Idle", "Alarm",
                                                                        "Door:0")),
                    1.0,
                )  # fmt: skip
            except (KeyboardInterrupt, MachineError):
                pass
        finally:
            try:
                conn.realtime(Realtime.SOFT_RESET)
                reset_sent = True
            except MachineError:
                pass
        if reset_sent:
            try:
                banner = conn.wait_banner(before, 3.0)
            except KeyboardInterrupt:
                pass
        return reset_sent, banner

    def _stopped(self, exc: BaseException) -> StreamStopped:
        pos_lost = False
        if isinstance(exc, KeyboardInterrupt):
            reason, what, code = "interrupted", "interrupted (Ctrl-C)", 130
        elif isinstance(exc, GrblAlarm):
            reason, what, code = "alarm", str(exc), 2
            pos_lost = exc.code in grbl.POSITION_LOST_ALARMS
        elif isinstance(exc, GrblError):
            reason, what, code = "error", str(exc), 2
        elif isinstance(exc, _LostOk):
            reason, what, code = "timeout", str(exc), 2
        elif isinstance(exc, MachineError):
            lost = self.conn.lost is not None
            reason = "disconnected" if lost else "reset"
            what, code = str(exc), 2
            pos_lost = lost
        else:
            reason, what, code = "internal", f"internal error {type(exc).__name__}: {exc}", 2
        resume = self.resume_line()
        reset_sent, banner = self._emergency_stop()
        alarms_now = [a.code for a in self.conn.alarms]
        if any(c in grbl.POSITION_LOST_ALARMS for c in alarms_now):
            pos_lost = True
        if reset_sent:
            safety = "sent feed hold and soft reset (laser off)"
            if not banner:
                safety += (
                    ", but the controller did not restart: switch the laser off at the machine"
                )
        else:
            safety = (
                "could NOT send feed hold/reset: the controller may still run "
                f"{self.may_still_run(resume)} — switch the laser off at the machine"
            )
        self._write_resume("stopped", reason, resume=resume, position_lost=pos_lost)
        total = self.job.last_line
        where = (
            f"last acknowledged line {self.last_acked_line} of {total}"
            if self.last_acked_line
            else "no line acknowledged"
        )
        how = f"resume with --start-line {resume}"
        if self.resume_path is not None:
            how += f" or --resume {self.resume_path}"
        if pos_lost:
            how = "re-home ($H) or check the position, then " + how
        log.info("job stopped (%s): %s", reason, what)
        return StreamStopped(
            f"job stopped: {what}; {safety}; {where}; {how}",
            reason=reason,
            last_acked_line=self.last_acked_line,
            resume_line=resume,
            position_lost=pos_lost,
            cause=exc,
            exit_code=code,
        )

    def _write_resume(
        self, state: str, reason: str, *, resume: int | None = None, position_lost: bool = False
    ) -> None:
        if self.resume_path is None:
            return
        from springcam.export.files import atomic_write_text

        data = {
            "version": 1,
            "gcode": self.job.source,
            "sha256": self.job.sha256,
            "total_lines": self.job.total_lines,
            "last_acked_line": self.last_acked_line,
            "resume_line": self.resume_line() if resume is None else resume,
            "state": state,
            "reason": reason,
            "position_lost": position_lost,
            "time": time.strftime("%Y-%m-%dT%H:%M:%S"),
        }
        try:
            atomic_write_text(self.resume_path, json.dumps(data, indent=2) + "\n")
        except OSError as exc:  # never let the resume file stop a job
            log.warning("cannot write resume file %s: %s", self.resume_path, exc)
        self._resume_written = self.conn.clock()


def _port_key(port: str) -> str:
    """A file-name-safe name of a port: /dev/ttyUSB0 → dev-ttyUSB0, grblsim://?… → grblsim."""
    import urllib.parse

    parts = urllib.parse.urlsplit(port)
    base = parts.scheme + "-" + parts.netloc + parts.path if "://" in port else port
    return re.sub(r"[^A-Za-z0-9_]+", "-", base).strip("-") or "port"


def resume_path_for(gcode: str | Path, port: str, *, resuming: Path | None = None) -> Path:
    """The resume file a run of ``gcode`` on ``port`` keeps: ``<gcode>.<port>.resume.json``.

    Keyed by port and job, so runs on two machines never share one; and a file an earlier
    run left (it stopped, or the computer died mid-job) is never overwritten or deleted by a
    new run: that one takes the next free ``<gcode>.<port>.N.resume.json``. The file stays
    until the user resumes from it (``resuming``: that run updates it and removes it when it
    finishes) or deletes it.
    """
    gcode = Path(gcode)
    if resuming is not None:
        return Path(resuming)
    stem = f"{gcode.name}.{_port_key(port)}"
    path = gcode.with_name(stem + ".resume.json")
    n = 2
    while path.exists():
        path = gcode.with_name(f"{stem}.{n}.resume.json")
        n += 1
    return path


def pending_resumes(gcode: str | Path) -> list[Path]:
    """Resume files earlier runs of ``gcode`` left (on any port), oldest first."""
    gcode = Path(gcode)
    found = list(gcode.parent.glob(glob_escape(gcode.name) + ".*resume.json"))
    return sorted(found, key=lambda p: (p.stat().st_mtime, p.name))


def glob_escape(name: str) -> str:
    """``name`` with glob metacharacters quoted."""
    return re.sub(r"([*?\[])", r"[\1]", name)


@dataclass(frozen=True)
class ResumeInfo:
    gcode: str
    sha256: str
    last_acked_line: int
    resume_line: int
    position_lost: bool
    reason: str


def read_resume(path: str | Path) -> ResumeInfo:
    """Read a resume file written by ``Streamer`` (``InputError`` when unusable)."""
    path = Path(path)
    try:
        data = json.loads(path.read_text())
        return ResumeInfo(
            gcode=str(data["gcode"]),
            sha256=str(data.get("sha256", "")),
            last_acked_line=int(data["last_acked_line"]),
            resume_line=int(data["resume_line"]),
            position_lost=bool(data.get("position_lost", False)),
            reason=str(data.get("reason", "")),
        )
    except FileNotFoundError:
        raise InputError(f"resume file {path} not found") from None
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise InputError(f"resume file {path} is not a springcam resume file ({exc})") from None


def start_session(
    port: Port,
    machine: Machine,
    *,
    poll_hz: float = MAX_POLL_HZ,
    connection: GrblConnection | None = None,
    banner_timeout: float = 2.5,
) -> GrblConnection:
    """Start a connection and make sure GRBL answers and is ready (Idle or Check).

    Raises ``MachineError`` for no answer, or a controller in Alarm/Hold/Door/Sleep.
    """
    conn = connection or GrblConnection(port, poll_hz=poll_hz)
    conn.start()
    conn.connect(banner_timeout=banner_timeout, status_timeout=banner_timeout)
    st = conn.request_status(2.0)
    if st is None:
        raise MachineError("GRBL sent no status report; is it GRBL 1.1?")
    if st.state == "Alarm":
        raise MachineError(
            "the controller is in Alarm (locked): home it with $H (or unlock with $X after "
            "checking the position), then retry"
        )
    if st.state not in ("Idle", "Check"):
        raise MachineError(f"the controller is busy ({st.label}); wait for Idle and retry")
    return conn


def stream_job(
    port: Port,
    job: Job,
    machine: Machine,
    *,
    send_response: bool = False,
    on_progress: Callable[[Progress], None] | None = None,
    resume_path: str | Path | None = None,
    response_timeout: float = 30.0,
    idle_grace_s: float = 2.0,
    poll_hz: float = MAX_POLL_HZ,
    check: bool = True,
    connection: GrblConnection | None = None,
    on_hold: Callable[[HoldEvent], bool | None] | None = None,
) -> StreamResult:
    """Stream ``job`` to the GRBL on ``port``: connect, check ``$$`` (``check_machine``),
    stream with character counting, wait for Idle after the last ``ok``.

    Raises ``MachineError`` before anything is sent when the controller is not ready or
    the settings refuse the job, ``StreamStopped`` (after hold + reset) when a started job
    does not finish. ``connection`` reuses a started ``GrblConnection`` (left running).
    """
    own = connection is None
    conn = start_session(port, machine, poll_hz=poll_hz, connection=connection)
    try:
        if check:
            check_machine(conn.settings(), machine, job)
        return Streamer(conn, job, machine, send_response=send_response,
                        on_progress=on_progress, resume_path=resume_path,
                        response_timeout=response_timeout,
                        idle_grace_s=idle_grace_s, on_hold=on_hold).run()  # fmt: skip
    finally:
        if own:
            conn.close()
