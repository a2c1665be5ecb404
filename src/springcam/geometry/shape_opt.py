"""Shape optimisation onto stacked generalized cones (paper 4.2).

Only x and y of the vertices move (variables ``u = [x…, y…]``, see ``energies``); z is fixed
(slice vertices exactly; between slices, dents and bumps thinner than a layer are first
evened out by ``monotone.monotone_heights``).
The problem is described by ``ShapeProblem`` — an oracle with objective, gradient,
constraints, their Jacobian and the Hessian of the Lagrangian with sparsity structures —
which is testable without any solver; ``solve_ipopt`` is the small cyipopt adapter that maps
IPOPT's return codes to ours with a table. ``optimize_shape`` ties them together and never
returns a shape that ``verify_shape`` rejects.

Constraint of triangle t (paper eq. 5, c = e1 × e2 of the current positions)::

    C_t = f_t c_z − a |c| ≥ 0   ⇔   f_t n_t^z ≥ a   (for |c| > 0).

Two row forms are implemented, both with exact Jacobian and Hessian:

* ``form="area"`` (default) — C_t / |c̄_t|, divided by the input's |c̄_t| (a positive
  constant, so the feasible set is the paper's) to make every row dimensionless. A face whose
  f disagrees with its input orientation must flip in projection, which it can only do
  through zero area, where C_t = 0 is feasible — so this form lets it.
* ``form="normal"`` — C_t / |c_t| = f_t n_t^z − a: the same set for non-degenerate faces, but
  its gradient vanishes for faces pointing exactly the wrong way (n^z = ∓1), so on real
  meshes IPOPT left such faces stuck; kept for experiments.

IPOPT gets a PSD proxy of the Lagrangian Hessian by default (``convexify``: each face's
6×6 block λ_t ∇²g_t projected onto its PSD part; the objective is convex already) because
with the exact, indefinite one IPOPT's inertia correction took tiny, heavily regularised
steps on real meshes, while with the proxy they became feasible within ~10-20 iterations.
``FeasibleStop`` then ends the solve when verified-feasible iterates stop improving.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from springcam import tol
from springcam.errors import GeometryError, SolverError
from springcam.geometry import energies as en
from springcam.geometry.model import ConeShape, LayeredMesh, Segmentation
from springcam.geometry.monotone import monotone_heights
from springcam.stages import Stages

log = logging.getLogger(__name__)

#: slice triangles must keep ≥ this fraction of their input area (and their orientation)
SLICE_MIN = 1e-3
#: the optimiser is asked for f·n_z ≥ a_min + MARGIN so the verified bound holds with slack
MARGIN = 1e-3
#: scaffold triangles (gaps between slice loops held open) have edges ≤ this many median
#: edge lengths: the narrow gaps, where loops cross, without tying far parts together
SCAFFOLD_EDGE = 1.5

# Kz: Hessian of c_z = Σ_i x_i (y_{i+1} − y_{i−1}) in the local order (x0, x1, x2, y0, y1, y2)
_KZ = np.zeros((6, 6))
for _i in range(3):
    _KZ[_i, 3 + (_i + 1) % 3] += 1.0
    _KZ[_i, 3 + (_i - 1) % 3] -= 1.0
_KZ = _KZ + _KZ.T


def cross_products(vertices, faces) -> np.ndarray:
    """(m, 3) e1 × e2 of every face."""
    v = np.asarray(vertices, float)
    f = np.asarray(faces)
    return np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])


def face_fnz(vertices, faces, face_f) -> np.ndarray:
    """(m,) f_t n_t^z; NaN for degenerate faces (no normal)."""
    c = cross_products(vertices, faces)
    norm = np.linalg.norm(c, axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        out = np.asarray(face_f) * c[:, 2] / norm
    out[norm <= 1e-14 * max(1.0, float(np.nanmax(norm, initial=0.0)))] = np.nan
    return out


class ShapeProblem:
    """The NLP: min E(u) s.t. g_t(u) ≥ 0 for every face (an IPOPT-style oracle).

    g_t = f_t n_t^z − a (``form="normal"``) or C_t / |c̄_t| (``form="area"``), see the module
    docstring; ``convexify`` switches ``hessian`` to the PSD proxy.

    Parameters
    ----------
    vertices : (n, 3) float, input positions (ū and the fixed z)
    faces : (m, 3) int
    face_f : (m,) int, ±1
    energy : the total objective (a ``QuadraticEnergy`` on ``(2n,)`` variables)
    a_min : slope bound used in the constraints
    form : "normal" or "area"
    convexify : PSD proxy of the constraint Hessians in ``hessian``
    """

    def __init__(self, vertices, faces, face_f, energy: en.QuadraticEnergy, *, a_min: float,
                 form: str = "area", convexify: bool = False, slice_tris=None,
                 slice_min: float = SLICE_MIN):
        self.vertices = np.asarray(vertices, float)
        self.faces = np.asarray(faces, np.int64)
        self.face_f = np.asarray(face_f, float)
        self.energy = energy
        self.a_min = float(a_min)
        n, m = len(self.vertices), len(self.faces)
        extra = np.zeros((0, 3), np.int64) if slice_tris is None else np.asarray(slice_tris, np.int64)
        if len(extra) and form != "area":
            raise ValueError("slice orientation rows need form='area'")
        # constraint rows: every face, then every slice triangle (c_z ≥ slice_min·|c̄_z|)
        self._rows = np.vstack([self.faces, extra])
        self._row_f = np.concatenate([self.face_f, np.ones(len(extra))])
        self._row_a = np.concatenate([np.full(m, self.a_min), np.zeros(len(extra))])
        self.cl = np.concatenate([np.zeros(m), np.full(len(extra), float(slice_min))])
        self.n_vars, self.n_cons = 2 * n, len(self._rows)
        self.x0 = en.stack_xy(self.vertices)
        z = self.vertices[self._rows, 2]  # (r, 3)
        # ∂c_x/∂y_i = z_{i+1} − z_{i−1}; ∂c_y/∂x_i = −(z_{i+1} − z_{i−1}) (constants)
        self._zc = np.roll(z, -1, axis=1) - np.roll(z, 1, axis=1)
        self._var = np.hstack([self._rows, self._rows + n])  # (r, 6) global variable ids
        norm0 = np.linalg.norm(cross_products(self.vertices, self._rows), axis=1)
        floor = 1e-8 * max(float(np.median(norm0)) if len(norm0) else 1.0, 1e-300)
        self.row_scale = 1.0 / np.maximum(norm0, floor)  # (r,)
        # ∇²|c| ~ 1/|c| blows up on a face collapsed to a point: floor it (finite Hessian)
        self._norm_floor = 1e-6 * np.maximum(norm0, floor)
        self._build_structures()
        self.iterations = 0
        if form not in ("normal", "area"):
            raise ValueError(f"form must be 'normal' or 'area', got {form!r}")
        self.form = form
        self.convexify = bool(convexify)
        self.monitor = None  # callable(x, objective, iteration) -> continue?
        self._last_x = None
        # the energies are normalised means (∇²E per variable ~ 1/(n ℓ²)); IPOPT's defaults
        # (multiplier init, regularisation) expect O(1) curvature in the variables' units
        diag = np.asarray(energy.Q.diagonal())
        self.obj_scaling = 1.0 / max(float(np.mean(diag)) if len(diag) else 1.0, 1e-300)

    # ------------------------------------------------------------- structures
    def _build_structures(self) -> None:
        m, nv = self.n_cons, self.n_vars
        self._jac_rows = np.repeat(np.arange(m), 6)
        self._jac_cols = self._var.ravel()
        # Lagrangian Hessian, lower triangle: objective pattern ∪ per-face 6×6 blocks
        H = sp.tril(self.energy.Q, format="coo")
        gi = np.repeat(self._var, 6, axis=1).reshape(m, 36)  # row var of local (p, q)
        gj = np.tile(self._var, (1, 6))  # col var
        self._tri_mask = (gi >= gj).ravel()
        tri_r = gi.ravel()[self._tri_mask]
        tri_c = gj.ravel()[self._tri_mask]
        # int64 before the product: scipy's indices are int32, and row·nv + col overflows
        # them from nv ≈ 46 341 variables (23k vertices), which IPOPT then refused as "not
        # lower triangular"
        keys = np.concatenate([H.row.astype(np.int64) * nv + H.col,
                               tri_r.astype(np.int64) * nv + tri_c])
        uniq, inv = np.unique(keys, return_inverse=True)
        self._hess_rows = (uniq // nv).astype(np.int64)
        self._hess_cols = (uniq % nv).astype(np.int64)
        self._hess_obj_pos = inv[: H.nnz]
        self._hess_tri_pos = inv[H.nnz :]
        self._hess_obj_vals = 2.0 * H.data  # ∇²E = 2Q
        self._nnz_h = len(uniq)

    def jacobianstructure(self):
        return self._jac_rows, self._jac_cols

    def hessianstructure(self):
        return self._hess_rows, self._hess_cols

    # ------------------------------------------------------------- objective
    def objective(self, u) -> float:
        return self.energy.value(u)

    def gradient(self, u) -> np.ndarray:
        return self.energy.gradient(u)

    # ------------------------------------------------------------- constraints
    def _local(self, u):
        """Per-face (x, y) corners, the cross product and its local derivatives."""
        n = self.n_vars // 2
        x = u[:n][self._rows]
        y = u[n:][self._rows]
        ex1, ex2 = x[:, 1] - x[:, 0], x[:, 2] - x[:, 0]
        ey1, ey2 = y[:, 1] - y[:, 0], y[:, 2] - y[:, 0]
        cz = ex1 * ey2 - ex2 * ey1
        zc = self._zc
        cx = np.einsum("ij,ij->i", y, zc)
        cy = -np.einsum("ij,ij->i", x, zc)
        # local gradients in order (x0, x1, x2, y0, y1, y2)
        m = len(self._rows)
        gcz = np.hstack([np.roll(y, -1, axis=1) - np.roll(y, 1, axis=1),
                         np.roll(x, 1, axis=1) - np.roll(x, -1, axis=1)])
        gcx = np.hstack([np.zeros((m, 3)), zc])
        gcy = np.hstack([-zc, np.zeros((m, 3))])
        norm = np.sqrt(cx * cx + cy * cy + cz * cz)
        return cx, cy, cz, norm, gcx, gcy, gcz

    def constraints(self, u) -> np.ndarray:
        u = np.asarray(u, float)
        self._last_x = u  # IPOPT evaluates g at the accepted trial point just before
        # ``intermediate``: that is how the monitor sees the current iterate
        _, _, cz, norm, *_ = self._local(u)
        if self.form == "area":
            return (self._row_f * cz - self._row_a * norm) * self.row_scale
        return self._row_f * cz / np.maximum(norm, 1e-300) - self._row_a

    def _grad_norm(self, cx, cy, cz, norm, gcx, gcy, gcz):
        safe = np.maximum(norm, 1e-300)[:, None]
        return (cx[:, None] * gcx + cy[:, None] * gcy + cz[:, None] * gcz) / safe

    def jacobian(self, u) -> np.ndarray:
        u = np.asarray(u, float)
        cx, cy, cz, norm, gcx, gcy, gcz = self._local(u)
        gn = self._grad_norm(cx, cy, cz, norm, gcx, gcy, gcz)
        f = self._row_f[:, None]
        if self.form == "area":
            jac = (f * gcz - self._row_a[:, None] * gn) * self.row_scale[:, None]
        else:  # ∇(c_z/|c|) = ∇c_z/|c| − c_z ∇|c|/|c|²
            inv = 1.0 / np.maximum(norm, 1e-300)[:, None]
            jac = f * (gcz * inv - cz[:, None] * gn * inv * inv)
        return jac.ravel()

    def constraint_hessians(self, u, weights) -> np.ndarray:
        """(m, 6, 6) local Hessians weights_t ∇²g_t of the constraints, ready to sum."""
        cx, cy, cz, norm, gcx, gcy, gcz = self._local(np.asarray(u, float))
        gn = self._grad_norm(cx, cy, cz, norm, gcx, gcy, gcz)
        floor = self._norm_floor if len(self._norm_floor) == len(norm) else 1e-300
        safe = np.maximum(norm, floor)[:, None, None]

        def outer(a, b):
            return a[:, :, None] * b[:, None, :]

        jtj = outer(gcx, gcx) + outer(gcy, gcy) + outer(gcz, gcz)
        czb = cz[:, None, None]
        # ∇²|c| = (JᵀJ + c_z ∇²c_z − ∇|c| ∇|c|ᵀ) / |c|   (c_x, c_y are linear)
        hess_norm = (jtj + czb * _KZ - outer(gn, gn)) / safe
        w = np.asarray(weights, float)
        if self.form == "area":
            w = w * self.row_scale
            return ((w * self._row_f)[:, None, None] * _KZ
                    - (w * self._row_a)[:, None, None] * hess_norm)
        # ∇²(c_z/N) = ∇²c_z/N − (∇c_z ∇Nᵀ + ∇N ∇c_zᵀ)/N² − c_z ∇²N/N² + 2 c_z ∇N ∇Nᵀ/N³
        h = (
            _KZ / safe
            - (outer(gcz, gn) + outer(gn, gcz)) / safe**2
            - czb * hess_norm / safe**2
            + 2 * czb * outer(gn, gn) / safe**3
        )
        return (w * self._row_f)[:, None, None] * h

    def hessian(self, u, lagrange, obj_factor) -> np.ndarray:
        """Values of σ ∇²E + Σ_t λ_t ∇²C_t on ``hessianstructure()`` (lower triangle).

        Exact unless ``self.convexify``: then every face's 6×6 block λ_t ∇²C_t is replaced by
        its positive semidefinite part (eigenvalues clipped at 0), so the Lagrangian Hessian is
        PSD and IPOPT needs no inertia correction (a PSD proxy, as a Gauss–Newton step).
        """
        blocks = self.constraint_hessians(u, lagrange)
        if self.convexify:
            w, q = np.linalg.eigh(blocks)
            blocks = np.einsum("mij,mj,mkj->mik", q, np.maximum(w, 0.0), q)
        local = blocks.reshape(-1)[self._tri_mask]
        out = np.bincount(self._hess_tri_pos, weights=local, minlength=self._nnz_h)
        out += np.bincount(
            self._hess_obj_pos, weights=obj_factor * self._hess_obj_vals, minlength=self._nnz_h
        )
        return out

    def intermediate(self, alg_mod, iter_count, obj_value, *args):
        """IPOPT's per-iteration callback: count, and let ``monitor`` stop the solve."""
        self.iterations = int(iter_count)
        if self.monitor is not None and self._last_x is not None:
            return bool(self.monitor(self._last_x, float(obj_value), int(iter_count)))
        return True

    # ------------------------------------------------------------- helpers
    def fnz(self, u) -> np.ndarray:
        return face_fnz(en.unstack_xy(u, self.vertices[:, 2]), self.faces, self.face_f)

    def sparse_jacobian(self, u) -> sp.csr_matrix:
        return sp.csr_matrix(
            (self.jacobian(u), (self._jac_rows, self._jac_cols)), shape=(self.n_cons, self.n_vars)
        )

    def sparse_hessian(self, u, lagrange, obj_factor) -> sp.csr_matrix:
        """The full symmetric Lagrangian Hessian (for tests)."""
        low = sp.csr_matrix(
            (self.hessian(u, lagrange, obj_factor), (self._hess_rows, self._hess_cols)),
            shape=(self.n_vars, self.n_vars),
        )
        return (low + sp.tril(low, k=-1).T).tocsr()


