"""Every tolerance in one place (as trimesh's ``constants.tol``).

``STRICT`` switches on expensive self-checks; the test suite turns it on.
"""

from __future__ import annotations

import os

#: distance below which two points are the same, in mm (spring frame)
MERGE_MM = 1e-6
#: relative tolerance for a point to count as lying on a slice plane (fraction of layer height)
PLANE_REL = 1e-9
#: feasibility slack accepted when verifying f·n_z ≥ a_min after the optimiser
FEASIBILITY = 1e-6
#: how far (mm) a slice may poke outside the slice it should nest in after shape
#: optimisation: well below any strip gap g (kerf + web ≥ 0.5 mm), so invisible in the cut;
#: the springs' packability proof then measures the real gaps. IPOPT's iterates leave
#: sub-0.2 mm kinks in a few slice loops of organic meshes (spot: 0.14 mm).
NESTING_MM = 0.2
#: the optimised shape's slope bound is the springs' a_min plus this: the winding gaps then
#: exceed g by ≈ h·ΔA (0.14 mm at a_min 0.2, d 2, g 0.7) instead of meeting it exactly,
#: which the discretised spring polyline would miss by a few hundredths of a mm
SLOPE_MARGIN = 0.01
#: default arc fitting tolerance for G-code, mm
ARC_MM = 0.02
#: geometry re-import tolerance for exported SVG/DXF, mm
EXPORT_MM = 0.01

STRICT = os.environ.get("SPRINGCAM_STRICT", "") not in ("", "0")
#: Douglas–Peucker tolerance applied to toolpaths before export (below the kerf's precision), mm
PATH_SIMPLIFY_MM = 0.002
#: slack of the gap checks (kerf + min web): polyline chords of a designed gap g measure a
#: little less than g, mm (same as geometry.springs.GAP_TOL_MM)
GAP_MM = 0.05
