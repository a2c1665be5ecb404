"""G-code as GRBL 1.1 reads it: line cleaning, words, validation with GRBL's error codes,
and a modal interpreter that turns lines into planner items (:class:`Move`, :class:`Stop`).

The items are what :mod:`springcam.machine.planner` executes; arcs are cut into chords
exactly as GRBL's ``mc_arc`` does (``$12`` arc tolerance), so one G2/G3 line gives many
``Move`` items.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

#: GRBL 1.1 refuses a line with more significant characters than this (``error:11``)
MAX_LINE = 79


class Move(NamedTuple):
    """One straight planner block to an absolute machine target (immutable).

    target : (x, y, z) mm, machine coordinates
    feed : programmed feed, mm/min (ignored for rapids)
    rapid : G0 (runs at the axis-limited rapid rate; laser off in laser mode)
    spindle : 0 off (M5), 3 constant power (M3), 4 dynamic power (M4)
    s : spindle/laser value of the block (0 for G0 in laser mode, as GRBL plans it)
    """

    target: tuple[float, float, float]
    feed: float
    rapid: bool = False
    spindle: int = 0
    s: float = 0.0


class Stop(NamedTuple):
    """A full stop: GRBL empties its planner before going on (``protocol_buffer_synchronize``).

    reason : "spindle" (M3/M4/M5 change, S change without motion), "coolant" (M8/M9),
             "dwell" (G4), "end" (M2/M30), "pause" (M0: then a feed hold), "sync" (probe,
             zero-length move in M3 laser mode)
    dwell_s : time waited once stopped (G4 P), seconds
    spindle, s : spindle state after the stop
    """

    reason: str
    dwell_s: float = 0.0
    spindle: int = 0
    s: float = 0.0


Item = Move | Stop


# ----------------------------------------------------------------------------- errors

#: GRBL 1.1 ``error:N`` codes the parser answers (see ``/work/shared/GRBL.md``)
ERROR_TEXT: dict[int, str] = {
    1: "G-code words consist of a letter and a value; letter was not found",
    2: "numeric value format is not valid or missing an expected value",
    4: "negative value received for an expected positive value",
    11: f"line has more than {MAX_LINE} characters; shorten it",
    20: "unsupported or invalid G-code command",
    21: "more than one G-code command from the same modal group",
    22: "feed rate has not yet been set or is undefined",
    23: "G-code command requires an integer value",
    24: "two G-code commands that both require axis words",
    25: "repeated G-code word",
    26: "no axis words found in a command that requires them",
    27: "line number value is invalid",
    28: "G-code command is missing a required value word",
    29: "G59.x work coordinate systems are not supported",
    30: "G53 only allowed with G0 and G1 motion modes",
    31: "axis words found in a block with no command or current modal state using them",
    32: "G2/G3 arcs require at least one in-plane axis word",
    33: "motion command target is invalid",
    34: "arc radius value is invalid",
    35: "G2/G3 arcs require at least one in-plane offset word",
    36: "unused value words found in block",
    37: "G43.1 dynamic tool length offset is not assigned to the configured axis",
    38: "tool number greater than max supported value",
}


def grbl_error(code: int, detail: str = ""):
    """A :class:`~springcam.errors.GrblError` with GRBL's text for ``code``."""
    from springcam.errors import GrblError

    text = f"error:{code} ({ERROR_TEXT.get(code, 'unknown error')})"
    return GrblError(code, f"{text}: {detail}" if detail else text)


# ----------------------------------------------------------------------------- lines


def clean_line(raw: str) -> str:
    """The characters GRBL keeps of a line (``protocol.c``).

    Drops ``(…)`` and ``;…`` comments, whitespace and control characters, and the block
    delete ``/``; upper-cases letters. A ``$`` system line keeps its case after ``$``
    handling is the caller's business (it is returned cleaned the same way).
    """
    return _BLANK.sub("", _COMMENT.sub("", raw)).translate(_UPPER)


_COMMENT = re.compile(r"\([^)]*(?:\)|$)|;.*", re.DOTALL)
_BLANK = re.compile(r"[\x00- /\x7f]")
_UPPER = str.maketrans("abcdefghijklmnopqrstuvwxyz", "ABCDEFGHIJKLMNOPQRSTUVWXYZ")


