"""Immutable values passed between the geometry stages.

intake → ``InputMesh`` · axis search → ``AxisChoice`` · layering → ``LayeredMesh`` ·
segmentation → ``Segmentation`` · shape optimisation → ``ConeShape`` · springs → ``SpringSet``.
Arrays are read-only (``typed.frozen``); a stage never edits its input, it returns a new value.
All coordinates after intake's orientation step are in the *spring frame*: millimetres,
z along the spring axis, the bottom of the shape at z = 0.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from springcam.typed import FloatArray, IntArray, frozen


@dataclass(frozen=True)
class InputMesh:
    """A repaired, closed, single-body triangle mesh in the input's own units (see ``unit``).

    vertices : (n, 3) float
    faces : (m, 3) int, outward (counter-clockwise seen from outside)
    source : file name it came from
    repairs : human-readable list of what intake fixed (merged vertices, filled holes, …)
    unit : file units per stored unit: intake moves and rescales (by a power of two) a mesh
           whose magnitudes are beyond its tolerances (``intake.normalize_magnitude``)
    origin : (3,) float, where the stored origin lies in the file: file = stored·unit + origin
    working : the working copy (``intake.working_copy``: quadric decimation to a fixed
        budget, closed and one body) that the axis search and the layering use, so their
        cost does not grow with the input; None when this mesh is small enough to be its
        own working copy (``work`` gives whichever applies)
    sample : (k, 3) area-weighted points on *this* full surface, input units
        (``intake.surface_sample``), for measuring fidelity against the full input without
        its millions of faces; None: not taken (``pipeline.Analysis.reference_points``
        takes one then)
    """

    vertices: FloatArray
    faces: IntArray
    source: str = ""
    repairs: tuple[str, ...] = ()
    unit: float = 1.0
    origin: FloatArray = (0.0, 0.0, 0.0)
    working: InputMesh | None = field(default=None, repr=False, compare=False)
    sample: FloatArray | None = field(default=None, repr=False, compare=False)

    def __post_init__(self):
        object.__setattr__(self, "vertices", frozen(self.vertices, np.float64))
        object.__setattr__(self, "origin", frozen(np.reshape(self.origin, 3), np.float64))
        object.__setattr__(self, "faces", frozen(self.faces, np.int64))
        if self.sample is not None:
            object.__setattr__(self, "sample", frozen(self.sample, np.float64))

    @property
    def work(self) -> InputMesh:
        """The mesh the axis search and layering run on: ``working`` or this one."""
        return self if self.working is None else self.working


@dataclass(frozen=True)
class SpringFrame:
    """Rigid map input → spring frame, plus the uniform scale to millimetres.

    ``p_spring = scale * (rotation @ p_input) + offset``; ``rotation`` maps ``axis`` to +z.
    """

    axis: FloatArray  # (3,) unit vector in input coordinates
    rotation: FloatArray  # (3, 3)
    scale: float
    offset: FloatArray  # (3,)

    def __post_init__(self):
        object.__setattr__(self, "axis", frozen(self.axis, np.float64))
        object.__setattr__(self, "rotation", frozen(self.rotation, np.float64))
        object.__setattr__(self, "offset", frozen(self.offset, np.float64))

    def to_spring(self, points) -> np.ndarray:
        """(n, 3) input points → (n, 3) spring-frame points (mm)."""
        p = np.asarray(points, dtype=np.float64)
        return self.scale * p @ self.rotation.T + self.offset

    def scaled(self, s: float) -> SpringFrame:
        """The same frame with every spring-frame length times ``s`` (the object s times as
        high, its base still on z = 0)."""
        return SpringFrame(axis=self.axis, rotation=self.rotation, scale=self.scale * s,
                           offset=self.offset * s)

    def to_input(self, points) -> np.ndarray:
        """(n, 3) spring-frame points (mm) → (n, 3) input points."""
        p = np.asarray(points, dtype=np.float64)
        return ((p - self.offset) / self.scale) @ self.rotation


@dataclass(frozen=True)
class AxisCandidate:
    """One scored direction. ``score`` = mismatch + part_weight·(parts − 1), lower is better."""

    axis: FloatArray  # (3,) unit, upper hemisphere
    mismatch: float
    switches: int
    parts: int = 1  # lower bound on packable parts of this direction's segmentation
    score: float = float("nan")

    def __post_init__(self):
        if self.score != self.score:  # NaN: no part penalty given
            object.__setattr__(self, "score", float(self.mismatch))


@dataclass(frozen=True)
class AxisChoice:
    """Result of the axis search: the best direction and the runner-ups (best first)."""

    best: AxisCandidate
    runner_ups: tuple[AxisCandidate, ...]
    directions_tried: int
    scored_faces: int = 0  # faces of the (decimated) mesh the directions were scored on
    searched_faces: int = 0  # faces of the mesh handed to the search (before that decimation)


@dataclass(frozen=True)
class ReviewedAxis:
    """One axis a plan compared by the fit of its shape: fidelity p95 and mean as fractions
    of H, or the one-line reason it gave no verified shape (then both are None)."""

    label: str  # "searched", "runner-up 2", "input z"
    axis: tuple[float, float, float]
    p95_rel: float | None = None
    mean_rel: float | None = None
    error: str | None = None


@dataclass(frozen=True)
class AxisReview:
    """Why a plan's axis is, or is not, the searched one: the axis score sees slopes and
    parts, not fit, so a searched axis whose shape stays far from the input is compared
    with other axes by their shapes' fidelity. ``rows[0]`` is the searched axis."""

    rows: tuple[ReviewedAxis, ...]
    chosen: int  # index into rows

    @property
    def switched(self) -> bool:
        return self.chosen != 0


