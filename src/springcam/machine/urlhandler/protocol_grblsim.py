"""``grblsim://`` — a simulated GRBL 1.1 laser controller behind a pyserial port.

Modelled on pyserial's ``protocol_loop.py``: ``serial.serial_for_url("grblsim://?speed=100")``
(after ``import springcam.machine``) returns a ``Serial`` whose other end is ``GrblSim``, a
controller running in a background thread in simulated time:

* the serial line delivers bytes at the port's baud rate; real-time bytes (``?``, ``!``,
  ``~``, 0x18, 0x84/0x85, overrides) are picked out as they arrive; the others go into a
  ``rx_buffer``-byte RX buffer — a byte arriving when it is full is lost, counted in
  ``overflows`` and kept in ``lost_bytes`` (what real GRBL does silently);
* the line parser follows ``protocol.c`` (comments, whitespace, upper case, > 79 characters →
  ``error:11``), G-code goes through ``gcode.Interpreter`` (GRBL's error codes) into
  ``planner.Planner``, which executes motion in simulated time; an ``ok`` is held back while
  the planner is full, exactly as GRBL's parser blocks;
* ``$$ $N=V $# $G $I $N $C $X $H $SLP $RST=`` and the ``$`` help; alarms lock G-code
  (``error:9``) until ``$X``/``$H``; a reset while moving raises ``ALARM:3``; banner on open
  and after every reset (bytes that arrive while it boots are flushed);
* status reports follow ``$10`` (MPos or WPos, ``Bf`` with bit 1) with FS, Ov, WCO, A.

Everything the controller ran is logged for tests: ``sim.executed`` (one ``Executed`` per
G-code line completed, with its laser power), ``sim.received``, ``sim.laser_s``, and
``sim.laser_outside_bed`` (laser-on moves that left ``$130``×``$131``).

URL options (``grblsim://?speed=1000&error_at=5``)::

    speed=N         simulated time runs N× faster than real time (default 1)
    machine=NAME    machine definition for the settings (default "grbl")
    rx_buffer=N     RX buffer bytes (default: the machine's, 128)
    sN=V            override GRBL setting $N (s32=0, s30=255, s10=3, s22=1 …)
    error_at=L      answer G-code line L with error:C (error_code=C, default 20)
    alarm_at=L      raise ALARM:C when line L arrives (alarm_code=C, default 1)
    disconnect_at=L the cable drops when line L arrives (reads/writes raise afterwards)
    hold_at=L       someone presses the machine's feed-hold button when line L arrives
    door_at=L       the safety door opens when line L arrives
    lose_ok_at=L    run line L but never send its ok
    garbage=L[,L…]  send a line of noise before the reply to line L
    slow_ok=MS      the parser needs MS real milliseconds per line
    boot_ms=MS      real milliseconds from a reset to the banner (default 20)

``L`` counts G-code lines the controller received (non-empty, not ``$``), from 1.
"""

from __future__ import annotations

import logging
import threading
import time
import urllib.parse
from collections import Counter, deque
from dataclasses import dataclass

from serial.serialutil import PortNotOpenError, SerialBase, SerialException, to_bytes

from springcam.errors import GrblError
from springcam.machine import grbl
from springcam.machine.grbl import Realtime, StatusReport

log = logging.getLogger(__name__)

GRBL_VERSION = "1.1h"
BUILD_DATE = "20190830"
BANNER = f"Grbl {GRBL_VERSION} ['$' for help]"
HELP = "[HLP:$$ $# $G $I $N $x=val $Nx=line $J=line $SLP $C $X $H ~ ! ? ctrl-x]"
#: GRBL's LINE_BUFFER_SIZE − 1
MAX_LINE = 79
NOISE = b"\xfe\xff#@!n0ise\x07"
#: longest real time one tick of the controller may simulate (× speed)
MAX_TICK_S = 0.002
#: bytes per step of the serial line while a job starts (lines must arrive one by one)
START_UP_BYTES = 4

#: options taking a number, with their type (settings ``sN`` are handled apart)
_INT_OPTIONS = (
    "rx_buffer",
    "error_at",
    "error_code",
    "alarm_at",
    "alarm_code",
    "disconnect_at",
    "hold_at",
    "door_at",
    "lose_ok_at",
)
_FLOAT_OPTIONS = ("speed", "slow_ok", "boot_ms")
VALID_OPTIONS = (*_FLOAT_OPTIONS, *_INT_OPTIONS, "machine", "garbage", "sN (GRBL setting $N)")

