"""``springcam optimize``: files written, their contents, and the clean failure path."""

from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh
from typer.testing import CliRunner

from springcam.cli import app
from springcam.export.mesh import ply_bytes
from springcam.export.report import plan_json, shape_section
from springcam.geometry.shapes import revolve

runner = CliRunner()


@pytest.fixture(scope="module")
def bulge(tmp_path_factory):
    from springcam.geometry.intake import import_gpytoolbox

    import_gpytoolbox()  # once, warnings silenced (layering imports it, scipy deprecation)
    z = np.linspace(0.0, 120.0, 25)
    mesh = revolve(40 + 10 * np.sin(z / 120 * np.pi), z, sections=32)
    path = tmp_path_factory.mktemp("mesh") / "bulge.obj"
    mesh.export(path)
    return path


ARGS = ["--axis", "z", "--cones", "2", "--slices", "12", "--faces", "2000", "--no-progress"]


def test_optimize_writes_ply_plan_and_preview(bulge, tmp_path):
    out = tmp_path / "out"
    result = runner.invoke(app, ["optimize", str(bulge), *ARGS, "--out", str(out), "--json"])
    assert result.exit_code == 0, result.output  # the projection is the default
    summary = json.loads(result.stdout)
    plan = json.loads((out / "plan.json").read_text())
    assert plan["shape"] == summary["shape"]
    shape = plan["shape"]
    assert shape["min_fnz"] >= shape["a_min"] - 1e-6 == 0.2 - 1e-6
    assert 0 < shape["mean_deviation_mm"] <= shape["max_deviation_mm"] < 30
    assert shape["optimizer"] == "projection" == shape["solver_status"]
    assert shape["fallbacks"] == []
    fid = shape["fidelity"]
    assert 0 < fid["mean_mm"] <= fid["p95_mm"] <= fid["max_mm"] < 30
    assert fid["mean_rel_height"] == pytest.approx(fid["mean_mm"] / 200.0, abs=1e-3)
    assert plan["analysis"]["cones"] == 2 and len(plan["analysis"]["f"]) == plan["analysis"]["layers"]
    assert "shape: fields" in plan["timings_s"] and "shape: ipopt" not in plan["timings_s"]
    ply = trimesh.load(out / "optimized.ply", process=False)
    assert len(ply.faces) == shape["faces"] and len(ply.vertices) == shape["vertices"]
    assert ply.bounds[1][2] == pytest.approx(200.0, abs=1e-3)  # spring frame, mm
    png = (out / "preview" / "shape.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.slow
def test_ipopt_the_paper_formulation_on_request(bulge, tmp_path):
    out = tmp_path / "out"
    result = runner.invoke(app, ["optimize", str(bulge), *ARGS, "--out", str(out), "--json",
                                 "--optimizer", "ipopt"])
    assert result.exit_code == 0, result.output
    shape = json.loads((out / "plan.json").read_text())["shape"]
    assert shape["optimizer"] == "ipopt" and shape["solver_status"] in ("optimal", "acceptable",
                                                                         "converged")
    assert shape["min_fnz"] >= shape["a_min"] - 1e-6
    assert shape["fidelity"]["mean_mm"] > 0  # measured the same way as for the projection


def test_unknown_optimizer_fails_cleanly(bulge, tmp_path):
    out = tmp_path / "out"
    result = runner.invoke(app, ["optimize", str(bulge), *ARGS, "--out", str(out),
                                 "--optimizer", "newton"])
    assert result.exit_code == 2
    assert "optimizer" in result.output and "Traceback" not in result.output
    assert not out.exists() or not any(out.iterdir())


def test_impossible_settings_fail_cleanly_and_write_nothing(bulge, tmp_path):
    out = tmp_path / "out"
    result = runner.invoke(app, ["optimize", str(bulge), *ARGS, "--out", str(out), "--a-min", "1.0"])
    assert result.exit_code == 2
    assert "--a-min" in result.output and "Traceback" not in result.output
    assert not out.exists() or not any(out.iterdir())
    assert not list(tmp_path.glob(".*partial"))


def test_ply_bytes_round_trip_with_vertex_scalars():
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float)
    f = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    data = ply_bytes(v, f, vertex_scalars={"displacement": np.arange(4.0)})
    assert b"property float displacement" in data
    mesh = trimesh.load(trimesh.util.wrap_as_stream(data), file_type="ply", process=False)
    assert np.allclose(mesh.vertices, v) and np.array_equal(mesh.faces, f)
    with pytest.raises(ValueError):
        ply_bytes(v, f, vertex_scalars={"d": np.arange(3.0)})


def test_shape_section_is_json_ready():
    from springcam.geometry.model import Segmentation
    from springcam.geometry.shape_opt import optimize_shape
    from springcam.geometry.shapes import layered_revolution

    lm = layered_revolution(lambda z: 60 - 0.4 * z, height=120, slices=5, sections=12)
    f = np.array([-1] + [1] * (lm.n_layers - 1))
    seg = Segmentation(f=f, cones=2, mismatch=0.0, switches=1,
                       branches=(tuple(range(lm.n_layers)),), parts_lower_bound=2)
    section = shape_section(optimize_shape(lm, seg))
    assert set(section) >= {"min_fnz", "a_min", "max_deviation_mm", "mean_deviation_mm",
                            "iterations", "solver_status"}
    json.loads(plan_json({"shape": section}))


def test_a_failed_optimiser_hands_over_to_the_other_and_says_so(bulge, monkeypatch):
    """IPOPT failing is not the end: the projection runs, is verified, and the fallback is
    recorded; when both fail, the first optimiser's error is what the user sees."""
    from springcam import pipeline
    from springcam.errors import SolverError
    from springcam.geometry import shape_opt

    def fails(*args, **kwargs):
        raise SolverError("IPOPT stalled (test)")

    monkeypatch.setattr(shape_opt, "optimize_shape", fails)
    an = pipeline.analyze(bulge, axis="z", cones=2, slices=12, face_budget=2000)
    shape = pipeline.optimize(an, optimizer="ipopt")
    assert shape.optimizer == "projection"
    assert len(shape.fallbacks) == 1 and "ipopt failed (IPOPT stalled (test))" in shape.fallbacks[0]
    assert shape.min_fnz >= 0.2 - 1e-6 and shape.fidelity is not None

    from springcam.geometry import projection

    def also_fails(*args, **kwargs):
        raise SolverError("projection failed (test)")

    monkeypatch.setattr(projection, "project_shape", also_fails)
    with pytest.raises(SolverError, match="IPOPT stalled"):
        pipeline.optimize(an, optimizer="ipopt")
