import re

import pytest

from springcam import pipeline
from springcam.cam.samples import spiral_spring_set
from springcam.export.guide import assembly_pdf, steps


@pytest.fixture(scope="module")
def cam():
    return pipeline.make_cam(spiral_spring_set(3))


def test_steps_cover_every_sheet_and_strip_in_order(cam):
    lines = steps(cam)
    assert [int(re.match(r"(\d+)\.", x).group(1)) for x in lines] == list(range(1, len(lines) + 1))
    text = "\n".join(lines)
    for sh in cam.sheets:
        assert f"sheets/{sh.id}.gcode" in text
    pos = [text.index(f"Strip {sid} ") for sid in ("S1.1", "S1.2", "S1.3")]
    assert pos == sorted(pos)  # bottom to top


def test_pdf_has_overview_sheet_and_step_pages(cam):
    pdf = assembly_pdf(cam)
    assert pdf.startswith(b"%PDF")
    assert len(re.findall(rb"/Type\s*/Page\b", pdf)) == 2 + len(cam.sheets)
