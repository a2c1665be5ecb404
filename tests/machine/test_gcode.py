"""G-code as GRBL 1.1 reads it: cleaning, words, error codes, modal state, arcs."""

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from springcam.errors import GrblError
from springcam.machine.gcode import (
    MAX_LINE,
    Interpreter,
    Move,
    Stop,
    arc_points,
    arc_segments,
    clean_line,
    comments,
    interpret,
    parse_words,
)
from springcam.params import load_machine


@pytest.fixture(scope="module")
def machine():
    return load_machine("grbl")


def run(lines, machine=None):
    it = Interpreter(machine)
    out = []
    for line in lines:
        out += it.execute(line)
    return it, out


# ----------------------------------------------------------------------------- lines


@pytest.mark.parametrize(
    "raw, clean",
    [
        ("g1 x10.5 y-2", "G1X10.5Y-2"),
        ("G0 X1 (move; not a comment end) Y2", "G0X1Y2"),
        ("G1 X1 ; the rest (is) gone", "G1X1"),
        ("G1 X1 (unclosed comment Y5", "G1X1"),
        ("  \tM4 S0\r", "M4S0"),
        ("/G1 X1", "G1X1"),  # block delete is ignored, not honoured
        ("", ""),
        ("(only a comment)", ""),
    ],
)
def test_clean_line(raw, clean):
    assert clean_line(raw) == clean


def test_comments_are_found():
    assert comments("G1 X1 (first) Y2 ; operation: cut") == ["first", "operation: cut"]


def test_line_length_limit(machine):
    it = Interpreter(machine)
    line = "G1F100X1." + "0" * 70  # 79 significant characters
    assert len(clean_line(line)) == MAX_LINE
    it.execute(line)
    with pytest.raises(GrblError) as e:
        it.execute(line + "0")  # 80
    assert e.value.code == 11
    it.execute(line + " (" + "x" * 100 + ")")  # comments and spaces do not count


@pytest.mark.parametrize(
    "text, code", [("G1X", 2), ("1G", 1), ("G1X1.2.3", 1), ("G1X-", 2), ("X.", 2), ("%", 1)]
)
def test_word_errors(text, code):
    with pytest.raises(GrblError) as e:
        parse_words(clean_line(text))
    assert e.value.code == code


def test_words_values():
    assert parse_words("G1X10.5Y-.5F.5S+2") == [
        ("G", 1.0), ("X", 10.5), ("Y", -0.5), ("F", 0.5), ("S", 2.0)
    ]  # fmt: skip


@given(
    st.lists(
        st.tuples(st.sampled_from("XYZFS"), st.floats(-1e4, 1e4, allow_nan=False)),
        max_size=6,
    )
)
def test_words_round_trip(words):
    text = " ".join(f"{letter.lower()}{value:.4f}" for letter, value in words)
    parsed = parse_words(clean_line(text))
    assert [w[0] for w in parsed] == [w[0] for w in words]
    assert np.allclose([w[1] for w in parsed], [float(f"{w[1]:.4f}") for w in words])


# ----------------------------------------------------------------------------- error codes


@pytest.mark.parametrize(
    "setup, line, code",
    [
        ([], "G17 G18", 21),
        ([], "G90 G91", 21),
        ([], "G0 G1 X1", 24),  # two motion commands: GRBL checks the axis conflict first
        ([], "M3 M5", 21),
        ([], "G1 X1", 22),  # feed never set
        ([], "G1", 22),
        (["F100"], "G1 X1 X2", 25),
        ([], "G7", 20),
        ([], "M7", 20),  # mist coolant is a compile option, off by default
        ([], "G1 X1 Q2 F100", 20),
        ([], "G1.5 X1 F100", 23),
        ([], "G59.1", 23),
        ([], "F-1", 4),
        ([], "S-10", 4),
        ([], "G0 G92 X0", 24),
        ([], "G92", 26),
        ([], "N99999999", 27),
        ([], "G4", 28),
        ([], "G10 X0", 28),
        ([], "G10 L2 P7 X0", 29),
        ([], "G53 G2 X1 I1 F100", 30),
        ([], "G80 X1", 31),
        (["F100"], "G2 Z5 I5", 32),
        (["F100"], "G2 X10 Y10 I1", 33),  # end not on the circle
        (["F100"], "G2 R5", 26),
        (["F100"], "G2 Z1 R5", 32),
        (["F100", "G0 X5"], "G2 X5 R5", 33),  # R arc ending where it starts
        (["F100"], "G2 X10 R1", 34),  # chord longer than the diameter
        (["F100"], "G2 X10", 35),
        (["F100"], "G1 X1 I1", 36),
        ([], "P5", 36),
        ([], "G43.1 X1", 37),
        ([], "T300", 38),
        ([], "G61.1", 20),
        ([], "G90.1", 20),
        ([], "G43 Z1", 20),
    ],
)
def test_error_codes(machine, setup, line, code):
    it, _ = run(setup, machine)
    with pytest.raises(GrblError) as e:
        it.execute(line)
    assert e.value.code == code
    assert f"error:{code}" in str(e.value)


