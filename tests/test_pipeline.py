"""The pipeline's fallbacks along a searched axis (layering tilt, runner-up axes)."""

import dataclasses

import numpy as np
import pytest

from springcam import pipeline
from springcam.errors import GeometryError, SolverError
from springcam.geometry import layering


def _angle_deg(a, b):
    a, b = np.asarray(a, float), np.asarray(b, float)
    return float(np.degrees(np.arccos(np.clip(abs(a @ b) / np.linalg.norm(a) / np.linalg.norm(b), -1, 1))))


def test_tilt_is_a_small_rotation():
    for axis in ((0, 0, 1), (1, 0, 0), (0.3, -0.4, 0.866)):
        t = pipeline._tilt(axis)
        assert np.linalg.norm(t) == pytest.approx(1.0)
        assert _angle_deg(axis, t) == pytest.approx(pipeline.LAYERING_TILT_DEG, abs=1e-6)


def test_layering_failure_tilts_a_searched_axis_then_tries_the_runner_ups(shape_file, monkeypatch):
    real = layering.layer_mesh
    calls = []

    def flaky(vertices, faces, **kw):
        calls.append(1)
        if len(calls) <= 2:  # the searched axis and its tilt fail
            raise GeometryError("layering failed: a triangle has a 0.5° angle")
        return real(vertices, faces, **kw)

    monkeypatch.setattr(layering, "layer_mesh", flaky)
    path = shape_file("cone")
    searched = pipeline.analyze(path, cones=2, slices=12, face_budget=3000)
    assert len(calls) == 3
    # runner-up 1 of the original search is what was used, and it is no runner-up any more
    calls.clear()
    monkeypatch.setattr(layering, "layer_mesh", real)
    plain = pipeline.analyze(path, cones=2, slices=12, face_budget=3000)
    first_runner_up = plain.axis_choice.runner_ups[0].axis
    assert _angle_deg(searched.frame.axis, first_runner_up) < 1e-6
    assert len(searched.axis_choice.runner_ups) == len(plain.axis_choice.runner_ups) - 1


def test_layering_failure_along_a_given_axis_is_final(shape_file, monkeypatch):
    def broken(vertices, faces, **kw):
        raise GeometryError("layering failed: a triangle has a 0.5° angle")

    monkeypatch.setattr(layering, "layer_mesh", broken)
    with pytest.raises(GeometryError, match="0.5°"):
        pipeline.analyze(shape_file("cone"), axis="z", slices=12, face_budget=3000)


def test_axis_fallback_tries_runner_ups_and_reports_the_first_error(shape_file):
    analysis = pipeline.analyze(shape_file("cone"), cones=2, slices=12, face_budget=3000)
    seen = []

    def fails_first(an):
        seen.append(np.array(an.frame.axis))
        if len(seen) == 1:
            raise SolverError("no feasible shape")
        return "shape"

    kw = dict(cones=2, slices=12, face_budget=3000, min_feature_mm=0)  # no filter retry
    an, result = pipeline.with_axis_fallback(analysis, fails_first, analyze_kw=kw,
                                             stages=pipeline.Stages())
    assert result == "shape" and len(seen) == 2
    assert _angle_deg(seen[1], analysis.axis_choice.runner_ups[0].axis) < 1e-6

    def always_fails(an):
        raise SolverError("no feasible shape")

    with pytest.raises(SolverError, match="also tried along the runner-up axes"):
        pipeline.with_axis_fallback(analysis, always_fails, analyze_kw=kw,
                                    stages=pipeline.Stages())


def test_a_failing_shape_is_tried_without_its_thin_parts_first(box_with_tail, monkeypatch):
    """Before any runner-up axis, the same axis is tried with the minimum-feature filter."""
    from springcam.geometry import axis as axis_mod

    # the axis found with 3 refined seeds: along the one found with 5, the filtered box does
    # not layer (a 0° triangle; the next test has that fall-through)
    monkeypatch.setattr(axis_mod, "REFINED", 3)
    src = box_with_tail
    kw = dict(cones=2, slices=12, face_budget=3000)
    analysis = pipeline.analyze(src, **kw)
    assert analysis.features is None  # layered as it is at first
    seen = []

    def fails_with_tail(an):
        seen.append(an)
        if an.features is None or not an.features.applied:
            raise SolverError("no feasible shape")
        return "shape"

    an, result = pipeline.with_axis_fallback(analysis, fails_with_tail, analyze_kw=kw,
                                             stages=pipeline.Stages(), feature_mm=3.0)
    assert result == "shape" and len(seen) == 2
    assert an.features.applied and an.features.size_mm == 3.0
    assert _angle_deg(an.frame.axis, analysis.frame.axis) < 1e-6  # same axis
    assert an.axis_choice is analysis.axis_choice  # the runner-ups are still there

    def always_fails(an):
        raise SolverError("no feasible shape")

    with pytest.raises(SolverError, match="also tried without thin parts and along the runner"):
        pipeline.with_axis_fallback(analysis, always_fails, analyze_kw=kw,
                                    stages=pipeline.Stages(), attempts=2)
    # --min-feature 0 means never
    seen.clear()
    with pytest.raises(SolverError):
        pipeline.with_axis_fallback(analysis, fails_with_tail,
                                    analyze_kw=dict(kw, min_feature_mm=0),
                                    stages=pipeline.Stages(), attempts=1)
    assert len(seen) == 1


