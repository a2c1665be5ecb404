"""The assembly guide (``OUT/assembly.pdf``): what to cut and how to put it together.

Pages: a cover with a picture of the finished object and the parts of every sheet; one page
per sheet (every part drawn and labelled where it lies); one page per assembly step with a
picture of the partial assembly, the parts added in that step highlighted and labelled with
the ids engraved on them (holder plates slotted together crossing by crossing — the
holders' joints, or the plates through one axis point — with a top view that draws every
plate's angle from the 0° direction, the model's +x; then every strip bottom to top, with
the holder pieces drawn as cut and the strip's notches numbered); a last page with the
finished object and every plate's angle.

Notches are numbered per edge of a holder piece, bottom to top, counting every notch on that
edge (what a person counts on the plate); a sub-spring occupies its own notches on each edge,
so two strips never claim the same notch. Pictures: ``export.guide_render`` (matplotlib only).
"""

from __future__ import annotations

import contextlib
import gc
import io
import re
import textwrap
from dataclasses import dataclass

import numpy as np

A4 = (8.27, 11.69)
A4_LANDSCAPE = (11.69, 8.27)
LINES_PER_PAGE = 52
#: notches of one side of a piece further apart along u than this (mm, or 4 d) lie on
#: different edges
EDGE_GAP_MM = 10.0
#: ticks listed by name in a strip's step (the rest follow the same way round)
TICKS_LISTED = 8
#: plate drawings on a strip's page
PIECES_DRAWN = 6
#: height (fraction of the page) kept for a step's text under its pictures
TEXT_BAND = 0.16
#: callout colours of strips and holders where nothing is highlighted
LABEL_COLOURS = {"strip": (0.55, 0.30, 0.05), "holder": (0.15, 0.25, 0.45)}
#: resolution of the rasterised pictures in the PDF
RASTER_DPI = 130


# ----------------------------------------------------------------------------- notches


@dataclass(frozen=True)
class NotchRef:
    """One notch as a person finds it: piece, edge ("left edge", "2nd right edge"; as seen
    with the engraved face towards you) and its number counted from the bottom of that edge."""

    piece_id: str
    edge: str
    number: int
    notch: object  # cam.holders.Notch

    @property
    def short(self) -> str:
        return f"{self.piece_id} {self.edge.replace(' edge', '')} {self.number}"


def _ordinal(k: int) -> str:
    return {1: "1st", 2: "2nd", 3: "3rd"}.get(k, f"{k}th")


def piece_edges(piece, d: float) -> list[tuple[str, list]]:
    """The notched edges of one holder piece: [(name, notches bottom to top)].

    A notch cut towards +u sits on a left edge (the material is to its right as you look at
    the engraved face), towards −u on a right edge; notches of one side more than
    max(EDGE_GAP_MM, 4 d) apart along u are on different edges (a plate through several
    springs), named "1st/2nd … left edge" from the left.
    """
    gap = max(EDGE_GAP_MM, 4.0 * d)
    out = []
    for inward, name in ((1, "left"), (-1, "right")):
        side = sorted((n for n in piece.notches if int(n.inward) == inward), key=lambda n: n.u)
        if not side:
            continue
        groups, cur = [], [side[0]]
        for a, b in zip(side[:-1], side[1:], strict=True):
            if b.u - a.u > gap:
                groups.append(cur)
                cur = []
            cur.append(b)
        groups.append(cur)
        for k, g in enumerate(groups, 1):
            label = f"{name} edge" if len(groups) == 1 else f"{_ordinal(k)} {name} edge"
            out.append((label, sorted(g, key=lambda n: (n.z, n.u))))
    return out


def notch_refs(holders, d: float) -> dict[str, list[NotchRef]]:
    """Sub-spring id → its notches (piece order, edge, number); numbers count every notch of
    the edge from its bottom, so each number names one physical notch."""
    out: dict[str, list[NotchRef]] = {}
    if holders is None:
        return out
    for piece in holders.pieces:
        for edge, notches in piece_edges(piece, d):
            for k, n in enumerate(notches, 1):
                out.setdefault(n.sub_spring_id, []).append(NotchRef(piece.id, edge, k, n))
    return out


def _runs(numbers) -> str:
    """[1, 2, 3, 5, 7, 8] → "1-3, 5, 7-8"."""
    nums = sorted(set(numbers))
    runs, start = [], nums[0]
    for a, b in zip(nums, nums[1:] + [None], strict=True):
        if b is None or b != a + 1:
            runs.append(f"{start}" if start == a else f"{start}-{a}")
            start = b
    return ", ".join(runs)


