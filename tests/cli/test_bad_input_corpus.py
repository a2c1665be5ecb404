"""The project's bad-input corpus: malformed meshes, profiles, machines, G-code and options.

Every case runs the real CLI (``CliRunner``) on files generated here in ``tmp_path`` and
checks what issue 14 asks of a refusal: exit 2, one line of output, no traceback, nothing
written to the output folder. Cases whose right answer is a repair (a mesh the intake can
fix) say so (``repair=``) and check the repair instead. The meshes are tiny and every
refusal happens before the heavy stages (the remesher is replaced in repair cases).
"""

from __future__ import annotations

import json
import math
import struct
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest
import typer.main
from typer.testing import CliRunner

from springcam.cli import app
from springcam.options import RANGES

runner = CliRunner()


# ----------------------------------------------------------------------------- file makers


def _tet():
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float)
    f = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    return v, f


def _box(lo=(0, 0, 0), size=(1, 1, 1)):
    import trimesh

    m = trimesh.creation.box(extents=size)
    m.apply_translation(np.asarray(lo, float) + 0.5 * np.asarray(size, float))
    return np.asarray(m.vertices), np.asarray(m.faces)


def _sphere(subdivisions=1):
    import trimesh

    m = trimesh.creation.icosphere(subdivisions=subdivisions)
    return np.asarray(m.vertices), np.asarray(m.faces)


def write_obj(path: Path, v, f) -> Path:
    """OBJ with every coordinate at full precision (repr), so 1e-30 stays 1e-30."""
    lines = ["v " + " ".join(repr(float(c)) for c in p) for p in np.asarray(v, float)]
    lines += ["f " + " ".join(str(int(i) + 1) for i in t) for t in np.asarray(f)]
    path.write_text("\n".join(lines) + "\n")
    return path


def write_stl(path: Path, v, f) -> Path:
    """Binary STL (float32 coordinates)."""
    v, f = np.asarray(v, float), np.asarray(f)
    out = bytearray(b"springcam corpus".ljust(80, b" ") + struct.pack("<I", len(f)))
    for t in f:
        out += struct.pack("<3f", 0, 0, 0)
        for i in t:
            out += struct.pack("<3f", *v[i])
        out += b"\0\0"
    path.write_bytes(bytes(out))
    return path


def _two_boxes_sharing_an_edge():
    v1, f1 = _box((0, 0, 0))
    v2, f2 = _box((1, 1, 0))
    return np.vstack([v1, v2]), np.vstack([f1, f2 + len(v1)])


def _fin_on_a_box():
    """A box with a tetrahedron on one of its edges: that edge has four faces."""
    v, f = _box()
    a, b = f[0][:2]
    n = len(v)
    tip = np.array([[2.0, 2.0, 2.0], [2.0, -1.0, 2.0]])
    tet = [[a, b, n], [b, a, n + 1], [a, n, n + 1], [b, n + 1, n]]
    return np.vstack([v, tip]), np.vstack([f, tet])


def _flat_square():
    v = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], float)
    return v, np.array([[0, 1, 2], [0, 2, 3], [0, 2, 1], [0, 3, 2]])


def _open_box():
    v, f = _box()
    return v, f[2:]  # one side missing: a hole as large as the box


def _sphere_with_small_hole():
    v, f = _sphere(2)
    return v, f[1:]


def _two_separate_boxes():
    v1, f1 = _box((0, 0, 0))
    v2, f2 = _box((5, 0, 0), (2, 2, 2))
    return np.vstack([v1, v2]), np.vstack([f1, f2 + len(v1)])


def _two_overlapping_boxes():
    v1, f1 = _box((0, 0, 0), (2, 2, 2))
    v2, f2 = _box((1, 1, 1), (2, 2, 2))
    return np.vstack([v1, v2]), np.vstack([f1, f2 + len(v1)])


# ----------------------------------------------------------------------------- cases