def test_refused_line_leaves_state_unchanged(machine):
    it, _ = run(["G21 G90 F500", "G1 X10"], machine)
    with pytest.raises(GrblError):
        it.execute("G91 G20 G1 X1 X2")
    assert it.position == (10.0, 0.0, 0.0)
    (mv,) = it.execute("X20")  # still G90, mm, G1 at F500
    assert mv.target == (20.0, 0.0, 0.0) and mv.feed == 500 and not mv.rapid


def test_system_lines_are_not_gcode(machine):
    with pytest.raises(GrblError):
        Interpreter(machine).execute("$H")


# ----------------------------------------------------------------------------- modal state


def test_distance_units_and_offsets(machine):
    it, out = run(
        [
            "G21 G90 G1 X10 Y10 F600",
            "G91 X5",  # incremental
            "G90 G20 X1",  # inches: 25.4 mm, F stays in mm/min until set again
            "G21 G92 X0 Y0",  # here is now (0, 0)
            "X10",
            "G10 L2 P1 X100",  # G54 X offset while G54 is active
            "G0 X0",
            "G53 G0 X7",
            "G92.1",
            "G0 X1",
        ],
        machine,
    )
    targets = [m.target[:2] for m in out]
    assert targets[0] == (10, 10)
    assert targets[1] == (15, 10)
    assert targets[2] == pytest.approx((25.4, 10))
    assert targets[3] == pytest.approx((35.4, 10))
    assert targets[4] == pytest.approx((125.4, 10))  # G54 100 + G92 25.4 + 0
    assert targets[5] == (7, 10)
    assert targets[6] == pytest.approx((101, 10))  # G92 gone, G54 still 100
    assert out[2].feed == 600
    it.execute("G20 F10")
    assert it.state.feed == pytest.approx(254)


def test_inverse_time_feed(machine):
    _, out = run(["G93 G1 X30 F2"], machine)  # 30 mm in 1/2 min = 60 mm/min
    assert out[0].feed == pytest.approx(60)


def test_laser_stops_and_powers(machine):
    it, out = run(["G21 G90", "M4 S0"], machine)
    assert out == [Stop("spindle", spindle=4, s=0.0)]
    assert it.execute("G0 X10 S0") == [Move((10, 0, 0), 0.0, True, 4, 0.0)]
    (mv,) = it.execute("G1 X20 S800 F1500")  # S on a motion line: no stop
    assert mv.s == 800 and mv.spindle == 4 and not mv.rapid
    (g0,) = it.execute("G0 X0")  # laser mode: G0 plans S0
    assert g0.s == 0
    assert it.execute("S500") == [Stop("spindle", spindle=4, s=0.0)]  # S-only line: full stop
    assert it.execute("G1 S600") == [Stop("spindle", spindle=4, s=600.0)]
    assert it.execute("M4") == []  # no change, no stop
    assert [s.reason for s in it.execute("G4 P0.5")] == ["dwell"]
    assert it.execute("M8") == [Stop("coolant", spindle=4, s=600.0)]
    out = it.execute("M5 M9 M2")
    assert [s.reason for s in out] == ["spindle", "coolant", "end"]
    assert it.state.spindle == 0 and it.state.motion == 1  # M2 resets to G1, M5


def test_m3_mode_change_forces_sync(machine):
    it, _ = run(["M3 S100", "G1 X1 F100"], machine)
    assert [s.reason for s in it.execute("G0")] == ["spindle"]  # G1 → G0 without motion
    assert [s.reason for s in it.execute("G1")] == ["spindle"]  # and back


def test_g28_goes_home(machine):
    it, out = run(["G0 X50 Y50", "G28.1", "G0 X0 Y0", "G28 X10", "G28"], machine)
    # G28 X10: via X10, then home on the named axes only (Y stays); G28: all axes home
    assert [m.target[:2] for m in out[-3:]] == [(10, 0), (50, 0), (50, 50)]
    assert all(m.rapid for m in out)


# ----------------------------------------------------------------------------- arcs