def notch_summary(refs: list[NotchRef]) -> list[str]:
    """["H1a right edge notches 1-6", …] per piece and edge, in piece order."""
    by_edge: dict[tuple[str, str], list[int]] = {}
    for r in refs:
        by_edge.setdefault((r.piece_id, r.edge), []).append(r.number)
    out = []
    for (pid, edge), nums in by_edge.items():
        word = "notch" if len(set(nums)) == 1 else "notches"
        out.append(f"{pid} {edge} {word} {_runs(nums)}")
    return out


def tick_order(holders, sub_id: str, refs: list[NotchRef]) -> list[NotchRef]:
    """The notches of a strip in the order of its engraved ticks, from the start of its
    curve (the end engraved with its label) on: every contact is matched to its notch."""
    if holders is None:
        return []
    contacts = sorted((c for c in holders.contacts if c.sub_spring_id == sub_id),
                      key=lambda c: c.segment + c.t)
    pieces = {p.id: p for p in holders.pieces}
    out = []
    for c in contacts:
        mine = [r for r in refs if r.piece_id == c.holder_id]
        piece = pieces.get(c.holder_id)
        if not mine or piece is None:
            continue
        u, z, _ = piece.placement.to_plate([[c.xy[0], c.xy[1], c.z]])[0]
        out.append(min(mine, key=lambda r: abs(r.notch.u - u) + abs(r.notch.z - z)))
    return out


def _labelled_notch(piece, sub_id: str, refs: list[NotchRef]):
    """The notch of ``sub_id`` on ``piece`` beside which ``engrave.notch_labels`` engraves
    the id (the lowest per side), or None if the label did not fit."""
    from springcam.cam.engrave import notch_labels

    mine = [r for r in refs if r.piece_id == piece.id]
    if not mine:
        return None
    for inward in (1, -1):
        side = [r for r in mine if int(r.notch.inward) == inward]
        if side:
            low = min(side, key=lambda r: r.notch.z)
            if notch_labels(piece.polygon, [low.notch]):
                return low
    return None


# ----------------------------------------------------------------------------- steps


@dataclass(frozen=True)
class Step:
    """One assembly step: what to do, and which parts it adds (highlighted in its picture).

    kind : "cut" (one per sheet) | "orient" | "holders" | "strip" | "finish"
    """

    number: int
    kind: str
    title: str
    text: str
    added: tuple[str, ...] = ()
    sheet: str | None = None
    at: tuple[float, float] | None = None  # the crossing a holder step slots into


def _plate_number(plate_id: str) -> tuple:
    m = re.search(r"\d+", plate_id)
    return (int(m.group()) if m else 0, plate_id)


@dataclass(frozen=True)
class Crossing:
    """A vertical line at ``xy`` (spring frame, mm) where holder ``pieces`` slot together."""

    xy: tuple[float, float]
    pieces: tuple[str, ...]


def crossings(holders) -> list[Crossing]:
    """Every line where pieces are slotted into each other: ``Holders.joints`` where the
    holders record them, else the plates through one axis point (slotted at that point)."""
    if holders is None:
        return []
    lines: dict[tuple, list[str]] = {}
    joints = getattr(holders, "joints", ()) or ()
    if joints:
        for j in joints:
            key = (round(float(j.xy[0]), 1), round(float(j.xy[1]), 1))
            lines.setdefault(key, []).extend([j.a, j.b])
    else:
        slotted = {s.plate_id for s in getattr(holders, "slots", ()) if s.width > 0}
        for piece in holders.pieces:
            u0, _, u1, _ = piece.polygon.bounds
            if piece.plate_id in slotted and u0 <= 0.0 <= u1:  # the piece reaches the axis
                o = piece.placement.to_world([[0.0, 0.0]])[0, :2]
                lines.setdefault((round(float(o[0]), 1), round(float(o[1]), 1)),
                                 []).append(piece.id)
    return [Crossing(xy, tuple(dict.fromkeys(ids))) for xy, ids in lines.items()
            if len(set(ids)) >= 2]