# ----------------------------------------------------------------- IPOPT adapter


#: IPOPT ApplicationReturnStatus → our status; statuses not listed are "error"
IPOPT_STATUS = {
    0: "optimal",  # Solve_Succeeded
    1: "acceptable",  # Solved_To_Acceptable_Level
    2: "infeasible",  # Infeasible_Problem_Detected
    3: "stalled",  # Search_Direction_Becomes_Too_Small
    4: "diverging",  # Diverging_Iterates
    5: "stopped",  # User_Requested_Stop
    6: "feasible",  # Feasible_Point_Found
    -1: "iteration_limit",  # Maximum_Iterations_Exceeded
    -2: "infeasible",  # Restoration_Failed
    -3: "error",  # Error_In_Step_Computation
    -4: "time_limit",  # Maximum_CpuTime_Exceeded
    -5: "time_limit",  # Maximum_WallTime_Exceeded
    -10: "infeasible",  # Not_Enough_Degrees_Of_Freedom
    -11: "error",  # Invalid_Problem_Definition
    -12: "error",  # Invalid_Option
    -13: "error",  # Invalid_Number_Detected
}


@dataclass(frozen=True)
class SolveResult:
    x: np.ndarray
    status: str
    ipopt_status: int
    message: str
    iterations: int
    seconds: float