@dataclass(frozen=True)
class Slice:
    """One closed loop of horizontal edges on one plane (one connected component).

    plane : index into ``LayeredMesh.heights``
    loop : (k,) int vertex indices in order (closed: last connects to first),
           counter-clockwise seen from +z for outer boundaries
    below, above : layer ids on each side (-1 if none)
    """

    plane: int
    loop: IntArray
    below: int
    above: int

    def __post_init__(self):
        object.__setattr__(self, "loop", frozen(self.loop, np.int64))


@dataclass(frozen=True)
class LayeredMesh:
    """A mesh whose faces each lie in exactly one layer (paper 4.1).

    vertices : (n, 3) float, spring frame (mm)
    faces : (m, 3) int, outward
    heights : (L,) float, ascending z of the slice planes
    face_layer : (m,) int, layer id of every face
    layer_slab : (nl,) int, slab k of each layer: between heights[k-1] and heights[k];
                 slab 0 is the bottom cap below heights[0], slab L the top cap above heights[-1]
    vertex_plane : (n,) int, plane index of a vertex on a plane, -1 if strictly between two
    slices : every slice loop
    layer_pairs : (p, 2) int, adjacent layers (they share a slice), lower layer first
    """

    vertices: FloatArray
    faces: IntArray
    heights: FloatArray
    face_layer: IntArray
    layer_slab: IntArray
    vertex_plane: IntArray
    slices: tuple[Slice, ...]
    layer_pairs: IntArray

    def __post_init__(self):
        for name, dtype in (
            ("vertices", np.float64),
            ("faces", np.int64),
            ("heights", np.float64),
            ("face_layer", np.int64),
            ("layer_slab", np.int64),
            ("vertex_plane", np.int64),
            ("layer_pairs", np.int64),
        ):
            object.__setattr__(self, name, frozen(getattr(self, name), dtype))
        if self.layer_pairs.size == 0:
            object.__setattr__(self, "layer_pairs", frozen(np.zeros((0, 2)), np.int64))

    @property
    def n_layers(self) -> int:
        return int(self.layer_slab.shape[0])

    def scaled(self, s: float) -> LayeredMesh:
        """Every length times ``s`` about the origin: the same layers, slices and pairs (a
        vertex on a plane stays exactly on it: both are multiplied by the same number)."""
        return replace(self, vertices=self.vertices * s, heights=self.heights * s)

    def layer_normal_z(self) -> np.ndarray:
        """(nl,) Σ_t A_t n_t^z per layer (area-weighted z of the normals)."""
        v, f = self.vertices, self.faces
        cross = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
        return np.bincount(self.face_layer, weights=0.5 * cross[:, 2], minlength=self.n_layers)