def holder_steps(holders) -> list[tuple[Crossing | None, list]]:
    """The holder pieces in the order they go together: [(crossing, pieces added)].

    Starts at the crossing nearest the structure's centre (``Holders.centre``) or at the
    first plate's; then, while possible, a crossing where an already placed piece meets new
    ones, so each step slots new pieces into the standing structure. Other pieces of a plate
    come with it; pieces slotted nowhere come last, one step per plate.
    """
    if holders is None or not holders.pieces:
        return []
    by_id = {p.id: p for p in holders.pieces}
    order = {p.id: (_plate_number(p.plate_id), p.id) for p in holders.pieces}
    same_plate: dict[str, list[str]] = {}
    for p in holders.pieces:
        same_plate.setdefault(p.plate_id, []).append(p.id)
    lines = crossings(holders)
    centre = getattr(holders, "centre", None)
    use_centre = bool(getattr(holders, "joints", ())) and centre is not None
    placed: set[str] = set()
    out: list[tuple[Crossing | None, list]] = []
    todo = list(lines)
    while todo:
        touching = [c for c in todo if placed & set(c.pieces)]
        pool = touching or todo
        if use_centre and not touching:
            pick = min(pool, key=lambda c: (np.hypot(c.xy[0] - centre[0], c.xy[1] - centre[1]),
                                            min(order[i] for i in c.pieces)))
        else:
            pick = min(pool, key=lambda c: min(order[i] for i in c.pieces))
        todo.remove(pick)
        new = [i for i in pick.pieces if i not in placed]
        new = list(dict.fromkeys(new + [
            j for i in new for j in same_plate[by_id[i].plate_id]
            if j not in placed and not any(j in c.pieces for c in todo)]))
        if new:
            out.append((pick, sorted((by_id[i] for i in new), key=lambda p: order[p.id])))
            placed |= set(new)
    rest: dict[str, list] = {}
    for p in holders.pieces:
        if p.id not in placed:
            rest.setdefault(p.plate_id, []).append(p)
    out += [(None, ps) for _, ps in sorted(rest.items(), key=lambda kv: _plate_number(kv[0]))]
    return out


def holder_groups(holders) -> list[list]:
    """The pieces added by each holder step (``holder_steps`` without the crossings)."""
    return [ps for _, ps in holder_steps(holders)]


def _slot_at(holders, piece, xy):
    """The slot of ``piece``'s plate on the crossing line at ``xy`` (None if it has none)."""
    mine = [s for s in getattr(holders, "slots", ()) if s.plate_id == piece.plate_id
            and s.width > 0]
    if not mine:
        return None
    return min(mine, key=lambda s: np.hypot(*(np.asarray(getattr(s, "xy", xy), float)
                                               - np.asarray(xy, float))))


def _slot_phrase(slot) -> str:
    if slot is None:
        return "no slot"
    parts = []
    if slot.top_depth > 1e-6:
        parts.append(f"open at the top, {slot.top_depth:.0f} mm")
    if slot.bottom_depth > 1e-6:
        parts.append(f"open at the bottom, {slot.bottom_depth:.0f} mm")
    return "slot " + " and ".join(parts) if parts else "no slot"


