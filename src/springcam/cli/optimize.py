"""``springcam optimize MESH``: analyse, then move the shape onto stacked generalized cones.

Writes (all or nothing, through ``export.files.staged_output``) ``OUT/optimized.ply``,
``OUT/plan.json`` (analysis and shape sections, ``timings_s``) and ``OUT/preview/shape.png``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from springcam.cli.common import (
    AxisOpt,
    ConesOpt,
    FacesOpt,
    GridOpt,
    HeightOpt,
    LargestBodyOpt,
    MeshArg,
    MinFeatureOpt,
    OptimizerOpt,
    SlicesOpt,
    SolidifyOpt,
    Verbose,
    app,
    console,
    features_line,
    handle_errors,
    print_json,
    ranged_option,
    setup_logging,
    shape_lines,
)
from springcam.options import OPTIMIZERS


def optimize_summary(analysis, shape, timings_s: dict, out_dir: Path | None = None) -> dict:
    """plan.json of ``optimize`` (also its ``--json`` output)."""
    from springcam.export.report import analysis_section, shape_section

    out = {"analysis": analysis_section(analysis), "shape": shape_section(shape)}
    if out_dir is not None:
        out["files"] = ["optimized.ply", "plan.json", "preview/shape.png"]
        out["out_dir"] = str(out_dir)
    out["timings_s"] = dict(timings_s)
    return out


@app.command("optimize")
@handle_errors
def optimize_cmd(
    mesh: MeshArg,
    cones: ConesOpt = 4,
    slices: SlicesOpt = 30,
    height: HeightOpt = 200.0,
    axis: AxisOpt = None,
    largest_body: LargestBodyOpt = False,
    solidify: SolidifyOpt = None,
    face_budget: FacesOpt = 10_000,
    min_feature: MinFeatureOpt = None,
    optimizer: OptimizerOpt = OPTIMIZERS[0],
    grid: GridOpt = None,
    a_min: Annotated[float, ranged_option("a_min", "--a-min", help="Smallest f·n_z (slope bound, paper eq. 8).")] = 0.2,
    w_prox: Annotated[float, ranged_option("w_prox", "--w-prox", help="Weight of proximity to the input.")] = 1.0,
    w_smooth: Annotated[float, ranged_option("w_smooth", "--w-smooth", help="Weight of the smoothness of the displacement.")] = 0.1,
    w_sim: Annotated[float, ranged_option("w_sim", "--w-sim", help="Weight of slice similarity (conformal per slice).")] = 1.0,
    out: Annotated[Path, typer.Option("--out", "-o", help="Output folder.")] = Path("out"),
    json: Annotated[bool, typer.Option("--json", help="Print one JSON object.")] = False,
    progress: Annotated[bool, typer.Option("--progress/--no-progress", help="Show stage progress on stderr.")] = True,
    verbose: Verbose = False,
) -> None:
    """Optimise MESH into a packable stack of cones; write optimized.ply, plan.json and a
    preview into --out."""
    from springcam import pipeline
    from springcam.cli.progress import stage_progress
    from springcam.export.files import staged_output
    from springcam.export.mesh import shape_ply, shape_png
    from springcam.export.report import write_plan

    setup_logging(verbose)
    with stage_progress(progress and not json) as reporter:
        stages = pipeline.Stages(reporter=reporter)
        an_kw = dict(cones=cones, slices=slices, height_mm=height, axis=axis,
                     largest_body=largest_body, solidify=solidify, face_budget=face_budget,
                     min_feature_mm=min_feature)
        analysis = pipeline.analyze(mesh, stages=stages, **an_kw)
        fired: list[str] = []
        # a searched axis whose shape cannot be verified falls back to the runner-ups
        analysis, shape = pipeline.with_axis_fallback(
            analysis,
            lambda an: pipeline.optimize(an, optimizer=optimizer, a_min=a_min, w_prox=w_prox,
                                         w_smooth=w_smooth, w_sim=w_sim, grid_mm=grid,
                                         stages=stages),
            analyze_kw=an_kw, stages=stages, fired=fired,
        )
        if fired:
            import dataclasses

            shape = dataclasses.replace(shape, fallbacks=tuple(fired) + tuple(shape.fallbacks))
        with stages.stage("preview"):
            png = shape_png(shape, title=f"{mesh.name}: input | displacement | f "
                                         f"(K = {analysis.segmentation.cones}, a_min = {a_min:g})",
                            input_mesh=(analysis.layered.vertices, analysis.layered.faces))
        with stages.stage("write"), staged_output(out) as stage:
            (stage / "optimized.ply").write_bytes(shape_ply(shape))
            (stage / "preview").mkdir()
            (stage / "preview" / "shape.png").write_bytes(png)
            write_plan(stage / "plan.json", optimize_summary(analysis, shape, stages.timings_s, out))
    summary = optimize_summary(analysis, shape, stages.timings_s, out)
    if json:
        print_json(summary)
        return
    _print_report(mesh, summary)


def _print_report(mesh: Path, s: dict) -> None:
    def say(text: str) -> None:
        console.print(text, soft_wrap=True)

    a, sh = s["analysis"], s["shape"]
    asked = a.get("cones_asked", a.get("cones"))
    raised = f" (asked {asked}: the caps need more)" if asked != a.get("cones") else ""
    say(f"[bold]{mesh.name}[/]: {a.get('layers', '?')} layers, K = {a.get('cones', '?')}{raised}, "
        f"{a.get('switches', '?')} switches, ≥ {a.get('parts_lower_bound', '?')} parts")
    feat = a.get("features")
    if feat and feat["size_mm"]:
        say(f"features  {features_line(feat)}")
    for line in shape_lines(sh):
        say(line)
    say(f"deviation max {sh['max_deviation_mm']:.2f} mm, mean {sh['mean_deviation_mm']:.2f} mm "
        f"(to the input surface: max {sh['surface_max_mm'] or 0:.2f}, "
        f"mean {sh['surface_mean_mm'] or 0:.2f} mm)")
    times = " · ".join(f"{k} {v:.2f} s" for k, v in s["timings_s"].items())
    say(f"time      {times}")
    say(f"[bold]wrote[/]     {s['out_dir']}/" + ", ".join(s["files"]))
