"""GRBL 1.1 protocol parsing: every message type, code tables, real-time bytes."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st

from springcam.machine import grbl
from springcam.machine.grbl import (
    Alarm,
    Banner,
    Error,
    Feedback,
    GcodeState,
    Message,
    Ok,
    Realtime,
    Setting,
    StartupLine,
    StatusReport,
    Unknown,
    format_status,
    parse_line,
    parse_status,
)

GRBL_MD = Path(__file__).resolve().parents[2].parent / "shared" / "GRBL.md"


def test_ok_and_error_are_the_only_responses():
    assert parse_line("ok") == Ok("ok") and parse_line("ok").is_response
    e = parse_line("error:22\r\n")
    assert isinstance(e, Error) and e.code == 22 and e.is_response
    assert "feed rate" in e.message
    for line in ("ALARM:3", "<Idle|MPos:0.000,0.000,0.000|FS:0,0>", "[MSG:Enabled]",
                 "[GC:G0 G54 G17 G21 G90 G94 M5 M9 T0 F0 S0]", "$0=10", ">G21:ok",
                 "Grbl 1.1h ['$' for help]", "[VER:1.1h.20190830:]", "noise"):  # fmt: skip
        assert not parse_line(line).is_response, line


def test_alarm_banner_messages_feedback():
    a = parse_line("ALARM:3")
    assert isinstance(a, Alarm) and a.code == 3 and a.position_lost and "reset" in a.message
    assert not parse_line("ALARM:2").position_lost
    b = parse_line("Grbl 1.1h ['$' for help]")
    assert isinstance(b, Banner) and b.version == "1.1h"
    m = parse_line("[MSG:'$H'|'$X' to unlock]")
    assert isinstance(m, Message) and m.text == "'$H'|'$X' to unlock"
    gc = parse_line("[GC:G1 G54 G17 G21 G90 G94 M4 M9 T0 F1500 S800]")
    assert isinstance(gc, GcodeState) and gc.feed == 1500 and gc.spindle == 800
    assert gc.word("M") == "M4" and gc.word("Q") is None
    for raw, key, value in [("[VER:1.1h.20190830:]", "VER", "1.1h.20190830:"),
                            ("[OPT:V,15,128]", "OPT", "V,15,128"),
                            ("[G54:0.000,0.000,0.000]", "G54", "0.000,0.000,0.000"),
                            ("[PRB:0.000,0.000,0.000:0]", "PRB", "0.000,0.000,0.000:0"),
                            ("[HLP:$$ $# $G $I $N $x=val $Nx=line $J=line $SLP $C $X $H ~ ! ? ctrl-x]",
                             "HLP", "$$ $# $G $I $N $x=val $Nx=line $J=line $SLP $C $X $H ~ ! ? ctrl-x"),
                            ("[echo:G1X1]", "echo", "G1X1")]:  # fmt: skip
        fb = parse_line(raw)
        assert isinstance(fb, Feedback) and (fb.key, fb.value) == (key, value)


def test_settings_and_startup_lines():
    s = parse_line("$11=0.010")
    assert isinstance(s, Setting) and (s.number, s.value) == (11, 0.01)
    assert grbl.parse_settings(["$30=1000", "$32=1", "ok", "[MSG:x]", "$130=400.000"]) == {
        30: 1000.0, 32: 1.0, 130: 400.0}  # fmt: skip
    assert isinstance(parse_line("$N0=G21"), Unknown)  # startup-line listing, not a setting
    st_ok = parse_line(">G21G90:ok")
    assert isinstance(st_ok, StartupLine) and st_ok.ok and st_ok.line == "G21G90"
    st_err = parse_line(">G21X:error:20")
    assert isinstance(st_err, StartupLine) and not st_err.ok and st_err.code == 20


def test_unknown_and_malformed_never_raise():
    for raw in ("", "okay", "error:x", "ALARM:", "<Nope|MPos:1,2,3>", "<Run|MPos:a,b,c>",
                "<Run|Bf:1>", "[no colon]", b"\xff\xfe garbage"):  # fmt: skip
        assert isinstance(parse_line(raw), Unknown), raw


def test_status_measured_example():
    r = parse_line("<Run|MPos:92.475,99.575,0.000|Bf:0,26|FS:1500,800|Ov:100,100,100|A:C>")
    assert isinstance(r, StatusReport)
    assert r.state == "Run" and r.substate is None and r.mpos == (92.475, 99.575, 0.0)
    assert (r.planner_free, r.rx_free, r.feed, r.spindle) == (0, 26, 1500, 800)
    assert r.overrides == (100, 100, 100) and r.accessories == "C"


def test_status_wpos_wco_and_substates():
    r = parse_status("<Hold:1|WPos:1.000,2.000,0.000|F:500|Pn:XP|WCO:10.000,20.000,0.000>")
    assert r.label == "Hold:1" and r.feed == 500 and r.spindle is None and r.pins == "XP"
    assert r.machine_position() == (11.0, 22.0, 0.0)
    later = parse_status("<Idle|WPos:5.000,5.000,0.000|FS:0,0>")
    assert later.machine_position() is None  # no WCO in this report
    assert later.machine_position(r.wco) == (15.0, 25.0, 0.0)
    m = parse_status("<Door:2|MPos:15.000,25.000,0.000|Ln:42>")
    assert m.label == "Door:2" and m.line == 42
    assert m.work_position((10.0, 20.0, 0.0)) == (5.0, 5.0, 0.0)


def test_every_code_of_grbl_md_has_a_message():
    errors = set(range(1, 18)) | set(range(20, 39))
    assert set(grbl.ERROR_MESSAGES) == errors
    assert set(grbl.ALARM_MESSAGES) == set(range(1, 11))
    if GRBL_MD.exists():  # the codes listed in the shared protocol notes
        text = GRBL_MD.read_text()
        section = text[text.index("## Codes") :]
        err_part, alarm_part = section.split("ALARM:", 1)
        listed = {int(n) for n in re.findall(r"(?:^|·)\s*(\d+)\s", err_part.split("error:", 1)[1])}
        assert listed <= set(grbl.ERROR_MESSAGES)
        alarms = {int(n) for n in re.findall(r"(\d+)\s+[a-z]", alarm_part.split("## ", 1)[0])}
        assert alarms <= set(grbl.ALARM_MESSAGES)
    assert "unknown" in grbl.error_message(99) and "unknown" in grbl.alarm_message(99)


def test_realtime_bytes():
    assert Realtime.STATUS.byte == b"?" and Realtime.FEED_HOLD.byte == b"!"
    assert Realtime.CYCLE_START.byte == b"~" and Realtime.SOFT_RESET.byte == b"\x18"
    assert (Realtime.SAFETY_DOOR, Realtime.JOG_CANCEL, Realtime.SPINDLE_STOP) == (0x84, 0x85, 0x9E)
    assert grbl.override_bytes("feed", 100) == b"\x90"
    assert grbl.override_bytes("feed", 123) == b"\x90\x91\x91\x93\x93\x93"
    assert grbl.override_bytes("spindle", 85) == b"\x99\x9b\x9d\x9d\x9d\x9d\x9d"
    assert grbl.override_bytes("rapid", 25) == b"\x97"
    for kind, pct in (("feed", 5), ("feed", 201), ("rapid", 75), ("laser", 100)):
        with pytest.raises(ValueError):
            grbl.override_bytes(kind, pct)


def test_settings_writes_are_recognised():
    for line in ("$32=1", "$X", "$H", "$C", "$RST=$", "$N0=G21", "$I=X", "G10L2P1X0Y0",
                 "G10L20P1X0", "G28.1", "G30.1", "G90G28.1"):  # fmt: skip
        assert grbl.is_settings_write(line), line
    for line in ("G1X10Y10F1000", "G10", "G28", "G30", "M4S1000", "G0X0Y0", "G1X28.1"):
        assert not grbl.is_settings_write(line), line


# ---------------------------------------------------------------- hypothesis: status reports

coords = st.tuples(*[st.integers(-999_999, 999_999).map(lambda v: v / 1000)] * 3)
state_sub = st.one_of(
    st.sampled_from(["Idle", "Run", "Jog", "Alarm", "Check", "Home", "Sleep"]).map(
        lambda s: (s, None)
    ),
    st.tuples(st.just("Hold"), st.integers(0, 1)),
    st.tuples(st.just("Door"), st.integers(0, 3)),
)
pins = st.sets(st.sampled_from(list(grbl.PIN_LETTERS))).map(lambda s: "".join(sorted(s)) or None)
acc = st.sets(st.sampled_from(list(grbl.ACCESSORY_LETTERS))).map(
    lambda s: "".join(sorted(s)) or None
)


@st.composite
def reports(draw):
    state, sub = draw(state_sub)
    use_mpos = draw(st.booleans())
    pos = draw(coords)
    bf = draw(st.one_of(st.none(), st.tuples(st.integers(0, 15), st.integers(0, 128))))
    feed = draw(st.one_of(st.none(), st.integers(0, 30000).map(float)))
    spindle = (
        draw(st.one_of(st.none(), st.integers(0, 1000).map(float))) if feed is not None else None
    )
    return StatusReport(
        raw="",
        state=state,
        substate=sub,
        mpos=pos if use_mpos else None,
        wpos=None if use_mpos else pos,
        wco=draw(st.one_of(st.none(), coords)),
        planner_free=None if bf is None else bf[0],
        rx_free=None if bf is None else bf[1],
        line=draw(st.one_of(st.none(), st.integers(1, 9_999_999))),
        feed=feed,
        spindle=spindle,
        overrides=draw(
            st.one_of(
                st.none(),
                st.tuples(
                    st.integers(10, 200), st.sampled_from([25, 50, 100]), st.integers(10, 200)
                ),
            )
        ),
        pins=draw(pins),
        accessories=draw(acc),
    )


@given(reports())
def test_status_round_trip(report):
    text = format_status(report)
    parsed = parse_line(text)
    assert isinstance(parsed, StatusReport)
    from dataclasses import replace

    assert replace(parsed, raw="") == report
    assert parsed.raw == text


@given(st.lists(st.sampled_from(["MPos:1.000,2.000,3.000", "Bf:15,128", "FS:100,5", "Ov:100,100,100",
                                 "WCO:0.000,0.000,0.000", "Pn:Z", "A:S", "Ln:7", "Zz:unknown"]),
                unique=True),
       st.sampled_from(["Idle", "Run", "Hold:0"]))  # fmt: skip
def test_status_fields_in_any_order(fields, state):
    r = parse_status("<" + "|".join([state, *fields]) + ">")
    assert r.label == state
    assert (r.mpos is not None) == ("MPos:1.000,2.000,3.000" in fields)
    assert (r.line == 7) == ("Ln:7" in fields)


@given(st.text(max_size=60))
def test_parse_line_total(text):
    reply = parse_line(text)
    assert isinstance(reply, grbl.Reply)
