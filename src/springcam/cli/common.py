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

from springcam.errors import SpringcamError

app = typer.Typer(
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
    err_console.print(f"[bold red]error:[/] {message}", soft_wrap=True)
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


Verbose = Annotated[bool, typer.Option("--verbose", "-v", help="Log what each stage does.")]

# the geometry options shared by ``analyze`` and ``optimize`` (one definition, same help)
MeshArg = Annotated[
    Path, typer.Argument(help="Input mesh (OBJ, STL, PLY, OFF, GLB/GLTF, 3MF).")
]
ConesOpt = Annotated[
    int, typer.Option("--cones", "-K", help="Most generalized cones (K); switches ≤ K−1.")
]
SlicesOpt = Annotated[int, typer.Option("--slices", "-L", help="Slice planes (paper: 20-120).")]
HeightOpt = Annotated[
    float, typer.Option("--height", help="Height of the spring along its axis, mm.")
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
        help="Rebuild a closed surface at RES voxels along the longest side (messy scans).",
        metavar="RES",
    ),
]
MinFeatureOpt = Annotated[
    float | None,
    typer.Option(
        "--min-feature",
        help="Remove parts thinner and fill slots narrower than this before layering, mm "
        "(default: only when the shape fails, at one winding pitch, strip width + gap; "
        "0 = never).",
        metavar="MM",
    ),
]
FacesOpt = Annotated[int, typer.Option("--faces", help="Face budget of the layered remesh.")]
OptimizerOpt = Annotated[
    str,
    typer.Option(
        "--optimizer",
        help="Shape stage: projection (distance-field projection, feasible by construction) "
        "or ipopt (the paper's non-convex solve).",
    ),
]
GridOpt = Annotated[
    float | None,
    typer.Option("--grid", help="Field grid spacing of --optimizer projection, mm (default 0.5).",
                 metavar="MM"),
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