def reference_mc_arc(position, target, offset, radius, clockwise, tolerance):
    """motion_control.c mc_arc, transliterated line by line (XY plane)."""
    pos = list(position)
    c0, c1 = pos[0] + offset[0], pos[1] + offset[1]
    r0, r1 = -offset[0], -offset[1]
    rt0, rt1 = target[0] - c0, target[1] - c1
    ang = math.atan2(r0 * rt1 - r1 * rt0, r0 * rt0 + r1 * rt1)
    if clockwise:
        if ang >= -5e-7:
            ang -= 2 * math.pi
    elif ang <= 5e-7:
        ang += 2 * math.pi
    segments = math.floor(abs(0.5 * ang * radius) / math.sqrt(tolerance * (2 * radius - tolerance)))
    out = []
    if segments:
        th = ang / segments
        lin = (target[2] - pos[2]) / segments
        cos_t = 2.0 - th * th
        sin_t = th * 0.16666667 * (cos_t + 4.0)
        cos_t *= 0.5
        count = 0
        for i in range(1, segments):
            if count < 12:
                ri = r0 * sin_t + r1 * cos_t
                r0 = r0 * cos_t - r1 * sin_t
                r1 = ri
                count += 1
            else:
                ci, si = math.cos(i * th), math.sin(i * th)
                r0 = -offset[0] * ci + offset[1] * si
                r1 = -offset[0] * si - offset[1] * ci
                count = 0
            pos[0], pos[1] = c0 + r0, c1 + r1
            pos[2] += lin
            out.append(list(pos))
    return out, segments


@pytest.mark.parametrize(
    "pos, target, offset, cw",
    [
        ((0, 0, 0), (0, 0, 0), (10, 0, 0), True),  # full circle r = 10
        ((0, 0, 0), (20, 0, 5), (10, 0, 0), False),  # half helix
        ((3, 4, 0), (5, -2, 0), (-3, -4, 0), True),
        ((0, 0, 0), (100, 100, 0), (100, 0, 0), False),
    ],
)
def test_arc_points_match_mc_arc(pos, target, offset, cw):
    radius = math.hypot(offset[0], offset[1])
    ref, segments = reference_mc_arc(pos, target, offset, radius, cw, 0.002)
    got = arc_points(pos, target, offset, radius, clockwise=cw, tolerance=0.002)
    assert got.shape == (max(segments - 1, 0), 3)
    assert np.allclose(got, ref, rtol=0, atol=1e-9)


def test_arc_segment_count_and_chords(machine):
    # full circle r = 10 at $12 = 0.002: ⌊π·10 / √(0.002·19.998)⌋ = 157 segments
    assert arc_segments(2 * math.pi, 10.0, 0.002) == 157
    _, out = run(["G21 G90 F1000", "G2 X0 Y0 I10 J0"], machine)
    assert len(out) == 157
    pts = np.array([(0.0, 0.0)] + [m.target[:2] for m in out])
    assert np.allclose(np.hypot(pts[:, 0] - 10, pts[:, 1]), 10, atol=1e-4)
    mid = 0.5 * (pts[1:] + pts[:-1])
    sagitta = 10 - np.hypot(mid[:, 0] - 10, mid[:, 1])
    # ⌊…⌋ makes chords a little longer than the tolerance allows, and the small-angle
    # rotation shrinks the radius slightly: GRBL's chords deviate up to ≈ 1 % more
    assert 0.002 * 0.99 < sagitta.max() <= 0.002 * 1.01
    # a coarser tolerance gives fewer chords
    coarse = Interpreter(machine.with_settings({12: 0.05}))
    assert len(coarse.execute("G2 X0 Y0 I10 J0 F1000")) == arc_segments(2 * math.pi, 10, 0.05)


def test_radius_arc_centre(machine):
    _, out = run(["F600", "G2 X10 R5"], machine)  # CW semicircle over the top
    ys = [m.target[1] for m in out]
    assert max(ys) == pytest.approx(5, abs=0.005) and min(ys) >= -1e-9
    _, out = run(["F600", "G3 X10 R5"], machine)
    assert min(m.target[1] for m in out) == pytest.approx(-5, abs=0.005)
    _, out = run(["F600", "G2 X10 R-5"], machine)  # R < 0: the long way (still 180° here)
    assert len(out) > 1


# ----------------------------------------------------------------------------- files


def test_interpret_program(machine):
    prog = interpret(
        ["G21 G90", "M4 S0", "; operation: cut", "G1 X10 S900 F1200", "G1 X10 Q1",
         "(operation: engrave)", "G1 Y5 S100", "M5"],
        machine,
    )  # fmt: skip
    assert prog.lines == 8
    assert [e[:2] for e in prog.errors] == [(5, 20)]
    assert prog.operations[4] == "cut" and prog.operations[7] == "engrave"
    assert prog.operations[1] == "job"
    assert [ln for ln, it in prog.items if isinstance(it, Move)] == [4, 7]
    assert prog.sent_bytes == sum(len(clean_line(t)) + 1 for t in ["G21 G90", "M4 S0",
                                  "G1 X10 S900 F1200", "G1 X10 Q1", "G1 Y5 S100", "M5"])  # fmt: skip
