"""make_cam / export_cam / cam_summary: the CAM stage end to end (no mesh pipeline needed)."""

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from springcam import pipeline
from springcam.cam.samples import spiral_spring_set, spiral_sub_spring
from springcam.errors import LayoutError
from springcam.export.gcode import check_gcode
from springcam.geometry.model import Spring, SpringSet
from springcam.params import load_profile


def _cone_case():
    from springcam.cam.samples import cone_shape
    from springcam.geometry.springs import make_springs
    from springcam.params import spring_params

    shape = cone_shape()
    return make_springs(shape, spring_params(d=3.0, a_min=0.25)), shape


@pytest.fixture(scope="module")
def cam():
    return pipeline.make_cam(spiral_spring_set(4), cut_style="single")


def test_make_cam_parts_sheets_jobs(cam):
    assert [p.id for p in cam.parts] == ["S1.1", "S1.2", "S1.3", "S1.4"]
    assert cam.cut_style == "single"
    assert len(cam.jobs) == len(cam.sheets) == len(cam.stats)
    placed = sorted(p.part_id for s in cam.sheets for p in s.placements)
    assert placed == sorted(p.id for p in cam.parts)
    for st, job in zip(cam.stats, cam.jobs, strict=True):
        assert st.cut_length_mm == pytest.approx(job.length_mm("cut"), abs=1e-2)
        assert st.estimated_s > 0
    assert cam.cut_length_by_style["single"] < cam.cut_length_by_style["strip"]
    assert set(cam.timings_s) >= {"cam: strips", "cam: layout", "cam: toolpaths"}


def test_export_cam_writes_sheets_and_guide(cam, tmp_path):
    ex = pipeline.export_cam(cam, tmp_path, origin=(0, 10))
    sid = cam.sheets[0].id
    assert ex["sheets"][sid]["files"] == [f"sheets/{sid}.svg", f"sheets/{sid}.dxf",
                                          f"sheets/{sid}.gcode"]
    text = (tmp_path / "sheets" / f"{sid}.gcode").read_text()
    assert check_gcode(text) == []
    assert ex["sheets"][sid]["gcode_lines"] == len(text.splitlines())
    assert ex["sheets"][sid]["gcode_bytes"] == len(text.encode())
    assert (tmp_path / "assembly.pdf").read_bytes().startswith(b"%PDF")
    summary = pipeline.cam_summary(cam, ex)
    json.dumps(summary)
    assert summary["parts"] == {"spring": 4, "holder": 0}
    sh = summary["sheets"][0]
    assert set(sh) >= {"id", "material", "size_mm", "files", "part_ids", "cut_length_mm",
                       "engrave_length_mm", "utilisation", "gcode_lines", "gcode_bytes"}
    assert sh["size_mm"] == [400.0, 300.0] and sh["material"] == "plywood"
    assert summary["cam"]["strip_cut_length_mm"] == cam.cut_length_by_style
    if sh["full_stops"] is not None:  # GRBL planner model: only the M4 and the M5 stop
        assert sh["full_stops"] <= 2 and sh["estimated_s"] > 0
        # the time shown is the one with the serial line (simulate's expected_s), and says
        # which limit binds
        from springcam.machine.planner import simulate

        sim = simulate(text.splitlines(), cam.machine)
        assert sh["estimated_s"] == pytest.approx(round(sim.expected_s, 2))
        assert sh["time_limited_by"] == ("serial line" if sim.serial_s > sim.time_s
                                         else "planner")  # fmt: skip


def test_narrow_gap_is_refused():
    sub = spiral_sub_spring("S1.1", r0=50, turns=3, d=3.0, g=0.4)
    springs = SpringSet(springs=(Spring(id="S1", sub_springs=(sub,)),), d=3.0, g=0.4, h=8.0,
                        a_min=0.4)
    with pytest.raises(LayoutError, match=r"part S1\.1: gap between windings"):
        pipeline.make_cam(springs)


