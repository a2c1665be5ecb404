"""Per-sheet exporters in one registry: format → pure function ``(job, options) → text``.

Writing is a separate step (``write_sheet_files``) that puts every file through the atomic
writer, so a golden-file test only needs the returned text.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from springcam import tol
from springcam.export.files import atomic_write_text
from springcam.export.kerf_note import kerf_note, kerf_note_lines  # noqa: F401 (re-exported)


@dataclass(frozen=True)
class ExportOptions:
    """Options of the sheet exporters (each reads the ones it needs)."""

    machine: object = None  # params.Machine, needed by G-code
    origin: tuple[float, float] = (0.0, 0.0)  # sheet's lower-left on the bed (G-code)
    dxf_r12: bool = False
    arc_tol: float = tol.ARC_MM




def _svg(job, opts: ExportOptions) -> str:
    from springcam.export.svg import to_svg

    return to_svg(job)


def _dxf(job, opts: ExportOptions) -> str:
    from springcam.export.dxf import to_dxf

    return to_dxf(job, r12=opts.dxf_r12)


def _gcode(job, opts: ExportOptions) -> str:
    from springcam.export.gcode import to_gcode

    if opts.machine is None:
        from springcam.params import DEFAULT_MACHINE, load_machine

        machine = load_machine(DEFAULT_MACHINE)
    else:
        machine = opts.machine
    return to_gcode(job, machine=machine, origin=opts.origin, arc_tol=opts.arc_tol)


SHEET_EXPORTERS: dict[str, Callable[[object, ExportOptions], str]] = {
    "svg": _svg,
    "dxf": _dxf,
    "gcode": _gcode,
}


def export_sheet(job, fmt: str, opts: ExportOptions | None = None) -> str:
    """Text of one sheet in format ``fmt`` ("svg", "dxf", "gcode")."""
    from springcam.errors import InputError

    try:
        fn = SHEET_EXPORTERS[fmt]
    except KeyError:
        raise InputError(
            f"unknown sheet format {fmt!r}; valid: {', '.join(SHEET_EXPORTERS)}"
        ) from None
    return fn(job, opts or ExportOptions())


def render_sheets(jobs, opts: ExportOptions, formats=tuple(SHEET_EXPORTERS)) -> dict:
    """{sheet id: {fmt: text}} for every job (pure, nothing written)."""
    return {job.sheet.id: {f: export_sheet(job, f, opts) for f in formats} for job in jobs}


def write_sheet_files(rendered: dict, out_dir: str | Path) -> dict[str, list[str]]:
    """Write ``OUT/sheets/<sheet id>.<fmt>`` atomically; returns sheet id → relative paths."""
    out = Path(out_dir)
    files: dict[str, list[str]] = {}
    for sheet_id, texts in rendered.items():
        for fmt, text in texts.items():
            rel = Path("sheets") / f"{sheet_id}.{fmt}"
            atomic_write_text(out / rel, text)
            files.setdefault(sheet_id, []).append(rel.as_posix())
    return files