def comments(raw: str) -> list[str]:
    """The comments of a line, ``(…)`` and ``;…``, without their delimiters."""
    found, buf, paren = [], [], False
    for i, c in enumerate(raw):
        if paren:
            if c == ")":
                found.append("".join(buf).strip())
                buf, paren = [], False
            else:
                buf.append(c)
        elif c == "(":
            paren = True
        elif c == ";":
            found.append(raw[i + 1 :].strip())
            break
    if paren:
        found.append("".join(buf).strip())
    return found


def check_length(clean: str) -> None:
    """Raise ``error:11`` when a cleaned line has more than :data:`MAX_LINE` characters."""
    if len(clean) > MAX_LINE:
        raise grbl_error(11, f"{len(clean)} characters")


_DIGITS = "0123456789"


def _read_float(line: str, i: int) -> tuple[float, int] | None:
    """GRBL's ``read_float``: optional sign, digits with at most one '.', ≥ 1 digit."""
    j, n = i, len(line)
    if j < n and line[j] in "+-":
        j += 1
    digits, dot = 0, False
    while j < n:
        c = line[j]
        if c in _DIGITS:
            digits += 1
        elif c == "." and not dot:
            dot = True
        else:
            break
        j += 1
    if digits == 0:
        return None
    return float(line[i:j]), j  # Python reads "1.", ".5", "-.5", "+2" like strtod


def parse_words(clean: str) -> list[tuple[str, float]]:
    """Split a cleaned line into (letter, value) words; ``error:1`` / ``error:2`` on bad text."""
    words, i, n = [], 0, len(clean)
    while i < n:
        letter = clean[i]
        if not ("A" <= letter <= "Z"):
            raise grbl_error(1, f"{letter!r} at {i + 1}")
        got = _read_float(clean, i + 1)
        if got is None:
            raise grbl_error(2, f"after {letter!r} at {i + 1}")
        value, i = got
        words.append((letter, value))
    return words


# ----------------------------------------------------------------------------- interpreter

MM_PER_INCH = 25.4
#: GRBL's N_ARC_CORRECTION and ARC_ANGULAR_TRAVEL_EPSILON (config.h)
N_ARC_CORRECTION = 12
ARC_ANGULAR_TRAVEL_EPSILON = 5e-7
MAX_LINE_NUMBER = 10_000_000
MAX_TOOL_NUMBER = 255
N_COORDINATE_SYSTEM = 6

# modal groups of gcode.c
_G0, _G1, _G2, _G3, _G4, _G5, _G6, _G7, _G8, _G12, _G13 = range(11)
_M4, _M7, _M8 = 20, 21, 22
# non-modal commands
_NM_NONE, _NM_DWELL, _NM_G10, _NM_G28, _NM_G28_1, _NM_G30, _NM_G30_1 = 0, 4, 10, 28, 38, 30, 40
_NM_G53, _NM_G92, _NM_G92_1 = 53, 92, 102
# motion modes (G38.x as 140 + x)
_SEEK, _LINEAR, _CW, _CCW, _NONE = 0, 1, 2, 3, 80
_AXIS_NONE, _AXIS_NON_MODAL, _AXIS_MOTION, _AXIS_TLO = 0, 1, 2, 3


def arc_segments(angular_travel: float, radius: float, tolerance: float) -> int:
    """Chord count of an arc in GRBL (``mc_arc``): ⌊|½·angle·r| / √(tol·(2r − tol))⌋."""
    den = math.sqrt(max(tolerance * (2.0 * radius - tolerance), 0.0))
    if den <= 0:
        return 0
    return min(int(math.floor(abs(0.5 * angular_travel * radius) / den)), 65535)