#: settings GRBL prints as whole numbers (the rest with 3 decimals; $30/$31 with none)
_INT_SETTINGS = frozenset({0, 1, 2, 3, 4, 5, 6, 10, 13, 20, 21, 22, 23, 26, 32})

#: last GrblSim opened (tests and the CLI's dry runs look at it after a command)
LAST: GrblSim | None = None


@dataclass(frozen=True)
class SimOptions:
    """Parsed ``grblsim://`` query."""

    speed: float = 1.0
    machine: str = "grbl"
    rx_buffer: int | None = None
    settings: tuple[tuple[int, float], ...] = ()
    error_at: int | None = None
    error_code: int = 20
    alarm_at: int | None = None
    alarm_code: int = 1
    disconnect_at: int | None = None
    hold_at: int | None = None
    door_at: int | None = None
    lose_ok_at: int | None = None
    garbage: frozenset[int] = frozenset()
    slow_ok: float = 0.0
    boot_ms: float = 20.0


def parse_url(url: str) -> SimOptions:
    """Options of a ``grblsim://?…`` URL; ValueError naming the valid ones otherwise."""
    parts = urllib.parse.urlsplit(url)
    if parts.scheme.lower() != "grblsim":
        raise ValueError(f"expected a grblsim://[?option=value&…] URL, got {url!r}")
    kw: dict = {}
    settings: dict[int, float] = {}
    for key, values in urllib.parse.parse_qs(parts.query, keep_blank_values=True).items():
        value = values[-1]
        try:
            if key in _FLOAT_OPTIONS:
                kw[key] = float(value)
            elif key in _INT_OPTIONS:
                kw[key] = int(value)
            elif key == "machine":
                kw[key] = value
            elif key == "garbage":
                kw[key] = frozenset(int(v) for vs in values for v in vs.split(",") if v)
            elif len(key) > 1 and key[0] == "s" and key[1:].isdigit():
                settings[int(key[1:])] = float(value)
            else:
                raise ValueError(
                    f"unknown grblsim option {key!r}; valid options: {', '.join(VALID_OPTIONS)}"
                )
        except ValueError as exc:
            if "unknown grblsim option" in str(exc):
                raise
            raise ValueError(f"grblsim option {key}={value!r} is not a number") from None
    if kw.get("speed", 1.0) <= 0:
        raise ValueError("grblsim option speed must be > 0")
    if kw.get("rx_buffer", 128) < 8:
        raise ValueError("grblsim option rx_buffer must be ≥ 8")
    return SimOptions(settings=tuple(sorted(settings.items())), **kw)


@dataclass(frozen=True)
class Executed:
    """A G-code line the simulated controller completed.

    seq : its number among the G-code lines received · text : the cleaned line
    laser : it moved with the laser on (G1/G2/G3 with M3/M4 and S > 0) · s : its largest S
    time_s : simulated time of completion · position : machine position after it, mm
    """

    seq: int
    text: str
    laser: bool
    s: float
    time_s: float
    position: tuple[float, float, float]


class _Line:
    """The line the parser is working on: its items go into the planner one by one."""

    __slots__ = ("seq", "text", "items", "items_all", "laser", "s", "blocks")

    def __init__(self, seq: int, text: str, items: list):
        self.seq, self.text, self.items = seq, text, deque(items)
        self.items_all = tuple(items)
        moves = [it for it in items if hasattr(it, "target") and not it.rapid]
        lit = [m for m in moves if m.spindle in (3, 4) and m.s > 0]
        self.laser = bool(lit)
        self.s = max((m.s for m in lit), default=0.0)
        self.blocks = 0  # planner blocks of this line still queued