class FeasibleStop:
    """Keep the best verified-feasible iterate; stop once it no longer improves.

    IPOPT's own convergence test asks for dual feasibility to 1e-7, which the convexified
    Hessian reaches only slowly, while the shape stops changing visibly long before: once an
    iterate satisfies f·n_z ≥ ``a_min`` on every face (checked here, not taken from the
    solver) and the objective of the best such iterate improved by less than ``rel_tol``
    over the last ``window`` iterations, the solve stops with status ``"converged"``. When
    no iterate was feasible yet but only a few faces (≤ ``near`` of them) stay bad while the
    objective has settled for 3·``window`` iterations, it stops with ``"stalled"`` and leaves
    those faces to ``polish``.
    """

    def __init__(self, problem: ShapeProblem, a_min: float, *, rel_tol: float = 1e-3,
                 window: int = 5, near: float = 0.0005, accept=None):
        self.problem, self.a_min = problem, float(a_min)
        #: extra acceptance test of a slope-feasible iterate (the nesting check): IPOPT's
        #: iterates can satisfy every slope yet leave a kinked, self-crossing slice loop
        self.accept = accept
        self.rel_tol, self.window = float(rel_tol), int(window)
        self.near_faces = max(3, int(near * problem.n_cons))
        self.best_x: np.ndarray | None = None
        self.best_obj = np.inf
        self.history: list[float] = []
        self.near_history: list[float] = []
        self.stopped = False
        self.stalled = False

    def bad_faces(self, x) -> int:
        return int(np.sum(~(self.problem.fnz(x) >= self.a_min)))  # NaN (degenerate) is bad

    def feasible(self, x) -> bool:
        return self.bad_faces(x) == 0

    def __call__(self, x, obj, iteration) -> bool:
        bad = self.bad_faces(x)
        if (np.isfinite(obj) and obj < self.best_obj and bad == 0
                and (self.accept is None or self.accept(x))):
            self.best_obj, self.best_x = obj, np.array(x, copy=True)
        # a few faces stuck while everything else has settled: stop, ``polish`` fixes them
        self.near_history = self.near_history + [obj] if 0 < bad <= self.near_faces else []
        w = 3 * self.window
        if self.best_x is None and len(self.near_history) > w:
            if abs(self.near_history[-1 - w] - obj) <= self.rel_tol * abs(obj):
                self.stalled = True
                return False
        self.history.append(self.best_obj)
        if len(self.history) > self.window and np.isfinite(self.best_obj):
            before = self.history[-1 - self.window]
            if before - self.best_obj <= self.rel_tol * abs(self.best_obj):
                self.stopped = True
                return False
        return True


