"""GRBL 1.1 serial protocol: what the controller says, parsed into frozen values.

No transport here (see ``stream.py`` for the streamer and its reader thread): functions
from one received line of text to a value, the tables of ``error:N`` / ``ALARM:N``
messages, the real-time command bytes, and the classification of the lines a sender has
to treat specially (settings writes sent one at a time).

Every line GRBL sends is one of::

    ok · error:N · ALARM:N · Grbl 1.1h ['$' for help] · <status report> · [MSG:…]
    [GC:…] · [HLP:…] · [VER:…] · [OPT:…] · [G54:…] … [PRB:…] · [echo:…] · $N=V · >line:ok

Only ``ok`` and ``error:N`` answer a line (``Reply.is_response``); everything else is
pushed by the controller and must not pop the character-counting queue.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from enum import IntEnum

#: GRBL 1.1 serial RX buffer, bytes ([OPT:V,15,128])
RX_BUFFER = 128
#: usable planner blocks ([OPT:V,15,128]); the 16th slot is always kept free
PLANNER_BLOCKS = 15

# ----------------------------------------------------------------------------- code tables

ERROR_MESSAGES: dict[int, str] = {
    1: "G-code words consist of a letter and a value; letter was not found",
    2: "numeric value format is not valid or missing an expected value",
    3: "'$' system command was not recognised or supported",
    4: "negative value received for an expected positive value",
    5: "homing cycle is not enabled via settings ($22)",
    6: "minimum step pulse time must be greater than 3 µs",
    7: "EEPROM read failed; reset and restored to default values",
    8: "'$' command cannot be used unless GRBL is Idle",
    9: "G-code locked out during alarm or jog state",
    10: "soft limits cannot be enabled without homing also enabled",
    11: "max characters per line exceeded (79); line was not processed",
    12: "'$' setting value exceeds the maximum step rate supported",
    13: "safety door detected as opened and door state initiated",
    14: "build info or startup line exceeded EEPROM line length limit",
    15: "jog target exceeds machine travel; command ignored",
    16: "jog command with no '=' or contains prohibited G-code",
    17: "laser mode requires PWM output",
    20: "unsupported or invalid G-code command found in block",
    21: "more than one G-code command from the same modal group found in block",
    22: "feed rate has not yet been set or is undefined",
    23: "G-code command in block requires an integer value",
    24: "two G-code commands that both require XYZ axis words were detected in the block",
    25: "a G-code word was repeated in the block",
    26: "a G-code command requires XYZ axis words in the block, but none were detected",
    27: "N line number value is not within the valid range of 1 - 9,999,999",
    28: "a G-code command is missing some required P or L value words",
    29: "GRBL supports six work coordinate systems G54-G59; G59.1-G59.3 are not supported",
    30: "G53 requires either a G0 seek or G1 feed motion mode to be active",
    31: "there are unused axis words in the block and G80 motion mode cancel is active",
    32: "a G2/G3 arc was commanded but there are no XYZ axis words in the selected plane",
    33: "the motion command has an invalid target (impossible arc or probe at current position)",
    34: "a G2/G3 arc traced with the radius definition had a mathematical error",
    35: "a G2/G3 arc traced with the offset definition is missing the IJK offset word",
    36: "there are unused, leftover G-code words that aren't used by any command in the block",
    37: "G43.1 dynamic tool length offset cannot apply an offset to an axis other than Z",
    38: "tool number greater than max supported value",
}

ALARM_MESSAGES: dict[int, str] = {
    1: "hard limit triggered; machine position is likely lost, re-homing is recommended",
    2: "G-code motion target exceeds machine travel (soft limit); position retained",
    3: "reset while in motion; position is likely lost, re-homing is recommended",
    4: "probe fail: the probe is not in the expected initial state",
    5: "probe fail: the probe did not contact the workpiece within the programmed travel",
    6: "homing fail: reset during active homing cycle",
    7: "homing fail: safety door was opened during active homing cycle",
    8: "homing fail: cycle failed to clear limit switch when pulling off",
    9: "homing fail: could not find limit switch within search distance",
    10: "homing fail: could not find the second limit switch of a dual axis",
}

#: alarms after which the machine position cannot be trusted (re-home before cutting)
POSITION_LOST_ALARMS = frozenset({1, 3, 6, 7, 8, 9, 10})


def error_message(code: int) -> str:
    """Text of GRBL's ``error:code`` (an unknown code says so)."""
    return ERROR_MESSAGES.get(int(code), f"unknown GRBL error code {code}")


