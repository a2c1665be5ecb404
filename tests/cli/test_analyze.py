import json

import numpy as np
import pytest
from typer.testing import CliRunner

from springcam import pipeline
from springcam.cli import app

runner = CliRunner()

KEYS = {"axis", "scale", "slices", "layers", "branches", "cones", "parts_lower_bound", "mismatch", "timings_s"}


@pytest.fixture
def fast_layering(monkeypatch, quick_layering):
    """The remesher replaced by the quick layering (the CLI is under test, not the remesh)."""
    layering = pytest.importorskip("springcam.geometry.layering")
    calls = []

    def layer_mesh(vertices, faces, *, slices=30, face_budget=10_000):
        calls.append({"slices": slices, "face_budget": face_budget})
        return quick_layering(vertices, faces, slices=slices)

    monkeypatch.setattr(layering, "layer_mesh", layer_mesh)
    return calls


def test_json_has_the_keys(shape_file, fast_layering):
    path = shape_file("cone")
    result = runner.invoke(app, ["analyze", str(path), "--json", "--slices", "24", "--height", "150"])
    assert result.exit_code == 0, result.output
    out = json.loads(result.stdout)
    assert KEYS <= set(out)
    assert out["parts_lower_bound"] == 1 and out["cones"] == 4 and out["slices"] == 24
    assert out["branches"] == 1 and out["layers"] == 25
    assert np.allclose(out["axis"], (0, 0, 1), atol=0.02)
    assert out["height_mm"] == pytest.approx(150.0)
    assert {"intake", "axis", "layering", "segmentation"} <= set(out["timings_s"])
    assert out["axis_searched"] and out["directions_tried"] >= 100
    work = out["working_copy"]  # a small mesh is its own working copy, and says so
    assert not work["decimated"] and work["faces"] == work["input_faces"] == out["input"]["faces"]
    assert work["axis_scored_faces"] <= work["faces"] and "faces of" in work["text"]
    assert fast_layering == [{"slices": 24, "face_budget": 10_000}]


def test_text_report_and_preview(shape_file, tmp_path, fast_layering):
    path = shape_file("hourglass", suffix=".obj")
    png = tmp_path / "out" / "hourglass.png"
    result = runner.invoke(app, ["analyze", str(path), "--axis", "0,0,1", "--cones", "3", "--preview", str(png)])
    assert result.exit_code == 0, result.output
    text = result.stdout
    for word in ("axis", "scale", "layers", "branch", "K = 3", "≥ 2 packable", "mismatch", "time"):
        assert word in text
    assert "given" in text and "runner-up" not in text
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert [p.name for p in png.parent.iterdir()] == ["hourglass.png"]  # no temporary left


def test_given_axis_skips_the_search(shape_file, fast_layering):
    result = runner.invoke(app, ["analyze", str(shape_file("cone")), "--axis", "x", "--json"])
    assert result.exit_code == 0, result.output
    out = json.loads(result.stdout)
    assert out["axis"] == [1.0, 0.0, 0.0] and not out["axis_searched"] and out["runner_ups"] == []


@pytest.mark.parametrize(
    "args, message",
    [
        (["MISSING"], "not found"),
        (["GARBAGE"], "STL"),
        (["CONE", "--axis", "1,2"], "axis"),
        (["CONE", "--cones", "0"], "cones"),
        (["CONE", "--slices", "0"], "slices"),
        (["CONE", "--height", "-5"], "height"),
        (["CONE", "--solidify", "1"], "resolution"),
        (["CONE", "--preview", "PNGDIR/out.jpg"], "PNG"),
    ],
)
def test_bad_input_exits_2_with_one_line(tmp_path, shape_file, fast_layering, args, message):
    garbage = tmp_path / "garbage.stl"
    garbage.write_bytes(b"\x00\x01 definitely not an stl file" * 7)
    subst = {
        "MISSING": str(tmp_path / "missing.obj"),
        "GARBAGE": str(garbage),
        "CONE": str(shape_file("cone")),
        "PNGDIR/out.jpg": str(tmp_path / "png" / "out.jpg"),
    }
    argv = [subst.get(a, a) for a in args]
    if "--preview" not in argv:
        argv += ["--preview", str(tmp_path / "p" / "x.png")]
    before = sorted(p.name for p in tmp_path.rglob("*"))
    result = runner.invoke(app, ["analyze", *argv])
    assert result.exit_code == 2, result.output
    err = result.stderr.strip()
    assert message in err and len(err.splitlines()) == 1 and "Traceback" not in result.output
    assert sorted(p.name for p in tmp_path.rglob("*")) == before  # nothing written


def test_flat_mesh_exits_2(meshes_dir, tmp_path):
    png = tmp_path / "woody.png"
    result = runner.invoke(app, ["analyze", str(meshes_dir / "woody.obj"), "--json", "--preview", str(png)])
    assert result.exit_code == 2
    assert "flat" in result.stderr and result.stdout == ""
    assert not png.exists()


def test_analyze_returns_the_stages(shape, fast_layering):
    from springcam.geometry.model import InputMesh

    cone = shape("cone")
    stages = pipeline.Stages()
    a = pipeline.analyze(InputMesh(cone.vertices, cone.faces), axis="z", slices=20, stages=stages)
    assert a.axis_choice is None and np.allclose(a.axis, (0, 0, 1))
    assert a.segmentation.parts_lower_bound == 1 and a.layered.n_layers == 21
    assert set(stages.timings_s) == {"axis", "frame", "layering", "segmentation"}
    assert a.features is None  # the minimum-feature filter runs only when asked (or needed)


