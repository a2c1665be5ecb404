"""Cutting time as GRBL 1.1 plans it: look-ahead planner, trapezoids, full stops.

Two ways in, which agree on the total time (tested):

* :func:`simulate` — a whole job at once (vectorised with numpy), for time estimates;
* :class:`Planner` — the same planner run incrementally in simulated time, for the
  simulated GRBL serial port (``grblsim://``): push blocks while it accepts them, advance
  the clock, read position / speed / laser power / completed line numbers.

Example (the loop of a simulated controller)::

    from springcam.machine.gcode import Interpreter
    from springcam.machine.planner import Planner
    from springcam.params import load_machine

    machine = load_machine("grbl")
    interp, planner = Interpreter(machine), Planner(machine)
    pending = []                              # (line_no, item) not yet accepted

    def refill():                             # called whenever a planner slot frees
        while pending and planner.push(*pending[0]):
            pending.pop(0)                    # ``ok`` for a line once all its items went in

    for n, text in enumerate(["G21 G90", "M4 S800", "G1 X10 F1500", "G2 X20 I5"], 1):
        pending += [(n, item) for item in interp.execute(text)]   # GrblError → error:N
        refill()
        while pending:                        # planner full: hold the ``ok`` back
            planner.advance(0.01, refill=refill)
    while not planner.idle:
        done = planner.advance(0.05, refill=refill)   # line numbers finished (``Ln:``)
    planner.position, planner.speed, planner.laser_s, planner.blocks_queued   # status

``push(line_no, item)`` returns False when GRBL would not take the item yet: the 15 usable
blocks are full, or a :class:`~springcam.machine.gcode.Stop` (M3/M4/M5 change, G4, M2, …)
has not finished (an M0 pause finishes at cycle start, :meth:`Planner.resume`, as GRBL's
parser waits inside the hold before it answers ``ok``) — a Stop is accepted only once the planner has emptied, the ``$1`` idle
delay and the dwell have passed, exactly when GRBL would answer ``ok`` to its line; keep
pushing the same item until it returns True.

The model (GRBL 1.1h ``planner.c``, ``stepper.c``, ``motion_control.c``; see
``/work/shared/GRBL.md``): targets rounded to whole steps; block acceleration and rapid rate
limited per axis; junction speed from ``$11``; a block's exit speed must allow a stop within
the 14 blocks that follow it (16 slots, 15 usable, the block being executed is one of them);
every full stop costs ``$1`` ms; at a job's start the lines arrive one by one at the baud
rate and the stepper's segment buffer takes whole short blocks out of the planner, so the
first blocks may each start from rest (:class:`StartUp`; ``simulate`` knows the line
lengths, ``plan_job`` needs ``sent_through`` for it). Not modelled otherwise: serial
throughput (reported separately as ``serial_s``), AVR parsing time.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field

import numpy as np

from springcam.machine.gcode import Item, Move, Stop

log = logging.getLogger(__name__)

#: GRBL's MINIMUM_FEED_RATE (1 mm/min), mm/s
MINIMUM_FEED_RATE = 1.0 / 60.0
#: GRBL's MINIMUM_JUNCTION_SPEED, mm/s
MINIMUM_JUNCTION_SPEED = 0.0
#: GRBL's SOME_LARGE_VALUE (straight junctions)
SOME_LARGE_VALUE = 1.0e38
#: GRBL's ACCELERATION_TICKS_PER_SECOND: the stepper cuts blocks into segments of 1/100 s
ACCELERATION_TICKS_PER_SECOND = 100.0
DT_SEGMENT = 1.0 / ACCELERATION_TICKS_PER_SECOND
#: GRBL's SEGMENT_BUFFER_SIZE (6): the stepper holds 5 prepared segments ahead of the motors
SEGMENT_BUFFER = 5
#: GRBL's REQ_MM_INCREMENT_SCALAR: a segment is stretched until it holds 1.25 steps
REQ_MM_INCREMENT_SCALAR = 1.25


# ----------------------------------------------------------------------------- limits


@dataclass(frozen=True)
class Limits:
    """What the planner needs from a :class:`~springcam.params.Machine`, in mm and seconds."""

    steps_per_mm: tuple[float, float, float]
    max_rate: tuple[float, float, float]  # mm/s
    accel: tuple[float, float, float]  # mm/s²
    junction_deviation: float  # mm
    idle_delay_s: float  # $1 (0 when $1 = 255: motors never released, no delay)
    usable_blocks: int  # planner slots usable (16 → 15)
    laser_mode: bool
    s_min: float
    s_max: float
    rapid_naive: float  # $110, mm/s (the naive estimate's rapid rate)

    @property
    def lookahead(self) -> int:
        """Blocks following the executing one within which a stop must fit (15 → 14)."""
        return self.usable_blocks - 1


def machine_limits(machine) -> Limits:
    """Planner limits from a machine's ``$N`` settings."""
    s = machine.settings
    idle = s.get(1, 25.0)
    return Limits(
        steps_per_mm=(s[100], s[101], s[102]),
        max_rate=(s[110] / 60.0, s[111] / 60.0, s[112] / 60.0),
        accel=(s[120], s[121], s[122]),
        junction_deviation=s[11],
        idle_delay_s=0.0 if idle >= 255 else idle / 1000.0,
        usable_blocks=max(2, int(machine.planner_blocks) - 1),
        laser_mode=bool(s.get(32, 0)),
        s_min=s.get(31, 0.0),
        s_max=s.get(30, 1000.0),
        rapid_naive=s[110] / 60.0,
    )


@dataclass(frozen=True)
class Overrides:
    """Real-time overrides in percent (GRBL: feed 10–200, rapid 25/50/100, spindle 10–200)."""

    feed: float = 100.0
    rapid: float = 100.0
    spindle: float = 100.0


def _overrides(value) -> Overrides:
    if value is None:
        return Overrides()
    if isinstance(value, Overrides):
        return value
    return Overrides(**dict(value))


def _lround(x):
    """C ``lround`` (half away from zero) on arrays."""
    return np.sign(x) * np.floor(np.abs(x) + 0.5)