@dataclass(frozen=True)
class Segmentation:
    """f_l ∈ {−1, +1} per layer (−1 expanding / down-facing, +1 contracting / up-facing).

    mismatch : −Σ_l f_l Σ_{t∈l} A_t n_t^z / A_total (lower is better, ≥ −1); end caps count
               as matched whatever f their layer has
    switches : adjacent layer pairs with different f
    branches : tuple of layer-id chains, one per branch of the layer graph (bottom to top)
    parts_lower_bound : one part per run of equal f along each branch
    end_caps : (c,) int, faces lying on the bottom or top plane of the shape (a flat base or
               top). No winding lies on them, so they are left out of the segmentation and
               need no slope constraint: their f·n_z may be −1 (see geometry.segmentation).
    """

    f: IntArray  # (nl,)
    cones: int  # the K used (≥ the K asked when the caps need more, see segmentation)
    mismatch: float
    switches: int
    branches: tuple[tuple[int, ...], ...]
    parts_lower_bound: int
    end_caps: IntArray = field(default_factory=lambda: frozen(np.zeros(0), np.int64))
    cones_asked: int | None = None  # the K asked for (None: the same as ``cones``)

    def __post_init__(self):
        if self.cones_asked is None:
            object.__setattr__(self, "cones_asked", int(self.cones))
        object.__setattr__(self, "f", frozen(self.f, np.int64))
        object.__setattr__(self, "end_caps", frozen(self.end_caps, np.int64))

    def face_f(self, layered: LayeredMesh) -> np.ndarray:
        """(m,) f of every face: its layer's f; an end cap keeps its own sign(n_z), so
        f·n_z = 1 there and slope checks and constraints hold on it as it is."""
        out = self.f[layered.face_layer]
        if len(self.end_caps):
            v, tri = layered.vertices, layered.faces[self.end_caps]
            cz = np.cross(v[tri[:, 1]] - v[tri[:, 0]], v[tri[:, 2]] - v[tri[:, 0]])[:, 2]
            out = out.copy()
            out[self.end_caps] = np.where(cz >= 0, 1, -1)
        return out


@dataclass(frozen=True)
class ConeShape:
    """The optimised shape: the layered mesh with moved x, y.

    z is unchanged on every slice; between slices it may be evened out inside layers with
    dents or bumps thinner than a layer (``geometry.monotone``).

    vertices : (n, 3) optimised spring-frame positions; ``layered.vertices`` is the input
    face_f : (m,) int f of every face
    a_min : the slope bound the shape satisfies (min_t f_t n_t^z ≥ a_min)
    min_fnz : measured min_t f_t n_t^z
    displacement : (n,) float, |Δ| of every vertex (3D), mm
    max_deviation_mm, mean_deviation_mm : max / mean of ``displacement``
    surface_max_mm, surface_mean_mm : max / mean distance of the optimised vertices to the
        input surface (NaN if not measured)
    optimizer : "projection" (``geometry.projection``: a derived mesh, re-layered) or "ipopt"
        (``geometry.shape_opt``: the layered input with moved x, y)
    fallbacks : what had to be tried again before this shape verified (empty: nothing)
    fidelity : ``geometry.fidelity.Fidelity`` input ↔ this shape (None: not measured)
    slope_pad : projection only: how much steeper than a_min its fields were projected
        (``projection.SLOPE_PADS``; NaN: not a projection)
    lost_area : projection only: the share of the derived mesh's area left out, pieces that
        nothing could hold (``projection.one_body``)
    """

    layered: LayeredMesh
    segmentation: Segmentation
    vertices: FloatArray
    face_f: IntArray
    a_min: float
    min_fnz: float
    displacement: FloatArray
    max_deviation_mm: float
    mean_deviation_mm: float
    iterations: int
    solver_status: str
    surface_max_mm: float = float("nan")
    surface_mean_mm: float = float("nan")
    optimizer: str = "ipopt"
    fallbacks: tuple[str, ...] = ()
    fidelity: object = None
    slope_pad: float = float("nan")
    lost_area: float = 0.0

    def __post_init__(self):
        object.__setattr__(self, "vertices", frozen(self.vertices, np.float64))
        object.__setattr__(self, "face_f", frozen(self.face_f, np.int64))
        object.__setattr__(self, "displacement", frozen(self.displacement, np.float64))


