"""Shape optimisation: oracle derivatives, verification, known answers, the failure path."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from springcam import tol
from springcam.errors import GeometryError, SolverError
from springcam.geometry import energies as en
from springcam.geometry import shape_opt as so
from springcam.geometry.model import ConeShape, Segmentation
from springcam.geometry.shapes import layered_revolution


def _seg(f):
    f = np.asarray(f)
    return Segmentation(f=f, cones=2, mismatch=0.0, switches=int(np.sum(f[1:] != f[:-1])),
                        branches=(tuple(range(len(f))),), parts_lower_bound=2)


def _bulge(slices=12, sections=24):
    lm = layered_revolution(lambda z: 40 + 10 * np.sin(z / 120 * np.pi), height=120,
                            slices=slices, sections=sections)
    nl = lm.n_layers
    return lm, _seg(np.where(np.arange(nl) < nl // 2, -1, 1))


def _fd_jacobian(fun, u, h=1e-6):
    eye = np.eye(len(u))
    return np.array([(fun(u + h * e) - fun(u - h * e)) / (2 * h) for e in eye]).T


@pytest.fixture(scope="module", params=["area", "normal"])
def small_problem(request):
    lm, seg = _bulge(slices=4, sections=6)
    problem = so.build_problem(lm, seg, a_min=0.2, form=request.param, convexify=False)
    rng = np.random.default_rng(0)
    u = problem.x0 + rng.normal(scale=2.0, size=problem.n_vars)
    lam = rng.normal(size=problem.n_cons)
    return problem, u, lam


def test_constraint_jacobian_matches_finite_differences(small_problem):
    problem, u, _ = small_problem
    J = problem.sparse_jacobian(u).toarray()
    J_fd = _fd_jacobian(problem.constraints, u)
    assert np.abs(J - J_fd).max() < 1e-7 * np.abs(J).max()


def test_lagrangian_hessian_matches_finite_differences(small_problem):
    problem, u, lam = small_problem

    def grad_lagrangian(x):
        return 0.7 * problem.gradient(x) + problem.sparse_jacobian(x).T @ lam

    H = problem.sparse_hessian(u, lam, 0.7).toarray()
    H_fd = _fd_jacobian(grad_lagrangian, u)
    assert np.abs(H - H_fd).max() < 1e-6 * np.abs(H).max()
    g_fd = _fd_jacobian(lambda x: np.array([problem.objective(x)]), u)[0]
    assert np.abs(problem.gradient(u) - g_fd).max() < 1e-6 * np.abs(g_fd).max()


def test_convexified_hessian_is_psd_and_keeps_the_objective_part(small_problem):
    problem, u, lam = small_problem
    problem.convexify = True
    try:
        H = problem.sparse_hessian(u, lam, 0.7).toarray()
        H_obj = problem.sparse_hessian(u, np.zeros_like(lam), 0.7).toarray()
    finally:
        problem.convexify = False
    assert np.linalg.eigvalsh(H).min() > -1e-12
    assert np.allclose(H_obj, 0.7 * problem.energy.hessian().toarray())


def test_structures_are_consistent(small_problem):
    problem, u, lam = small_problem
    rows, cols = problem.hessianstructure()
    assert (rows >= cols).all()  # lower triangle
    assert len(set(zip(rows.tolist(), cols.tolist(), strict=True))) == len(rows)
    assert len(problem.hessian(u, lam, 1.0)) == len(rows)
    jr, jc = problem.jacobianstructure()
    assert len(jr) == 6 * problem.n_cons == len(problem.jacobian(u))


def test_the_hessian_structure_of_a_big_mesh_is_its_lower_triangle():
    """Past 46 341 variables (row·n + col beyond int32) the structure's keys overflowed:
    IPOPT refused it ("Indices are not lower triangular in hessianstructure")."""
    lm = layered_revolution(lambda z: 40 + 10 * np.sin(z / 120 * np.pi), height=120,
                            slices=100, sections=240)
    seg = _seg(np.where(np.arange(lm.n_layers) < lm.n_layers // 2, -1, 1))
    problem = so.build_problem(lm, seg, a_min=0.2)
    assert problem.n_vars ** 2 > 2**31
    rows, cols = problem.hessianstructure()
    assert (cols >= 0).all() and (rows >= cols).all() and (rows < problem.n_vars).all()
    # every face's own pairs are in it: x and y of each vertex with themselves
    pairs = set(zip(rows.tolist(), cols.tolist(), strict=True))
    n = problem.n_vars // 2
    assert all((v, v) in pairs and (v + n, v) in pairs for v in lm.faces[:, 0].tolist())


def test_constraint_is_the_slope_bound(small_problem):
    problem, u, _ = small_problem
    fnz = problem.fnz(u)
    v = en.unstack_xy(u, problem.vertices[:, 2])
    norm = np.linalg.norm(so.cross_products(v, problem.faces), axis=1)
    m = len(problem.faces)
    if problem.form == "area":
        c = problem.constraints(u)[:m] / problem.row_scale[:m]
        assert np.allclose(c / norm, fnz - problem.a_min)
        # slice rows: signed area of every slice triangle over its input area, 1 at the input
        assert problem.n_cons > m
        assert np.allclose(problem.constraints(problem.x0)[m:], 1.0)
        assert np.allclose(problem.cl[m:], so.SLICE_MIN) and np.all(problem.cl[:m] == 0)
    else:
        assert problem.n_cons == m
        assert np.allclose(problem.constraints(u), fnz - problem.a_min)


def test_status_table_covers_ipopt_codes():
    assert so.IPOPT_STATUS[0] == "optimal"
    assert so.IPOPT_STATUS[-1] == "iteration_limit"
    assert so.IPOPT_STATUS[2] == "infeasible"


def test_a_stack_of_feasible_cones_is_left_unchanged():
    # r decreases 0.5 mm per mm: n_z = 0.447 > 0.2 on the side, the caps are flat enough
    lm = layered_revolution(lambda z: 60 - 0.4 * z, height=120, slices=10, sections=24)
    seg = _seg([-1] + [1] * (lm.n_layers - 1))
    shape = so.optimize_shape(lm, seg, a_min=0.2)
    assert shape.max_deviation_mm < 1e-3
    assert shape.min_fnz >= 0.2 - 1e-6
    so.verify_shape(shape)


@pytest.mark.parametrize("radius", [40.0, None])
def test_a_violating_cylinder_or_bulge_becomes_feasible(radius):
    if radius is None:
        lm, seg = _bulge()
    else:
        lm = layered_revolution(radius, height=120, slices=12, sections=24)
        seg = _seg([-1] + [1] * (lm.n_layers - 1))
    before = so.face_fnz(lm.vertices, lm.faces, seg.face_f(lm))
    assert np.nanmin(before) < 0.2  # the input violates the slopes
    shape = so.optimize_shape(lm, seg, a_min=0.2)
    so.verify_shape(shape)  # does not raise
    assert shape.min_fnz >= 0.2 - 1e-6
    assert np.array_equal(shape.vertices[:, 2], lm.vertices[:, 2])  # z never moves
    assert shape.solver_status in ("optimal", "acceptable", "converged")
    assert 0 < shape.mean_deviation_mm <= shape.max_deviation_mm < 40.0
    assert shape.surface_max_mm <= shape.max_deviation_mm + 1e-9
    # slices stay round: E_sim lets a circle scale but not distort
    ring = lm.slices[5].loop
    r = np.hypot(shape.vertices[ring, 0], shape.vertices[ring, 1])
    assert np.ptp(r) < 0.02 * r.mean()


def test_verify_rejects_the_unoptimised_cylinder_and_wrong_nesting():
    lm = layered_revolution(40.0, height=120, slices=6, sections=12)
    seg = _seg([-1] + [1] * (lm.n_layers - 1))
    face_f = seg.face_f(lm)
    raw = ConeShape(layered=lm, segmentation=seg, vertices=lm.vertices, face_f=face_f,
                    a_min=0.2, min_fnz=0.0, displacement=np.zeros(len(lm.vertices)),
                    max_deviation_mm=0.0, mean_deviation_mm=0.0, iterations=0,
                    solver_status="none")
    with pytest.raises(GeometryError, match="slope"):
        so.verify_shape(raw)
    # a contracting cone has its upper slices inside the lower ones; flip f → violations
    cone = layered_revolution(lambda z: 60 - 0.4 * z, height=120, slices=6, sections=12)
    up = np.ones(cone.n_layers, int)
    assert so.nesting_violations(cone.vertices, cone, up, tol_mm=1e-9) == []
    bad = so.nesting_violations(cone.vertices, cone, -up, tol_mm=1e-9)
    assert bad == list(range(1, cone.n_layers - 1))


def test_impossible_slope_raises_solver_error_cleanly():
    lm = layered_revolution(40.0, height=120, slices=8, sections=12)
    seg = _seg([-1] + [1] * (lm.n_layers - 1))
    with pytest.raises(SolverError, match="a_min"):
        so.optimize_shape(lm, seg, a_min=1.0)
    # n_z ≥ 0.9 needs the bottom to grow by ~200 mm: IPOPT stopped early has no feasible point
    with pytest.raises(SolverError, match="try more cones"):
        so.optimize_shape(lm, seg, a_min=0.9, max_iter=3)


def test_mismatched_segmentation_is_refused():
    lm = layered_revolution(40.0, height=120, slices=8, sections=12)
    seg = _seg([1] * 3)
    with pytest.raises(SolverError, match="layers"):
        so.optimize_shape(lm, seg)


def test_shape_is_immutable():
    lm = layered_revolution(lambda z: 60 - 0.4 * z, height=120, slices=5, sections=12)
    shape = so.optimize_shape(lm, _seg([-1] + [1] * (lm.n_layers - 1)))
    with pytest.raises(ValueError):
        shape.vertices[0, 0] = 1.0
    with pytest.raises(dataclasses.FrozenInstanceError):
        shape.a_min = 0.1


def test_polish_repairs_a_few_bad_faces_locally():
    lm = layered_revolution(lambda z: 60 - 0.4 * z, height=120, slices=10, sections=24)
    seg = _seg([-1] + [1] * (lm.n_layers - 1))
    problem = so.build_problem(lm, seg, a_min=0.2)
    x = problem.x0.copy()
    n = len(lm.vertices)
    vid = 5 * 24 + 3  # a vertex on ring 5, pushed outward: its faces lean the wrong way
    x[vid] *= 1.25
    x[vid + n] *= 1.25
    bad = np.sum(~(problem.fnz(x) >= 0.2))
    assert 0 < bad <= 6
    fixed = so.polish(problem, x, 0.2)
    assert np.all(problem.fnz(fixed) >= 0.2)
    far = np.hypot(*(lm.vertices[:, :2] - lm.vertices[vid, :2]).T) > 40.0
    assert np.array_equal(fixed[:n][far], x[:n][far])  # only the neighbourhood moved


@pytest.mark.slow
def test_cheburashka_becomes_a_verified_stack_of_cones(meshes_dir):
    """A real mesh whose nose tip (a dent thinner than a layer) used to stall IPOPT."""
    from springcam.pipeline import analyze

    # the axis the search chose when this was written (it now chooses one 4° away)
    an = analyze(meshes_dir / "cheburashka.obj", cones=4, slices=30,
                 axis="-0.9981,0.0553,0.0277")
    shape = so.optimize_shape(an.layered, an.segmentation, a_min=0.2)
    so.verify_shape(shape)
    fnz = so.face_fnz(shape.vertices, an.layered.faces, shape.face_f)
    assert np.nanmin(fnz) >= 0.2 - 1e-6
    assert not so.nesting_violations(shape.vertices, an.layered, an.segmentation.f, tol_mm=0.2)


@pytest.mark.slow
@pytest.mark.parametrize("name, K, axis", [
    ("cow", 4, "-0.9913,-0.1300,0.0196"),  # along the body: legs, tail, horns and ears stick out
    ("suzanne", 6, "-0.0000,-0.9939,0.1106"),  # the slot between each ear and the head
])
def test_meshes_with_thin_parts_verify_without_them(meshes_dir, name, K, axis):
    """Without the minimum-feature filter these stall IPOPT (min f·n_z ≈ −0.9) or fail the
    nesting check; with it (one winding pitch across, one slab along the axis) they verify."""
    from springcam.pipeline import analyze

    an = analyze(meshes_dir / f"{name}.obj", cones=K, slices=30, axis=axis, largest_body=True,
                 min_feature_mm=2.7)
    assert an.features.applied
    shape = so.optimize_shape(an.layered, an.segmentation, a_min=0.2)
    so.verify_shape(shape)
    fnz = so.face_fnz(shape.vertices, an.layered.faces, shape.face_f)
    assert np.nanmin(fnz) >= 0.2 - 1e-6
    assert not so.nesting_violations(shape.vertices, an.layered, an.segmentation.f, tol_mm=0.2)


def test_scaffold_rows_hold_only_narrow_gaps():
    """Scaffold triangles lie outside every slice polygon and respect ``max_edge``."""
    lay = layered_revolution(lambda z: 30 + 0 * z, height=60, slices=6, sections=24)
    all_rows = en.scaffold_triangles(lay)
    short = en.scaffold_triangles(lay, max_edge=5.0)
    assert len(short) <= len(all_rows)
    q = lay.vertices[short][:, :, :2]
    assert np.all(np.linalg.norm(q - np.roll(q, 1, axis=1), axis=2) <= 5.0 + 1e-9)


def test_a_crossed_gap_is_solved_again_with_the_gaps_held(monkeypatch):
    calls = []
    real = so._attempt

    def first_crosses(*args, scaffold, **kw):
        calls.append(scaffold)
        if not scaffold:
            raise so._NotNested("optimised shape rejected: nesting check failed")
        return real(*args, scaffold=scaffold, **kw)

    monkeypatch.setattr(so, "_attempt", first_crosses)
    lay, seg = _bulge()
    shape = so.optimize_shape(lay, seg, a_min=0.2)
    assert calls == [False, True]
    assert shape.solver_status.endswith("+gaps")
    so.verify_shape(shape)


@pytest.mark.slow
def test_fandisk_at_two_cones_keeps_its_slot_open(meshes_dir):
    """fandisk's narrow slot was crossed by the loop above it; held open it verifies."""
    from springcam.pipeline import analyze

    an = analyze(meshes_dir / "fandisk.obj", cones=2, slices=30)
    shape = so.optimize_shape(an.layered, an.segmentation, a_min=0.2)
    so.verify_shape(shape)
    assert shape.min_fnz >= 0.2 - 1e-6


