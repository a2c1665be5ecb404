"""plan.json: machine-readable sections built from stage results, written atomically.

Each stage contributes a section builder (a pure function: stage value → JSON-ready dict);
``write_plan`` assembles them and writes the file in one atomic step
(``export.files.atomic_write_text``). Other stages add their builders here.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from springcam.export.files import atomic_write_text


def _num(x, digits: int = 6):
    """JSON-safe rounded float (NaN / inf → None)."""
    x = float(x)
    return round(x, digits) if math.isfinite(x) else None


def shape_section(shape) -> dict:
    """The ``shape`` section of a ``ConeShape``.

    {min_fnz, a_min, max_deviation_mm, mean_deviation_mm, surface_max_mm, surface_mean_mm,
     iterations, solver_status, optimizer, fallbacks, fidelity}; deviations are per-vertex
    displacement, ``surface_*`` the distance of the optimised vertices to the input surface,
    ``fidelity`` the two-sided surface distance input ↔ shape (``geometry.fidelity``).
    """
    h = float(np.ptp(shape.layered.vertices[:, 2])) if len(shape.layered.vertices) else 0.0
    return {
        "min_fnz": _num(shape.min_fnz),
        "a_min": _num(shape.a_min),
        "max_deviation_mm": _num(shape.max_deviation_mm, 4),
        "mean_deviation_mm": _num(shape.mean_deviation_mm, 4),
        "surface_max_mm": _num(shape.surface_max_mm, 4),
        "surface_mean_mm": _num(shape.surface_mean_mm, 4),
        "max_deviation_rel_height": _num(shape.max_deviation_mm / h) if h > 0 else None,
        "iterations": int(shape.iterations),
        "solver_status": str(shape.solver_status),
        "optimizer": str(getattr(shape, "optimizer", "ipopt")),
        "fallbacks": list(getattr(shape, "fallbacks", ())),
        "fidelity": shape.fidelity.to_dict() if getattr(shape, "fidelity", None) else None,
        "vertices": int(len(shape.vertices)),
        "faces": int(len(shape.layered.faces)),
    }


def _get(obj, *names, default=None):
    for name in names:
        if obj is not None and hasattr(obj, name):
            return getattr(obj, name)
    return default


def _count(n: int) -> str:
    """1600000 → "1.6M", 40000 → "40k", 968 → "968"."""
    for div, unit in ((1e6, "M"), (1e3, "k")):
        if n >= div:
            return f"{n / div:.3g}{unit}"
    return str(int(n))


def working_copy_summary(analysis) -> dict:
    """What the axis search and the layering ran on, for ``analyze --json`` and plan.json:
    {input_faces, faces, vertices, decimated, axis_scored_faces, text}."""
    full, work = analysis.input, analysis.input.work
    choice = analysis.axis_choice
    scored = int(choice.scored_faces) if choice is not None and choice.scored_faces else None
    n_in, n_work = int(len(full.faces)), int(len(work.faces))
    parts = []
    if scored is not None:
        parts.append(f"axis searched on {_count(scored)} faces")
    parts.append(f"layered from {_count(n_work)} faces")
    text = ", ".join(parts) + f" of {_count(n_in)}"
    if n_work < n_in:
        text += " (working copy: quadric decimation)"
    return {"input_faces": n_in, "faces": n_work, "vertices": int(len(work.vertices)),
            "decimated": n_work < n_in, "axis_scored_faces": scored, "text": text}


def frame_section(frame, source=None) -> dict:
    """The whole spring frame (``geometry.model.SpringFrame``): ``p_spring = scale·R·p_input
    + offset`` (mm), so any tool can put the input beside the result.

    ``p_input`` is in the file's own coordinates: where intake moved and rescaled the mesh
    (``InputMesh.unit``/``origin``: file = stored·unit + origin) the map is composed with it.
    {rotation (3×3, rows), scale, offset (3,)}; full float precision, since the scale of an
    input in metres or microns multiplies every rounding error.
    """
    R = np.asarray(frame.rotation, dtype=np.float64)
    scale = float(frame.scale)
    offset = np.asarray(frame.offset, dtype=np.float64)
    unit = float(_get(source, "unit", default=1.0)) if source is not None else 1.0
    origin = _get(source, "origin", default=None) if source is not None else None
    origin = np.zeros(3) if origin is None else np.asarray(origin, dtype=np.float64)
    if unit != 1.0 or origin.any():
        # stored = (file − origin)/unit  ⇒  spring = (scale/unit)·R·file + offset − (scale/unit)·R·origin
        scale = scale / unit
        offset = offset - scale * (R @ origin)
    return {
        "rotation": [[float(x) for x in row] for row in R],
        "scale": scale,
        "offset": [float(x) for x in offset],
    }


def analysis_section(analysis) -> dict:
    """The ``analysis`` section of ``pipeline.analyze``'s result.

    {input, axis, scale, frame, height_mm, slices, layers, branches, cones, f, mismatch,
     switches, parts_lower_bound}; fields the analysis does not carry are left out.
    """
    out: dict = {}
    src = _get(analysis, "input")
    if src is not None:
        out["input"] = {
            "source": str(_get(src, "source", default="")),
            "vertices": int(len(src.vertices)),
            "faces": int(len(src.faces)),
            "repairs": list(_get(src, "repairs", default=())),
        }
        if hasattr(src, "work") and hasattr(analysis, "axis_choice"):
            out["working_copy"] = working_copy_summary(analysis)
    frame = _get(analysis, "frame")
    if frame is not None:
        out["axis"] = [_num(a) for a in np.asarray(frame.axis)]
        # mm per unit of the file (intake may have rescaled the mesh: InputMesh.unit), to
        # six significant digits (a model in 1e30 units is scaled by 1e-28, not by 0)
        unit = float(_get(src, "unit", default=1.0)) if src is not None else 1.0
        scale = float(frame.scale) / unit
        out["scale"] = float(f"{scale:.6g}") if math.isfinite(scale) else None
        out["frame"] = frame_section(frame, src)
    features = features_section(_get(analysis, "features"))
    if features is not None:
        out["features"] = features
    review = axis_review_section(_get(analysis, "axis_review"))
    if review is not None:
        out["axis_review"] = review
    layered = _get(analysis, "layered")
    if layered is not None:
        out["height_mm"] = _num(np.ptp(layered.vertices[:, 2]), 4)
        out["slices"] = int(len(layered.heights))
        out["layers"] = int(layered.n_layers)
        out["faces"] = int(len(layered.faces))
    seg = _get(analysis, "segmentation")
    if seg is not None:
        out["branches"] = int(len(seg.branches))
        out["cones"] = int(seg.cones)
        out["cones_asked"] = int(seg.cones_asked)
        out["f"] = [int(x) for x in seg.f]
        out["mismatch"] = _num(seg.mismatch)
        out["switches"] = int(seg.switches)
        out["parts_lower_bound"] = int(seg.parts_lower_bound)
    return out


def axis_review_section(review) -> dict | None:
    """The axes a plan compared by fit (``geometry.model.AxisReview``): {chosen, axes:
    [{label, axis, p95_rel_height, mean_rel_height, error}]}, the searched axis first."""
    if review is None:
        return None
    return {"chosen": int(review.chosen), "switched": bool(review.switched), "axes": [
        {"label": r.label, "axis": [_num(a, 6) for a in r.axis],
         "p95_rel_height": None if r.p95_rel is None else _num(r.p95_rel),
         "mean_rel_height": None if r.mean_rel is None else _num(r.mean_rel),
         "error": r.error} for r in review.rows]}


def features_section(report) -> dict | None:
    """What the minimum-feature filter did (``geometry.features.FeatureReport``), mm."""
    if report is None:
        return None
    return {
        "size_mm": _num(report.size_mm, 4),
        "layer_mm": _num(report.layer_mm, 4),
        "applied": bool(report.applied),
        "removed_mm": _num(report.removed_mm, 3),
        "filled_mm": _num(report.filled_mm, 3),
        "bodies_dropped": int(report.bodies_dropped),
        "voxel_mm": _num(report.voxel_mm, 4),
    }


def _default(obj):
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


def plan_json(sections: dict) -> str:
    """JSON text of a plan (sections in the given order)."""
    return json.dumps(sections, indent=2, default=_default, allow_nan=False) + "\n"


def write_plan(path: str | Path, sections: dict) -> Path:
    """Write ``plan.json`` atomically (a failed run leaves the old file or none)."""
    return atomic_write_text(path, plan_json(sections))


# ----------------------------------------------------------------------------- CAM sections
# (owned by the CAM stage; ``cam`` is a ``pipeline.CamResult``, ``exported`` what
# ``pipeline.export_cam`` returned: {"files": [...], "sheets": {id: {files, gcode_lines,
# gcode_bytes}}})


def parts_section(cam) -> dict:
    """``parts``: {"spring": n strips, "holder": m holder pieces}."""
    return {
        "spring": sum(1 for p in cam.parts if p.role == "spring"),
        "holder": sum(1 for p in cam.parts if p.role == "holder"),
    }


def sheets_section(cam, exported: dict | None = None) -> list[dict]:
    """``sheets``: one entry per sheet with material, size, files, parts, lengths, G-code size."""
    info = (exported or {}).get("sheets", {})
    stats = {s.sheet_id: s for s in cam.stats}
    out = []
    for sh in cam.sheets:
        st, ex = stats[sh.id], info.get(sh.id, {})
        out.append({
            "id": sh.id,
            "profile": sh.profile,
            "material": sh.material,
            "size_mm": [_num(sh.size_mm[0]), _num(sh.size_mm[1])],
            "files": list(ex.get("files", [])),
            "part_ids": [p.part_id for p in sh.placements],
            "cut_length_mm": _num(st.cut_length_mm, 3),
            "engrave_length_mm": _num(st.engrave_length_mm, 3),
            "travel_mm": _num(st.travel_mm, 3),
            "estimated_s": _num(ex.get("estimated_s", st.estimated_s), 2),
            "full_stops": ex.get("full_stops"),
            "time_limited_by": ex.get("time_limited_by"),
            "utilisation": _num(sh.utilisation, 4),
            "gcode_lines": ex.get("gcode_lines"),
            "gcode_bytes": ex.get("gcode_bytes"),
        })
    return out


def cam_section(cam) -> dict:
    """``cam``: cut style, strip cut length of both styles, profiles, machine, CAM timings."""
    return {
        "cut_style": cam.cut_style,
        "strip_cut_length_mm": {k: _num(v, 3) for k, v in cam.cut_length_by_style.items()},
        "spring_profile": cam.spring_profile.name,
        "holder_profile": cam.holder_profile.name,
        "machine": cam.machine.name,
        "kerf_mm": {"spring": cam.spring_profile.kerf_mm, "holder": cam.holder_profile.kerf_mm},
        "holders_supported": None if cam.holders is None else bool(cam.holders.supported),
        "timings_s": {k: _num(v, 4) for k, v in cam.timings_s.items()},
    }
