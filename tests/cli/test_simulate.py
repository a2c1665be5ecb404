"""``springcam simulate``: text and JSON output, settings, errors."""

import json

import pytest
from typer.testing import CliRunner

from springcam.cli import app

runner = CliRunner()

JOB = "G21 G90\nM4 S0\n; operation: cut\nG0 X10 Y10\nG1 X50 S800 F1500\nG1 Y30\nM5\n"


@pytest.fixture
def job(tmp_path):
    path = tmp_path / "job.gcode"
    path.write_text(JOB)
    return path


def test_text_output(job):
    result = runner.invoke(app, ["simulate", str(job)])
    assert result.exit_code == 0, result.output
    assert "estimated time" in result.stdout and "naive" in result.stdout
    assert "7 lines" in result.stdout
    assert "X 10.00…50.00" in result.stdout  # laser-on bounds


def test_json_output_and_settings(job):
    result = runner.invoke(app, ["simulate", str(job), "--json"])
    assert result.exit_code == 0, result.output
    data = json.loads(result.stdout)
    assert {"time_s", "naive_s", "lines", "bounds_mm"} <= set(data)
    assert data["lines"] == 7 and data["bounds_mm"] == [[0, 0], [50, 30]]
    assert data["time_s"] > data["naive_s"] > 0
    assert data["difference_pct"] == pytest.approx(100 * (data["time_s"] / data["naive_s"] - 1))
    slow = runner.invoke(
        app, ["simulate", str(job), "--json", "--setting", "120=50", "-s", "$121=50"]
    )
    assert slow.exit_code == 0, slow.output
    assert json.loads(slow.stdout)["time_s"] > data["time_s"] + 0.5


@pytest.mark.parametrize(
    "args",
    [
        ["missing.gcode"],
        ["{job}", "--setting", "999=1"],
        ["{job}", "--setting", "120=fast"],
        ["{job}", "--setting", "120"],
        ["{job}", "--setting", "110=0"],
        ["{job}", "--machine", "no-such-machine"],
    ],
)
def test_errors_exit_2_with_one_line(job, tmp_path, args, monkeypatch):
    monkeypatch.chdir(tmp_path)
    result = runner.invoke(app, ["simulate"] + [a.format(job=job) for a in args])
    assert result.exit_code == 2
    assert result.stdout == ""
    assert len(result.stderr.strip().splitlines()) == 1 and "error:" in result.stderr
    assert "Traceback" not in result.output


def test_binary_file_is_refused(tmp_path):
    path = tmp_path / "x.gcode"
    path.write_bytes(b"\xff\xfe\x00\x81")
    result = runner.invoke(app, ["simulate", str(path)])
    assert result.exit_code == 2 and "not a text file" in result.stderr


def test_refused_lines_are_reported(tmp_path):
    path = tmp_path / "bad.gcode"
    path.write_text("G1 X10 F100\nG1 X20 Q3\n")
    result = runner.invoke(app, ["simulate", str(path), "--json"])
    assert result.exit_code == 0
    assert json.loads(result.stdout)["errors"][0][:2] == [2, 20]
