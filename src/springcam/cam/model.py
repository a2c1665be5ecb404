"""Immutable values passed between the CAM stages.

strips/holders → ``Part`` (geometry in the part's own frame, mm) · layout → ``Sheet``
(placements of parts) · toolpath → ``Job`` (ordered operations per sheet, ready to export).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from springcam.typed import FloatArray, frozen


@dataclass(frozen=True)
class Part:
    """One piece cut from a sheet.

    id : "S1.2" (spring 1, sub-spring 2), "H1a" (holder plate 1, piece a), …
    kind : "strip" | "holder"
    role : which material it is cut from: "spring" | "holder"
    shape : shapely (Multi)Polygon of the material kept, part frame, mm, *before* kerf
    cut_lines : open polylines cut as they are (the ``single`` cut style: one line between
                neighbouring windings); each (k, 2) float. Empty for ordinary parts.
    engrave : polylines engraved (marks where a holder touches, labels); each (k, 2) float
    label : the text engraved on the part
    """

    id: str
    kind: str
    role: str
    shape: object  # shapely.Polygon | shapely.MultiPolygon
    cut_lines: tuple[FloatArray, ...] = ()
    engrave: tuple[FloatArray, ...] = ()
    label: str = ""

    def __post_init__(self):
        object.__setattr__(self, "cut_lines", tuple(frozen(c, np.float64) for c in self.cut_lines))
        object.__setattr__(self, "engrave", tuple(frozen(e, np.float64) for e in self.engrave))


@dataclass(frozen=True)
class Placement:
    """Where a part sits on a sheet: rotate by ``angle_deg`` about the part origin, then shift."""

    part_id: str
    angle_deg: float
    offset: tuple[float, float]


@dataclass(frozen=True)
class Sheet:
    """One sheet of one material with the parts placed on it (sheet frame: origin lower-left)."""

    id: str  # "<material profile>-<n>"
    profile: str
    material: str
    size_mm: tuple[float, float]
    placements: tuple[Placement, ...]
    utilisation: float