def test_strips_accepted_while_winding_are_tested_again_only_for_another_profile():
    """The springs stage runs CAM's strip test while it winds (``accepted_by``: the profile
    it used); make_cam trusts that for the same profile and tests again for any other."""
    from springcam.params import DEFAULT_SPRING_PROFILE

    sub = spiral_sub_spring("S1.1", r0=50, turns=3, d=3.0, g=0.4)
    springs = SpringSet(springs=(Spring(id="S1", sub_springs=(sub,)),), d=3.0, g=0.4, h=8.0,
                        a_min=0.4, accepted=True,
                        accepted_by=replace(load_profile(DEFAULT_SPRING_PROFILE), kerf_mm=0.0))
    with pytest.raises(LayoutError, match=r"part S1\.1: gap between windings"):
        pipeline.make_cam(springs)
    with pytest.raises(LayoutError, match=r"part S1\.1: gap between windings"):
        pipeline.make_cam(replace(springs, accepted=False,
                                  accepted_by=load_profile(DEFAULT_SPRING_PROFILE)))
    trusted = replace(springs, accepted_by=load_profile(DEFAULT_SPRING_PROFILE))
    assert pipeline.make_cam(trusted).sheets


def test_each_strip_polygon_has_its_webs_tested_once(monkeypatch):
    """A strip cut as its strip polygon is web-tested by ``_check_cuttable`` (or while it
    was wound, for the same profile), not again by the assembly checks; holders still are."""
    from springcam.cam import webs

    tested = []
    real = webs.thin_webs

    def counting(shape, **kw):
        tested.append(round(float(shape.area), 6))
        return real(shape, **kw)

    monkeypatch.setattr(webs, "thin_webs", counting)
    springs, shape = _cone_case()
    cam = pipeline.make_cam(springs, shape)
    strip_areas = [round(float(p.shape.area), 6) for p in cam.parts if p.role == "spring"]
    assert strip_areas and all(tested.count(a) == 1 for a in strip_areas)
    assert any(round(float(p.shape.area), 6) in tested for p in cam.parts if p.kind == "holder")
    tested.clear()
    pipeline.make_cam(springs, shape, cut_style="single")  # other shapes: tested as parts
    assert all(tested.count(a) == 1 for a in strip_areas)
    assert len(tested) > len(strip_areas)


def test_the_guide_times_are_the_sheet_files_times(cam, tmp_path):
    """``plan`` draws the guide beside the sheet files, from ``sheet_estimates``: the same
    times as ``export_cam`` writes into plan.json."""
    ex = pipeline.export_cam(cam, tmp_path, guide=False, origin=(0.0, 5.0))
    keys = ("estimated_s", "full_stops", "time_limited_by")
    assert pipeline.sheet_estimates(cam, origin=(0.0, 5.0)) == {
        sid: {k: v[k] for k in keys} for sid, v in ex["sheets"].items()}


def test_export_cam_writes_what_it_is_given_rendered_and_timed(cam, tmp_path):
    """The plan renders the G-code once (the guide's worker times it for plan.json too):
    export_cam writes texts and times it is given as it would have made them."""
    own = pipeline.export_cam(cam, tmp_path / "own", guide=False)
    gcode = pipeline.render_cam(cam, formats=("gcode",))
    rest = pipeline.render_cam(cam, formats=("svg", "dxf"))
    rendered = {sid: {**rest[sid], **texts} for sid, texts in gcode.items()}
    timed = pipeline.sheet_estimates(cam, rendered=gcode)
    given = pipeline.export_cam(cam, tmp_path / "given", guide=False, rendered=rendered,
                                estimates=timed)
    assert given == {"files": own["files"], "sheets": own["sheets"]}
    for name in own["files"]:
        if name.endswith(".dxf"):  # its header holds the time it was made
            continue
        assert (tmp_path / "given" / name).read_bytes() == (tmp_path / "own" / name).read_bytes()
    untimed = pipeline.export_cam(cam, tmp_path / "untimed", guide=False, rendered=rendered,
                                  estimates={})
    assert all("estimated_s" not in v for v in untimed["sheets"].values())


