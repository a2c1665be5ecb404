"""The one wording every sheet file (SVG, DXF, G-code) uses for the kerf offset it contains.

Its own module so that the exporters and ``sheets`` (which calls them) share it without
importing each other.
"""

from __future__ import annotations


def kerf_note_lines(kerf_mm: float) -> tuple[str, ...]:
    """What every sheet file says about the kerf, in lines short enough for a G-code
    comment (≤ 58 chars): the paths already are the beam's centre, kerf/2 outside each part
    (inside each hole), so the laser software must not offset them again."""
    k = float(kerf_mm)
    return (
        "kerf offset included: cut paths are the beam centre,",
        f"kerf/2 = {k / 2:g} mm outside each part (kerf {k:g} mm);",
        "set the laser software's kerf/offset to 0.",
    )


def kerf_note(kerf_mm: float) -> str:
    """``kerf_note_lines`` as one sentence (SVG ``<desc>``, DXF comment)."""
    return " ".join(kerf_note_lines(kerf_mm))
