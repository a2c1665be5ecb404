"""options.RANGES: one range per option, the same refusal from the CLI and the Python API."""

import math

import pytest
from typer.testing import CliRunner

from springcam import options, pipeline
from springcam.cli import app
from springcam.errors import InputError
from springcam.geometry import intake
from springcam.geometry.model import InputMesh
from springcam.options import RANGES, Range, check

runner = CliRunner()


def test_range_texts_and_checks():
    r = Range("--x", 0, 1, lo_open=True, hi_open=True)
    assert r.describe() == "in (0, 1)" and r.problem(0.5) is None
    assert "out of range" in r.problem(0) and "out of range" in r.problem(1.0)
    assert "not finite" in r.problem(math.nan) and "not a number" in r.problem("0.5")
    assert "not a number" in r.problem(True)
    whole = Range("--n", 3, 500, integer=True)
    assert whole.describe() == "3..500" and whole.problem(3) is None and whole.problem(500) is None
    assert "not a whole number" in whole.problem(3.5) and "out of range" in whole.problem(2)
    assert Range("--h", 0, None, lo_open=True, unit="mm").describe() == "> 0 mm"


def test_every_range_is_well_formed():
    for name, r in RANGES.items():
        assert r.flag and r.hint, name
        assert r.lo is None or r.hi is None or r.lo < r.hi, name
        assert r.describe() and "\n" not in r.describe()


def test_intake_uses_the_table_for_solidify():
    assert intake.SOLIDIFY_RANGE == (RANGES["solidify"].lo, RANGES["solidify"].hi)


def test_check_returns_whole_numbers_as_int_and_passes_none():
    assert check("slices", 30.0) == 30 and isinstance(check("slices", 30.0), int)
    assert check("solidify", None, allow_none=True) is None
    with pytest.raises(InputError, match=r"slices 2 is out of range; give a whole number 3\.\.500"):
        check("slices", 2)


@pytest.mark.parametrize("kwargs,flag,value", [
    (dict(slices=2), "--slices", "2"),
    (dict(slices=501), "--slices", "501"),
    (dict(cones=0), "--cones", "0"),
    (dict(height_mm=0.0), "--height", "0"),
    (dict(face_budget=99), "--faces", "99"),
    (dict(solidify=8), "--solidify", "8"),
    (dict(min_feature_mm=-1.0), "--min-feature", "-1"),
])
def test_analyze_api_and_cli_refuse_the_same_values(tmp_path, kwargs, flag, value):
    """``springcam analyze`` and ``pipeline.analyze`` share one range (issue 14: the CLI
    refused --slices 2 in cut but analyze took it)."""
    mesh = InputMesh([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]],
                     [[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    with pytest.raises(InputError) as api:
        pipeline.analyze(mesh, axis="z", **kwargs)
    name = next(iter(kwargs))
    cli = runner.invoke(app, ["analyze", str(tmp_path / "missing.obj"), flag, value])
    assert cli.exit_code == 2 and len(cli.output.strip().splitlines()) == 1
    # the same sentence after the option's name
    assert str(api.value).removeprefix(name) in cli.output.replace(flag, "", 1)


def test_optimize_and_springs_api_use_the_table():
    with pytest.raises(InputError, match="a_min 1 is out of range"):
        pipeline.optimize(None, a_min=1.0)
    with pytest.raises(InputError, match="max_iter 0 is out of range"):
        pipeline.optimize(None, max_iter=0)
    from springcam.params import spring_params

    with pytest.raises(InputError, match=r"h -3 is out of range; give a number in \(0, 10000\] mm"):
        spring_params(h=-3.0)


def test_every_command_sharing_a_flag_refuses_alike(tmp_path):
    """--slices 2 is refused by analyze, optimize, plan and cut with the same line."""
    lines = set()
    for cmd in (["analyze"], ["optimize"], ["plan", "--out", str(tmp_path / "o")],
                ["cut", "--dry-run"]):
        res = runner.invoke(app, [cmd[0], str(tmp_path / "m.obj"), *cmd[1:], "--slices", "2"])
        assert res.exit_code == 2
        lines.add(res.output.rsplit("; see", 1)[0])
    assert len(lines) == 1 and "--slices 2 is out of range" in lines.pop()
    assert options.RANGES["slices"].lo == 3
