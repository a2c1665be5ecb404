"""The plan folder as other tools and people see it: plan.json lists every file the plan
wrote, its input path resolves from the folder, and every file is readable (umask modes)."""

import json
import os
import stat
from pathlib import Path

import pytest

from springcam import pipeline


def _cone_shape():
    """A cone as an already 'optimised' shape (the slow geometry stages are stood in for)."""
    from springcam.cam.samples import cone_shape

    return cone_shape()


@pytest.fixture(scope="module")
def planned(tmp_path_factory):
    """One plan of a cone, run from the mesh's folder with a relative path, umask 022."""
    root = tmp_path_factory.mktemp("plan")
    shape = _cone_shape()
    import trimesh

    trimesh.Trimesh(shape.vertices, shape.layered.faces).export(root / "cone.obj")
    old = os.umask(0o022)
    try:
        with pytest.MonkeyPatch.context() as mp:
            mp.setattr(pipeline, "analyze", lambda path, *, stages=None: {}, raising=False)
            mp.setattr(pipeline, "optimize", lambda an, *, a_min=None, stages=None, refuse=None, measure=True: shape,
                       raising=False)
            mp.setattr(pipeline, "measured", lambda shape, an: shape)  # nothing real to measure against
            mp.chdir(root)
            result = pipeline.plan("cone.obj", out_dir="out", d=3.0, a_min=0.25,
                                   cut_style="single")
    finally:
        os.umask(old)
    out = root / "out"
    return out, json.loads((out / "plan.json").read_text()), result


def _written(out: Path) -> set[str]:
    return {p.relative_to(out).as_posix() for p in out.rglob("*") if p.is_file()}


@pytest.mark.slow
def test_plan_json_lists_every_file_it_wrote(planned):
    out, summary, result = planned
    listed = summary["files"]
    assert len(listed) == len(set(listed))
    assert set(listed) == _written(out)  # nothing missing, nothing extra
    assert set(listed) == set(result.files)
    expected = {"plan.json", "springs.obj", "optimized.ply", "preview/springs.png",
                "holders.step", "holders.stl", "assembly.glb", "assembly.pdf"}
    assert expected <= set(listed)
    sheet_files = {f for sh in summary["sheets"] for f in sh["files"]}
    assert sheet_files and sheet_files <= set(listed)
    assert {Path(f).suffix for f in sheet_files} == {".svg", ".dxf", ".gcode"}


@pytest.mark.slow
def test_plan_input_resolves_from_the_plan_folder(planned):
    out, summary, _ = planned
    mesh = out / summary["input"]  # an absolute path ignores the folder it is joined to
    assert Path(summary["input"]).is_absolute()
    assert mesh.is_file() and mesh.samefile(out.parent / "cone.obj")


@pytest.mark.slow
def test_plan_files_are_readable_by_others_under_umask_022(planned):
    out, _, _ = planned
    for p in [out, *out.rglob("*")]:
        mode = stat.S_IMODE(p.stat().st_mode)
        assert mode == (0o755 if p.is_dir() else 0o644), (p, oct(mode))


@pytest.mark.slow
def test_geometry_files_drawn_beside_cam_are_those_of_the_final_geometry(planned, tmp_path):
    """springs.obj and the previews are drawn by a worker while CAM runs; when CAM's
    geometry is not the one drawn (a part left out), they are drawn again from it."""
    import dataclasses

    from springcam.export.springs_obj import springs_obj

    out, _, result = planned
    geo = result.geometry
    assert (out / "springs.obj").read_text() == springs_obj(geo.springs)
    ahead = pipeline._PreviewsAhead()
    ahead.start(geo)
    drawn = ahead.folder
    (tmp_path / "same").mkdir()
    names = ahead.write_into(geo, tmp_path / "same")
    assert {"springs.obj", "optimized.ply", "preview/springs.png"} <= set(names)
    assert {p.relative_to(tmp_path / "same").as_posix()
            for p in (tmp_path / "same").rglob("*") if p.is_file()} == set(names)
    assert (tmp_path / "same" / "springs.obj").read_text() == springs_obj(geo.springs)
    assert not drawn.exists()  # the worker's folder is gone

    left = geo.springs.sub_springs[-1].id
    fewer = dataclasses.replace(geo, springs=geo.springs.without([left]))
    ahead.start(geo)
    drawn = ahead.folder
    (tmp_path / "fewer").mkdir()
    ahead.write_into(fewer, tmp_path / "fewer")
    text = (tmp_path / "fewer" / "springs.obj").read_text()
    assert text == springs_obj(fewer.springs) != springs_obj(geo.springs)
    assert not drawn.exists()
    ahead.cancel()  # nothing left to stop