def test_part_too_big_for_the_profile_sheet():
    small = replace(load_profile("plywood-3mm"), name="tiny", sheet_mm=(80.0, 80.0))
    with pytest.raises(LayoutError, match=r"part S1\.1 is .* tiny sheet 80 × 80 mm.*--height"):
        pipeline.make_cam(spiral_spring_set(1), spring_profile=small)


def test_holders_strips_and_separate_materials(tmp_path):
    springs, shape = _cone_case()
    holder_prof = replace(load_profile("mdf-3mm"), name="mdf-3mm")
    cam = pipeline.make_cam(springs, shape, holder_profile=holder_prof)
    holders = [p for p in cam.parts if p.kind == "holder"]
    assert len(holders) >= 2 and all(p.engrave for p in holders)  # labelled
    profiles = {s.profile for s in cam.sheets}
    assert profiles == {"plywood-3mm", "mdf-3mm"}
    for s in cam.sheets:
        kinds = {cam.part(p.part_id).kind for p in s.placements}
        assert kinds == ({"holder"} if s.profile == "mdf-3mm" else {"strip"})
    # a tick mark for every contact point of every strip
    contacts = cam.holders.contact_points()
    strip = cam.part(springs.sub_springs[0].id)
    n_ticks = sum(1 for e in strip.engrave if len(e) == 2
                  and np.isclose(np.linalg.norm(e[1] - e[0]), 0.7 * springs.d))
    assert n_ticks >= len(contacts[strip.id])
    ex = pipeline.export_cam(cam, tmp_path)
    assert sorted(ex["sheets"]) == sorted(s.id for s in cam.sheets)


@pytest.mark.slow
def test_plan_writes_cam_files_and_sections(tmp_path, monkeypatch):
    """pipeline.plan with stand-in analyze/optimize stages (a cone, not optimised)."""
    springs, shape = _cone_case()

    def analyze(path, *, stages=None):
        return {"source": str(path)}

    def optimize(analysis, *, a_min=None, stages=None, refuse=None, measure=True):
        return shape

    monkeypatch.setattr(pipeline, "analyze", analyze, raising=False)
    monkeypatch.setattr(pipeline, "optimize", optimize, raising=False)
    monkeypatch.setattr(pipeline, "measured", lambda shape, an: shape)  # nothing real to measure against
    out = tmp_path / "plan"
    result = pipeline.plan("cone.obj", out_dir=out, d=3.0, a_min=0.25, cut_style="single",
                           origin=(0.0, 0.0), dxf_r12=True)
    summary = json.loads((out / "plan.json").read_text())
    assert summary["parts"]["spring"] == len(springs.sub_springs)
    assert summary["parts"]["holder"] >= 2
    assert summary["cam"]["cut_style"] == "single"
    for sh in summary["sheets"]:
        for f in sh["files"]:
            assert (out / f).is_file()
        assert sh["gcode_lines"] > 0 and sh["gcode_bytes"] > 0
    sub = summary["springs"][0]["sub_springs"][0]
    assert sub["sheet"] in {s["id"] for s in summary["sheets"]}
    assert (out / "assembly.pdf").is_file()
    assert {"holders.step", "holders.stl", "assembly.glb"} <= set(result.files)
    assert (out / "holders.step").read_text()[:64].startswith("ISO-10303-21")
    assert "ENTITIES" in (out / summary["sheets"][0]["files"][1]).read_text()
    assert any(k.startswith("cam: ") for k in summary["timings_s"])


