"""``springcam stream / frame / cut`` through ``typer.testing.CliRunner`` and ``grblsim://``."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
from typer.testing import CliRunner

from springcam.cli import app
from springcam.machine.gcode import clean_line
from springcam.machine.urlhandler import protocol_grblsim as gs

runner = CliRunner()
SIM = "grblsim://?speed=2000"


def gcode(n: int = 120, *, material: str = "plywood (plywood-3mm), 3 mm", sheet: str = "ply-1"):
    head = [
        "; springcam test",
        f"; material: {material}",
        f"; sheet: {sheet} 300 x 200 mm",
        "; machine: grbl, $30=1000 $31=0",
        "G21 G90",
        "M4 S0",
        "G0 X20 Y20",
    ]
    body = [
        f"G1 X{20 + (i % 40) * 0.5:.3f} Y{20 + (i // 40) * 0.5:.3f} F3000 S700" for i in range(n)
    ]
    return head + body + ["M5", "G0 X0 Y0"]


@pytest.fixture
def job_file(tmp_path):
    path = tmp_path / "job.gcode"
    lines = gcode()
    path.write_text("\n".join(lines) + "\n")
    return path, lines


def sent(lines):
    return [c for c in (clean_line(x) for x in lines) if c]


def test_stream_runs_the_whole_file(job_file):
    path, lines = job_file
    res = runner.invoke(app, ["stream", str(path), "--port", SIM])
    assert res.exit_code == 0, res.output
    assert "done" in res.stdout and f"{len(sent(lines))} lines" in res.stdout
    sim = gs.LAST
    assert [e.text for e in sim.executed] == sent(lines)
    assert sim.laser_s == 0 and sim.overflows == 0
    assert not list(path.parent.glob("*.resume.json"))


def test_stream_error_stops_and_writes_a_resume_file(job_file):
    path, lines = job_file
    res = runner.invoke(app, ["stream", str(path), "--port", SIM + "&error_at=60"])
    assert res.exit_code == 2
    assert "last acknowledged line" in res.stderr and "--start-line" in res.stderr
    assert "Traceback" not in res.output
    resume = path.parent / "job.gcode.grblsim.resume.json"  # keyed by job and port
    data = json.loads(resume.read_text())
    assert data["state"] == "stopped" and data["reason"] == "error"
    assert gs.LAST.laser_s == 0 and gs.LAST.resets >= 1
    # resume asks first; "n" leaves the machine alone
    res2 = runner.invoke(app, ["stream", "--resume", str(resume), "--port", SIM], input="n\n")
    assert res2.exit_code == 1 and "re-home" in res2.stderr.lower()
    # --yes: restarts at the resume line with the modal state re-established
    res3 = runner.invoke(app, ["stream", "--resume", str(resume), "--port", SIM, "--yes"])
    assert res3.exit_code == 0, res3.output
    ex = [e.text for e in gs.LAST.executed]
    start = data["resume_line"]
    assert ex[-len(lines[start - 1 :]) :] == sent(lines[start - 1 :])
    assert "M4S700" in ex[: len(ex) - len(lines[start - 1 :])]
    assert not resume.exists()


def test_stream_start_line_confirmed(job_file):
    path, lines = job_file
    res = runner.invoke(app, ["stream", str(path), "-p", SIM, "--start-line", "50"], input="y\n")
    assert res.exit_code == 0, res.output
    ex = [e.text for e in gs.LAST.executed]
    assert ex[-len(lines[49:]) :] == sent(lines[49:]) and ex[0] == "M5"


@pytest.mark.parametrize(
    "query, match",
    [
        ("&s32=0", "laser mode is off"),
        ("&s30=255", "S max $30=255"),
        ("&s130=30", "outside the bed"),
    ],
)
def test_stream_refusals(job_file, query, match):
    path, _ = job_file
    res = runner.invoke(app, ["stream", str(path), "--port", SIM + query])
    assert res.exit_code == 2 and match in res.stderr
    assert gs.LAST.received == ["$$"]


def test_stream_input_errors(tmp_path):
    bad = tmp_path / "bad.gcode"
    bad.write_text("G21\nG1 X" + "1" * 90 + "\n")
    res = runner.invoke(app, ["stream", str(bad), "--port", SIM])
    assert res.exit_code == 2 and "line 2" in res.stderr and "79" in res.stderr
    res = runner.invoke(app, ["stream", str(tmp_path / "none.gcode"), "--port", SIM])
    assert res.exit_code == 2 and "cannot read" in res.stderr
    res = runner.invoke(app, ["stream", str(bad)])
    assert res.exit_code == 2 and "--port" in res.stderr
    good = tmp_path / "good.gcode"
    good.write_text("G21\nG0 X1\n")
    res = runner.invoke(app, ["stream", str(good), "--port", "grblsim://?bogus=1"])
    assert res.exit_code == 2 and "valid options" in res.stderr
    res = runner.invoke(app, ["stream", str(good), "--port", "/dev/does-not-exist-42"])
    assert res.exit_code == 2 and "cannot open port" in res.stderr


def test_frame_traces_the_box_with_the_laser_off(job_file):
    path, _ = job_file
    res = runner.invoke(app, ["frame", str(path), "--port", SIM])
    assert res.exit_code == 0, res.output
    assert "X 20.0…39.5" in res.stdout and "laser off" in res.stdout
    sim = gs.LAST
    assert sim.executed and not any(e.laser for e in sim.executed)
    assert max(e.position[0] for e in sim.executed) == pytest.approx(39.5)
    res = runner.invoke(app, ["frame", str(path), "--port", SIM, "--power", "2"])
    assert res.exit_code == 0 and {e.s for e in gs.LAST.executed if e.laser} == {20}
    res = runner.invoke(app, ["frame", str(path), "--port", SIM, "--power", "40"])
    assert res.exit_code == 2 and "low power" in res.stderr


@pytest.fixture
def plan(tmp_path):
    sheets = tmp_path / "plan" / "sheets"
    sheets.mkdir(parents=True)
    (sheets / "plywood-3mm-1.gcode").write_text("\n".join(gcode(80, sheet="ply-1")) + "\n")
    (sheets / "felt-2mm-1.gcode").write_text(
        "\n".join(gcode(40, material="felt (felt-2mm), 2 mm", sheet="felt-1")) + "\n"
    )
    return tmp_path / "plan"


def test_cut_dry_run_needs_no_port(plan):
    res = runner.invoke(app, ["cut", str(plan), "--dry-run"])
    assert res.exit_code == 0, res.output
    out = res.stdout
    assert "felt-2mm-1.gcode" in out and "plywood-3mm-1.gcode" in out and "total" in out
    assert "felt (felt-2mm)" in out


def test_cut_every_sheet_with_yes(plan):
    res = runner.invoke(app, ["cut", str(plan), "--machine", "grbl", "--port", SIM, "--yes"])
    assert res.exit_code == 0, res.output
    assert "sheet 1/2" in res.stdout and "sheet 2/2" in res.stdout
    assert res.stdout.index("felt (felt-2mm)") < res.stdout.index("plywood (plywood-3mm)")
    assert res.stdout.count("done") == 2
    assert len(gs.LAST.executed) == len(sent(gcode(40))) + len(sent(gcode(80)))


def test_cut_asks_frame_and_confirmation(plan):
    # sheet 1: frame yes, cut yes; sheet 2: no frame, then refuse → stops, nothing more cut
    res = runner.invoke(app, ["cut", str(plan), "--port", SIM], input="y\ny\nn\nn\n")
    assert res.exit_code == 1
    assert "frame:" in res.stdout and "nothing cut" in res.stdout
    frame_lines = 8  # G90 G21, M5, G0, 4 × G1, M5
    assert len(gs.LAST.executed) == frame_lines + len(sent(gcode(40)))


def test_cut_rejects_what_it_cannot_run(tmp_path):
    mesh = tmp_path / "bunny.obj"
    mesh.write_text("v 0 0 0\n")
    res = runner.invoke(app, ["cut", str(mesh), "--dry-run"])
    # a mesh is planned first: a broken one is refused by intake, and no plan is left behind
    assert res.exit_code == 2 and "error" in res.stderr
    assert not (tmp_path / "bunny-plan").exists()
    res = runner.invoke(app, ["cut", str(tmp_path), "--dry-run"])
    assert res.exit_code == 2 and "no sheets/*.gcode" in res.stderr
    res = runner.invoke(app, ["cut", str(tmp_path / "x.txt"), "--dry-run"])
    assert res.exit_code == 2 and "not found" in res.stderr


def test_cli_import_does_not_load_pyserial():
    code = "import sys, springcam.cli; assert 'serial' not in sys.modules; print('ok')"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0 and out.stdout.strip() == "ok", out.stderr


PAUSED = ["G21 G90", "M4 S0", "G1 X5 F3000 S500", "M0", "G1 X10", "M5", "G0 X0 Y0"]


@pytest.mark.parametrize(("args", "stdin"), [(["--yes"], None), ([], "\n")])
def test_stream_m0_says_it_paused_and_resumes(tmp_path, args, stdin):
    path = tmp_path / "paused.gcode"
    path.write_text("\n".join(PAUSED) + "\n")
    res = runner.invoke(app, ["stream", str(path), "--port", "grblsim://?speed=20", *args],
                        input=stdin)  # fmt: skip
    assert res.exit_code == 0, res.output
    err = " ".join(res.stderr.split())
    assert "pauses 1 time(s) at M0 (line 4)" in err  # said before it starts
    assert "paused at line 4 (M0" in err and "press Enter" in err and "Ctrl-C" in err
    assert ("--yes: resuming" in err) == bool(args)
    assert [e.text for e in gs.LAST.executed] == sent(PAUSED) and gs.LAST.laser_s == 0


def test_simulate_counts_m0_as_a_stop_and_says_it_pauses(tmp_path):
    path = tmp_path / "paused.gcode"
    path.write_text("\n".join(PAUSED) + "\n")
    res = runner.invoke(app, ["simulate", str(path), "--json"])
    data = json.loads(res.stdout)
    assert data["pauses"] == [4] and data["full_stops"] == 3  # M0, M5, the end
    res = runner.invoke(app, ["simulate", str(path)])
    assert "pauses 1 time(s) at M0 (line 4)" in " ".join(res.stdout.split())


def test_stream_time_is_the_serial_bound_estimate(tmp_path):
    from springcam.cli.machine import _clock
    from springcam.machine.planner import simulate
    from springcam.params import load_machine

    lines = ["G21 G90", "G1 F1500"] + [f"G1X{0.01 * i:07.3f}Y1.0" for i in range(1, 2001)]
    path = tmp_path / "dense.gcode"
    path.write_text("\n".join(lines) + "\n")
    sim = simulate([c for c in sent(lines)], load_machine("grbl"))
    assert sim.serial_s > 2 * sim.time_s  # the serial line binds
    res = runner.invoke(app, ["stream", str(path), "--port", SIM])
    assert res.exit_code == 0, res.output
    out = " ".join(res.stdout.split())
    assert f"(simulated {_clock(sim.expected_s)}, serial line-bound)" in out
    dry = runner.invoke(app, ["cut", str(path), "--dry-run"])
    assert _clock(sim.expected_s) in dry.stdout and "serial line" in dry.stdout


def test_resume_files_of_two_runs_are_kept_apart(job_file):
    path, lines = job_file
    folder = path.parent
    res = runner.invoke(app, ["stream", str(path), "--port", SIM + "&error_at=60"])
    assert res.exit_code == 2
    first = folder / "job.gcode.grblsim.resume.json"
    stopped = json.loads(first.read_text())
    assert stopped["state"] == "stopped" and str(first) in " ".join(res.stderr.split())
    # a clean run of the same G-code on the same port keeps the interrupted run's file
    res = runner.invoke(app, ["stream", str(path), "--port", SIM])
    assert res.exit_code == 0, res.output
    assert json.loads(first.read_text()) == stopped
    assert "kept from an earlier stopped run" in res.stderr and str(first) in res.stderr
    assert sorted(p.name for p in folder.glob("*.resume.json")) == [first.name]
    # two interrupted runs on two ports: two files, neither overwrites the other
    res = runner.invoke(app, ["stream", str(path), "--port", "grblsim://?speed=2000&error_at=90",
                              "--machine", "grbl"])  # fmt: skip
    assert res.exit_code == 2
    second = folder / "job.gcode.grblsim.2.resume.json"
    assert json.loads(second.read_text())["last_acked_line"] > stopped["last_acked_line"]
    assert json.loads(first.read_text()) == stopped
    from springcam.machine.stream import resume_path_for

    assert resume_path_for(path, "/dev/ttyUSB0").name == "job.gcode.dev-ttyUSB0.resume.json"
    assert resume_path_for(path, "COM3").name == "job.gcode.COM3.resume.json"
    # resuming from a file finishes the job and removes that file only
    res = runner.invoke(app, ["stream", "--resume", str(first), "--port", SIM, "--yes"])
    assert res.exit_code == 0, res.output
    assert not first.exists() and second.exists()


@pytest.fixture
def read_only(tmp_path, monkeypatch):
    """A folder holding a mesh that cannot be written (chmod; a probe patch under root,
    where chmod does not stop writes)."""
    import os
    import stat

    from springcam.cli import machine as cli_machine

    folder = tmp_path / "share"
    folder.mkdir()
    mesh = folder / "blob.obj"
    mesh.write_text("v 0 0 0\n")
    folder.chmod(stat.S_IRUSR | stat.S_IXUSR)
    real = cli_machine._can_write
    if os.geteuid() == 0:
        monkeypatch.setattr(
            cli_machine, "_can_write", lambda f: f.resolve() != folder.resolve() and real(f)
        )
    assert not cli_machine._can_write(folder)
    yield mesh
    folder.chmod(stat.S_IRWXU)


def test_cut_mesh_in_a_read_only_folder_plans_into_the_working_folder(
    read_only, tmp_path, monkeypatch
):
    from springcam import pipeline

    work = tmp_path / "work"
    work.mkdir()
    monkeypatch.chdir(work)
    seen = {}

    def fake_plan(mesh, *, out_dir, stages=None, **options):  # the pipeline is tested apart
        seen["out_dir"] = out_dir
        sheets = out_dir / "sheets"
        sheets.mkdir(parents=True)
        (sheets / "plywood-3mm-1.gcode").write_text("\n".join(gcode(40)) + "\n")
        return pipeline.PlanResult(str(out_dir), (), {"parts": {"spring": 1}, "sheets": [{}]},
                                   None, {})  # fmt: skip

    monkeypatch.setattr(pipeline, "plan", fake_plan)
    res = runner.invoke(app, ["cut", str(read_only), "--dry-run"])
    assert res.exit_code == 0, res.output
    target = work / "blob-plan"
    assert seen["out_dir"] == target and (target / "sheets" / "plywood-3mm-1.gcode").exists()
    out = " ".join(res.stdout.split())
    assert "is not writable: the plan goes to" in out and str(target) in out
    assert sorted(p.name for p in read_only.parent.iterdir()) == ["blob.obj"]
    # --out still wins; nowhere writable is a one-line refusal
    from springcam.cli.machine import plan_folder

    assert plan_folder(read_only, tmp_path / "x") == (tmp_path / "x", "")
    monkeypatch.chdir(read_only.parent)
    res = runner.invoke(app, ["cut", str(read_only), "--dry-run"])
    assert res.exit_code == 2 and "give --out" in res.stderr and "Traceback" not in res.output


def test_plan_folder_default_is_next_to_the_mesh(tmp_path):
    from springcam.cli.machine import plan_folder

    mesh = tmp_path / "cow.obj"
    mesh.write_text("v 0 0 0\n")
    assert plan_folder(mesh, None) == (tmp_path / "cow-plan", "")