def alarm_message(code: int) -> str:
    """Text of GRBL's ``ALARM:code``."""
    return ALARM_MESSAGES.get(int(code), f"unknown GRBL alarm code {code}")


# ----------------------------------------------------------------------------- real-time bytes


class Realtime(IntEnum):
    """Real-time command bytes: sent alone, never followed by a newline, never counted."""

    STATUS = 0x3F  # ?
    CYCLE_START = 0x7E  # ~
    FEED_HOLD = 0x21  # !
    SOFT_RESET = 0x18  # ctrl-x
    SAFETY_DOOR = 0x84
    JOG_CANCEL = 0x85
    FEED_100 = 0x90
    FEED_PLUS_10 = 0x91
    FEED_MINUS_10 = 0x92
    FEED_PLUS_1 = 0x93
    FEED_MINUS_1 = 0x94
    RAPID_100 = 0x95
    RAPID_50 = 0x96
    RAPID_25 = 0x97
    SPINDLE_100 = 0x99
    SPINDLE_PLUS_10 = 0x9A
    SPINDLE_MINUS_10 = 0x9B
    SPINDLE_PLUS_1 = 0x9C
    SPINDLE_MINUS_1 = 0x9D
    SPINDLE_STOP = 0x9E  # toggles the spindle stop override, only in Hold
    FLOOD = 0xA0
    MIST = 0xA1

    @property
    def byte(self) -> bytes:
        return bytes([int(self)])


#: every byte GRBL picks out of the serial stream at once
REALTIME_BYTES = frozenset(int(r) for r in Realtime)

#: allowed override ranges, percent (GRBL 1.1 config.h defaults)
FEED_OVERRIDE_RANGE = (10, 200)
SPINDLE_OVERRIDE_RANGE = (10, 200)
RAPID_OVERRIDES = (25, 50, 100)


def override_bytes(kind: str, percent: int) -> bytes:
    """Real-time bytes that set the ``kind`` ∈ {"feed", "spindle", "rapid"} override.

    Feed and spindle start with a reset to 100 % and step by ±10 %, then ±1 %, so the result
    does not depend on the current value.
    """
    percent = int(percent)
    if kind == "rapid":
        table = {100: Realtime.RAPID_100, 50: Realtime.RAPID_50, 25: Realtime.RAPID_25}
        if percent not in table:
            raise ValueError(f"rapid override must be one of 25, 50, 100 %, not {percent}")
        return table[percent].byte
    if kind == "feed":
        lo, hi = FEED_OVERRIDE_RANGE
        reset, p10, m10, p1, m1 = (Realtime.FEED_100, Realtime.FEED_PLUS_10,
                                   Realtime.FEED_MINUS_10, Realtime.FEED_PLUS_1,
                                   Realtime.FEED_MINUS_1)  # fmt: skip
    elif kind == "spindle":
        lo, hi = SPINDLE_OVERRIDE_RANGE
        reset, p10, m10, p1, m1 = (Realtime.SPINDLE_100, Realtime.SPINDLE_PLUS_10,
                                   Realtime.SPINDLE_MINUS_10, Realtime.SPINDLE_PLUS_1,
                                   Realtime.SPINDLE_MINUS_1)  # fmt: skip
    else:
        raise ValueError(f"override kind must be 'feed', 'spindle' or 'rapid', not {kind!r}")
    if not lo <= percent <= hi:
        raise ValueError(f"{kind} override must be within {lo}..{hi} %, not {percent}")
    delta = percent - 100
    tens, ones = divmod(abs(delta), 10)
    out = [reset] + [p10 if delta > 0 else m10] * tens + [p1 if delta > 0 else m1] * ones
    return b"".join(r.byte for r in out)


# ----------------------------------------------------------------------------- replies


@dataclass(frozen=True)
class Reply:
    """Base of every parsed line; ``raw`` is the line as received (without CR/LF)."""

    raw: str

    #: True for the replies that answer one sent line (``ok`` and ``error:N``)
    is_response = False