def solve_ipopt(problem: ShapeProblem, *, x0=None, max_iter: int = 500, tol_: float = 1e-7,
                print_level: int = 0, max_seconds: float = 600.0,
                obj_scaling: float | None = None, options: dict | None = None,
                stop: FeasibleStop | None = None, lb=None, ub=None) -> SolveResult:
    """Solve ``problem`` with IPOPT (MUMPS); never raises on solver failure.

    With ``stop`` the result is the best feasible iterate ``stop`` saw (status "converged"
    when ``stop`` ended the solve), else IPOPT's final point.
    """
    import cyipopt

    chatty = logging.getLogger("cyipopt")  # logs every callback at INFO; keep -v readable
    if chatty.level == logging.NOTSET:
        chatty.setLevel(logging.WARNING)
    t0 = time.perf_counter()
    nlp = cyipopt.Problem(
        n=problem.n_vars,
        m=problem.n_cons,
        problem_obj=problem,
        lb=np.full(problem.n_vars, -2e19) if lb is None else np.asarray(lb, float),
        ub=np.full(problem.n_vars, 2e19) if ub is None else np.asarray(ub, float),
        cl=problem.cl,
        cu=np.full(problem.n_cons, 2e19),
    )
    for key, val in (
        ("sb", "yes"),
        ("print_level", int(print_level)),
        ("linear_solver", "mumps"),
        ("hessian_approximation", "exact"),
        ("mu_strategy", "adaptive"),
        ("max_iter", int(max_iter)),
        ("tol", float(tol_)),
        ("acceptable_tol", 1e-5),
        ("constr_viol_tol", 1e-9),
        ("acceptable_constr_viol_tol", 1e-8),
        ("bound_relax_factor", 0.0),
        ("max_cpu_time", float(max_seconds)),
        ("nlp_scaling_method", "none"),
        ("obj_scaling_factor", float(problem.obj_scaling if obj_scaling is None else obj_scaling)),
        *(options or {}).items(),
    ):
        nlp.add_option(key, val)
    problem.iterations = 0
    problem.monitor = stop
    try:
        x, info = nlp.solve(problem.x0 if x0 is None else np.asarray(x0, float))
    finally:
        problem.monitor = None
    code = int(info["status"])
    msg = info["status_msg"]
    if isinstance(msg, bytes):
        msg = msg.decode(errors="replace")
    status = IPOPT_STATUS.get(code, "error")
    x = np.asarray(x, float)
    if stop is not None and stop.stalled:
        status = "stalled"
    if stop is not None and stop.best_x is not None:
        if stop.stopped:
            status = "converged"
        if not stop.feasible(x) or problem.objective(x) > stop.best_obj:
            x = stop.best_x
    return SolveResult(
        x=x,
        status=status,
        ipopt_status=code,
        message=str(msg),
        iterations=problem.iterations,
        seconds=time.perf_counter() - t0,
    )


