"""Mesh intake: read a file, repair what can be repaired, refuse the rest with one line.

``load_mesh`` reads OBJ, STL, PLY, OFF, GLB/GLTF and 3MF (trimesh, ``process=False``, scenes
concatenated), then ``repair_mesh``:

1. refuse NaN/inf coordinates and meshes without triangles;
2. merge vertices by position (ignoring texture coordinates and normals: UV seams split
   vertices in OBJ files, e.g. spot.obj is 13 bodies until they are merged);
3. drop degenerate and duplicate faces and stray fragments of fewer than 4 faces;
4. refuse flat (zero-thickness) meshes;
5. make the winding consistent, fill small holes (``fill_small_holes``: each boundary loop
   whose extent is at most ``hole_fraction`` of the bounding-box diagonal is triangulated
   in its best-fit plane by ear clipping), orient normals outward;
6. refuse meshes still open, non-manifold meshes, and several bodies unless they are
   merged by a union (manifold3d) or ``largest_body`` keeps the biggest.

``solidify=RES`` first rebuilds a closed surface from the generalized winding number on a
grid of RES cells along the longest side (marching cubes + Taubin smoothing), for messy
scans and models made of open, overlapping pieces.
"""

from __future__ import annotations

import logging
import warnings
from pathlib import Path

import numpy as np

from springcam.errors import GeometryError, InputError
from springcam.geometry.model import InputMesh
from springcam.options import RANGES

log = logging.getLogger(__name__)

#: file suffixes load_mesh reads
FORMATS = (".obj", ".stl", ".ply", ".off", ".glb", ".gltf", ".3mf")
#: a boundary loop is a "small hole" if its extent is at most this fraction of the bbox diagonal
HOLE_FRACTION = 0.25
#: thickness (smallest principal extent) below this fraction of the diagonal is "flat"
FLAT_FRACTION = 1e-6
#: bodies with fewer faces than this cannot enclose a volume and are dropped as strays
MIN_BODY_FACES = 4
#: accepted range of solidify resolutions (``options.RANGES["solidify"]``, the one definition)
SOLIDIFY_RANGE = (int(RANGES["solidify"].lo), int(RANGES["solidify"].hi))


