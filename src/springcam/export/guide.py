"""The assembly guide (``OUT/assembly.pdf``): what to cut and how to put it together.

Page 1 lists the sheets and materials; then one page per sheet with every part drawn and
labelled as it lies on the sheet; then the steps in order (cut, slot the holders together,
seat the strips bottom to top, which strip on which notch levels), so a person can build the
object with the printout alone. matplotlib's PDF backend (no pyplot state).
"""

from __future__ import annotations

import io
import textwrap

A4 = (8.27, 11.69)
LINES_PER_PAGE = 52


def _notch_levels(cam) -> dict[str, tuple[int, int, list[str]]]:
    """sub-spring id → (first, last notch counted from the bottom of a holder edge, holders).

    Every holder edge (piece, side) has its notches numbered bottom to top; a sub-spring
    takes a run of them on each edge. First/last are over all edges (they agree when the
    edges carry the same windings).
    """
    hold = cam.holders
    if hold is None or not hold.pieces:
        return {}
    first: dict[str, int] = {}
    last: dict[str, int] = {}
    where: dict[str, set[str]] = {}
    for piece in hold.pieces:
        edges: dict[int, list] = {}
        for n in piece.notches:
            edges.setdefault(int(n.inward), []).append(n)
        for notches in edges.values():
            notches.sort(key=lambda n: n.z)
            for k, n in enumerate(notches, 1):
                sid = n.sub_spring_id
                where.setdefault(sid, set()).add(piece.id)
                first[sid] = min(first.get(sid, k), k)
                last[sid] = max(last.get(sid, k), k)
    return {sid: (first[sid], last[sid], sorted(where[sid])) for sid in where}


def steps(cam, springs=None) -> list[str]:
    """The assembly steps as numbered plain-text lines."""
    lines, n = [], 0

    def step(text):
        nonlocal n
        n += 1
        lines.append(f"{n}. {text}")

    part_sheet = {p.part_id: s.id for s in cam.sheets for p in s.placements}
    for sh in cam.sheets:
        step(f"Cut sheet {sh.id} ({sh.material}, profile {sh.profile}, "
             f"{sh.size_mm[0]:g} x {sh.size_mm[1]:g} mm): run sheets/{sh.id}.gcode (or the SVG / "
             f"DXF). Engraving runs first, then the cuts, holes before outlines. Parts: "
             f"{', '.join(p.part_id for p in sh.placements)}.")
    step("Keep every part engraved side up: the labels read from the top; on strips the "
         "arrow after the label points towards the top of the spring.")
    hold = cam.holders
    levels = _notch_levels(cam)
    if hold is not None and hold.pieces:
        by_spring: dict[str, list] = {}
        for piece in hold.pieces:
            by_spring.setdefault(piece.spring_id, []).append(piece)
        for sid, pieces in by_spring.items():
            plates = [p for p in hold.plates if p.spring_id == sid]
            desc = ", ".join(f"{p.plate_id} at {p.angle_deg:.0f} deg" for p in plates)
            ids = ", ".join(f"{p.id} (sheet {part_sheet.get(p.id, '?')})" for p in pieces)
            step(f"Spring {sid}: holder pieces {ids}. Stand the plates {desc} upright around "
                 "the spring axis and push them together at their centre slots (the slot cut "
                 "from the top goes over the one cut from the bottom) until the bottoms are "
                 "level; the notches face outwards.")
    springs = springs if springs is not None else getattr(cam, "springs", None)
    subs = list(springs.sub_springs) if springs is not None else []
    subs.sort(key=lambda s: (s.spring_id, s.z_range[0]))
    strip_ids = [p.id for p in cam.parts if p.kind == "strip"]
    if not subs:
        subs_ids = strip_ids
    else:
        subs_ids = [s.id for s in subs if s.id in strip_ids]
    for k, sid in enumerate(subs_ids, 1):
        where = f"(sheet {part_sheet.get(sid, '?')})"
        if sid in levels:
            lo, hi, hs = levels[sid]
            step(f"Strip {sid} {where}, number {k} from the bottom: lift its spiral open and "
                 f"seat its windings, one per notch, in notches {lo} to {hi} counted from the "
                 f"bottom of each edge of holders {', '.join(hs)} (the lowest one is engraved "
                 f"'{sid}'); each engraved tick on the strip sits on a holder.")
        else:
            sub = next((s for s in subs if s.id == sid), None)
            zr = f" (height {sub.z_range[0]:.0f} to {sub.z_range[1]:.0f} mm)" if sub else ""
            step(f"Strip {sid} {where}, number {k} from the bottom{zr}: lift it into its "
                 "place above the previous strip.")
    step("Check that every strip sits flush in its notches, then glue or pin the ends if "
         "wanted.")
    return lines


