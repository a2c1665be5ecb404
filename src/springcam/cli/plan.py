"""``springcam plan MESH --out DIR``: the whole geometry chain, springs and the plan folder."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from springcam.cli.common import Verbose, app, console, handle_errors, print_json, setup_logging


@app.command("plan")
@handle_errors
def plan_cmd(
    mesh: Annotated[Path, typer.Argument(help="Input mesh (OBJ, STL, PLY, OFF, GLB).")],
    out: Annotated[Path, typer.Option("--out", "-o", help="Output folder (written atomically).")],
    slices: Annotated[int | None, typer.Option("--slices", "-L", min=3, help="Slice planes.")] = None,
    cones: Annotated[int | None, typer.Option("--cones", "-K", min=1, help="Most cones.")] = None,
    w_prox: Annotated[float | None, typer.Option("--w-prox", help="Proximity weight.")] = None,
    w_smooth: Annotated[float | None, typer.Option("--w-smooth", help="Smoothness weight.")] = None,
    w_sim: Annotated[float | None, typer.Option("--w-sim", help="Similarity weight.")] = None,
    max_iter: Annotated[int | None, typer.Option("--max-iter", min=1, help="IPOPT iterations.")] = None,
    d: Annotated[float | None, typer.Option("--d", help="Strip width, mm (default: profile's min strip width).")] = None,
    h: Annotated[float | None, typer.Option("--h", help="Vertical spacing of windings, mm.")] = None,
    gap: Annotated[float | None, typer.Option("--gap", help="Gap between windings in the sheet, mm (default: kerf + min web).")] = None,
    a_min: Annotated[float | None, typer.Option("--a-min", help="Slope bound min f·n_z (any two of d, h, a-min fix the third).")] = None,
    clockwise: Annotated[bool, typer.Option("--clockwise", help="Wind clockwise seen from +z.")] = False,
    start_angle: Annotated[float, typer.Option("--start-angle", help="Seam direction, degrees from +x.")] = 0.0,
    spring_profile: Annotated[str | None, typer.Option("--spring-profile", help="Material profile of the springs (name or .toml).")] = None,
    json: Annotated[bool, typer.Option("--json", help="Print plan.json's summary as JSON.")] = False,
    progress: Annotated[bool, typer.Option("--progress/--no-progress", help="Show stage progress.")] = True,
    verbose: Verbose = False,
) -> None:
    """Analyse, optimise and design the springs of MESH; write OUT/plan.json, springs.obj, …"""
    from springcam import pipeline
    from springcam.cli.progress import stage_progress

    setup_logging(verbose)
    options = {
        "slices": slices, "cones": cones, "w_prox": w_prox, "w_smooth": w_smooth,
        "w_sim": w_sim, "max_iter": max_iter,
    }
    options = {k: v for k, v in options.items() if v is not None}
    with stage_progress(progress and not json) as reporter:
        result = pipeline.plan(
            mesh, out_dir=out, stages=pipeline.Stages(reporter=reporter), d=d, h=h, gap=gap,
            a_min=a_min, spring_profile=spring_profile, clockwise=clockwise,
            start_angle_deg=start_angle, **options,
        )
    summary = result.summary
    if json:
        print_json(summary)
        return
    p = summary["spring_params"]
    console.print(
        f"[bold]{len(summary['springs'])}[/] springs, [bold]{summary['parts']['spring']}[/] "
        f"sub-springs (d {p['d_mm']:g} mm, g {p['g_mm']:g} mm, h {p['h_mm']:.2f} mm, "
        f"a_min {p['a_min']:.3f}); min gap {summary['packability']['min_gap_mm']} mm"
    )
    for spring in summary["springs"]:
        for s in spring["sub_springs"]:
            console.print(
                f"  {s['id']}: {s['turns']:.1f} turns, {s['length_mm']:.0f} mm, "
                f"z {s['z_range'][0]:.1f}–{s['z_range'][1]:.1f} mm, gap {s['min_gap_mm']} mm"
            )
    console.print(f"wrote {', '.join(result.files)} to {out}")