@dataclass
class Case:
    id: str
    make: object  # (tmp_path) -> list of CLI arguments (files written into tmp_path)
    words: tuple[str, ...] = ()  # must appear in the one line (case-insensitive)
    repair: str | None = None  # a repair is the right answer: this text is in the repairs
    slow: bool = False
    marks: list = field(default_factory=list)


def mesh_plan(name, writer, *, words=(), extra=()):
    """``plan MESH --out OUT`` on a mesh made by ``writer(path)``: refused, nothing written."""

    def make(tmp: Path):
        path = writer(tmp / name)
        return ["plan", str(path), "--out", str(tmp / "out"), "--no-progress", *extra]

    return make


def obj(v_f):
    return lambda p: write_obj(p, *v_f())


def stl(v_f):
    return lambda p: write_stl(p, *v_f())


def raw(data: bytes | str):
    def w(p: Path):
        p.write_bytes(data if isinstance(data, bytes) else data.encode())
        return p

    return w


def _scaled(v_f, scale=1.0, offset=0.0):
    def make():
        v, f = v_f()
        return np.asarray(v) * scale + offset, f

    return make


def _with_bad_vertex(value):
    def make():
        v, f = _tet()
        v = v.copy()
        v[1, 0] = value
        return v, f

    return make


def _stl_truncated(p: Path):
    write_stl(p, *_sphere(1))
    p.write_bytes(p.read_bytes()[:300])
    return p


def _ply_truncated(p: Path):
    import trimesh

    trimesh.creation.icosphere(subdivisions=1).export(str(p))
    p.write_bytes(p.read_bytes()[:-100])
    return p


GARBAGE = bytes(np.random.default_rng(14).integers(0, 256, 4096, dtype=np.uint8))

MESH_CASES = [
    Case("mesh-empty-stl", mesh_plan("empty.stl", raw(b"")), ("empty.stl",)),
    Case("mesh-empty-obj", mesh_plan("empty.obj", raw("# nothing here\n")), ("no triangles",)),
    Case("mesh-vertices-only", mesh_plan("points.obj", raw("v 0 0 0\nv 1 0 0\nv 0 1 0\n")),
         ("no triangles",)),
    Case("mesh-nan", mesh_plan("nan.obj", obj(_with_bad_vertex(float("nan")))), ("nan",)),
    Case("mesh-inf", mesh_plan("inf.obj", obj(_with_bad_vertex(float("inf")))), ("infinite",)),
    Case("mesh-beyond-float64", mesh_plan("huge.obj", obj(_scaled(_sphere, 1.5e308))),
         ("float64",)),
    Case("mesh-lost-in-rounding", mesh_plan("far.obj", obj(_scaled(_sphere, 0.01, 1e13))),
         ("rounding",)),
    Case("mesh-one-point", mesh_plan("point.obj", obj(_scaled(_tet, 0.0, 3.0))),
         ("one point",)),
    Case("mesh-subnormal", mesh_plan("subnormal.obj", obj(_scaled(_sphere, 1e-321))),
         ("rounding", "scale the model up")),
    Case("mesh-flat", mesh_plan("flat.obj", obj(_flat_square)), ("flat",)),
    Case("mesh-degenerate", mesh_plan("degenerate.obj",
                                       raw("v 0 0 0\nv 1 0 0\nv 2 0 0\nf 1 2 3\nf 1 3 2\n")),
         ("degenerate",)),
    Case("mesh-non-manifold-fin", mesh_plan("fin.obj", obj(_fin_on_a_box)), ("non-manifold",)),
    Case("mesh-non-manifold-edge", mesh_plan("edge.obj", obj(_two_boxes_sharing_an_edge)),
         ("non-manifold",)),
    Case("mesh-several-bodies", mesh_plan("two.obj", obj(_two_separate_boxes)),
         ("separate bodies", "--largest-body")),
    Case("mesh-open", mesh_plan("open.obj", obj(_open_box)), ("open", "--solidify")),
    Case("mesh-wrong-extension", mesh_plan("model.txt", obj(_tet)), ("unknown mesh format",)),
    Case("mesh-no-extension", mesh_plan("model", obj(_tet)), ("no suffix",)),
    Case("mesh-garbage-stl", mesh_plan("garbage.stl", raw(GARBAGE)), ("garbage.stl",)),
    Case("mesh-garbage-ply", mesh_plan("garbage.ply", raw(GARBAGE)), ("garbage.ply",)),
    Case("mesh-garbage-glb", mesh_plan("garbage.glb", raw(GARBAGE)), ("garbage.glb",)),
    Case("mesh-garbage-3mf", mesh_plan("garbage.3mf", raw(GARBAGE)), ("garbage.3mf",)),
    Case("mesh-truncated-stl", mesh_plan("cut.stl", _stl_truncated), ("cut.stl",)),
    Case("mesh-truncated-ply", mesh_plan("cut.ply", _ply_truncated), ("cut.ply",)),
    Case("mesh-truncated-obj", mesh_plan("cut.obj", raw("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\nf 1 2 4\nf 2")),
         ("cut.obj",)),
    Case("mesh-missing", lambda t: ["plan", str(t / "nope.obj"), "--out", str(t / "out")],
         ("not found",)),
    Case("mesh-folder", lambda t: (t / "dir.obj").mkdir() or
         ["plan", str(t / "dir.obj"), "--out", str(t / "out")], ("folder",)),
]