def _sheet_page(fig, cam, sheet):
    from springcam.cam.layout import placed_geometry

    job = next(j for j in cam.jobs if j.sheet.id == sheet.id)
    W, H = sheet.size_mm
    ax = fig.add_axes((0.06, 0.08, 0.88, 0.8))
    ax.set_title(f"sheet {sheet.id}: {sheet.material}, {W:g} x {H:g} mm, "
                 f"{len(sheet.placements)} parts, utilisation {100 * sheet.utilisation:.0f}%",
                 fontsize=9)
    ax.plot([0, W, W, 0, 0], [0, 0, H, H, 0], color="0.3", lw=0.8)
    from matplotlib.collections import LineCollection

    for op, colour, lw in (("cut", "#ff0000", 0.35), ("engrave", "#0000ff", 0.2)):
        lines = [p.points for p in job.paths if p.op == op]
        if lines:
            ax.add_collection(LineCollection(lines, colors=colour, linewidths=lw))
    by_id = {p.id: p for p in cam.parts}
    for pl in sheet.placements:
        shape = placed_geometry(by_id[pl.part_id].shape, pl)
        c = shape.representative_point() if shape.area > 0 else shape.centroid
        b = shape.bounds
        x = (b[0] + b[2]) / 2 if by_id[pl.part_id].kind == "strip" else c.x
        y = b[3] + 0.01 * H if by_id[pl.part_id].kind == "strip" else c.y
        ax.text(x, y, pl.part_id, fontsize=8, ha="center", va="bottom", weight="bold",
                bbox={"facecolor": "white", "alpha": 0.7, "lw": 0, "pad": 0.5})
    ax.set_aspect("equal")
    ax.set_xlim(-0.02 * W, 1.02 * W)
    ax.set_ylim(-0.02 * H, 1.05 * H)
    ax.tick_params(labelsize=6)
    ax.set_xlabel("mm (origin = lower-left corner of the sheet)", fontsize=7)


def _text_pages(title: str, lines: list[str]):
    from matplotlib.figure import Figure

    wrapped = []
    for line in lines:
        parts = textwrap.wrap(line, 95, subsequent_indent="    ") or [""]
        wrapped += parts + [""]
    for start in range(0, len(wrapped), LINES_PER_PAGE):
        fig = Figure(figsize=A4)
        fig.text(0.07, 0.95, title, fontsize=14, weight="bold", va="top")
        fig.text(0.07, 0.91, "\n".join(wrapped[start : start + LINES_PER_PAGE]), fontsize=8.5,
                 va="top", family="monospace")
        yield fig


def assembly_pdf(cam, springs=None) -> bytes:
    """The guide as PDF bytes (nothing written)."""
    from matplotlib.backends.backend_pdf import PdfPages
    from matplotlib.figure import Figure

    buf = io.BytesIO()
    with PdfPages(buf, metadata={"Title": "springcam assembly guide", "Creator": "springcam"}) as pdf:
        overview = [
            f"Parts: {sum(p.kind == 'strip' for p in cam.parts)} strips, "
            f"{sum(p.kind == 'holder' for p in cam.parts)} holder pieces; cut style "
            f"{cam.cut_style}.",
            f"Spring material: {cam.spring_profile.name} ({cam.spring_profile.material}, "
            f"{cam.spring_profile.thickness_mm:g} mm). Holder material: "
            f"{cam.holder_profile.name} ({cam.holder_profile.thickness_mm:g} mm).",
        ]
        stats = {s.sheet_id: s for s in cam.stats}
        for sh in cam.sheets:
            st = stats[sh.id]
            overview.append(f"Sheet {sh.id}: {len(sh.placements)} parts, cut "
                            f"{st.cut_length_mm / 1000:.2f} m, engrave "
                            f"{st.engrave_length_mm / 1000:.2f} m, about "
                            f"{st.estimated_s / 60:.1f} min.")
        for fig in _text_pages("springcam assembly guide", overview):
            pdf.savefig(fig)
        for sh in cam.sheets:
            fig = Figure(figsize=(A4[1], A4[0]))
            _sheet_page(fig, cam, sh)
            pdf.savefig(fig)
        for fig in _text_pages("Assembly steps", steps(cam, springs)):
            pdf.savefig(fig)
    return buf.getvalue()


__all__ = ["assembly_pdf", "steps"]
