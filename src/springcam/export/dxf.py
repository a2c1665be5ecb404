"""DXF of one sheet's job: layers CUT (red) and ENGRAVE (blue), millimetres.

Default R2010 with LWPOLYLINE entities and ``$INSUNITS = 4`` (mm); ``r12=True`` writes
AutoCAD R12 with 2D POLYLINE entities, which old laser software still wants.
"""

from __future__ import annotations

import io
import logging

import numpy as np

LAYERS = {"cut": ("CUT", 1), "engrave": ("ENGRAVE", 5)}  # name, ACI colour (1 red, 5 blue)


def to_dxf(job, *, r12: bool = False, **_ignored) -> str:
    """The job as DXF text (sheet frame, origin lower-left, mm)."""
    import ezdxf
    from ezdxf import units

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
    stream = io.StringIO()
    doc.write(stream)
    return stream.getvalue()