def test_a_filtered_mesh_that_does_not_layer_falls_through_to_the_runner_ups(box_with_tail):
    """When the mesh without its thin parts cannot be layered along the same axis (or a
    runner-up cannot), the next runner-up is tried instead of the layering error ending
    the plan; when none layers, the first error is raised saying what else was tried."""
    kw = dict(cones=2, slices=12, face_budget=3000)
    analysis = pipeline.analyze(box_with_tail, **kw)
    runner_ups = [tuple(float(x) for x in c.axis) for c in analysis.axis_choice.runner_ups]
    asked = []
    same = tuple(float(x) for x in analysis.frame.axis)

    def analyze_fn(src, *, stages=None, min_feature_mm=None, **options):
        asked.append(options)
        if options["axis"] in (same, runner_ups[0]):
            raise GeometryError("layering failed: a triangle has a 0.00° angle")
        return pipeline.analyze(src, min_feature_mm=min_feature_mm, **options)

    def fails_first(an):
        if an is analysis:
            raise SolverError("no feasible shape")
        return "shape"

    an, result = pipeline.with_axis_fallback(
        analysis, fails_first, analyze_kw=kw, stages=pipeline.Stages(), feature_mm=3.0,
        analyze_fn=analyze_fn, attempts=3)
    assert result == "shape"
    assert [o["axis"] for o in asked] == [same, runner_ups[0], runner_ups[1]]
    assert _angle_deg(an.frame.axis, runner_ups[1]) < 1e-6

    def never(an):
        raise SolverError("no feasible shape")

    with pytest.raises(SolverError, match="also tried along the runner-up axes"):
        pipeline.with_axis_fallback(analysis, never, analyze_kw=kw, stages=pipeline.Stages(),
                                    feature_mm=3.0, analyze_fn=analyze_fn, attempts=2)


def test_a_failing_seam_is_turned_before_the_axis_is_given_up(shape_file, monkeypatch):
    """The packability proof fails at the asked seam: the plan turns it by 90° steps."""
    from springcam.geometry import springs as springs_mod

    real = springs_mod.verify_springs
    angles = []
    real_make = springs_mod.make_springs

    def recording_make(shape, params, *, start_angle_deg=0.0, **kw):
        angles.append(start_angle_deg)
        return real_make(shape, params, start_angle_deg=start_angle_deg, **kw)

    def fails_first(spring_set, **kw):
        if len(angles) == 1:
            raise GeometryError("sub-spring S1.1 is not packable: its flat strip crosses itself")
        return real(spring_set, **kw)

    monkeypatch.setattr(springs_mod, "make_springs", recording_make)
    monkeypatch.setattr(springs_mod, "verify_springs", fails_first)
    geo = pipeline.plan_geometry(shape_file("cone"), axis="z", slices=12, face_budget=3000,
                                 start_angle_deg=30.0)
    assert angles == [30.0, 120.0]
    assert geo.start_angle_deg == 120.0 and geo.report.ok


@pytest.mark.slow
def test_springs_that_do_not_pack_on_a_tight_projection_get_the_largest_pad(shape_file,
                                                                           monkeypatch):
    """A projection at a slope pad below projection.SLOPE_PAD whose springs fail at
    TIGHT_SEAMS seams is projected again at SLOPE_PAD (every seam) before the axis changes,
    and the plan says so."""
    from springcam.geometry import projection
    from springcam.geometry import springs as springs_mod

    real_make, real_verify = springs_mod.make_springs, springs_mod.verify_springs
    tried = []

    def recording_make(shape, params, *, start_angle_deg=0.0, **kw):
        tried.append((shape.slope_pad, start_angle_deg))
        return real_make(shape, params, start_angle_deg=start_angle_deg, **kw)

    def tight_fails(spring_set, **kw):
        if tried[-1][0] < projection.SLOPE_PAD:
            raise GeometryError("sub-spring S1.1 is not packable: windings 0.1 mm apart")
        return real_verify(spring_set, **kw)

    monkeypatch.setattr(springs_mod, "make_springs", recording_make)
    monkeypatch.setattr(springs_mod, "verify_springs", tight_fails)
    geo = pipeline.plan_geometry(shape_file("cone"), axis="z", slices=12, face_budget=3000)
    small = [pad for pad, _ in tried if pad < projection.SLOPE_PAD]
    assert len(small) == pipeline.TIGHT_SEAMS  # the cone verified at a small pad first
    assert tried[len(small)] == (projection.SLOPE_PAD, 0.0)
    assert geo.shape.slope_pad == projection.SLOPE_PAD and geo.report.ok
    assert any("slope pad" in f for f in geo.shape.fallbacks)