@dataclass(frozen=True)
class SubSpring:
    """One flat-packable piece of a spring (f constant along it).

    points : (n, 3) float, 3D polyline in the spring frame (mm), z increasing
    flat : (n, 2) float, its projection to xy (the curve cut from the sheet)
    f : +1 contracting (upper windings inside lower), −1 expanding
    """

    id: str
    spring_id: str
    points: FloatArray
    flat: FloatArray
    f: int
    turns: float
    length_mm: float
    z_range: tuple[float, float]
    layers: tuple[int, ...]
    min_gap_mm: float
    phi: FloatArray | None = None  # (n,) winding parameter (turns from the spring's start)

    def __post_init__(self):
        object.__setattr__(self, "points", frozen(self.points, np.float64))
        object.__setattr__(self, "flat", frozen(self.flat, np.float64))
        if self.phi is not None:
            object.__setattr__(self, "phi", frozen(self.phi, np.float64))


@dataclass(frozen=True)
class Spring:
    """The spring of one branch of the layer graph, split into sub-springs bottom to top.

    axis_xy : (2,) a point the spring winds around (used to place holder plates)
    """

    id: str
    sub_springs: tuple[SubSpring, ...]
    axis_xy: FloatArray = field(default_factory=lambda: frozen(np.zeros(2)))
    clockwise: bool = False
    # the layout that was kept: where its windings cross the seam (turns after the first
    # try), how fast the labels relax (turns per perimeter; 0: even in arc length), and
    # how many layouts were tried before it (1: the first one packed), and in how many
    # layers it winds less densely than the relaxation asked, to keep g between windings,
    # and its widest winding spacing there (mm; 0: none widened; more than h where a layer
    # at the slope bound needed it, see springs.MAX_WIDEN)
    phase_turns: float = 0.0
    relax_turns: float | None = None
    tries: int = 1
    widened: int = 0
    widest_mm: float = 0.0

    def __post_init__(self):
        object.__setattr__(self, "axis_xy", frozen(self.axis_xy, np.float64))


@dataclass(frozen=True)
class SpringSet:
    """All springs of a shape with the parameters they were built with."""

    springs: tuple[Spring, ...]
    d: float
    g: float
    h: float
    a_min: float
    # the packability proof computed while winding (``springs.SubSpringCheck`` per
    # sub-spring, in ``sub_springs`` order; ``verify_springs`` reports it), and whether
    # every sub-spring also passed the ``accept`` test (None: none was given); accepted_by
    # names that test for a later stage (the pipeline: the spring ``Profile`` its CAM test
    # used, so that CAM does not run the same test again)
    proof: tuple | None = None
    accepted: bool | None = None
    accepted_by: object = None

    @property
    def sub_springs(self) -> tuple[SubSpring, ...]:
        return tuple(s for spring in self.springs for s in spring.sub_springs)

    def without(self, ids) -> SpringSet:
        """The set without the sub-springs ``ids`` (a spring left with none goes; the proof
        keeps the checks of the rest, in order)."""
        ids = set(ids)
        proof = None if self.proof is None else tuple(
            c for s, c in zip(self.sub_springs, self.proof, strict=True) if s.id not in ids)
        springs = tuple(replace(sp, sub_springs=tuple(s for s in sp.sub_springs
                                                      if s.id not in ids))
                        for sp in self.springs)
        return replace(self, springs=tuple(sp for sp in springs if sp.sub_springs), proof=proof)
