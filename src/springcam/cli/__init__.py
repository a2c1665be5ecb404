"""The ``springcam`` command: thin typer commands that parse, call ``pipeline`` and report.

Each command group lives in its own module and registers itself on ``app``.
"""

from __future__ import annotations

# command modules register themselves on import
from springcam.cli import info  # noqa: F401,E402
from springcam.cli.common import app, main  # noqa: F401

for _name in ("analyze", "optimize", "plan", "machine", "simulate"):
    try:
        __import__(f"springcam.cli.{_name}")
    except ModuleNotFoundError as _exc:  # a command group not written yet
        if _exc.name != f"springcam.cli.{_name}":
            raise
