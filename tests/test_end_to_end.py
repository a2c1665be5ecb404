"""The headline job end to end: `springcam cut MESH --port grblsim://` plans, then cuts.

Real stages only (no stand-ins): intake → axis → layers → segmentation → IPOPT → springs →
holders/CAM → sheets, then every sheet streamed through the simulated GRBL controller.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
import shapely
import trimesh
from typer.testing import CliRunner

from springcam.cli import app
from springcam.geometry.shapes import vase
from springcam.machine.gcode import clean_line
from springcam.machine.urlhandler import protocol_grblsim as gs

runner = CliRunner()


@pytest.mark.slow
def test_cut_a_mesh_plans_and_streams_every_sheet(tmp_path):
    mesh = tmp_path / "vase.stl"
    vase().export(mesh)
    out = tmp_path / "plan"
    res = runner.invoke(
        app, ["cut", str(mesh), "--out", str(out), "--port", "grblsim://?speed=5000", "--yes"]
    )
    assert res.exit_code == 0, res.output
    plan = json.loads((out / "plan.json").read_text())

    # the geometry the user sees: an upright vase in few parts, close to the input
    assert abs(plan["analysis"]["axis"][2]) > 0.99
    assert plan["parts"]["spring"] <= 4 and plan["parts"]["holder"] >= 2
    assert plan["shape"]["min_fnz"] >= plan["shape"]["a_min"] - 1e-6
    assert plan["shape"]["max_deviation_mm"] < 0.05 * 200
    assert plan["packability"]["ok"] and plan["assembly_check"]["ok"]

    # the optimised shape really satisfies the slope bound (independent of the solver)
    opt = trimesh.load(out / "optimized.ply", process=False)
    v, f = np.asarray(opt.vertices), np.asarray(opt.faces)
    n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    nz = n[:, 2] / np.linalg.norm(n, axis=1)
    assert np.mean(np.abs(nz) >= plan["shape"]["a_min"] - 1e-6) > 0.99

    # every sheet was written and streamed, nothing lost, laser off at the end
    gcode = sorted((out / "sheets").glob("*.gcode"))
    assert len(gcode) == len(plan["sheets"]) >= 1
    for sheet in plan["sheets"]:
        for name in sheet["files"]:
            assert (out / name).stat().st_size > 0
    assert res.stdout.count("done:") == len(gcode)
    last = gcode[-1].read_text().splitlines()
    executed = [e.text for e in gs.LAST.executed]
    expected = [c for c in (clean_line(x) for x in last) if c]
    assert executed[-len(expected):] == expected
    assert gs.LAST.laser_s == 0

    # sub-springs projected to the sheet are simple curves
    for line in (out / "springs.obj").read_text().split("\no ")[1:]:
        pts = np.array(
            [[float(c) for c in row.split()[1:3]] for row in line.splitlines() if row.startswith("v ")]
        )
        assert shapely.LineString(pts).is_simple