@pytest.mark.slow
def test_end_to_end_with_the_remesher(shape_file):
    pytest.importorskip("springcam.geometry.layering")
    result = runner.invoke(app, ["analyze", str(shape_file("hourglass")), "--json"])
    assert result.exit_code == 0, result.output
    out = json.loads(result.stdout)
    assert out["parts_lower_bound"] == 2 and out["branches"] == 1
    assert np.allclose(np.abs(out["axis"]), (0, 0, 1), atol=0.02)


def test_min_feature_option_reports_what_it_removed(tmp_path, box_with_tail):
    import trimesh

    src = box_with_tail
    path = tmp_path / "tail.stl"
    trimesh.Trimesh(src.vertices, src.faces).export(path)
    base = ["analyze", str(path), "--axis", "z", "-L", "12", "--faces", "3000", "--no-progress"]
    result = runner.invoke(app, [*base, "--min-feature", "2.7", "--json"])
    assert result.exit_code == 0, result.output
    feat = json.loads(result.stdout)["features"]
    assert feat["applied"] and feat["size_mm"] == 2.7 and feat["removed_mm"] > 10
    text = runner.invoke(app, [*base, "--min-feature", "2.7"]).stdout
    assert "thinner than 2.7 mm across" in text and "--min-feature 0 keeps them" in text
    plain = json.loads(runner.invoke(app, [*base, "--json"]).stdout)
    assert plain["features"] is None
    bad = runner.invoke(app, [*base, "--min-feature", "-1"])
    assert bad.exit_code == 2 and "--min-feature -1 is out of range" in bad.stderr


def test_json_and_plan_record_the_whole_spring_frame(shape, tmp_path):
    """scale·R·p_input + offset from the recorded numbers lands the input where the layered
    mesh is (the real remesher: it moves vertices along the surface, not the surface)."""
    import trimesh

    from springcam.export.report import analysis_section, plan_json
    from springcam.geometry.intake import read_mesh

    cone = shape("cone")  # 120 mm tall along +z; tilted, moved and in metres here
    rot = trimesh.transformations.rotation_matrix(0.7, (1.0, 2.0, 0.5))[:3, :3]
    cone.vertices = 0.001 * cone.vertices @ rot.T + (3.0, -2.0, 0.5)
    path = tmp_path / "cone.stl"
    cone.export(str(path))
    axis = ",".join(f"{c:.12f}" for c in rot @ (0.0, 0.0, 1.0))
    args = ["--axis", axis, "--slices", "12", "--height", "150", "--faces", "3000"]
    result = runner.invoke(app, ["analyze", str(path), "--json", *args])
    assert result.exit_code == 0, result.output
    frame = json.loads(result.stdout)["frame"]
    R, scale, offset = np.array(frame["rotation"]), frame["scale"], np.array(frame["offset"])
    assert np.allclose(R @ R.T, np.eye(3), atol=1e-12) and np.linalg.det(R) > 0
    assert scale == pytest.approx(150.0 / 0.12, rel=1e-5)  # the STL holds float32
    src, faces = read_mesh(path)  # the input as the file holds it (STL: float32)
    src = np.asarray(src, dtype=np.float64)
    mapped = scale * src @ R.T + offset
    a = pipeline.analyze(path, axis=axis, slices=12, height_mm=150.0, face_budget=3000)
    layered = np.asarray(a.layered.vertices)
    lo, hi = layered.min(axis=0), layered.max(axis=0)
    assert np.allclose(mapped.min(axis=0), lo, atol=0.01 * 150) and np.allclose(
        mapped.max(axis=0), hi, atol=0.01 * 150)
    assert mapped[:, 2].min() == pytest.approx(0.0, abs=1e-6)
    assert np.ptp(mapped[:, 2]) == pytest.approx(150.0, rel=1e-9)
    # every layered vertex lies on the mapped input surface (within the remesh's tolerance)
    mapped_mesh = trimesh.Trimesh(mapped, faces, process=False)
    _, dist, _ = trimesh.proximity.closest_point(mapped_mesh, layered[:: max(1, len(layered) // 300)])
    assert dist.max() < 0.01 * 150
    # plan.json's analysis section carries the same frame, exactly
    section = json.loads(plan_json({"analysis": analysis_section(a)}))["analysis"]
    assert section["frame"] == frame


def test_recorded_frame_maps_the_file_even_when_intake_rescaled_it(shape, tmp_path):
    """A model far from the origin in huge units is moved and rescaled by intake; the
    recorded frame still maps the file's own coordinates onto the spring frame."""
    from springcam.geometry.intake import read_mesh

    cone = shape("cone")
    cone.vertices = 1e27 * cone.vertices + (5e30, -2e30, 1e30)
    path = tmp_path / "huge.ply"
    cone.export(str(path))
    result = runner.invoke(app, ["analyze", str(path), "--json", "--axis", "0,0,1",
                                 "--slices", "10", "--height", "120", "--faces", "2000"])
    assert result.exit_code == 0, result.output
    out = json.loads(result.stdout)
    frame = out["frame"]
    R, scale, offset = np.array(frame["rotation"]), frame["scale"], np.array(frame["offset"])
    src, _ = read_mesh(path)
    src = np.asarray(src, dtype=np.float64)
    mapped = scale * src @ R.T + offset
    assert mapped[:, 2].min() == pytest.approx(0.0, abs=1e-3)
    assert np.ptp(mapped[:, 2]) == pytest.approx(120.0, rel=1e-6)
    assert scale == pytest.approx(120.0 / np.ptp(src[:, 2]), rel=1e-6)
