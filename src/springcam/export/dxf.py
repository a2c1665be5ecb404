"""DXF of one sheet's job: layers CUT (red) and ENGRAVE (blue), millimetres.

Default R2010 with LWPOLYLINE entities; ``r12=True`` writes AutoCAD R12 with 2D POLYLINE
entities, which old laser software still wants. Both say millimetres the way importers
read it: ``$INSUNITS = 4`` (LibreCAD/libdxfrw, AutoCAD) and ``$MEASUREMENT = 1`` (Inkscape's
``dxf_input.py`` with "Read from file" looks at ``$MEASUREMENT`` only and takes inches
without it). R12 headers define neither, so ezdxf leaves them out of R12; we add both to
the R12 header ourselves (readers keep header variables they meet, whatever the version).
``$EXTMIN``/``$EXTMAX`` are the paths' extents (ezdxf leaves them at ±1e20), and the kerf
note (``kerf_note.kerf_note``) opens the file as 999 comments.
"""

from __future__ import annotations

import io
import logging

import numpy as np

LAYERS = {"cut": ("CUT", 1), "engrave": ("ENGRAVE", 5)}  # name, ACI colour (1 red, 5 blue)
#: header variables that state millimetres: (name, group code, value)
MM_HEADER = (("$INSUNITS", 70, 4), ("$MEASUREMENT", 70, 1))


def _extents(job) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """(EXTMIN, EXTMAX) of the job's paths; the sheet when there are none."""
    pts = [np.asarray(p.points, dtype=np.float64) for p in job.paths if len(p.points)]
    if not pts:
        W, H = job.sheet.size_mm
        return (0.0, 0.0, 0.0), (float(W), float(H), 0.0)
    allp = np.vstack(pts)
    lo, hi = allp.min(axis=0), allp.max(axis=0)
    return (float(lo[0]), float(lo[1]), 0.0), (float(hi[0]), float(hi[1]), 0.0)


def _add_r12_units(text: str) -> str:
    """``MM_HEADER`` written into an R12 header (ezdxf drops them for R12)."""
    head, sep, rest = text.partition("  0\nENDSEC\n")  # the header is the first section
    if not sep or "HEADER" not in head:
        raise ValueError("DXF text has no HEADER section")
    extra = "".join(f"  9\n{name}\n {code}\n{value}\n" for name, code, value in MM_HEADER)
    return head + extra + sep + rest


def _comments(lines) -> str:
    return "".join(f"999\n{line}\n" for line in lines)


def to_dxf(job, *, r12: bool = False, **_ignored) -> str:
    """The job as DXF text (sheet frame, origin lower-left, mm)."""
    import ezdxf
    from ezdxf import units

    from springcam.export.kerf_note import kerf_note_lines

    if r12:  # R12 has no $INSUNITS; ezdxf.new warns about that whatever we pass
        quiet = logging.getLogger("ezdxf")
        level = quiet.level
        quiet.setLevel(logging.ERROR)
        try:
            doc = ezdxf.new("R12", units=units.MM)
        finally:
            quiet.setLevel(level)
    else:
        doc = ezdxf.new("R2010", units=units.MM)
        doc.header["$MEASUREMENT"] = 1  # metric
    for name, colour in LAYERS.values():
        doc.layers.add(name, color=colour)
    msp = doc.modelspace()
    for p in job.paths:
        layer = LAYERS[p.op][0]
        pts = np.asarray(p.points, dtype=np.float64)
        closed = bool(p.closed)
        if closed and len(pts) > 2 and np.allclose(pts[0], pts[-1]):
            pts = pts[:-1]
        xy = [(float(x), float(y)) for x, y in pts]
        if r12:
            msp.add_polyline2d(xy, close=closed, dxfattribs={"layer": layer})
        else:
            msp.add_lwpolyline(xy, format="xy", close=closed, dxfattribs={"layer": layer})
    W, H = job.sheet.size_mm
    # doc.write copies the modelspace's extents/limits into the header ($EXTMIN … $LIMMAX)
    msp.reset_extents(*_extents(job))
    msp.reset_limits((0.0, 0.0), (float(W), float(H)))
    stream = io.StringIO()
    doc.write(stream)
    text = stream.getvalue()
    if r12:
        text = _add_r12_units(text)
    note = (f"springcam sheet {job.sheet.id}, millimetres", *kerf_note_lines(job.profile.kerf_mm))
    return _comments(note) + text
