"""3D output: holder plates as solids (STEP/STL) and the assembled model (GLB) + its check.

* ``write_holder_files``: every holder piece as an OCCT solid (its outline extruded by T,
  placed in the spring frame), written to ``holders.step`` (one named part per piece) and
  ``holders.stl`` (atomically); ``holder_solids`` gives the same solids as build123d
  objects. OCP/build123d is imported inside these functions only.
* ``strip_mesh`` / ``holder_mesh``: fast triangle meshes (numpy ribbon tube for a strip:
  its d × t profile swept along the 3D polyline; manifold3d extrusion for a plate).
* ``assembly_scene`` / ``write_assembly_glb``: one node per part, coloured per kind; the
  GLB in glTF's frame (metres, Y up), everything else in the spring frame (mm, Z up).
* ``assembly_check``: manifold3d intersections of every strip with every holder piece (and
  of holder pieces with each other): strips must sit in their notches, plates in their
  slots; reports the worst overlap (volume, depth) per pair.

Conventions (shared with ``cam.holders`` and ``cam.strips``): a strip's flat curve is its
outer edge; the strip extends by d to the inside of the winding (the side the curve turns
towards) and by ± t/2 vertically about the curve's z.

Typical call (``pipeline``, inside ``staged_output``)::

    from springcam.export import solids
    info = solids.export_solids(cam.holders, springs, stage)   # writes the three files
    info["assembly_check"]     # {"ok", "worst": {a, b, kind, volume_mm3, depth_mm}, ...}

or piecewise: ``write_holder_files(holders, step, stl)``, ``write_assembly_glb(holders,
springs, path)``, ``assembly_check(holders, springs) -> AssemblyReport``.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import shapely

from springcam.cam.holders import ribbon_inner
from springcam.errors import GeometryError
from springcam.export.files import atomic_write_bytes

log = logging.getLogger(__name__)

#: RGBA per part kind in the assembly model
COLOURS = {
    "strip": (214, 150, 72, 255),
    "holder": (90, 120, 170, 255),
}
#: overlap depth (mm) an assembly may have and still count as correct: the notch clearance
#: does not absorb the strip's climb across the plate thickness (≈ T·tan(pitch)/2), and the
#: strip's polygonal sweep cuts slightly into a straight notch bottom.
ASSEMBLY_TOLERANCE_MM = 0.25


# ----------------------------------------------------------------------------- solids (OCP)
# The solids are made and written with OCP (OCCT's bindings, which build123d wraps) directly:
# build123d's import alone is 2 s and its Polygon/extrude/Location copies and cleans each
# shape; the same STEP (products, volume, placement) came in 4 s instead of 12 (spot).


def _rings(polygon):
    """shapely Polygon → (exterior (k, 2), [holes (k, 2)]) without the closing points."""
    ext = np.asarray(polygon.exterior.coords)[:-1, :2]
    holes = [np.asarray(r.coords)[:-1, :2] for r in polygon.interiors]
    return ext, holes


def _occ_piece(piece, thick: float):
    """One holder piece as an OCCT solid in its plate's frame (the (u, z) outline extruded
    by the plate thickness, centred on the plane) and the location placing it in the
    spring frame: (TopoDS_Solid, TopLoc_Location)."""
    from OCP.BRepBuilderAPI import BRepBuilderAPI_MakeFace, BRepBuilderAPI_MakePolygon
    from OCP.BRepPrimAPI import BRepPrimAPI_MakePrism
    from OCP.gp import gp_Ax3, gp_Dir, gp_Pnt, gp_Trsf, gp_Vec
    from OCP.TopLoc import TopLoc_Location
    from OCP.TopoDS import TopoDS

    def wire(ring):
        mp = BRepBuilderAPI_MakePolygon()
        for x, y in ring:
            mp.Add(gp_Pnt(float(x), float(y), -thick / 2))
        mp.Close()
        return mp.Wire()

    # counter-clockwise outline, clockwise holes: the face's normal is +z and the holes cut
    ext, holes = _rings(shapely.orient_polygons(piece.polygon))
    face = BRepBuilderAPI_MakeFace(wire(ext), True)
    for hole in holes:
        face.Add(wire(hole))
    if not face.IsDone():
        raise GeometryError(f"holder piece {piece.id}: its outline makes no face")
    solid = BRepPrimAPI_MakePrism(face.Face(), gp_Vec(0.0, 0.0, thick)).Shape()
    pl = piece.placement
    plane = gp_Ax3(gp_Pnt(*map(float, pl.origin)), gp_Dir(*map(float, pl.normal)),
                   gp_Dir(*map(float, pl.direction)))
    to_world = gp_Trsf()
    to_world.SetTransformation(plane)  # world → plane
    to_world.Invert()
    return TopoDS.Solid(solid), TopLoc_Location(to_world)


def holder_solid(piece, *, thickness: float | None = None):
    """One holder piece → a build123d ``Solid`` placed in the spring frame, labelled with
    the piece's id (for scripts that go on in build123d)."""
    import build123d as bd
    from OCP.TopoDS import TopoDS

    thick = float(thickness if thickness is not None else piece.placement.thickness)
    solid, loc = _occ_piece(piece, thick)
    placed = bd.Solid(TopoDS.Solid(solid.Moved(loc)))
    placed.label = piece.id
    return placed


