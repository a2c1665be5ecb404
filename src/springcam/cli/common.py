"""The typer app, shared options and the one place that turns errors into exit code 2."""

from __future__ import annotations

import functools
import json
import logging
import sys
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
from rich.markup import escape
from typer.core import TyperGroup

from springcam.errors import SpringcamError
from springcam.options import OPTIMIZERS, RANGES

try:  # typer ≥ 0.2x vendors click
    from typer._click import exceptions as _click_exc
except ImportError:  # pragma: no cover (older typer depends on click itself)
    from click import exceptions as _click_exc


class OptionError(_click_exc.UsageError):
    """A command-line value outside its range (``options.RANGES``), raised while parsing."""


class OneLineGroup(TyperGroup):
    """The app's group: usage errors (a bad or missing option, a value out of range) are
    one red line on stderr with exit 2, like every other refusal, not a usage box."""

    def main(self, args=None, prog_name=None, complete_var=None, standalone_mode=True, **extra):
        if not standalone_mode:
            return super().main(args, prog_name, complete_var, standalone_mode=False, **extra)
        try:
            rv = super().main(args, prog_name, complete_var, standalone_mode=False, **extra)
        except _click_exc.NoArgsIsHelpError as exc:
            exc.show()
            sys.exit(exc.exit_code)
        except _click_exc.UsageError as exc:
            ctx = getattr(exc, "ctx", None)
            where = f"; see '{ctx.command_path} --help'" if ctx is not None else ""
            text = " ".join(exc.format_message().split()).rstrip(".")
            err_console.print(f"[bold red]error:[/] {escape(text)}{escape(where)}", soft_wrap=True)
            sys.exit(exc.exit_code)
        except _click_exc.ClickException as exc:
            err_console.print(f"[bold red]error:[/] {escape(' '.join(exc.format_message().split()))}",
                              soft_wrap=True)
            sys.exit(exc.exit_code)
        except typer.Abort:
            err_console.print("[bold red]aborted[/]")
            sys.exit(1)
        sys.exit(rv if isinstance(rv, int) else 0)


