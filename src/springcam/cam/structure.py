"""Does the assembled object hold together and stand? (contact graph + centre of mass)

Parts are nodes: every strip (sub-spring) and every holder piece. Edges are the contacts
the design relies on: a strip seated in a notch of a piece (``Holders.contacts``) and two
pieces slotted into each other (``Holders.joints``). The object is one rigid structure if
that graph is connected.

It stands if its centre of mass — strips (area × strip thickness) and plates (area × plate
thickness), same density — lies over the support polygon, at least ``MIN_MARGIN_MM``
inside: the convex hull of everything within ``TABLE_TOL_MM`` of the lowest point (plate
edges are T thick, strips d wide).

    from springcam.cam.structure import check_structure
    rep = check_structure(holders, springs, strip_thickness=3.0)
    rep.connected, rep.components, rep.stands, rep.margin_mm
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely
from shapely.geometry import MultiPoint, Point

from springcam.cam.holders import ribbon_inner

#: parts within this height of the lowest point touch the table (mm)
TABLE_TOL_MM = 0.5
#: the centre of mass must lie this far inside the support polygon (mm): less, and a nudge
#: (or a plate cut a kerf short) tips the object over
MIN_MARGIN_MM = 1.0


@dataclass(frozen=True)
class StructureReport:
    """Contact graph and stability of an assembly.

    components : the connected groups of part ids (one when connected), largest first
    edges : number of contacts (strip–notch and plate–plate)
    centre_of_mass : (x, y, z) mm, spring frame; support : ids of the parts on the table;
    margin_mm : distance of the centre of mass inside the support polygon (< 0: outside)
    """

    components: tuple[tuple[str, ...], ...]
    edges: int
    centre_of_mass: tuple[float, float, float]
    support: tuple[str, ...]
    support_area_mm2: float
    margin_mm: float

    @property
    def connected(self) -> bool:
        return len(self.components) <= 1

    @property
    def stands(self) -> bool:
        return self.margin_mm >= MIN_MARGIN_MM

    def to_dict(self) -> dict:
        return {
            "connected": self.connected,
            "parts": sum(len(c) for c in self.components),
            "contacts": self.edges,
            "components": [list(c) for c in self.components],
            "stands": self.stands,
            "centre_of_mass_mm": [round(x, 3) for x in self.centre_of_mass],
            "support_parts": list(self.support),
            "support_area_mm2": round(self.support_area_mm2, 2),
            "margin_mm": round(self.margin_mm, 3),
        }


def check_structure(holders, springs, *, strip_thickness: float) -> StructureReport:
    """Contact graph and centre of mass of strips + holder pieces (see module doc)."""
    d = float(springs.d)
    t = float(strip_thickness)
    thick = float(holders.thickness)
    strips = [s for s in springs.sub_springs if len(s.points) >= 2]
    edges = {(c.sub_spring_id, c.holder_id) for c in holders.contacts}
    edges |= {(j.a, j.b) for j in holders.joints}
    comps = holders.groups([s.id for s in strips])

    masses, centres, low_pts, low_z = [], [], [], []
    for s in strips:
        pts = np.asarray(s.points, dtype=np.float64)
        keep, inner = ribbon_inner(pts[:, :2], d)
        p = pts[keep]
        mid = np.column_stack([0.5 * (p[:, :2] + inner), p[:, 2]])
        seg = np.linalg.norm(np.diff(mid[:, :2], axis=0), axis=1)
        if seg.sum() <= 0:
            continue
        w = seg * d * t
        masses.append(float(w.sum()))
        centres.append((0.5 * (mid[1:] + mid[:-1]) * w[:, None]).sum(axis=0) / w.sum())
        low_z.append(float(p[:, 2].min() - t / 2))
        low_pts.append((s.id, np.vstack([p, np.column_stack([inner, p[:, 2]])]) -
                        np.array([0.0, 0.0, t / 2])))
    for piece in holders.pieces:
        poly = piece.polygon
        if poly.is_empty:
            continue
        c = poly.centroid
        masses.append(float(poly.area * thick))
        centres.append(piece.placement.to_world([[c.x, c.y]])[0])
        ring = shapely.get_coordinates(poly.boundary)
        world = piece.placement.to_world(ring)
        nrm = piece.placement.normal
        both = np.vstack([world + 0.5 * thick * nrm, world - 0.5 * thick * nrm])
        low_z.append(float(world[:, 2].min()))
        low_pts.append((piece.id, both))
    if not masses:
        return StructureReport(tuple(tuple(c) for c in comps), len(edges), (0.0, 0.0, 0.0),
                               (), 0.0, -np.inf)
    m = np.asarray(masses)
    com = (np.asarray(centres) * m[:, None]).sum(axis=0) / m.sum()
    z0 = min(low_z)
    foot, who = [], []
    for pid, pts in low_pts:
        sel = pts[:, 2] <= z0 + TABLE_TOL_MM
        if sel.any():
            foot.append(pts[sel, :2])
            who.append(pid)
    hull = MultiPoint(np.vstack(foot)).convex_hull if foot else Point()
    if hull.geom_type == "Polygon" and hull.area > 0:
        inside = hull.contains(Point(com[:2]))
        dist = hull.exterior.distance(Point(com[:2]))
        margin = dist if inside else -dist
        area = float(hull.area)
    else:
        margin, area = -float(hull.distance(Point(com[:2]))) if not hull.is_empty else -np.inf, 0.0
        margin = min(margin, -1e-9)
    return StructureReport(tuple(tuple(c) for c in comps), len(edges),
                           tuple(float(x) for x in com), tuple(sorted(who)), area, float(margin))


__all__ = ["MIN_MARGIN_MM", "TABLE_TOL_MM", "StructureReport", "check_structure"]
