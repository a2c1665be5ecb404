"""holders.step written by a process of its own (``export.step_writer``)."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest

from springcam.errors import GeometryError
from springcam.export import solids
from springcam.export.step_writer import StepWriter

_spec = importlib.util.spec_from_file_location(
    "_holder_cases", Path(__file__).resolve().parents[1] / "cam" / "test_holders.py"
)
cases = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(cases)


@pytest.fixture(scope="module")
def holders():
    shape, springs = cases.cone_case()
    return cases.build(shape, springs)


def test_the_step_from_its_own_process_is_the_step_written_here(holders, tmp_path):
    import build123d as bd

    writer = StepWriter(holders, tmp_path / "holders.step")
    solids.write_holder_step(holders, tmp_path / "here.step")
    path = writer.wait()
    assert path == tmp_path / "holders.step"
    writer.cancel()  # after wait: nothing left to stop
    back, here = bd.import_step(path), bd.import_step(tmp_path / "here.step")
    assert len(back.solids()) == len(here.solids()) == len(holders.pieces)
    assert np.isclose(back.volume, here.volume, rtol=1e-9)
    expected = sum(p.polygon.area for p in holders.pieces) * holders.thickness
    assert np.isclose(back.volume, expected, rtol=1e-6)


def test_a_failing_step_export_says_why(holders, tmp_path):
    taken = tmp_path / "holders.step"  # a folder with something in it: no file goes there
    taken.mkdir()
    (taken / "keep").write_text("")
    writer = StepWriter(holders, taken)
    with pytest.raises(GeometryError, match="holders.step: STEP export of the holders failed"):
        writer.wait()


def test_a_cancelled_writer_leaves_nothing(holders, tmp_path):
    writer = StepWriter(holders, tmp_path / "holders.step")
    writer.cancel()
    assert writer._proc.returncode is not None
    assert not (tmp_path / "holders.step").exists()


def test_the_stl_holds_every_piece_closed(holders, tmp_path):
    import trimesh

    path = solids.write_holder_stl(holders, tmp_path / "holders.stl")
    mesh = trimesh.load(path)
    bodies = mesh.split(only_watertight=False)
    assert len(bodies) == len(holders.pieces) and all(b.is_watertight for b in bodies)
    expected = sum(p.polygon.area for p in holders.pieces) * holders.thickness
    assert np.isclose(mesh.volume, expected, rtol=1e-6)
