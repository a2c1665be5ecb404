"""``springcam plan MESH --out DIR``: the whole geometry chain, springs and the plan folder."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from springcam.cli.common import (
    GridOpt,
    MinFeatureOpt,
    Verbose,
    app,
    console,
    handle_errors,
    print_json,
    setup_logging,
    shape_lines,
)


@app.command("plan")
@handle_errors
def plan_cmd(
    mesh: Annotated[Path, typer.Argument(help="Input mesh (OBJ, STL, PLY, OFF, GLB).")],
    out: Annotated[Path, typer.Option("--out", "-o", help="Output folder (written atomically).")],
    slices: Annotated[int | None, typer.Option("--slices", "-L", min=3, help="Slice planes.")] = None,
    cones: Annotated[int | None, typer.Option("--cones", "-K", min=1, help="Most generalized cones (K).")] = None,
    height: Annotated[float | None, typer.Option("--height", help="Height of the spring along its axis, mm.")] = None,
    axis: Annotated[str | None, typer.Option("--axis", help="Spring axis x,y,z in mesh coordinates; default: search.")] = None,
    largest_body: Annotated[bool, typer.Option("--largest-body", help="Keep only the biggest of several bodies.")] = False,
    solidify: Annotated[int | None, typer.Option("--solidify", metavar="RES", help="Rebuild a closed surface at RES voxels (messy scans).")] = None,
    face_budget: Annotated[int | None, typer.Option("--faces", help="Face budget of the layered remesh.")] = None,
    min_feature: MinFeatureOpt = None,
    optimizer: Annotated[str | None, typer.Option("--optimizer", help="Shape stage: projection (default; distance-field projection, feasible by construction) or ipopt (the paper's non-convex solve).")] = None,
    grid: GridOpt = None,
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
    holder_profile: Annotated[str | None, typer.Option("--holder-profile", help="Material profile of the holder plates (name or .toml; default: the spring profile).")] = None,
    machine: Annotated[str | None, typer.Option("--machine", help="Machine definition (name or .toml).")] = None,
    cut_style: Annotated[str, typer.Option("--cut-style", help="strip (both edges cut) or single (one line between windings, about half the cutting).")] = "strip",
    dxf_r12: Annotated[bool, typer.Option("--dxf-r12", help="Write R12 DXF (POLYLINE) for old laser software.")] = False,
    origin: Annotated[str, typer.Option("--origin", help="Where the sheet's lower-left corner sits on the bed, X,Y mm.")] = "0,0",
    holders: Annotated[bool, typer.Option("--holders/--no-holders", help="Design holder plates (and their solids).")] = True,
    json: Annotated[bool, typer.Option("--json", help="Print plan.json's summary as JSON.")] = False,
    progress: Annotated[bool, typer.Option("--progress/--no-progress", help="Show stage progress.")] = True,
    verbose: Verbose = False,
) -> None:
    """Analyse, optimise and design the springs of MESH; write OUT/plan.json, springs.obj, …"""
    from springcam import pipeline
    from springcam.cli.progress import stage_progress

    setup_logging(verbose)
    options = {
        "slices": slices, "cones": cones, "height_mm": height, "axis": axis,
        "largest_body": largest_body or None, "solidify": solidify, "face_budget": face_budget,
        "min_feature_mm": min_feature, "optimizer": optimizer, "grid_mm": grid, "w_prox": w_prox, "w_smooth": w_smooth, "w_sim": w_sim, "max_iter": max_iter,
    }
    options = {k: v for k, v in options.items() if v is not None}
    if not holders:
        options["holders"] = False
    options.update(
        holder_profile=holder_profile or spring_profile, machine=machine, cut_style=cut_style,
        dxf_r12=dxf_r12, origin=_origin(origin),
    )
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
    for sh in summary.get("sheets", []):
        console.print(
            f"  sheet {sh['id']}: {len(sh['part_ids'])} parts, cut {sh['cut_length_mm'] / 1000:.2f}"
            f" m, engrave {sh['engrave_length_mm'] / 1000:.2f} m, {100 * sh['utilisation']:.0f}%"
            f" used, G-code {sh['gcode_lines']} lines / {sh['gcode_bytes']} bytes"
        )
    shape = summary.get("shape")
    if shape:
        for line in shape_lines(shape):
            console.print("  " + line, soft_wrap=True)
    check = summary.get("assembly_check")
    if check:
        worst = check.get("worst") or {}
        pair = f"{worst.get('a', '?')}/{worst.get('b', '?')} {worst.get('depth_mm', 0):.2f} mm"
        if check.get("ok"):
            console.print(f"  assembly check: ok (worst overlap {pair})")
        else:
            console.print(
                f"  [bold yellow]assembly check: strips and holders overlap beyond the notches"
                f" (worst {pair} > {check.get('tolerance_mm', 0):g} mm)[/]; see plan.json"
                " assembly_check, or try more slices"
            )
    if "cam" in summary:
        c = summary["cam"]["strip_cut_length_mm"]
        console.print(f"  strip cut length: strip style {c['strip'] / 1000:.2f} m, "
                      f"single style {c['single'] / 1000:.2f} m")
    console.print(f"wrote {', '.join(result.files)} to {out}")


def _origin(text: str) -> tuple[float, float]:
    from springcam.errors import InputError

    try:
        x, y = (float(v) for v in text.split(","))
    except ValueError:
        raise InputError(f"--origin {text!r}: expected X,Y in mm, e.g. --origin 10,20") from None
    return (x, y)
