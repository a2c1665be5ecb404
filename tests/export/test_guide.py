"""The assembly guide: steps, notch numbers, pictures, and the PDF a person prints."""

from __future__ import annotations

import re
import zlib

import numpy as np
import pytest

from springcam import pipeline
from springcam.cam.samples import spiral_spring_set
from springcam.export import guide_render as gr
from springcam.export.guide import (
    assembly_pdf,
    build_steps,
    crossings,
    figures,
    guide_share,
    holder_groups,
    holder_steps,
    join_shares,
    notch_refs,
    piece_edges,
    steps,
    tick_order,
)

# ----------------------------------------------------------------------------- inputs


def two_cone_plan():
    """Two cones side by side, one spring each, the left one in two sub-springs (the vase's
    case: two strips on the same plate edges), holders cut from the mesh, via ``make_cam``."""
    from springcam.cam.samples import cone_row

    shape, springs = cone_row(2)
    return pipeline.make_cam(springs, shape, spring_profile="plywood-3mm")


@pytest.fixture(scope="module")
def cam():
    return pipeline.make_cam(spiral_spring_set(3))


@pytest.fixture(scope="module")
def hills():
    return two_cone_plan()


@pytest.fixture(scope="module")
def three():
    """Three springs: plates may run through several of them (edges counted from the left)."""
    from springcam.cam.samples import cone_row

    shape, springs = cone_row(3)
    return pipeline.make_cam(springs, shape, spring_profile="plywood-3mm")


def pdf_text(pdf: bytes) -> str:
    """The text shown on the pages: every Flate content stream's Tj / TJ strings (what
    matplotlib's PDF backend writes), one line per text object."""
    out = []
    for m in re.finditer(rb"stream\r?\n(.*?)endstream", pdf, re.S):
        try:
            data = zlib.decompress(m.group(1))
        except zlib.error:
            continue
        for arr in re.finditer(rb"\[(.*?)\]\s*TJ|\(((?:\\.|[^\\)])*)\)\s*Tj", data, re.S):
            chunk = arr.group(1) if arr.group(1) is not None else b"(" + arr.group(2) + b")"
            pieces = re.findall(rb"\(((?:\\.|[^\\)])*)\)", chunk)
            text = b"".join(re.sub(rb"\\(.)", rb"\1", p) for p in pieces)
            out.append(text.decode("latin-1"))
    return "\n".join(out)


def page_count(pdf: bytes) -> int:
    return len(re.findall(rb"/Type\s*/Page\b", pdf))


# ----------------------------------------------------------------------------- steps


def test_steps_cover_every_sheet_and_strip_in_order(cam):
    lines = steps(cam)
    assert [int(re.match(r"(\d+)\.", x).group(1)) for x in lines] == list(range(1, len(lines) + 1))
    text = "\n".join(lines)
    for sh in cam.sheets:
        assert f"sheets/{sh.id}.gcode" in text
    pos = [text.index(f"Strip {sid} ") for sid in ("S1.1", "S1.2", "S1.3")]
    assert pos == sorted(pos)  # bottom to top


@pytest.mark.parametrize("plan", ["hills", "three"])
def test_holder_steps_name_the_engraved_pieces(plan, request):
    hills = request.getfixturevalue(plan)
    hold = hills.holders
    text = "\n".join(steps(hills))
    plates = {p.plate_id for p in hold.pieces}
    pieces = {p.id for p in hold.pieces}
    assert len({sub.spring_id for sub in hills.springs.sub_springs}) >= 2 and len(plates) >= 4
    # every piece is named with the id engraved on it, never by its plate id alone
    for pid in pieces:
        label = hills.part(pid).label
        assert f"engraved '{label}'" in text
    bare = set(re.findall(r"\bH\d+\b(?![a-z])", text))
    assert not bare, f"plates named without their piece letter: {bare}"
    order = holder_steps(hold)
    assert sorted(p.id for _, g in order for p in g) == sorted(pieces)  # each piece once
    placed: set[str] = set()
    for crossing, group in order:
        ids = {p.id for p in group}
        if crossing is not None:  # a step slots its pieces together at one crossing line
            assert ids & set(crossing.pieces)
            assert set(crossing.pieces) <= ids | placed
        placed |= ids
    for crossing in crossings(hold):  # the pieces' planes all pass through the line
        for i in crossing.pieces:
            pl = hold.piece(i).placement
            u, _, w = pl.to_plate([[crossing.xy[0], crossing.xy[1], 0.0]])[0]
            assert abs(w) < 0.1