def test_a_layout_cam_would_refuse_is_rewound_before_cam(shape_file, monkeypatch):
    """CAM's kerf + web test runs inside the springs stage's own tries: the spring it refuses
    is wound again (next phase), without turning the seam for every spring."""
    from springcam.cam import kerf
    from springcam.errors import LayoutError

    calls = []
    real = kerf.check_strip_gap

    def refuses_first(part_id, strip, profile, **kw):
        calls.append(part_id)
        if len(calls) == 1:
            raise LayoutError(f"part {part_id}: gap between windings is 0.59 mm")
        return real(part_id, strip, profile, **kw)

    monkeypatch.setattr(kerf, "check_strip_gap", refuses_first)
    # the count lives in this process: the test of a long strip stays here, not beside
    from springcam.geometry import springs as springs_mod

    monkeypatch.setattr(springs_mod, "ACCEPT_BESIDE_POINTS", 10**9)
    geo = pipeline.plan_geometry(shape_file("cone"), axis="z", slices=12, face_budget=3000)
    assert geo.start_angle_deg == 0.0 and geo.report.ok
    assert len(calls) >= 2 and not any("seam" in f for f in geo.shape.fallbacks)


def test_a_strip_pinched_thinner_than_a_web_is_refused_before_cam():
    """A strip the gap test passes can still pinch its own material (a bend sharper than d):
    the geometry attempts run the web test CAM's assembly check runs, so the seam can turn
    (cheburashka at 400k faces failed in CAM with a 0.447 mm web in S7.1)."""
    from shapely.geometry import box

    from springcam.errors import LayoutError
    from springcam.params import DEFAULT_SPRING_PROFILE

    prof = pipeline._profile(None, DEFAULT_SPRING_PROFILE)
    neck = box(0, 0, 10, 2).union(box(10, 0.8, 12, 1.2)).union(box(12, 0, 22, 2))  # 0.4 mm
    with pytest.raises(LayoutError, match=r"part S1\.1: a web 0\.4"):
        pipeline._refuse_thin_web("S1.1", neck, prof)
    pipeline._refuse_thin_web("S1.1", box(0, 0, 22, 2), prof)  # 2 mm everywhere: fine


# ----------------------------------------------------------------------------- working copy


def _subdivided(meshes_dir, name):
    """The shared mesh subdivided (same shape) past 2× the working budget, as an input."""
    import trimesh

    from springcam.geometry import intake
    from springcam.geometry.model import InputMesh

    m = intake.load_mesh(meshes_dir / f"{name}.obj", largest_body=True)
    t = trimesh.Trimesh(np.array(m.vertices), np.array(m.faces), process=False)
    while len(t.faces) < 2 * intake.WORKING_FACES:
        t = t.subdivide()
    return InputMesh(t.vertices, t.faces, source=name)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["spot", "suzanne", "stanford-bunny"])
def test_working_copy_axis_agrees_with_the_full_mesh(meshes_dir, monkeypatch, name):
    """The axis searched on the 40k-face working copy of a big input is the one searched
    on every face of it, and the one searched on the mesh itself: within a few degrees,
    with the same part count (issue 15; the bunny's search refined other seeds on its
    subdivision before ``axis.REFINED`` was raised: 5 vs 8 parts, 35.7° apart)."""
    from springcam.geometry import axis as axis_mod
    from springcam.geometry import intake

    big = _subdivided(meshes_dir, name)
    work = intake.working_copy(big).work
    assert len(work.faces) <= intake.WORKING_FACES < len(big.faces)
    from_work = axis_mod.search_axis(work).best
    monkeypatch.setattr(axis_mod, "SCORING_FACES", 10**9)  # really every face
    from_full = axis_mod.search_axis(big).best
    monkeypatch.undo()
    from_mesh = axis_mod.search_axis(pipeline.load(
        meshes_dir / f"{name}.obj", largest_body=name == "suzanne").work).best
    for other in (from_full, from_mesh):
        cos = abs(float(np.dot(from_work.axis, other.axis)))
        assert np.degrees(np.arccos(min(cos, 1.0))) < 3.0
        assert from_work.parts == other.parts  # suzanne: 8 vs 9 at decimation agg 7


@pytest.mark.slow
@pytest.mark.parametrize("name", ["fandisk", "cheburashka", "cow"])
def test_working_copy_agrees_with_the_full_mesh(meshes_dir, monkeypatch, name):
    """Axis and segmentation from the decimated working copy match the full mesh's.

    The shared mesh is subdivided (same shape) past 2× the working budget; "full" analyses
    every face of that (the full mesh is its own working copy, scored undecimated). The
    axes agree within a few degrees with the same part count, and along one axis the
    layers and the segmentation are the same.
    """
    from springcam.geometry import axis as axis_mod
    from springcam.geometry import intake
    from springcam.geometry.model import InputMesh

    sub = _subdivided(meshes_dir, name)
    full = InputMesh(sub.vertices, sub.faces, source=name, working=sub)  # no decimation
    big = intake.working_copy(sub)
    assert len(big.work.faces) <= intake.WORKING_FACES < len(big.faces)

    a_work = pipeline.analyze(big)
    assert a_work.working_faces == len(big.work.faces)
    monkeypatch.setattr(axis_mod, "SCORING_FACES", 10**9)
    choice_full = axis_mod.search_axis(full)
    cos = abs(float(np.dot(a_work.axis, choice_full.best.axis)))
    assert np.degrees(np.arccos(min(cos, 1.0))) < 3.0
    assert a_work.axis_choice.best.parts == choice_full.best.parts

    along = tuple(float(c) for c in a_work.axis)
    try:
        a_full = pipeline.analyze(full, axis=along)
    except GeometryError:  # the remesh of all faces can hit a plane coincidence (a sliver)
        along = tuple(float(c) for c in pipeline._tilt(a_work.axis))  # that analyze tilts off
        a_full = pipeline.analyze(full, axis=along)
        a_work = pipeline.analyze(big, axis=along)
    sw, sf = a_work.segmentation, a_full.segmentation
    assert sw.parts_lower_bound == sf.parts_lower_bound
    # the part count is what a user sees and pays for; a tiny loop near a plane can split
    # a branch, or move a switch, without adding a part (cheburashka lying: 8 vs 10
    # branches and 3 vs 2 switches, 11 parts both)
    assert abs(len(sw.branches) - len(sf.branches)) <= 2
    assert abs(a_work.layered.n_layers - a_full.layered.n_layers) <= 1  # cow: 67 vs 68
    assert abs(sw.switches - sf.switches) <= 1
    assert abs(sw.mismatch - sf.mismatch) < 0.01


