"""The atomic writer: whole files or none, with the mode an ordinary ``open()`` gives."""

import os
import stat

import pytest

from springcam.export import files


@pytest.fixture
def umask():
    """Run a test under a known umask and put the old one back."""
    old = os.umask(0o022)

    def set_(mask: int) -> None:
        os.umask(mask)

    yield set_
    os.umask(old)


def _mode(path) -> int:
    return stat.S_IMODE(os.stat(path).st_mode)


@pytest.mark.parametrize("mask", [0o022, 0o002, 0o077])
def test_written_files_respect_the_umask(tmp_path, umask, mask):
    umask(mask)
    assert files.current_umask() == mask
    a = files.atomic_write_text(tmp_path / "a.gcode", "G21\n")
    b = files.atomic_write_bytes(tmp_path / "sub" / "b.png", b"\x89PNG")
    with files.atomic_path(tmp_path / "c.stl", suffix=".stl") as tmp:
        tmp.write_bytes(b"solid x\nendsolid x\n")
    plain = tmp_path / "plain.txt"
    plain.write_text("x")  # what open() gives under this umask
    for p in (a, b, tmp_path / "c.stl"):
        assert _mode(p) == 0o666 & ~mask == _mode(plain), p
    assert a.read_text() == "G21\n" and (tmp_path / "c.stl").read_bytes().startswith(b"solid")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.gcode", "c.stl", "plain.txt", "sub"]


def test_failed_writes_leave_nothing(tmp_path, umask):
    (tmp_path / "c.stl").write_text("old")
    with pytest.raises(RuntimeError), files.atomic_path(tmp_path / "c.stl") as tmp:
        tmp.write_text("half")
        raise RuntimeError("exporter failed")
    assert [p.name for p in tmp_path.iterdir()] == ["c.stl"]
    assert (tmp_path / "c.stl").read_text() == "old"


def test_staged_output_keeps_modes(tmp_path, umask):
    umask(0o022)
    out = tmp_path / "out"
    with files.staged_output(out) as stage:
        files.atomic_write_text(stage / "sheets" / "s.svg", "<svg/>")
        (stage / "plan.json").write_text("{}")
    assert _mode(out / "sheets" / "s.svg") == 0o644 and _mode(out / "plan.json") == 0o644
    assert _mode(out) == 0o755 and _mode(out / "sheets") == 0o755