def holder_solids(holders) -> tuple:
    """Every holder piece as a placed build123d ``Solid`` (order of ``holders.pieces``)."""
    return tuple(holder_solid(p, thickness=holders.thickness) for p in holders.pieces)


def holders_compound(holders):
    """All holder solids in one labelled build123d ``Compound``."""
    import build123d as bd

    solids = holder_solids(holders)
    if not solids:
        raise GeometryError("no holder pieces to export; make_holders returned none")
    return bd.Compound(children=list(solids), label="holders")


def write_holder_files(holders, step_path, stl_path=None) -> dict[str, Path]:
    """Write ``holders.step`` (and ``holders.stl``) atomically; returns {"step": …, "stl": …}."""
    out = {"step": write_holder_step(holders, step_path)}
    if stl_path is not None:
        out["stl"] = write_holder_stl(holders, stl_path)
    return out


#: the OCP modules ``write_holder_step`` uses (``load_occ``)
_OCC_MODULES = ("OCP.APIHeaderSection", "OCP.BRepBuilderAPI", "OCP.BRepPrimAPI", "OCP.gp",
                "OCP.IFSelect", "OCP.Interface", "OCP.Message", "OCP.STEPCAFControl",
                "OCP.STEPControl", "OCP.TCollection", "OCP.TDataStd", "OCP.TDocStd",
                "OCP.TopLoc", "OCP.TopoDS", "OCP.XCAFApp", "OCP.XCAFDoc", "OCP.XSControl")


def load_occ() -> None:
    """Import what ``write_holder_step`` needs (OCP: about a second), ahead of it: a plan's
    STEP worker does so while the shape is found (``forked.Warm``)."""
    import importlib

    for name in _OCC_MODULES:
        importlib.import_module(name)


def write_step_beside(holders, path) -> Path:
    """``write_holder_step`` as a worker beside the plan runs it: whatever fails there is
    one ``GeometryError`` naming the file."""
    try:
        return write_holder_step(holders, path)
    except GeometryError:
        raise
    except Exception as exc:  # noqa: BLE001 - said in one line, as the CLI shows errors
        raise GeometryError(f"{Path(path).name}: STEP export of the holders failed: "
                            f"{type(exc).__name__}: {exc}") from None


