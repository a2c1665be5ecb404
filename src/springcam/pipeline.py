"""The whole job as a chain of pure stage calls; the CLI calls these and only reports.

geometry (intake → axis → layers → segmentation → shape → springs) → cam → export → machine.
Each function here takes the previous stage's value and options, and returns a new value;
``Stages`` records the time of every stage and tells an optional reporter (the CLI's rich
progress display) what is running.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field

from springcam import tol
from springcam.options import OPTIMIZERS  # the shape optimisers, one list shared with the CLI
from springcam.stages import Stages

log = logging.getLogger(__name__)

#: axes tried by ``plan_geometry`` when the searched one cannot be verified (best first)
AXIS_ATTEMPTS = 3
#: seam turns tried (added to --start-angle) before a spring layout is given up
SEAM_STEPS_DEG = (0.0, 90.0, 180.0, 270.0)
#: seams tried on a projection at a slope pad below ``projection.SLOPE_PAD`` before the
#: springs are laid out on one at that pad (every seam; K = 4, 115 mm: branch packed at
#: that pad, seam 0°)
TIGHT_SEAMS = 2
#: a plan whose shape along the searched axis is farther from the input than this (p95 of
#: the two-sided distance, fraction of H, ``quick_fit``), or that needed a shape-stage
#: fallback, compares the shapes along other axes (``review_axis``); every shared mesh
#: stays under it (the worst, fandisk, 8.8 %), a mug on its side does not (18.6 %)
REVIEW_P95 = 0.10
#: ... or that needed a fallback and is farther than this (a shape that fits although it
#: fell back, a thin vase filled only at p95 2 % of H, could only give way to one at 0.8 of
#: that: its review cost 30 s for nothing)
REVIEW_FALLBACK_P95 = 0.05
#: a compared axis replaces the searched one when its p95 is at most this share of it
REVIEW_GAIN = 0.8
#: points a side of ``quick_fit`` (its p95 was within 0.2 points of the full measure's)
QUICK_SAMPLES = 4000
#: the input's own x, y, z are compared unless a runner-up lies this close (degrees)
INPUT_AXIS_DEG = 3.0
#: the best-fitting of the input's own axes is taken over a better-fitting other axis when
#: its p95 is at most this many times that one's: objects are modelled standing, and p95
#: does not see what makes a shape look like its input. A mug upright (p95 9.0 % of H) is a
#: mug with an open cavity; tilted 35° (8.2 %) or 30° (6.5 %, its cavity filled into a dish
#: and its handle a flat flange, previews) it is not
INPUT_SLACK = 1.5
#: about how long an axis review may take (s): as many axes as the cores build in it, at
#: the searched axis's pace (a mug: 7 axes in 22 s on 2 cores), and never fewer than
#: REVIEW_AT_LEAST
REVIEW_SECONDS = 30.0
REVIEW_AT_LEAST = 3

# ----------------------------------------------------------------------------- intake and analysis
# (owned by the analysis stage: intake → axis → frame → layers → segmentation)


@dataclass(frozen=True)
class Analysis:
    """What ``analyze`` found: the repaired input, its spring frame, the axis search (None
    when the axis was given), the layered mesh (spring frame, mm) and its segmentation.

    ``input`` is the full repaired input (all its faces, input units); the axis search and
    the layering ran on ``input.work`` (its decimated working copy for a big input, see
    ``working_faces``). Fidelity is measured against the full input through
    ``reference_points``.
    """

    input: object  # geometry.model.InputMesh
    frame: object  # SpringFrame
    axis_choice: object | None  # AxisChoice
    layered: object  # LayeredMesh
    segmentation: object  # Segmentation
    features: object = None  # geometry.features.FeatureReport (None: not run)
    height_mm: float = 200.0  # the height along the axis the frame scales the input to
    # the height asked when ``fit_xy`` lowered it (the object's outline far wider than the
    # sheet there), else None
    fitted_from: float | None = None
    # geometry.model.AxisReview when the plan compared axes by fit (``review_axis``)
    axis_review: object = None

    @property
    def axis(self):
        return self.frame.axis

    @property
    def working_faces(self) -> int:
        """Faces of the mesh the axis search and layering used (== input faces: no copy)."""
        return int(len(self.input.work.faces))

    @property
    def reference_points(self):
        """(k, 3) area-weighted points on the *full* input's surface in the spring frame (mm,
        ``intake.SAMPLE_POINTS`` of them): what fidelity (two-sided input ↔ result distance)
        measures against, so the working copy's decimation is accounted for. Their spacing
        is about √(area / k); for the result → input direction, the full surface is
        ``frame.to_spring(input.vertices)`` with ``input.faces``."""
        from springcam.geometry.intake import surface_sample

        pts = self.input.sample
        if pts is None:
            pts = surface_sample(self.input.vertices, self.input.faces)
        return self.frame.to_spring(pts)


def working_budget(face_budget: int = 10_000) -> int:
    """Faces of the working copy: ``intake.WORKING_FACES``, or more for a large layering
    budget (the layering must not start coarser than it ends)."""
    from springcam.geometry.intake import WORKING_FACES

    return max(WORKING_FACES, 4 * int(face_budget))


def load(path, *, largest_body: bool = False, solidify: int | None = None,
         face_budget: int = 10_000, stages: Stages | None = None):
    """Read and repair a mesh file (``geometry.intake.load_mesh``) → ``InputMesh`` with its
    working copy and surface sample (``intake.working_copy``, stage "working copy")."""
    from springcam.geometry.intake import load_mesh

    stages = stages if stages is not None else Stages()
    with stages.stage("intake"):
        mesh = load_mesh(path, largest_body=largest_body, solidify=solidify,
                         progress=stages.stage)
    return _with_working_copy(mesh, face_budget, stages)


def _with_working_copy(mesh, face_budget: int, stages: Stages):
    from springcam.geometry.intake import working_copy

    budget = working_budget(face_budget)
    if mesh.working is not None or len(mesh.faces) <= budget:
        return mesh  # small: its own working copy (reference_points samples it on demand)
    with stages.stage("working copy"):
        return working_copy(mesh, budget)


#: tilt of a searched axis along which the layering failed, before its runner-ups are tried
LAYERING_TILT_DEG = 0.5


def _tilt(axis, degrees: float = LAYERING_TILT_DEG):
    """``axis`` rotated by ``degrees`` about a perpendicular direction (still a unit vector)."""
    import numpy as np

    from springcam.geometry.axis import canonical

    a = np.asarray(axis, float) / np.linalg.norm(axis)
    ref = np.eye(3)[int(np.argmin(np.abs(a)))]
    side = np.cross(a, ref)
    side /= np.linalg.norm(side)
    t = np.radians(degrees)
    return canonical(np.cos(t) * a + np.sin(t) * side)


def _check_analysis_options(cones, slices, height_mm, face_budget, directions,
                            solidify=None, min_feature_mm=None) -> None:
    """The analysis options against their one range table (``options.RANGES``)."""
    from springcam.options import check_all

    check_all(cones=cones, slices=slices, height_mm=height_mm, face_budget=face_budget,
              directions=directions)
    check_all(allow_none=True, solidify=solidify, min_feature_mm=min_feature_mm)


#: the height along the axis an object is planned at when none is given (mm)
DEFAULT_HEIGHT_MM = 200.0


def analyze(path, *, cones: int = 4, slices: int = 30, height_mm: float = DEFAULT_HEIGHT_MM,
            axis=None, largest_body: bool = False, solidify: int | None = None,
            face_budget: int = 10_000, directions: int = 128, min_feature_mm: float | None = None,
            stages: Stages | None = None, fit_xy=None, on_axis=None) -> Analysis:
    """intake → axis search → spring frame → minimum feature → layered remesh → segmentation.

    path : mesh file (or an ``InputMesh`` already loaded)
    axis : spring axis in input coordinates ("x,y,z", a name like "z", or 3 numbers);
           None searches for the best one
    fit_xy : optional ``(n, 2) points → scale at which they fit the sheet``; an object whose
           outline across the axis is far too big at ``height_mm`` (scale < EARLY_FIT: a
           plate or a hand along its thickness, 3000 mm wide at 200 mm) is analysed as high
           as that outline fits (``plan_geometry`` passes it when no height was given)
    on_axis : optional ``()`` called once the axis is chosen, before the layering (``plan``
           gets the workers of its last stages ready there: on the core the serial
           layering leaves idle, not on the axis search's)
    min_feature_mm : parts thinner and slots narrower than this across the axis (and than
           one slab along it) go before the layering (``geometry.features``); None or 0:
           the mesh is layered as it is (``with_axis_fallback`` turns the filter on, at one
           winding pitch, when None and the shape fails)
    """
    import dataclasses

    import numpy as np

    from springcam.errors import GeometryError
    from springcam.geometry.axis import parse_axis, search_axis, spring_frame
    from springcam.geometry.features import filter_features
    from springcam.geometry.layering import layer_mesh
    from springcam.geometry.model import InputMesh
    from springcam.geometry.segmentation import segment

    _check_analysis_options(cones, slices, height_mm, face_budget, directions, solidify,
                            min_feature_mm)
    stages = stages if stages is not None else Stages()
    given = parse_axis(axis) if axis is not None else None
    if isinstance(path, InputMesh):
        mesh = _with_working_copy(path, int(face_budget), stages)
    else:
        mesh = load(path, largest_body=largest_body, solidify=solidify,
                    face_budget=int(face_budget), stages=stages)
    work = mesh.work  # axis search, frame and layering: the working copy
    choice = None
    with stages.stage("axis"):
        if given is None:
            choice = search_axis(work, cones=int(cones), slices=int(slices),
                                 directions=int(directions))
            given = choice.best.axis
    if on_axis is not None:
        on_axis()
    fitted_from = None
    if fit_xy is not None:
        with stages.stage("frame"):
            xy = spring_frame(work, given, height_mm=float(height_mm)).to_spring(
                work.vertices)[:, :2]
            scale = float(fit_xy(xy))
        if scale < EARLY_FIT:
            fitted_from = float(height_mm)
            height_mm = float(math.floor(fitted_from * scale * FIT_MARGIN))
            log.warning("across its axis the object fits the sheet only at %.0f %% size: "
                        "analysed %g mm high instead of %g mm", 100 * scale, height_mm,
                        fitted_from)
            if height_mm < 1.0:
                raise GeometryError("the object is too flat along its spring axis to fit the "
                                    "sheet at any height; give --axis along its length")
    # a searched axis along which the remesh fails (a sliver it cannot clean up, from a
    # coincidence of the mesh with the planes) is tilted by LAYERING_TILT_DEG, then gives
    # way to the next runner-up; a given axis is final
    tilted = False
    while True:
        with stages.stage("frame"):
            frame = spring_frame(work, given, height_mm=float(height_mm))
            spring_vertices = frame.to_spring(work.vertices)
        spring_faces, features = work.faces, None
        if min_feature_mm is not None:
            with stages.stage("features"):
                spring_vertices, spring_faces, features = filter_features(
                    spring_vertices, work.faces, min_feature_mm,
                    layer_mm=float(height_mm) / int(slices))
        try:
            with stages.stage("layering"):
                # writable copies: compiled extensions downstream may refuse read-only arrays
                layered = layer_mesh(np.array(spring_vertices), np.array(spring_faces),
                                     slices=int(slices), face_budget=int(face_budget))
            break
        except GeometryError as exc:
            if choice is None or (tilted and not choice.runner_ups):
                raise
            if not tilted:
                nxt = dataclasses.replace(choice.best, axis=_tilt(choice.best.axis))
                rest = choice.runner_ups
            else:
                nxt, rest = choice.runner_ups[0], choice.runner_ups[1:]
            tilted = not tilted
            log.warning("layering along axis %s failed (%s); trying %s",
                        [round(float(c), 4) for c in given], exc,
                        [round(float(c), 4) for c in nxt.axis])
            choice = dataclasses.replace(choice, best=nxt, runner_ups=rest)
            given = nxt.axis
    layered = _with_join_planes(layered, spring_vertices, spring_faces, int(face_budget), stages)
    with stages.stage("segmentation"):
        segmentation = segment(layered, cones=int(cones))
    return Analysis(input=mesh, frame=frame, axis_choice=choice, layered=layered,
                    segmentation=segmentation, features=features, height_mm=float(height_mm),
                    fitted_from=fitted_from)


def _with_join_planes(layered, vertices, faces, face_budget: int, stages: Stages):
    """``layered``, layered again with a plane added inside every slab where a layer joins
    two or more loops below and two or more above (``segmentation.join_planes``): no
    orientation keeps such a layer in one piece, so the projection would leave a part out
    (cow along its length: two hoof tips). Kept as it is when the remesh with the added
    planes fails."""
    import numpy as np

    from springcam.errors import GeometryError
    from springcam.geometry.layering import layer_mesh
    from springcam.geometry.segmentation import join_planes

    extra = join_planes(layered)
    if not len(extra):
        return layered
    log.info("layering: a plane added at z = %s mm, where a layer joins its parts both ways",
             ", ".join(f"{z:.1f}" for z in extra))
    try:
        with stages.stage("layering"):
            return layer_mesh(np.array(vertices), np.array(faces), face_budget=face_budget,
                              heights=np.union1d(layered.heights, extra))
    except GeometryError as exc:
        log.warning("layering with planes added where parts join failed (%s); the layers "
                    "stay as they were", exc)
        return layered


# ----------------------------------------------------------------------------- springs and plan
# (owned by the springs stage; CAM extends ``plan`` at the marked hook)


def springs(shape, params, *, clockwise: bool = False, start_angle_deg: float = 0.0,
            relax: bool = True, verify: bool = True, stages: Stages | None = None,
            accept=None, contours: dict | None = None):
    """Springs on an optimised ``ConeShape`` and their packability proof (``contours``: the
    cache ``make_springs`` fills, kept between seams on the same shape).

    Returns a ``SpringSet``; raises ``GeometryError`` naming the sub-spring that does not pack.
    """
    from springcam.geometry.springs import make_springs, verify_springs

    stages = stages if stages is not None else Stages()
    with stages.stage("springs"):
        out = make_springs(shape, params, clockwise=clockwise, start_angle_deg=start_angle_deg,
                           relax=relax, accept=accept, contours=contours)
    if verify:
        with stages.stage("springs: verify"):
            verify_springs(out)
    return out


@dataclass(frozen=True)
class PlanGeometry:
    """Everything the geometry half of a plan computed (input to CAM)."""

    source: str
    analysis: object  # pipeline.analyze's result
    shape: object  # ConeShape
    params: object  # SpringParams
    springs: object  # SpringSet
    report: object  # geometry.springs.SpringReport
    start_angle_deg: float = 0.0  # the seam the springs were wound with
    notes: tuple[str, ...] = ()  # choices made for the user (a height lowered to fit a sheet)


@dataclass(frozen=True)
class PlanResult:
    out_dir: str
    files: tuple[str, ...]
    summary: dict  # the contents of plan.json
    geometry: PlanGeometry
    timings_s: dict


def _params_of(fn) -> set:
    import inspect

    return set(inspect.signature(fn).parameters)


def _route_options(options: dict, *funcs) -> list[dict]:
    """Split keyword options between stage functions by their signatures (unknown → error)."""
    from springcam.errors import InputError

    out, used = [], set()
    for fn in funcs:
        names = _params_of(fn) if fn is not None else set()
        out.append({k: v for k, v in options.items() if k in names})
        used |= names
    unknown = sorted(set(options) - used)
    if unknown:
        raise InputError(f"unknown plan option(s) {', '.join(unknown)}")
    return out


def plan_geometry(path, *, d: float | None = None, h: float | None = None,
                  gap: float | None = None, a_min: float | None = None,
                  spring_profile: str | None = None, clockwise: bool = False,
                  start_angle_deg: float = 0.0, stages: Stages | None = None,
                  on_axis=None, **options) -> PlanGeometry:
    """intake → axis → layers → segmentation → shape optimisation → springs.

    ``options`` go to ``analyze`` or ``optimize`` by name (their own keyword arguments);
    the slope bound passed to the optimiser is the one the spring parameters imply.
    ``on_axis``: ``analyze``'s, called once the axis is chosen (``plan``'s workers)
    """
    import dataclasses
    import time

    from springcam.errors import GeometryError, LayoutError, SolverError
    from springcam.geometry.springs import verify_springs
    from springcam.options import check
    from springcam.params import DEFAULT_SPRING_PROFILE, spring_params

    stages = stages if stages is not None else Stages()
    check("start_angle_deg", start_angle_deg)
    params = spring_params(d=d, g=gap, h=h, a_min=a_min, profile=spring_profile)  # fail early
    an_kw, op_kw = _route_options(options, analyze, optimize)
    for k in ("stages", "a_min"):
        an_kw.pop(k, None)
        op_kw.pop(k, None)

    # CAM's test, also inside the springs stage's own tries (the profile read once)
    cam_profile = _profile(spring_profile or params.profile or None, DEFAULT_SPRING_PROFILE)
    sized = "height_mm" in an_kw  # a height the user gave is kept (CAM says what fits)
    notes: list[str] = []
    if not sized and "fit_xy" in _params_of(analyze):
        an_kw["fit_xy"] = lambda xy: _outline_fit(xy, cam_profile)
    if on_axis is not None and "on_axis" in _params_of(analyze):
        an_kw["on_axis"] = on_axis
    analysis = analyze(path, stages=stages, **an_kw)
    fired: list[str] = []  # fallbacks outside the shape stage (seam turns, features, axes)
    # the shape gets a slightly steeper bound than the springs need, so that the windings'
    # flat gaps keep a margin over g after the polyline is discretised (tol.SLOPE_MARGIN)
    a_shape = min(params.a_min + tol.SLOPE_MARGIN, 0.95)

    def cuttable(sub) -> bool:
        return _cuttable(sub, params.d, cam_profile)

    def at_seams(shape, steps=SEAM_STEPS_DEG):
        # where the windings are split into half turns depends on the seam; a layout whose
        # proof fails at one seam often passes at another, which costs a second, not an axis
        first, contours = None, {}
        for step in steps:
            angle = (start_angle_deg + step) % 360.0
            spring_set = springs(shape, params, clockwise=clockwise, start_angle_deg=angle,
                                 verify=False, stages=stages, accept=cuttable,
                                 contours=contours)
            spring_set = dataclasses.replace(spring_set, accepted_by=cam_profile)
            try:
                with stages.stage("springs: verify"):
                    report = verify_springs(spring_set)
                    if not spring_set.accepted:  # each strip passed it while winding
                        _check_cuttable(spring_set, cam_profile)
            except (GeometryError, LayoutError) as exc:
                first = first or GeometryError(str(exc))
                continue
            if step:
                log.warning("%s; with the seam turned to %g° every sub-spring packs",
                            first or "the seams tried before did not pack", angle)
                fired.append(f"seam turned to {angle:g}°")
            return shape, spring_set, report, angle
        raise first

    def sprung(an, shape, steps=SEAM_STEPS_DEG):
        # the shape's fidelity and deviations are measured by a forked worker while the
        # springs are wound (nothing of the springs depends on them: bunny 1.6 s, fandisk 0.8)
        from springcam.forked import Beside

        ahead = Beside(lambda: measured(shape, an), background=True)  # on the idle core
        try:
            out = at_seams(shape, steps)
        except BaseException:
            ahead.cancel()
            raise
        with stages.stage("shape: fidelity"):  # what is left of it
            return (ahead.result(),) + out[1:]

    def shaped(an, other=True):
        return optimize(an, a_min=a_shape, stages=stages, **op_kw, measure=False,
                        **({} if other else {"other": False}),
                        refuse=None if sized else lambda v, lay: _refuse_too_big(
                            an, v, lay, cam_profile))

    reviewed = []  # an axis review runs once a plan

    def attempt(an):
        # ``(analysis, (shape, springs, report, seam))``: the analysis is another axis's
        # when the review finds that the shape fits the input better there
        if getattr(an, "axis_choice", None) is None or reviewed or \
                op_kw.get("optimizer", OPTIMIZERS[0]) != "projection":
            return an, wound(an, shaped(an))
        took = time.perf_counter()
        try:
            # a searched axis whose projection fails has the other axes' projections tried
            # before IPOPT (which may take minutes: 139 s on a plate with 9 holes)
            shape = shaped(an, other=False)
        except (GeometryError, SolverError) as exc:
            shape, fit, failed = None, None, exc
        else:
            with stages.stage("shape: quick fit"):
                fit = quick_fit(shape, an)
            if not needs_review(shape, fit[0]):
                return an, wound(an, shape)  # measured beside the springs, as always
        # the searched axis's shape is far from the input (or none verified): other axes'
        # shapes compared (measured, not trusted); the springs of the one that fits best,
        # when they pack
        reviewed.append(True)
        took = time.perf_counter() - took + sum(
            stages.timings_s.get(k, 0.0) for k in ("layering", "segmentation"))
        got, best = review_axis(an, shape, lambda a: shaped(a, other=False),
                                analyze_kw=an_kw, stages=stages, fit=fit,
                                failed=None if shape is not None else str(failed),
                                seconds_each=took)
        if got.axis_review.switched:
            before = len(fired)
            try:
                out = wound(got, best)
            except (GeometryError, LayoutError) as exc:
                del fired[before:]
                log.warning("the springs along the axis that fits better do not pack (%s); "
                            "keeping the searched axis", exc)
                got = dataclasses.replace(an, axis_review=dataclasses.replace(
                    got.axis_review, chosen=0))
            else:
                fired.insert(before, review_note(got.axis_review))
                log.warning("%s", fired[before])
                return got, out
        if shape is None:  # the searched axis as before: with IPOPT after the projection
            shape = shaped(got)
        return got, wound(got, shape)

    def wound(an, shape):
        from springcam.geometry import projection

        tight = shape.optimizer == "projection" and shape.slope_pad < projection.SLOPE_PAD \
            and "slope_pads" not in op_kw
        if not tight:
            return sprung(an, shape)
        # a projection tight to the bound (a small slope pad) may keep thin tips and creases
        # that the windings cannot pack around (spot's feet, the bunny's ears): after
        # TIGHT_SEAMS seams, the same axis at the largest pad (every seam), before another
        # axis; each spring layout costs seconds (bunny: 8 s), a projection 2-4 s
        try:
            return sprung(an, shape, SEAM_STEPS_DEG[:TIGHT_SEAMS])
        except GeometryError as exc:
            pad = projection.SLOPE_PAD
            log.warning("%s; shape again with slope pad %g", exc, pad)
            small = shape.slope_pad
            shape = optimize(an, a_min=a_shape, stages=stages, slope_pads=(pad,), **op_kw,
                             measure=False)
            out = sprung(an, shape)
            fired.append(f"slope pad {pad:g} for the springs (pad {small:g} did not pack)")
            return out

    for k in range(FIT_TRIES + 1):
        try:
            _, (analysis, (shape, spring_set, report, seam)) = with_axis_fallback(
                analysis, attempt, analyze_kw=an_kw, stages=stages,
                feature_mm=params.pitch,  # what these springs cannot wind around
                fired=fired,
            )
            break
        except _TooBig as big:
            # the default height makes a layer wider than the sheet: the same mesh along
            # the same axis, as high as fits (before the springs, which cost most)
            analysis = big.analysis
            height = math.floor(analysis.height_mm * big.scale * FIT_MARGIN)
            note = (f"height {height} mm instead of {analysis.height_mm:g} mm: a layer of "
                    f"the shape is {big.size[0]:.0f} × {big.size[1]:.0f} mm, more than the "
                    f"{cam_profile.name} sheet holds (give --height to choose)")
            log.warning("%s", note)
            notes.append(note)
            sized = k + 1 == FIT_TRIES  # the last try is kept, CAM judges it
            analysis = _at_height(analysis, float(height), an_kw, stages)
    if fired:
        shape = dataclasses.replace(shape, fallbacks=tuple(fired) + tuple(shape.fallbacks))
    early = _fitted_note(analysis, cam_profile)  # the analysis kept (a runner-up axis too)
    return PlanGeometry(str(path), analysis, shape, params, spring_set, report, seam,
                        tuple(([early] if early else []) + notes))


def _fitted_note(analysis, profile) -> str | None:
    """The note for a height ``analyze`` lowered because the object's outline across its
    axis was far wider than the sheet (``Analysis.fitted_from``), else None."""
    asked = getattr(analysis, "fitted_from", None)
    if not asked:
        return None
    import numpy as np

    w, dp = np.ptp(analysis.layered.vertices[:, :2], axis=0) * asked / analysis.height_mm
    return (f"height {analysis.height_mm:g} mm instead of {asked:g} mm: across its axis the "
            f"object is {w:.0f} × {dp:.0f} mm at {asked:g} mm, far more than the "
            f"{profile.name} sheet holds (give --height to choose)")


#: heights tried when the default one makes a part too big for its sheet
FIT_TRIES = 2
#: an object whose whole outline across the axis fits the sheet only below this scale is
#: analysed at the height that outline fits, before any layering (a plate along its
#: thickness: 3000 × 2000 mm at 200 mm, a 10 mm field grid and 114 s of failing shapes);
#: above it the shape's widest layer decides (the shape can outgrow the input's outline:
#: fandisk's fits at 0.996, its shape's at 0.93)
EARLY_FIT = 0.5
#: the height is lowered a little more than the shape's widest layer asks: a strip's part
#: is that layer's outer winding plus kerf, and the shape at the new height differs a little
FIT_MARGIN = 0.97


class _TooBig(Exception):  # noqa: N818 - a signal inside plan_geometry, never raised out
    def __init__(self, analysis, scale: float, size):
        super().__init__(f"scale {scale:.3f}")
        self.analysis, self.scale, self.size = analysis, scale, size


def _outline_fit(xy, profile) -> float:
    """Scale at which the convex outline of ``xy`` (n, 2) fits an empty sheet of
    ``profile`` (the layout's angles): no layer of the object is wider than it."""
    import numpy as np
    from shapely import MultiPoint

    from springcam.cam.layout import fit_scale

    return fit_scale([MultiPoint(np.asarray(xy)).convex_hull], profile)


def _at_height(analysis, height_mm: float, an_kw: dict, stages):
    """``analysis`` of the same mesh along the same axis at ``height_mm``. Axis, layering
    and segmentation do not depend on the size (the planes are a fixed number, every
    length of the remesh is relative to their spacing: layered again, cone, spot and
    fandisk got the same layers and segmentation, the triangles differing by rounding), so
    the layered mesh is scaled (fandisk: a layering of 1.1 s saved); an analysis whose
    thin parts were filtered (an absolute width) is done again."""
    import dataclasses

    if analysis.features is not None:
        again = analyze(analysis.input, stages=stages,
                        **{**an_kw, "height_mm": height_mm,
                           "axis": tuple(float(x) for x in analysis.axis)})
        return dataclasses.replace(again, fitted_from=analysis.fitted_from)
    s = height_mm / analysis.height_mm
    return dataclasses.replace(analysis, frame=analysis.frame.scaled(s),
                               layered=analysis.layered.scaled(s), height_mm=height_mm)


def _refuse_too_big(analysis, vertices, lay, profile) -> None:
    """Raise ``_TooBig`` if a layer of the mesh ``lay`` with ``vertices`` (its xy outline:
    a strip wound in it is cut that size) does not fit an empty sheet of ``profile`` at any
    angle the layout tries."""
    import numpy as np
    from shapely import MultiPoint

    from springcam.cam.layout import fit_scale

    v = np.asarray(vertices)
    order = np.argsort(lay.face_layer, kind="stable")
    cuts = np.searchsorted(lay.face_layer[order], np.arange(lay.n_layers + 1))
    hulls = [MultiPoint(v[np.unique(lay.faces[order[a:b]])][:, :2]).convex_hull
             for a, b in zip(cuts[:-1], cuts[1:], strict=True) if b > a]
    scales = [fit_scale([h], profile) for h in hulls]
    k = int(np.argmin(scales)) if scales else 0
    if scales and scales[k] < 1.0:
        b = hulls[k].bounds
        raise _TooBig(analysis, scales[k], (b[2] - b[0], b[3] - b[1]))


def _cuttable(sub, d: float, spring_profile=None) -> bool:
    """Whether CAM's test of one strip (``_check_cuttable``) passes: the springs stage
    keeps trying a spring's seam and phase until it does."""
    from springcam.errors import GeometryError, LayoutError

    try:
        _check_cuttable_one(sub, d, spring_profile)
    except (GeometryError, LayoutError):
        return False
    return True


def _check_cuttable_one(sub, d: float, spring_profile=None) -> None:
    from springcam.cam import kerf as cam_kerf
    from springcam.cam import strips as cam_strips
    from springcam.geometry.gaps import apart_along
    from springcam.params import DEFAULT_SPRING_PROFILE

    sp = _profile(spring_profile, DEFAULT_SPRING_PROFILE)
    strip = cam_strips.strip_polygon(sub.flat, d)
    keep = apart_along(sub.flat, sub.phi, d) if sub.phi is not None else None
    cam_kerf.check_strip_gap(sub.id, strip, sp, keep=keep)  # as the springs' proof measures
    _refuse_thin_web(sub.id, strip, sp)  # a bend sharper than d pinches the strip itself


def _refuse_thin_web(part_id: str, shape, prof) -> None:
    """``LayoutError`` if ``shape`` has a web narrower than min web + kerf (``cam.webs``)."""
    from springcam.cam.webs import thin_webs
    from springcam.errors import LayoutError

    webs = thin_webs(shape, min_web=prof.min_web_mm, kerf=prof.kerf_mm)
    if webs:
        raise LayoutError(
            f"part {part_id}: a web {webs[0].describe()} (part frame, mm) is narrower than min "
            f"web + kerf = {prof.min_web_mm:g} + {prof.kerf_mm:g} mm ({prof.name}); it would "
            "burn through or break off: raise the gap g, or give other plate angles with "
            "--holders"
        )


def _check_cuttable(spring_set, spring_profile=None) -> None:
    """CAM's own test of every strip (kerf + web between windings), run while the geometry
    can still change: a layout the proof accepts but CAM would refuse is tried again."""
    for s in spring_set.sub_springs:
        _check_cuttable_one(s, spring_set.d, spring_profile)


def with_axis_fallback(analysis, attempt, *, analyze_kw: dict, stages: Stages,
                       attempts: int | None = None, analyze_fn=None,
                       feature_mm: float | None = None, fired: list | None = None):
    """``attempt(analysis)``, retried without thin features, then along the runner-up axes,
    when it cannot be verified.

    A shape that fails (IPOPT finds no feasible shape, a slice loop folds, a winding gap
    falls short) is first analysed again along the same axis with the minimum-feature filter
    at ``feature_mm`` (default: one winding pitch of the default springs), unless
    ``analyze_kw`` sets ``min_feature_mm`` itself (0 = never). When the axis was searched,
    the next runner-ups follow (``AXIS_ATTEMPTS`` directions in all); a given axis is never
    changed. Returns ``(analysis, result)``; raises the first error, noting what else was
    tried, when nothing works. Each fallback that fired is appended to ``fired`` (if given)
    and logged as a warning.
    """
    import dataclasses

    from springcam.errors import GeometryError, SolverError

    analyze_fn = analyze_fn or analyze
    attempts = AXIS_ATTEMPTS if attempts is None else int(attempts)
    choice = getattr(analysis, "axis_choice", None)
    fallbacks = [] if choice is None else list(choice.runner_ups)[: max(attempts - 1, 0)]
    analyze_kw = dict(analyze_kw)
    analyze_kw.pop("stages", None)
    can_filter = analyze_kw.get("min_feature_mm") is None and \
        "min_feature_mm" in _params_of(analyze_fn)
    first_error, filtered, tried_axes = None, False, False
    while True:
        try:
            return analysis, attempt(analysis)
        except (GeometryError, SolverError) as exc:
            first_error = first_error or exc
            if can_filter:
                can_filter = False
                if feature_mm is None:
                    from springcam.params import spring_params

                    feature_mm = spring_params().pitch
                analyze_kw["min_feature_mm"] = float(feature_mm)
                log.warning("%s; trying again without parts thinner than %g mm", exc, feature_mm)
                kw = dict(analyze_kw, axis=tuple(float(c) for c in analysis.frame.axis))
                try:
                    again = analyze_fn(analysis.input, stages=stages, **kw)
                except GeometryError as err:  # the filtered mesh does not layer: next axis
                    log.warning("without thin parts the mesh does not layer (%s)", err)
                    again = None
                if getattr(again, "features", None) is not None and again.features.applied:
                    if dataclasses.is_dataclass(again):
                        again = dataclasses.replace(again, axis_choice=choice)
                    analysis, filtered = again, True
                    if fired is not None:
                        fired.append(f"without parts thinner than {feature_mm:g} mm")
                    continue
                log.warning("the shape has no such parts")
            if not fallbacks:
                if exc is not first_error:
                    also = ["without thin parts"] if filtered else []
                    also += ["along the runner-up axes"] if tried_axes else []
                    raise type(first_error)(
                        f"{first_error} (also tried {' and '.join(also)}; "
                        "give --axis to choose)"
                    ) from exc
                raise
            tried_axes = True
            while fallbacks:  # the next runner-up the mesh layers along
                nxt = fallbacks.pop(0)
                log.warning("axis %s failed (%s); trying runner-up %s",
                            [round(float(c), 4) for c in analysis.frame.axis], exc,
                            [round(float(c), 4) for c in nxt.axis])
                kw = dict(analyze_kw, axis=tuple(float(c) for c in nxt.axis))
                if fired is not None:
                    fired.append(f"runner-up axis {[round(float(c), 4) for c in nxt.axis]}")
                try:
                    analysis = analyze_fn(analysis.input, stages=stages, **kw)
                    break
                except GeometryError as err:
                    exc = err
            else:
                raise type(first_error)(
                    f"{first_error} (also tried {'without thin parts and ' if filtered else ''}"
                    "along the runner-up axes; give --axis to choose)") from exc


def review_candidates(choice, searched) -> list[tuple[str, tuple]]:
    """The axes ``review_axis`` compares with the searched one: the search's runner-ups
    and the input's own x, y and z unless one of those already lies within
    ``INPUT_AXIS_DEG`` (objects are modelled upright, and a thin-walled vessel 12° off its
    own z fits far worse than along it)."""
    import numpy as np

    ups = [(f"runner-up {i + 1}", tuple(float(x) for x in c.axis))
           for i, c in enumerate(choice.runner_ups)]
    cos = math.cos(math.radians(INPUT_AXIS_DEG))
    own = []
    for name, e in zip("xyz", np.eye(3), strict=True):
        near = [searched] + [a for _, a in ups]
        if all(abs(float(np.dot(e, a))) < cos for a in near):
            own.append((f"input {name}", tuple(float(x) for x in e)))
    # in the order a time budget cuts them short: the two best runner-ups, then the
    # input's own axes, then the other runner-ups
    return ups[:2] + own + ups[2:]


def quick_fit(shape, analysis) -> tuple[float, float]:
    """(p95, mean) of ``measured``'s two-sided fidelity as fractions of H, estimated from
    ``QUICK_SAMPLES`` points a side: 0.1-0.16 s on the shared meshes, p95 within 0.2 points
    of the full measure. What an axis review compares and what starts one."""
    from springcam.geometry.fidelity import fidelity

    fid = fidelity(analysis.frame.to_spring(analysis.input.vertices), analysis.input.faces,
                   shape.vertices, shape.layered.faces, samples=QUICK_SAMPLES,
                   dense=5 * QUICK_SAMPLES)
    if not fid.height_mm > 0:
        return 0.0, 0.0
    return fid.rel(fid.p95_mm), fid.rel(fid.mean_mm)


def needs_review(shape, p95_rel: float) -> bool:
    """Whether a plan compares other axes: its shape along the searched axis is more than
    ``REVIEW_P95`` of H off the input (p95, ``quick_fit``), or more than
    ``REVIEW_FALLBACK_P95`` and the shape stage needed a fallback."""
    fell = bool(getattr(shape, "fallbacks", ()))
    return p95_rel > REVIEW_P95 or (fell and p95_rel > REVIEW_FALLBACK_P95)


class _Quiet:
    """springcam's warnings held back while a compared axis is analysed (each would print
    its own fallbacks and K raises as if they were the plan's)."""

    def __enter__(self):
        self.logger = logging.getLogger("springcam")
        self.level = self.logger.level
        self.logger.setLevel(logging.ERROR)

    def __exit__(self, *exc):
        self.logger.setLevel(self.level)


def review_axis(analysis, shape, make_shape, *, analyze_kw: dict, stages: Stages,
                fit: tuple[float, float] | None = None, failed: str | None = None,
                seconds_each: float | None = None):
    """The searched axis's ``(analysis, shape)`` compared by fit with the shapes along
    ``review_candidates``: the axis score sees slopes and parts, not how far the shape must
    leave the input (a mug on its side scores best and comes out a blob: p95 18.6 % of H;
    upright 9.2 %). ``make_shape(analysis)`` is the plan's shape stage, ``fit`` the searched
    shape's ``quick_fit`` (measured here when None). The candidates run on forked workers;
    each gives a verified shape and its ``quick_fit``, or its error.

    Returns ``(analysis, shape)`` of the axis whose p95 is the smallest (or of the input's
    own axis within ``INPUT_SLACK`` of it) when that is at most ``REVIEW_GAIN`` of the
    searched one's, else the searched pair; either way the analysis
    carries the ``AxisReview``. ``shape`` None: the searched axis gave no verified shape
    (``failed`` says why), and the best of the others is taken, if any verified.
    ``seconds_each``: what the searched axis's analysis and shape took; as many axes are
    compared as the machine's cores do in about ``REVIEW_SECONDS`` (at least
    ``REVIEW_AT_LEAST``).
    """
    import dataclasses

    from springcam.errors import SpringcamError
    from springcam.forked import cores, forked_map
    from springcam.geometry.model import AxisReview, ReviewedAxis

    searched = tuple(float(x) for x in analysis.axis)
    cands = review_candidates(analysis.axis_choice, searched)
    if seconds_each and seconds_each > 0:
        n = int(REVIEW_SECONDS * cores() // seconds_each)
        cands = cands[:max(n, REVIEW_AT_LEAST)]
    kw = {k: v for k, v in analyze_kw.items() if k not in ("axis", "stages", "on_axis")}
    if analysis.fitted_from is None and \
            analysis.height_mm != kw.get("height_mm", DEFAULT_HEIGHT_MM):
        kw["height_mm"] = analysis.height_mm  # lowered for the sheet: the others as high

    def one(i):
        label, axis = cands[i]
        with _Quiet():
            try:
                an = analyze(analysis.input, stages=Stages(), axis=axis, **kw)
                got = make_shape(an)
            except _TooBig:
                return None, None, None, "a layer is wider than the sheet at this height"
            except SpringcamError as exc:
                return None, None, None, (str(exc).splitlines() or [type(exc).__name__])[0]
        return an, got, quick_fit(got, an), None

    if shape is None:
        rows = [ReviewedAxis("searched", searched, error=failed or "no verified shape")]
        log.warning("the searched axis gives no verified shape (%s); comparing %d other "
                    "axes", rows[0].error, len(cands))
    else:
        fit = quick_fit(shape, analysis) if fit is None else fit
        rows = [ReviewedAxis("searched", searched, *fit)]
        log.warning("the shape along the searched axis is %.1f %% of H off the input "
                    "(p95)%s; comparing %d other axes", 100 * fit[0],
                    " and needed a fallback" if shape.fallbacks else "", len(cands))
    with stages.stage("axis review"):
        got = forked_map(one, len(cands))
    for (label, axis), (_, _, f, err) in zip(cands, got, strict=True):
        rows.append(ReviewedAxis(label, axis, *(f or (None, None)), err))
    best = chosen_axis(rows, searched_verified=shape is not None)
    review = AxisReview(rows=tuple(rows), chosen=best)
    if not best:
        fits = [r.p95_rel for r in rows[1:] if r.p95_rel is not None]
        log.warning("no compared axis fits the input better (best p95 %s)",
                    f"{100 * min(fits):.1f} % of H" if fits
                    else "none: no other axis gave a verified shape")
        return dataclasses.replace(analysis, axis_review=review), shape
    an, sh, _, _ = got[best - 1]
    # the search stays on record: attached here, since a piece a worker did comes back as a
    # copy (the plan's own search is the one its report and the tests refer to)
    return dataclasses.replace(an, axis_review=review, axis_choice=analysis.axis_choice), sh


def chosen_axis(rows, *, searched_verified: bool) -> int:
    """Index into a review's ``rows`` (row 0: the searched axis) of the axis to take: the
    compared one with the smallest p95, or the input's own axis within ``INPUT_SLACK`` of
    it; that one only if its p95 is at most ``REVIEW_GAIN`` of the searched axis's (when
    the searched axis verified), else 0."""
    scored = [i for i, r in enumerate(rows) if i and r.p95_rel is not None]
    best = min(scored, key=lambda i: rows[i].p95_rel, default=0)
    own = [i for i in scored if rows[i].label.startswith("input")
           and rows[i].p95_rel <= INPUT_SLACK * rows[best].p95_rel]
    best = min(own, key=lambda i: rows[i].p95_rel, default=best)
    if best and searched_verified and rows[best].p95_rel > REVIEW_GAIN * rows[0].p95_rel:
        return 0
    return best


def review_note(review) -> str:
    """The plan's fallback line for a review that changed the axis."""
    r, s = review.rows[review.chosen], review.rows[0]
    head = (f"axis {[round(x, 4) for x in r.axis]} ({r.label}) instead of the searched "
            f"{[round(x, 4) for x in s.axis]}")
    if s.p95_rel is None:
        return (f"{head}, which gave no verified shape: the best fit of "
                f"{len(review.rows) - 1} axes compared (p95 {100 * r.p95_rel:.1f} % of H)")
    return (f"{head}: its shape fits the input better (p95 {100 * s.p95_rel:.1f} → "
            f"{100 * r.p95_rel:.1f} % of H, {len(review.rows) - 1} axes compared)")


def springs_summary(spring_set, report=None) -> list[dict]:
    """plan.json ``springs``: [{id, clockwise, axis_xy, layout: {tries, phase_turns,
    relax_turns, widened_layers, widest_spacing_mm}, sub_springs: [{id, f, turns,
    length_mm, z_range, layers, min_gap_mm}]}]."""
    out = []
    for spring in spring_set.springs:
        out.append({
            "id": spring.id,
            "clockwise": bool(spring.clockwise),
            "axis_xy": [round(float(x), 4) for x in spring.axis_xy],
            # the layout kept (geometry.springs: the first of its phases and relaxations
            # whose every sub-spring packs) and how many were tried
            "layout": {"tries": int(spring.tries), "phase_turns": float(spring.phase_turns),
                       "relax_turns": None if spring.relax_turns is None
                       else float(spring.relax_turns), "widened_layers": int(spring.widened),
                       "widest_spacing_mm": round(float(spring.widest_mm), 3)},
            "sub_springs": [
                {
                    "id": s.id,
                    "f": int(s.f),
                    "turns": round(float(s.turns), 4),
                    "length_mm": round(float(s.length_mm), 3),
                    "z_range": [round(float(s.z_range[0]), 4), round(float(s.z_range[1]), 4)],
                    "layers": [int(x) for x in s.layers],
                    "min_gap_mm": None if s.min_gap_mm == float("inf") else round(float(s.min_gap_mm), 4),
                }
                for s in spring.sub_springs
            ],
        })
    return out


def _report_sections(geo: PlanGeometry) -> dict:
    """analysis + shape sections from ``export.report`` (minimal ones if it is not there)."""
    from springcam.export import report as rep
    out: dict = {}
    for key, names, obj in (("analysis", ("analysis_section",), geo.analysis),
                            ("shape", ("shape_section",), geo.shape)):
        fn = next((getattr(rep, n) for n in names if rep is not None and hasattr(rep, n)), None)
        if fn is not None:
            section = fn(obj)
            if isinstance(section, dict) and key in section and len(section) == 1:
                section = section[key]
            out[key] = section
    if "shape" not in out:
        s = geo.shape
        out["shape"] = {
            "a_min": float(s.a_min), "min_fnz": float(s.min_fnz),
            "max_deviation_mm": float(s.max_deviation_mm),
            "mean_deviation_mm": float(s.mean_deviation_mm),
            "iterations": int(s.iterations), "solver_status": str(s.solver_status),
        }
    return out


def plan(path, *, out_dir, stages: Stages | None = None, **options) -> PlanResult:
    """The whole plan: geometry (``plan_geometry``), then CAM, then writing ``out_dir``.

    Writes (all or nothing, via ``export.files.staged_output``): ``plan.json``,
    ``springs.obj``, ``optimized.ply``, ``preview/springs.png``, and from CAM
    ``sheets/<profile>-<n>.{svg,dxf,gcode}``, ``assembly.pdf``, ``holders.{step,stl}``,
    ``assembly.glb``. CAM options (``holder_profile``, ``machine``, ``cut_style``,
    ``holders``, ``plates``, ``clearance_mm``, ``origin``, ``dxf_r12``) go to ``make_cam`` /
    ``export_cam``.
    """
    stages = stages if stages is not None else Stages()
    cam_kw = {k: options.pop(k) for k in _CAM_OPTIONS if k in options}
    export_kw = {k: cam_kw.pop(k) for k in ("origin", "dxf_r12") if k in cam_kw}
    _check_cam_options(cam_kw)  # bad CAM options fail before the (slow) geometry stages
    from springcam.export.solids import load_occ

    step = _StepAhead(ready=load_occ)  # holders.step, beside the rest of CAM and the files
    previews = _PreviewsAhead(ready=_load_drawing)  # the geometry's files, beside CAM
    # assembly.pdf, beside the other files: two workers, each drawing the next free page
    guides = (_GuideAhead(ready=_load_drawing), _GuideAhead(ready=_load_drawing))
    aheads = (step, previews) + guides

    def get_ready():
        # their imports (OCCT, matplotlib: 3-4 s of CPU) on the core the serial layering
        # and shape stages leave idle
        for ahead in aheads:
            ahead.get_ready()

    try:
        geo = plan_geometry(path, stages=stages, on_axis=get_ready, **options)
        # --- CAM hook: flatten sub-springs → strips, holders, sheets (files + sections) ---
        geo, cam = _fitted_cam(geo, options, cam_kw, stages, on_holders=step.start,
                               on_geometry=previews.start)
        return _write_plan(path, out_dir, geo, cam, export_kw, stages, step, previews, guides)
    finally:  # no-ops for what has finished
        for ahead in aheads:
            ahead.close()


def _load_drawing() -> None:
    """Import what the previews and the guide draw with (matplotlib: 0.5-1 s), ahead of
    them (``forked.Warm``)."""
    import matplotlib.backends.backend_agg  # noqa: F401
    import matplotlib.backends.backend_pdf  # noqa: F401

    import springcam.export.guide  # noqa: F401
    import springcam.export.mesh  # noqa: F401
    import springcam.export.preview  # noqa: F401
    import springcam.export.springs_png  # noqa: F401


def _write_plan(path, out_dir, geo, cam, export_kw, stages, step, previews,
                guides) -> PlanResult:
    """Every file of the plan into a staging folder that replaces ``out_dir`` when all are
    written; plan.json last."""
    import json

    from springcam.export.files import staged_output

    cam_files: dict = {}

    def _write_files(folder) -> list[str]:
        # the guide (matplotlib, 2-5 s) is drawn by two workers beside everything else
        # written here, page by page as each is free; the one that draws the cover times the
        # sheets' G-code first (the GRBL planner, 0.2-0.8 s), for plan.json too
        import shutil
        import tempfile
        from pathlib import Path

        from springcam.export.files import atomic_write_bytes
        from springcam.export.guide import join_shares

        timed, other = guides
        claims = tempfile.mkdtemp(prefix="springcam-pages-")
        try:
            other.start(cam, _PageClaims(claims, cover=False))
            with stages.stage("cam: export"):
                gcode = render_cam(cam, formats=("gcode",), **export_kw)
            timed.start(cam, _PageClaims(claims, cover=True), gcode)
            with stages.stage("cam: export"):
                rest = render_cam(cam, formats=("svg", "dxf"), **export_kw)
                rendered = {sid: {**rest[sid], **texts} for sid, texts in gcode.items()}
            with stages.stage("write: previews"):  # what is left of them once CAM is done
                written = previews.write_into(geo, folder)
            cam_files.update(export_cam(cam, folder, stages=stages, guide=False,
                                        rendered=rendered, estimates={}, **export_kw))
            solid_files, check = _write_holder_solids(cam, geo, folder, stages, step)
            with stages.stage("cam: guide"):  # what is left of it once the rest is written
                first, estimates = timed.wait()
                share, _ = other.wait()
                atomic_write_bytes(Path(folder) / "assembly.pdf",
                                   join_shares(cam, [first, share]))
        finally:
            for guide in guides:
                guide.cancel()
            shutil.rmtree(claims, ignore_errors=True)
        for sid, timed_s in estimates.items():
            cam_files["sheets"][sid].update(timed_s)
        cam_files["files"].append("assembly.pdf")
        if check is not None:
            cam_files["assembly_check"] = check
        return written + list(cam_files["files"]) + solid_files

    summary: dict = {"input": _input_path(path)}
    summary.update(_report_sections(geo))
    p = geo.params
    summary["spring_params"] = {"d_mm": p.d, "g_mm": p.g, "h_mm": p.h, "a_min": p.a_min,
                                "profile": p.profile,
                                "start_angle_deg": float(getattr(geo, "start_angle_deg", 0.0))}
    summary["springs"] = springs_summary(geo.springs, geo.report)
    summary["notes"] = list(geo.notes)
    summary["parts"] = {"spring": len(geo.springs.sub_springs)}
    summary["packability"] = {"ok": bool(geo.report.ok),
                              "min_gap_mm": _finite(geo.report.min_gap_mm)}
    files: list[str] = []
    with stages.stage("write"), staged_output(out_dir) as tmp:
        files += _write_files(tmp)
        summary.update(cam_summary(cam, cam_files))
        part_sheet = {pl.part_id: sh.id for sh in cam.sheets for pl in sh.placements}
        for spring in summary["springs"]:
            for sub in spring["sub_springs"]:
                sub["sheet"] = part_sheet.get(sub["id"])
        if "assembly_check" in cam_files:
            summary["assembly_check"] = cam_files["assembly_check"]
        files.append("plan.json")
        summary["files"] = sorted(files)  # everything this run wrote, relative to the plan
        summary["timings_s"] = dict(stages.timings_s)
        (tmp / "plan.json").write_text(json.dumps(summary, indent=2, default=_json_default) + "\n")
    summary["timings_s"] = dict(stages.timings_s)
    return PlanResult(str(out_dir), tuple(files), summary, geo, dict(stages.timings_s))


class _Ahead:
    """A job that writes files into a folder of its own beside the rest of the plan (a
    forked worker); they are moved into the plan's staging folder when it is done.
    ``ready``: the imports its first job needs, done by a ``forked.Warm`` worker from now
    on; a job started again (geometry planned again, lower) is a plain ``forked.Beside``.
    ``cancel`` stops the job and removes its folder (a no-op once it has finished);
    ``close`` also ends the ready worker when no job took it."""

    def __init__(self, ready=None):
        self.job = None
        self.folder = None
        self.ready, self.spare = ready, None

    def get_ready(self) -> None:
        """Start the ready worker for the first job (once; not when a job has started)."""
        from springcam.forked import Warm

        if self.ready is not None and self.spare is None and self.job is None:
            self.spare = Warm(self.ready)
        self.ready = None

    def _begin(self, prefix: str, fn, *args) -> None:
        """Cancel the job before and start ``fn(*args, folder)`` in a new folder (``fn`` a
        module-level function: the ready worker gets it by pickle)."""
        import tempfile
        from pathlib import Path

        from springcam.forked import Beside

        self.cancel()
        self.ready = None  # too late to get ready ahead
        self.folder = folder = Path(tempfile.mkdtemp(prefix=prefix))
        if self.spare is not None:
            self.job, self.spare = self.spare.submit(fn, *args, folder), None
        else:
            self.job = Beside(lambda: fn(*args, folder))

    def _move_into(self, names, folder) -> list[str]:
        """The finished job's files ``names`` moved into ``folder``; its own folder goes."""
        import shutil
        from pathlib import Path

        for name in names:
            (Path(folder) / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.move(str(self.folder / name), str(Path(folder) / name))
        self.job = None
        self.cancel()
        return list(names)

    def cancel(self) -> None:
        import shutil

        if self.job is not None:
            self.job.cancel()  # a no-op once it has finished
            self.job = None
        if self.folder is not None:
            shutil.rmtree(self.folder, ignore_errors=True)
            self.folder = None

    def close(self) -> None:
        self.cancel()
        if self.spare is not None:
            self.spare.cancel()
            self.spare = None


class _PreviewsAhead(_Ahead):
    """The geometry's files (``_write_geometry_files``: springs.obj, optimized.ply and the
    matplotlib previews, 2-3 s), drawn by a forked worker while this process runs CAM. A
    start for geometry planned again (lower, for the sheet) cancels the one before; when
    the final geometry is not the one drawn (CAM left a part out), the files are written
    here."""

    geo = None

    def start(self, geo) -> None:
        self.geo = geo
        self._begin("springcam-previews-", _write_geometry_files, geo)

    def _same(self, geo) -> bool:
        drawn = self.geo
        return drawn is not None and all(
            getattr(geo, k) is getattr(drawn, k) for k in ("shape", "springs", "analysis"))

    def write_into(self, geo, folder) -> list[str]:
        """The geometry files of ``geo`` in ``folder``: the worker's, when it drew ``geo``."""
        if self.job is None or not self._same(geo):
            self.cancel()
            return _write_geometry_files(geo, folder)
        return self._move_into(self.job.result(), folder)


class _StepAhead(_Ahead):
    """holders.step (``export.solids.write_step_beside``), started as soon as CAM has the
    holders: it runs beside layout, toolpaths and the assembly check, then beside the
    other files (spot: 4 s less waiting for it). A start for holders planned again
    (lower, for the sheet) cancels the one before."""

    def start(self, holders) -> None:
        self.cancel()
        if holders is None or not holders.parts:
            return
        self._begin("springcam-step-", _write_step_into, holders)

    def wait_into(self, folder) -> bool:
        """Wait for holders.step and move it into ``folder``; False if none was started."""
        if self.job is None:
            return False
        self.job.result()
        self._move_into(["holders.step"], folder)
        return True


class _GuideAhead(_Ahead):
    """A share of assembly.pdf (``_guide_share``), drawn by a forked worker beside the
    sheet files, the previews and the solids. Two draw the guide together: the first
    (``timed``) times the sheets' G-code (for the cover and plan.json), then draws the
    cover and every page the other has not taken; the other starts before the G-code is
    rendered, with every page but the cover."""

    def start(self, cam, claims, gcode=None) -> None:
        self._begin("springcam-guide-", _guide_share, cam, claims, gcode)

    def wait(self) -> tuple[tuple, dict]:
        """(its share of the guide, the sheets' ``sheet_estimates``: {} untimed)."""
        out = self.job.result()
        self.job = None
        self.cancel()
        return out


class _PageClaims:
    """Which worker draws which page of the guide: the first to make the page's folder in
    ``folder`` (``os.mkdir`` is atomic; both see it), each the next page once its last is
    done (so the two take turns as fast as each is, whatever else runs). ``cover``:
    whether this worker may draw page 0 (the cover shows the sheets' times)."""

    def __init__(self, folder, *, cover: bool):
        self.folder, self.cover = str(folder), cover

    def __call__(self, i: int) -> bool:
        import os

        if i == 0 and not self.cover:
            return False
        try:
            os.mkdir(os.path.join(self.folder, str(i)))
        except FileExistsError:
            return False
        return True


def _write_step_into(holders, folder):
    """holders.step of ``holders`` in ``folder`` (a ``_StepAhead``'s job)."""
    from springcam.export.solids import write_step_beside

    return write_step_beside(holders, folder / "holders.step")


def _fitted_cam(geo: PlanGeometry, options: dict, cam_kw: dict, stages: Stages,
                on_holders=None, on_geometry=None):
    """``make_cam`` of ``geo``; when a part is too big for its sheet and the user gave no
    height, the object is planned again (same mesh and axis) at the height that fits it,
    and a note in ``geo.notes`` says so: the default height is a size, not something the
    user asked for. ``on_geometry(geo)`` is called before each try (``plan`` starts the
    geometry's files there, beside CAM)."""
    import dataclasses

    from springcam.errors import PartTooBigError

    notes: list[str] = []
    for k in range(FIT_TRIES + 1):
        if on_geometry is not None:
            on_geometry(geo)
        try:
            cam = make_cam(geo.springs, geo.shape,
                           spring_profile=options.get("spring_profile") or geo.params.profile
                           or None, stages=stages, on_holders=on_holders, **cam_kw)
        except PartTooBigError as exc:
            if "height_mm" in options or k == FIT_TRIES or not exc.scale or exc.scale >= 1:
                raise
            why = str(exc).split(";")[0]
            height = geo.analysis.height_mm
            lower = math.floor(height * exc.scale)
            log.warning("%s: planned again %d mm high (give --height to choose)", why, lower)
            notes.append(f"height {lower} mm instead of {height:g} mm: {why}")
            geo = plan_geometry(geo.analysis.input, stages=stages,
                                **{**options, "height_mm": float(lower),
                                   "axis": tuple(float(x) for x in geo.analysis.axis)})
            continue
        if getattr(cam, "notes", ()):  # parts CAM left out: the plan is of the springs it cut
            left = {s.id for s in geo.springs.sub_springs} - {s.id for s in cam.springs.sub_springs}
            report = dataclasses.replace(
                geo.report, checks=tuple(c for c in geo.report.checks if c.id not in left))
            geo = dataclasses.replace(geo, springs=cam.springs, report=report)
            notes += list(cam.notes)
        if notes:
            geo = dataclasses.replace(geo, notes=tuple(notes) + tuple(geo.notes))
        return geo, cam
    raise AssertionError("unreachable")  # pragma: no cover


def _guide_share(cam, claims: _PageClaims, gcode: dict | None, folder) -> tuple[tuple, dict]:
    """(``guide_share`` of the pages ``claims`` gives this worker, ``sheet_estimates``):
    with the sheets' G-code ``gcode`` (``render_cam``'s) the sheets are timed first, for the
    cover and for plan.json; ``folder`` is unused (the share comes back as bytes)."""
    from springcam.export.guide import guide_share

    estimates = sheet_estimates(cam, rendered=gcode) if gcode is not None else {}
    return guide_share(_timed_cam(cam, estimates), claims), estimates


def _input_path(path) -> str:
    """The mesh path as plan.json stores it: absolute, so it resolves from the plan folder
    (a path relative to the shell's folder did not)."""
    from pathlib import Path

    return str(Path(path).expanduser().resolve())


def _finite(x):
    return None if x is None or x == float("inf") else round(float(x), 4)


def _json_default(obj):
    import numpy as np

    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


def _write_geometry_files(geo: PlanGeometry, folder) -> list[str]:
    """springs.obj, optimized.ply, preview/springs.png into ``folder`` (a staging dir)."""
    from springcam.export.mesh import shape_ply
    from springcam.export.springs_obj import springs_obj

    shape = geo.shape
    (folder / "springs.obj").write_text(springs_obj(geo.springs))
    # as ``springcam optimize`` writes it: with each vertex's displacement and f
    (folder / "optimized.ply").write_bytes(shape_ply(shape))
    (folder / "preview").mkdir(parents=True, exist_ok=True)
    (folder / "preview" / "springs.png").write_bytes(_springs_preview(geo))
    written = ["springs.obj", "optimized.ply", "preview/springs.png"]
    layered = getattr(geo.analysis, "layered", None)
    segmentation = getattr(geo.analysis, "segmentation", None)
    if layered is not None and segmentation is not None:
        from springcam.export.mesh import shape_png
        from springcam.export.preview import segmentation_png

        (folder / "preview" / "layers.png").write_bytes(segmentation_png(layered, segmentation))
        (folder / "preview" / "shape.png").write_bytes(
            shape_png(shape, input_mesh=(layered.vertices, layered.faces)))
        written += ["preview/layers.png", "preview/shape.png"]
    return written


def _springs_preview(geo: PlanGeometry) -> bytes:
    from springcam.export.springs_png import springs_png

    return springs_png(geo.shape.vertices, geo.shape.layered.faces, geo.springs)


# ----------------------------------------------------------------------------- CAM
# (owned by the CAM stage: strips, holders, layout, toolpaths, sheet files)

#: ``plan`` options that go to ``make_cam`` / ``export_cam`` (not to the geometry stages)
_CAM_OPTIONS = ("holder_profile", "machine", "cut_style", "holders", "plates", "clearance_mm",
                "origin", "dxf_r12")


def _write_holder_solids(cam, geo, folder, stages, step=None) -> tuple[list[str], dict | None]:
    """holders.step/.stl, assembly.glb and the assembly check (``export.solids``); ``step``:
    a ``_StepAhead`` already writing holders.step (waited for and moved here), None or one
    that did not start: written here."""
    if cam.holders is None or not cam.holders.parts:
        return [], None
    from springcam.export import solids

    t = cam.spring_profile.thickness_mm
    with stages.stage("cam: solids"):
        solids.write_holder_stl(cam.holders, folder / "holders.stl")
        solids.write_assembly_glb(cam.holders, geo.springs, folder / "assembly.glb",
                                  strip_thickness=t)
        if step is None or not step.wait_into(folder):
            solids.write_holder_step(cam.holders, folder / "holders.step")
    check = cam.assembly_check  # run by make_cam (refuses a plan that fails)
    if check is None:
        with stages.stage("cam: assembly check"):
            check = solids.assembly_check(cam.holders, geo.springs, strip_thickness=t).to_dict()
    return ["holders.step", "holders.stl", "assembly.glb"], check


@dataclass(frozen=True)
class SheetStats:
    """Per-sheet numbers for plan.json and the CLI."""

    sheet_id: str
    cut_length_mm: float
    engrave_length_mm: float
    travel_mm: float
    estimated_s: float  # laser-on length / speed + travel at the rapid rate (no acceleration)


@dataclass(frozen=True)
class CamResult:
    """Everything the CAM stage made: parts, sheets (layout), jobs (ordered toolpaths).

    cut_length_by_style : total strip cut length for each cut style, mm (the plan shows both)
    holders : ``cam.holders.Holders`` or None (no shape given / holders switched off)
    """

    parts: tuple
    sheets: tuple
    jobs: tuple
    stats: tuple[SheetStats, ...]
    cut_style: str
    cut_length_by_style: dict = field(hash=False, default_factory=dict)
    spring_profile: object = None
    holder_profile: object = None
    machine: object = None
    holders: object = None
    timings_s: dict = field(hash=False, default_factory=dict)
    springs: object = None  # the SpringSet the strips came from
    assembly_check: dict | None = field(hash=False, default=None)  # _assembly_checks
    notes: tuple[str, ...] = ()  # what CAM left out (a small part no plate could join)

    def part(self, part_id: str):
        for p in self.parts:
            if p.id == part_id:
                return p
        raise KeyError(part_id)


def _check_cam_options(cam_kw: dict) -> None:
    """Parse CAM options in place (cut style, holder profile, machine) so errors come early."""
    from springcam.cam.strips import CutStyle
    from springcam.params import DEFAULT_HOLDER_PROFILE

    if "cut_style" in cam_kw:
        cam_kw["cut_style"] = CutStyle.parse(cam_kw["cut_style"])
    if "clearance_mm" in cam_kw:
        from springcam.options import check

        check("clearance_mm", cam_kw["clearance_mm"])
    if cam_kw.get("holder_profile") is not None:
        cam_kw["holder_profile"] = _profile(cam_kw["holder_profile"], DEFAULT_HOLDER_PROFILE)
    cam_kw["machine"] = _machine(cam_kw.get("machine"))


def _profile(value, default):
    from springcam.params import Profile, load_profile

    if isinstance(value, Profile):
        return value
    return load_profile(value or default)


def _machine(value):
    from springcam.params import DEFAULT_MACHINE, Machine, load_machine

    if isinstance(value, Machine):
        return value
    return load_machine(value or DEFAULT_MACHINE)


def _estimate_s(job, machine) -> float:
    prof = job.profile
    t = job.length_mm("cut") / prof.cut.speed_mm_min + job.length_mm("engrave") / (
        prof.engrave.speed_mm_min)
    rapid = min(machine.settings[110], machine.settings[111])
    return 60.0 * (t + job.travel_mm / rapid)


def _assembly_checks(parts, hold, springs, sp, hp, *, webs_tested: bool = False) -> dict:
    """The checks every plan must pass before anything is written (issue 13); refuses
    (``LayoutError`` naming the part and the place) what it cannot repair.

    webs : every cut part keeps ≥ min web + kerf everywhere (holders were repaired by
           ``make_holders``: the thin webs were cut away and are listed here);
           ``webs_tested``: the strips' shapes are the polygons ``_check_cuttable`` (or
           the springs stage, for the same profile) tested already, and are not again
    overlap : strips and holders interpenetrate ≤ ``solids.ASSEMBLY_TOLERANCE_MM``
    connected : the contact graph (strip–notch, plate–plate slot) is one component
    stands : the centre of mass lies over the support polygon of what touches the table
    """
    from springcam.cam.structure import check_structure
    from springcam.cam.webs import web_radius
    from springcam.errors import LayoutError
    from springcam.export import solids

    narrowest, where = None, None
    for p in parts:
        if not (webs_tested and p.role == "spring"):
            _refuse_thin_web(p.id, p.shape, sp if p.role == "spring" else hp)
    if hold is None:
        return {"ok": True, "webs": {"ok": True, "parts": len(parts)}}
    for r in hold.repairs:
        if narrowest is None or r.width < narrowest:
            narrowest, where = r.width, r.piece_id
    t = sp.thickness_mm
    overlap = solids.assembly_check(hold, springs, strip_thickness=t)
    if not overlap.ok:
        w = overlap.worst
        raise LayoutError(
            f"parts {w.a} and {w.b} overlap {w.depth_mm:.2f} mm deep at "
            f"({w.at[0]:.1f}, {w.at[1]:.1f}, {w.at[2]:.1f}) (spring frame, mm), more than "
            f"{overlap.tolerance_mm:g} mm: they cannot be assembled; give other plate angles "
            "with --holders or more slices"
        )
    struct = check_structure(hold, springs, strip_thickness=t)
    if not struct.connected:
        loose = ", ".join(p for c in struct.components[1:] for p in c)
        raise LayoutError(
            f"the holders do not join every part into one structure: {loose} touch nothing "
            f"of {struct.components[0][0]}'s group; give plate angles that cross every spring "
            "with --holders"
        )
    if not struct.stands:
        from springcam.cam.structure import MIN_MARGIN_MM

        x, y, _ = struct.centre_of_mass
        where = (f"{-struct.margin_mm:.1f} mm outside" if struct.margin_mm < 0 else
                 f"only {struct.margin_mm:.1f} mm (< {MIN_MARGIN_MM:g} mm) inside the edge of")
        raise LayoutError(
            f"the assembly would tip over: its centre of mass ({x:.1f}, {y:.1f}) mm lies "
            f"{where} what touches the table ({', '.join(struct.support) or 'nothing'}); "
            "choose another axis with --axis"
        )
    min_web = max(sp.min_web_mm + sp.kerf_mm, hp.min_web_mm + hp.kerf_mm)
    return {
        "ok": True,
        "repairs": ([f"every plate got a flat foot {hold.foot_mm:.0f} mm high so that the "
                     "object stands"] if hold.feet == "all" else []) +
                   [f"{r.piece_id}: cut away a web {r.width:.3f} mm wide over {r.length:.1f} mm"
                    for r in hold.repairs],
        "webs": {"ok": True, "parts": len(parts), "min_web_mm": round(min_web, 4),
                 "radius_mm": round(web_radius(hp.min_web_mm, hp.kerf_mm), 4),
                 "repaired": [{"piece": r.piece_id, "width_mm": round(r.width, 4),
                               "length_mm": round(r.length, 3),
                               "at_mm": [round(r.at[0], 2), round(r.at[1], 2)]}
                              for r in hold.repairs],
                 "narrowest_repaired_mm": None if narrowest is None else round(narrowest, 4),
                 "narrowest_repaired_part": where},
        "overlap": overlap.to_dict(),
        "connected": {"ok": struct.connected, **{k: v for k, v in struct.to_dict().items()
                                                 if k in ("parts", "contacts", "components")}},
        "stands": {"ok": struct.stands, "feet": hold.feet, "foot_mm": round(hold.foot_mm, 3),
                   **{k: v for k, v in struct.to_dict().items()
                      if k in ("centre_of_mass_mm", "support_parts", "support_area_mm2",
                               "margin_mm")}},
        # the overlap figures where plan.json had them before
        "tolerance_mm": overlap.tolerance_mm,
        "worst": overlap.to_dict()["worst"],
        "pairs_checked": overlap.pairs_checked,
        "failures": [],
    }


def make_cam(springs, shape=None, *, spring_profile=None, holder_profile=None, machine=None,
             cut_style="strip", holders: bool = True, plates=None, clearance_mm: float = 0.2,
             model_height_mm: float | None = None, stages: Stages | None = None,
             on_holders=None) -> CamResult:
    """Sub-springs (and holders on ``shape``) → parts → sheets → jobs.

    springs : ``SpringSet``; shape : ``ConeShape`` the holders are cut from (None: strips
    only); spring_profile / holder_profile : ``Profile`` or name (they may differ, then the
    parts go on separate sheets; holder_profile defaults to spring_profile); machine :
    ``Machine`` or name; cut_style : ``CutStyle``
    or "strip" / "single". Raises ``LayoutError`` for a gap narrower than kerf + min web,
    a part too big for its sheet, or an assembly that fails a check of ``_assembly_checks``
    (thin web, overlap, loose part, tips over); the checks' figures are
    ``CamResult.assembly_check`` (plan.json ``assembly_check``). ``on_holders(holders)`` is
    called as soon as the holders are final (``plan`` starts holders.step there, beside the
    rest of CAM).
    """
    import numpy as np

    from springcam import tol
    from springcam.cam import layout, strips, toolpath
    from springcam.cam.engrave import notch_labels, text_in
    from springcam.cam.model import Part
    from springcam.params import DEFAULT_HOLDER_PROFILE, DEFAULT_SPRING_PROFILE

    stages = stages if stages is not None else Stages()
    t0 = dict(stages.timings_s)
    sp = _profile(spring_profile, DEFAULT_SPRING_PROFILE)
    hp = sp if holder_profile is None else _profile(holder_profile, DEFAULT_HOLDER_PROFILE)
    mach = _machine(machine)
    style = strips.CutStyle.parse(cut_style)
    if model_height_mm is None and shape is not None and hasattr(shape, "vertices"):
        zs = np.asarray(shape.vertices)[:, 2]
        model_height_mm = float(zs.max() - zs.min()) if len(zs) else None
    if model_height_mm is None and springs.sub_springs:
        z = np.concatenate([np.asarray(s.points)[:, 2] for s in springs.sub_springs])
        model_height_mm = float(z.max() - z.min()) if len(z) else None
    notes: list[str] = []
    with stages.stage("cam: strips"):
        if not (springs.accepted and springs.accepted_by == sp):  # else passed while winding
            _check_cuttable(springs, sp)
        hold = None
        if holders and shape is not None:
            hold = _standing_holders(shape, springs, sp, hp, clearance_mm, plates)
            loose = _loose_strips(hold, springs) if plates is None else ()
            if loose:
                # a small part no plate joins to the rest (a lobe the shape stage left
                # hanging by a thread): the object without it, rather than no plan
                note = (f"{', '.join(loose)} left out: no holder plate joins "
                        f"{'it' if len(loose) == 1 else 'them'} to the rest "
                        f"({_length_share(springs, loose):.1%} of the strip length; give "
                        "plate angles with --holders to keep it)")
                log.warning("%s", note)
                notes.append(note)
                springs = springs.without(loose)
                hold = _standing_holders(shape, springs, sp, hp, clearance_mm, plates)
        if on_holders is not None and hold is not None:
            on_holders(hold)
        contacts = hold.contact_points() if hold is not None else {}
        strip_parts = strips.make_strips(springs, style=style, contacts=contacts)
        by_style = strips.cut_lengths_by_style(springs, strip_parts, style)
    with stages.stage("cam: engrave"):
        holder_parts = []
        notches = {pc.id: pc.notches for pc in hold.pieces} if hold is not None else {}
        for p in hold.parts if hold is not None else ():
            text = text_in(p.shape, p.label or p.id) if not p.engrave else []
            text += notch_labels(p.shape, notches.get(p.id, ()))
            holder_parts.append(Part(id=p.id, kind=p.kind, role=p.role, shape=p.shape,
                                     cut_lines=p.cut_lines, engrave=tuple(p.engrave) + tuple(text),
                                     label=p.label or p.id))
    parts = tuple(strip_parts) + tuple(holder_parts)
    with stages.stage("cam: layout"):
        if sp.name == hp.name:
            sheets = layout.layout_sheets(parts, sp, model_height_mm=model_height_mm)
        else:
            sheets = layout.layout_sheets(strip_parts, sp, model_height_mm=model_height_mm)
            sheets += layout.layout_sheets(holder_parts, hp, model_height_mm=model_height_mm)
    with stages.stage("cam: toolpaths"):
        by_id = {p.id: p for p in parts}
        prof_of = {sp.name: sp, hp.name: hp}
        jobs = tuple(toolpath.make_job(s, by_id, prof_of[s.profile]) for s in sheets)
    if tol.STRICT:  # self-checks of our own invariants (the test suite switches them on)
        problems = [x for s in sheets for x in layout.check_sheet(s, by_id, prof_of[s.profile])]
        problems += [x for j in jobs for x in toolpath.check_order(j)]
        if problems:
            raise AssertionError("CAM self-check failed: " + "; ".join(problems[:5]))
    stats = tuple(
        SheetStats(j.sheet.id, round(j.length_mm("cut"), 3), round(j.length_mm("engrave"), 3),
                   round(j.travel_mm, 3), round(_estimate_s(j, mach), 2))
        for j in jobs
    )
    with stages.stage("cam: assembly check"):
        # a strip cut as its strip polygon had that polygon's webs tested above, or while
        # it was wound (the same test on the same polygon: fandisk 0.45 s)
        check = _assembly_checks(parts, hold, springs, sp, hp,
                                 webs_tested=style is strips.CutStyle.STRIP)
    timings = {k: v for k, v in stages.timings_s.items() if k.startswith("cam") and
               v != t0.get(k)}
    return CamResult(parts=parts, sheets=sheets, jobs=jobs, stats=stats, cut_style=style.value,
                     cut_length_by_style=by_style, spring_profile=sp, holder_profile=hp,
                     machine=mach, holders=hold, timings_s=timings, springs=springs,
                     assembly_check=check, notes=tuple(notes))


#: a part the holders leave apart is left out of the plan (with a note) when its strips are
#: at most this share of the strip length; a bigger one is an error naming it
LOOSE_MAX_SHARE = 0.05


def _standing_holders(shape, springs, sp, hp, clearance_mm, plates):
    """``make_holders``; when the assembly would tip over, every plate on a flat foot (a
    wider stance), as low as helps: the foot heights ``FOOT_HEIGHTS`` are judged on
    ``holders.footed`` stand-ins of the plates first, and only those that may stand are
    built (each build is 1-2 s of thin-web repair)."""
    from springcam.cam import holders as holders_mod
    from springcam.cam.structure import check_structure

    def stands(h) -> bool:
        return check_structure(h, springs, strip_thickness=sp.thickness_mm).stands

    hold = holders_mod.make_holders(shape, springs, spring_profile=sp, holder_profile=hp,
                                    clearance_mm=clearance_mm, plates=plates)
    if stands(hold):
        return hold
    heights = [k * hp.thickness_mm for k in FOOT_HEIGHTS]
    likely = [h for h in heights if stands(holders_mod.footed(
        hold, shape, springs, strip_thickness=sp.thickness_mm, foot_mm=h))]
    # from the lowest foot that may stand up (the stand-in misses the notches and webs);
    # the highest alone when none may: a lower one stands less
    for h in heights[heights.index(likely[0]):] if likely else heights[-1:]:
        wide = holders_mod.make_holders(
            shape, springs, spring_profile=sp, holder_profile=hp,
            clearance_mm=clearance_mm, plates=plates, feet="all", foot_mm=h)
        if stands(wide):
            log.warning("the assembly would tip over on its plates' bottoms; every "
                        "plate gets a flat foot %.0f mm high", h)
            return wide
    return hold


#: the flat feet ``_standing_holders`` tries, in plate thicknesses above a section's bottom
FOOT_HEIGHTS = (2.0, 5.0, 10.0, 20.0)


def _length_share(springs, ids) -> float:
    ids = set(ids)
    total = sum(s.length_mm for s in springs.sub_springs)
    return sum(s.length_mm for s in springs.sub_springs if s.id in ids) / (total or 1.0)


def _loose_strips(hold, springs) -> tuple[str, ...]:
    """Sub-springs the holders leave apart from the largest group when they are a small
    share of the strips (``LOOSE_MAX_SHARE``); () when all join (or the loose ones are too
    big to leave out: the assembly check then names them)."""
    if hold is None or not hold.parts:
        return ()
    ids = [s.id for s in springs.sub_springs]
    groups = hold.groups(ids)
    if len(groups) <= 1:
        return ()
    main = set(max(groups, key=lambda g: _length_share(springs, g)))
    loose = tuple(i for i in ids if i not in main)
    if not loose or len(loose) == len(ids) or _length_share(springs, loose) > LOOSE_MAX_SHARE:
        return ()
    return loose


def export_cam(cam: CamResult, folder, *, origin=(0.0, 0.0), dxf_r12: bool = False,
               formats=("svg", "dxf", "gcode"), guide: bool = True,
               stages: Stages | None = None, rendered: dict | None = None,
               estimates: dict | None = None) -> dict:
    """Write ``folder/sheets/<sheet>.{svg,dxf,gcode}`` (and ``assembly.pdf``) atomically.

    rendered : ``render_cam``'s texts of these options and formats (default: rendered here)
    estimates : ``sheet_estimates`` of them (default: each sheet's G-code simulated here)

    Returns {"files": [...], "sheets": {sheet id: {"files", "gcode_lines", "gcode_bytes"}}}.
    """

    from springcam.export.sheets import write_sheet_files

    stages = stages if stages is not None else Stages()
    with stages.stage("cam: export"):
        if rendered is None:
            rendered = render_cam(cam, origin=origin, dxf_r12=dxf_r12, formats=formats)
        files_by_sheet = write_sheet_files(rendered, folder)
    if estimates is None:
        with stages.stage("cam: time estimate"):  # GRBL planner time of the written files
            estimates = sheet_estimates(cam, rendered=rendered)
    info = {}
    for sid, texts in rendered.items():
        g = texts.get("gcode")
        info[sid] = {
            "files": files_by_sheet.get(sid, []),
            "gcode_lines": None if g is None else g.count("\n"),
            "gcode_bytes": None if g is None else len(g.encode()),
            **estimates.get(sid, {}),
        }
    files = [f for fs in files_by_sheet.values() for f in fs]
    if guide:
        with stages.stage("cam: guide"):
            files.append(write_guide(cam, info, folder))
    return {"files": files, "sheets": info}


def render_cam(cam: CamResult, *, origin=(0.0, 0.0), dxf_r12: bool = False,
               formats=("svg", "dxf", "gcode")) -> dict:
    """{sheet id: {fmt: text}}: every sheet's job files as ``export_cam`` writes them."""
    from springcam.export.sheets import ExportOptions, render_sheets

    opts = ExportOptions(machine=cam.machine, origin=tuple(map(float, origin)), dxf_r12=dxf_r12)
    return render_sheets(cam.jobs, opts, formats)


def _gcode_estimate(gcode: str, machine) -> dict:
    """plan.json's time of one sheet's G-code: the GRBL planner's, or the serial line's
    when that is slower (the time a user sees)."""
    from springcam.machine import planner

    sim = planner.simulate(gcode.splitlines(), machine)
    return {"estimated_s": round(float(sim.expected_s), 2), "full_stops": int(sim.full_stops),
            "time_limited_by": "serial line" if sim.serial_s > sim.time_s else "planner"}


def sheet_estimates(cam: CamResult, *, origin=(0.0, 0.0), dxf_r12: bool = False,
                    rendered: dict | None = None) -> dict:
    """{sheet id: {"estimated_s", …}} of the G-code ``export_cam`` writes with these options
    (``rendered`` by ``render_cam``, or rendered here, not written): what plan.json and the
    guide show."""
    if rendered is None:
        rendered = render_cam(cam, origin=origin, dxf_r12=dxf_r12, formats=("gcode",))
    return {sid: _gcode_estimate(texts["gcode"], cam.machine)
            for sid, texts in rendered.items() if "gcode" in texts}


def write_guide(cam: CamResult, sheets_info: dict, folder) -> str:
    """``folder/assembly.pdf`` (atomically), showing the sheet times of ``sheets_info`` (the
    ``"sheets"`` of ``export_cam``: the same times as plan.json); returns its name."""
    from pathlib import Path

    from springcam.export.files import atomic_write_bytes
    from springcam.export.guide import assembly_pdf

    atomic_write_bytes(Path(folder) / "assembly.pdf", assembly_pdf(_timed_cam(cam, sheets_info)))
    return "assembly.pdf"


def _timed_cam(cam: CamResult, sheets_info: dict) -> CamResult:
    """``cam`` whose sheet stats carry the times of ``sheets_info`` (where it has one)."""
    from dataclasses import replace

    timed = tuple(
        replace(st, estimated_s=sheets_info[st.sheet_id]["estimated_s"])
        if "estimated_s" in sheets_info.get(st.sheet_id, {}) else st
        for st in cam.stats
    )  # fmt: skip
    return replace(cam, stats=timed)


def cam_summary(cam: CamResult, exported: dict | None = None) -> dict:
    """plan.json sections of the CAM stage: ``parts``, ``sheets``, ``cam`` (``export.report``)."""
    from springcam.export import report

    out = {
        "parts": report.parts_section(cam),
        "sheets": report.sheets_section(cam, exported),
        "cam": report.cam_section(cam),
    }
    if cam.holders is not None:  # the holder structure: plates, centre, joints, repairs
        out["holders"] = cam.holders.to_dict()
    if cam.assembly_check is not None:
        out["assembly_check"] = cam.assembly_check
    return out


# ----------------------------------------------------------------------------- shape optimisation
# (owned by the shape stage)




def optimize(analysis, *, optimizer: str = OPTIMIZERS[0], a_min: float = 0.2,
             w_prox: float = 1.0, w_smooth: float = 0.1, w_sim: float = 1.0,
             max_iter: int = 300, max_seconds: float = 600.0, grid_mm: float | None = None,
             blend: float | None = None, slope_pads: tuple | None = None,
             stages: Stages | None = None, refuse=None, measure: bool = True,
             other: bool = True):
    """Shape optimisation of an ``Analysis`` onto stacked generalized cones → ``ConeShape``.

    optimizer : "projection" (default; ``geometry.projection``: distance fields projected
        onto nested slices, ``grid_mm`` / ``blend`` its field spacing and fill weight,
        ``slope_pads`` the pads it tries in turn, default ``projection.SLOPE_PADS``) or
        "ipopt" (the paper's formulation, ``geometry.shape_opt``; ``w_*``, ``max_iter``,
        ``max_seconds``). Whichever runs first, a result that fails its check is handed to the other
        (the projection first with twice its slope pad): every such fallback is named in
        ``shape.fallbacks`` and logged as a warning. Both results are verified, not trusted.
    The result carries ``fidelity`` (two-sided surface distance to the input, the same for
    both optimisers); ``refuse(vertices, layered)`` is the plan's sheet test, called on the
    projection's first derived mesh before its check and on an IPOPT shape before its
    fidelity (a shape planned again lower is neither checked further nor measured);
    ``measure=False`` leaves the fidelity and the projection's deviations to ``measured``
    (the plan measures them beside the springs); ``other=False`` never hands a failed
    result to the other optimiser (an axis review's shapes: IPOPT may take minutes). Raises the first optimiser's ``SolverError``/``GeometryError`` (one
    line, with what to try) when neither gives a verified shape.
    """
    import dataclasses

    from springcam.errors import GeometryError, InputError, SolverError
    from springcam.geometry import projection
    from springcam.geometry.shape_opt import optimize_shape
    from springcam.options import check_all

    if optimizer not in OPTIMIZERS:
        raise InputError(f"unknown optimizer {optimizer!r}; choose one of {', '.join(OPTIMIZERS)}")
    grid_mm = projection.GRID_MM if grid_mm is None else grid_mm
    blend = projection.BLEND if blend is None else blend
    check_all(w_prox=w_prox, w_smooth=w_smooth, w_sim=w_sim, a_min=a_min, max_iter=max_iter,
              max_seconds=max_seconds, grid_mm=grid_mm, blend=blend)
    stages = stages if stages is not None else Stages()
    layered, seg = analysis.layered, analysis.segmentation
    surface = (analysis.frame.to_spring(analysis.input.vertices), analysis.input.faces)
    fallbacks: list[str] = []

    def run_ipopt():
        return optimize_shape(layered, seg, a_min=float(a_min), w_prox=float(w_prox),
                              w_smooth=float(w_smooth), w_sim=float(w_sim),
                              max_iter=int(max_iter), max_seconds=float(max_seconds),
                              stages=stages)

    def run_projection():
        # the projection tries its own slope pads in turn (projection.SLOPE_PADS); when none
        # verifies, twice the largest is the fallback
        first = None
        own = tuple(slope_pads) if slope_pads is not None else projection.SLOPE_PADS
        for pads in (own, 2 * projection.SLOPE_PAD):
            try:
                return projection.project_shape(layered, seg, a_min=float(a_min),
                                                grid_mm=float(grid_mm), blend=float(blend),
                                                slope_pad=pads, stages=stages,
                                                input_mesh=surface, refuse=refuse,
                                                measure=False)
            except SolverError as exc:
                first = first or exc
                if pads == own:
                    fallbacks.append(f"projection with slope pads up to {max(own):g} "
                                     f"failed ({exc}); pad {2 * projection.SLOPE_PAD:g}")
                    log.warning("fallback: %s", fallbacks[-1])
        raise first

    runs = {"ipopt": run_ipopt, "projection": run_projection}
    second = next(name for name in OPTIMIZERS if name != optimizer)
    try:
        shape = runs[optimizer]()
    except (SolverError, GeometryError) as exc:
        if not other:
            raise
        fallbacks.append(f"{optimizer} failed ({exc}); {second} instead")
        log.warning("fallback: %s", fallbacks[-1])
        try:
            shape = runs[second]()
        except (SolverError, GeometryError):
            raise exc from None
    if refuse is not None and shape.optimizer != "projection":  # the projection asked already
        refuse(shape.vertices, shape.layered)
    shape = dataclasses.replace(shape, fallbacks=tuple(fallbacks) + tuple(shape.fallbacks))
    if not measure:
        return shape
    with stages.stage("shape: fidelity"):
        return measured(shape, analysis)


def measured(shape, analysis):
    """``shape`` with its fidelity to the analysis's input (and, for a projected shape,
    each derived vertex's distance to the input surface, measured in the same search)."""
    import dataclasses

    from springcam.geometry import projection
    from springcam.geometry.fidelity import fidelity_and_deviation

    surface = (analysis.frame.to_spring(analysis.input.vertices), analysis.input.faces)
    projected = shape.optimizer == "projection"  # IPOPT's deviations are its own moves
    fid, dist = fidelity_and_deviation(surface[0], surface[1], shape.vertices,
                                       shape.layered.faces,
                                       points=shape.vertices if projected else None)
    if projected:
        shape = projection.with_deviation(shape, dist)
    return dataclasses.replace(shape, fidelity=fid)