class GrblSim:
    """The simulated controller (the far end of ``Serial``); see the module docstring."""

    def __init__(self, options: SimOptions, *, baud: int = 115200):
        from springcam.machine.gcode import Interpreter
        from springcam.machine.planner import Planner
        from springcam.params import load_machine

        self.options = options
        machine = load_machine(options.machine)
        if options.settings:
            machine = machine.with_settings(dict(options.settings))
        self.machine = machine
        self.rx_capacity = int(options.rx_buffer or machine.rx_buffer)
        self.baud = int(baud)
        self.settings: dict[int, float] = dict(machine.settings)
        self._planner_cls, self._interp_cls = Planner, Interpreter
        self.planner = Planner(machine)
        self.interp = Interpreter(machine)
        # serial line and buffers
        self._lock = threading.RLock()
        self._out = bytearray()
        self._out_cv = threading.Condition(self._lock)
        self._wire: deque[int] = deque()
        self._wire_budget = 0.0
        self.rx = bytearray()
        self.overflows = 0
        self.rx_high_water = 0  # most bytes ever waiting in the RX buffer
        self.lost_bytes = bytearray()
        self.flushed_bytes = 0
        # parser
        self._chars: list[str] = []
        self._comment = ""  # "(" or ";" while inside a comment
        self._overflow = False
        self._current: _Line | None = None
        self._inflight: deque[_Line] = deque()  # lines whose blocks are in the planner
        self._mirror: deque[_Line] = deque()  # one entry per queued planner block
        self._pending_reply: tuple[int | None, int, float] | None = None  # seq, code, when
        # machine state
        self.state = "Idle"  # Idle Run Hold Alarm Check Home Sleep Door (Run/Hold from planner)
        self.critical = False  # hard/soft limit: only ? and reset are served
        self.door = False
        self.homing_left_s = 0.0
        self.booting_until = 0.0
        self.clock_s = 0.0
        self.feed_ovr, self.rapid_ovr, self.spindle_ovr = 100, 100, 100
        self.spindle_stop = False
        self.flood = self.mist = False
        self._ovr_counter = 0
        self._wco_counter = 0
        self._status_requested = False
        self.disconnected = False
        # logs
        self.seq = 0
        self.received: list[str] = []
        self.executed: list[Executed] = []
        self.ok_lines: list[int] = []  # G-code lines whose ok was sent
        self.laser_outside_bed: list[Executed] = []
        self.alarms: list[int] = []
        self.resets = 0
        self.errors_sent: Counter[int] = Counter()
        self.empty_events: list[tuple[float, int]] = []  # (sim time, lines received)
        self._was_busy = False
        self.status_reports = 0
        # thread
        self._running = False
        self._wake = threading.Event()
        self._thread: threading.Thread | None = None
        self._last_real = 0.0

    # ------------------------------------------------------------------ host side

    def start(self) -> None:
        self._running = True
        self._last_real = time.perf_counter()
        self._boot(first=True)
        self._thread = threading.Thread(target=self._run, name="grblsim", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._running = False
        self._wake.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        with self._lock:
            self._out_cv.notify_all()

    def host_write(self, data: bytes) -> None:
        with self._lock:
            if self.disconnected:
                raise SerialException("write failed: [Errno 5] Input/output error (disconnected)")
            self._wire.extend(data)
        self._wake.set()

    def host_read(self, size: int, timeout: float | None) -> bytes:
        deadline = None if timeout is None else time.monotonic() + timeout
        with self._lock:
            while True:
                if self.disconnected and not self._out:
                    raise SerialException(
                        "device reports readiness to read but returned no data "
                        "(device disconnected or multiple access on port?)"
                    )
                if len(self._out) >= size or (self._out and timeout == 0):
                    break
                if not self._running:
                    break
                remaining = None if deadline is None else deadline - time.monotonic()
                if remaining is not None and remaining <= 0:
                    break
                self._out_cv.wait(0.05 if remaining is None else min(remaining, 0.05))
            data = bytes(self._out[:size])
            del self._out[:size]
            return data

    @property
    def out_waiting(self) -> int:
        with self._lock:
            return len(self._out)

    def wait_idle(self, timeout: float = 10.0) -> bool:
        """Wait (real time) until nothing is queued or moving and the parser is empty."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            with self._lock:
                if (
                    self.planner.idle
                    and self._current is None
                    and self._pending_reply is None
                    and not self._wire
                    and (not self.rx or self.disconnected or self.critical)
                ):
                    return True
            time.sleep(0.002)
        return False

    def press(self, button: str) -> None:
        """A button on the machine: "hold" (feed hold), "start" (cycle start), "door"
        (safety door opens); pins, so they work whatever the serial line carries."""
        byte = {"hold": Realtime.FEED_HOLD, "start": Realtime.CYCLE_START,
                "door": Realtime.SAFETY_DOOR}[button]  # fmt: skip
        with self._lock:
            self._realtime(int(byte))

    # ------------------------------------------------------------------ properties for tests

    @property
    def laser_s(self) -> float:
        """Laser power output now (0 = off): planner power, off in alarm and while booting."""
        with self._lock:
            return self.planner.laser_s

    @property
    def position(self) -> tuple[float, float, float]:
        return self.planner.position

    # ------------------------------------------------------------------ output

    def _emit(self, text: str | bytes) -> None:
        data = text if isinstance(text, bytes) else text.encode("ascii")
        self._out += data + b"\r\n"
        self._out_cv.notify_all()

    def _reply(self, seq: int | None, code: int) -> None:
        """``ok`` (code 0) or ``error:code`` for a line, with the fault injections."""
        opt = self.options
        if seq is not None and seq in opt.garbage:
            self._emit(NOISE)
        if code:
            self.errors_sent[code] += 1
            self._emit(f"error:{code}")
        elif seq is None or seq != opt.lose_ok_at:
            self._emit("ok")
            if seq is not None:
                self.ok_lines.append(seq)

    # ------------------------------------------------------------------ the controller loop

    def _run(self) -> None:
        while self._running:
            now = time.perf_counter()
            # a stalled thread (GIL, a busy CPU) must not make the machine jump ahead of
            # its host: at speed=100 a 5 ms stall would be half a second of motion
            dt_real = min(now - self._last_real, MAX_TICK_S)
            self._last_real = now
            self._wake.clear()  # before the tick: a write during it wakes the next wait
            with self._lock:
                self._tick(dt_real, now)
                busy = bool(self._wire or self.planner.blocks_queued or self._current)
            self._wake.wait(0.0005 if busy else 0.005)

    def _tick(self, dt_real: float, now: float) -> None:
        dt = dt_real * self.options.speed
        # at a job's start GRBL plans each line as it arrives (planner.StartUp): step the
        # serial line a few bytes at a time so each line reaches the planner at its time
        piece = START_UP_BYTES * 10.0 / self.baud
        while dt > piece and self._wire and self.planner.in_start_up:
            self._step(piece, now)
            dt -= piece
        self._step(dt, now)
        if self._status_requested:
            self._status_requested = False
            self._emit(grbl.format_status(self.status_report()))
            self.status_reports += 1

    def _step(self, dt: float, now: float) -> None:
        self.clock_s += dt
        if self.booting_until and now >= self.booting_until:
            self._finish_boot()
        self._deliver(dt)
        if self.homing_left_s > 0:
            self.homing_left_s -= dt
            if self.homing_left_s <= 0:
                self._finish_homing()
        if not self.critical and not self.booting_until:
            self._advance(dt)
            self._parse(now)
        self._note_empty()

    def _deliver(self, dt: float) -> None:
        """Move bytes from the wire into the RX buffer at the baud rate (10 bits a byte)."""
        if not self._wire:
            self._wire_budget = 0.0
            return
        self._wire_budget += dt * self.baud / 10.0
        n = min(len(self._wire), int(self._wire_budget))
        self._wire_budget -= n
        for _ in range(n):
            c = self._wire.popleft()
            if c in grbl.REALTIME_BYTES:
                self._realtime(c)
            elif self.booting_until or self.disconnected:
                self.flushed_bytes += 1
            elif len(self.rx) >= self.rx_capacity:
                self.overflows += 1
                self.lost_bytes.append(c)
            else:
                self.rx.append(c)
        if len(self.rx) > self.rx_high_water:
            self.rx_high_water = len(self.rx)

    def _note_empty(self) -> None:
        busy = self.planner.blocks_queued > 0
        if self._was_busy and not busy:
            self.empty_events.append((self.clock_s, self.seq))
        self._was_busy = busy

    # ------------------------------------------------------------------ real-time commands

    def _realtime(self, c: int) -> None:
        r = Realtime(c)
        if r is Realtime.STATUS:
            self._status_requested = True
        elif r is Realtime.SOFT_RESET:
            self._soft_reset()
        elif self.critical or self.booting_until:
            return
        elif r is Realtime.FEED_HOLD:
            if self.state in ("Idle", "Check") and not self.planner.idle:
                self.planner.hold()  # (GRBL ignores a hold while homing)
        elif r is Realtime.CYCLE_START:
            if self.planner.holding:
                self.door = False
                if self.interp.state.spindle:
                    self._emit("[MSG:Restoring spindle]")
                self.planner.resume()
        elif r is Realtime.SAFETY_DOOR:
            if self.state not in ("Alarm", "Check", "Sleep"):
                self.door = True
                self.planner.hold()
        elif r is Realtime.JOG_CANCEL:
            pass  # no jogging in the simulator
        elif r is Realtime.SPINDLE_STOP:
            if self.planner.holding:
                self.spindle_stop = not self.spindle_stop
        elif r is Realtime.FLOOD:
            self.flood = not self.flood
        elif r is Realtime.MIST:
            self.mist = not self.mist
        else:
            self._override(r)

    def _override(self, r: Realtime) -> None:
        f, rp, s = self.feed_ovr, self.rapid_ovr, self.spindle_ovr
        step = {
            Realtime.FEED_PLUS_10: ("f", 10), Realtime.FEED_MINUS_10: ("f", -10),
            Realtime.FEED_PLUS_1: ("f", 1), Realtime.FEED_MINUS_1: ("f", -1),
            Realtime.SPINDLE_PLUS_10: ("s", 10), Realtime.SPINDLE_MINUS_10: ("s", -10),
            Realtime.SPINDLE_PLUS_1: ("s", 1), Realtime.SPINDLE_MINUS_1: ("s", -1),
        }  # fmt: skip
        if r is Realtime.FEED_100:
            f = 100
        elif r is Realtime.SPINDLE_100:
            s = 100
        elif r in (Realtime.RAPID_100, Realtime.RAPID_50, Realtime.RAPID_25):
            rp = {Realtime.RAPID_100: 100, Realtime.RAPID_50: 50, Realtime.RAPID_25: 25}[r]
        elif r in step:
            which, d = step[r]
            if which == "f":
                f = min(200, max(10, f + d))
            else:
                s = min(200, max(10, s + d))
        if (f, rp, s) != (self.feed_ovr, self.rapid_ovr, self.spindle_ovr):
            self.feed_ovr, self.rapid_ovr, self.spindle_ovr = f, rp, s
            self.planner.set_overrides(feed=f, rapid=rp, spindle=s)
            self._ovr_counter = 0

    # ------------------------------------------------------------------ reset, alarms, boot

    def _moving(self) -> bool:
        return self.planner.speed > 0 or self.state == "Home"

    def _soft_reset(self) -> None:
        """0x18: stop at once (laser off), flush buffers, reboot; ALARM:3 when moving."""
        if self.disconnected:
            return
        self.resets += 1
        homing = self.state == "Home"
        moving = self._moving()
        self.planner.reset()
        self.interp.reset(position=self.planner.position)
        self._mirror.clear()
        self._inflight.clear()
        self._current = None
        self.rx.clear()
        self._chars, self._comment, self._overflow = [], "", False
        self.homing_left_s = 0.0
        self.critical = False
        self.door = False
        self.spindle_stop = False
        self.feed_ovr = self.rapid_ovr = self.spindle_ovr = 100
        self.planner.set_overrides(feed=100, rapid=100, spindle=100)
        if homing:
            self._alarm(6, critical=False)
        elif moving:
            self._alarm(3, critical=False)
        elif self.state == "Check":
            self.state = "Idle"
        self._boot()

    def _alarm(self, code: int, *, critical: bool) -> None:
        """Stop everything (laser off) and lock G-code out; ``critical`` waits for a reset."""
        self.planner.reset()
        self.interp.reset(position=self.planner.position)
        self._mirror.clear()
        self._inflight.clear()
        self._current = None
        self.alarms.append(code)
        self.state = "Alarm"
        self._emit(f"ALARM:{code}")
        if critical:
            self.critical = True
            self._emit("[MSG:Reset to continue]")

    def _boot(self, *, first: bool = False) -> None:
        self.booting_until = time.perf_counter() + self.options.boot_ms / 1000.0
        if first and self.settings.get(22, 0):
            self.state = "Alarm"  # homing enabled: power up locked

    def _finish_boot(self) -> None:
        self.booting_until = 0.0
        self._emit(b"")
        self._emit(BANNER)
        if self.state == "Alarm":
            self._emit("[MSG:'$H'|'$X' to unlock]")

    def _finish_homing(self) -> None:
        self.homing_left_s = 0.0
        self.planner.reset(position=(0.0, 0.0, 0.0))
        self.interp.reset(position=(0.0, 0.0, 0.0))
        self.state = "Idle"
        self._reply(None, 0)

    # ------------------------------------------------------------------ motion

    def _advance(self, dt: float) -> None:
        before = self.planner.blocks_queued
        if before == 0 and self._current is None and self.planner.idle:
            return
        self.planner.advance(dt, refill=self._refill)
        self._account()

    def _refill(self) -> None:
        """A planner slot is free: the parser goes on (GRBL parses while the steppers run),
        taking what the RX buffer holds now."""
        self._account()
        if not self.critical and not self.booting_until:
            self._parse(time.perf_counter())

    def _account(self) -> None:
        """Pop finished planner blocks from the mirror; log lines whose blocks all ran."""
        finished = len(self._mirror) - self.planner.blocks_queued
        for _ in range(max(0, finished)):
            line = self._mirror.popleft()
            line.blocks -= 1
        while self._inflight and self._inflight[0].blocks == 0 and not self._inflight[0].items:
            self._log_executed(self._inflight.popleft())

    def _log_executed(self, line: _Line) -> None:
        targets = [it.target for it in line.items_all if hasattr(it, "target")]
        pos = tuple(targets[-1]) if targets else self.planner.position
        ex = Executed(line.seq, line.text, line.laser, line.s, self.clock_s, pos)
        self.executed.append(ex)
        if line.laser:
            bx, by = self.settings.get(130, 0.0), self.settings.get(131, 0.0)
            for it in line.items_all:
                if hasattr(it, "target") and not it.rapid and it.spindle and it.s > 0:
                    x, y = it.target[0], it.target[1]
                    if not (-1e-6 <= x <= bx + 1e-6 and -1e-6 <= y <= by + 1e-6):
                        self.laser_outside_bed.append(ex)
                        break

    def _push_current(self) -> None:
        line = self._current
        if line is None:
            return
        while line.items:
            before = self.planner.blocks_queued
            if not self.planner.push(line.seq, line.items[0]):
                return
            line.items.popleft()
            if self.planner.blocks_queued > before:
                line.blocks += 1
                self._mirror.append(line)
        # every item is in: GRBL answers the line now
        self._current = None
        self._inflight.append(line)
        self._account()
        self._answer(line.seq, 0)

    # ------------------------------------------------------------------ the parser

    def _blocked(self, now: float) -> bool:
        return (
            self._current is not None
            or self._pending_reply is not None
            or self.homing_left_s > 0
            or self.disconnected
        )

    def _answer(self, seq: int | None, code: int) -> None:
        """Queue the reply to a line; with ``slow_ok`` it leaves (and the parser goes on)
        that many real milliseconds later."""
        self._pending_reply = (seq, code, time.perf_counter() + self.options.slow_ok / 1000.0)
        self._flush_reply(time.perf_counter())

    def _parse(self, now: float) -> None:
        """``protocol_main_loop``: read characters until a line blocks (planner full)."""
        self._push_current()
        self._flush_reply(now)
        rx = self.rx
        i = 0
        while i < len(rx) and not self._blocked(now):
            c = rx[i]
            i += 1
            if c in (10, 13):
                text = "".join(self._chars)
                overflow = self._overflow
                self._chars, self._comment, self._overflow = [], "", False
                del rx[:i]
                i = 0
                self._line(text, overflow, now)
                self._flush_reply(now)
                if self.critical or self.booting_until:
                    return
                continue
            ch = chr(c)
            if self._comment:
                if self._comment == "(" and ch == ")":
                    self._comment = ""
            elif c <= 32 or ch == "/":
                pass
            elif ch in "(;":
                self._comment = ch
            elif len(self._chars) >= MAX_LINE:
                self._overflow = True
            else:
                self._chars.append(ch.upper() if "a" <= ch <= "z" else ch)
        del rx[:i]

    def _flush_reply(self, now: float) -> None:
        if self._pending_reply is None or now < self._pending_reply[2]:
            return
        seq, code, _ = self._pending_reply
        self._pending_reply = None
        self._reply(seq, code)

    def _line(self, text: str, overflow: bool, now: float) -> None:
        if overflow:
            self._answer(None, 11)
            return
        if not text:
            self._answer(None, 0)
            return
        if text[0] == "$":
            self.received.append(text)
            code = self._system(text)
            if code >= 0:  # −1: the command answers by itself (homing, $C off)
                self._answer(None, code)
            return
        self.seq += 1
        seq = self.seq
        self.received.append(text)
        opt = self.options
        if seq == opt.disconnect_at:
            log.info("grblsim: cable pulled at line %d", seq)
            self.disconnected = True
            self.rx.clear()
            self._wire.clear()
            self._out_cv.notify_all()
            return
        if seq == opt.alarm_at:
            self._alarm(opt.alarm_code, critical=opt.alarm_code in (1, 2))
            return
        if seq == opt.hold_at:
            self._realtime(Realtime.FEED_HOLD)  # the machine's button: a pin, not the serial
        if seq == opt.door_at:
            self._realtime(Realtime.SAFETY_DOOR)
        if seq == opt.error_at:
            self._answer(seq, opt.error_code)
            return
        if self.state in ("Alarm", "Sleep") or self.homing_left_s > 0:
            self._answer(seq, 9)
            return
        try:
            items = self.interp.execute(text)
        except GrblError as exc:
            self._answer(seq, exc.code)
            return
        if self.state == "Check":
            self._answer(seq, 0)
            return
        line = _Line(seq, text, items)
        self._current = line
        self._push_current()

    # ------------------------------------------------------------------ $ commands

    def _idle_or_alarm(self) -> bool:
        return self.state in ("Idle", "Alarm") and self.planner.idle and not self.planner.holding

    def _system(self, text: str) -> int:  # noqa: C901 (one branch per GRBL command)
        """``system_execute_line``: returns the status code (0 = ok)."""
        cmd = text[1:]
        if cmd == "":
            self._emit(HELP)
            return 0
        if cmd.startswith("J="):
            return 3  # jogging is not simulated
        if cmd in ("$", "G", "C", "X"):
            if cmd == "$":
                if self.planner.blocks_queued or self.planner.holding:
                    return 8
                for k in sorted(self.settings):
                    self._emit(f"${k}={self._fmt_setting(k, self.settings[k])}")
            elif cmd == "G":
                self._emit(self.interp.modal_report())
            elif cmd == "C":
                if self.state == "Check":
                    self._emit("[MSG:Disabled]")
                    self._reply(None, 0)
                    self._soft_reset()
                    return -1
                if self.state != "Idle" or not self.planner.idle:
                    return 8
                self.state = "Check"
                self._emit("[MSG:Enabled]")
            elif cmd == "X":
                if self.state == "Alarm":
                    self._emit("[MSG:Caution: Unlocked]")
                    self.state = "Idle"
            return 0
        if len(cmd) > 1 and cmd[0] in "$GCX":
            return 3
        if not self._idle_or_alarm():
            return 8
        if cmd == "#":
            for i in range(6):
                self._emit(f"[G{54 + i}:{self._fmt3(self.interp.coord_data[i])}]")
            self._emit(f"[G28:{self._fmt3(self.interp.g28)}]")
            self._emit(f"[G30:{self._fmt3(self.interp.g30)}]")
            self._emit(f"[G92:{self._fmt3(self.interp.state.coord_offset)}]")
            self._emit(f"[TLO:{self.interp.state.tlo:.3f}]")
            self._emit("[PRB:0.000,0.000,0.000:0]")
            return 0
        if cmd == "H":
            if not self.settings.get(22, 0):
                return 5
            self.state = "Home"
            x, y, _ = self.planner.position
            rate = max(self.settings.get(25, 500.0), 1.0) / 60.0
            self.homing_left_s = max(abs(x), abs(y)) / rate + 0.05
            return -1  # ok comes when homing is done
        if cmd == "SLP":
            self.state = "Sleep"
            self._emit("[MSG:Sleeping]")
            return 0
        if cmd == "I":
            self._emit(f"[VER:{GRBL_VERSION}.{BUILD_DATE}:]")
            self._emit(f"[OPT:V,{self.machine.planner_blocks - 1},{self.rx_capacity}]")
            return 0
        if cmd.startswith("RST="):
            if cmd[4:] not in ("$", "#", "*"):
                return 3
            if cmd[4:] in ("$", "*"):
                self.settings = dict(self.machine.settings)
            return 0
        if cmd.startswith("N"):
            if cmd == "N":
                self._emit("$N0=")
                self._emit("$N1=")
                return 0
            if cmd[1:2] in ("0", "1") and cmd[2:3] == "=":
                return 0
            return 3
        key, sep, value = cmd.partition("=")
        if not sep or not key.isdigit():
            return 3
        try:
            v = float(value)
        except ValueError:
            return 2
        if v < 0:
            return 4
        k = int(key)
        if k not in self.settings:
            return 3
        self.settings[k] = v
        if k == 32:
            self.interp.laser_mode = bool(v)
        return 0

    @staticmethod
    def _fmt_setting(k: int, v: float) -> str:
        if k in _INT_SETTINGS:
            return str(int(v))
        if k in (30, 31):
            return f"{v:.0f}"
        return f"{v:.3f}"

    @staticmethod
    def _fmt3(values) -> str:
        return ",".join(f"{float(v):.3f}" for v in values)

    # ------------------------------------------------------------------ status

    def state_label(self) -> str:
        if self.booting_until and self.state != "Alarm":
            return "Idle"
        if self.state in ("Alarm", "Check", "Home", "Sleep"):
            return self.state
        if self.door:
            return "Door:0" if self.planner.speed <= 0 else "Door:3"
        return self.planner.state

    def status_report(self) -> StatusReport:
        """What GRBL would report now (``$10`` picks MPos/WPos and Bf)."""
        mask = int(self.settings.get(10, 1))
        label = self.state_label()
        state, _, sub = label.partition(":")
        mpos = self.planner.position
        wco = self.interp.work_offset
        busy = label not in ("Idle", "Alarm", "Sleep")
        show_wco = self._wco_counter <= 0
        show_ovr = self._ovr_counter <= 0
        self._wco_counter = (30 if busy else 10) if show_wco else self._wco_counter - 1
        self._ovr_counter = (20 if busy else 10) if show_ovr else self._ovr_counter - 1
        sp = self.interp.state.spindle
        acc = (
            ("S" if sp == 3 else "C" if sp == 4 else "")
            + ("F" if self.flood else "")
            + ("M" if self.mist else "")
        )
        return StatusReport(
            raw="",
            state=state,
            substate=int(sub) if sub else None,
            mpos=tuple(round(v, 3) for v in mpos) if mask & 1 else None,
            wpos=None
            if mask & 1
            else tuple(round(m - o, 3) for m, o in zip(mpos, wco, strict=True)),
            wco=tuple(round(v, 3) for v in wco) if show_wco else None,
            planner_free=self.planner.blocks_free if mask & 2 else None,
            rx_free=self.rx_capacity - len(self.rx) if mask & 2 else None,
            feed=round(self.planner.speed),
            spindle=round(self.planner.laser_s),
            overrides=(self.feed_ovr, self.rapid_ovr, self.spindle_ovr) if show_ovr else None,
            accessories=(acc or None) if show_ovr else None,
        )


class Serial(SerialBase):
    """pyserial port whose other end is a ``GrblSim`` (see the module docstring)."""

    def __init__(self, *args, **kwargs):
        self.sim: GrblSim | None = None
        super().__init__(*args, **kwargs)

    def open(self) -> None:
        global LAST
        if self.is_open:
            raise SerialException("Port is already open.")
        if self._port is None:
            raise SerialException("Port must be configured before it can be used.")
        options = parse_url(self.port)  # ValueError listing the valid options
        self.sim = GrblSim(options, baud=self._baudrate)
        self.sim.start()
        LAST = self.sim
        self.is_open = True

    def close(self) -> None:
        if self.sim is not None:
            self.sim.stop()
        self.is_open = False

    def _reconfigure_port(self) -> None:
        if self.sim is not None:
            self.sim.baud = int(self._baudrate)

    def from_url(self, url: str) -> SimOptions:
        return parse_url(url)

    @property
    def in_waiting(self) -> int:
        if not self.is_open:
            raise PortNotOpenError()
        return self.sim.out_waiting

    def read(self, size: int = 1) -> bytes:
        if not self.is_open:
            raise PortNotOpenError()
        return self.sim.host_read(size, self._timeout)

    def write(self, data) -> int:
        if not self.is_open:
            raise PortNotOpenError()
        data = to_bytes(data)
        self.sim.host_write(data)
        return len(data)

    def reset_input_buffer(self) -> None:
        if not self.is_open:
            raise PortNotOpenError()
        with self.sim._lock:
            self.sim._out.clear()

    def reset_output_buffer(self) -> None:
        if not self.is_open:
            raise PortNotOpenError()

    @property
    def out_waiting(self) -> int:
        return 0

    def cancel_read(self) -> None:
        pass

    def cancel_write(self) -> None:
        pass

    def _update_break_state(self) -> None:
        pass

    def _update_rts_state(self) -> None:
        pass

    def _update_dtr_state(self) -> None:
        pass

    @property
    def cts(self) -> bool:
        return True

    @property
    def dsr(self) -> bool:
        return True

    @property
    def ri(self) -> bool:
        return False

    @property
    def cd(self) -> bool:
        return True
