import numpy as np
import pytest

from springcam import pipeline, tol
from springcam.cam.samples import spiral_spring_set
from springcam.export.svg import to_svg


@pytest.fixture(scope="module")
def job():
    return pipeline.make_cam(spiral_spring_set(3), cut_style="single").jobs[0]


def test_svg_reimports_to_the_same_geometry(job):
    import io

    import svgelements

    text = to_svg(job)
    svg = svgelements.SVG.parse(io.StringIO(text), ppi=25.4)  # 1 user unit = 1 mm
    assert svg.width == pytest.approx(job.sheet.size_mm[0])
    assert svg.height == pytest.approx(job.sheet.size_mm[1])
    paths = [e for e in svg.elements() if isinstance(e, svgelements.Path)]
    assert len(paths) == len(job.paths)
    H = job.sheet.size_mm[1]
    by_op = {"engrave": [], "cut": []}
    for e in paths:
        pts = np.array([(s.end.x, H - s.end.y) for s in e if isinstance(
            s, svgelements.Move | svgelements.Line)])
        colour = str(e.stroke).lower()
        by_op["cut" if colour == "#ff0000" else "engrave"].append(pts)
        assert e.fill is None or e.fill.value is None or str(e.fill) == "none"
    for op in ("engrave", "cut"):
        src = [p.points for p in sorted(job.paths, key=lambda p: ("engrave", "cut").index(p.op))
               if p.op == op]
        assert len(src) == len(by_op[op])
        for a, b in zip(src, by_op[op], strict=True):
            a = a[:-1] if len(a) > 2 and np.allclose(a[0], a[-1]) and len(b) == len(a) - 1 else a
            assert a.shape == b.shape
            assert np.abs(a - b).max() <= tol.EXPORT_MM


def test_svg_header_groups_and_hairlines(job):
    from lxml import etree

    root = etree.fromstring(to_svg(job).encode())
    W, H = job.sheet.size_mm
    assert root.get("width") == f"{W:g}mm" and root.get("height") == f"{H:g}mm"
    assert root.get("viewBox") == f"0 0 {W:g} {H:g}"
    groups = root.findall("{http://www.w3.org/2000/svg}g")
    assert [g.get("id") for g in groups] == ["engrave", "cut"]
    colours = {g.get("id"): g.get("stroke") for g in groups}
    assert colours == {"engrave": "#0000ff", "cut": "#ff0000"}
    for g in groups:
        assert g.get("fill") == "none"


def test_svg_strokes_are_visible_hairlines(job):
    """0.1 mm (was 0.01: invisible at normal zoom and in a 100 dpi export)."""
    import io

    import svgelements

    svg = svgelements.SVG.parse(io.StringIO(to_svg(job)), ppi=25.4)  # 1 px = 1 mm
    paths = [e for e in svg.elements() if isinstance(e, svgelements.Path)]
    assert paths
    for e in paths:
        assert e.stroke_width == pytest.approx(0.1)
        assert e.implicit_stroke_width == pytest.approx(0.1)


def test_svg_desc_says_the_kerf_is_in_the_paths(job):
    from lxml import etree

    root = etree.fromstring(to_svg(job).encode())
    desc = root.find("{http://www.w3.org/2000/svg}desc").text
    k = job.profile.kerf_mm
    assert "kerf offset included" in desc and f"kerf/2 = {k / 2:g} mm" in desc
    assert "offset to 0" in desc