def _holder_text(holders, crossing, new, placed: set, part_sheet, labels) -> str:
    by_sheet: dict[str, list[str]] = {}
    for p in new:
        by_sheet.setdefault(part_sheet.get(p.id, "?"), []).append(
            f"{p.id} (engraved '{labels.get(p.id, p.id)}')")
    text = "Holder pieces " + "; ".join(f"from sheet {sh}: {', '.join(ds)}"
                                        for sh, ds in by_sheet.items()) + ". "
    angles = [f"{p.id} at {p.placement.angle_deg % 360:.0f} deg" for p in new
              if getattr(p.placement, "angle_deg", None) is not None]
    if angles:
        text += ("Stand them upright as drawn in the top view, notches facing outwards, each "
                 "plate's engraving reading towards its arrowhead: " + ", ".join(angles)
                 + " (0 deg = the x axis of the model, angles counted counter-clockwise seen "
                 "from above; only the angles between plates matter). ")
    earlier = [q for q in holders.pieces if q.id in placed] + list(new)
    extra = []
    for k, p in enumerate(new):
        mates = [q.id for q in earlier[:len(earlier) - len(new) + k]
                 if q.plate_id == p.plate_id]
        if mates:
            extra.append(f"{p.id} (with {mates[0]})")
    if extra:
        text += ("Other pieces of a plate already named: " + ", ".join(extra)
                 + "; stand each in line with it, at the same angle. ")
    if crossing is not None:
        # the unit that slots is a plate (all its pieces on this line, named together)
        pieces = {p.id: p for p in holders.pieces}
        units: dict[str, list] = {}
        for i in crossing.pieces:
            units.setdefault(pieces[i].plate_id, []).append(pieces[i])
        slot = {k: _slot_at(holders, ps[0], crossing.xy) for k, ps in units.items()}
        band = {k: slot[k].keep_lo if slot[k] is not None else 0.0 for k in units}
        name = {k: " + ".join(p.id for p in ps) for k, ps in units.items()}
        keys = sorted(units, key=lambda k: (band[k], _plate_number(k)))
        old = [k for k in keys if any(p.id in placed for p in units[k])]
        fresh = [k for k in keys if k not in old]
        where = "where they cross (x in the top view)"
        if not old and fresh:
            first, rest = fresh[0], fresh[1:]
            text += f"Slot them together {where}: stand {name[first]} ({_slot_phrase(slot[first])})"
            for k in rest:
                text += f", then lower {name[k]} ({_slot_phrase(slot[k])}) onto it"
            text += ", slot into slot, until the bottoms are level."
        else:
            for k in fresh:
                below = [name[q] for q in old if band[q] < band[k]]
                above = [name[q] for q in old if band[q] > band[k]]
                if below:
                    text += (f"Lower {name[k]} ({_slot_phrase(slot[k])}) onto "
                             f"{' and '.join(below)} {where}, slot into slot. ")
                else:
                    text += (f"Lift {' and '.join(above)} a little and push {name[k]} "
                             f"({_slot_phrase(slot[k])}) up into it {where}. ")
                old.append(k)
    if crossing is not None:  # the same pieces also meet standing ones elsewhere
        ids = {p.id for p in new}
        also = []
        for c in crossings(holders):
            if c.xy == crossing.xy or not (ids & set(c.pieces)):
                continue
            others = [i for i in c.pieces if i in placed]
            if others:
                mine = [i for i in c.pieces if i in ids]
                also.append(f"{' + '.join(mine)} into {' + '.join(others)}")
        if also:
            text += (" Going down, the other slots engage at the same time: "
                     + "; ".join(also) + " (each an x in the top view).")
    floor = min(p.polygon.bounds[1] for p in holders.pieces)
    bottom = min(p.polygon.bounds[1] for p in new)
    if bottom - floor > 1.0:
        text += (f" Their bottoms are {bottom - floor:.0f} mm above the table: they rest on "
                 "the parts below them; hold them there until their strips are in.")
    else:
        text += " They stand on the table."
    return text.replace("  ", " ").strip()


