import math
import re
from dataclasses import replace

import numpy as np
import pytest
import shapely

from springcam import pipeline, tol
from springcam.cam.samples import spiral_spring_set
from springcam.errors import LayoutError
from springcam.export import gcode
from springcam.params import load_machine


@pytest.fixture(scope="module")
def machine():
    return load_machine("grbl")


@pytest.fixture(scope="module")
def job():
    return pipeline.make_cam(spiral_spring_set(3), cut_style="single").jobs[0]


@pytest.fixture(scope="module")
def text(job, machine):
    return gcode.to_gcode(job, machine=machine)


def _laser_on_paths(text):
    """Polylines traced with the laser on (G1/G2/G3 after M4 with S > 0), sampled densely."""
    pos = np.zeros(2)
    s_val, on, paths, cur = 0.0, False, [], None
    for raw in text.splitlines():
        sig = gcode.significant(raw)
        if not sig:
            continue
        words = dict(re.findall(r"([A-Z])([-+]?[\d.]+)", sig))
        g = [int(float(v)) for k, v in re.findall(r"(G)([\d.]+)", sig)]
        if "M" in words:
            on = int(float(words["M"])) == 4
        if "S" in words:
            s_val = float(words["S"])
        if "X" not in words:
            continue
        end = np.array([float(words["X"]), float(words["Y"])])
        motion = next((x for x in g if x in (0, 1, 2, 3)), None)
        if motion == 0 or not on or s_val <= 0:
            if cur is not None and len(cur) > 1:
                paths.append(np.vstack(cur))
            cur = [end[None]]
        elif motion == 1:
            cur.append(end[None])
        else:
            c = pos + [float(words["I"]), float(words["J"])]
            cur.append(gcode.sample_segments(pos, [("A", end, c, motion == 3)], step=0.02)[1:])
        pos = end
    if cur is not None and len(cur) > 1:
        paths.append(np.vstack(cur))
    return paths


def _distance_to_polylines(points, polylines):
    """(k,) distance of every point to the nearest segment of ``polylines`` (STRtree)."""
    segs = shapely.linestrings(np.concatenate([np.stack([p[:-1], p[1:]], axis=1)
                                               for p in polylines if len(p) > 1]))
    tree = shapely.STRtree(segs)
    _idx, dist = tree.query_nearest(shapely.points(points), return_distance=True,
                                    all_matches=False)
    return dist


def test_every_line_is_valid_grbl(text, machine):
    assert gcode.check_gcode(text) == []
    for line in text.splitlines():
        assert len(gcode.significant(line)) <= 79
        assert len(line) <= 79  # comments too, for picky senders
    assert sum(1 for x in text.splitlines() if re.search(r"M0*4(?!\d)", gcode.significant(x))) == 1
    assert not any(re.match(r"^\s*S", gcode.significant(x)) for x in text.splitlines())
    try:
        from springcam.machine.gcode import interpret
    except ImportError:  # pragma: no cover - machine layer not there yet
        return
    prog = interpret(text.splitlines(), machine)
    assert prog.errors == ()
    stops = [it for _, it in prog.items if type(it).__name__ == "Stop"]
    assert len([s for s in stops if s.reason == "spindle"]) <= 2


def test_validator_rejects_what_grbl_or_laser_mode_would_not_like():
    assert gcode.check_line("G1 X1 Y2 F100 S500") is None
    assert gcode.check_line("S500") is not None
    assert gcode.check_line("M3 S100") is not None
    assert gcode.check_line("G1 X1 X2") is not None
    assert gcode.check_line("G2 X1 Y1") is not None
    assert gcode.check_line("G1 X" + "1" * 80) is not None
    assert gcode.check_line("; a comment") is None


def test_header_and_footer(text, job):
    lines = text.splitlines()
    assert lines[0] == "; springcam"
    assert lines[1].startswith("; material: plywood (plywood-3mm), 3 mm")
    assert lines[2].startswith(f"; sheet: {job.sheet.id} 400 x 300 mm")
    assert any(x.startswith("; expects $32=1") for x in lines[:10])
    assert "G21 G90" in lines[:12]
    assert lines[-2:] == ["M5", "G0 X0 Y0"]
    assert "; operation: engrave" in lines and "; operation: cut" in lines
    head = lines[:lines.index("G21 G90")]
    k = job.profile.kerf_mm
    note = " ".join(head)
    assert "kerf offset included" in note and f"kerf/2 = {k / 2:g} mm" in note
    assert "offset to 0" in note
    assert all(len(x) <= 60 for x in head)  # senders with short comment buffers


def test_power_is_scaled_to_s_max(job, machine):
    text = gcode.to_gcode(job, machine=machine)
    assert re.search(r"G[123] .*F600 S900\b", text)  # cut: 90 % of $30=1000
    assert re.search(r"F3000 S250\b", text)  # engrave 25 %
    small = machine.with_settings({30: 255})
    assert re.search(r"F600 S230\b", gcode.to_gcode(job, machine=small))