# ----------------------------------------------------------------- verification


def nesting_violations(vertices, layered: LayeredMesh, f, *, tol_mm: float) -> list[int]:
    """Layers whose slices are not nested in projection as their f requires.

    For a contracting layer (f = +1) the material region of its upper slices must lie inside
    the region of its lower slices (within ``tol_mm``), for an expanding one (f = −1) the
    other way round. A side's region is its outer loops minus its hole loops, their roles
    taken from the input's orientation (``regions``): a hole layer (a bore along the axis)
    bounded by hole loops alone is the plane minus the holes, so its containment runs the
    right way. Layers without slices on both sides (caps, tips) have nothing to check.
    """
    import shapely

    from springcam.geometry import regions

    v = np.asarray(vertices, float)
    signs = regions.loop_signs(layered.vertices, [s.loop for s in layered.slices])
    lower: dict[int, list] = {}
    upper: dict[int, list] = {}
    for s, sign in zip(layered.slices, signs, strict=True):
        if s.above >= 0:
            lower.setdefault(int(s.above), []).append((s.loop, sign))
        if s.below >= 0:
            upper.setdefault(int(s.below), []).append((s.loop, sign))
    if not v.size:
        return []
    # "everywhere" for a side bounded by holes alone: well beyond every vertex and tol_mm
    pad = 10.0 * tol_mm + 1.0 + float(np.ptp(v[:, :2], axis=0).max())
    lo_xy, hi_xy = v[:, :2].min(axis=0) - pad, v[:, :2].max(axis=0) + pad
    frame = shapely.box(lo_xy[0], lo_xy[1], hi_xy[0], hi_xy[1])

    def region(side):
        loops, side_signs = zip(*side, strict=True)
        return regions.loops_region(v, loops, side_signs, frame=frame)

    bad = []
    for layer in sorted(set(lower) & set(upper)):
        lo, up = region(lower[layer]), region(upper[layer])
        if lo is None or up is None:
            continue
        inner, outer = (up, lo) if f[layer] > 0 else (lo, up)
        if not outer.buffer(tol_mm).contains(inner):
            bad.append(layer)
    return bad


