"""Profiles and machines: shipped files load, bad values give one-line errors naming file and key."""

import pytest

from springcam import params
from springcam.errors import InputError

GOOD = """
material = "plywood"
thickness_mm = 3
kerf_mm = 0.2
min_strip_width_mm = 2
[cut]
speed_mm_min = 600
power_pct = 90
passes = 1
[engrave]
speed_mm_min = 3000
power_pct = 20
passes = 1
[sheet]
width_mm = 400
height_mm = 300
"""


def test_shipped_profiles_and_machines_load():
    names = set(params.available("profiles"))
    assert {"plywood-3mm", "plywood-1.5mm", "mdf-3mm", "acrylic-3mm", "cardboard-2mm"} <= names
    for path in params.available("profiles").values():
        p = params.read_profile(path)
        assert 0.08 <= p.kerf_mm <= 0.25
        assert p.min_gap_mm > p.kerf_mm
    m = params.load_machine("grbl")
    assert m.rx_buffer == 128 and m.s_max == 1000 and m.laser_mode
    assert m.bed_mm == (400.0, 400.0)


def test_profile_from_path(tmp_path):
    f = tmp_path / "mine.toml"
    f.write_text(GOOD)
    p = params.load_profile(f)
    assert p.name == "mine" and p.sheet_mm == (400.0, 300.0) and p.margin_mm == 5.0


@pytest.mark.parametrize(
    "old,new,needle",
    [
        ("kerf_mm = 0.2", "kerf_mm = -0.1", "kerf_mm = -0.1"),
        ("power_pct = 90", "power_pct = 120", "cut.power_pct = 120"),
        ("thickness_mm = 3\n", "", "missing key thickness_mm"),
        ("passes = 1\n[engrave]", "passes = 1.5\n[engrave]", "cut.passes"),
        ("[sheet]", "[sheetx]", "missing table [sheet]"),
    ],
)
def test_bad_profile_names_file_key_value(tmp_path, old, new, needle):
    f = tmp_path / "bad.toml"
    f.write_text(GOOD.replace(old, new, 1))
    with pytest.raises(InputError) as info:
        params.load_profile(f)
    msg = str(info.value)
    assert needle in msg and str(f) in msg and "\n" not in msg


def test_unknown_profile_lists_known():
    with pytest.raises(InputError, match="known: .*plywood-3mm"):
        params.load_profile("balsa-99mm")


def test_machine_setting_override_and_unknown():
    m = params.load_machine("grbl").with_settings({120: 500})
    assert m.settings[120] == 500
    with pytest.raises(InputError, match=r"unknown GRBL setting \$999"):
        m.with_settings({999: 1})


def test_bad_machine_file(tmp_path):
    f = tmp_path / "m.toml"
    f.write_text("[settings]\n30 = 0\n")
    with pytest.raises(InputError, match="settings.30"):
        params.load_machine(f)