def build_steps(cam, springs=None) -> list[Step]:
    """Every step in order: cut each sheet, orient, slot each holder group together, seat
    each strip (bottom to top), check."""
    springs = springs if springs is not None else getattr(cam, "springs", None)
    hold = cam.holders
    d = float(springs.d) if springs is not None else float(getattr(hold, "notch_depth", 1.0))
    part_sheet = {p.part_id: s.id for s in cam.sheets for p in s.placements}
    labels = {p.id: (p.label or p.id) for p in cam.parts}
    out: list[Step] = []

    def add(kind, title, text, added=(), sheet=None, at=None):
        out.append(Step(len(out) + 1, kind, title, text, tuple(added), sheet, at))

    for sh in cam.sheets:
        ids = [p.part_id for p in sh.placements]
        add("cut", f"Cut sheet {sh.id}",
            f"{sh.material}, profile {sh.profile}, {sh.size_mm[0]:g} x {sh.size_mm[1]:g} mm: run "
            f"sheets/{sh.id}.gcode (or the SVG / DXF). Engraving runs first, then the cuts, "
            f"holes before outlines. Parts: {', '.join(ids)}.", ids, sh.id)
    add("orient", "Keep every part engraved side up",
        "The labels read from the top; on strips the arrow after the label points towards the "
        "top of the spring; on holder plates the text reads towards the plate's arrowhead in "
        "the top view.")
    placed: set[str] = set()
    for crossing, group in holder_steps(hold):
        add("holders", "Holder plates " + ", ".join(p.id for p in group),
            _holder_text(hold, crossing, group, placed, part_sheet, labels),
            [p.id for p in group], at=crossing.xy if crossing is not None else None)
        placed |= {p.id for p in group}
    refs = notch_refs(hold, d)
    subs = list(springs.sub_springs) if springs is not None else []
    strip_ids = [p.id for p in cam.parts if p.kind == "strip"]
    known = {s.id: s for s in subs}
    order = sorted((s for s in subs if s.id in strip_ids),
                   key=lambda s: (s.z_range[0], s.spring_id, s.id))
    ids = [s.id for s in order] + [sid for sid in strip_ids if sid not in known]
    for k, sid in enumerate(ids, 1):
        where = f"(sheet {part_sheet.get(sid, '?')}, engraved '{labels.get(sid, sid)}')"
        sub = known.get(sid)
        zr = f", height {sub.z_range[0]:.0f} to {sub.z_range[1]:.0f} mm" if sub else ""
        mine = refs.get(sid, [])
        if mine:
            text = (f"number {k} of {len(ids)} from the bottom{zr}: lift its spiral open and "
                    "seat its windings, one per notch, in " + "; ".join(notch_summary(mine))
                    + " (numbers count every notch of that edge from its bottom"
                    + ("; 1st, 2nd ... edges of one side are counted from the left"
                       if any(r.edge[0].isdigit() for r in mine) else ""))
            marked = [(pid, r) for pid in dict.fromkeys(r.piece_id for r in mine)
                      if (r := _labelled_notch(hold.piece(pid), sid, mine)) is not None]
            if marked:
                text += "; engraved '" + sid + "' beside " + ", ".join(
                    f"{r.short}" for _, r in marked)
            text += "). "
            ticks = tick_order(hold, sid, mine)
            if ticks:
                listed = ", ".join(t.short for t in ticks[:TICKS_LISTED])
                more = f", ... ({len(ticks)} in all)" if len(ticks) > TICKS_LISTED else ""
                text += (f"From the end engraved '{labels.get(sid, sid)}' (the bottom end) on, "
                         f"its engraved ticks sit on: {listed}{more}.")
        else:
            text = (f"number {k} of {len(ids)} from the bottom{zr}: lift it into its place "
                    "above the previous strip.")
        add("strip", f"Strip {sid} {where}", text, [sid])
    add("finish", "Check",
        "Check that every strip sits flush in its notches and every plate stands level, then "
        "glue or pin the strip ends if wanted.")
    return out


def steps(cam, springs=None) -> list[str]:
    """The assembly steps as numbered plain-text lines."""
    return [f"{s.number}. {s.title}: {s.text}" for s in build_steps(cam, springs)]


# ----------------------------------------------------------------------------- pages


def _sheet_page(fig, cam, sheet, title: str | None = None):
    from matplotlib.collections import LineCollection

    from springcam.cam.layout import placed_geometry
    from springcam.export import guide_render as gr

    job = next(j for j in cam.jobs if j.sheet.id == sheet.id)
    W, H = sheet.size_mm
    ax = fig.add_axes((0.06, 0.08, 0.88, 0.8))
    if title:
        fig.text(0.06, 0.95, title, fontsize=13, weight="bold", va="top")
    gr.set_title(ax, f"sheet {sheet.id}: {sheet.material}, {W:g} x {H:g} mm, "
                 f"{len(sheet.placements)} parts, utilisation {100 * sheet.utilisation:.0f}%",
                 fontsize=9)
    ax.plot([0, W, W, 0, 0], [0, 0, H, H, 0], color="0.3", lw=0.8)
    for op, colour, lw in (("cut", "#ff0000", 0.35), ("engrave", "#0000ff", 0.2)):
        lines = [p.points for p in job.paths if p.op == op]
        if lines:
            ax.add_collection(LineCollection(lines, colors=colour, linewidths=lw), autolim=False)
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


def _fit_text(text: str, *, width_pt: float = 770.0, page_pt: float = 595.0):
    """(lines, font size, height as a fraction of the page) of a step's text: the largest
    size that fits the usual band under the pictures, else 6 pt in a taller band."""
    for size in (8.0, 7.0, 6.5, 6.0):
        lines = textwrap.wrap(text, int(width_pt / (0.6 * size)))
        height = len(lines) * 1.22 * size / page_pt
        if height <= TEXT_BAND or size == 6.0:
            return lines, size, min(height, 0.45)
    raise AssertionError("unreachable")


