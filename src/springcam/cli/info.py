"""``springcam profiles`` and ``springcam machines``: list what is installed."""

from __future__ import annotations

from typing import Annotated

import typer
from rich.table import Table

from springcam import params
from springcam.cli.common import app, console, handle_errors, print_json

Json = Annotated[bool, typer.Option("--json", help="Print one JSON object.")]


@app.command("profiles")
@handle_errors
def profiles_cmd(json: Json = False) -> None:
    """List the material profiles found (user folder first, then the shipped ones)."""
    rows = [params.read_profile(p) for p in params.available("profiles").values()]
    if json:
        print_json(
            [
                {
                    "name": p.name,
                    "material": p.material,
                    "thickness_mm": p.thickness_mm,
                    "kerf_mm": p.kerf_mm,
                    "min_strip_width_mm": p.min_strip_width_mm,
                    "sheet_mm": list(p.sheet_mm),
                    "path": p.path,
                }
                for p in rows
            ]
        )
        return
    table = Table(title="material profiles")
    for col in ("name", "material", "thick mm", "kerf mm", "min strip mm", "sheet mm", "file"):
        table.add_column(col)
    for p in rows:
        table.add_row(
            p.name,
            p.material,
            f"{p.thickness_mm:g}",
            f"{p.kerf_mm:g}",
            f"{p.min_strip_width_mm:g}",
            f"{p.sheet_mm[0]:g}×{p.sheet_mm[1]:g}",
            p.path,
        )
    console.print(table)


@app.command("machines")
@handle_errors
def machines_cmd(json: Json = False) -> None:
    """List the machine definitions found."""
    rows = [params.read_machine(p) for p in params.available("machines").values()]
    if json:
        print_json(
            [
                {
                    "name": m.name,
                    "firmware": m.firmware,
                    "bed_mm": list(m.bed_mm),
                    "s_max": m.s_max,
                    "rx_buffer": m.rx_buffer,
                    "baud": m.baud,
                    "path": m.path,
                }
                for m in rows
            ]
        )
        return
    table = Table(title="machines")
    for col in ("name", "firmware", "bed mm", "max rate mm/min", "accel mm/s²", "S max", "file"):
        table.add_column(col)
    for m in rows:
        s = m.settings
        table.add_row(
            m.name,
            m.firmware,
            f"{s[130]:g}×{s[131]:g}",
            f"{s[110]:g}/{s[111]:g}",
            f"{s[120]:g}/{s[121]:g}",
            f"{s[30]:g}",
            m.path,
        )
    console.print(table)