def import_gpytoolbox():
    """``import gpytoolbox`` without the DeprecationWarning its import chain emits (it reaches
    for ``scipy.ndimage.filters``), which ``-W error`` / pytest's filterwarnings turn fatal."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        import gpytoolbox
    return gpytoolbox


# --------------------------------------------------------------------------- reading


def read_mesh(path) -> tuple[np.ndarray, np.ndarray]:
    """Read a triangle mesh file as raw arrays, without any processing.

    Returns vertices (n, 3) float and faces (m, 3) int (scenes are concatenated with their
    transforms applied). Raises InputError for a missing, unknown or unreadable file.
    """
    import trimesh

    p = Path(path)
    if not p.exists():
        raise InputError(f"mesh file not found: {p}")
    if not p.is_file():
        raise InputError(f"expected a mesh file, found a folder: {p}")
    suffix = p.suffix.lower()
    if suffix not in FORMATS:
        raise InputError(
            f"unknown mesh format {suffix or '(no suffix)'!r} for {p.name}; "
            f"expected one of {', '.join(FORMATS)}"
        )
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            loaded = trimesh.load(str(p), process=False, force="mesh")
    except Exception as exc:  # trimesh raises anything from ValueError to BadZipFile
        reason = " ".join(str(exc).split())[:120] or type(exc).__name__
        raise InputError(
            f"cannot read {p.name} as {suffix[1:].upper()}: {reason}; "
            "is the file complete and in that format?"
        ) from None
    if isinstance(loaded, trimesh.Scene):  # force="mesh" normally concatenates already
        loaded = loaded.to_geometry() if hasattr(loaded, "to_geometry") else loaded.dump(concatenate=True)
    faces = getattr(loaded, "faces", None)
    vertices = getattr(loaded, "vertices", None)
    if faces is None or vertices is None or len(faces) == 0:
        raise InputError(
            f"{p.name} contains no triangles (empty, or not a valid {suffix[1:].upper()} file)"
        )
    vertices = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
    faces = np.asarray(faces, dtype=np.int64)
    if faces.ndim != 2 or faces.shape[1] != 3:
        raise InputError(f"{p.name}: expected triangles, found faces of shape {faces.shape}")
    if faces.min() < 0 or faces.max() >= len(vertices):
        raise InputError(f"{p.name} is corrupt: faces refer to vertices that do not exist")
    return vertices, faces


# --------------------------------------------------------------------------- magnitudes

#: extents (file units) the repairs' absolute tolerances work in (trimesh merges at 1e-8 and
#: rounds coordinates to int64 at 1e8 per unit); outside them, or farther than
#: ``SAFE_OFFSET`` from the origin, the mesh is moved and rescaled by a power of two first
SAFE_EXTENT = (1e-2, 1e6)
SAFE_OFFSET = 1e6
#: extent of a rescaled mesh (its units do not matter: the spring is scaled to --height)
NORMAL_EXTENT = 100.0
#: fewer float64 steps than this across the mesh: the shape was lost in rounding
MIN_STEPS = 1e4


def normalize_magnitude(vertices, faces, name: str = "mesh"
                        ) -> tuple[np.ndarray, float, np.ndarray, str]:
    """Vertices brought to magnitudes the repairs' tolerances work in, or a one-line refusal.

    Returns (vertices, unit, origin, note): ``file = stored * unit + origin``; unit 1, origin 0
    and note ""
    when the mesh is already in a safe range. Refuses an extent of 0 (all vertices in one
    point), an extent beyond float64 (inf), and coordinates so far from the origin (or so
    deep in the subnormals) that fewer than ``MIN_STEPS`` float64 values span the mesh. Non-finite
    coordinates are left for ``repair_mesh`` to refuse. Only vertices that faces use count.
    """
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    if not len(v) or not len(f) or not np.isfinite(v).all():
        return v, 1.0, np.zeros(3), ""
    used = np.unique(f)
    p = v[used]
    lo, hi = p.min(axis=0), p.max(axis=0)
    with np.errstate(over="ignore", invalid="ignore"):
        extent = float(np.max(hi - lo))
        centre = 0.5 * lo + 0.5 * hi  # no overflow near ±1.8e308
    magnitude = float(np.abs(p).max())
    size = f"coordinates up to {magnitude:.3g} spanning {extent:.3g}"
    if not np.isfinite(extent):
        raise InputError(
            f"{name}: its coordinates (up to {magnitude:.3g}) span more than float64 holds "
            "(1.8e308); scale the model down in the modelling tool"
        )
    if extent == 0.0:
        raise GeometryError(
            f"{name}: every vertex lies in one point (extent 0); "
            "the file has no shape to make a spring of"
        )
    if extent < MIN_STEPS * np.spacing(magnitude):
        raise InputError(
            f"{name}: its coordinates (up to {magnitude:.3g}) span only {extent:.3g}, fewer "
            f"than {MIN_STEPS:.0e} float64 steps: the shape is lost in rounding; "
            + ("scale the model up" if magnitude < 1e-300 else "move the model to the origin")
            + " in the modelling tool"
        )
    if SAFE_EXTENT[0] <= extent <= SAFE_EXTENT[1] and magnitude <= SAFE_OFFSET:
        return v, 1.0, np.zeros(3), ""
    unit = 2.0 ** np.round(np.log2(extent / NORMAL_EXTENT))  # exact: a power of two
    out = np.zeros_like(v)  # unused vertices are dropped by the repair; park them at 0
    out[used] = (p - centre) / unit
    note = (f"moved to the origin and rescaled by 2^{int(-np.log2(unit))} ({size}: beyond "
            "the repair tolerances; the spring is scaled to --height anyway)")
    return out, float(unit), centre, note


# --------------------------------------------------------------------------- boundary loops


def _directed_edges(faces):
    return faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)


def edge_counts(faces) -> tuple[int, int]:
    """(boundary edges, non-manifold edges) of a triangle mesh, by undirected edge use."""
    e = np.sort(_directed_edges(np.asarray(faces, dtype=np.int64)), axis=1)
    _, counts = np.unique(e, axis=0, return_counts=True)
    return int(np.count_nonzero(counts == 1)), int(np.count_nonzero(counts > 2))


def boundary_loops(faces) -> list[np.ndarray]:
    """Closed loops of boundary edges, each (k,) int, in the direction of the face winding.

    A boundary edge is a directed edge (a, b) of a face whose reverse (b, a) belongs to no
    face; the loops follow those edges, so a fill must use the reversed order.
    """
    faces = np.asarray(faces, dtype=np.int64)
    if not len(faces):
        return []
    e = _directed_edges(faces)
    n = int(faces.max()) + 1
    key = e[:, 0] * n + e[:, 1]
    rev = e[:, 1] * n + e[:, 0]
    bnd = e[~np.isin(rev, key)]
    if not len(bnd):
        return []
    nxt: dict[int, list[int]] = {}
    for a, b in bnd.tolist():
        nxt.setdefault(a, []).append(b)
    loops = []
    while nxt:
        start = next(iter(nxt))
        loop = [start]
        cur = start
        while True:
            outs = nxt.get(cur)
            if not outs:
                break
            b = outs.pop()
            if not outs:
                del nxt[cur]
            if b == start:
                break
            loop.append(b)
            cur = b
        if len(loop) >= 3:
            loops.append(np.asarray(loop, dtype=np.int64))
    return loops


def _ear_clip(pts2) -> list[tuple[int, int, int]] | None:
    """Ear clipping of a simple counter-clockwise polygon (k, 2); None if it gets stuck."""
    idx = list(range(len(pts2)))
    tris = []
    guard = 0
    while len(idx) > 3:
        k = len(idx)
        found = False
        P = pts2[idx]
        prev = np.roll(P, 1, axis=0)
        nxt = np.roll(P, -1, axis=0)
        turn = (P[:, 0] - prev[:, 0]) * (nxt[:, 1] - prev[:, 1]) - (P[:, 1] - prev[:, 1]) * (
            nxt[:, 0] - prev[:, 0]
        )
        # try the ears with the best (smallest) angle first: better shaped triangles
        for i in np.argsort(-turn):
            if turn[i] <= 1e-14 * (np.ptp(P) ** 2 + 1e-300):
                break
            a, b, c = prev[i], P[i], nxt[i]
            others = np.delete(P, [(i - 1) % k, i, (i + 1) % k], axis=0)
            if len(others):
                d1 = (others[:, 0] - a[0]) * (b[1] - a[1]) - (others[:, 1] - a[1]) * (b[0] - a[0])
                d2 = (others[:, 0] - b[0]) * (c[1] - b[1]) - (others[:, 1] - b[1]) * (c[0] - b[0])
                d3 = (others[:, 0] - c[0]) * (a[1] - c[1]) - (others[:, 1] - c[1]) * (a[0] - c[0])
                inside = (d1 <= 0) & (d2 <= 0) & (d3 <= 0)
                if inside.any():
                    continue
            tris.append((idx[(i - 1) % k], idx[i], idx[(i + 1) % k]))
            del idx[i]
            found = True
            break
        guard += 1
        if not found or guard > 10 * len(pts2):
            return None
    tris.append((idx[0], idx[1], idx[2]))
    return tris


def triangulate_loop(points) -> tuple[np.ndarray, bool]:
    """Triangulate a closed 3D loop (k, 3) keeping its order's orientation.

    The loop is projected onto its best-fit plane and ear-clipped; if the projection is not
    a simple polygon, it is fanned around its centroid instead. Returns (t, 3) int indices
    into the loop (index k means the added centroid) and whether a centroid was added.
    """
    pts = np.asarray(points, dtype=np.float64)
    k = len(pts)
    c = pts.mean(axis=0)
    _, _, vt = np.linalg.svd(pts - c, full_matrices=False)
    uv = (pts - c) @ vt[:2].T
    area = 0.5 * np.sum(uv[:, 0] * np.roll(uv[:, 1], -1) - np.roll(uv[:, 0], -1) * uv[:, 1])
    if area < 0:
        uv[:, 1] = -uv[:, 1]
    tris = _ear_clip(uv) if k > 3 else [(0, 1, 2)]
    if tris is not None:
        return np.asarray(tris, dtype=np.int64), False
    fan = np.column_stack([np.arange(k), np.roll(np.arange(k), -1), np.full(k, k)])
    return fan, True


def fill_small_holes(vertices, faces, *, max_extent: float) -> tuple[np.ndarray, np.ndarray, list[float]]:
    """Close every boundary loop whose extent is at most ``max_extent``.

    vertices : (n, 3) float; faces : (m, 3) int, consistently wound
    Returns (vertices, faces, extents of the filled loops). New faces continue the winding
    of their neighbours (they use the boundary edges reversed).
    """
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    new_faces, new_verts, filled = [], [], []
    n = len(v)
    for loop in boundary_loops(f):
        pts = v[loop]
        extent = float(np.ptp(pts, axis=0).max())
        if extent > max_extent:
            continue
        order = loop[::-1]  # reversed: the fill uses each boundary edge backwards
        tris, centre = triangulate_loop(v[order])
        ids = order
        if centre:
            ids = np.append(order, n + len(new_verts))
            new_verts.append(v[order].mean(axis=0))
        new_faces.append(ids[tris])
        filled.append(extent)
    if new_faces:
        f = np.vstack([f, *new_faces])
    if new_verts:
        v = np.vstack([v, np.asarray(new_verts)])
    return v, f, filled


# --------------------------------------------------------------------------- solidify


def solidify_mesh(vertices, faces, resolution: int) -> tuple[np.ndarray, np.ndarray]:
    """Closed surface rebuilt from the generalized winding number (inside where w > 1/2).

    resolution : grid cells along the longest side of the bounding box. Returns the
    marching-cubes surface (lightly Taubin-smoothed), outward, vertices in input units.
    """
    gpytoolbox = import_gpytoolbox()
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    lo, hi = v.min(axis=0), v.max(axis=0)
    step = float((hi - lo).max()) / resolution
    if not step > 0:
        raise GeometryError("cannot solidify a mesh of zero size")
    pad = 2
    axes = [lo[i] - pad * step + step * np.arange(int(np.ceil((hi[i] - lo[i]) / step)) + 2 * pad + 1) for i in range(3)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    wn = np.asarray(gpytoolbox.fast_winding_number(grid, v, f.astype(np.int32)), dtype=np.float64)
    field = np.abs(wn).reshape(tuple(len(a) for a in axes))
    if field.max() <= 0.5:
        raise GeometryError(
            "solidify found no inside: the surface does not enclose any volume at this "
            "resolution; try a higher --solidify resolution"
        )
    return grid_surface(field, [a[0] for a in axes], (step, step, step))


def grid_surface(field, origin, spacing, level: float = 0.5) -> tuple[np.ndarray, np.ndarray]:
    """The ``level`` surface of a scalar grid (marching cubes, lightly Taubin-smoothed),
    outward; ``origin`` is where voxel (0, 0, 0) sits, ``spacing`` the voxel size per axis."""
    import trimesh
    from skimage.measure import marching_cubes

    verts, tris, _, _ = marching_cubes(field, level=level, spacing=tuple(spacing))
    verts = verts + np.asarray(origin, dtype=np.float64)
    mesh = trimesh.Trimesh(verts, tris, process=False)
    mesh.merge_vertices()
    mesh.update_faces(mesh.nondegenerate_faces())
    mesh.remove_unreferenced_vertices()
    trimesh.smoothing.filter_taubin(mesh, lamb=0.5, nu=0.53, iterations=6)
    v, f = np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces, dtype=np.int64)
    if _signed_volume(v, f) < 0:  # marching cubes winds the other way round
        f = f[:, ::-1].copy()
    return v, f


# --------------------------------------------------------------------------- repair


def _components(faces) -> np.ndarray:
    """(m,) body label of every face (faces sharing an edge are in one body)."""
    import trimesh
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    m = len(faces)
    adj = trimesh.graph.face_adjacency(faces=faces)
    graph = coo_matrix((np.ones(len(adj)), (adj[:, 0], adj[:, 1])), shape=(m, m))
    return connected_components(graph, directed=False)[1]


def _signed_volume(v, f) -> float:
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    return float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0)


def _union(bodies) -> tuple[np.ndarray, np.ndarray] | None:
    """Union of closed bodies [(v, f), …] with manifold3d; None if it is not one solid."""
    import manifold3d

    parts = []
    for v, f in bodies:
        m = manifold3d.Manifold(
            manifold3d.Mesh(
                vert_properties=np.asarray(v, dtype=np.float32),
                tri_verts=np.asarray(f, dtype=np.uint32),
            )
        )
        if m.status() != manifold3d.Error.NoError or m.is_empty():
            return None
        parts.append(m)
    union = manifold3d.Manifold.batch_boolean(parts, manifold3d.OpType.Add)
    if union.is_empty() or len(union.decompose()) != 1:
        return None
    out = union.to_mesh()
    return np.asarray(out.vert_properties, dtype=np.float64)[:, :3], np.asarray(out.tri_verts, dtype=np.int64)


def _pct(x) -> str:
    return f"{100 * x:.1f}%"


def repair_mesh(
    vertices,
    faces,
    *,
    name: str = "mesh",
    largest_body: bool = False,
    hole_fraction: float = HOLE_FRACTION,
) -> tuple[np.ndarray, np.ndarray, tuple[str, ...]]:
    """Repair a raw triangle mesh into one closed, outward, single-body mesh.

    vertices : (n, 3) float; faces : (m, 3) int
    Returns (vertices, faces, repairs) or raises InputError/GeometryError (one line).
    """
    import trimesh

    repairs: list[str] = []
    v = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
    f = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    if not len(f) or not len(v):
        raise InputError(f"{name} contains no triangles")
    if not np.isfinite(v).all():
        bad = int(np.count_nonzero(~np.isfinite(v).all(axis=1)))
        raise InputError(
            f"{name} has {bad} vertices with NaN or infinite coordinates; "
            "re-export it from the modelling tool"
        )

    mesh = trimesh.Trimesh(v, f, process=False, validate=False)
    n0 = len(np.unique(f))
    mesh.merge_vertices(merge_tex=True, merge_norm=True)
    merged = n0 - len(np.unique(mesh.faces))
    if merged > 0:
        repairs.append(f"merged {merged} coincident vertices (ignoring texture coordinates and normals)")

    keep = mesh.nondegenerate_faces()
    if not keep.all():
        mesh.update_faces(keep)
        repairs.append(f"removed {int((~keep).sum())} degenerate faces")
    uniq = mesh.unique_faces()
    if not uniq.all():
        mesh.update_faces(uniq)
        repairs.append(f"removed {int((~uniq).sum())} duplicate faces")
    mesh.remove_unreferenced_vertices()
    if not len(mesh.faces):
        raise InputError(f"{name} has only degenerate triangles (zero area)")

    labels = _components(mesh.faces)
    sizes = np.bincount(labels)
    stray = sizes[labels] < MIN_BODY_FACES
    if stray.any() and not stray.all():
        mesh.update_faces(~stray)
        mesh.remove_unreferenced_vertices()
        repairs.append(f"dropped {int(stray.sum())} stray faces (fragments of < {MIN_BODY_FACES} faces)")

    v = np.asarray(mesh.vertices)
    extents = np.ptp(v, axis=0)
    diag = float(np.linalg.norm(extents))
    centred = v - v.mean(axis=0)
    _, _, vt = np.linalg.svd(centred, full_matrices=False)
    thickness = float(np.ptp(centred @ vt[-1]))
    if not diag > 0 or thickness <= FLAT_FRACTION * diag or len(mesh.faces) < MIN_BODY_FACES:
        raise GeometryError(
            f"{name} is flat (zero thickness: {' × '.join(f'{e:.4g}' for e in extents)}): "
            "a spring needs a closed solid; give it thickness in the modelling tool"
        )

    trimesh.repair.fix_winding(mesh)
    v, f, filled = fill_small_holes(mesh.vertices, mesh.faces, max_extent=hole_fraction * diag)
    if filled:
        repairs.append(
            f"filled {len(filled)} small holes (largest {_pct(max(filled) / diag)} of the "
            "bounding-box diagonal)"
        )
    mesh = trimesh.Trimesh(v, f, process=False, validate=False)
    before = mesh.faces.copy()
    with np.errstate(divide="ignore", invalid="ignore"):  # a body of zero volume (refused below)
        trimesh.repair.fix_normals(mesh, multibody=True)
    flipped = int(np.count_nonzero((mesh.faces != before).any(axis=1)))
    if flipped:
        repairs.append(f"reoriented {flipped} faces (consistent, outward winding)")

    f = np.asarray(mesh.faces, dtype=np.int64)
    v = np.asarray(mesh.vertices, dtype=np.float64)
    n_boundary, n_nonmanifold = edge_counts(f)
    if n_boundary:
        loops = boundary_loops(f)
        sizes_ = [float(np.ptp(v[lp], axis=0).max()) for lp in loops] or [0.0]
        raise GeometryError(
            f"{name} is open after repair: {len(loops)} boundary loops ({n_boundary} edges), "
            f"the largest hole spans {max(sizes_):.4g} ({_pct(max(sizes_) / diag)} of the "
            f"bounding-box diagonal; holes up to {_pct(hole_fraction)} are filled); "
            "close it in a modelling tool or rebuild it with --solidify 128"
        )
    if n_nonmanifold:
        raise GeometryError(
            f"{name} has {n_nonmanifold} non-manifold edges (shared by more than two faces); "
            "rebuild it with --solidify 128"
        )

    labels = _components(f)
    n_bodies = int(labels.max()) + 1
    if n_bodies > 1:
        bodies = []
        for b in range(n_bodies):
            fb = f[labels == b]
            used, inv = np.unique(fb, return_inverse=True)
            bodies.append((v[used], inv.reshape(-1, 3)))
        volumes = np.array([abs(_signed_volume(bv, bf)) for bv, bf in bodies])
        if largest_body:
            i = int(np.argmax(volumes))
            v, f = bodies[i]
            repairs.append(
                f"kept the largest of {n_bodies} bodies ({_pct(volumes[i] / volumes.sum())} of the volume)"
            )
        else:
            united = _union(bodies)
            if united is None:
                raise GeometryError(
                    f"{name} has {n_bodies} separate bodies that do not overlap into one "
                    "solid; pass --largest-body to keep the biggest, or --solidify 128"
                )
            v, f = united
            mesh = trimesh.Trimesh(v, f, process=False, validate=False)
            mesh.merge_vertices()
            trimesh.repair.fix_normals(mesh)
            v, f = np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces, dtype=np.int64)
            repairs.append(f"united {n_bodies} overlapping bodies into one solid (manifold3d)")

    volume = _signed_volume(v, f)
    if volume < 0:  # fix_normals should have handled it; be safe for one body
        f = f[:, ::-1].copy()
        volume = -volume
        repairs.append("flipped all faces outward")
    if volume <= 1e-9 * diag**3:
        raise GeometryError(
            f"{name} encloses no volume (flat or folded onto itself); "
            "a spring needs a closed solid"
        )
    return v, f, tuple(repairs)


def load_mesh(
    path,
    *,
    largest_body: bool = False,
    solidify: int | None = None,
    hole_fraction: float = HOLE_FRACTION,
) -> InputMesh:
    """Read and repair a mesh file into an ``InputMesh`` (closed, outward, one body).

    path : OBJ, STL, PLY, OFF, GLB/GLTF or 3MF file
    largest_body : keep only the biggest body instead of refusing several disjoint ones
    solidify : rebuild a closed surface at this many voxels along the longest side first
    """
    vertices, faces = read_mesh(path)
    name = Path(path).name
    vertices, unit, origin, note = normalize_magnitude(vertices, faces, name)
    pre: list[str] = [note] if note else []
    if solidify is not None:
        try:
            res = int(solidify)
        except (TypeError, ValueError):
            raise InputError(f"--solidify expects a resolution in voxels, got {solidify!r}") from None
        lo_res, hi_res = SOLIDIFY_RANGE
        if not lo_res <= res <= hi_res:
            raise InputError(f"--solidify resolution must be {lo_res}..{hi_res} voxels, got {res}")
        if not np.isfinite(vertices).all():
            raise InputError(f"{name} has vertices with NaN or infinite coordinates")
        extents = np.ptp(vertices[np.unique(faces)], axis=0)
        if extents.min() <= FLAT_FRACTION * np.linalg.norm(extents):
            raise GeometryError(
                f"{name} is flat (zero thickness: {' × '.join(f'{e:.4g}' for e in extents)}): "
                "a spring needs a closed solid; give it thickness in the modelling tool"
            )
        n_in = len(faces)
        vertices, faces = solidify_mesh(vertices, faces, res)
        labels = _components(faces)
        if labels.max() > 0:
            keep = labels == np.argmax(np.bincount(labels))
            faces = faces[keep]
        pre.append(
            f"solidified at {res} voxels along the longest side (winding number + marching "
            f"cubes): {n_in} → {len(faces)} faces"
        )
    v, f, repairs = repair_mesh(vertices, faces, name=name, largest_body=largest_body, hole_fraction=hole_fraction)
    log.info("%s: %d vertices, %d faces; %s", name, len(v), len(f), "; ".join(pre + list(repairs)) or "no repairs")
    return InputMesh(vertices=v, faces=f, source=str(path), repairs=tuple(pre) + repairs,
                     unit=unit, origin=origin)