def _parts_text(cam) -> list[str]:
    stats = {s.sheet_id: s for s in cam.stats}
    labels = {p.id: (p.label or p.id) for p in cam.parts}
    sp, hp = cam.spring_profile, cam.holder_profile
    lines = [
        "Contents:",
        f"{sum(p.kind == 'strip' for p in cam.parts)} strips, "
        f"{sum(p.kind == 'holder' for p in cam.parts)} holder pieces; cut style "
        f"{cam.cut_style}.",
    ]
    if sp is not None:
        lines.append(f"Spring material: {sp.name} ({sp.material}, {sp.thickness_mm:g} mm).")
    if hp is not None:
        lines.append(f"Holder material: {hp.name} ({hp.material}, {hp.thickness_mm:g} mm).")
    lines.append("")
    lines.append("Parts per sheet (as engraved on them):")
    for sh in cam.sheets:
        st = stats.get(sh.id)
        time = (f", cut {st.cut_length_mm / 1000:.2f} m, engrave "
                f"{st.engrave_length_mm / 1000:.2f} m, about {st.estimated_s / 60:.1f} min"
                if st is not None else "")
        lines.append(f"Sheet {sh.id} ({sh.material}, {sh.size_mm[0]:g} x {sh.size_mm[1]:g} mm"
                     f"{time}):")
        for kind, word in (("strip", "strips"), ("holder", "holders")):
            ids = [pl.part_id for pl in sh.placements
                   if next((p.kind for p in cam.parts if p.id == pl.part_id), "") == kind]
            if ids:
                lines += textwrap.wrap(f"{word}: " + ", ".join(f"{i} '{labels[i]}'" for i in ids),
                                       60, initial_indent="  ", subsequent_indent="    ")
    return lines


def _colours_upto(scene, done: set, added: list, full: bool = False) -> dict:
    """Part id → colour: parts in place grey (full colours if ``full``), added highlighted."""
    from springcam.export import guide_render as gr

    out = {}
    for pid, kind in zip(scene.ids, scene.kinds, strict=True):
        if pid in done:
            if full:
                out[pid] = gr.STRIP_FULL if kind == "strip" else gr.HOLDER_FULL
            else:
                out[pid] = gr.STRIP_DONE if kind == "strip" else gr.HOLDER_DONE
    for k, pid in enumerate(added):
        out[pid] = gr.highlight(k)
    return out