def mesh_repair(name, writer, repair, *, extra=()):
    def make(tmp: Path):
        path = writer(tmp / name)
        return ["analyze", str(path), "--json", "--axis", "z", "--no-progress", "--slices", "8",
                *extra]

    return make


REPAIR_CASES = [
    Case("repair-huge-sphere", mesh_repair("big.stl", stl(_scaled(_sphere, 1e30)), ""),
         repair="rescaled by 2^-"),
    Case("repair-huge-tetrahedron", mesh_repair("big.obj", obj(_scaled(_tet, 1e30)), ""),
         repair="rescaled by 2^-"),
    Case("repair-tiny-sphere", mesh_repair("tiny.obj", obj(_scaled(_sphere, 1e-30)), ""),
         repair="rescaled by 2^"),
    Case("repair-far-from-origin", mesh_repair("far.obj", obj(_scaled(_sphere, 1.0, 1e9)), ""),
         repair="moved to the origin"),
    Case("repair-small-hole", mesh_repair("holed.obj", obj(_sphere_with_small_hole), ""),
         repair="filled 1 small holes"),
    Case("repair-self-intersecting-bodies", mesh_repair("two.obj", obj(_two_overlapping_boxes), ""),
         repair="united 2 overlapping bodies"),
    Case("repair-largest-body", mesh_repair("two.obj", obj(_two_separate_boxes), "",
                                            extra=("--largest-body",)),
         repair="kept the largest of 2 bodies"),
]

PROFILE = """name = "bad"
material = "plywood"
thickness_mm = 3.0
kerf_mm = 0.2
min_strip_width_mm = 2.0
min_web_mm = 0.5
[cut]
speed_mm_min = 600
power_pct = 90
passes = 1
[engrave]
speed_mm_min = 3000
power_pct = 25
passes = 1
[sheet]
width_mm = 400
height_mm = 300
margin_mm = 5
"""


def profile_plan(text, *, option="--spring-profile"):
    def make(tmp: Path):
        (tmp / "bad.toml").write_text(text)
        mesh = write_obj(tmp / "tet.obj", *_tet())
        return ["plan", str(mesh), "--out", str(tmp / "out"), "--no-progress", option,
                str(tmp / "bad.toml")]

    return make