def verify_shape(shape: ConeShape) -> None:
    """Check a shape without trusting the solver; raise ``GeometryError`` if it fails.

    * min_t f_t n_t^z ≥ a_min − tol.FEASIBILITY, and no face collapsed to zero area;
    * inside every cone, consecutive slices are nested in projection (``nesting_violations``).
    """
    layered = shape.layered
    fnz = face_fnz(shape.vertices, layered.faces, shape.face_f)
    ok = np.isfinite(fnz)
    if not ok.all():
        raise GeometryError(
            f"slope check failed: {int((~ok).sum())} faces collapsed to zero area (no normal)"
        )
    worst = float(np.min(fnz)) if len(fnz) else np.inf
    if worst < shape.a_min - tol.FEASIBILITY:
        count = int(np.sum(fnz[ok] < shape.a_min - tol.FEASIBILITY))
        raise GeometryError(
            f"slope check failed: min f·n_z = {worst:.4f} < a_min = {shape.a_min:g} "
            f"on {count} faces"
        )
    v = np.asarray(shape.vertices)
    size = float(np.ptp(v, axis=0).max()) if len(v) else 1.0
    bad = nesting_violations(
        v, layered, shape.segmentation.f, tol_mm=max(1e-6 * size + 1e-9, tol.NESTING_MM)
    )
    if bad:
        raise GeometryError(
            f"nesting check failed: slices of {len(bad)} layers (first: {bad[:5]}) are not "
            f"nested in projection as their cone direction requires"
        )


# ----------------------------------------------------------------- deviation


def surface_distance(layered: LayeredMesh, vertices) -> np.ndarray:
    """(n,) distance of every optimised vertex to the input surface, mm."""
    import trimesh

    mesh = trimesh.Trimesh(np.asarray(layered.vertices), np.asarray(layered.faces), process=False)
    _, dist, _ = trimesh.proximity.closest_point(mesh, np.asarray(vertices, float))
    return np.asarray(dist, float)


# ----------------------------------------------------------------- public API


def build_problem(layered: LayeredMesh, segmentation: Segmentation, *, a_min: float,
                  w_prox: float = 1.0, w_smooth: float = 0.1, w_sim: float = 1.0,
                  margin: float = MARGIN, form: str = "area",
                  convexify: bool = True, slice_orientation: bool = True,
                  scaffold: bool = False, z=None) -> ShapeProblem:
    """The oracle for ``layered`` with the f of ``segmentation`` (energies normalised).

    ``slice_orientation`` adds one row per slice triangle (the E_sim triangulation): it must
    keep its orientation and ≥ ``SLICE_MIN`` of its area, so slice loops cannot fold over
    themselves — the face slopes alone allowed that on real meshes (verify_shape rejected
    self-intersecting slices). ``scaffold`` adds the same rows for the triangles between the
    loops of a plane (``energies.scaffold_triangles``) so separate loops cannot overlap
    (experimental, off: on cheburashka it made IPOPT far slower). ``z`` (n,) replaces the
    fixed heights (``monotone.monotone_heights``); the input's by default.
    """
    v, f = layered.vertices, layered.faces
    if z is not None:
        v = np.column_stack([v[:, :2], np.asarray(z, float)])
    ell = en.length_scale(v, f)
    terms, weights = [], []
    if w_prox:
        terms.append(en.e_prox(v, f, scale=ell))
        weights.append(w_prox)
    if w_smooth:
        terms.append(en.e_smooth(v, f, scale=ell))
        weights.append(w_smooth)
    tris = en.slice_triangles(layered) if (w_sim or slice_orientation) else None
    if w_sim:
        terms.append(en.e_sim(layered, tris=tris))
        weights.append(w_sim)
    if not terms:
        raise SolverError("all energy weights are zero; give --w-prox > 0")
    energy = en.combined(terms, weights)
    face_f = segmentation.face_f(layered)
    rows = None
    if slice_orientation and form == "area":
        rows = tris
        if scaffold:
            e = v[f] - v[f[:, [1, 2, 0]]]
            edge = float(np.median(np.linalg.norm(e, axis=2)))
            rows = np.vstack([tris, en.scaffold_triangles(layered, max_edge=SCAFFOLD_EDGE * edge)])
    return ShapeProblem(v, f, face_f, energy, a_min=a_min + margin, form=form,
                        convexify=convexify, slice_tris=rows)


