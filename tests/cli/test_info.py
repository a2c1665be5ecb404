import json

from typer.testing import CliRunner

from springcam.cli import app

runner = CliRunner()


def test_profiles_json_lists_shipped():
    result = runner.invoke(app, ["profiles", "--json"])
    assert result.exit_code == 0
    names = {p["name"] for p in json.loads(result.stdout)}
    assert "plywood-3mm" in names and "acrylic-3mm" in names


def test_machines_table():
    result = runner.invoke(app, ["machines"])
    assert result.exit_code == 0
    assert "grbl" in result.stdout