app = typer.Typer(
    cls=OneLineGroup,
    name="springcam",
    help="Turn a 3D mesh into a packable spring and cut it with a GRBL laser.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)

console = Console(highlight=False)
err_console = Console(stderr=True, highlight=False)


def fail(message: str, code: int = 2):
    """Print one red line and exit (never a traceback)."""
    err_console.print(f"[bold red]error:[/] {escape(message)}", soft_wrap=True)
    raise typer.Exit(code)


def handle_errors(func):
    """Decorator for commands: SpringcamError → one red line, exit 2; Ctrl-C → exit 130."""

    @functools.wraps(func)
    def wrapper(*args, **kwargs):
        try:
            return func(*args, **kwargs)
        except SpringcamError as exc:
            fail(str(exc), exc.exit_code)
        except KeyboardInterrupt:
            err_console.print("[bold red]interrupted[/]")
            raise typer.Exit(130) from None

    return wrapper


def print_json(obj) -> None:
    """Print one JSON object on stdout (machine-readable output of ``--json``)."""
    sys.stdout.write(json.dumps(obj, indent=2, default=_json_default) + "\n")
    sys.stdout.flush()


def _json_default(obj):
    import numpy as np

    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


def ranged(name: str):
    """A typer option callback refusing values outside ``options.RANGES[name]`` (one line,
    exit 2, before the command runs); None (an option not given) passes."""
    rng = RANGES[name]

    def check(ctx: typer.Context, param: typer.CallbackParam, value):
        if value is None or ctx.resilient_parsing:
            return value
        flag = max(param.opts, key=len) if param.opts else rng.flag
        msg = rng.message(value, flag)
        if msg is not None:
            raise OptionError(msg, ctx)
        return value

    check.option_range = name
    return check


def range_help(name: str, text: str) -> str:
    """Help text ending with the option's range, from the same table."""
    return f"{text} Range: {RANGES[name].describe()}."


Verbose = Annotated[bool, typer.Option("--verbose", "-v", help="Log what each stage does.")]

# the geometry options shared by ``analyze`` and ``optimize`` (one definition, same help)
MeshArg = Annotated[
    Path, typer.Argument(help="Input mesh (OBJ, STL, PLY, OFF, GLB/GLTF, 3MF).")
]
ConesOpt = Annotated[
    int,
    typer.Option("--cones", "-K", callback=ranged("cones"),
                 help=range_help("cones", "Most generalized cones (K); switches ≤ K−1.")),
]
SlicesOpt = Annotated[
    int,
    typer.Option("--slices", "-L", callback=ranged("slices"),
                 help=range_help("slices", "Slice planes (paper: 20-120).")),
]
HeightOpt = Annotated[
    float,
    typer.Option("--height", callback=ranged("height_mm"),
                 help=range_help("height_mm", "Height of the spring along its axis, mm.")),
]
AxisOpt = Annotated[
    str | None,
    typer.Option(
        "--axis", help="Spring axis x,y,z in mesh coordinates (or x / y / z); default: search."
    ),
]
LargestBodyOpt = Annotated[
    bool, typer.Option("--largest-body", help="Keep only the biggest of several bodies.")
]
SolidifyOpt = Annotated[
    int | None,
    typer.Option(
        "--solidify",
        callback=ranged("solidify"),
        help=range_help("solidify", "Rebuild a closed surface at RES voxels along the longest "
                        "side (messy scans)."),
        metavar="RES",
    ),
]
MinFeatureOpt = Annotated[
    float | None,
    typer.Option(
        "--min-feature",
        callback=ranged("min_feature_mm"),
        help=range_help("min_feature_mm",
                        "Remove parts thinner and fill slots narrower than this before "
                        "layering, mm (default: only when the shape fails, at one winding "
                        "pitch, strip width + gap; 0 = never)."),
        metavar="MM",
    ),
]
FacesOpt = Annotated[
    int,
    typer.Option("--faces", callback=ranged("face_budget"),
                 help=range_help("face_budget", "Face budget of the layered remesh.")),
]


def ranged_option(name: str, *decls: str, help: str, **kw):
    """``typer.Option(*decls)`` validated by ``ranged(name)``, its range in the help."""
    return typer.Option(*decls, callback=ranged(name), help=range_help(name, help), **kw)


def _optimizer_choice(ctx: typer.Context, param: typer.CallbackParam, value):
    """Refuse an unknown --optimizer before any geometry runs (one line, exit 2)."""
    if value is None or ctx.resilient_parsing or value in OPTIMIZERS:
        return value
    raise OptionError(f"--optimizer {value!r} is not one of {', '.join(OPTIMIZERS)}", ctx)


OptimizerOpt = Annotated[
    str,
    typer.Option(
        "--optimizer", callback=_optimizer_choice,
        help="Shape stage: projection (default: distance fields projected onto nested slices, "
        "feasible by construction) or ipopt (the paper's solve); each is the other's fallback "
        "when its result fails.",
    ),
]
GridOpt = Annotated[
    float | None,
    typer.Option("--grid", callback=ranged("grid_mm"), metavar="MM",
                 help=range_help("grid_mm", "Field grid spacing of the projection, mm (default 0.5).")),
]


def shape_lines(sh: dict) -> list[str]:
    """What the CLI says about a plan.json ``shape`` section: optimiser, slope, fidelity and
    any fallback that fired."""
    lines = [f"shape     {sh.get('optimizer', 'ipopt')}: min f·n_z {sh['min_fnz']:.4f} "
             f"(bound {sh['a_min']:g}), {sh['solver_status']}"]
    fid = sh.get("fidelity")
    if fid:
        lines.append(f"fidelity  mean {fid['mean_mm']:.2f} / p95 {fid['p95_mm']:.2f} / max "
                     f"{fid['max_mm']:.2f} mm ({100 * fid['mean_rel_height']:.1f} / "
                     f"{100 * fid['p95_rel_height']:.1f} / {100 * fid['max_rel_height']:.1f} % "
                     "of H, two-sided input ↔ shape)")
    for fb in sh.get("fallbacks") or ():
        lines.append(f"[bold yellow]fallback[/]  {fb}")
    return lines


def features_line(feat: dict) -> str:
    """One line on the minimum-feature filter from its plan.json section."""
    import dataclasses

    from springcam.geometry.features import FeatureReport

    names = [f.name for f in dataclasses.fields(FeatureReport)]
    text = FeatureReport(**{k: feat[k] for k in names}).summary()
    return text + ("; --min-feature 0 keeps them" if feat["applied"] else "")


def setup_logging(verbose: bool) -> None:
    logging.basicConfig(
        level=logging.INFO if verbose else logging.WARNING,
        format="%(name)s: %(message)s",
        stream=sys.stderr,
    )


def main() -> None:
    """Console-script entry point."""
    app()