def polish(problem: ShapeProblem, x, a_min: float, *, rings: int = 2, rounds: int = 3,
           max_iter: int = 200) -> np.ndarray:
    """Repair the few faces a stalled solve leaves infeasible, moving only vertices near them.

    IPOPT can stall with a handful of faces caught while flipping through zero area. Here the
    vertices within ``rings`` rings of the bad faces move and everything else is held (the
    fixed 1-ring neighbours enter as variables with equal bounds); the local objective is
    the full energy restricted to them (the completed square of E with the rest held), the
    constraints are those of every face touching a moving vertex. Each round widens the
    region by one ring. Returns the repaired x (or ``x`` unchanged when it did not help).
    """
    x = np.array(x, float)
    faces = problem.faces
    n = problem.n_vars // 2
    margin = problem.a_min - a_min
    for k in range(rounds):
        bad = ~(problem.fnz(x) >= a_min)
        if not bad.any():
            break
        moving = np.zeros(n, bool)
        moving[faces[bad].ravel()] = True
        for _ in range(rings + k):
            moving[faces[moving[faces].any(axis=1)].ravel()] = True
        touched = moving[faces].any(axis=1)
        sub_v = np.unique(faces[touched].ravel())
        local = -np.ones(n, np.int64)
        local[sub_v] = np.arange(len(sub_v))
        sub_f = local[faces[touched]]
        var = np.concatenate([sub_v, sub_v + n])
        rest = np.setdiff1d(np.arange(2 * n), var)
        Q = problem.energy.Q.tocsr()
        Qss = Q[var][:, var].tocsc()
        d_rest = x[rest] - problem.energy.u0[rest]
        b = Q[var][:, rest] @ d_rest
        from scipy.sparse.linalg import spsolve

        centre = problem.energy.u0[var] - spsolve(Qss, b)
        energy = en.QuadraticEnergy("polish", Qss.tocsr(), centre)
        verts = np.array(problem.vertices[sub_v])
        verts[:, 0], verts[:, 1] = x[sub_v], x[sub_v + n]
        sub = ShapeProblem(verts, sub_f, problem.face_f[touched], energy, a_min=a_min + margin,
                           form=problem.form, convexify=problem.convexify)
        sub.row_scale = problem.row_scale[: len(faces)][touched]
        sub.obj_scaling = problem.obj_scaling
        xs = en.stack_xy(verts)
        free = np.concatenate([moving[sub_v], moving[sub_v]])
        lb = np.where(free, -2e19, xs)
        ub = np.where(free, 2e19, xs)
        stop = FeasibleStop(sub, a_min)
        res = solve_ipopt(sub, x0=xs, max_iter=max_iter, stop=stop, lb=lb, ub=ub)
        cand = x.copy()
        cand[var] = np.where(free, res.x, xs)
        if np.sum(~(problem.fnz(cand) >= a_min)) < np.sum(bad):
            x = cand
    return x


def _check_inputs(layered: LayeredMesh, segmentation: Segmentation, a_min: float) -> None:
    if not 0.0 < a_min < 1.0:
        raise SolverError(
            f"a_min must lie in (0, 1) (it is the smallest f·n_z), got {a_min:g}; try 0.05-0.3"
        )
    if len(segmentation.f) != layered.n_layers:
        raise SolverError(
            f"segmentation has {len(segmentation.f)} layers but the mesh has {layered.n_layers}; "
            "segment this layered mesh again"
        )
    v = layered.vertices[layered.faces]
    flat = np.ptp(v[:, :, 2], axis=1) <= 0
    c = cross_products(layered.vertices, layered.faces)
    wrong = flat & (segmentation.face_f(layered) * c[:, 2] < 0)
    if wrong.any():
        raise SolverError(
            f"{int(wrong.sum())} horizontal faces point against their layer's f, which moving "
            "x, y cannot fix; try more cones or more slices"
        )


