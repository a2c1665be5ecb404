"""``springcam simulate FILE.gcode``: how long GRBL 1.1 takes to run a job (its planner)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from springcam.cli.common import (
    Verbose,
    app,
    console,
    err_console,
    handle_errors,
    print_json,
    setup_logging,
)
from springcam.errors import InputError

#: settings that divide or scale motion: must be > 0
_POSITIVE = {12, 100, 101, 102, 110, 111, 112, 120, 121, 122}


def parse_settings(pairs: list[str]) -> dict[int, float]:
    """``["120=500", "$11=0.02"]`` → {120: 500.0, 11: 0.02}; InputError on bad text."""
    out: dict[int, float] = {}
    for pair in pairs:
        key, sep, value = pair.partition("=")
        key = key.strip().lstrip("$")
        if not sep or not key.isdigit():
            raise InputError(
                f"--setting {pair!r}: expected N=VALUE with a GRBL setting number, e.g. 120=500"
            )
        try:
            number = float(value)
        except ValueError:
            raise InputError(f"--setting {pair!r}: {value!r} is not a number") from None
        if number != number or number in (float("inf"), float("-inf")) or number < 0:
            raise InputError(f"--setting {pair!r}: the value must be a finite number ≥ 0")
        if int(key) in _POSITIVE and number <= 0:
            raise InputError(f"--setting {pair!r}: ${key} must be > 0")
        out[int(key)] = number
    return out


def _clock(seconds: float) -> str:
    seconds = max(0.0, seconds)
    h, rest = divmod(seconds, 3600)
    m, s = divmod(rest, 60)
    return f"{int(h)}:{int(m):02d}:{s:04.1f}" if h else f"{int(m)}:{s:04.1f}"


def _box(b) -> str:
    if b is None:
        return "none"
    (x0, y0), (x1, y1) = b
    return f"X {x0:.2f}…{x1:.2f}  Y {y0:.2f}…{y1:.2f} mm"


@app.command("simulate")
@handle_errors
def simulate_cmd(
    file: Annotated[Path, typer.Argument(help="G-code file to time.")],
    machine: Annotated[
        str, typer.Option("--machine", "-m", help="Machine name or .toml file.")
    ] = "grbl",
    setting: Annotated[
        list[str] | None,
        typer.Option(
            "--setting", "-s", help="Override a GRBL setting, N=VALUE (repeatable), e.g. 120=500."
        ),
    ] = None,
    json: Annotated[bool, typer.Option("--json", help="Print one JSON object.")] = False,
    verbose: Verbose = False,
) -> None:
    """Estimate the run time of FILE on a GRBL 1.1 machine, as its planner moves."""
    from springcam import params
    from springcam.machine.planner import simulate_file

    setup_logging(verbose)
    overrides = parse_settings(setting or [])
    mach = params.load_machine(machine)
    if overrides:
        mach = mach.with_settings(overrides)
    result = simulate_file(file, mach)
    diff = 100.0 * (result.time_s - result.naive_s) / result.naive_s if result.naive_s > 0 else 0.0
    if json:
        out = result.to_json()
        out["difference_pct"] = diff
        out["file"] = str(file)
        out["machine"] = mach.name
        print_json(out)
        return
    bound = "serial line" if result.serial_s > result.time_s else "planner"
    console.print(
        f"estimated time [bold]{_clock(result.expected_s)}[/] ({result.expected_s:.1f} s, "
        f"{bound}-bound: planner {result.time_s:.1f} s, serial line {result.serial_s:.1f} s "
        f"at {mach.baud} baud); naive {_clock(result.naive_s)} ({result.naive_s:.1f} s); "
        f"GRBL takes {diff:+.1f} %"
    )
    console.print(
        f"{result.lines} lines, {result.blocks} planner blocks, {result.full_stops} full stops "
        f"({result.stop_s:.2f} s), dwell {result.dwell_s:.2f} s"
    )
    console.print(f"bounds {_box(result.bounds_mm)}; laser on {_box(result.cut_bounds_mm)}")
    console.print(
        f"cut {result.cut_length_mm:.0f} mm in {result.cut_s:.1f} s, "
        f"travel {result.travel_length_mm:.0f} mm in {result.travel_s:.1f} s"
    )
    ops = ", ".join(f"{name} {t:.1f} s" for name, t in result.operations.items())
    console.print(f"operations: {ops}")
    if result.serial_s > result.time_s:
        console.print(
            f"[yellow]the serial line needs {result.serial_s:.1f} s at {mach.baud} baud: "
            "longer than the motion, so GRBL waits for the line (fewer, longer segments "
            "would run faster)[/]"
        )
    if result.pauses:
        where = ", ".join(map(str, result.pauses))
        console.print(
            f"[yellow]the job pauses {len(result.pauses)} time(s) at M0 (line {where}): each "
            "is a full stop, then GRBL waits in Hold:0 for cycle start ('~'); that wait is "
            "not in the time[/]"
        )
    if result.errors:
        line, code, _ = result.errors[0]
        err_console.print(
            f"[yellow]warning:[/] {len(result.errors)} lines GRBL would refuse and skip "
            f"(first: line {line}, error:{code})"
        )
