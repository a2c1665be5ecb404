"""``springcam plan``: the plan folder (plan.json, springs.obj, optimized.ply, preview)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import trimesh
from typer.testing import CliRunner

from springcam import pipeline, tol
from springcam.cli import app
from springcam.export.springs_obj import read_springs_obj
from springcam.geometry.shapes import layered_revolution
from springcam.geometry.springs import as_cone_shape

runner = CliRunner()
MESHES = Path(__file__).resolve().parents[2].parent / "shared" / "meshes"
HAS_PIPELINE = hasattr(pipeline, "analyze")
H = 120.0


@pytest.fixture
def fake_stages(monkeypatch):
    """analyze/optimize replaced by an hourglass that is already two cones."""
    calls = {}

    def analyze(path, *, slices: int = 31, stages=None):
        calls["analyze"] = {"path": str(path), "slices": slices}
        return layered_revolution(lambda z: 20.0 + 30.0 * np.abs(2 * z / H - 1), height=H,
                                  slices=slices)

    def optimize(analysis, *, a_min: float, stages=None, refuse=None, measure=True):
        calls["optimize"] = {"a_min": a_min}
        return as_cone_shape(analysis)

    monkeypatch.setattr(pipeline, "analyze", analyze, raising=False)
    monkeypatch.setattr(pipeline, "optimize", optimize, raising=False)
    monkeypatch.setattr(pipeline, "measured", lambda shape, an: shape)  # nothing real to measure against
    return calls


def test_plan_writes_the_folder(tmp_path, fake_stages):
    out = tmp_path / "plan"
    result = runner.invoke(app, ["plan", "in.obj", "--out", str(out), "--a-min", "0.3",
                                 "--slices", "31", "--json", "--no-holders"])
    assert result.exit_code == 0, result.output
    summary = json.loads(result.stdout)
    # the shape is optimised with the springs' bound plus a safety margin
    assert fake_stages["optimize"]["a_min"] == pytest.approx(0.3 + tol.SLOPE_MARGIN)
    assert fake_stages["analyze"]["slices"] == 31
    plan = json.loads((out / "plan.json").read_text())
    assert plan["parts"]["spring"] == 2 == summary["parts"]["spring"]
    (spring,) = plan["springs"]
    ids = [s["id"] for s in spring["sub_springs"]]
    assert ids == ["S1.1", "S1.2"]
    # the layout kept: the first one packs on this cone
    assert spring["layout"] == {"tries": 1, "phase_turns": 0.0, "relax_turns": 4.0,
                                "widened_layers": 0, "widest_spacing_mm": 0.0}
    for s in spring["sub_springs"]:
        assert s["turns"] > 1 and s["length_mm"] > 0 and s["min_gap_mm"] >= 0.65
        assert s["z_range"][0] < s["z_range"][1]
    assert plan["spring_params"]["a_min"] == pytest.approx(0.3)
    assert {"springs", "springs: verify"} <= set(plan["timings_s"])
    objs = read_springs_obj((out / "springs.obj").read_text())
    assert list(objs) == ids
    assert all(len(p) > 100 and np.all(np.diff(p[:, 2]) >= -1e-6) for p in objs.values())
    mesh = trimesh.load(out / "optimized.ply", process=False)
    assert len(mesh.faces) > 1000
    # as ``springcam optimize`` writes it: each vertex's displacement and f
    props = mesh.metadata["_ply_raw"]["vertex"]["data"].dtype.names
    assert {"displacement", "f"} <= set(props)
    assert (out / "preview" / "springs.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert not list(tmp_path.glob(".*partial"))


def test_plan_table_output(tmp_path, fake_stages):
    result = runner.invoke(app, ["plan", "in.obj", "--out", str(tmp_path / "p"), "--h", "8",
                                 "--no-progress", "--no-holders"])
    assert result.exit_code == 0, result.output
    assert "2 sub-springs" in result.stdout and "S1.2" in result.stdout


@pytest.mark.slow
def test_plan_with_holders_puts_every_sub_spring_on_a_sheet(tmp_path, fake_stages):
    out = tmp_path / "plan"
    result = runner.invoke(app, ["plan", "in.obj", "--out", str(out), "--a-min", "0.3", "--json"])
    assert result.exit_code == 0, result.output
    plan = json.loads((out / "plan.json").read_text())
    assert plan["parts"]["spring"] == 2 and plan["parts"].get("holder", 0) >= 2
    assert all(s["sheet"] for s in plan["springs"][0]["sub_springs"])
    assert (out / "holders.step").exists() and (out / "springs.obj").exists()


def test_bad_parameters_exit_2_and_write_nothing(tmp_path, fake_stages):
    out = tmp_path / "plan"
    result = runner.invoke(app, ["plan", "in.obj", "--out", str(out), "--a-min", "1.5"])
    assert result.exit_code == 2
    assert "--a-min" in result.output and "Traceback" not in result.output
    assert not out.exists() and "analyze" not in fake_stages
    result = runner.invoke(app, ["plan", "in.obj", "--out", str(out), "--gap", "0.01"])
    assert result.exit_code == 2 and "kerf" in result.output


def test_non_packable_springs_exit_2_naming_the_sub_spring(tmp_path, fake_stages):
    # windings denser than the hourglass' slope allows → the packability proof fails
    out = tmp_path / "plan"
    result = runner.invoke(app, ["plan", "in.obj", "--out", str(out), "--a-min", "0.8"])
    assert result.exit_code == 2, result.output
    assert "sub-spring S1." in result.output and "Traceback" not in result.output
    assert not out.exists()


@pytest.mark.slow
@pytest.mark.skipif(not HAS_PIPELINE, reason="analyze not in this build yet")
def test_plan_real_mesh(tmp_path):
    mesh = MESHES / "spot.obj"
    if not mesh.exists():
        pytest.skip("shared meshes not found")
    result = runner.invoke(app, ["plan", str(mesh), "--out", str(tmp_path / "spot"), "--json"])
    assert result.exit_code == 0, result.output
    plan = json.loads((tmp_path / "spot" / "plan.json").read_text())
    assert plan["parts"]["spring"] >= 1 and plan["packability"]["ok"]


def test_bad_holders_option_exits_2_before_the_geometry(tmp_path, fake_stages):
    out = tmp_path / "plan"
    for bad in ("0", "a,b", str(tmp_path / "missing.toml")):
        result = runner.invoke(app, ["plan", "in.obj", "--out", str(out), "--holders", bad])
        assert result.exit_code == 2, result.output
        assert "--holders" in result.output or "holder layout" in result.output
        assert "Traceback" not in result.output
    assert not out.exists() and "analyze" not in fake_stages


@pytest.mark.slow
def test_plan_holders_angles_and_one_line_per_check(tmp_path, fake_stages):
    out = tmp_path / "plan"
    result = runner.invoke(app, ["plan", "in.obj", "--out", str(out), "--a-min", "0.3",
                                 "--no-progress", "--holders", "30,120"])
    assert result.exit_code == 0, result.output
    lines = [ln.strip() for ln in result.stdout.splitlines() if ln.strip().startswith("check ")]
    assert [ln.split(":")[0] for ln in lines] == ["check webs", "check overlap",
                                                   "check connected", "check stands"]
    assert all(": ok" in ln for ln in lines)
    plan = json.loads((out / "plan.json").read_text())
    check = plan["assembly_check"]
    assert check["ok"] and check["connected"]["ok"] and check["stands"]["ok"]
    assert check["overlap"]["ok"] and check["webs"]["ok"]
    assert check["connected"]["parts"] == plan["parts"]["spring"] + plan["parts"]["holder"]
    assert check["stands"]["margin_mm"] > 0
    assert check["overlap"]["worst"]["depth_mm"] <= check["overlap"]["tolerance_mm"]
    centre = plan["holders"]["centre_mm"]
    main = sorted(p["angle_deg"] for p in plan["holders"]["plates"] if p["origin_mm"] == centre)
    assert main == [30.0, 120.0]


@pytest.mark.slow
def test_plan_says_when_it_lowered_the_default_height_for_the_sheet(tmp_path, shape_file):
    """A profile whose sheet is too small for the cone at 200 mm: plan prints the height it
    chose and why, plan.json keeps it in ``notes`` and its frame; every part fits."""
    text = (Path(__file__).resolve().parents[2] / "profiles" / "plywood-3mm.toml").read_text()
    small = tmp_path / "small-sheet.toml"
    small.write_text(text.replace('name = "plywood-3mm"', 'name = "small-sheet"')
                     .replace("width_mm = 400", "width_mm = 130")
                     .replace("height_mm = 300", "height_mm = 110"))
    out = tmp_path / "plan"
    result = runner.invoke(app, ["plan", str(shape_file("cone")), "--out", str(out), "--cones",
                                 "2", "--spring-profile", str(small), "--no-progress"])
    assert result.exit_code == 0, result.output
    assert "note" in result.output and "instead of 200 mm" in result.output
    summary = json.loads((out / "plan.json").read_text())
    assert summary["notes"] and summary["notes"][0].startswith("height ")
    assert summary["analysis"]["height_mm"] < 200.0
    assert all(sh["id"].startswith("small-sheet") for sh in summary["sheets"])
