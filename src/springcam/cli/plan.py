"""``springcam plan MESH --out DIR``: the whole geometry chain, springs and the plan folder."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from springcam.cli.common import (
    GridOpt,
    MinFeatureOpt,
    OptimizerOpt,
    Verbose,
    app,
    console,
    handle_errors,
    print_json,
    ranged_option,
    setup_logging,
    shape_lines,
)


@app.command("plan")
@handle_errors
def plan_cmd(
    mesh: Annotated[Path, typer.Argument(help="Input mesh (OBJ, STL, PLY, OFF, GLB).")],
    out: Annotated[Path, typer.Option("--out", "-o", help="Output folder (written atomically).")],
    slices: Annotated[int | None, ranged_option("slices", "--slices", "-L", help="Slice planes.")] = None,
    cones: Annotated[int | None, ranged_option("cones", "--cones", "-K", help="Most generalized cones (K).")] = None,
    height: Annotated[float | None, ranged_option("height_mm", "--height", help="Height of the spring along its axis, mm.")] = None,
    axis: Annotated[str | None, typer.Option("--axis", help="Spring axis x,y,z in mesh coordinates; default: search.")] = None,
    largest_body: Annotated[bool, typer.Option("--largest-body", help="Keep only the biggest of several bodies.")] = False,
    solidify: Annotated[int | None, ranged_option("solidify", "--solidify", metavar="RES", help="Rebuild a closed surface at RES voxels (messy scans).")] = None,
    face_budget: Annotated[int | None, ranged_option("face_budget", "--faces", help="Face budget of the layered remesh.")] = None,
    min_feature: MinFeatureOpt = None,
    optimizer: OptimizerOpt = None,
    grid: GridOpt = None,
    w_prox: Annotated[float | None, ranged_option("w_prox", "--w-prox", help="Proximity weight.")] = None,
    w_smooth: Annotated[float | None, ranged_option("w_smooth", "--w-smooth", help="Smoothness weight.")] = None,
    w_sim: Annotated[float | None, ranged_option("w_sim", "--w-sim", help="Similarity weight.")] = None,
    max_iter: Annotated[int | None, ranged_option("max_iter", "--max-iter", help="IPOPT iterations.")] = None,
    d: Annotated[float | None, ranged_option("d", "--d", help="Strip width, mm (default: profile's min strip width).")] = None,
    h: Annotated[float | None, ranged_option("h", "--h", help="Vertical spacing of windings, mm.")] = None,
    gap: Annotated[float | None, ranged_option("g", "--gap", help="Gap between windings in the sheet, mm (default: kerf + min web).")] = None,
    a_min: Annotated[float | None, ranged_option("a_min", "--a-min", help="Slope bound min f·n_z (any two of d, h, a-min fix the third).")] = None,
    clockwise: Annotated[bool, typer.Option("--clockwise", help="Wind clockwise seen from +z.")] = False,
    start_angle: Annotated[float, ranged_option("start_angle_deg", "--start-angle", help="Where each spring's seam starts: degrees from +x, seen from its first wound contour's centroid; turned by 45° steps for a spring whose seam would move far less there (logged). The seam then follows the surface.")] = 0.0,
    spring_profile: Annotated[str | None, typer.Option("--spring-profile", help="Material profile of the springs (name or .toml).")] = None,
    holder_profile: Annotated[str | None, typer.Option("--holder-profile", help="Material profile of the holder plates (name or .toml; default: the spring profile).")] = None,
    machine: Annotated[str | None, typer.Option("--machine", help="Machine definition (name or .toml).")] = None,
    cut_style: Annotated[str, typer.Option("--cut-style", help="strip (both edges cut) or single (one line between windings, about half the cutting).")] = "strip",
    dxf_r12: Annotated[bool, typer.Option("--dxf-r12", help="Write R12 DXF (POLYLINE) for old laser software.")] = False,
    origin: Annotated[str, typer.Option("--origin", help="Where the sheet's lower-left corner sits on the bed, X,Y mm.")] = "0,0",
    holders: Annotated[str, typer.Option("--holders", help="Holder plate planes: auto, angles of the main plates through the centre in degrees from +x (e.g. 0,90), or a .toml layout (angles, centre, [springs]).")] = "auto",
    no_holders: Annotated[bool, typer.Option("--no-holders", help="No holder plates (strips only).")] = False,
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
    if no_holders:
        options["holders"] = False
    else:
        from springcam.cam.holders import parse_holder_option

        plates = parse_holder_option(holders)  # bad angles / file fail before the geometry
        if plates is not None:
            options["plates"] = plates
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
        lay = spring.get("layout") or {}
        if lay.get("tries", 1) > 1:
            console.print(
                f"  {spring['id']}: wound at layout {lay['tries']} (windings cross the seam "
                f"{lay['phase_turns']:g} turn later, labels relaxed over {lay['relax_turns']:g} "
                f"turns, {lay.get('widened_layers', 0)} layer(s) wound less densely"
                + (f", windings up to {lay['widest_spacing_mm']:.1f} mm apart"
                   if lay.get("widest_spacing_mm") else "")
                + "): the earlier ones did not pack")
        for s in spring["sub_springs"]:
            console.print(
                f"  {s['id']}: {s['turns']:.1f} turns, {s['length_mm']:.0f} mm, "
                f"z {s['z_range'][0]:.1f}–{s['z_range'][1]:.1f} mm, "
                + (f"gap {s['min_gap_mm']} mm" if s["min_gap_mm"] is not None
                   else "no winding beside another (under a turn)")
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
    for note in summary.get("notes") or ():
        console.print(f"  [bold]note[/]  {note}", soft_wrap=True)
    for line in _check_lines(summary.get("assembly_check")):
        console.print(line)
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


def _check_lines(check: dict | None) -> list[str]:
    """One line per assembly check of plan.json (webs, overlap, connected, stands)."""
    if not check:
        return []
    out = []
    webs = check.get("webs")
    if webs:
        fixed = webs.get("repaired") or []
        note = (f"; cut away {len(fixed)} thinner web(s), narrowest "
                f"{webs.get('narrowest_repaired_mm')} mm in {webs.get('narrowest_repaired_part')}"
                if fixed else "")
        out.append(f"  check webs: ok, every part ≥ {webs.get('min_web_mm', 0):g} mm "
                   f"(min web + kerf){note}")
    worst = check.get("worst") or {}
    pair = f"{worst.get('a', '-')}/{worst.get('b', '-')} {worst.get('depth_mm', 0):.2f} mm"
    ok = "ok" if check.get("ok", True) else "[bold yellow]FAILED[/]"
    out.append(f"  check overlap: {ok}, worst {pair} (tolerance "
               f"{check.get('tolerance_mm', 0):g} mm)")
    conn = check.get("connected")
    if conn:
        out.append(f"  check connected: {'ok' if conn['ok'] else 'FAILED'}, {conn['parts']} "
                   f"parts, {conn['contacts']} contacts, {len(conn['components'])} group(s)")
    stands = check.get("stands")
    if stands:
        x, y, z = stands["centre_of_mass_mm"]
        feet = (f"; repaired: every plate got a flat foot {stands.get('foot_mm', 0):.0f} mm high"
                if stands.get("feet") == "all" else "")
        out.append(f"  check stands: {'ok' if stands['ok'] else 'FAILED'}, centre of mass "
                   f"({x:.1f}, {y:.1f}, {z:.1f}) mm, {stands['margin_mm']:.1f} mm inside the "
                   f"support of {', '.join(stands['support_parts'])}{feet}")
    return out
