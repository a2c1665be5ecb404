"""Parameters from TOML files and the spring relation, validated into frozen dataclasses.

Material profiles (``profiles/*.toml``) and machine definitions (``machines/*.toml``) are
searched in order: an explicit path, the user folder (``typer.get_app_dir("springcam")``),
the repository's ``profiles/`` and ``machines/`` (shipped as package data too).
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from springcam.errors import InputError

_PACKAGE_DATA = Path(__file__).resolve().parent / "data"
_REPO_ROOT = Path(__file__).resolve().parents[2]


def _user_dir() -> Path:
    import os

    override = os.environ.get("SPRINGCAM_HOME")
    if override:
        return Path(override)
    import typer

    return Path(typer.get_app_dir("springcam"))


def search_dirs(kind: str) -> list[Path]:
    """Folders searched for ``kind`` ∈ {"profiles", "machines"}, first wins."""
    dirs = [_user_dir() / kind, _REPO_ROOT / kind, _PACKAGE_DATA / kind]
    seen, out = set(), []
    for d in dirs:
        key = d.resolve() if d.exists() else d
        if key not in seen and d.is_dir():
            seen.add(key)
            out.append(d)
    return out


def _load_toml(path: Path) -> dict:
    try:
        with open(path, "rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError:
        raise InputError(f"{path}: file not found; give an existing TOML file") from None
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"{path}: not valid TOML ({exc}); fix the syntax") from None


class _Reader:
    """Typed access to a TOML table with one-line errors naming file, key and value."""

    def __init__(self, path: Path, data: dict, prefix: str = ""):
        self.path, self.data, self.prefix = path, data, prefix

    def table(self, key: str) -> _Reader:
        value = self.data.get(key)
        if not isinstance(value, dict):
            raise InputError(f"{self.path}: missing table [{self.prefix}{key}]; add it")
        return _Reader(self.path, value, f"{self.prefix}{key}.")

    def number(self, key, *, lo=None, hi=None, lo_open=False, default=None, integer=False):
        if key not in self.data:
            if default is not None:
                return default
            raise InputError(f"{self.path}: missing key {self.prefix}{key}; add it")
        value = self.data[key]
        name = f"{self.prefix}{key}"
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise InputError(f"{self.path}: {name} = {value!r} is not a number")
        if not math.isfinite(value):
            raise InputError(f"{self.path}: {name} = {value!r} is not finite")
        if lo is not None and (value <= lo if lo_open else value < lo):
            rel = ">" if lo_open else "≥"
            raise InputError(f"{self.path}: {name} = {value!r} must be {rel} {lo}")
        if hi is not None and value > hi:
            raise InputError(f"{self.path}: {name} = {value!r} must be ≤ {hi}")
        if integer:
            if int(value) != value:
                raise InputError(f"{self.path}: {name} = {value!r} must be a whole number")
            return int(value)
        return float(value)

    def text(self, key, default=None) -> str:
        if key not in self.data:
            if default is not None:
                return default
            raise InputError(f"{self.path}: missing key {self.prefix}{key}; add it")
        value = self.data[key]
        if not isinstance(value, str) or not value.strip():
            raise InputError(f"{self.path}: {self.prefix}{key} = {value!r} must be a text")
        return value

    def boolean(self, key, default=None) -> bool:
        if key not in self.data:
            if default is not None:
                return default
            raise InputError(f"{self.path}: missing key {self.prefix}{key}; add it")
        value = self.data[key]
        if not isinstance(value, bool):
            raise InputError(f"{self.path}: {self.prefix}{key} = {value!r} must be true/false")
        return value


# ----------------------------------------------------------------------------- materials


@dataclass(frozen=True)
class Operation:
    """Laser settings of one operation: speed in mm/min, power in % of S max."""

    speed_mm_min: float
    power_pct: float
    passes: int


@dataclass(frozen=True)
class Profile:
    """A sheet material and how to cut it."""

    name: str
    material: str
    thickness_mm: float
    kerf_mm: float  # full width of the cut
    min_strip_width_mm: float
    min_web_mm: float  # narrowest material left between two cuts
    cut: Operation
    engrave: Operation
    sheet_mm: tuple[float, float]
    margin_mm: float
    path: str = ""

    @property
    def min_gap_mm(self) -> float:
        """Narrowest gap between neighbouring windings that can still be cut cleanly."""
        return self.kerf_mm + self.min_web_mm


def _operation(r: _Reader) -> Operation:
    return Operation(
        speed_mm_min=r.number("speed_mm_min", lo=0, lo_open=True, hi=1e6),
        power_pct=r.number("power_pct", lo=0, hi=100),
        passes=r.number("passes", lo=1, hi=100, integer=True),
    )


def read_profile(path: str | Path) -> Profile:
    """Load and validate one material profile."""
    path = Path(path)
    r = _Reader(path, _load_toml(path))
    sheet = r.table("sheet")
    profile = Profile(
        name=r.text("name", default=path.stem),
        material=r.text("material"),
        thickness_mm=r.number("thickness_mm", lo=0, lo_open=True, hi=100),
        kerf_mm=r.number("kerf_mm", lo=0, hi=5),
        min_strip_width_mm=r.number("min_strip_width_mm", lo=0, lo_open=True, hi=100),
        min_web_mm=r.number("min_web_mm", lo=0, hi=100, default=0.3),
        cut=_operation(r.table("cut")),
        engrave=_operation(r.table("engrave")),
        sheet_mm=(
            sheet.number("width_mm", lo=0, lo_open=True, hi=1e5),
            sheet.number("height_mm", lo=0, lo_open=True, hi=1e5),
        ),
        margin_mm=sheet.number("margin_mm", lo=0, hi=1e3, default=5.0),
        path=str(path),
    )
    if 2 * profile.margin_mm >= min(profile.sheet_mm):
        raise InputError(f"{path}: sheet.margin_mm = {profile.margin_mm} leaves no usable sheet")
    return profile


# ----------------------------------------------------------------------------- machines

#: GRBL 1.1 defaults for settings a machine file may leave out
GRBL_DEFAULTS: dict[int, float] = {
    0: 10, 1: 25, 2: 0, 3: 0, 4: 0, 5: 0, 6: 0, 10: 1, 11: 0.010, 12: 0.002, 13: 0,
    20: 0, 21: 0, 22: 0, 23: 0, 24: 25, 25: 500, 26: 250, 27: 1,
    30: 1000, 31: 0, 32: 1,
    100: 80, 101: 80, 102: 80, 110: 6000, 111: 6000, 112: 500,
    120: 1000, 121: 1000, 122: 100, 130: 400, 131: 400, 132: 50,
}  # fmt: skip


@dataclass(frozen=True)
class Machine:
    """A GRBL laser cutter: its ``$N`` settings plus what the firmware does not report.

    settings : GRBL ``$N`` → value (``$30`` S max, ``$110..`` max rates mm/min, ``$120..``
               accelerations mm/s², ``$11`` junction deviation, ``$12`` arc tolerance, ``$130..``
               travel = bed)
    """

    name: str
    firmware: str
    settings: dict[int, float] = field(hash=False)
    rx_buffer: int = 128
    planner_blocks: int = 16
    baud: int = 115200
    path: str = ""

    @property
    def bed_mm(self) -> tuple[float, float]:
        return (self.settings[130], self.settings[131])

    @property
    def s_max(self) -> float:
        return self.settings[30]

    @property
    def laser_mode(self) -> bool:
        return bool(self.settings[32])

    def with_settings(self, overrides: dict[int, float]) -> Machine:
        """A copy with some ``$N`` settings replaced (``--setting 120=500``)."""
        from dataclasses import replace

        merged = dict(self.settings)
        for key, value in overrides.items():
            if key not in GRBL_DEFAULTS:
                raise InputError(
                    f"unknown GRBL setting ${key}; known: "
                    + ", ".join(f"${k}" for k in sorted(GRBL_DEFAULTS))
                )
            merged[key] = float(value)
        return replace(self, settings=merged)


def read_machine(path: str | Path) -> Machine:
    """Load and validate one machine definition."""
    path = Path(path)
    r = _Reader(path, _load_toml(path))
    raw = r.data.get("settings", {})
    if not isinstance(raw, dict):
        raise InputError(f"{path}: [settings] must be a table of GRBL $N = value")
    settings = dict(GRBL_DEFAULTS)
    sr = _Reader(path, raw, "settings.")
    for key in raw:
        k = str(key).lstrip("$")
        if not k.isdigit() or int(k) not in GRBL_DEFAULTS:
            raise InputError(f"{path}: settings.{key} is not a GRBL 1.1 setting number")
        settings[int(k)] = sr.number(key, lo=0)
    for axis in (110, 111, 112, 120, 121, 122, 100, 101, 102, 30):
        if settings[axis] <= 0:
            raise InputError(f"{path}: settings.{axis} = {settings[axis]} must be > 0")
    if settings[31] >= settings[30]:
        raise InputError(f"{path}: settings.31 (S min) must be below settings.30 (S max)")
    return Machine(
        name=r.text("name", default=path.stem),
        firmware=r.text("firmware", default="grbl-1.1"),
        settings=settings,
        rx_buffer=r.number("rx_buffer", lo=16, hi=1 << 16, integer=True, default=128),
        planner_blocks=r.number("planner_blocks", lo=2, hi=1024, integer=True, default=16),
        baud=r.number("baud", lo=300, hi=10_000_000, integer=True, default=115200),
        path=str(path),
    )


# ----------------------------------------------------------------------------- lookup


def _find(kind: str, name_or_path: str | Path) -> Path:
    p = Path(name_or_path)
    if p.suffix == ".toml" or p.exists() or len(p.parts) > 1:
        if not p.exists():
            raise InputError(f"{kind[:-1]} file {p} not found; give an existing .toml file")
        return p
    for d in search_dirs(kind):
        candidate = d / f"{p.name}.toml"
        if candidate.exists():
            return candidate
    known = ", ".join(sorted(available(kind))) or "none"
    raise InputError(f"unknown {kind[:-1]} {str(name_or_path)!r}; known: {known}")


def available(kind: str) -> dict[str, Path]:
    """Name → file of every profile/machine found (first in search order wins)."""
    out: dict[str, Path] = {}
    for d in search_dirs(kind):
        for f in sorted(d.glob("*.toml")):
            out.setdefault(f.stem, f)
    return out


def load_profile(name_or_path: str | Path) -> Profile:
    return read_profile(_find("profiles", name_or_path))


def load_machine(name_or_path: str | Path) -> Machine:
    return read_machine(_find("machines", name_or_path))


DEFAULT_SPRING_PROFILE = "plywood-3mm"
DEFAULT_HOLDER_PROFILE = "plywood-3mm"
DEFAULT_MACHINE = "grbl"


# ----------------------------------------------------------------------------- springs

#: slope bound used when neither h nor a_min is given (paper: 0.05-0.2; "0.2 is typically
#: sufficient"): h ≈ 13 mm for 2 mm strips, ~15 windings on a 200 mm shape
DEFAULT_A_MIN = 0.2


@dataclass(frozen=True)
class SpringParams:
    """Strip width d, flat-sheet gap g, winding spacing h and the slope bound they imply.

    Physical packability needs a horizontal offset ≥ d + g per winding, so
    ``a_min = (d+g)/√((d+g)² + h²)`` (paper eq. 8 with the gap added).
    """

    d: float  # strip width, mm
    g: float  # gap between neighbouring windings in the flat sheet, mm (≥ kerf + min web)
    h: float  # vertical spacing of windings, mm
    a_min: float  # smallest f·n_z the shape must have
    profile: str = ""

    @property
    def pitch(self) -> float:
        """Horizontal offset needed per winding, d + g (mm)."""
        return self.d + self.g

    def local_h(self, a: float) -> float:
        """Spacing that a layer with smallest slope ``a`` (= min f·n_z) needs: (d+g)·√(1−a²)/a."""
        a = min(max(float(a), 1e-9), 1.0)
        return self.pitch * math.sqrt(1.0 - a * a) / a


def _h_from(pitch: float, a_min: float) -> float:
    return pitch * math.sqrt(1.0 - a_min * a_min) / a_min


def _a_from(pitch: float, h: float) -> float:
    return pitch / math.hypot(pitch, h)


def spring_params(
    *,
    d: float | None = None,
    g: float | None = None,
    h: float | None = None,
    a_min: float | None = None,
    profile: Profile | str | None = None,
) -> SpringParams:
    """Validated spring parameters: any two of (d, h, a_min) fix the third.

    g defaults to the profile's kerf + min web; d defaults to the profile's min strip width
    when it is not fixed by h and a_min; with neither h nor a_min, a_min = ``DEFAULT_A_MIN``.
    """
    from springcam.options import check_all

    check_all(allow_none=True, d=d, g=g, h=h, a_min=a_min)
    prof = profile if isinstance(profile, Profile) else load_profile(profile or DEFAULT_SPRING_PROFILE)
    g_min = prof.min_gap_mm
    if g is None:
        g = g_min
    elif g < g_min - 1e-12:
        raise InputError(
            f"gap g = {g:g} mm is below kerf + min web = {g_min:g} mm of profile {prof.name}; "
            f"use --gap ≥ {g_min:g}"
        )
    if d is None:
        if h is not None and a_min is not None:
            d = a_min * h / math.sqrt(1.0 - a_min * a_min) - g
            if d <= 0:
                raise InputError(
                    f"h = {h:g} mm and a_min = {a_min:g} leave no strip width (d = {d:.3g} mm "
                    f"with gap {g:g} mm); raise h or a_min"
                )
        else:
            d = prof.min_strip_width_mm
    if d < prof.min_strip_width_mm - 1e-9:
        raise InputError(
            f"strip width d = {d:.3g} mm is below the min strip width "
            f"{prof.min_strip_width_mm:g} mm of profile {prof.name}; use a wider strip"
        )
    pitch = d + g
    if h is None and a_min is None:
        a_min = DEFAULT_A_MIN
    if h is None:
        h = _h_from(pitch, a_min)
    elif a_min is None:
        a_min = _a_from(pitch, h)
    elif not math.isclose(_a_from(pitch, h), a_min, rel_tol=1e-3, abs_tol=1e-9):
        raise InputError(
            f"d = {d:g}, g = {g:g}, h = {h:g} give a_min = {_a_from(pitch, h):.4g}, not {a_min:g}; "
            "give only two of d, h, a_min"
        )
    return SpringParams(d=float(d), g=float(g), h=float(h), a_min=float(a_min), profile=prof.name)