def test_a_part_too_big_for_the_sheet_at_the_default_height_is_planned_lower(monkeypatch):
    """No --height: the object is planned again (same mesh, same axis) at the height the
    sheet allows, and the note says so. A height the user gave is kept: the error stands."""
    import dataclasses

    from springcam.errors import PartTooBigError

    calls, made = [], []

    @dataclasses.dataclass(frozen=True)
    class Shape:
        fallbacks: tuple = ()

    @dataclasses.dataclass(frozen=True)
    class Analysis:
        input: str = "mesh"
        axis: tuple = (0.0, 0.6, 0.8)
        height_mm: float = 200.0

    @dataclasses.dataclass(frozen=True)
    class Geo:
        height: float
        springs: object = None
        params: object = dataclasses.field(default_factory=lambda: type("P", (), {"profile": None}))
        analysis: Analysis = Analysis()
        shape: Shape = Shape()
        notes: tuple = ()

    def fake_geometry(path, *, stages=None, **options):
        assert path == "mesh"  # the loaded mesh again, not the file
        calls.append(options)
        return Geo(options["height_mm"])

    def fake_cam(springs, shape, **kw):
        made.append(kw)
        if len(made) == 1:
            raise PartTooBigError("part S1.1 is 354.6 × 374.7 mm and does not fit; try", 0.75)
        return "cam"

    monkeypatch.setattr(pipeline, "plan_geometry", fake_geometry)
    monkeypatch.setattr(pipeline, "make_cam", fake_cam)
    geo, cam = pipeline._fitted_cam(Geo(200.0), {"cones": 4}, {}, pipeline.Stages())
    assert cam == "cam"
    assert calls == [{"cones": 4, "height_mm": 150.0, "axis": (0.0, 0.6, 0.8)}]
    assert geo.height == 150.0
    assert geo.notes[0].startswith("height 150 mm instead of 200 mm: part S1.1")
    made.clear()
    with pytest.raises(PartTooBigError):
        pipeline._fitted_cam(Geo(120.0), {"height_mm": 120.0}, {}, pipeline.Stages())


def test_a_layer_wider_than_the_sheet_lowers_the_default_height_before_the_springs(
        shape_file, monkeypatch):
    """On a sheet too small for the cone at 200 mm, the shape's widest layer is measured
    on its first derived mesh (before that is checked, before any spring is wound), and the
    cone is planned again as high as fits: every layer of the result fits the sheet, the
    note says so. A height given is kept."""
    import dataclasses

    from shapely import MultiPoint

    from springcam.cam.layout import fit_scale
    from springcam.geometry import projection
    from springcam.geometry import springs as springs_mod

    real = pipeline._profile

    def small_sheet(value, default):
        return dataclasses.replace(real(value, default), sheet_mm=(190.0, 180.0))

    wound = []
    real_make = springs_mod.make_springs

    def counting(shape, *a, **kw):
        wound.append(float(np.ptp(np.asarray(shape.vertices)[:, 2])))
        return real_make(shape, *a, **kw)

    checked = []
    real_check = projection.check_projection

    def checking(shape, *a, **kw):
        checked.append(float(np.ptp(np.asarray(shape.vertices)[:, 2])))
        return real_check(shape, *a, **kw)

    monkeypatch.setattr(pipeline, "_profile", small_sheet)
    monkeypatch.setattr(springs_mod, "make_springs", counting)
    monkeypatch.setattr(projection, "check_projection", checking)
    path = shape_file("cone")
    geo = pipeline.plan_geometry(path, cones=2)
    prof = small_sheet(None, "plywood-3mm")
    assert geo.analysis.height_mm < 200.0
    assert geo.notes[0].startswith(f"height {geo.analysis.height_mm:.0f} mm instead of 200 mm")
    assert not any("instead of" in f for f in geo.shape.fallbacks)  # a choice, not a retry
    lay, v = geo.shape.layered, np.asarray(geo.shape.vertices)
    hulls = [MultiPoint(v[np.unique(lay.faces[lay.face_layer == k])][:, :2]).convex_hull
             for k in range(lay.n_layers)]
    assert fit_scale(hulls, prof) == 1.0
    assert max(wound) < 200.0  # no spring was wound at the height that did not fit
    assert checked and max(checked) < 200.0  # the shape too wide was not even checked
    kept = pipeline.plan_geometry(path, cones=2, height_mm=200.0)
    assert kept.analysis.height_mm == 200.0
    assert kept.notes == ()