def write_holder_step(holders, path) -> Path:
    """``holders.step`` (AP214, mm), atomically: an assembly "holders" with one part per
    piece, each named by its id (the names CAD shows), placed in the spring frame."""
    import io

    from OCP.APIHeaderSection import APIHeaderSection_MakeHeader
    from OCP.IFSelect import IFSelect_ReturnStatus
    from OCP.Interface import Interface_Static
    from OCP.Message import Message, Message_Gravity
    from OCP.STEPCAFControl import STEPCAFControl_Controller, STEPCAFControl_Writer
    from OCP.STEPControl import STEPControl_StepModelType
    from OCP.TCollection import TCollection_ExtendedString, TCollection_HAsciiString
    from OCP.TDataStd import TDataStd_Name
    from OCP.TDocStd import TDocStd_Document
    from OCP.XCAFApp import XCAFApp_Application
    from OCP.XCAFDoc import XCAFDoc_DocumentTool
    from OCP.XSControl import XSControl_WorkSession

    if not holders.pieces:
        raise GeometryError("no holder pieces to export; make_holders returned none")
    path = Path(path)
    doc = TDocStd_Document(TCollection_ExtendedString("XmlOcaf"))
    app = XCAFApp_Application.GetApplication_s()
    app.NewDocument(TCollection_ExtendedString("MDTV-XCAF"), doc)
    app.InitDocument(doc)
    XCAFDoc_DocumentTool.SetLengthUnit_s(doc, 0.001)  # mm
    tool = XCAFDoc_DocumentTool.ShapeTool_s(doc.Main())
    tool.SetAutoNaming_s(False)
    assembly = tool.NewShape()
    TDataStd_Name.Set_s(assembly, TCollection_ExtendedString("holders"))
    for piece in holders.pieces:
        solid, loc = _occ_piece(piece, float(holders.thickness))
        part = tool.AddShape(solid, False)
        TDataStd_Name.Set_s(part, TCollection_ExtendedString(piece.id))
        TDataStd_Name.Set_s(tool.AddComponent(assembly, part, loc),
                            TCollection_ExtendedString(piece.id))
    tool.UpdateAssemblies()

    for printer in Message.DefaultMessenger_s().Printers():  # OCCT's console chatter
        printer.SetTraceLevel(Message_Gravity.Message_Fail)
    STEPCAFControl_Controller.Init_s()
    writer = STEPCAFControl_Writer(XSControl_WorkSession(), False)
    writer.SetNameMode(True)
    header = APIHeaderSection_MakeHeader(writer.Writer().Model())
    if not header.IsDone():
        header = APIHeaderSection_MakeHeader(0)
        header.Apply(writer.Writer().Model())
    header.SetName(TCollection_HAsciiString("holders"))
    header.SetOriginatingSystem(TCollection_HAsciiString("springcam"))
    Interface_Static.SetIVal_s("write.surfacecurve.mode", 1)  # pcurves, as CAD expects
    writer.Transfer(doc, STEPControl_StepModelType.STEPControl_AsIs)
    buf = io.BytesIO()
    if writer.WriteStream(buf) != IFSelect_ReturnStatus.IFSelect_RetDone:
        raise GeometryError(f"{path}: STEP export of the holders failed")
    return atomic_write_bytes(path, buf.getvalue())


def write_holder_stl(holders, path) -> Path:
    """``holders.stl`` (binary): the pieces' exact extrusions (``holder_mesh``, manifold3d),
    one closed body each; the same solids as the STEP without OCCT's tessellation (1.5 s
    of a plan for 18 pieces, 0.1 s this way)."""
    import trimesh

    if not holders.pieces:
        raise GeometryError("no holder pieces to export; make_holders returned none")
    mesh = trimesh.util.concatenate([holder_mesh(p, thickness=holders.thickness)
                                     for p in holders.pieces])
    return atomic_write_bytes(path, mesh.export(file_type="stl"))


# ----------------------------------------------------------------------------- meshes