def test_arcs_stay_within_tolerance_of_the_source(job, text):
    n_arcs = sum(1 for x in text.splitlines() if x.startswith(("G2 ", "G3 ")))
    assert n_arcs > 20
    traced = _laser_on_paths(text)
    d = _distance_to_polylines(np.vstack(traced), [p.points for p in job.paths])
    assert d.max() <= tol.ARC_MM + 0.002  # + output rounding
    verts = np.vstack([p.points for p in job.paths])
    assert _distance_to_polylines(verts, traced).max() <= tol.ARC_MM + 0.002
    # far fewer lines than input points: arcs and simplified runs
    assert len(text.splitlines()) < 0.2 * len(verts)


def test_fit_segments_known_answers():
    t = np.linspace(0, 2 * math.pi, 2000)
    circle = np.c_[20 * np.cos(t), 20 * np.sin(t)]
    segs = gcode.fit_segments(circle, 0.02)
    assert all(s[0] == "A" for s in segs) and 2 <= len(segs) <= 4
    assert all(s[3] for s in segs)  # counter-clockwise → G3
    assert np.allclose(segs[0][2], [0, 0], atol=1e-6)
    line = np.c_[np.linspace(0, 100, 1000), np.zeros(1000)]
    assert len(gcode.fit_segments(line, 0.02)) == 1
    zigzag = np.array([[0, 0], [1, 1], [2, 0], [3, 1], [4, 0]], float)
    assert len(gcode.fit_segments(zigzag, 0.02)) == 4


def test_origin_shifts_coordinates_and_must_fit_the_bed(job, machine):
    text = gcode.to_gcode(job, machine=machine, origin=(0.0, 50.0))
    ys = [float(m) for m in re.findall(r"Y([-\d.]+)", text)]
    assert min(ys) >= 50.0
    assert text.splitlines()[-1] == "G0 X0 Y50"
    with pytest.raises(LayoutError, match="does not fit the grbl bed"):
        gcode.to_gcode(job, machine=machine, origin=(10.0, 150.0))


def test_passes_repeat_paths_without_extra_m4(job, machine):
    prof = replace(job.profile, cut=replace(job.profile.cut, passes=2))
    paths = tuple(replace(p, passes=2) if p.op == "cut" else p for p in job.paths)
    two = replace(job, profile=prof, paths=paths)
    text = gcode.to_gcode(two, machine=machine)
    assert gcode.check_gcode(text) == []
    one = gcode.to_gcode(job, machine=machine)
    assert len(text.splitlines()) > 1.5 * len([x for x in one.splitlines()
                                               if x.startswith(("G1", "G2", "G3"))])


def test_grbl_interpreter_traces_the_source_paths(job, text, machine):
    """H7's GRBL model (arcs chorded as mc_arc does) follows the job's paths within tol."""
    try:
        from springcam.machine.gcode import interpret
    except ImportError:  # pragma: no cover
        pytest.skip("machine.gcode not there")
    prog = interpret(text.splitlines(), machine)
    moves = [it for _, it in prog.items if type(it).__name__ == "Move"]
    on = np.array([m.target[:2] for m in moves if not m.rapid and m.s > 0])
    assert len(on) > 100
    d = _distance_to_polylines(on, [p.points for p in job.paths])
    assert d.max() <= tol.ARC_MM + 0.003
    assert all(m.spindle == 4 for m in moves if not m.rapid)


def test_golden_square_job(machine):
    """A 10 mm square cut and one engraved stroke: the whole file, line by line."""
    from springcam.cam.model import Placement, Sheet
    from springcam.cam.toolpath import Job, ToolPath
    from springcam.params import load_profile

    prof = load_profile("plywood-3mm")
    sheet = Sheet("plywood-3mm-1", "plywood-3mm", "plywood", (400.0, 300.0),
                  (Placement("P1", 0.0, (0.0, 0.0)),), 0.001)
    square = np.array([[10, 10], [20, 10], [20, 20], [10, 20], [10, 10]], float)
    stroke = np.array([[12, 15], [18, 15]], float)
    job = Job(sheet, prof, (ToolPath(stroke, "engrave", "P1"),
                            ToolPath(square, "cut", "P1", closed=True)))
    assert gcode.to_gcode(job, machine=machine).splitlines() == [
        "; springcam",
        "; material: plywood (plywood-3mm), 3 mm, kerf 0.2 mm",
        "; sheet: plywood-3mm-1 400 x 300 mm, origin X0 Y0, 1 parts",
        "; machine: grbl, $30=1000 $31=0",
        "; cut: F600 S900 (90%) x1",
        "; engrave: F3000 S250 (25%) x1",
        "; expects $32=1 (laser mode: M4 dynamic power, G0 laser off)",
        "; kerf offset included: cut paths are the beam centre,",
        "; kerf/2 = 0.1 mm outside each part (kerf 0.2 mm);",
        "; set the laser software's kerf/offset to 0.",
        "G21 G90",
        "M4 S0",
        "; operation: engrave",
        "G0 X12 Y15",
        "G1 X18 Y15 F3000 S250",
        "; operation: cut",
        "G0 X10 Y10",
        "G1 X20 Y10 F600 S900",
        "G1 X20 Y20",
        "G1 X10 Y20",
        "G1 X10 Y10",
        "M5",
        "G0 X0 Y0",
    ]
