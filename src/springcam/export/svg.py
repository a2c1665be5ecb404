"""SVG of one sheet's job: mm units with a matching viewBox, stroke-only hairlines, one
group per operation (red ``#ff0000`` cut, blue ``#0000ff`` engrave), so Inkscape and
LightBurn open it at true size and map the colours to their cut/engrave layers.

Strokes are 0.1 mm: thin enough to read as hairlines, wide enough to show in Inkscape at
normal zoom and in a 100 dpi export (0.01 mm looked like an empty sheet); LightBurn cuts
the path's centre line whatever the width. ``<desc>`` carries the kerf note
(``kerf_note.kerf_note``): the paths already include the kerf offset.

The sheet frame has its origin at the lower-left; SVG's y axis points down, so y is written
as ``H − y`` (no transforms: every importer reads plain coordinates the same way).
"""

from __future__ import annotations

from xml.sax.saxutils import escape

import numpy as np

COLOURS = {"cut": "#ff0000", "engrave": "#0000ff"}
HAIRLINE_MM = 0.1
OP_ORDER = ("engrave", "cut")


def _fmt(v: float) -> str:
    s = f"{v:.4f}".rstrip("0").rstrip(".")
    return "0" if s in ("-0", "") else s


def path_d(points, height: float, closed: bool) -> str:
    """SVG path data of a (k, 2) polyline in the sheet frame."""
    pts = np.asarray(points, dtype=np.float64)
    if closed and len(pts) > 1 and np.allclose(pts[0], pts[-1]):
        pts = pts[:-1]
    coords = [f"{_fmt(x)},{_fmt(height - y)}" for x, y in pts]
    return "M" + coords[0] + ("L" + " ".join(coords[1:]) if len(coords) > 1 else "") + (
        "Z" if closed else "")


def to_svg(job, **_ignored) -> str:
    """The job as an SVG document (text)."""
    from springcam.export.kerf_note import kerf_note

    W, H = job.sheet.size_mm
    out = [
        '<?xml version="1.0" encoding="UTF-8"?>',
        f'<svg xmlns="http://www.w3.org/2000/svg" '
        f'xmlns:inkscape="http://www.inkscape.org/namespaces/inkscape" version="1.1" '
        f'width="{_fmt(W)}mm" height="{_fmt(H)}mm" viewBox="0 0 {_fmt(W)} {_fmt(H)}">',
        f"<title>springcam {escape(job.sheet.id)} ({escape(job.sheet.material)})</title>",
        f"<desc>{escape(kerf_note(job.profile.kerf_mm))}</desc>",
    ]
    for op in OP_ORDER:
        paths = [p for p in job.paths if p.op == op]
        out.append(
            f'<g id="{op}" inkscape:groupmode="layer" inkscape:label="{op}" fill="none" '
            f'stroke="{COLOURS[op]}" stroke-width="{HAIRLINE_MM}">'
        )
        for p in paths:
            out.append(f'<path data-part="{escape(p.part_id)}" d="{path_d(p.points, H, p.closed)}"/>')
        out.append("</g>")
    out.append("</svg>")
    return "\n".join(out) + "\n"