PROFILE_CASES = [
    Case("profile-not-toml", profile_plan("name = = 3\n"), ("not valid toml",)),
    Case("profile-missing-key", profile_plan(PROFILE.replace("kerf_mm = 0.2\n", "")),
         ("missing key kerf_mm",)),
    Case("profile-wrong-type", profile_plan(PROFILE.replace("thickness_mm = 3.0", 'thickness_mm = "3"')),
         ("thickness_mm", "not a number")),
    Case("profile-missing-table", profile_plan(PROFILE.replace("[cut]\nspeed_mm_min = 600\npower_pct = 90\npasses = 1\n", "")), ("missing table [cut]",)),
    Case("profile-out-of-range", profile_plan(PROFILE.replace("power_pct = 90", "power_pct = 150")),
         ("cut.power_pct", "≤ 100")),
    Case("profile-bool-for-number", profile_plan(PROFILE.replace("passes = 1", "passes = true", 1)),
         ("passes", "not a number")),
    Case("profile-margin-too-big", profile_plan(PROFILE.replace("margin_mm = 5", "margin_mm = 200")),
         ("margin_mm", "no usable sheet")),
    Case("profile-holder-wrong-type",
         profile_plan(PROFILE.replace('material = "plywood"', "material = 3"),
                      option="--holder-profile"), ("material",)),
    Case("profile-unknown-name", lambda t: ["plan", str(write_obj(t / "tet.obj", *_tet())),
                                            "--out", str(t / "out"), "--spring-profile", "unobtainium"],
         ("unknown profile",)),
]

MACHINE = """name = "bad"
baud = 115200
[settings]
30 = 1000
110 = 6000
"""
GCODE = "G21 G90\nM4 S0\nG0 X10 Y10\nG1 X20 Y10 F3000 S500\nG1 X20 Y20\nM5\nG0 X0 Y0\n"


def machine_cmd(text, command="simulate"):
    def make(tmp: Path):
        (tmp / "bad.toml").write_text(text)
        g = tmp / "job.gcode"
        g.write_text(GCODE)
        if command == "simulate":
            return ["simulate", str(g), "--machine", str(tmp / "bad.toml")]
        if command == "cut":
            return ["cut", str(g), "--dry-run", "--machine", str(tmp / "bad.toml")]
        mesh = write_obj(tmp / "tet.obj", *_tet())
        return ["plan", str(mesh), "--out", str(tmp / "out"), "--machine", str(tmp / "bad.toml")]

    return make


MACHINE_CASES = [
    Case("machine-not-toml", machine_cmd("[settings\n"), ("not valid toml",)),
    Case("machine-wrong-type", machine_cmd(MACHINE.replace("110 = 6000", '110 = "fast"')),
         ("settings.110", "not a number")),
    Case("machine-unknown-setting", machine_cmd(MACHINE + "999 = 1\n"), ("999",)),
    Case("machine-settings-not-table", machine_cmd('name = "x"\nsettings = 3\n'), ("[settings]",)),
    Case("machine-zero-rate", machine_cmd(MACHINE.replace("110 = 6000", "110 = 0")),
         ("settings.110", "> 0")),
    Case("machine-smin-above-smax", machine_cmd(MACHINE + "31 = 2000\n"), ("s min",)),
    Case("machine-baud-out-of-range", machine_cmd(MACHINE.replace("baud = 115200", "baud = 12")),
         ("baud",)),
    Case("machine-name-wrong-type", machine_cmd('name = 5\n' + MACHINE.split("\n", 1)[1], "cut"),
         ("name",)),
    Case("machine-bad-in-plan", machine_cmd(MACHINE.replace("30 = 1000", "30 = -1"), "plan"),
         ("settings.30",)),
    Case("machine-unknown-name", lambda t: ["simulate", str(t / "x.gcode"), "--machine", "nope"],
         ("unknown machine",)),
]


def gcode_cmd(text: str | bytes, command="cut", name="job.gcode"):
    def make(tmp: Path):
        g = tmp / name
        g.write_bytes(text if isinstance(text, bytes) else text.encode())
        if command == "cut":
            return ["cut", str(g), "--dry-run"]
        return ["stream", str(g), "--port", "grblsim://", "--yes"]

    return make