def strip_mesh(sub, *, d: float, thickness: float):
    """A sub-spring's strip in 3D: its d × t rectangle swept along ``sub.points``.

    Profile corners per polyline point P with inward horizontal normal N:
    P − t/2 ẑ, P + d N − t/2 ẑ, P + d N + t/2 ẑ, P + t/2 ẑ. Returns a closed
    ``trimesh.Trimesh`` (outward faces).
    """
    import trimesh

    pts = np.asarray(sub.points, dtype=np.float64)
    keep, inner = ribbon_inner(pts[:, :2], d)
    pts = pts[keep]
    if len(pts) < 2:
        raise GeometryError(f"sub-spring {sub.id}: needs ≥ 2 distinct points for a strip")
    off = np.column_stack([inner - pts[:, :2], np.zeros(len(pts))])
    n = len(pts)
    half = np.array([0.0, 0.0, thickness / 2])
    ring = np.stack([pts - half, pts + off - half, pts + off + half, pts + half], axis=1)
    vertices = ring.reshape(-1, 3)
    i = np.arange(n - 1)[:, None]
    k = np.arange(4)[None, :]
    a = 4 * i + k
    b = 4 * i + (k + 1) % 4
    c = 4 * (i + 1) + (k + 1) % 4
    dd = 4 * (i + 1) + k
    sides = np.concatenate([np.stack([a, b, c], -1), np.stack([a, c, dd], -1)], axis=1)
    last = 4 * (n - 1)
    caps = np.array([[0, 2, 1], [0, 3, 2], [last, last + 1, last + 2], [last, last + 2, last + 3]])
    faces = np.vstack([sides.reshape(-1, 3), caps])
    mesh = trimesh.Trimesh(vertices, faces, process=False)
    if mesh.volume < 0:
        mesh.invert()
    return mesh


def _manifold_from(mesh):
    import manifold3d

    man = manifold3d.Manifold(
        manifold3d.Mesh(
            vert_properties=np.ascontiguousarray(mesh.vertices, dtype=np.float32),
            tri_verts=np.ascontiguousarray(mesh.faces, dtype=np.uint32),
        )
    )
    if man.status() != manifold3d.Error.NoError:
        raise GeometryError(f"mesh is not a closed 2-manifold ({man.status()})")
    return man


def _trimesh_from(man):
    import trimesh

    out = man.to_mesh()
    return trimesh.Trimesh(np.asarray(out.vert_properties)[:, :3], np.asarray(out.tri_verts),
                           process=False)


def _holder_manifold(piece, thickness: float):
    import manifold3d

    poly = shapely.orient_polygons(piece.polygon)
    ext, holes = _rings(poly)
    # Oriented rings (holes clockwise) fill the same under every manifold3d: 3.x takes the
    # fill rule as an argument, 4.x dropped it and always unions with the Positive rule.
    fill_rule = getattr(manifold3d, "FillRule", None)
    if fill_rule is None:
        cs = manifold3d.CrossSection([ext, *holes])
    else:
        cs = manifold3d.CrossSection([ext, *holes], fill_rule.Positive)
    man = manifold3d.Manifold.extrude(cs, thickness).translate((0.0, 0.0, -thickness / 2))
    return man.transform(piece.placement.matrix[:3, :4])


def holder_mesh(piece, *, thickness: float | None = None):
    """A holder piece as a closed triangle mesh in the spring frame (no OCC)."""
    thick = float(thickness if thickness is not None else piece.placement.thickness)
    return _trimesh_from(_holder_manifold(piece, thick))


def _strip_thickness(holders, strip_thickness):
    if strip_thickness is not None:
        return float(strip_thickness)
    return float(holders.notch_height - holders.clearance)


def assembly_meshes(holders, springs, *, strip_thickness: float | None = None) -> tuple:
    """((part id, kind, trimesh.Trimesh), …): every strip, then every holder piece.

    strip_thickness : the spring sheet's thickness t (default: notch height − clearance)
    """
    t = _strip_thickness(holders, strip_thickness)
    out = [(s.id, "strip", strip_mesh(s, d=springs.d, thickness=t)) for s in springs.sub_springs]
    out += [(p.id, "holder", holder_mesh(p, thickness=holders.thickness)) for p in holders.pieces]
    return tuple(out)


def assembly_scene(holders, springs, *, strip_thickness: float | None = None):
    """The assembled object as a ``trimesh.Scene``: one node per part, named by part id."""
    import trimesh

    scene = trimesh.Scene()
    for part_id, kind, mesh in assembly_meshes(holders, springs, strip_thickness=strip_thickness):
        mesh.visual.face_colors = COLOURS[kind]
        mesh.metadata["kind"] = kind
        scene.add_geometry(mesh, node_name=part_id, geom_name=part_id)
    return scene


