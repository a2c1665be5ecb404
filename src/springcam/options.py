"""The valid range of every numeric option, in one table (CLI and Python API alike).

``RANGES[name]`` is the ``Range`` of the Python keyword ``name`` (``slices``, ``height_mm``,
…); the CLI's options validate through ``cli.common.ranged(name)`` and the pipeline
through ``check(name, value)``, so ``springcam analyze``, ``plan``, ``cut`` and
``pipeline.analyze`` refuse the same values with the same sentence.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from numbers import Real

from springcam.errors import InputError


@dataclass(frozen=True)
class Range:
    """Bounds of one option: ``lo``/``hi`` (None = unbounded), open or closed, whole or real."""

    flag: str  # the CLI spelling, e.g. "--slices"
    lo: float | None
    hi: float | None
    integer: bool = False
    lo_open: bool = False
    hi_open: bool = False
    unit: str = ""
    hint: str = ""

    def describe(self) -> str:
        """The range as people write it: "3..500", "> 0 mm", "0..10 %", "in (0, 1)"."""
        u = f" {self.unit}" if self.unit else ""
        lo, hi = _fmt(self.lo), _fmt(self.hi)
        if self.lo is not None and self.hi is not None:
            if not self.lo_open and not self.hi_open:
                return f"{lo}..{hi}{u}"
            left, right = "(" if self.lo_open else "[", ")" if self.hi_open else "]"
            return f"in {left}{lo}, {hi}{right}{u}"
        if self.lo is not None:
            return f"{'>' if self.lo_open else '≥'} {lo}{u}"
        if self.hi is not None:
            return f"{'<' if self.hi_open else '≤'} {hi}{u}"
        return f"any finite number{u}"

    def problem(self, value) -> str | None:
        """What is wrong with ``value`` and what to give instead (None: it is valid)."""
        kind = "a whole number" if self.integer else "a number"
        give = f"give {kind} {self.describe()}"
        if isinstance(value, bool) or not isinstance(value, Real):
            return f"is not a number; {give}"
        x = float(value)
        if not math.isfinite(x):
            return f"is not finite; {give}"
        if self.integer and x != int(x):
            return f"is not a whole number; {give}"
        too_low = self.lo is not None and (x <= self.lo if self.lo_open else x < self.lo)
        too_high = self.hi is not None and (x >= self.hi if self.hi_open else x > self.hi)
        if too_low or too_high:
            return f"is out of range; {give}"
        return None

    def message(self, value, label: str) -> str | None:
        """One line naming ``label`` (flag or keyword), the value, the range and the hint."""
        why = self.problem(value)
        if why is None:
            return None
        hint = f" ({self.hint})" if self.hint else ""
        return f"{label} {_show(value)} {why}{hint}"


def _fmt(x) -> str:
    if x is None:
        return ""
    return f"{int(x):d}" if float(x).is_integer() and abs(x) < 1e15 else f"{x:g}"


def _show(value) -> str:
    if isinstance(value, float) and value.is_integer() and abs(value) < 1e15:
        return f"{value:g}"
    return repr(value) if not isinstance(value, Real) or isinstance(value, bool) else f"{value}"


#: name → Range, for every numeric option of the CLI and the pipeline functions
#: the shape optimisers ``pipeline.optimize`` can run; the first is the default. The projection
#: is feasible by construction and needed no shape-stage fallback on any benchmark row at
#: K = 2, 4, 6, in 2-20 s; IPOPT (the paper's solve) fails outright on cow, suzanne and the
#: teapot after up to minutes, and is a little closer on smooth shapes of revolution (vase
#: 0.15 vs 0.23 % of H mean). Each is the other's recorded fallback.
OPTIMIZERS = ("projection", "ipopt")

RANGES: dict[str, Range] = {
    # analysis (pipeline.analyze; analyze, optimize, plan, cut)
    "cones": Range("--cones", 1, 64, integer=True, hint="most generalized cones K; 2-6 is usual"),
    "slices": Range("--slices", 3, 500, integer=True, hint="slice planes; the paper uses 20-120"),
    "height_mm": Range("--height", 0, 100_000, lo_open=True, unit="mm",
                       hint="height of the spring along its axis"),
    "face_budget": Range("--faces", 100, 5_000_000, integer=True,
                         hint="face budget of the layered remesh"),
    "directions": Range("directions", 1, 100_000, integer=True,
                        hint="axis directions the search scores"),
    "solidify": Range("--solidify", 16, 512, integer=True, unit="voxels",
                      hint="grid resolution; 128 suits most scans"),
    "min_feature_mm": Range("--min-feature", 0, 10_000, unit="mm", hint="0 turns the filter off"),
    # shape optimisation (pipeline.optimize; optimize, plan)
    "a_min": Range("--a-min", 0, 1, lo_open=True, hi_open=True,
                   hint="slope bound min f·n_z; the paper uses 0.05-0.2"),
    "w_prox": Range("--w-prox", 0, 1e6, hint="proximity weight"),
    "w_smooth": Range("--w-smooth", 0, 1e6, hint="smoothness weight"),
    "w_sim": Range("--w-sim", 0, 1e6, hint="similarity weight"),
    "max_iter": Range("--max-iter", 1, 100_000, integer=True, hint="IPOPT iterations"),
    "max_seconds": Range("max_seconds", 0, 1e6, lo_open=True, unit="s",
                         hint="time limit of the shape optimisation"),
    "grid_mm": Range("--grid", 0.05, 10, unit="mm",
                     hint="distance-field grid of --optimizer projection"),
    "blend": Range("blend", 0, 1, hint="fill weight of the projection (1 = fill, 0 = carve)"),
    # springs (params.spring_params; plan)
    "d": Range("--d", 0, 1000, lo_open=True, unit="mm", hint="strip width"),
    "g": Range("--gap", 0, 1000, lo_open=True, unit="mm",
               hint="gap between windings in the sheet, at least the profile's kerf + min web"),
    "h": Range("--h", 0, 10_000, lo_open=True, unit="mm", hint="vertical spacing of windings"),
    "start_angle_deg": Range("--start-angle", -360, 360, unit="°", hint="seam direction from +x"),
    # CAM (pipeline.make_cam)
    "clearance_mm": Range("clearance_mm", 0, 10, unit="mm", hint="play of a strip in its notch"),
    # machine (stream, frame)
    "start_line": Range("--start-line", 1, 100_000_000, integer=True,
                        hint="the file line to resume at"),
    "frame_power_pct": Range("--power", 0, 10, unit="%",
                             hint="tracing the frame needs only a low power, to see the head; 0 = laser off"),
    "frame_feed_mm_min": Range("--feed", 1, 1_000_000, unit="mm/min", hint="tracing speed"),
}


def check(name: str, value, *, allow_none: bool = False, label: str | None = None):
    """``value`` if it lies in ``RANGES[name]``, else ``InputError`` (one line).

    label : how the message names the option (default: the Python keyword ``name``).
    Whole-number options come back as ``int``.
    """
    if value is None and allow_none:
        return None
    rng = RANGES[name]
    msg = rng.message(value, label or name)
    if msg is not None:
        raise InputError(msg)
    return int(value) if rng.integer else value


def check_all(allow_none: bool = False, **values) -> None:
    """``check`` every keyword (name = value) at once."""
    for name, value in values.items():
        check(name, value, allow_none=allow_none)