def optimize_shape(layered: LayeredMesh, segmentation: Segmentation, *, a_min: float = 0.2,
                   w_prox: float = 1.0, w_smooth: float = 0.1, w_sim: float = 1.0,
                   max_iter: int = 300, max_seconds: float = 600.0,
                   stages=None) -> ConeShape:
    """Move x, y so every face satisfies f_t n_t^z ≥ a_min, staying close to the input.

    Parameters
    ----------
    layered : the layered input (spring frame, mm)
    segmentation : f per layer
    a_min : smallest allowed f·n_z (paper eq. 8), in (0, 1)
    w_prox, w_smooth, w_sim : weights of the normalised energies (see ``energies``)
    max_iter, max_seconds : IPOPT iteration and CPU-time limits
    stages : optional ``springcam.stages.Stages`` timer

    Raises
    ------
    SolverError : when no verified feasible shape was found (with what to try).
    """
    stages = stages if stages is not None else Stages()
    _check_inputs(layered, segmentation, a_min)
    with stages.stage("shape: setup"):
        z_in, respread = monotone_heights(layered)
        if len(respread):
            log.info("heights between slices re-spread in %d layers (dents, bumps)", len(respread))
    weights = dict(w_prox=w_prox, w_smooth=w_smooth, w_sim=w_sim)
    try:
        return _attempt(layered, segmentation, z_in, a_min, weights, max_iter, max_seconds,
                        stages, scaffold=False)
    except _NotNested as first:
        # a slot or a gap between loops was crossed: again, with the gaps held open
        log.info("%s; solving again with the narrow gaps between loops held open", first)
        try:
            return _attempt(layered, segmentation, z_in, a_min, weights, max_iter, max_seconds,
                            stages, scaffold=True)
        except _NotNested:
            raise SolverError(str(first)) from None


class _NotNested(SolverError):
    """The slopes hold but a slice loop crossed another (or itself)."""


def _attempt(layered, segmentation, z_in, a_min, weights, max_iter, max_seconds, stages, *,
             scaffold: bool) -> ConeShape:
    """One IPOPT solve (+ polish) and the verification; ``_NotNested`` if only nesting fails."""
    with stages.stage("shape: setup"):
        problem = build_problem(layered, segmentation, a_min=a_min, z=z_in, scaffold=scaffold,
                                **weights)
    with stages.stage("shape: ipopt"):
        nest_tol = max(1e-6 * float(np.ptp(layered.vertices, axis=0).max()), tol.NESTING_MM)

        def nested(x) -> bool:
            v = en.unstack_xy(x, z_in)
            return not nesting_violations(v, layered, segmentation.f, tol_mm=nest_tol)

        result = solve_ipopt(problem, max_iter=max_iter, max_seconds=max_seconds,
                             stop=FeasibleStop(problem, a_min, accept=nested))
    log.info("IPOPT: %s (%s) after %d iterations, %.2f s", result.status, result.message,
             result.iterations, result.seconds)
    bad = ~(problem.fnz(result.x) >= a_min)
    if 0 < bad.sum() <= max(10, 0.002 * len(bad)):
        with stages.stage("shape: polish"):
            x = polish(problem, result.x, a_min)
        log.info("polish: %d → %d infeasible faces", bad.sum(), np.sum(~(problem.fnz(x) >= a_min)))
        if np.all(problem.fnz(x) >= a_min):
            result = dataclasses.replace(result, x=x, status=f"{result.status}+polished")
    advice = "try more cones, a smaller --a-min, or more slices"
    if not np.all(np.isfinite(result.x)):
        raise SolverError(f"shape optimisation failed ({result.status}); {advice}")
    with stages.stage("shape: verify"):
        vertices = en.unstack_xy(result.x, z_in)
        face_f = segmentation.face_f(layered)
        fnz = face_fnz(vertices, layered.faces, face_f)
        disp = np.linalg.norm(vertices - layered.vertices, axis=1)
        min_fnz = float(np.nanmin(fnz)) if np.isfinite(fnz).any() else float("nan")
        shape = ConeShape(
            layered=layered,
            segmentation=segmentation,
            vertices=vertices,
            face_f=face_f,
            a_min=float(a_min),
            min_fnz=min_fnz,
            displacement=disp,
            max_deviation_mm=float(disp.max(initial=0.0)),
            mean_deviation_mm=float(disp.mean()) if len(disp) else 0.0,
            iterations=result.iterations,
            solver_status=result.status + ("+gaps" if scaffold else ""),
        )
        try:
            verify_shape(shape)
        except GeometryError as exc:
            if min_fnz < a_min - tol.FEASIBILITY or not np.isfinite(min_fnz):
                raise SolverError(
                    f"shape optimisation found no feasible shape (IPOPT: {result.status}, "
                    f"min f·n_z = {min_fnz:.3f} < {a_min:g}); {advice}"
                ) from None
            if not scaffold and "nesting" in str(exc):
                raise _NotNested(f"optimised shape rejected: {exc}; {advice}") from None
            raise SolverError(f"optimised shape rejected: {exc}; {advice}") from None
    if result.status not in ("optimal", "acceptable", "converged", "stalled+polished"):
        log.warning("IPOPT stopped with %s but the shape is feasible; using it", result.status)
    with stages.stage("shape: deviation"):
        dist = surface_distance(layered, vertices)
    return dataclasses.replace(
        shape,
        surface_max_mm=float(dist.max(initial=0.0)),
        surface_mean_mm=float(dist.mean()) if len(dist) else 0.0,
    )