#: spring frame (mm, Z up) → glTF frame (metres, Y up: glTF 2.0 §3.4): (x, y, z) ↦
#: (x, z, −y) / 1000, a rotation of −90° about X and a uniform scale, so nothing is mirrored
GLTF_FROM_SPRING = np.array([[1e-3, 0.0, 0.0, 0.0],
                             [0.0, 0.0, 1e-3, 0.0],
                             [0.0, -1e-3, 0.0, 0.0],
                             [0.0, 0.0, 0.0, 1.0]])


def write_assembly_glb(holders, springs, path, *, strip_thickness: float | None = None) -> Path:
    """Write ``assembly.glb`` atomically, in glTF's own frame (metres, Y up) so viewers and
    Blender show it at its real size standing upright; STEP/STL/plan.json stay in mm, Z up.
    The transform is baked into the vertices (accessor min/max are metres too)."""
    scene = assembly_scene(holders, springs, strip_thickness=strip_thickness)
    for mesh in scene.geometry.values():
        mesh.apply_transform(GLTF_FROM_SPRING)
    return atomic_write_bytes(path, scene.export(file_type="glb"))


# ----------------------------------------------------------------------------- check


@dataclass(frozen=True)
class Overlap:
    """Interpenetration of two parts: total volume (mm³) and depth (mm).

    depth : the largest, over the intersection's connected pieces, of the piece's mean
            thickness 2·V/S (volume over half its surface area): a sliver δ thick left by a
            seated strip gives ≈ δ, a strip crossing a plate without a notch (a d × t × T
            block) gives 1 / (1/d + 1/t + 1/T) ≈ 1 mm for 3 mm stock
    """

    a: str
    b: str
    kind: str  # "strip-holder" | "holder-holder"
    volume_mm3: float
    depth_mm: float
    at: tuple[float, float, float] = (0.0, 0.0, 0.0)  # centre of the deepest piece (mm)


@dataclass(frozen=True)
class AssemblyReport:
    """Result of ``assembly_check``: all overlapping pairs and the worst one."""

    overlaps: tuple[Overlap, ...]
    pairs_checked: int
    tolerance_mm: float

    @property
    def worst(self) -> Overlap | None:
        return max(self.overlaps, key=lambda o: (o.depth_mm, o.volume_mm3), default=None)

    @property
    def ok(self) -> bool:
        """True if no pair overlaps deeper than ``tolerance_mm``."""
        w = self.worst
        return w is None or w.depth_mm <= self.tolerance_mm

    def failures(self) -> tuple[Overlap, ...]:
        return tuple(o for o in self.overlaps if o.depth_mm > self.tolerance_mm)

    def to_dict(self) -> dict:
        w = self.worst
        return {
            "ok": self.ok,
            "tolerance_mm": self.tolerance_mm,
            "pairs_checked": self.pairs_checked,
            "worst": None if w is None else {
                "a": w.a, "b": w.b, "kind": w.kind,
                "volume_mm3": round(w.volume_mm3, 4), "depth_mm": round(w.depth_mm, 4),
                "at_mm": [round(x, 2) for x in w.at],
            },
            "failures": [
                {"a": o.a, "b": o.b, "kind": o.kind, "volume_mm3": round(o.volume_mm3, 4),
                 "depth_mm": round(o.depth_mm, 4), "at_mm": [round(x, 2) for x in o.at]}
                for o in self.failures()
            ],
        }


def _boxes_overlap(a, b) -> bool:
    return bool(np.all(a[:3] <= b[3:]) and np.all(b[:3] <= a[3:]))


def _overlap(man_a, man_b, min_volume: float):
    inter = man_a ^ man_b
    if inter.is_empty():
        return None
    vol = float(inter.volume())
    if vol <= min_volume:
        return None
    depth, at = 0.0, (0.0, 0.0, 0.0)
    for comp in inter.decompose():
        area = float(comp.surface_area())
        if area > 0 and 2.0 * float(comp.volume()) / area > depth:
            depth = 2.0 * float(comp.volume()) / area
            lo, hi = np.asarray(comp.bounding_box()).reshape(2, 3)
            at = tuple(float(x) for x in 0.5 * (lo + hi))
    return vol, depth, at