@dataclass(frozen=True)
class Ok(Reply):
    is_response = True


@dataclass(frozen=True)
class Error(Reply):
    code: int = 0

    is_response = True

    @property
    def message(self) -> str:
        return error_message(self.code)


@dataclass(frozen=True)
class Alarm(Reply):
    code: int = 0

    @property
    def message(self) -> str:
        return alarm_message(self.code)

    @property
    def position_lost(self) -> bool:
        return self.code in POSITION_LOST_ALARMS


@dataclass(frozen=True)
class Banner(Reply):
    """``Grbl 1.1h ['$' for help]``: the controller has (re)started; its buffers are empty."""

    version: str = ""


@dataclass(frozen=True)
class Message(Reply):
    """``[MSG:text]`` feedback (e.g. ``Caution: Unlocked``, ``'$H'|'$X' to unlock``)."""

    text: str = ""


@dataclass(frozen=True)
class GcodeState(Reply):
    """``[GC:G0 G54 G17 G21 G90 G94 M5 M9 T0 F0 S0]``: the parser's modal state (``$G``)."""

    words: tuple[str, ...] = ()

    def word(self, letter: str) -> str | None:
        """The word starting with ``letter`` (``F``, ``S``, ``T``), or None."""
        for w in self.words:
            if w[:1] == letter:
                return w
        return None

    @property
    def feed(self) -> float | None:
        w = self.word("F")
        return float(w[1:]) if w else None

    @property
    def spindle(self) -> float | None:
        w = self.word("S")
        return float(w[1:]) if w else None


@dataclass(frozen=True)
class Feedback(Reply):
    """Any other ``[KEY:value]`` line: VER, OPT, HLP, G54…G59, G28, G30, G92, TLO, PRB, echo."""

    key: str = ""
    value: str = ""


@dataclass(frozen=True)
class Setting(Reply):
    """``$N=V`` (one line of the ``$$`` listing)."""

    number: int = 0
    value: float = 0.0


@dataclass(frozen=True)
class StartupLine(Reply):
    """``>G21G90:ok`` (or ``>…:error:N``): a stored startup line was run after reset."""

    line: str = ""
    ok: bool = True
    code: int | None = None


@dataclass(frozen=True)
class Unknown(Reply):
    """A line that is none of the above (noise on the line, a non-GRBL firmware)."""


STATES = ("Idle", "Run", "Hold", "Jog", "Alarm", "Door", "Check", "Home", "Sleep")
PIN_LETTERS = "XYZPDHRS"
ACCESSORY_LETTERS = "SCFM"


@dataclass(frozen=True)
class StatusReport(Reply):
    """A ``<…>`` real-time status report; fields are None when GRBL did not include them.

    state : one of ``STATES``; substate : 0/1 for Hold, 0–3 for Door
    mpos, wpos, wco : (x, y, z) mm; GRBL sends MPos or WPos ($10) and WCO now and then
    planner_free : free planner blocks (``Bf:`` first number); rx_free : free RX bytes
    line : ``Ln:`` line number; feed : actual feed mm/min; spindle : actual S
    overrides : (feed %, rapid %, spindle %); pins : ``Pn:`` letters; accessories : ``A:``
    """

    state: str = "Idle"
    substate: int | None = None
    mpos: tuple[float, ...] | None = None
    wpos: tuple[float, ...] | None = None
    wco: tuple[float, ...] | None = None
    planner_free: int | None = None
    rx_free: int | None = None
    line: int | None = None
    feed: float | None = None
    spindle: float | None = None
    overrides: tuple[int, int, int] | None = None
    pins: str | None = None
    accessories: str | None = None

    @property
    def label(self) -> str:
        """``Hold:0`` style state label."""
        return self.state if self.substate is None else f"{self.state}:{self.substate}"

    def machine_position(self, wco: tuple[float, ...] | None = None) -> tuple[float, ...] | None:
        """MPos, from WPos + WCO when GRBL reported WPos (``wco`` from an earlier report)."""
        if self.mpos is not None:
            return self.mpos
        offset = self.wco or wco
        if self.wpos is None or offset is None:
            return None
        return tuple(p + o for p, o in zip(self.wpos, offset, strict=False))

    def work_position(self, wco: tuple[float, ...] | None = None) -> tuple[float, ...] | None:
        """WPos = MPos − WCO (``wco`` from an earlier report when this one has none)."""
        if self.wpos is not None:
            return self.wpos
        offset = self.wco or wco
        if self.mpos is None or offset is None:
            return None
        return tuple(p - o for p, o in zip(self.mpos, offset, strict=False))