@pytest.mark.parametrize("plan", ["hills", "three"])
def test_notch_numbers_count_each_edge_from_the_bottom(plan, request):
    hills = request.getfixturevalue(plan)
    hold, d = hills.holders, hills.springs.d
    refs = notch_refs(hold, d)
    total = sum(len(p.notches) for p in hold.pieces)
    assert sum(len(v) for v in refs.values()) == total
    claimed: dict[tuple, str] = {}
    for sid, mine in refs.items():
        for r in mine:
            key = (r.piece_id, r.edge, r.number)
            assert key not in claimed, f"{sid} and {claimed[key]} both claim {key}"
            claimed[key] = sid
    for piece in hold.pieces:
        for edge, notches in piece_edges(piece, d):
            zs = [n.z for n in notches]
            assert zs == sorted(zs)
            # an edge is one side of the plate: all notches cut the same way
            assert len({n.inward for n in notches}) == 1
            numbers = sorted(k for (pid, e, k) in claimed if pid == piece.id and e == edge)
            assert numbers == list(range(1, len(notches) + 1))
    # the two strips of one spring share the plates' edges: the lower strip below the upper
    shared = 0
    for (pid, edge) in {(r.piece_id, r.edge) for r in refs["S1.2"]}:
        lo = [r.number for r in refs["S1.1"] if (r.piece_id, r.edge) == (pid, edge)]
        hi = [r.number for r in refs["S1.2"] if (r.piece_id, r.edge) == (pid, edge)]
        if lo:
            shared += 1
            assert max(lo) < min(hi)
            assert max(hi) == max(k for (p, e, k) in claimed if (p, e) == (pid, edge))
    assert shared >= 2


def test_a_plate_through_two_springs_has_two_edges_per_side():
    from types import SimpleNamespace

    from springcam.cam.holders import Notch

    def notch(u, z, inward, sid):
        return Notch("H1a", sid, u, z, inward, 3.0, 1.2)

    # spring S1 around u = -50, S2 around u = +50: four notched edges on one plate
    notches = [notch(-50 - r, z, 1, "S1.1") for r, z in ((30, 2), (26, 10), (22, 18))]
    notches += [notch(-50 + r, z, -1, "S1.1") for r, z in ((30, 2), (26, 10))]
    notches += [notch(50 - r, z, 1, "S2.1") for r, z in ((28, 4), (24, 12))]
    notches += [notch(50 + r, z, -1, "S2.1") for r, z in ((28, 4), (24, 12), (20, 20))]
    piece = SimpleNamespace(id="H1a", notches=tuple(notches))
    edges = dict(piece_edges(piece, 3.0))
    assert sorted(edges) == ["1st left edge", "1st right edge", "2nd left edge",
                             "2nd right edge"]
    assert {n.sub_spring_id for n in edges["1st left edge"]} == {"S1.1"}  # from the left
    assert {n.sub_spring_id for n in edges["2nd right edge"]} == {"S2.1"}
    assert [n.z for n in edges["2nd right edge"]] == [4, 12, 20]  # bottom to top
    holders = SimpleNamespace(pieces=(piece,))
    refs = notch_refs(holders, 3.0)
    assert [r.number for r in refs["S2.1"] if r.edge == "2nd right edge"] == [1, 2, 3]


def test_strip_step_text_uses_real_ranges(hills):
    text = "\n".join(steps(hills))
    assert not re.search(r"notches (\d+)-\1\b", text)  # never "notches 1 to 1"
    refs = notch_refs(hills.holders, hills.springs.d)
    for r in refs["S1.2"][:3]:
        assert r.piece_id in text
    line = next(x for x in steps(hills) if "Strip S1.2 " in x)
    for (pid, edge) in {(r.piece_id, r.edge) for r in refs["S1.2"]}:
        nums = sorted(r.number for r in refs["S1.2"] if (r.piece_id, r.edge) == (pid, edge))
        rng = f"{nums[0]}-{nums[-1]}" if nums[-1] > nums[0] else f"notch {nums[0]}"
        assert f"{pid} {edge} " in line and rng in line


def test_ticks_follow_the_strip_and_name_its_own_notches(hills):
    hold, d = hills.holders, hills.springs.d
    refs = notch_refs(hold, d)
    for sub in hills.springs.sub_springs:
        ticks = tick_order(hold, sub.id, refs[sub.id])
        assert len(ticks) == sum(c.sub_spring_id == sub.id for c in hold.contacts)
        assert len({id(t) for t in ticks}) == len(ticks)  # one tick per notch
        zs = np.array([t.notch.z for t in ticks])
        assert np.all(np.diff(zs) > -1e-6)  # the strip climbs: ticks go up the plates


# ----------------------------------------------------------------------------- pictures


def test_scene_holds_every_part_and_sees_every_plate(hills):
    scene = gr.build_scene(hills.holders, hills.springs)
    assert sorted(scene.ids) == sorted(p.id for p in hills.parts)
    assert set(scene.anchors) == set(scene.ids)
    assert len(scene.paths) == len(scene.part) == len(scene.kind) == len(scene.shade)
    cam = gr.choose_camera(hills.holders)
    _, _, towards = cam.axes()
    view = np.arctan2(towards[1], towards[0])
    plates = np.array([np.arctan2(p.placement.direction[1], p.placement.direction[0])
                       for p in hills.holders.pieces])
    seen = np.abs(np.sin(view - plates)).min()
    # no plate is seen edge-on (it would be a line in every picture): the camera sees the
    # most edge-on plate about as well as the best azimuth on a fine grid would
    fine = np.radians(np.arange(0.0, 180.0, 0.25))
    best = np.abs(np.sin(fine[:, None] - plates[None, :])).min(axis=1).max()
    assert seen > 0.3 and seen >= best - 0.05