def assembly_check(holders, springs, *, strip_thickness: float | None = None,
                   tolerance_mm: float = ASSEMBLY_TOLERANCE_MM, holder_pairs: bool = True,
                   min_volume_mm3: float = 1e-6) -> AssemblyReport:
    """Check with manifold3d that strips and holders do not interpenetrate beyond the indents.

    Every strip × holder piece pair (and, with ``holder_pairs``, every pair of holder pieces)
    whose boxes touch is intersected; pairs with a common volume are reported with its
    volume and depth. ``report.ok`` is False if any depth exceeds ``tolerance_mm``.
    """
    t = _strip_thickness(holders, strip_thickness)
    strips = [(s.id, _manifold_from(strip_mesh(s, d=springs.d, thickness=t)))
              for s in springs.sub_springs]
    plates = [(p, _holder_manifold(p, holders.thickness)) for p in holders.pieces]
    boxes_s = [np.asarray(m.bounding_box()) for _, m in strips]
    boxes_h = [np.asarray(m.bounding_box()) for _, m in plates]
    overlaps, checked = [], 0
    for (sid, sm), sb in zip(strips, boxes_s, strict=True):
        for (piece, hm), hb in zip(plates, boxes_h, strict=True):
            if not _boxes_overlap(sb, hb):
                continue
            checked += 1
            res = _overlap(sm, hm, min_volume_mm3)
            if res:
                overlaps.append(Overlap(sid, piece.id, "strip-holder", *res))
    if holder_pairs:
        for i in range(len(plates)):
            for j in range(i + 1, len(plates)):
                if plates[i][0].plate_id == plates[j][0].plate_id:
                    continue
                if not _boxes_overlap(boxes_h[i], boxes_h[j]):
                    continue
                checked += 1
                res = _overlap(plates[i][1], plates[j][1], min_volume_mm3)
                if res:
                    overlaps.append(Overlap(plates[i][0].id, plates[j][0].id, "holder-holder",
                                            *res))
    report = AssemblyReport(tuple(overlaps), checked, float(tolerance_mm))
    if not report.ok:
        w = report.worst
        log.warning("assembly check: %s and %s overlap %.3f mm deep (%.3f mm³)",
                    w.a, w.b, w.depth_mm, w.volume_mm3)
    return report


def export_solids(holders, springs, folder, *, strip_thickness: float | None = None,
                  check: bool = True, tolerance_mm: float = ASSEMBLY_TOLERANCE_MM) -> dict:
    """Write ``folder/holders.step``, ``holders.stl`` and ``assembly.glb`` (each atomically)
    and run the assembly check.

    Returns {"files": ["holders.step", "holders.stl", "assembly.glb"],
    "assembly_check": AssemblyReport.to_dict() or None, "timings_s": {...}} for plan.json.
    """
    import time

    folder = Path(folder)
    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    write_holder_files(holders, folder / "holders.step", folder / "holders.stl")
    timings["holders.step+stl"] = round(time.perf_counter() - t0, 4)
    t0 = time.perf_counter()
    write_assembly_glb(holders, springs, folder / "assembly.glb", strip_thickness=strip_thickness)
    timings["assembly.glb"] = round(time.perf_counter() - t0, 4)
    report = None
    if check:
        t0 = time.perf_counter()
        report = assembly_check(holders, springs, strip_thickness=strip_thickness,
                                tolerance_mm=tolerance_mm).to_dict()
        timings["assembly check"] = round(time.perf_counter() - t0, 4)
    return {"files": ["holders.step", "holders.stl", "assembly.glb"],
            "assembly_check": report, "timings_s": timings}


__all__ = [
    "ASSEMBLY_TOLERANCE_MM",
    "AssemblyReport",
    "COLOURS",
    "GLTF_FROM_SPRING",
    "Overlap",
    "assembly_check",
    "assembly_meshes",
    "assembly_scene",
    "export_solids",
    "holder_mesh",
    "holder_solid",
    "holder_solids",
    "write_holder_step",
    "write_holder_stl",
    "holders_compound",
    "strip_mesh",
    "write_assembly_glb",
    "write_holder_files",
]