_INT = re.compile(r"[+-]?\d+")
_BANNER = re.compile(r"^Grbl\s+(\S+)")


class ProtocolError(ValueError):
    """A status report field that cannot be parsed (raised by ``parse_status``)."""


def _floats(text: str, field: str) -> tuple[float, ...]:
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        raise ProtocolError(f"status field {field}:{text} is not a list of numbers") from None
    if not all(math.isfinite(v) for v in values):
        raise ProtocolError(f"status field {field}:{text} is not finite")
    return values


def _ints(text: str, field: str, n: int) -> tuple[int, ...]:
    parts = text.split(",")
    if len(parts) != n or not all(_INT.fullmatch(p) for p in parts):
        raise ProtocolError(f"status field {field}:{text} must be {n} integers")
    return tuple(int(p) for p in parts)


def parse_status(text: str) -> StatusReport:
    """Parse one ``<State|Field:value|…>`` report (order-independent, unknown fields ignored).

    Raises ``ProtocolError`` for a malformed report: a reader should log it and go on.
    """
    raw = text.strip()
    if not (raw.startswith("<") and raw.endswith(">")):
        raise ProtocolError(f"status report must be <…>, got {raw!r}")
    fields = raw[1:-1].split("|")
    state, _, sub = fields[0].partition(":")
    if state not in STATES:
        raise ProtocolError(f"unknown GRBL state {state!r} in {raw!r}")
    kw: dict = {"state": state}
    if sub:
        if not sub.isdigit():
            raise ProtocolError(f"bad substate {sub!r} in {raw!r}")
        kw["substate"] = int(sub)
    for f in fields[1:]:
        key, sep, value = f.partition(":")
        if not sep:
            raise ProtocolError(f"status field {f!r} has no ':' in {raw!r}")
        if key == "MPos":
            kw["mpos"] = _floats(value, key)
        elif key == "WPos":
            kw["wpos"] = _floats(value, key)
        elif key == "WCO":
            kw["wco"] = _floats(value, key)
        elif key == "Bf":
            kw["planner_free"], kw["rx_free"] = _ints(value, key, 2)
        elif key == "Ln":
            kw["line"] = _ints(value, key, 1)[0]
        elif key == "FS":
            values = _floats(value, key)
            if len(values) != 2:
                raise ProtocolError(f"status field FS:{value} must be feed,speed")
            kw["feed"], kw["spindle"] = values
        elif key == "F":
            kw["feed"] = _floats(value, key)[0]
        elif key == "Ov":
            kw["overrides"] = _ints(value, key, 3)
        elif key == "Pn":
            if any(c not in PIN_LETTERS for c in value):
                raise ProtocolError(f"status field Pn:{value} has letters outside {PIN_LETTERS}")
            kw["pins"] = value
        elif key == "A":
            if any(c not in ACCESSORY_LETTERS for c in value):
                raise ProtocolError(f"status field A:{value} has letters outside SCFM")
            kw["accessories"] = value
        # unknown fields (other forks) are ignored on purpose
    return StatusReport(raw=raw, **kw)


def _fmt_axes(values: tuple[float, ...]) -> str:
    return ",".join(f"{v:.3f}" for v in values)


def _fmt_num(v: float) -> str:
    return f"{v:.0f}" if float(v).is_integer() else f"{v:.3f}".rstrip("0").rstrip(".")