def test_thin_numbers_keeps_ends_and_spacing():
    from springcam.cam.holders import Notch

    notches = [(Notch("H1a", "S1.1", 10.0, 2.0 * k, -1, 3.0, 1.2), k + 1) for k in range(30)]
    kept = gr.thin_numbers(notches, 5.0)
    nums = [k for _, k in kept]
    assert nums[0] == 1 and nums[-1] == 30
    zs = np.array([n.z for n, _ in kept])
    assert np.all(np.diff(zs) >= 5.0 - 1e-9)
    assert gr.thin_numbers(notches, 0.1) == notches


def _texts(fig) -> list[str]:
    return [t.get_text() for t in fig.findobj(lambda a: hasattr(a, "get_text"))]


def test_pages_picture_each_step_with_its_parts_highlighted(hills):
    figs = list(figures(hills))
    all_steps = build_steps(hills)
    sheets, groups = len(hills.sheets), len(holder_groups(hills.holders))
    strips = sum(p.kind == "strip" for p in hills.parts)
    # cover + sheets + holder groups + strips + finish (the "orient" note rides along)
    assert len(figs) == 1 + sheets + groups + strips + 1 == len(all_steps)
    drawn = []
    for fig, step in zip(figs[1 + sheets:], [s for s in all_steps
                                              if s.kind in ("holders", "strip", "finish")],
                         strict=True):
        texts = "\n".join(_texts(fig))
        assert f"Step {step.number} of {len(all_steps)}" in texts
        for pid in step.added:
            assert pid in texts  # the added parts are labelled
        coll = [c for ax in fig.axes for c in ax.collections if c.get_rasterized()]
        assert len(coll) == 1
        drawn.append(len(coll[0].get_paths()))
        if step.kind == "holders":
            for piece in hills.holders.pieces:
                if piece.id in step.added:
                    assert f"{piece.placement.angle_deg % 360:.0f}°" in texts
            assert "0°" in texts
    assert drawn == sorted(drawn)  # every step adds to the picture
    scene = gr.build_scene(hills.holders, hills.springs)
    assert drawn[-1] == len(scene.paths)  # the last page shows every part


def test_pdf_pages_and_every_part_id_in_the_text(hills):
    pdf = assembly_pdf(hills)
    assert pdf.startswith(b"%PDF")
    # the cover, then one page per step (the text-only "orient" step rides on the next one)
    assert page_count(pdf) == 1 + len(build_steps(hills)) - 1
    text = pdf_text(pdf)
    for part in hills.parts:
        assert re.search(rf"(?<![\w.]){re.escape(part.id)}(?![\w.]|\.\d)", text), part.id
    assert "0 deg = the x axis of the model" in text.replace("\n", " ") or "0 deg" in text


def test_pdf_without_holders(cam):
    pdf = assembly_pdf(cam)
    n_strips = sum(p.kind == "strip" for p in cam.parts)
    assert page_count(pdf) == 1 + len(cam.sheets) + n_strips + 1
    text = pdf_text(pdf)
    for part in cam.parts:
        assert part.id in text


def _page_texts(pdf: bytes) -> list[str]:
    """The text of each page, in page order (pypdf)."""
    import io

    from pypdf import PdfReader

    return [page.extract_text() for page in PdfReader(io.BytesIO(pdf)).pages]


def test_a_guide_drawn_in_shares_is_the_guide_drawn_whole(hills):
    """Two processes that take pages in turn (here: every third page, the rest) draw one
    guide: joined, its pages are the whole guide's, in order, with its title."""
    import io

    from pypdf import PdfReader

    whole = assembly_pdf(hills)
    n = page_count(whole)
    assert n >= 4
    a = guide_share(hills, lambda i: i % 3 == 0)
    b = guide_share(hills, lambda i: i % 3 != 0)
    assert a[0] == tuple(range(0, n, 3)) and len(a[0]) + len(b[0]) == n
    joined = join_shares(hills, [b, a])  # in any order
    assert _page_texts(joined) == _page_texts(whole)
    meta = PdfReader(io.BytesIO(joined)).metadata
    assert meta["/Title"] == "springcam assembly guide"
    assert meta["/Subject"] == "parts: " + " ".join(p.id for p in hills.parts)
    # a share holding every page is the guide as drawn; a missing page is refused
    assert join_shares(hills, [guide_share(hills, lambda i: False), (tuple(range(n)), whole)]) \
        == whole
    with pytest.raises(ValueError, match="pages"):
        join_shares(hills, [a, guide_share(hills, lambda i: i == 1)])
