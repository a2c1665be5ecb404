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


@pytest.fixture(scope="module")
def texts(job):
    """Both versions rendered once (R12 with its VERTEX entities takes seconds)."""
    return {r12: to_dxf(job, r12=r12) for r12 in (False, True)}


def _source(job, op):
    out = []
    for p in job.paths:
        if p.op == op:
            pts = p.points[:-1] if p.closed and np.allclose(p.points[0], p.points[-1]) else p.points
            out.append((pts, p.closed))
    return out


@pytest.mark.parametrize("r12", [False, True])
def test_dxf_reimports_to_the_same_geometry(job, texts, r12):
    doc = ezdxf.read(io.StringIO(texts[r12]))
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


def _header_pairs(text):
    """(code, value) pairs of the HEADER section, read as a line-pair scanner would."""
    lines = [x.strip() for x in text.splitlines()]
    pairs = list(zip(lines[0::2], lines[1::2], strict=False))
    start = pairs.index(("2", "HEADER"))
    end = pairs.index(("0", "ENDSEC"), start)
    return pairs[start + 1:end]


@pytest.mark.parametrize("r12", [False, True])
def test_dxf_says_millimetres_where_importers_look(texts, r12):
    """LibreCAD/AutoCAD read $INSUNITS (4 = mm), Inkscape's "Read from file" only
    $MEASUREMENT (1 = metric, else inches): both must be in the header, R12 too."""
    text = texts[r12]
    doc = ezdxf.read(io.StringIO(text))
    assert doc.dxfversion == ("AC1009" if r12 else "AC1024")
    assert doc.header["$INSUNITS"] == 4
    assert doc.header["$MEASUREMENT"] == 1
    pairs = _header_pairs(text)
    for name, value in (("$INSUNITS", "4"), ("$MEASUREMENT", "1")):
        i = pairs.index(("9", name))
        assert pairs[i + 1] == ("70", value)
    assert pairs.count(("9", "$MEASUREMENT")) == 1
    assert doc.audit().has_errors is False


@pytest.mark.parametrize("r12", [False, True])
def test_dxf_extents_are_the_geometry(job, texts, r12):
    from ezdxf import bbox

    doc = ezdxf.read(io.StringIO(texts[r12]))
    pts = np.vstack([p.points for p in job.paths])
    lo, hi = doc.header["$EXTMIN"], doc.header["$EXTMAX"]
    assert lo[:2] == pytest.approx(pts.min(axis=0), abs=tol.EXPORT_MM)
    assert hi[:2] == pytest.approx(pts.max(axis=0), abs=tol.EXPORT_MM)
    box = bbox.extents(doc.modelspace())
    assert lo[:2] == pytest.approx((box.extmin.x, box.extmin.y), abs=tol.EXPORT_MM)
    assert hi[:2] == pytest.approx((box.extmax.x, box.extmax.y), abs=tol.EXPORT_MM)
    W, H = job.sheet.size_mm
    assert doc.header["$LIMMAX"] == pytest.approx((W, H))
    assert 0 <= lo[0] < hi[0] <= W and 0 <= lo[1] < hi[1] <= H


@pytest.mark.parametrize("r12", [False, True])
def test_dxf_comment_says_the_kerf_is_in_the_paths(job, texts, r12):
    from ezdxf import comments

    note = " ".join(t.value for t in comments.from_stream(io.StringIO(texts[r12])))
    k = job.profile.kerf_mm
    assert "kerf offset included" in note and "beam centre" in note
    assert f"kerf/2 = {k / 2:g} mm" in note and "offset to 0" in note
    assert "millimetres" in note