def arc_points(position, target, offset, radius, *, clockwise, plane=(0, 1, 2), tolerance=0.002):
    """Intermediate chord end points of an arc as ``mc_arc`` computes them (in float64).

    position, target : (3,) mm · offset : (3,) centre − position · plane : (axis_0, axis_1,
    axis_linear). Returns (k, 3) points before the target (k = segments − 1, maybe 0).
    """
    a0, a1, al = plane
    pos = [float(v) for v in position]
    center0, center1 = pos[a0] + offset[a0], pos[a1] + offset[a1]
    r0, r1 = -offset[a0], -offset[a1]
    rt0, rt1 = target[a0] - center0, target[a1] - center1
    angular = math.atan2(r0 * rt1 - r1 * rt0, r0 * rt0 + r1 * rt1)
    if clockwise:
        if angular >= -ARC_ANGULAR_TRAVEL_EPSILON:
            angular -= 2 * math.pi
    elif angular <= ARC_ANGULAR_TRAVEL_EPSILON:
        angular += 2 * math.pi
    segments = arc_segments(angular, radius, tolerance)
    if segments <= 1:
        return np.zeros((0, 3))
    theta = angular / segments
    linear = (target[al] - pos[al]) / segments
    cos_t = 2.0 - theta * theta
    sin_t = theta * 0.16666667 * (cos_t + 4.0)
    cos_t *= 0.5
    # every N_ARC_CORRECTION + 1 segments the radius vector is recomputed exactly; in
    # between it is rotated by the small-angle matrix — the same float operations as the
    # firmware's loop, run for all correction groups at once
    period = N_ARC_CORRECTION + 1
    idx = np.arange(1, segments)
    base = np.arange(0, segments, period)
    c, sn = np.cos(base * theta), np.sin(base * theta)
    b0 = -offset[a0] * c + offset[a1] * sn
    b1 = -offset[a0] * sn - offset[a1] * c
    b0[0], b1[0] = r0, r1
    rot = np.empty((period, base.size, 2))
    rot[0, :, 0], rot[0, :, 1] = b0, b1
    q0, q1 = b0, b1
    for k in range(1, period):
        q0, q1 = q0 * cos_t - q1 * sin_t, q0 * sin_t + q1 * cos_t
        rot[k, :, 0], rot[k, :, 1] = q0, q1
    r = rot[idx % period, idx // period]
    pts = np.empty((segments - 1, 3))
    pts[:, a0] = center0 + r[:, 0]
    pts[:, a1] = center1 + r[:, 1]
    pts[:, al] = pos[al] + np.cumsum(np.full(segments - 1, linear))
    return pts


@dataclass
class _State:
    motion: int = _SEEK
    plane: int = 0
    distance: int = 0  # 0 absolute, 1 incremental
    feed_mode: int = 0  # 0 G94, 1 G93
    units: int = 0  # 0 mm, 1 inch
    coord_select: int = 0
    spindle: int = 0
    coolant: int = 0  # bit 0 flood, bit 1 mist
    tool_length: int = 0
    feed: float = 0.0
    s: float = 0.0
    tool: int = 0
    line_number: int = 0
    position: list = None  # machine mm
    coord_system: list = None  # active work offset (G54…)
    coord_offset: list = None  # G92
    tlo: float = 0.0

    def copy(self) -> _State:
        new = _State.__new__(_State)
        new.__dict__.update(self.__dict__)
        new.position = list(self.position)
        new.coord_system = list(self.coord_system)
        new.coord_offset = list(self.coord_offset)
        return new


_PLANES = {0: (0, 1, 2), 1: (2, 0, 1), 2: (1, 2, 0)}
_AXIS = {"X": 0, "Y": 1, "Z": 2}
_VALUE_WORDS = set("FIJKLNPRSTXYZ")


class Interpreter:
    """GRBL 1.1's G-code parser (``gcode.c``): validates a line, updates the modal state and
    returns what it would queue. A bad line raises :class:`~springcam.errors.GrblError`
    with GRBL's code and leaves the state unchanged, as GRBL drops the line.

    Parameters
    ----------
    machine : a :class:`~springcam.params.Machine` (``$12`` arc tolerance, ``$32`` laser
              mode); None for GRBL defaults with laser mode on.
    """

    def __init__(self, machine=None):
        settings = machine.settings if machine is not None else {}
        self.arc_tolerance = float(settings.get(12, 0.002))
        self.laser_mode = bool(settings.get(32, 1))
        self.reset()

    def reset(self, position=(0.0, 0.0, 0.0)) -> None:
        """Power-up / soft-reset state: G0 G54 G17 G21 G90 G94 M5 M9, F and S zero."""
        self.coord_data = [[0.0, 0.0, 0.0] for _ in range(N_COORDINATE_SYSTEM)]
        self.g28 = [0.0, 0.0, 0.0]
        self.g30 = [0.0, 0.0, 0.0]
        self.state = _State(position=[float(v) for v in position], coord_system=[0.0] * 3,
                            coord_offset=[0.0] * 3)  # fmt: skip

    def sync_position(self, position) -> None:
        """Set the parser position (machine mm), as GRBL does after a reset or a hold."""
        self.state.position = [float(v) for v in position]

    @property
    def position(self) -> tuple[float, float, float]:
        """Parser position (the end of everything queued), machine mm."""
        return tuple(self.state.position)

    @property
    def work_offset(self) -> tuple[float, float, float]:
        """WCO = G54… offset + G92 offset + tool length offset (WPos = MPos − WCO)."""
        st = self.state
        wco = [st.coord_system[i] + st.coord_offset[i] for i in range(3)]
        wco[2] += st.tlo
        return tuple(wco)

    def modal_report(self) -> str:
        """The ``[GC:…]`` report (``$G``)."""
        st = self.state
        motion = {0: "G0", 1: "G1", 2: "G2", 3: "G3", 80: "G80"}.get(
            st.motion, f"G38.{st.motion - 140}"
        )
        parts = [motion, f"G{54 + st.coord_select}", f"G{17 + st.plane}", "G20" if st.units else "G21",
                 "G91" if st.distance else "G90", "G93" if st.feed_mode else "G94",
                 {0: "M5", 3: "M3", 4: "M4"}[st.spindle]]  # fmt: skip
        parts += (["M7"] if st.coolant & 2 else []) + (["M8"] if st.coolant & 1 else [])
        parts += ["M9"] if not st.coolant else []
        parts += [f"T{st.tool}", f"F{st.feed:g}", f"S{st.s:g}"]
        return "[GC:" + " ".join(parts) + "]"

    # ------------------------------------------------------------------ one line
    def execute(self, line: str) -> list[Item]:
        """Validate and execute one line; return its planner items (maybe none).

        Raises GrblError(code) for a line GRBL answers with ``error:code``.
        """
        clean = clean_line(line)
        check_length(clean)
        if not clean:
            return []
        if clean[0] == "$":
            raise grbl_error(20, "system ($) commands are not G-code")
        return self._execute(parse_words(clean))

    def _execute(self, words: list[tuple[str, float]]) -> list[Item]:  # noqa: C901
        st = self.state
        modal = {"motion": st.motion, "plane": st.plane, "distance": st.distance,
                 "feed_mode": st.feed_mode, "units": st.units, "coord_select": st.coord_select,
                 "spindle": st.spindle, "coolant": st.coolant, "tool_length": st.tool_length,
                 "flow": 0}  # fmt: skip
        axis_command = _AXIS_NONE
        non_modal = _NM_NONE
        command_words: set[int] = set()
        values: dict[str, float] = {}
        axis_words = 0
        ijk_words = 0
        xyz = [0.0, 0.0, 0.0]
        ijk = [0.0, 0.0, 0.0]
        for letter, value in words:
            int_value = int(math.trunc(value))
            mantissa = int(round(100 * (value - int_value)))
            if letter == "G":
                if int_value in (10, 28, 30, 92):
                    if mantissa == 0:
                        if axis_command:
                            raise grbl_error(24, f"G{value:g}")
                        axis_command = _AXIS_NON_MODAL
                if int_value in (4, 53, 10, 28, 30, 92):
                    group = _G0
                    non_modal = int_value
                    if int_value in (28, 30, 92):
                        if mantissa not in (0, 10):
                            raise grbl_error(20, f"G{value:g}")
                        non_modal += mantissa
                        mantissa = 0
                elif int_value in (0, 1, 2, 3, 38, 80):
                    if int_value != 80:
                        if axis_command:
                            raise grbl_error(24, f"G{value:g}")
                        axis_command = _AXIS_MOTION
                    group = _G1
                    modal["motion"] = int_value
                    if int_value == 38:
                        if mantissa not in (20, 30, 40, 50):
                            raise grbl_error(20, f"G{value:g}")
                        modal["motion"] = 140 + mantissa // 10
                        mantissa = 0
                elif int_value in (17, 18, 19):
                    group = _G2
                    modal["plane"] = int_value - 17
                elif int_value in (90, 91):
                    if mantissa == 0:
                        group = _G3
                        modal["distance"] = int_value - 90
                    else:
                        group = _G4
                        if mantissa != 10 or int_value == 90:
                            raise grbl_error(20, f"G{value:g} (only G91.1)")
                        mantissa = 0
                elif int_value in (93, 94):
                    group = _G5
                    modal["feed_mode"] = 94 - int_value
                elif int_value in (20, 21):
                    group = _G6
                    modal["units"] = 21 - int_value
                elif int_value == 40:
                    group = _G7
                elif int_value in (43, 49):
                    group = _G8
                    if axis_command:
                        raise grbl_error(24, f"G{value:g}")
                    axis_command = _AXIS_TLO
                    if int_value == 49:
                        modal["tool_length"] = 0
                    elif mantissa == 10:
                        modal["tool_length"] = 1
                    else:
                        raise grbl_error(20, f"G{value:g} (only G43.1)")
                    mantissa = 0
                elif 54 <= int_value <= 59:
                    group = _G12
                    modal["coord_select"] = int_value - 54
                elif int_value == 61:
                    group = _G13
                    if mantissa != 0:
                        raise grbl_error(20, f"G{value:g}")
                else:
                    raise grbl_error(20, f"G{value:g}")
                if mantissa > 0:
                    raise grbl_error(23, f"G{value:g}")
                if group in command_words:
                    raise grbl_error(21, f"G{value:g}")
                command_words.add(group)
            elif letter == "M":
                if mantissa > 0:
                    raise grbl_error(23, f"M{value:g}")
                if int_value in (0, 1, 2, 30):
                    group = _M4
                    if int_value == 0:
                        modal["flow"] = 3  # paused
                    elif int_value != 1:
                        modal["flow"] = int_value
                elif int_value in (3, 4, 5):
                    group = _M7
                    modal["spindle"] = 0 if int_value == 5 else int_value
                elif int_value in (8, 9):
                    group = _M8
                    modal["coolant"] = (modal["coolant"] | 1) if int_value == 8 else 0
                else:
                    raise grbl_error(20, f"M{value:g}")
                if group in command_words:
                    raise grbl_error(21, f"M{value:g}")
                command_words.add(group)
            else:
                if letter not in _VALUE_WORDS:
                    raise grbl_error(20, f"word {letter}")
                if letter == "T" and value > MAX_TOOL_NUMBER:
                    raise grbl_error(38, f"T{value:g}")
                if letter in values:
                    raise grbl_error(25, f"{letter}")
                if letter in "FNPTS" and value < 0:
                    raise grbl_error(4, f"{letter}{value:g}")
                if letter in _AXIS:
                    axis_words |= 1 << _AXIS[letter]
                    xyz[_AXIS[letter]] = value
                elif letter in "IJK":
                    ijk_words |= 1 << "IJK".index(letter)
                    ijk["IJK".index(letter)] = value
                values[letter] = value

        # ---- STEP 3: error checks and conversions
        if axis_words and not axis_command:
            axis_command = _AXIS_MOTION
        if "N" in values and values["N"] > MAX_LINE_NUMBER:
            raise grbl_error(27, f"N{values['N']:g}")
        inch = modal["units"] == 1
        f = values.get("F", 0.0)
        if modal["feed_mode"] == 1:  # G93
            if axis_command == _AXIS_MOTION and modal["motion"] not in (_NONE, _SEEK):
                if "F" not in values:
                    raise grbl_error(22, "G93 needs F on every motion line")
        elif st.feed_mode == 0:
            if "F" in values:
                f = f * MM_PER_INCH if inch else f
            else:
                f = st.feed
        s_value = values.get("S", st.s)
        used = {"N", "F", "S", "T"}
        if non_modal == _NM_DWELL:
            if "P" not in values:
                raise grbl_error(28, "G4 needs P")
            used.add("P")
        a0, a1, al = _PLANES[modal["plane"]]
        if inch:
            xyz = [v * MM_PER_INCH if axis_words & (1 << i) else v for i, v in enumerate(xyz)]
        if axis_command == _AXIS_TLO and modal["tool_length"] == 1:
            if axis_words ^ (1 << 2):
                raise grbl_error(37, "G43.1 takes Z only")
        coord_system = list(st.coord_system)
        if _G12 in command_words and modal["coord_select"] != st.coord_select:
            coord_system = list(self.coord_data[modal["coord_select"]])
        coord_write = None
        target = list(xyz)
        g92_new = None
        home = None
        if non_modal == _NM_G10:
            if not axis_words:
                raise grbl_error(26, "G10 needs axis words")
            if "P" not in values and "L" not in values:
                raise grbl_error(28, "G10 needs L and P")
            p = int(math.trunc(values.get("P", 0.0)))
            if p > N_COORDINATE_SYSTEM:
                raise grbl_error(29, f"P{p}")
            L = int(math.trunc(values.get("L", 0.0)))
            if L != 20:
                if L == 2:
                    if "R" in values:
                        raise grbl_error(20, "G10 L2 R")
                else:
                    raise grbl_error(20, f"G10 L{L}")
            used |= {"L", "P"}
            index = p - 1 if p > 0 else modal["coord_select"]
            data = list(self.coord_data[index])
            for i in range(3):
                if axis_words & (1 << i):
                    if L == 20:
                        data[i] = st.position[i] - st.coord_offset[i] - xyz[i]
                        if i == 2:
                            data[i] -= st.tlo
                    else:
                        data[i] = xyz[i]
            coord_write = (index, data)
        elif non_modal == _NM_G92:
            if not axis_words:
                raise grbl_error(26, "G92 needs axis words")
            g92_new = list(st.coord_offset)
            for i in range(3):
                if axis_words & (1 << i):
                    g92_new[i] = (
                        st.position[i] - coord_system[i] - xyz[i] - (st.tlo if i == 2 else 0.0)
                    )
        else:
            if axis_command != _AXIS_TLO and axis_words:
                for i in range(3):
                    if not axis_words & (1 << i):
                        target[i] = st.position[i]
                    elif non_modal != _NM_G53:
                        if modal["distance"] == 0:
                            target[i] += coord_system[i] + st.coord_offset[i]
                            if i == 2:
                                target[i] += st.tlo
                        else:
                            target[i] += st.position[i]
            elif axis_command != _AXIS_TLO:
                target = list(st.position)
            if non_modal in (_NM_G28, _NM_G30):
                home = list(self.g28 if non_modal == _NM_G28 else self.g30)
                if axis_words:
                    for i in range(3):
                        if not axis_words & (1 << i):
                            home[i] = st.position[i]
                else:
                    axis_command = _AXIS_NONE
            elif non_modal == _NM_G53:
                if modal["motion"] not in (_SEEK, _LINEAR):
                    raise grbl_error(30, "G53 needs G0 or G1")

        arc = None
        motion = modal["motion"]
        if motion == _NONE:
            if axis_words:
                raise grbl_error(31, "G80 with axis words")
        elif axis_command == _AXIS_MOTION:
            if motion == _SEEK:
                if not axis_words:
                    axis_command = _AXIS_NONE
            else:
                if f == 0.0:
                    raise grbl_error(22, "set F first")
                if motion == _LINEAR:
                    if not axis_words:
                        axis_command = _AXIS_NONE
                elif motion in (_CW, _CCW):
                    if not axis_words:
                        raise grbl_error(26, "arc without axis words")
                    if not axis_words & ((1 << a0) | (1 << a1)):
                        raise grbl_error(32, "arc without in-plane axis words")
                    x = target[a0] - st.position[a0]
                    y = target[a1] - st.position[a1]
                    if "R" in values:
                        used.add("R")
                        if all(abs(target[i] - st.position[i]) == 0.0 for i in range(3)):
                            raise grbl_error(33, "R arc ends where it starts")
                        r = values["R"] * (MM_PER_INCH if inch else 1.0)
                        h = 4.0 * r * r - x * x - y * y
                        if h < 0:
                            raise grbl_error(34, f"R{r:g} too small for the chord")
                        h = -math.sqrt(h) / math.hypot(x, y)
                        if motion == _CCW:
                            h = -h
                        if r < 0:
                            h, r = -h, -r
                        ijk = [0.0, 0.0, 0.0]
                        ijk[a0] = 0.5 * (x - y * h)
                        ijk[a1] = 0.5 * (y + x * h)
                        radius = r
                    else:
                        if not ijk_words & ((1 << a0) | (1 << a1)):
                            raise grbl_error(35, "arc without I/J/K in plane")
                        used |= {"I", "J", "K"}
                        if inch:
                            ijk = [
                                v * MM_PER_INCH if ijk_words & (1 << i) else v
                                for i, v in enumerate(ijk)
                            ]
                        tx, ty = x - ijk[a0], y - ijk[a1]
                        target_r = math.hypot(tx, ty)
                        radius = math.hypot(ijk[a0], ijk[a1])
                        delta_r = abs(target_r - radius)
                        if delta_r > 0.005 and (delta_r > 0.5 or delta_r > 0.001 * radius):
                            raise grbl_error(33, f"arc end off the circle by {delta_r:.4f} mm")
                    arc = (list(ijk), radius, motion == _CW)
                else:  # G38.x probe
                    if not axis_words:
                        raise grbl_error(26, "probe without axis words")
                    if target == st.position:
                        raise grbl_error(33, "probe target is the current position")
        if axis_command:
            used |= {"X", "Y", "Z"}
        unused = set(values) - used
        if unused:
            raise grbl_error(36, "".join(sorted(unused)))

        # ---- STEP 4: execute (state changes only from here on)
        items: list[Item] = []
        new = st.copy()
        laser = self.laser_mode
        laser_disable = laser and motion not in (_LINEAR, _CW, _CCW)
        is_motion = bool(axis_words) and axis_command == _AXIS_MOTION
        force_sync = False
        if laser and not is_motion and st.spindle == 3:
            if st.motion in (_LINEAR, _CW, _CCW):
                force_sync = laser_disable
            else:
                force_sync = not laser_disable
        new.line_number = int(values.get("N", 0))
        new.feed_mode = modal["feed_mode"]
        new.feed = f
        if s_value != st.s or force_sync:
            if st.spindle != 0 and not is_motion:
                items.append(
                    Stop("spindle", spindle=st.spindle, s=0.0 if laser_disable else s_value)
                )
            new.s = s_value
        block_s = 0.0 if laser_disable else new.s
        new.tool = int(values.get("T", st.tool))
        if modal["spindle"] != st.spindle:
            items.append(Stop("spindle", spindle=modal["spindle"], s=block_s))
            new.spindle = modal["spindle"]
        if modal["coolant"] != st.coolant:
            items.append(Stop("coolant", spindle=new.spindle, s=block_s))
            new.coolant = modal["coolant"]
        if non_modal == _NM_DWELL:
            items.append(Stop("dwell", dwell_s=values["P"], spindle=new.spindle, s=block_s))
        new.plane, new.units = modal["plane"], modal["units"]
        if axis_command == _AXIS_TLO:
            new.tool_length = modal["tool_length"]
            new.tlo = xyz[2] if new.tool_length == 1 else 0.0
        if modal["coord_select"] != st.coord_select:
            new.coord_select = modal["coord_select"]
            new.coord_system = coord_system
        new.distance = modal["distance"]
        spindle = new.spindle

        def move(tgt, rapid, feed=None):
            fr = float(new.feed if feed is None else feed)
            items.append(
                Move((float(tgt[0]), float(tgt[1]), float(tgt[2])), fr, rapid, spindle, block_s)
            )

        if coord_write is not None:
            index, data = coord_write
            self.coord_data[index] = data
            if new.coord_select == index:
                new.coord_system = list(data)
        elif non_modal in (_NM_G28, _NM_G30):
            if axis_command:
                move(target, True)
            move(home, True)
            new.position = list(home)
        elif non_modal == _NM_G28_1:
            self.g28 = list(st.position)
        elif non_modal == _NM_G30_1:
            self.g30 = list(st.position)
        elif g92_new is not None:
            new.coord_offset = g92_new
        elif non_modal == _NM_G92_1:
            new.coord_offset = [0.0, 0.0, 0.0]
        new.motion = motion
        if motion != _NONE and axis_command == _AXIS_MOTION:
            inverse = new.feed_mode == 1
            if motion == _LINEAR:
                fr = new.feed * math.dist(target, st.position) if inverse else None
                move(target, False, fr)
            elif motion == _SEEK:
                move(target, True)
            elif motion in (_CW, _CCW):
                offset, radius, cw = arc
                pts = arc_points(st.position, target, offset, radius, clockwise=cw,
                                 plane=(a0, a1, al), tolerance=self.arc_tolerance)  # fmt: skip
                fr = new.feed * (len(pts) + 1) if inverse and pts else None
                if inverse and not pts:
                    fr = new.feed * math.dist(target, st.position)
                fr = float(new.feed if fr is None else fr)
                new_move = tuple.__new__  # Move(...) without the keyword-handling wrapper
                items.extend(
                    new_move(Move, (tuple(p), fr, False, spindle, block_s)) for p in pts.tolist()
                )
                move(target, False, fr)
            else:  # probe: GRBL syncs, then moves until contact (simulated: no contact)
                items.append(Stop("sync", spindle=spindle, s=block_s))
                move(target, False)
            new.position = list(target)
        if modal["flow"]:
            if modal["flow"] == 3:
                items.append(Stop("pause", spindle=new.spindle, s=block_s))
            else:
                items.append(Stop("end", spindle=0, s=0.0))
                new.motion, new.plane, new.distance, new.feed_mode = _LINEAR, 0, 0, 0
                new.coord_select = 0
                new.coord_system = list(self.coord_data[0])
                new.spindle, new.coolant = 0, 0
        self.state = new
        return items


# ----------------------------------------------------------------------------- whole files


@dataclass(frozen=True)
class Program:
    """A G-code file read as GRBL would run it.

    items : (line_no, Move | Stop) in order (line_no counts from 1)
    lines : number of lines read · sent_bytes : Σ (cleaned length + 1) of non-empty lines
    sent_through : bytes sent up to and including each line (index line_no − 1): when a
                   line has arrived at GRBL, streamed from the job's start
    operations : line_no → operation label, from ``; operation: NAME`` comments (empty
                 when the file has none)
    errors : (line_no, code, message) of lines GRBL refuses (they are skipped)
    """

    items: tuple
    lines: int
    sent_bytes: int
    operations: dict = field(hash=False)
    errors: tuple = ()
    sent_through: tuple = field(default=(), hash=False)


_OP_PREFIXES = ("operation:", "operation =", "operation=", "op:")


def _operation_label(raw: str) -> str | None:
    for text in comments(raw):
        low = text.lower()
        for prefix in _OP_PREFIXES:
            if low.startswith(prefix):
                label = text[len(prefix) :].strip()
                return label or None
    return None


def interpret(lines, machine=None) -> Program:
    """Run every line through an :class:`Interpreter`; skip (and record) refused lines."""
    from springcam.errors import GrblError

    interp = Interpreter(machine)
    items: list[tuple[int, Item]] = []
    errors: list[tuple[int, int, str]] = []
    ops: dict[int, str] = {}
    label = None
    sent = 0
    through: list[int] = []
    n = 0
    for n, raw in enumerate(lines, 1):
        raw = raw.rstrip("\r\n")
        new_label = _operation_label(raw)
        if new_label is not None:
            label = new_label
        if label is not None:
            ops[n] = label
        clean = clean_line(raw)
        if clean:
            sent += len(clean) + 1
        through.append(sent)
        if clean.startswith("$"):
            continue
        try:
            for item in interp.execute(raw):
                items.append((n, item))
        except GrblError as exc:
            errors.append((n, exc.code, str(exc)))
    if ops:
        for i in range(1, n + 1):
            ops.setdefault(i, "job")
    return Program(tuple(items), n, sent, ops, tuple(errors), tuple(through))