# ------------------------------------------------------------ holes along the axis


def _layer_f(lm):
    """f of every layer by the sign of its area-weighted n_z (the input's own directions)."""
    c = so.cross_products(lm.vertices, lm.faces)
    return np.where(np.bincount(lm.face_layer, c[:, 2], minlength=lm.n_layers) >= 0, 1, -1)


@pytest.fixture(scope="module")
def flat_torus():
    """A torus lying flat (its hole along z), layered with a plane at its equator: every
    layer is a true cone, the inner wall's layers bounded by hole loops alone."""
    import trimesh

    from springcam.geometry.layering import layer_mesh

    mesh = trimesh.creation.torus(major_radius=40, minor_radius=15, major_sections=24,
                                  minor_sections=12)
    mesh.apply_translation((0, 0, 15))
    return layer_mesh(mesh.vertices, mesh.faces, slices=5, face_budget=800)


@pytest.fixture(scope="module")
def box_with_bore():
    """An 80 × 80 × 50 box with a vertical bore widening upward (r 10 → 30), manifold3d."""
    import manifold3d as m3d
    import trimesh

    from springcam.geometry.layering import layer_mesh

    box = m3d.Manifold.cube((80, 80, 50), center=True).translate((0, 0, 25))
    bore = m3d.Manifold.cylinder(52, 10, 30.8, 48).translate((0, 0, -1))
    out = (box - bore).to_mesh()
    mesh = trimesh.Trimesh(np.asarray(out.vert_properties)[:, :3], np.asarray(out.tri_verts))
    return layer_mesh(mesh.vertices, mesh.faces, slices=6, face_budget=1500)