def format_status(report: StatusReport) -> str:
    """The ``<…>`` text GRBL would send for ``report`` (GRBL's field order); the simulator uses
    it, and ``parse_status(format_status(r))`` gives back ``r`` up to 3 decimals."""
    parts = [report.label]
    if report.mpos is not None:
        parts.append("MPos:" + _fmt_axes(report.mpos))
    elif report.wpos is not None:
        parts.append("WPos:" + _fmt_axes(report.wpos))
    if report.planner_free is not None and report.rx_free is not None:
        parts.append(f"Bf:{report.planner_free},{report.rx_free}")
    if report.line is not None:
        parts.append(f"Ln:{report.line}")
    if report.feed is not None:
        if report.spindle is not None:
            parts.append(f"FS:{_fmt_num(report.feed)},{_fmt_num(report.spindle)}")
        else:
            parts.append(f"F:{_fmt_num(report.feed)}")
    if report.pins:
        parts.append("Pn:" + report.pins)
    if report.wco is not None:
        parts.append("WCO:" + _fmt_axes(report.wco))
    if report.overrides is not None:
        parts.append("Ov:" + ",".join(str(int(v)) for v in report.overrides))
    if report.accessories:
        parts.append("A:" + report.accessories)
    return "<" + "|".join(parts) + ">"


def parse_line(text: str | bytes) -> Reply:
    """Parse one line received from GRBL (CR/LF stripped or not) into a ``Reply``.

    Never raises: anything unrecognised (including a malformed status report) is ``Unknown``.
    """
    if isinstance(text, bytes | bytearray):
        text = bytes(text).decode("ascii", errors="replace")
    raw = text.strip("\r\n").strip()
    if raw == "ok":
        return Ok(raw)
    if raw.startswith("error:"):
        code = raw[6:]
        if code.isdigit():
            return Error(raw, int(code))
        return Unknown(raw)
    if raw.startswith("ALARM:"):
        code = raw[6:]
        if code.isdigit():
            return Alarm(raw, int(code))
        return Unknown(raw)
    if raw.startswith("<"):
        try:
            return parse_status(raw)
        except ProtocolError:
            return Unknown(raw)
    if raw.startswith("[") and raw.endswith("]") and ":" in raw:
        key, _, value = raw[1:-1].partition(":")
        if key == "MSG":
            return Message(raw, value)
        if key == "GC":
            return GcodeState(raw, tuple(value.split()))
        return Feedback(raw, key, value)
    if raw.startswith("$") and "=" in raw:
        key, _, value = raw[1:].partition("=")
        if key.isdigit():
            try:
                return Setting(raw, int(key), float(value))
            except ValueError:
                return Unknown(raw)
        return Unknown(raw)  # $N0=line (startup line listing) and the like
    if raw.startswith(">") and ":" in raw:
        line, _, result = raw[1:].rpartition(":")
        if result == "ok":
            return StartupLine(raw, line, True, None)
        head, _, tag = line.rpartition(":")
        if tag == "error" and result.isdigit():
            return StartupLine(raw, head, False, int(result))
        return Unknown(raw)
    m = _BANNER.match(raw)
    if m:
        return Banner(raw, m.group(1))
    return Unknown(raw)


def parse_settings(lines) -> dict[int, float]:
    """``$N`` → value from the lines of a ``$$`` listing (strings or parsed replies)."""
    out: dict[int, float] = {}
    for item in lines:
        reply = item if isinstance(item, Reply) else parse_line(item)
        if isinstance(reply, Setting):
            out[reply.number] = reply.value
    return out


# ----------------------------------------------------------------------------- sent lines

_WORD = re.compile(r"([A-Z])([-+]?(?:\d+\.?\d*|\.\d+))")


def is_settings_write(clean: str) -> bool:
    """True for a cleaned line that writes EEPROM or must wait for Idle, so it is sent alone.

    Every ``$`` command (``$x=v``, ``$N…``, ``$RST=``, ``$I=``, ``$H``, ``$X``, ``$C``…): the
    writes stop serial receive on real boards while EEPROM is written, the others need Idle
    (else ``error:8``). G-code that writes EEPROM: ``G10 L2``/``G10 L20``, ``G28.1``, ``G30.1``.
    """
    if clean.startswith("$"):
        return True
    words = _WORD.findall(clean)
    gs = {float(v) for letter, v in words if letter == "G"}
    if 28.1 in gs or 30.1 in gs:
        return True
    if 10.0 in gs:
        ls = {float(v) for letter, v in words if letter == "L"}
        return bool(ls & {2.0, 20.0})
    return False