def test_holders_step_starts_with_the_holders_and_goes_when_cam_fails(tmp_path, monkeypatch):
    """holders.step is started as soon as CAM has the holders (it is running while the
    sheets are laid out); a plan that fails after that stops it and leaves no trace."""
    from springcam.cam import layout

    springs, shape = _cone_case()
    monkeypatch.setattr(pipeline, "analyze", lambda path, *, stages=None: {}, raising=False)
    monkeypatch.setattr(pipeline, "optimize",
                        lambda an, *, a_min=None, stages=None, refuse=None, measure=True: shape, raising=False)
    monkeypatch.setattr(pipeline, "measured", lambda shape, an: shape)  # nothing real to measure against
    started, seen = [], {}
    real_start = pipeline._StepAhead.start

    def start(self, holders):
        from springcam.export.solids import load_occ

        self.ready = load_occ  # as a plan has it ready when the analysis found the axis
        self.get_ready()
        real_start(self, holders)
        started.append(self)

    def alive(pid) -> bool:  # a process that has not ended (a zombie has)
        try:
            return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
        except FileNotFoundError:
            return False

    def no_room(*a, **kw):
        ahead = started[-1]
        pid = ahead.job.pid if ahead.job is not None else None
        seen["running"] = pid is not None and alive(pid)
        seen["folder"], seen["pid"], seen["job"] = ahead.folder, pid, ahead.job._file
        raise LayoutError("part S1.1 does not fit the sheet; try a smaller --height")

    monkeypatch.setattr(pipeline._StepAhead, "start", start)
    monkeypatch.setattr(layout, "layout_sheets", no_room)
    with pytest.raises(LayoutError):
        pipeline.plan("cone.obj", out_dir=tmp_path / "plan", d=3.0, a_min=0.25)
    assert seen["running"]  # STEP was being written while the layout ran
    assert not alive(seen["pid"]) and not seen["folder"].exists()
    assert not Path(seen["job"]).exists()  # nor the file its job came in
    assert not (tmp_path / "plan").exists()


@pytest.mark.slow
def test_plan_cli_cam_options(tmp_path, monkeypatch):
    from typer.testing import CliRunner

    from springcam.cli import app

    springs, shape = _cone_case()
    monkeypatch.setattr(pipeline, "analyze", lambda path, *, stages=None: {}, raising=False)
    monkeypatch.setattr(pipeline, "optimize", lambda an, *, a_min=None, stages=None, refuse=None, measure=True: shape,
                        raising=False)
    monkeypatch.setattr(pipeline, "measured", lambda shape, an: shape)  # nothing real to measure against
    out = tmp_path / "out"
    res = CliRunner().invoke(app, ["plan", str(tmp_path / "cone.obj"), "--out", str(out),
                                   "--d", "3", "--a-min", "0.25", "--cut-style", "single",
                                   "--holder-profile", "mdf-3mm", "--origin", "0,10",
                                   "--dxf-r12", "--no-progress"])
    assert res.exit_code == 0, res.output
    summary = json.loads((out / "plan.json").read_text())
    assert {s["profile"] for s in summary["sheets"]} == {"plywood-3mm", "mdf-3mm"}
    gcode_file = next(f for f in summary["sheets"][0]["files"] if f.endswith(".gcode"))
    assert "origin X0 Y10" in (out / gcode_file).read_text()
    assert "sheet plywood-3mm-1" in res.output
    bad = CliRunner().invoke(app, ["plan", str(tmp_path / "cone.obj"), "--out", str(out),
                                   "--cut-style", "zigzag", "--no-progress"])
    assert bad.exit_code == 2 and "valid: strip, single" in bad.output


def test_guide_shows_the_plan_json_times(cam, tmp_path, monkeypatch):
    import springcam.export.guide as guide

    seen = {}
    real = guide.assembly_pdf

    def spy(c):
        seen["stats"] = {st.sheet_id: st.estimated_s for st in c.stats}
        return real(c)

    monkeypatch.setattr(guide, "assembly_pdf", spy)
    ex = pipeline.export_cam(cam, tmp_path)
    assert seen["stats"] == {sid: v["estimated_s"] for sid, v in ex["sheets"].items()}
    assert all(v["time_limited_by"] in ("planner", "serial line") for v in ex["sheets"].values())
