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
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol, runtime_checkable

from springcam.errors import GrblAlarm, GrblError, InputError, MachineError
from springcam.machine import grbl
from springcam.machine.grbl import (
    PLANNER_BLOCKS,
    Alarm,
    Banner,
    Realtime,
    Reply,
    StatusReport,
    Unknown,
)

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
        self.bytes_written = 0
        self.unknown_lines = 0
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
                log.warning("connection lost: %s", exc)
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
                log.warning("GRBL %s: %s", reply.raw, reply.message)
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
                    log.info("GRBL: %s", reply.raw)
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
        if self.wait_banner(0, banner_timeout):
            # GRBL may still print [MSG:…] after the banner; it is ready to read now
            return
        self._raise_if_lost()
        if self.request_status(status_timeout) is None:
            self._raise_if_lost()
            raise MachineError(
                "no GRBL answered on the port (no banner, no status report); check the port "
                "name, the baud rate (115200) and that the controller is powered"
            )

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
            raise GrblError(reply.code, f"GRBL answered {clean!r} with {reply.raw}: {reply.message}")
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
    bounds_mm : ((xmin, ymin), (xmax, ymax)) of all motion, work coordinates, or None
    burn_bounds_mm : same for moves with the laser on (what ``frame`` traces)
    max_s : largest S used with the laser on
    header : ``; key: value`` comments at the top (``material``, ``sheet``…)
    """

    lines: tuple[JobLine, ...]
    total_lines: int
    bounds_mm: tuple[tuple[float, float], tuple[float, float]] | None
    burn_bounds_mm: tuple[tuple[float, float], tuple[float, float]] | None
    max_s: float
    header: dict[str, str] = field(default_factory=dict)
    source: str = ""
    sha256: str = ""
    start_line: int = 1
    first_motion_out_of_bed: tuple[int, str] | None = None


_HEADER = re.compile(r"^\s*(?:;|\()\s*([A-Za-z][\w \-]*?)\s*:\s*(.*?)\s*\)?\s*$")


def read_header(text: str, *, max_lines: int = 60) -> dict[str, str]:
    """``; key: value`` (or ``(key: value)``) comments of the first lines, keys lower-case."""
    out: dict[str, str] = {}
    for raw in text.splitlines()[:max_lines]:
        m = _HEADER.match(raw)
        if m and m.group(2):
            out.setdefault(m.group(1).strip().lower(), m.group(2).strip())
    return out
