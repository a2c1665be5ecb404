import io

import ezdxf
import numpy as np
import pytest

from springcam import pipeline, tol
from springcam.cam.samples import spiral_spring_set
from springcam.export.dxf import to_dxf


@pytest.fixture(scope="module")
def job():
    return pipeline.make_cam(spiral_spring_set(3)).jobs[0]


def _source(job, op):
    out = []
    for p in job.paths:
        if p.op == op:
            pts = p.points[:-1] if p.closed and np.allclose(p.points[0], p.points[-1]) else p.points
            out.append((pts, p.closed))
    return out


@pytest.mark.parametrize("r12", [False, True])
def test_dxf_reimports_to_the_same_geometry(job, r12):
    doc = ezdxf.read(io.StringIO(to_dxf(job, r12=r12)))
    msp = doc.modelspace()
    assert {"CUT", "ENGRAVE"} <= {layer.dxf.name for layer in doc.layers}
    if r12:
        assert doc.dxfversion == "AC1009"
        ents = list(msp.query("POLYLINE"))
        assert not list(msp.query("LWPOLYLINE"))
    else:
        assert doc.header["$INSUNITS"] == 4
        ents = list(msp.query("LWPOLYLINE"))
    assert len(ents) == len(job.paths)
    for layer, op in (("CUT", "cut"), ("ENGRAVE", "engrave")):
        mine = [e for e in ents if e.dxf.layer == layer]
        src = _source(job, op)
        assert len(mine) == len(src)
        for e, (pts, closed) in zip(mine, src, strict=True):
            got = (np.array([(v.dxf.location.x, v.dxf.location.y) for v in e.vertices]) if r12
                   else np.array(e.get_points("xy")))
            assert e.is_closed == closed
            assert got.shape == pts.shape
            assert np.abs(got - pts).max() <= tol.EXPORT_MM