def test_the_plan_measures_its_shape_while_the_springs_are_wound(shape_file):
    """The plan's shape is measured by a worker beside the springs (``optimize`` with
    ``measure=False``, then ``measured``): its fidelity and the projection's per-vertex
    deviations are those that ``measured`` gives the same shape, not left at 0."""
    import dataclasses

    from springcam.geometry.fidelity import surface_to_surface

    geo = pipeline.plan_geometry(shape_file("cone"), cones=2)
    shape = geo.shape
    assert shape.optimizer == "projection" and shape.fidelity is not None
    bare = dataclasses.replace(shape, fidelity=None, displacement=np.zeros(len(shape.vertices)))
    again = pipeline.measured(bare, geo.analysis)
    assert again.fidelity == shape.fidelity
    assert np.array_equal(again.displacement, shape.displacement)
    an = geo.analysis
    surface = an.frame.to_spring(an.input.vertices), an.input.faces
    assert np.allclose(shape.displacement, surface_to_surface(shape.vertices, *surface))
    assert shape.surface_max_mm == pytest.approx(float(np.max(shape.displacement)))
    assert shape.surface_max_mm > 0


def test_a_remesh_with_a_degenerate_triangle_ends(box_with_tail, monkeypatch):
    """Along this axis the box without its tail remeshes to a 0° triangle (with its flat
    faces' edges as short as its walls', ``FLAT_STRETCH`` 1). The smoothing's undo loop
    moved that triangle's vertices back for ever (it was bad where it was); now the
    layering ends with its one-line error, and ``with_axis_fallback`` moves on."""
    monkeypatch.setattr(layering, "FLAT_STRETCH", 1.0)
    kw = dict(cones=2, slices=12, face_budget=3000)
    searched = pipeline.analyze(box_with_tail, **kw).frame.axis  # (0.718, -0.696, 0.009)
    with pytest.raises(GeometryError, match="layering failed: a triangle has a"):
        pipeline.analyze(box_with_tail, axis=tuple(float(c) for c in searched),
                         min_feature_mm=3.0, **kw)


def test_an_analysis_at_another_height_is_the_scaled_one(shape_file):
    """Lowering the height for the sheet scales the analysis instead of layering again: the
    same layers, slices, pairs and segmentation as analysing at that height, a valid
    layered mesh (every vertex on a plane still exactly on it), the frame scaled too."""
    from springcam.geometry.layering import check_layered

    path = shape_file("cone")
    a = pipeline.analyze(path, cones=2)
    low = pipeline._at_height(a, 150.0, {"cones": 2}, pipeline.Stages())
    fresh = pipeline.analyze(a.input, cones=2, height_mm=150.0, axis=tuple(a.axis))
    lay, ref = low.layered, fresh.layered
    check_layered(lay)
    assert low.height_mm == 150.0 and np.allclose(lay.heights, ref.heights, atol=1e-9)
    assert lay.n_layers == ref.n_layers and np.array_equal(lay.layer_slab, ref.layer_slab)
    assert np.array_equal(lay.layer_pairs, ref.layer_pairs)
    assert np.array_equal(low.segmentation.f, fresh.segmentation.f)
    on = lay.vertex_plane >= 0
    assert np.array_equal(lay.vertices[on, 2], lay.heights[lay.vertex_plane[on]])
    assert np.allclose(low.frame.to_spring(a.input.work.vertices),
                       fresh.frame.to_spring(a.input.work.vertices), atol=1e-9)
    assert np.allclose(lay.vertices.min(axis=0), ref.vertices.min(axis=0), atol=0.01)
    assert np.allclose(lay.vertices.max(axis=0), ref.vertices.max(axis=0), atol=0.01)


def test_a_small_part_no_plate_joins_is_left_out_with_a_note(monkeypatch):
    """The holders leave a small sub-spring apart from the rest: it is left out of the CAM
    result (and its proof check with it) and a note says so; a loose part too big to leave
    out is not (the assembly check then refuses the plan, naming it)."""
    import dataclasses

    from springcam.cam.samples import spiral_spring_set

    springs = spiral_spring_set()
    ids = [s.id for s in springs.sub_springs]
    assert len(ids) >= 2
    small = min(springs.sub_springs, key=lambda s: s.length_mm)

    @dataclasses.dataclass(frozen=True)
    class Hold:
        loose: tuple
        parts: tuple = ("H1a",)

        def groups(self, strip_ids):
            rest = [i for i in strip_ids if i not in self.loose]
            return [rest + ["H1a"], list(self.loose)]

    share = small.length_mm / sum(s.length_mm for s in springs.sub_springs)
    monkeypatch.setattr(pipeline, "LOOSE_MAX_SHARE", share * 1.001)
    assert pipeline._loose_strips(Hold((small.id,)), springs) == (small.id,)
    assert pipeline._loose_strips(Hold(()), springs) == ()  # all joined
    monkeypatch.setattr(pipeline, "LOOSE_MAX_SHARE", share * 0.999)
    assert pipeline._loose_strips(Hold((small.id,)), springs) == ()  # too big: refused later
    kept = springs.without([small.id])
    assert [s.id for s in kept.sub_springs] == [i for i in ids if i != small.id]
    if springs.proof is not None:
        assert len(kept.proof) == len(kept.sub_springs)


