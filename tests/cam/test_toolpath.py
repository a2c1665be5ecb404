from dataclasses import replace

import numpy as np
import pytest
from shapely.geometry import Point, Polygon, box

from springcam.cam import layout, strips, toolpath
from springcam.cam.model import Part
from springcam.cam.samples import spiral_spring_set
from springcam.params import Operation, load_profile


@pytest.fixture(scope="module")
def profile():
    return load_profile("plywood-3mm")


@pytest.fixture(scope="module")
def strip_job(profile):
    parts = strips.make_strips(spiral_spring_set(6), style="single")
    sheets = layout.layout_sheets(parts, profile)
    return toolpath.make_job(sheets[0], {p.id: p for p in parts}, profile), parts


def test_engrave_first_then_inner_cuts_before_outer(strip_job):
    job, _parts = strip_job
    ops = [p.op for p in job.paths]
    first_cut = ops.index("cut")
    assert set(ops[:first_cut]) == {"engrave"} and set(ops[first_cut:]) == {"cut"}
    assert toolpath.check_order(job) == []
    # every part: its open gap line and its hole come before its outline
    for pid in {p.part_id for p in job.paths}:
        cuts = [i for i, p in enumerate(job.paths) if p.part_id == pid and p.op == "cut"]
        areas = [Polygon(job.paths[i].points).area if job.paths[i].closed else 0.0
                 for i in cuts]
        assert cuts[int(np.argmax(areas))] == max(cuts)


def test_holes_before_outline_and_nested_part_before_enclosing(profile):
    frame = Part(id="H1a", kind="holder", role="holder",
                 shape=Polygon(box(0, 0, 100, 80).exterior.coords,
                               [box(20, 20, 80, 60).exterior.coords]))
    inner = Part(id="H2a", kind="holder", role="holder", shape=Point(0, 0).buffer(8))
    prof = replace(profile, sheet_mm=(112.0, 92.0))  # only the frame's hole is left free
    sheets = layout.layout_sheets([frame, inner], prof)
    assert len(sheets) == 1
    job = toolpath.make_job(sheets[0], {"H1a": frame, "H2a": inner}, prof)
    assert toolpath.check_order(job) == []
    outline = max(range(len(job.paths)), key=lambda i: Polygon(job.paths[i].points).area)
    assert outline == len(job.paths) - 1
    assert [p.part_id for p in job.paths] == ["H2a", "H1a", "H1a"]


def test_passes_from_the_profile(profile):
    prof = replace(profile, cut=Operation(600, 90, 3))
    parts = strips.make_strips(spiral_spring_set(2))
    sheets = layout.layout_sheets(parts, prof)
    job = toolpath.make_job(sheets[0], {p.id: p for p in parts}, prof)
    assert all(p.passes == 3 for p in job.paths if p.op == "cut")
    one = sum(p.length_mm for p in job.paths if p.op == "cut")
    assert job.length_mm("cut") == pytest.approx(3 * one)


def test_travel_is_shorter_than_the_naive_order(strip_job, profile):
    job, parts = strip_job
    engrave, cut = toolpath.sheet_paths(job.sheet, {p.id: p for p in parts}, profile)
    naive = toolpath.Job(job.sheet, profile, tuple(engrave + cut))
    assert job.travel_mm < 0.7 * naive.travel_mm
    assert job.length_mm("cut") == pytest.approx(naive.length_mm("cut"), rel=1e-9)
    assert job.length_mm("engrave") == pytest.approx(naive.length_mm("engrave"), rel=1e-9)