GCODE_CASES = [
    Case("gcode-bad-word", gcode_cmd(GCODE + "G1 X1 Q?\n"), ("line 8",)),
    Case("gcode-letter-without-number", gcode_cmd(GCODE + "G1 X\n", "stream"), ("line 8",)),
    Case("gcode-overlong-line", gcode_cmd(GCODE + "G1 X1" + " Y1" * 40 + "\n"),
         ("line 8", "79")),
    Case("gcode-unsupported-g", gcode_cmd(GCODE + "G41 X1\n", "stream"), ("line 8",)),
    Case("gcode-unsupported-m", gcode_cmd(GCODE + "M6 T1\n"), ("line 8",)),
    Case("gcode-not-ascii", gcode_cmd(GCODE.encode() + "G1 X1 ; größe\n".encode()),
         ("not ascii",)),
    Case("gcode-binary-garbage", gcode_cmd(GARBAGE, "stream"), ("job.gcode",)),
    Case("gcode-wrong-extension", gcode_cmd(GCODE, name="job.txt"), ("expected a .gcode",)),
    Case("gcode-missing", lambda t: ["cut", str(t / "none.gcode"), "--dry-run"], ("not found",)),
    Case("gcode-start-line-past-end", lambda t: gcode_cmd(GCODE, "stream")(t) + ["--start-line", "99"],
         ("start line 99",)),
]


# ----------------------------------------------------------------------------- options


FLAGS = {r.flag: name for name, r in RANGES.items()}


def numeric_options():
    """(command, flags, range name by flag, the option's click parameter) of every numeric
    option of every command (walks typer's click commands)."""
    out = []
    group = typer.main.get_command(app)
    for name, cmd in sorted(group.commands.items()):
        for p in cmd.params:
            if p.opts[0].startswith("-") and p.type_descriptor.annotation in (int, float):
                out.append((name, tuple(p.opts), FLAGS.get(p.opts[0]), p))
    return out


#: the arguments each command needs besides the option; the input does not exist, so an
#: accepted option value ends in a "not found" refusal, before any work
NEEDS = {
    "analyze": lambda t: [str(t / "missing.obj")],
    "optimize": lambda t: [str(t / "missing.obj"), "--out", str(t / "out")],
    "plan": lambda t: [str(t / "missing.obj"), "--out", str(t / "out")],
    "cut": lambda t: [str(t / "missing.obj"), "--out", str(t / "out"), "--dry-run"],
    "stream": lambda t: [str(t / "missing.gcode"), "--port", "grblsim://"],
    "frame": lambda t: [str(t / "missing.gcode"), "--port", "grblsim://"],
}


def _step(x: float) -> float:
    return max(abs(x) * 1e-9, 1e-9)


def bound_values(name: str) -> tuple[list[str], list[str]]:
    """(values just past the range, values at its bounds), as the CLI is given them."""
    r = RANGES[name]
    past, at = [], []
    for bound, sign, is_open in ((r.lo, -1, r.lo_open), (r.hi, +1, r.hi_open)):
        if bound is None:
            continue
        if r.integer:
            past.append(str(int(bound) + sign))
            at.append(str(int(bound)))
        else:
            past.append(repr(float(bound)) if is_open else repr(bound + sign * _step(bound)))
            at.append(repr(bound - sign * _step(bound)) if is_open else repr(float(bound)))
    past += ["inf", "nan"] if not r.integer else []
    return past, at