@pytest.mark.slow
def test_a_mug_whose_handle_tip_no_plate_joins_still_plans(tmp_path, monkeypatch):
    """A mug (a cup with a cavity and a handle): along the axis it gets, no plate joins the
    handle's last little sub-spring to the rest. The plan leaves it out and says so, and
    everything it writes agrees (every strip of plan.json is a part on a sheet). (Along the
    searched axis: the axis review, which takes an axis its shape fits better, is off.)"""
    import json

    import trimesh

    from springcam.geometry.shapes import _manifold, _trimesh

    cup = _manifold(trimesh.creation.cylinder(30, 80, sections=64)) - _manifold(
        trimesh.creation.cylinder(26, 80, sections=64).apply_translation((0, 0, 6)))
    handle = trimesh.creation.torus(18, 4, major_sections=48, minor_sections=16)
    handle.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, (1, 0, 0)))
    handle.apply_translation((32, 0, 0))
    path = tmp_path / "mug.stl"
    _trimesh(cup + _manifold(handle)).export(path)
    monkeypatch.setattr(pipeline, "needs_review", lambda *_: False)
    out = tmp_path / "plan"
    result = pipeline.plan(path, out_dir=out)
    summary = json.loads((out / "plan.json").read_text())
    left = [n for n in summary["notes"] if "left out: no holder plate joins" in n]
    assert left, summary["notes"]
    subs = [s["id"] for sp in summary["springs"] for s in sp["sub_springs"]]
    assert left[0].split(" left out")[0] not in subs
    assert all(s["sheet"] for sp in summary["springs"] for s in sp["sub_springs"])
    assert summary["assembly_check"]["connected"]["ok"]
    assert len(result.geometry.report.checks) == len(result.geometry.springs.sub_springs)


def test_an_object_far_wider_than_the_sheet_is_analysed_as_high_as_its_outline_fits(tmp_path):
    """A flat plate along its thickness is 3000 mm wide at 200 mm: with ``fit_xy`` (what
    plan passes without --height) it is layered at the height its outline fits the sheet,
    not at 200 mm; an outline that fits keeps 200 mm."""
    import trimesh

    from springcam.cam.layout import fit_scale
    from springcam.params import DEFAULT_SPRING_PROFILE

    prof = pipeline._profile(None, DEFAULT_SPRING_PROFILE)
    path = tmp_path / "plate.stl"
    trimesh.creation.box((120.0, 80.0, 12.0)).export(path)
    fit = lambda xy: pipeline._outline_fit(xy, prof)  # noqa: E731
    a = pipeline.analyze(path, cones=2, axis="z", slices=12, face_budget=3000, fit_xy=fit)
    assert a.height_mm < 200.0 * pipeline.EARLY_FIT
    v = a.layered.vertices
    assert np.ptp(v[:, 2]) == pytest.approx(a.height_mm, rel=1e-6)
    from shapely import MultiPoint

    assert fit_scale([MultiPoint(v[:, :2]).convex_hull], prof) == 1.0
    assert a.fitted_from == 200.0
    note = pipeline._fitted_note(a, prof)
    assert note.startswith(f"height {a.height_mm:g} mm instead of 200 mm") and "2000 × 1333 mm" in note
    tall = pipeline.analyze(path, cones=2, axis="x", slices=12, face_budget=3000, fit_xy=fit)
    assert tall.height_mm == 200.0  # along its length it fits
    assert tall.fitted_from is None and pipeline._fitted_note(tall, prof) is None


def test_the_last_stages_workers_get_ready_once_the_axis_is_chosen(shape_file, tmp_path,
                                                                    monkeypatch):
    """``plan`` starts the workers that write holders.step, the previews and the guide (two)
    (``forked.Warm``: their imports done ahead) when the axis is chosen, before the
    layering, not during the axis search; each takes its job and the files are theirs."""
    from springcam import forked
    from springcam.export.solids import load_occ
    from springcam.stages import Stages

    stages, made = Stages(), []

    class Recorded(forked.Warm):
        def __init__(self, ready=None):
            made.append((ready, set(stages.timings_s)))
            super().__init__(ready)

        def submit(self, fn, *args):
            made.append((fn.__name__, None))
            return super().submit(fn, *args)

    monkeypatch.setattr(forked, "Warm", Recorded)
    monkeypatch.setattr(forked, "cores", lambda: 2)
    out = tmp_path / "plan"
    pipeline.plan(shape_file("cone"), out_dir=out, cones=2, stages=stages)
    readies = [(r, seen) for r, seen in made if seen is not None]
    assert sorted(r.__name__ for r, _ in readies) == ["_load_drawing"] * 3 + ["load_occ"]
    assert any(r is load_occ for r, _ in readies)
    for _, seen in readies:
        assert "axis" in seen and "layering" not in seen
    jobs = sorted(name for name, seen in made if seen is None)
    assert jobs == ["_guide_share", "_guide_share", "_write_geometry_files", "_write_step_into"]
    for name in ("holders.step", "assembly.pdf", "preview/springs.png", "springs.obj"):
        assert (out / name).stat().st_size > 0