def axis_limited(values, unit) -> np.ndarray:
    """GRBL's ``limit_value_by_axis_maximum``: min over moving axes of value_i / |u_i|.

    values : (3,) per-axis limits · unit : (n, 3) unit vectors → (n,)
    """
    u = np.abs(np.atleast_2d(unit))
    with np.errstate(divide="ignore"):
        ratio = np.where(u > 0, np.asarray(values, float)[None, :] / np.where(u > 0, u, 1), np.inf)
    return ratio.min(axis=1)


def junction_speed_sq(prev_unit, unit, accel, deviation) -> np.ndarray:
    """Max junction speed² (mm²/s²) between consecutive unit vectors, GRBL's formula.

    prev_unit, unit : (n, 3) · accel : (3,) mm/s² · deviation : ``$11`` mm → (n,)
    """
    prev_unit, unit = np.atleast_2d(prev_unit), np.atleast_2d(unit)
    cos_theta = -np.einsum("ij,ij->i", prev_unit, unit)
    diff = unit - prev_unit
    norm = np.linalg.norm(diff, axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        junction_unit = diff / np.where(norm > 0, norm, 1)[:, None]
        a_j = axis_limited(accel, junction_unit)
        sin_half = np.sqrt(np.clip(0.5 * (1.0 - cos_theta), 0.0, 1.0))
        v2 = a_j * deviation * sin_half / (1.0 - sin_half)
    v2 = np.maximum(MINIMUM_JUNCTION_SPEED**2, v2)
    v2 = np.where(cos_theta > 0.999999, MINIMUM_JUNCTION_SPEED**2, v2)
    return np.where(cos_theta < -0.999999, SOME_LARGE_VALUE, v2)


def block_times(v0, v1, vn, accel, length) -> np.ndarray:
    """Time (s) of trapezoid/triangle velocity profiles (GRBL's ``st_prep_buffer`` ramps).

    v0, v1 : entry and exit speeds, vn : nominal speed (mm/s), accel : mm/s², length : mm;
    arrays of one shape. An entry above nominal (override reduction) first decelerates.
    """
    v0, v1, vn, a, L = np.broadcast_arrays(
        *(np.asarray(x, float) for x in (v0, v1, vn, accel, length))
    )
    inv2a = 0.5 / a
    # a block that cannot reach its planned exit (only after an override cut) ends faster
    v1 = np.maximum(v1, np.sqrt(np.maximum(v0 * v0 - 2 * a * L, 0.0)))
    v1 = np.minimum(v1, np.sqrt(v0 * v0 + 2 * a * L))
    over = v0 > vn
    d_dec = np.maximum((vn * vn - v1 * v1) * inv2a, 0.0)
    # normal: accelerate (or not) to the peak, cruise, decelerate
    intersect = 0.5 * (L + (v0 * v0 - v1 * v1) * inv2a)
    trapezoid = d_dec < intersect
    # GRBL's intersect_distance is the deceleration distance, measured from the block's end
    d_tri = np.clip(intersect, 0, L)
    vp = np.where(trapezoid, vn, np.sqrt(np.maximum(2 * a * d_tri + v1 * v1, 0)))
    vp = np.maximum(vp, np.maximum(v0, v1))
    d_acc = np.where(trapezoid, np.maximum((vn * vn - v0 * v0) * inv2a, 0.0), L - d_tri)
    d_dec_n = np.where(trapezoid, d_dec, d_tri)
    # override: decelerate from v0 to vn first
    d_first = np.where(over, np.minimum((v0 * v0 - vn * vn) * inv2a, L), d_acc)
    v_first = np.where(over, np.where((v0 * v0 - vn * vn) * inv2a >= L, v1, vn), vp)
    d_last = np.where(over, np.minimum(d_dec, L - d_first), d_dec_n)
    v_cruise = np.where(over, vn, vp)
    d_cruise = np.maximum(L - d_first - d_last, 0.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (
            np.where(d_first > 0, 2 * d_first / (v0 + v_first), 0.0)
            + np.where(d_cruise > 0, d_cruise / v_cruise, 0.0)
            + np.where(d_last > 0, 2 * d_last / (v_cruise + v1), 0.0)
        )
    return t


def entry_speeds_sq(max_entry_sq, accel, length, *, lookahead: int = 14) -> np.ndarray:
    """Entry speed² of every block of a job streamed as fast as GRBL accepts it.

    The planner holds the executing block plus ``lookahead`` more; the last one ends at rest.
    So entry² of block j = min(forward limit from block j−1, reverse limit of blocks
    j … j+lookahead−1 ending at rest). ``max_entry_sq`` must be 0 where the planner starts
    empty (first block, after every full stop).

    max_entry_sq, accel, length : (n,) → (n + 1,) (the last value is the final exit, 0)
    """
    m = np.asarray(max_entry_sq, float)
    n = m.size
    if n == 0:
        return np.zeros(1)
    d = 2.0 * np.asarray(accel, float) * np.asarray(length, float)
    p = np.concatenate([[0.0], np.cumsum(d)])  # p[j] = Σ_{i<j} 2 a_i L_i
    w = max(1, min(int(lookahead), n))  # a window past the job's end changes nothing
    # reverse limit: min over m∈[j, j+w−1] of (M_m + P_m), and P_{j+w} (stop at the end)
    x = np.concatenate([np.minimum(m, SOME_LARGE_VALUE) + p[:-1], np.full(w, p[-1])])
    from numpy.lib.stride_tricks import sliding_window_view

    window = sliding_window_view(x, w)[:n].min(axis=1)
    end = p[np.minimum(np.arange(n) + w, n)]
    reverse = np.minimum(window, end) - p[:-1]
    # forward limit: v_j² = min_{i≤j}(C_i + P_j − P_i)
    v2 = p[:-1] + np.minimum.accumulate(reverse - p[:-1])
    v2 = np.clip(v2, 0.0, None)
    return np.concatenate([v2, [0.0]])


# ----------------------------------------------------------------------------- start-up


def solo_segments(
    length: float, nominal: float, accel: float, steps_per_mm: float, *, limit: int | None = None
) -> list:
    """Durations (s) of the segments GRBL's ``st_prep_buffer`` cuts a block into when the
    block is alone in the planner: from rest to rest, ``DT_SEGMENT`` each, a segment never
    spanning two blocks and stretched to hold ``REQ_MM_INCREMENT_SCALAR`` steps.
    ``limit`` stops after that many segments (a long block: only "many" matters).
    """
    L, vn, a = float(length), float(nominal), float(accel)
    inv2a = 0.5 / a
    # the profile (stepper.c, normal operation, entry = exit = 0)
    intersect = 0.5 * L
    decelerate_after = inv2a * vn * vn
    if decelerate_after < intersect:  # trapezoid
        maximum, accelerate_until = vn, L - decelerate_after
    else:  # triangle
        accelerate_until = decelerate_after = intersect
        maximum = math.sqrt(2.0 * a * intersect)
    ramp, cur, block_mm = "accel", 0.0, L
    req = REQ_MM_INCREMENT_SCALAR / float(steps_per_mm)
    out = []
    while block_mm > 0.0:
        dt_max, dt, tv, mm = DT_SEGMENT, 0.0, DT_SEGMENT, block_mm
        minimum = max(mm - req, 0.0)
        while True:
            if ramp == "accel":
                sv = a * tv
                mm -= tv * (cur + 0.5 * sv)
                if mm < accelerate_until:  # end of the acceleration ramp
                    mm = accelerate_until
                    tv = 2.0 * (block_mm - mm) / (cur + maximum)
                    ramp = "decel" if mm == decelerate_after else "cruise"
                    cur = maximum
                else:
                    cur += sv
            elif ramp == "cruise":
                if mm - maximum * tv < decelerate_after:
                    tv = (mm - decelerate_after) / maximum
                    mm, ramp = decelerate_after, "decel"
                else:
                    mm -= maximum * tv
            else:
                sv = a * tv
                if cur > sv and mm - tv * (cur - 0.5 * sv) > 0.0:
                    mm -= tv * (cur - 0.5 * sv)
                    cur -= sv
                else:  # end of the block
                    tv = 2.0 * mm / cur if cur > 0 else 0.0
                    mm, cur = 0.0, 0.0
            dt += tv
            if mm <= 0.0:
                break
            if dt < dt_max:
                tv = dt_max - dt
            elif mm > minimum:
                dt_max += DT_SEGMENT
                tv = dt_max - dt
            else:
                break
        out.append(dt)
        block_mm = mm
        if limit is not None and len(out) >= limit:
            break
    return out


#: a lone block of this many segments (≥ 0.5 s) is never wholly prepared before the next line
_MANY_SEGMENTS = 50


class StartUp:
    """A job's start as GRBL runs it: lines arrive one by one at the serial line's pace.

    GRBL plans each line as its bytes arrive and starts the cycle as soon as its serial
    buffer runs dry, i.e. with the first block. The stepper prepares up to
    ``SEGMENT_BUFFER`` segments ahead; a block whose segments are all prepared before the
    next line arrives has left the planner (``plan_discard_current_block``), so the next
    block is planned into an empty planner and starts from rest. Short first blocks (0.1 mm
    at 1000 mm/s² is two 10 ms segments) therefore run as separate stops until one is still
    in the planner when its successor arrives; from there on the normal look-ahead plans.
    (After a stop mid-job GRBL's serial buffer is full: the lines are there at once.)

    ``arrive(t, …)`` for each block in order, t in seconds: True when that block must start
    from rest; once it returns False (the start-up is over) it stays False.
    """

    def __init__(self) -> None:
        self.active = True
        self._ends: list[float] = []  # end times of the prepared segments (motors in order)
        self._commit: float | None = None  # when the last block was wholly prepared

    def arrive(self, t: float, length: float, nominal: float, accel: float, spm: float) -> bool:
        if not self.active:
            return False
        alone = self._commit is not None and self._commit < t
        if self._commit is not None and not alone:
            self.active = False  # the previous block is still in the planner: normal plan
            return False
        segs = solo_segments(length, nominal, accel, spm, limit=_MANY_SEGMENTS)
        if len(segs) >= _MANY_SEGMENTS:  # prepared whole only ≥ 0.5 s later: it stays
            self._commit = math.inf
            return alone
        start = max(self._ends[-1], t) if self._ends else t
        ends = self._ends + (start + np.cumsum(segs)).tolist()
        g = len(ends) - 1  # a new segment needs a free slot: the one 5 back has run
        self._commit = max(t, ends[g - SEGMENT_BUFFER]) if g >= SEGMENT_BUFFER else t
        self._ends = ends[-(SEGMENT_BUFFER + 1) :]
        return alone


def start_from_rest(arrival, length, nominal, accel, spm, run_start) -> np.ndarray:
    """(n,) bool: blocks of the job's first run that start from rest (see :class:`StartUp`)."""
    n = len(length)
    out = np.zeros(n, bool)
    s = StartUp()
    for i in range(n):
        if i > 0 and run_start[i]:
            break
        if s.arrive(float(arrival[i]), length[i], nominal[i], accel[i], spm[i]):
            out[i] = True
        elif not s.active:
            break
    return out


# ----------------------------------------------------------------------------- incremental


class _Block:
    """One planner block (GRBL's ``plan_block_t``), speeds in mm/s, lengths in mm."""

    __slots__ = (
        "line", "also", "move", "start", "end", "unit", "total", "mm", "accel", "rapid_rate",
        "programmed", "max_junction2", "max_entry2", "entry2", "spm",
    )  # fmt: skip

    def position(self) -> tuple[float, float, float]:
        done = self.total - self.mm
        return tuple(self.start[i] + self.unit[i] * done for i in range(3))


def _lround1(x: float) -> int:
    """C ``lround``: half away from zero."""
    return int(math.floor(abs(x) + 0.5)) * (1 if x >= 0 else -1)


def _limit1(values, unit) -> float:
    """Scalar :func:`axis_limited`."""
    best = math.inf
    for v, u in zip(values, unit, strict=True):
        if u != 0:
            best = min(best, v / abs(u))
    return best


def _junction1(prev, unit, accel, deviation) -> float:
    """Scalar :func:`junction_speed_sq`."""
    cos_theta = -(prev[0] * unit[0] + prev[1] * unit[1] + prev[2] * unit[2])
    if cos_theta > 0.999999:
        return MINIMUM_JUNCTION_SPEED**2
    if cos_theta < -0.999999:
        return SOME_LARGE_VALUE
    diff = [unit[i] - prev[i] for i in range(3)]
    norm = math.sqrt(diff[0] ** 2 + diff[1] ** 2 + diff[2] ** 2)
    a_j = _limit1(accel, [d / norm for d in diff])
    sin_half = math.sqrt(0.5 * (1.0 - cos_theta))
    return max(MINIMUM_JUNCTION_SPEED**2, a_j * deviation * sin_half / (1.0 - sin_half))


def _profile(
    v0: float, v1: float, vn: float, a: float, L: float
) -> list[tuple[float, float, float]]:
    """Phases (distance, v_start, v_end) of a block's velocity profile from speed v0."""
    if L <= 0:
        return []
    inv2a = 0.5 / a
    v1 = max(v1, math.sqrt(max(v0 * v0 - 2 * a * L, 0.0)))  # cannot slow down enough
    v1 = min(v1, math.sqrt(v0 * v0 + 2 * a * L))
    if v0 > vn:  # override reduction: decelerate to nominal first
        d1 = (v0 * v0 - vn * vn) * inv2a
        if d1 >= L:
            return [(L, v0, v1)]
        d3 = min(max((vn * vn - v1 * v1) * inv2a, 0.0), L - d1)
        return [(d1, v0, vn), (L - d1 - d3, vn, vn), (d3, vn, v1)]
    intersect = 0.5 * (L + (v0 * v0 - v1 * v1) * inv2a)
    d_dec = max((vn * vn - v1 * v1) * inv2a, 0.0)
    if d_dec < intersect:
        d_acc = max((vn * vn - v0 * v0) * inv2a, 0.0)
        return [(d_acc, v0, vn), (max(L - d_acc - d_dec, 0.0), vn, vn), (d_dec, vn, v1)]
    # GRBL's intersect_distance is the deceleration distance, measured from the block's end
    d_dec = min(max(intersect, 0.0), L)
    vp = max(math.sqrt(max(2 * a * d_dec + v1 * v1, 0.0)), v0, v1)
    return [(L - d_dec, v0, vp), (d_dec, vp, v1)]


def _phase_time(d: float, va: float, vb: float) -> float:
    if d <= 0:
        return 0.0
    return 2.0 * d / (va + vb) if va + vb > 0 else math.inf


def _walk(d: float, va: float, vb: float, t: float) -> tuple[float, float]:
    """Distance covered and speed after time t inside a phase (linear speed change)."""
    total = _phase_time(d, va, vb)
    if total <= 0 or t >= total:
        return d, vb
    if va == vb:
        return va * t, va
    acc = (vb * vb - va * va) / (2.0 * d)
    v = va + acc * t
    return min(d, va * t + 0.5 * acc * t * t), v


class Planner:
    """GRBL 1.1's planner and stepper in simulated time (see the module docstring).

    Parameters
    ----------
    machine : :class:`~springcam.params.Machine` (``$N`` settings, planner size)
    overrides : optional :class:`Overrides` or mapping (feed / rapid / spindle %)
    """

    def __init__(self, machine, *, overrides=None):
        self.limits = machine_limits(machine)
        self._ovr = _overrides(overrides)
        self.reset(position=(0.0, 0.0, 0.0))

    # ------------------------------------------------------------------ state
    def reset(self, position=None) -> None:
        """Soft reset: drop every queued block and Stop; the position stays where it is."""
        pos = self.position if position is None else position
        spm = self.limits.steps_per_mm
        self._steps = tuple(_lround1(float(pos[i]) * spm[i]) for i in range(3))
        self._pos = tuple(self._steps[i] / spm[i] for i in range(3))
        self._blocks: list[_Block] = []
        self._planned = 0
        self._prev_unit = (0.0, 0.0, 0.0)
        self._prev_nominal = 0.0
        self._v = 0.0
        self._holding = False
        self._delay_left = 0.0
        self._barrier: list | None = None  # [line, item offered, finished, dwell_left]
        self._barrier_stop: Stop | None = None
        self._pause: tuple | None = None  # (line, item) of an M0 waiting for cycle start
        self._startup = StartUp()
        self._completed: list[int] = []
        self._clock = 0.0
        self._busy = 0.0
        self._stops = 0
        self._feed = 0.0
        self._idle_s = 0.0
        self._spindle = 0

    @property
    def position(self) -> tuple[float, float, float]:
        """Current machine position, mm (``MPos``)."""
        if self._blocks:
            return self._blocks[0].position()
        return self._pos

    @property
    def speed(self) -> float:
        """Current speed along the path, mm/min (``FS`` feed)."""
        return self._v * 60.0

    @property
    def feed(self) -> float:
        """Programmed feed of the executing block (or the last one), mm/min."""
        if self._blocks and not self._blocks[0].move.rapid:
            return self._blocks[0].move.feed
        return self._feed

    @property
    def laser_s(self) -> float:
        """Laser power output now, in S units (M4 scales with speed; off in hold and on G0)."""
        if self._holding:
            return 0.0
        lim = self.limits
        if not self._blocks or self._delay_left > 0:
            s = self._idle_s
        else:
            b = self._blocks[0]
            mv = b.move
            if mv.spindle == 0 or (mv.rapid and lim.laser_mode):
                return 0.0
            s = mv.s
            if lim.laser_mode and mv.spindle == 4:
                s = s * min(1.0, self._v / b.programmed) if b.programmed > 0 else 0.0
        if s <= 0:
            return 0.0
        s = s * self._ovr.spindle / 100.0
        return float(min(max(s, lim.s_min), lim.s_max))

    @property
    def blocks_queued(self) -> int:
        """Planner blocks in use, the executing one included (``Bf`` = 15 − this)."""
        return len(self._blocks)

    @property
    def blocks_free(self) -> int:
        return self.limits.usable_blocks - len(self._blocks)

    @property
    def idle(self) -> bool:
        """Nothing queued, nothing moving, no Stop or idle delay under way."""
        barrier = self._barrier is not None and not self._barrier[2]
        return not self._blocks and self._delay_left <= 0 and not barrier

    @property
    def holding(self) -> bool:
        return self._holding

    @property
    def in_start_up(self) -> bool:
        """True while the arrival time of each new block matters (:class:`StartUp`): the
        planner is idle, or the blocks so far were each prepared whole before the next."""
        return self._startup.active or self.idle

    @property
    def state(self) -> str:
        """``Idle``, ``Run``, ``Hold:1`` (decelerating) or ``Hold:0`` (stopped in hold)."""
        if self._holding:
            return "Hold:1" if self._v > 0 else "Hold:0"
        return "Idle" if self.idle else "Run"

    @property
    def clock_s(self) -> float:
        """Simulated time advanced so far, s."""
        return self._clock

    @property
    def busy_s(self) -> float:
        """Simulated time spent not idle (moving, stopping, dwelling), s."""
        return self._busy

    @property
    def full_stops(self) -> int:
        """Times the motion came to rest (each cost the ``$1`` idle delay)."""
        return self._stops

    @property
    def overrides(self) -> Overrides:
        return self._ovr

    # ------------------------------------------------------------------ planning
    def _nominal(self, b: _Block) -> float:
        """GRBL's ``plan_compute_profile_nominal_speed``."""
        if b.move.rapid:
            v = b.rapid_rate * self._ovr.rapid / 100.0
        else:
            v = min(b.programmed * self._ovr.feed / 100.0, b.rapid_rate)
        return max(v, MINIMUM_FEED_RATE)

    def _make_block(self, line: int, move: Move) -> _Block | None:
        """GRBL's ``plan_buffer_line`` up to the recalculation; None for a zero-length move.

        Scalar Python on purpose: numpy on 3-vectors costs more than it saves here.
        """
        lim = self.limits
        spm = lim.steps_per_mm
        target_steps = tuple(_lround1(move.target[i] * spm[i]) for i in range(3))
        if target_steps == self._steps:
            return None
        delta = [(target_steps[i] - self._steps[i]) / spm[i] for i in range(3)]
        length = math.sqrt(delta[0] * delta[0] + delta[1] * delta[1] + delta[2] * delta[2])
        unit = tuple(d / length for d in delta)
        b = _Block()
        b.line, b.move, b.also = line, move, []
        b.start = tuple(self._steps[i] / spm[i] for i in range(3))
        b.end = tuple(target_steps[i] / spm[i] for i in range(3))
        b.unit, b.total, b.mm = unit, length, length
        b.spm = max(abs(target_steps[i] - self._steps[i]) for i in range(3)) / length
        b.accel = _limit1(lim.accel, unit)
        b.rapid_rate = _limit1(lim.max_rate, unit)
        b.programmed = b.rapid_rate if move.rapid else move.feed / 60.0
        b.entry2 = 0.0
        if not self._blocks:
            b.max_junction2 = 0.0
        else:
            b.max_junction2 = _junction1(self._prev_unit, unit, lim.accel, lim.junction_deviation)
        nominal = self._nominal(b)
        b.max_entry2 = min(min(nominal, self._prev_nominal) ** 2, b.max_junction2)
        self._prev_nominal = nominal
        self._prev_unit = unit
        self._steps = target_steps
        if not move.rapid:
            self._feed = move.feed
        return b

    def _recalculate(self) -> None:
        """GRBL's ``planner_recalculate``: reverse then forward pass from the planned pointer."""
        b, planned = self._blocks, self._planned
        idx = len(b) - 1
        if idx <= planned:
            return
        cur = b[idx]
        cur.entry2 = min(cur.max_entry2, 2.0 * cur.accel * cur.mm)
        idx -= 1
        while idx != planned:
            nxt, cur = cur, b[idx]
            idx -= 1
            if cur.entry2 != cur.max_entry2:
                e = nxt.entry2 + 2.0 * cur.accel * cur.mm
                cur.entry2 = e if e < cur.max_entry2 else cur.max_entry2
        nxt = b[planned]
        for idx in range(planned + 1, len(b)):
            cur, nxt = nxt, b[idx]
            if cur.entry2 < nxt.entry2:
                e = cur.entry2 + 2.0 * cur.accel * cur.mm
                if e < nxt.entry2:
                    nxt.entry2 = e
                    planned = idx
            if nxt.entry2 == nxt.max_entry2:
                planned = idx
        self._planned = planned

    def _replan_from_tail(self) -> None:
        """GRBL's ``plan_update_velocity_profile_parameters`` + ``plan_cycle_reinitialize``."""
        prev = SOME_LARGE_VALUE
        for b in self._blocks:
            nominal = self._nominal(b)
            b.max_entry2 = min(min(nominal, prev) ** 2, b.max_junction2)
            prev = nominal
        if self._blocks:
            self._prev_nominal = prev
            self._blocks[0].entry2 = self._v * self._v
        self._planned = 0
        self._recalculate()

    # ------------------------------------------------------------------ public API
    def push(self, line_no: int, item: Item) -> bool:
        """Offer one item (a :class:`Move` block or a :class:`Stop`); True when taken.

        False when the 15 usable blocks are full, or a Stop has not finished yet (offer
        the same Stop again after :meth:`advance`: it returns True once done, which is
        when GRBL sends ``ok`` for its line).
        """
        if self._pause is not None:  # M0: GRBL answers its ok only after cycle start
            if self._holding:
                return False
            pline, pitem = self._pause
            self._pause = None
            if pline == line_no and pitem == item:
                return True
        if self._barrier is not None:
            bline, bitem, finished, _ = self._barrier
            if not finished:
                return False
            self._barrier = None
            if bline == line_no and bitem == item:
                return True
        if isinstance(item, Stop):
            return self._push_stop(line_no, item)
        if not isinstance(item, Move):
            raise TypeError(f"Planner.push takes a Move or a Stop, not {type(item).__name__}")
        if len(self._blocks) >= self.limits.usable_blocks:
            return False
        was_idle = self.idle and not self._holding
        b = self._make_block(line_no, item)
        if b is None:
            if self.limits.laser_mode and item.spindle == 3:
                # GRBL syncs on a zero-length move in M3 laser mode (mc_line → spindle_sync)
                return self._push_stop(line_no, Stop("sync", spindle=3, s=item.s), key=item)
            if self._blocks:  # reported when the block before it finishes
                self._blocks[-1].also.append(line_no)
            else:
                self._completed.append(line_no)
            return True
        if was_idle:  # lines now come one by one from the serial line (StartUp)
            self._startup = StartUp()
        if self._startup.arrive(self._clock, b.total, self._nominal(b), b.accel, b.spm):
            b.max_junction2 = b.max_entry2 = 0.0  # the block before it has left the planner
        self._blocks.append(b)
        self._recalculate()
        return True

    def _push_stop(self, line_no: int, item: Stop, key: Item | None = None) -> bool:
        """Start a Stop; ``key`` is the item the caller will offer again (default: item)."""
        if self.idle and item.dwell_s <= 0:
            self._apply_stop(item)
            self._completed.append(line_no)
            if item.reason == "pause":
                self._pause = (line_no, item if key is None else key)
                return False
            return True
        self._barrier = [
            line_no,
            item if key is None else key,
            False,
            max(0.0, float(item.dwell_s)),
        ]
        self._barrier_stop = item
        return False

    def _apply_stop(self, item: Stop) -> None:
        if item.reason == "pause":  # M0: GRBL enters a feed hold until cycle start
            self._holding = True
        self._spindle = item.spindle
        self._idle_s = item.s if item.spindle == 3 or not self.limits.laser_mode else 0.0
        if item.spindle == 0:
            self._idle_s = 0.0

    def hold(self) -> None:
        """Feed hold (``!``): decelerate to a stop along the path, laser off."""
        self._holding = True
        self._startup.active = False

    def resume(self) -> None:
        """Cycle start (``~``) after a hold: re-plan from rest and go on."""
        if not self._holding:
            return
        self._holding = False
        self._replan_from_tail()

    def set_overrides(self, *, feed=None, rapid=None, spindle=None) -> None:
        """Change feed / rapid / spindle overrides (%) and re-plan the queued blocks."""
        o = self._ovr
        self._ovr = Overrides(
            feed=o.feed if feed is None else min(200.0, max(10.0, float(feed))),
            rapid=o.rapid if rapid is None else float(rapid),
            spindle=o.spindle if spindle is None else min(200.0, max(10.0, float(spindle))),
        )
        if self._ovr != o and not self._holding:
            self._replan_from_tail()

    def advance(self, dt_s: float, *, refill: Callable[[], object] | None = None) -> list[int]:
        """Run for ``dt_s`` seconds of simulated time; return the line numbers finished.

        refill : called each time a block or Stop finishes (a planner slot is free), so
                 the caller can push more at once, as GRBL's parser does. Without it the
                 planner only sees what was pushed before the call.
        Consecutive repeats (the segments of one arc) are reported once.
        """
        done, self._completed = self._completed, []
        left = float(dt_s)
        self._clock += max(left, 0.0)
        while left > 1e-15:
            if self._blocks and not (self._holding and self._v <= 0):
                used = self._run_tail(left, done, refill)
            elif self._holding:
                break
            elif self._delay_left > 0:
                used = min(left, self._delay_left)
                self._delay_left -= used
                if self._delay_left <= 1e-15:
                    self._delay_left = 0.0
            elif self._barrier is not None and not self._barrier[2]:
                used = min(left, self._barrier[3])
                self._barrier[3] -= used
                if self._barrier[3] <= 1e-15:
                    self._barrier[2] = True
                    self._apply_stop(self._barrier_stop)
                    done.append(self._barrier[0])
                    if self._barrier_stop.reason == "pause":
                        self._pause = (self._barrier[0], self._barrier[1])
                        self._barrier = None
                    if refill is not None:
                        refill()
            else:
                break
            left -= used
            self._busy += used
        out: list[int] = []
        for n in done:
            if not out or out[-1] != n:
                out.append(n)
        return out

    def _run_tail(self, left: float, done: list[int], refill) -> float:
        """Execute the first block for at most ``left`` s; return the time used."""
        b = self._blocks[0]
        v, L = self._v, b.mm
        if self._holding:
            a = b.accel
            if v * v <= 2 * a * L:  # stops inside this block
                t_stop = v / a
                if left >= t_stop:
                    b.mm = max(L - v * v / (2 * a), 0.0)
                    self._v = 0.0
                    b.entry2 = 0.0
                    return t_stop
                b.mm = L - (v * left - 0.5 * a * left * left)
                self._v = v - a * left
                b.entry2 = self._v**2
                return left
            phases = [(L, v, math.sqrt(v * v - 2 * a * L))]
        else:
            ve = math.sqrt(self._blocks[1].entry2) if len(self._blocks) > 1 else 0.0
            phases = _profile(v, ve, self._nominal(b), b.accel, L)
        total = sum(_phase_time(*p) for p in phases)
        if left >= total:
            self._v = phases[-1][2] if phases else v
            self._finish_block(done, refill)
            return total
        dist, t = 0.0, left
        for d, va, vb in phases:
            tp = _phase_time(d, va, vb)
            if t >= tp:
                dist += d
                t -= tp
                v = vb
                continue
            dd, v = _walk(d, va, vb, t)
            dist += dd
            break
        b.mm = max(L - dist, 0.0)
        self._v = v
        b.entry2 = v * v
        return left

    def _finish_block(self, done: list[int], refill) -> None:
        b = self._blocks.pop(0)
        self._pos = b.end
        if self._planned > 0:
            self._planned -= 1
        done.append(b.line)
        done.extend(b.also)
        mv = b.move
        if mv.spindle == 0 or (mv.rapid and self.limits.laser_mode):
            self._idle_s = 0.0
        elif mv.spindle == 4 and self.limits.laser_mode:
            self._idle_s = 0.0
        else:
            self._idle_s = mv.s
        if self._blocks:
            self._blocks[0].entry2 = self._v * self._v
        if refill is not None:
            refill()
        if not self._blocks:
            self._v = 0.0
            self._stops += 1
            self._delay_left = self.limits.idle_delay_s


# ----------------------------------------------------------------------------- whole job


@dataclass(frozen=True)
class SimResult:
    """Time estimate of a job and what it does.

    time_s : GRBL planner time (motion + ``$1`` delays + dwells), s
    naive_s : Σ length / F, rapids at ``$110`` (what a simple estimate says), s
    lines : G-code lines read · blocks : planner blocks (arcs give many)
    bounds_mm : ((xmin, ymin), (xmax, ymax)) of all motion (None without motion)
    cut_bounds_mm : the same for laser-on motion
    cut_length_mm, travel_length_mm : laser-on and laser-off path length
    cut_s, travel_s : time of laser-on and laser-off blocks
    operations : label → time, s. A comment ``; operation: NAME`` or ``(operation: NAME)``
                 starts operation NAME; without such comments the labels are "cut" and
                 "travel" (laser on/off). Stops and dwells count to the operation they are in.
    full_stops : times the motion came to rest (each costs ``$1``)
    stop_s, dwell_s : time spent in ``$1`` idle delays and in G4 dwells
    serial_s : time to send the job at the machine's baud rate (a floor for dense jobs)
    errors : (line_no, code, message) of lines GRBL would refuse (skipped, as GRBL does)
    pauses : lines of M0 program pauses: each is a full stop, then GRBL waits in Hold:0
             for cycle start (``~``); that wait is not in any time here
    """

    time_s: float
    naive_s: float
    lines: int
    blocks: int
    bounds_mm: tuple | None
    cut_bounds_mm: tuple | None
    cut_length_mm: float
    travel_length_mm: float
    cut_s: float
    travel_s: float
    operations: dict[str, float] = field(hash=False)
    full_stops: int = 0
    stop_s: float = 0.0
    dwell_s: float = 0.0
    serial_s: float = 0.0
    errors: tuple = ()
    pauses: tuple = ()

    @property
    def expected_s(self) -> float:
        """max(time_s, serial_s): very dense jobs wait for the serial line (GRBL.md, 9)."""
        return max(self.time_s, self.serial_s)

    def to_json(self) -> dict:
        def box(b):
            return None if b is None else [list(b[0]), list(b[1])]

        return {
            "time_s": self.time_s,
            "naive_s": self.naive_s,
            "lines": self.lines,
            "bounds_mm": box(self.bounds_mm),
            "cut_bounds_mm": box(self.cut_bounds_mm),
            "blocks": self.blocks,
            "cut_length_mm": self.cut_length_mm,
            "travel_length_mm": self.travel_length_mm,
            "cut_s": self.cut_s,
            "travel_s": self.travel_s,
            "operations": dict(self.operations),
            "full_stops": self.full_stops,
            "stop_s": self.stop_s,
            "dwell_s": self.dwell_s,
            "serial_s": self.serial_s,
            "expected_s": self.expected_s,
            "errors": [list(e) for e in self.errors],
            "pauses": list(self.pauses),
        }


def simulate(lines: Iterable[str], machine, *, overrides=None) -> SimResult:
    """Estimate how long GRBL 1.1 takes to run a job streamed as fast as it accepts it.

    lines : G-code text lines (a file's lines) · machine : :class:`~springcam.params.Machine`
    overrides : feed / rapid / spindle % (:class:`Overrides` or a mapping)
    """
    from springcam.machine.gcode import interpret

    job = interpret(lines, machine)
    return simulate_items(
        job.items,
        machine,
        overrides=overrides,
        lines=job.lines,
        op_of_line=job.operations,
        errors=job.errors,
        sent_bytes=job.sent_bytes,
        sent_through=job.sent_through,
    )


@dataclass(frozen=True)
class JobPlan:
    """Every planner block of a job as GRBL runs it (arrays of length n = blocks).

    line : (n,) int, G-code line of each block · start, end : (n, 3) float, mm (whole steps)
    length : (n,) mm · accel : (n,) mm/s² · nominal : (n,) mm/s
    v_entry, v_exit : (n,) mm/s · time : (n,) s · rapid, laser : (n,) bool (laser on)
    run_start : (n,) bool, block starts from rest with an empty planner
    full_stops : times the motion comes to rest · idle_delay_s : ``$1`` per stop
    dwell_s : Σ G4 dwells · stop_lines : line of the item ending each run (or the last block's)
    """

    line: np.ndarray
    start: np.ndarray
    end: np.ndarray
    length: np.ndarray
    accel: np.ndarray
    nominal: np.ndarray
    v_entry: np.ndarray
    v_exit: np.ndarray
    time: np.ndarray
    rapid: np.ndarray
    laser: np.ndarray
    run_start: np.ndarray
    full_stops: int
    idle_delay_s: float
    dwell_s: float
    dwell_lines: tuple = ()
    naive_s: float = 0.0

    @property
    def blocks(self) -> int:
        return int(self.length.size)

    @property
    def time_s(self) -> float:
        """Motion + ``$1`` delays + dwells, s."""
        return float(self.time.sum()) + self.full_stops * self.idle_delay_s + self.dwell_s


def plan_job(items, machine, *, overrides=None, sent_through=None) -> JobPlan:
    """Plan a job streamed as fast as GRBL accepts it: one array entry per planner block.

    items : sequence of (line_no, :class:`Move` | :class:`Stop`) (``gcode.interpret``)
    machine : :class:`~springcam.params.Machine` · overrides : feed / rapid / spindle %
    sent_through : bytes streamed up to each line (``Program.sent_through``): with it the
                   job's start follows the serial line (:class:`StartUp`); without it
                   every line is taken to be there at once
    """
    lim = machine_limits(machine)
    ovr = _overrides(overrides)
    spm = np.asarray(lim.steps_per_mm, float)
    items = list(items)
    mv_idx = [i for i, (_, it) in enumerate(items) if isinstance(it, Move)]
    moves = [items[i][1] for i in mv_idx]
    m = len(moves)
    targets = np.array([mv.target for mv in moves], float).reshape(m, 3)
    feed = np.array([mv.feed for mv in moves], float) / 60.0
    rapid = np.array([mv.rapid for mv in moves], bool)
    spindle = np.array([mv.spindle for mv in moves], int)
    svals = np.array([mv.s for mv in moves], float)
    line_of = np.array([items[i][0] for i in mv_idx], int)
    is_stop = np.array([isinstance(it, Stop) for _, it in items], bool)
    stops_before = np.cumsum(is_stop)[mv_idx] if m else np.zeros(0, int)

    # steps rounding (the planner position starts at 0); zero-length moves are dropped,
    # except that in M3 laser mode GRBL syncs on them (mc_line → spindle_sync)
    steps = _lround(targets * spm)
    prev_steps = np.vstack([np.zeros((1, 3)), steps[:-1]]) if m else np.zeros((0, 3))
    dsteps = steps - prev_steps
    zero = ~dsteps.any(axis=1)
    zero_sync = zero & (spindle == 3) & lim.laser_mode
    barriers = (
        stops_before + np.concatenate([[0], np.cumsum(zero_sync)[:-1]]) if m else stops_before
    )
    k = np.flatnonzero(~zero)
    n = k.size
    delta = dsteps[k] / spm
    length = np.sqrt(np.einsum("ij,ij->i", delta, delta))
    unit = delta / np.where(length > 0, length, 1)[:, None]
    accel = axis_limited(lim.accel, unit) if n else np.zeros(0)
    rate = axis_limited(lim.max_rate, unit) if n else np.zeros(0)
    bc = barriers[k]
    run_start = np.ones(n, bool)
    run_start[1:] = bc[1:] != bc[:-1]
    prev_unit = np.vstack([np.zeros((1, 3)), unit[:-1]]) if n else np.zeros((0, 3))
    vj2 = (
        junction_speed_sq(prev_unit, unit, lim.accel, lim.junction_deviation) if n else np.zeros(0)
    )
    vj2[run_start] = 0.0
    rp = rapid[k]
    nominal = np.where(rp, rate * ovr.rapid / 100.0, np.minimum(feed[k] * ovr.feed / 100.0, rate))
    nominal = np.maximum(nominal, MINIMUM_FEED_RATE)
    if sent_through is not None and len(sent_through) and n > 1:
        through = np.asarray(sent_through, float)
        arrival = through[line_of[k] - 1] * 10.0 / getattr(machine, "baud", 115200)
        spm_block = np.abs(dsteps[k]).max(axis=1) / length  # GRBL's step_event_count / mm
        vj2[start_from_rest(arrival, length, nominal, accel, spm_block, run_start)] = 0.0
    prev_nominal = np.concatenate([[0.0], nominal[:-1]]) if n else nominal
    max_entry2 = np.minimum(np.minimum(nominal, prev_nominal) ** 2, vj2)
    v = np.sqrt(entry_speeds_sq(max_entry2, accel, length, lookahead=lim.lookahead))
    t = block_times(v[:-1], v[1:], nominal, accel, length) if n else np.zeros(0)
    laser = (spindle[k] != 0) & (svals[k] > 0)
    if lim.laser_mode:
        laser &= ~rp
    dwells = [(ln, it.dwell_s) for ln, it in items if isinstance(it, Stop) and it.dwell_s > 0]
    # naive estimate: un-rounded geometric lengths, rapids at $110
    naive_s = 0.0
    if m:
        prev_t = np.vstack([np.zeros((1, 3)), targets[:-1]])
        geo = np.linalg.norm(targets - prev_t, axis=1)
        naive_rate = np.where(rapid, lim.rapid_naive, np.maximum(feed, MINIMUM_FEED_RATE))
        naive_s = float((geo / naive_rate).sum())
    return JobPlan(
        line=line_of[k], start=prev_steps[k] / spm, end=steps[k] / spm, length=length,
        accel=accel, nominal=nominal, v_entry=v[:-1], v_exit=v[1:], time=t, rapid=rp,
        laser=laser, run_start=run_start, full_stops=int(run_start.sum()),
        idle_delay_s=lim.idle_delay_s, dwell_s=float(sum(d for _, d in dwells)),
        dwell_lines=tuple(dwells), naive_s=naive_s,
    )  # fmt: skip


def _bounds(start, end, mask):
    if not mask.any():
        return None
    pts = np.vstack([start[mask, :2], end[mask, :2]])
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    return ((float(lo[0]), float(lo[1])), (float(hi[0]), float(hi[1])))


def simulate_items(
    items, machine, *, overrides=None, lines=None, op_of_line=None, errors=(), sent_bytes=0,
    sent_through=None,
) -> SimResult:  # fmt: skip
    """:func:`simulate` on interpreted items: a sequence of (line_no, Move | Stop)."""
    items = list(items)
    plan = plan_job(items, machine, overrides=overrides, sent_through=sent_through)
    t, laser, delay = plan.time, plan.laser, plan.idle_delay_s
    stop_s = plan.full_stops * delay
    if op_of_line:
        labels = [op_of_line.get(int(ln), "job") for ln in plan.line.tolist()]
        ops: dict[str, float] = {}
        for lab, dt in zip(labels, t.tolist(), strict=True):
            ops[lab] = ops.get(lab, 0.0) + dt
        ends = np.flatnonzero(np.r_[plan.run_start[1:], True]) if plan.blocks else []
        for j in ends:  # a run's stop belongs to the operation of its last block
            ops[labels[j]] = ops.get(labels[j], 0.0) + delay
        for ln, d in plan.dwell_lines:
            lab = op_of_line.get(int(ln), "job")
            ops[lab] = ops.get(lab, 0.0) + d
    else:
        ops = {
            "cut": float(t[laser].sum()),
            "travel": float(t[~laser].sum()) + stop_s + plan.dwell_s,
        }
    all_blocks = np.ones(plan.blocks, bool)
    return SimResult(
        time_s=plan.time_s,
        naive_s=plan.naive_s,
        lines=int(lines if lines is not None else len({ln for ln, _ in items})),
        blocks=plan.blocks,
        bounds_mm=_bounds(plan.start, plan.end, all_blocks),
        cut_bounds_mm=_bounds(plan.start, plan.end, laser),
        cut_length_mm=float(plan.length[laser].sum()),
        travel_length_mm=float(plan.length[~laser].sum()),
        cut_s=float(t[laser].sum()),
        travel_s=float(t[~laser].sum()),
        operations=ops,
        full_stops=plan.full_stops,
        stop_s=stop_s,
        dwell_s=plan.dwell_s,
        serial_s=sent_bytes * 10.0 / getattr(machine, "baud", 115200),
        errors=tuple(errors),
        pauses=tuple(
            int(ln) for ln, it in items if isinstance(it, Stop) and it.reason == "pause"
        ),
    )


def simulate_file(path, machine, *, overrides=None) -> SimResult:
    """:func:`simulate` on a G-code file; InputError when it is missing or not text."""
    from pathlib import Path

    from springcam.errors import InputError

    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise InputError(f"{path}: file not found; give an existing G-code file") from None
    except IsADirectoryError:
        raise InputError(f"{path}: is a folder; give a G-code file") from None
    except UnicodeDecodeError:
        raise InputError(f"{path}: not a text file; give a G-code (.gcode/.nc) file") from None
    except OSError as exc:
        raise InputError(
            f"{path}: cannot be read ({exc.strerror}); check its permissions"
        ) from None
    result = simulate(text.splitlines(), machine, overrides=overrides)
    log.info("%s: %d lines, %d blocks, %.1f s", path, result.lines, result.blocks, result.time_s)
    return result