def option_cases():
    cases = []
    for command, flags, name, _ in numeric_options():
        if name is None:  # reported by test_every_numeric_option_validates_through_the_table
            continue
        past, at = bound_values(name)
        for value in past:
            cases.append(Case(
                f"option-{command}{flags[0]}={value}",
                (lambda c, fl, v: lambda t: [c, *NEEDS[c](t), fl, v])(command, flags[0], value),
                (flags[0], "out of range" if value not in ("inf", "nan") else "not finite"),
            ))
        for value in at:
            cases.append(Case(
                f"option-{command}{flags[0]}@{value}",
                (lambda c, fl, v: lambda t: [c, *NEEDS[c](t), fl, v])(command, flags[0], value),
                (),  # the option passes; the missing input (or the profile) is what is refused
            ))
    return cases


OPTION_CASES = option_cases()
ALL = MESH_CASES + PROFILE_CASES + MACHINE_CASES + GCODE_CASES + OPTION_CASES


def _listing(root: Path) -> set[str]:
    return {str(p.relative_to(root)) for p in root.rglob("*")}


def _one_line(result) -> str:
    text = result.output.strip()
    assert "Traceback" not in result.output, result.output
    assert len(text.splitlines()) == 1, result.output
    return text


@pytest.fixture
def no_heavy_work(monkeypatch):
    """A case that gets past the intake fails at once instead of running a whole plan."""
    from springcam.geometry import layering

    def layer_mesh(*args, **kwargs):
        raise AssertionError("not refused: the input reached the layering")

    monkeypatch.setattr(layering, "layer_mesh", layer_mesh)


@pytest.mark.parametrize("case", ALL, ids=lambda c: c.id)
def test_refused_with_one_line_and_nothing_written(case, tmp_path, no_heavy_work):
    args = case.make(tmp_path)
    before = _listing(tmp_path)
    result = runner.invoke(app, args)
    assert result.exception is None or isinstance(result.exception, SystemExit), result.exception
    assert result.exit_code == 2, result.output
    line = _one_line(result)
    assert line.startswith("error:"), line
    for word in case.words:
        assert word.lower() in line.lower(), (word, line)
    if case.id.startswith("option-") and "@" in case.id:
        assert "out of range" not in line and "not finite" not in line, line
    assert _listing(tmp_path) == before, "a refusal wrote files"
    assert not (tmp_path / "out").exists()


@pytest.fixture
def fast_layering(monkeypatch, quick_layering):
    """The remesher replaced by the quick layering: the intake's repair is under test."""
    from springcam.geometry import layering

    monkeypatch.setattr(layering, "layer_mesh",
                        lambda v, f, *, slices=30, face_budget=10_000: quick_layering(v, f, slices))


@pytest.mark.parametrize("case", REPAIR_CASES, ids=lambda c: c.id)
def test_repaired_where_a_repair_is_right(case, tmp_path, fast_layering):
    args = case.make(tmp_path)
    result = runner.invoke(app, args)
    assert result.exit_code == 0, result.output
    out = json.loads(result.stdout)
    repairs = out["input"]["repairs"]
    assert any(case.repair in r for r in repairs), repairs
    # the spring is scaled to --height whatever the file's units: a real, non-zero scale
    assert out["height_mm"] == pytest.approx(200.0, rel=0.02)
    assert out["scale"] > 0 and math.isfinite(out["scale"])


def test_every_numeric_option_validates_through_the_table():
    """Each numeric option of each command has a row in options.RANGES and is checked by
    it (one definition: the same flag means the same range in every command)."""
    found = numeric_options()
    assert {c for c, *_ in found} >= {"analyze", "optimize", "plan", "cut", "stream", "frame"}
    for command, flags, name, param in found:
        assert name is not None, f"{command} {flags[0]} has no row in options.RANGES"
        assert getattr(param.callback, "option_range", None) == name, (command, flags)
        assert RANGES[name].describe() in (param.help or ""), (command, flags)


def test_the_corpus_is_large_enough():
    kinds = {c.id.split("-")[0] for c in ALL + REPAIR_CASES}
    assert {"mesh", "repair", "profile", "machine", "gcode", "option"} <= kinds
    assert len(ALL) + len(REPAIR_CASES) >= 40