def test_the_guides_two_workers_take_each_page_once_and_only_one_the_cover(tmp_path):
    """``_PageClaims``: the first to ask for a page gets it (an atomic mkdir both workers
    see, pickled to each); the worker without the sheets' times never takes the cover."""
    import pickle

    timed = pipeline._PageClaims(tmp_path, cover=True)
    other = pickle.loads(pickle.dumps(pipeline._PageClaims(tmp_path, cover=False)))
    assert not other(0)
    got = [(i, other(i), timed(i)) for i in range(1, 6)]
    assert all(o and not t for _, o, t in got)  # the first to ask took each
    assert timed(0) and not timed(0)  # the cover, once
    assert other(6) and not timed(6)
    assert sorted(p.name for p in tmp_path.iterdir()) == [str(i) for i in range(7)]


# ----------------------------------------------------------------------------- axis review


def _mug():
    """A mug: r 30 × 80 mm, 5 mm walls, 6 mm floor, open top, a torus handle (its part
    inside the cup removed). Its axis search scores it best on its side, where its cavity is
    filled in; upright its shape stays a mug."""
    import trimesh

    from springcam.geometry.shapes import _manifold, _trimesh

    cup = _manifold(trimesh.creation.cylinder(radius=30, height=80, sections=96))
    cavity = trimesh.creation.cylinder(radius=25, height=80, sections=96)
    cavity.apply_translation((0, 0, 6))
    handle = trimesh.creation.torus(major_radius=20, minor_radius=5, major_sections=64,
                                    minor_sections=24)
    handle.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, (1, 0, 0)))
    handle.apply_translation((32, 0, 0))
    inside = trimesh.creation.cylinder(radius=29, height=80, sections=96)
    return _trimesh(cup - _manifold(cavity) + (_manifold(handle) - _manifold(inside)))


def _choice(best, *runner_ups):
    from springcam.geometry.axis import canonical
    from springcam.geometry.model import AxisCandidate, AxisChoice

    cand = lambda a: AxisCandidate(axis=canonical(a), mismatch=0.3, switches=0)  # noqa: E731
    return AxisChoice(best=cand(best), runner_ups=tuple(cand(a) for a in runner_ups),
                      directions_tried=1 + len(runner_ups))


def test_the_axes_compared_are_the_runner_ups_then_the_inputs_own_axes_not_near_one():
    tilted = (np.sin(np.radians(2)), 0.0, np.cos(np.radians(2)))  # 2° off z
    choice = _choice((1, 1, 0), tilted, (0.6, 0.0, 0.8))
    got = pipeline.review_candidates(choice, tuple(choice.best.axis))
    assert [label for label, _ in got] == ["runner-up 1", "runner-up 2", "input x", "input y"]
    assert _angle_deg(got[0][1], tilted) < 1e-9 and _angle_deg(got[2][1], (1, 0, 0)) < 1e-9
    # a time budget keeps the first: the two best runner-ups, the input's axes, the rest
    more = _choice((1, 1, 0), (1, 0, 1), (0, 1, 1), (1, 2, 3), (3, 2, 1))
    got = pipeline.review_candidates(more, tuple(more.best.axis))
    assert [label for label, _ in got] == ["runner-up 1", "runner-up 2", "input x", "input y",
                                           "input z", "runner-up 3", "runner-up 4"]
    # an input axis 5° from the searched one is still compared
    five = (np.sin(np.radians(5)), 0.0, np.cos(np.radians(5)))
    got = pipeline.review_candidates(_choice(five), five)
    assert [label for label, _ in got] == ["input x", "input y", "input z"]


def test_a_plan_compares_axes_only_when_its_shape_is_far_from_the_input_or_fell_back():
    """Far off the input, or fallen back and at least half as far: a shape that needed a
    fallback but fits (a thin vase filled only: p95 2 % of H) costs no review, which could
    only take an axis at 0.8 of that."""
    from types import SimpleNamespace

    def shape(fallbacks=()):
        return SimpleNamespace(fallbacks=fallbacks)

    limit, fell = pipeline.REVIEW_P95, pipeline.REVIEW_FALLBACK_P95
    assert fell < limit
    assert not pipeline.needs_review(shape(), 0.99 * limit)
    assert pipeline.needs_review(shape(), 1.01 * limit)
    fallen = shape(("projection failed; ipopt instead",))
    assert pipeline.needs_review(fallen, 1.01 * fell)
    assert not pipeline.needs_review(fallen, 0.99 * fell)
    assert not pipeline.needs_review(shape(), 1.01 * fell)


def test_a_review_takes_the_best_fit_or_the_input_axis_close_to_it():
    """The smallest p95 wins, but the input's own axis within INPUT_SLACK of it is taken
    instead (objects are modelled standing), and nothing replaces a verified searched axis
    unless it fits at most REVIEW_GAIN as far off."""
    from springcam.geometry.model import ReviewedAxis

    def rows(*p95):
        labels = ["searched", "runner-up 1", "input z", "runner-up 2"]
        return [ReviewedAxis(lb, (0.0, 0.0, 1.0), p, p, None if p is not None else "no")
                for lb, p in zip(labels, p95, strict=False)]

    slack, gain = pipeline.INPUT_SLACK, pipeline.REVIEW_GAIN
    assert pipeline.chosen_axis(rows(0.2, 0.06, 0.065), searched_verified=True) == 2
    assert pipeline.chosen_axis(rows(0.2, 0.06, 0.061 * slack), searched_verified=True) == 1
    assert pipeline.chosen_axis(rows(0.2, 0.08, None, 0.07), searched_verified=True) == 3
    # not enough better than the searched axis: kept, unless that one failed
    assert pipeline.chosen_axis(rows(0.1, 1.01 * gain * 0.1), searched_verified=True) == 0
    assert pipeline.chosen_axis(rows(None, 1.01 * gain * 0.1), searched_verified=False) == 1
    assert pipeline.chosen_axis(rows(None, None, None), searched_verified=False) == 0