def _cover(fig, cam, scene, springs, n_steps: int):
    from springcam.export import guide_render as gr

    fig.text(0.04, 0.96, "springcam assembly guide", fontsize=16, weight="bold", va="top")
    fig.text(0.04, 0.915, f"The finished object ({len(scene.ids)} parts). {n_steps} steps "
             "follow: cut the sheets, stand the holder plates, seat the strips bottom to top.",
             fontsize=9, va="top")
    ax = fig.add_axes((0.02, 0.05, 0.56, 0.83))
    colours = {pid: gr.STRIP_FULL if kind == "strip" else gr.HOLDER_FULL
               for pid, kind in zip(scene.ids, scene.kinds, strict=True)}
    gr.draw_scene(ax, scene, colours)
    # one label per spring (its strips are engraved S<spring>.<n>) and per holder piece
    labels = []
    if springs is not None:
        for spring in springs.springs:
            mine = [s.id for s in spring.sub_springs if s.id in scene.anchors]
            if mine:
                mid = mine[len(mine) // 2]
                labels.append((f"{spring.id} ({mine[0]}..{mine[-1]})" if len(mine) > 1
                               else mine[0], scene.anchors[mid], LABEL_COLOURS["strip"]))
    for pid, kind in zip(scene.ids, scene.kinds, strict=True):
        if kind == "holder":
            labels.append((pid, scene.anchors[pid], LABEL_COLOURS["holder"]))
    gr.callouts(ax, labels, fontsize=7)
    lines = [w for line in _parts_text(cam)
             for w in (textwrap.wrap(line, 64, subsequent_indent="    ",
                                     drop_whitespace=False) or [""])]
    fig.text(0.6, 0.88, "\n".join(lines), fontsize=7.5, va="top", family="monospace")


def _step_page(fig, step: Step, n_steps: int, cam, scene, springs, done: set, refs):
    from springcam.export import guide_render as gr

    fig.text(0.03, 0.965, f"Step {step.number} of {n_steps}: {step.title}", fontsize=12,
             weight="bold", va="top")
    lines, size, text_h = _fit_text(step.text)
    y0 = max(0.2, text_h + 0.05)  # pictures above the text
    fig.text(0.04, y0 - 0.03, "\n".join(lines), fontsize=size, va="top", ha="left")
    top = 0.92
    ax = fig.add_axes((0.01, y0, 0.56, top - y0))
    colours = _colours_upto(scene, done, list(step.added), full=step.kind == "finish")
    gr.draw_scene(ax, scene, colours)
    hold = cam.holders
    labels = [(pid, scene.anchors[pid], colours[pid]) for pid in step.added
              if pid in scene.anchors]
    if step.kind == "strip" and step.added:
        sid = step.added[0]
        mine = refs.get(sid, [])
        pieces = list(dict.fromkeys(r.piece_id for r in mine))
        labels += [(pid, scene.anchors[pid], (0.2, 0.28, 0.42)) for pid in pieces
                   if pid in scene.anchors]
        _piece_panels(fig, cam, hold, pieces[:PIECES_DRAWN], sid, mine, colours[sid]
                      if sid in colours else gr.highlight(0), (0.58, y0, 0.41, top - y0))
    elif step.kind == "holders":
        tv = fig.add_axes((0.6, y0 + 0.02, 0.38, top - y0 - 0.04))
        gr.set_title(tv, "Top view (looking down). 0° = +x of the model; angles counter-\n"
                     "clockwise; arrowhead = the way the plate's engraving reads", fontsize=7)
        gr.draw_top_view(tv, hold, springs, {pid: colours[pid] for pid in step.added},
                         marks=[c.xy for c in crossings(hold) if set(c.pieces) & set(step.added)])
    elif step.kind == "finish":
        labels = [(pid, scene.anchors[pid], LABEL_COLOURS[kind])
                  for pid, kind in zip(scene.ids, scene.kinds, strict=True)
                  if pid in scene.anchors and len(scene.ids) <= 24]
        if hold is not None and hold.pieces:
            tv = fig.add_axes((0.6, y0 + 0.02, 0.38, top - y0 - 0.04))
            gr.set_title(tv, "Top view of every plate (looking down). 0° = +x of the model;\n"
                         "angles counter-clockwise; arrowhead = the way the engraving reads",
                         fontsize=7)
            groups = holder_groups(hold)
            gr.draw_top_view(tv, hold, springs, {p.id: gr.highlight(k)
                                                 for k, g in enumerate(groups) for p in g},
                             marks=[c.xy for c in crossings(hold)])
    gr.callouts(ax, labels, fontsize=7)


def _piece_panels(fig, cam, hold, pieces, sid, refs, colour, rect):
    from springcam.export import guide_render as gr

    if not pieces:
        return
    n = len(pieces)
    cols = 1 if n == 1 else 2
    rows = int(np.ceil(n / cols))
    x0, y0, w, h = rect
    fig.text(x0 + 0.01, y0 + h + 0.005, f"Holder pieces as cut, engraved face towards you;\n"
             f"{sid}'s notches filled, numbered from the bottom of each edge", fontsize=7,
             va="bottom")
    parts = {p.id: p for p in cam.parts}
    for i, pid in enumerate(pieces):
        r, c = divmod(i, cols)
        cell = (x0 + c * w / cols, y0 + h - (r + 1) * h / rows, w / cols, h / rows * 0.92)
        mine = [(ref.notch, ref.number) for ref in refs if ref.piece_id == pid]
        gr.draw_piece(fig, cell, parts.get(pid), hold.piece(pid), mine, colour, title=pid,
                      layer=i)


def _cut_page(fig, cam, step: Step, n_steps: int) -> None:
    _sheet_page(fig, cam, next(s for s in cam.sheets if s.id == step.sheet),
                f"Step {step.number} of {n_steps}: {step.title}")
    fig.text(0.06, 0.02, "\n".join(textwrap.wrap(step.text, 170)), fontsize=7.5)


def pages(cam, springs=None):
    """Every page of the guide, in order, as a function that draws it on a new matplotlib
    ``Figure`` (a generator). A page not drawn costs only its step's bookkeeping: several
    processes can draw one guide, each its own pages (``guide_share``)."""
    from matplotlib.figure import Figure

    from springcam.export import guide_render as gr

    springs = springs if springs is not None else getattr(cam, "springs", None)
    hold = cam.holders
    all_steps = build_steps(cam, springs)
    d = float(springs.d) if springs is not None else 1.0
    refs = notch_refs(hold, d)
    n = len(all_steps)
    made: dict = {}

    def scene():  # the 3D scene of every part (0.2 s), made by the first page that shows it
        if "scene" not in made:
            t = cam.spring_profile.thickness_mm if cam.spring_profile is not None else 1.0
            made["scene"] = gr.build_scene(hold, springs, strip_thickness=float(t))
        return made["scene"]

    def page(draw, *args):
        def make():
            fig = Figure(figsize=A4_LANDSCAPE)
            draw(fig, *args)
            return fig
        return make

    yield page(lambda fig: _cover(fig, cam, scene(), springs, n))
    done: set[str] = set()
    pending_text: list[Step] = []
    for step in all_steps:
        if step.kind == "cut":
            yield page(_cut_page, cam, step, n)
            continue
        if step.kind == "orient":  # text only: printed with the next step
            pending_text.append(step)
            continue
        if pending_text:
            step = Step(step.number, step.kind, step.title,
                        " ".join(f"(Step {s.number}: {s.title}. {s.text})"
                                 for s in pending_text) + " " + step.text,
                        step.added, step.sheet, step.at)
            pending_text = []
        shown = None if step.kind == "finish" else frozenset(done)  # None: every part
        yield page(lambda fig, step=step, shown=shown: _step_page(
            fig, step, n, cam, scene(), springs,
            set(scene().ids) if shown is None else shown, refs))
        done |= set(step.added)


def figures(cam, springs=None):
    """Every page of the guide as a matplotlib ``Figure``, in order (a generator)."""
    for make in pages(cam, springs):
        yield make()


@contextlib.contextmanager
def _gc_paused():
    """Python's cyclic garbage collector off inside (as it was, after).

    A guide makes some 10^5 matplotlib objects (artists, transforms, paths) that live for a
    page; each full collection the allocations trigger walks all of them and cost 10-15 % of
    the guide. The pages' garbage (about 30 MB) is collected after, at the next collection.
    """
    was = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if was:
            gc.enable()


def _metadata(cam) -> dict:
    """The guide's PDF metadata (its subject lists the part ids)."""
    return {"Title": "springcam assembly guide", "Creator": "springcam",
            "Subject": "parts: " + " ".join(p.id for p in cam.parts)}


def assembly_pdf(cam, springs=None) -> bytes:
    """The guide as PDF bytes (nothing written)."""
    return guide_share(cam, lambda i: True, springs)[1]


def guide_share(cam, claim, springs=None) -> tuple[tuple[int, ...], bytes]:
    """(page indices, PDF of those pages): the pages of the guide that ``claim(i)`` takes
    (i = 0 for the cover; asked in order, each when the page before is done), drawn here.
    Processes that each claim the next page no other has taken draw one guide together,
    each as fast as it can (``join_shares``). No pages: (), b""."""
    from matplotlib.backends.backend_pdf import PdfPages

    buf = io.BytesIO()
    taken: list[int] = []
    with _gc_paused(), PdfPages(buf, metadata=_metadata(cam)) as pdf:
        for i, make in enumerate(pages(cam, springs)):
            if claim(i):
                taken.append(i)
                pdf.savefig(make(), dpi=RASTER_DPI)
    return tuple(taken), (buf.getvalue() if taken else b"")


def join_shares(cam, shares) -> bytes:
    """One guide from the ``guide_share`` of each process that drew a part of it, its
    pages in order (pypdf; a share that has every page is the guide as it is)."""
    shares = [(idx, pdf) for idx, pdf in shares if idx]
    if len(shares) == 1:
        return shares[0][1]
    from pypdf import PdfReader, PdfWriter

    readers = [(idx, PdfReader(io.BytesIO(pdf))) for idx, pdf in shares]
    order = sorted(((i, r, k) for idx, r in readers for k, i in enumerate(idx)),
                   key=lambda t: t[0])
    if [i for i, _, _ in order] != list(range(len(order))):
        raise ValueError(f"the guide's shares hold pages {[i for i, _, _ in order]}")
    out = PdfWriter()
    for _, reader, k in order:
        out.add_page(reader.pages[k])
    # the first share's (matplotlib's producer and date), the guide's title and subject
    out.add_metadata({**(readers[0][1].metadata or {}),
                      **{f"/{key}": value for key, value in _metadata(cam).items()}})
    buf = io.BytesIO()
    out.write(buf)
    return buf.getvalue()


__all__ = ["Crossing", "NotchRef", "Step", "assembly_pdf", "build_steps", "crossings",
           "figures", "guide_share", "holder_groups", "holder_steps", "join_shares",
           "notch_refs", "notch_summary", "pages", "piece_edges", "steps", "tick_order"]