@pytest.mark.parametrize("name", ["flat_torus", "box_with_bore"])
def test_hole_layers_nest_by_their_loop_orientation(request, name):
    from springcam.geometry import regions

    lm = request.getfixturevalue(name)
    signs = regions.loop_signs(lm.vertices, [s.loop for s in lm.slices])
    radius = np.array([np.hypot(*lm.vertices[s.loop, :2].T).max() for s in lm.slices])
    holes = signs < 0
    # the layering orients a hole's loop clockwise seen from +z, an outer loop counter-clockwise
    assert holes.any() and (signs != 0).all()
    for plane in {s.plane for s in lm.slices}:
        on = np.array([s.plane == plane for s in lm.slices])
        assert radius[on & holes].max() < radius[on & ~holes].min()
    hole_layers = {s.below for s, h in zip(lm.slices, holes, strict=True) if h} & {
        s.above for s, h in zip(lm.slices, holes, strict=True) if h}
    assert hole_layers
    f = _layer_f(lm)
    # the input's own directions: every layer nested (its walls are cones or vertical)
    assert so.nesting_violations(lm.vertices, lm, f, tol_mm=1e-6) == []
    # the opposite directions: every hole layer (a tapered bore, the torus' inner wall) fails
    assert hole_layers <= set(so.nesting_violations(lm.vertices, lm, -f, tol_mm=1e-6))


def test_a_box_with_a_bore_optimises_and_verifies(box_with_bore):
    lm = box_with_bore
    f = np.where(np.arange(lm.n_layers) == 0, -1, 1)  # bottom cap expands, the rest contracts
    shape = so.optimize_shape(lm, _seg(f), a_min=0.2)
    so.verify_shape(shape)
    assert shape.min_fnz >= 0.2 - 1e-6
    assert so.nesting_violations(shape.vertices, lm, f, tol_mm=tol.NESTING_MM) == []
