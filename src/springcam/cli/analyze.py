"""``springcam analyze MESH``: axis, layers and segmentation of a mesh, and a preview."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from springcam.cli.common import (
    AxisOpt,
    ConesOpt,
    FacesOpt,
    HeightOpt,
    LargestBodyOpt,
    MeshArg,
    MinFeatureOpt,
    SlicesOpt,
    SolidifyOpt,
    Verbose,
    app,
    console,
    features_line,
    handle_errors,
    print_json,
    setup_logging,
)


def _vec(a) -> list[float]:
    return [round(float(x), 6) for x in a]


def analysis_summary(analysis, timings_s: dict) -> dict:
    """The ``--json`` object of ``analyze`` (JSON-ready)."""
    from springcam.export.report import features_section, frame_section, working_copy_summary

    mesh, frame, layered, seg = analysis.input, analysis.frame, analysis.layered, analysis.segmentation
    choice = analysis.axis_choice
    return {
        "input": {
            "source": mesh.source,
            "vertices": int(len(mesh.vertices)),
            "faces": int(len(mesh.faces)),
            "repairs": list(mesh.repairs),
        },
        "working_copy": working_copy_summary(analysis),
        "axis": _vec(frame.axis),
        "axis_searched": choice is not None,
        "directions_tried": None if choice is None else int(choice.directions_tried),
        "runner_ups": [] if choice is None else [
            {"axis": _vec(c.axis), "mismatch": round(float(c.mismatch), 6),
             "switches": int(c.switches), "parts_estimate": int(c.parts),
             "score": round(float(c.score), 6)}
            for c in choice.runner_ups
        ],
        "scale": float(f"{float(frame.scale) / float(getattr(mesh, 'unit', 1.0)):.9g}"),
        "frame": frame_section(frame, mesh),
        "features": features_section(analysis.features),
        "height_mm": round(float(layered.vertices[:, 2].max() - layered.vertices[:, 2].min()), 4),
        "slices": int(len(layered.heights)),
        "layers": int(layered.n_layers),
        "faces": int(len(layered.faces)),
        "branches": int(len(seg.branches)),
        "cones": int(seg.cones),
        "cones_asked": int(seg.cones_asked),
        "switches": int(seg.switches),
        "parts_lower_bound": int(seg.parts_lower_bound),
        "mismatch": round(float(seg.mismatch), 6),
        "f": [int(x) for x in seg.f],
        "timings_s": dict(timings_s),
    }


@app.command("analyze")
@handle_errors
def analyze_cmd(
    mesh: MeshArg,
    cones: ConesOpt = 4,
    slices: SlicesOpt = 30,
    height: HeightOpt = 200.0,
    axis: AxisOpt = None,
    largest_body: LargestBodyOpt = False,
    solidify: SolidifyOpt = None,
    face_budget: FacesOpt = 10_000,
    min_feature: MinFeatureOpt = None,
    json: Annotated[bool, typer.Option("--json", help="Print one JSON object.")] = False,
    preview: Annotated[Path | None, typer.Option("--preview", help="Write a PNG of the layers coloured by f.", metavar="FILE.png")] = None,
    progress: Annotated[bool, typer.Option("--progress/--no-progress", help="Show stage progress on stderr.")] = True,
    verbose: Verbose = False,
) -> None:
    """Find the spring axis, layer MESH and choose expanding/contracting cones (no files
    written except --preview)."""
    from springcam import pipeline
    from springcam.cli.progress import stage_progress
    from springcam.errors import InputError

    setup_logging(verbose)
    if preview is not None and preview.suffix.lower() != ".png":
        raise InputError(f"--preview writes a PNG; give a file name ending in .png, not {preview.name!r}")
    stages = None
    with stage_progress(progress) as reporter:
        stages = pipeline.Stages(reporter=reporter)
        analysis = pipeline.analyze(
            mesh,
            cones=cones,
            slices=slices,
            height_mm=height,
            axis=axis,
            largest_body=largest_body,
            solidify=solidify,
            face_budget=face_budget,
            min_feature_mm=min_feature,
            stages=stages,
        )
        png = None
        if preview is not None:
            from springcam.export.preview import segmentation_png

            with stages.stage("preview"):
                seg = analysis.segmentation
                png = segmentation_png(
                    analysis.layered,
                    seg,
                    title=f"{mesh.name}: {analysis.layered.n_layers} layers, K = {seg.cones}, "
                    f"≥ {seg.parts_lower_bound} parts, mismatch {seg.mismatch:.4f}",
                )
    if png is not None:
        from springcam.export.preview import write_png

        write_png(preview, png)
    summary = analysis_summary(analysis, stages.timings_s)
    if preview is not None:
        summary["preview"] = str(preview)
    if json:
        print_json(summary)
        return
    _print_report(summary)


def _fmt_axis(a) -> str:
    return "(" + ", ".join(f"{x:+.4f}" for x in a) + ")"


def _print_report(s: dict) -> None:
    def say(text: str) -> None:
        console.print(text, soft_wrap=True)

    inp = s["input"]
    say(f"[bold]{Path(inp['source']).name}[/]: {inp['vertices']:,} vertices, {inp['faces']:,} faces")
    for r in inp["repairs"]:
        say(f"  repaired: {r}")
    say(f"working   {s['working_copy']['text']}")
    how = f"best of {s['directions_tried']} directions" if s["axis_searched"] else "given"
    say(f"axis      {_fmt_axis(s['axis'])}  ({how})")
    say(f"scale     {s['scale']:.6g} mm per unit → height {s['height_mm']:g} mm")
    feat = s.get("features")
    if feat and feat["size_mm"]:
        say(f"features  {features_line(feat)}")
    say(f"slices    {s['slices']} planes → {s['layers']} layers, {s['branches']} branch"
                  f"{'es' if s['branches'] != 1 else ''}, {s['faces']:,} faces")
    raised = (f" (asked {s['cones_asked']}: the caps of its parts need {s['cones']})"
              if s["cones"] != s["cones_asked"] else "")
    say(f"cones     K = {s['cones']}{raised}: {s['switches']} "
        f"switch{'es' if s['switches'] != 1 else ''}, mismatch {s['mismatch']:.4f}")
    say(f"[bold]parts     ≥ {s['parts_lower_bound']} packable sub-springs[/]")
    for i, r in enumerate(s["runner_ups"], 1):
        say(f"runner-up {i}: {_fmt_axis(r['axis'])}  mismatch {r['mismatch']:.4f}, "
            f"{r['switches']} switch{'es' if r['switches'] != 1 else ''}, "
            f"≈{r['parts_estimate']} parts")
    times = " · ".join(f"{k} {v:.2f} s" for k, v in s["timings_s"].items())
    say(f"time      {times}")
    if "preview" in s:
        say(f"preview   {s['preview']}")