@pytest.mark.slow
def test_a_mug_searched_on_its_side_is_planned_upright_where_its_shape_fits(tmp_path):
    """The axis review: the mug's shape along the axis its search scores best (on its side,
    the cavity filled: p95 ≈ 19 % of H) against the runner-up and the input's axes; upright
    (input z) fits far better and is taken, every row is measured or says why not, and
    along z itself the review keeps z."""
    import math

    from springcam import tol
    from springcam.geometry.projection import nesting_excess

    path = tmp_path / "mug.stl"
    _mug().export(path)
    side, tilted = (0.031, 0.931, 0.363), (0.259, 0.782, 0.566)
    kw = dict(cones=4)

    def make_shape(an):
        return pipeline.optimize(an, a_min=0.21, measure=False, other=False)

    an = pipeline.analyze(path, axis=side, **kw)
    an = dataclasses.replace(an, axis_choice=_choice(side, tilted))
    shape = make_shape(an)
    fit = pipeline.quick_fit(shape, an)
    assert pipeline.needs_review(shape, fit[0])
    # the estimate is the full measure's, within a few tenths of a point
    full = pipeline.measured(shape, an).fidelity
    assert fit[0] == pytest.approx(full.rel(full.p95_mm), abs=0.005)
    assert fit[1] == pytest.approx(full.rel(full.mean_mm), abs=0.002)
    got, best = pipeline.review_axis(an, shape, make_shape, analyze_kw=kw,
                                     stages=pipeline.Stages())
    review = got.axis_review
    assert [r.label for r in review.rows] == ["searched", "runner-up 1", "input x", "input y",
                                              "input z"]
    assert all((r.p95_rel is None) == (r.error is not None) for r in review.rows)
    assert review.switched and review.rows[review.chosen].label == "input z"
    chosen = review.rows[review.chosen]
    assert chosen.p95_rel <= pipeline.REVIEW_GAIN * review.rows[0].p95_rel
    assert (chosen.p95_rel, chosen.mean_rel) == pipeline.quick_fit(best, got)
    assert review.rows[0].p95_rel == fit[0]
    assert _angle_deg(got.axis, (0, 0, 1)) < 1e-9
    assert got.axis_choice is an.axis_choice  # the search is still on record
    # the shape taken is one the springs can use: sloped and nested with the margin
    assert best.min_fnz >= 0.21 - 1e-6
    _, worst, _ = nesting_excess(best.layered, best.segmentation.f, 0.21 / math.sqrt(1 - 0.21**2))
    assert worst <= tol.NESTING_MM
    note = pipeline.review_note(review)
    assert "input z" in note and "instead of the searched" in note

    # searched along z, the review keeps z (no other axis is that much better)
    up = dataclasses.replace(got, axis_choice=_choice((0, 0, 1)), axis_review=None)
    kept, same = pipeline.review_axis(up, best, make_shape, analyze_kw=kw,
                                      stages=pipeline.Stages())
    assert not kept.axis_review.switched and same is best and kept is not None
    assert [r.label for r in kept.axis_review.rows] == ["searched", "input x", "input y"]


def test_the_review_note_says_whether_the_searched_axis_fit_worse_or_failed():
    from springcam.geometry.model import AxisReview, ReviewedAxis

    worse = AxisReview(rows=(ReviewedAxis("searched", (0.0, 1.0, 0.0), 0.186, 0.05),
                             ReviewedAxis("input z", (0.0, 0.0, 1.0), 0.091, 0.03)), chosen=1)
    note = pipeline.review_note(worse)
    assert "instead of the searched [0.0, 1.0, 0.0]" in note and "18.6 → 9.1 % of H" in note
    failed = AxisReview(rows=(ReviewedAxis("searched", (0.0, 0.0, 1.0), error="not nested"),
                              ReviewedAxis("input x", (1.0, 0.0, 0.0), 0.022, 0.008),
                              ReviewedAxis("input y", (0.0, 1.0, 0.0), error="too thin")),
                        chosen=1)
    note = pipeline.review_note(failed)
    assert "which gave no verified shape" in note and "2 axes compared (p95 2.2 % of H)" in note
    assert failed.switched and not AxisReview(rows=failed.rows, chosen=0).switched
    from springcam.export.report import axis_review_section

    sec = axis_review_section(failed)
    assert sec["chosen"] == 1 and sec["switched"]
    assert [a["error"] for a in sec["axes"]] == ["not nested", None, "too thin"]
    assert sec["axes"][1]["p95_rel_height"] == 0.022 and sec["axes"][0]["p95_rel_height"] is None
