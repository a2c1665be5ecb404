"""`import springcam` stays light: no OCP/build123d, cyipopt or pyserial at import time."""

import subprocess
import sys

HEAVY = ("build123d", "OCP", "cyipopt", "serial")


def _loaded_after(statement: str) -> set[str]:
    code = (
        f"{statement}\nimport sys\n"
        f"print(','.join(m for m in {HEAVY!r} if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return {m for m in out.stdout.strip().split(",") if m}


def test_import_springcam_is_light():
    assert _loaded_after("import springcam") == set()


def test_import_cli_is_light():
    assert _loaded_after("import springcam.cli") == set()
