"""Mesh intake: read a file, repair what can be repaired, refuse the rest with one line.

``load_mesh`` reads OBJ, STL, PLY, OFF, GLB/GLTF and 3MF (binary STL, binary PLY and plain
OBJ with numpy directly, so that scans of millions of faces load in about a second; the rest
with trimesh, ``process=False``, scenes concatenated), then ``repair_mesh`` (vectorised: one
int64 key per vertex or edge and a sort, no per-face Python):

1. refuse NaN/inf coordinates and meshes without triangles;
2. merge vertices by position (ignoring texture coordinates and normals: UV seams split
   vertices in OBJ files, e.g. spot.obj is 13 bodies until they are merged; STL corners
   are never shared);
3. drop degenerate and duplicate faces and stray fragments of fewer than 4 faces;
4. refuse flat (zero-thickness) meshes;
5. make the winding consistent, fill small holes (``fill_small_holes``: each boundary loop
   whose extent is at most ``hole_fraction`` of the bounding-box diagonal is triangulated
   in its best-fit plane by ear clipping), orient normals outward;
6. refuse meshes still open, non-manifold meshes, and several bodies unless they are
   merged by a union (manifold3d) or ``largest_body`` keeps the biggest.

A mesh that is closed and consistently wound after step 3 (the usual case) skips trimesh's
winding repair and hole filling in step 5: only whole bodies inside out are flipped.

``working_copy`` adds a quadric-decimated copy at ``WORKING_FACES`` (the axis search and the
layering run on it, so their cost does not grow with the input) and an area-weighted
``surface_sample`` of the full surface (fidelity is measured against it).

``solidify=RES`` first rebuilds a closed surface from the generalized winding number on a
grid of RES cells along the longest side (marching cubes + Taubin smoothing), for messy
scans and models made of open, overlapping pieces.
"""

from __future__ import annotations

import logging
import re
import warnings
from contextlib import nullcontext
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
#: faces of the working copy the axis search and the layering use (``working_copy``)
WORKING_FACES = 40_000
#: area-weighted points kept on the full input's surface (``surface_sample``)
SAMPLE_POINTS = 200_000
#: holes (fraction of the diagonal) the working copy's repair may fill after decimation
WORKING_HOLES = 0.05


def import_gpytoolbox():
    """``import gpytoolbox`` without the DeprecationWarning its import chain emits (it reaches
    for ``scipy.ndimage.filters``), which ``-W error`` / pytest's filterwarnings turn fatal."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        import gpytoolbox
    return gpytoolbox


# --------------------------------------------------------------------------- reading

#: at most this many bytes of a PLY header are read before it must have ended
_PLY_HEADER_MAX = 1 << 16
_PLY_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "i2", "int16": "i2",
    "ushort": "u2", "uint16": "u2", "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}


def _read_binary_stl(p: Path) -> tuple[np.ndarray, np.ndarray] | None:
    """Binary STL as (3m, 3) float32 corners and (m, 3) faces; None if it is not binary STL
    (ASCII STL starts with "solid" and its size does not match the triangle count)."""
    size = p.stat().st_size
    if size < 84:
        return None
    with p.open("rb") as fh:
        head = fh.read(84)
        m = int(np.frombuffer(head, dtype="<u4", count=1, offset=80)[0])
        if size != 84 + 50 * m or m == 0:
            return None
        rec = np.dtype([("normal", "<f4", 3), ("corners", "<f4", (3, 3)), ("attr", "<u2")])
        data = np.fromfile(fh, dtype=rec, count=m)
    corners = np.ascontiguousarray(data["corners"]).reshape(-1, 3)
    del data
    return corners, np.arange(3 * m, dtype=np.int64).reshape(m, 3)


def _read_binary_ply(p: Path) -> tuple[np.ndarray, np.ndarray] | None:
    """Binary PLY with a vertex element and an all-triangle face element; None for anything
    else (ASCII, polygons, other list properties: trimesh reads those)."""
    with p.open("rb") as fh:
        raw = fh.read(_PLY_HEADER_MAX)
        end = raw.find(b"end_header")
        if not raw.startswith(b"ply") or end < 0:
            return None
        nl = raw.find(b"\n", end)
        if nl < 0:
            return None
        header = raw[:end].decode("ascii", "replace").split("\n")
        start = nl + 1
    fmt = next((ln.split()[1] for ln in header if ln.startswith("format")), "")
    order = {"binary_little_endian": "<", "binary_big_endian": ">"}.get(fmt)
    if order is None:
        return None
    elements: list[list] = []  # [name, count, [(prop, dtype | ("list", count, item))]]
    for ln in header:
        t = ln.split()
        if not t:
            continue
        if t[0] == "element" and len(t) == 3:
            elements.append([t[1], int(t[2]), []])
        elif t[0] == "property" and elements:
            if t[1] == "list" and len(t) == 5:
                if t[2] not in _PLY_TYPES or t[3] not in _PLY_TYPES:
                    return None
                elements[-1][2].append((t[4], ("list", _PLY_TYPES[t[2]], _PLY_TYPES[t[3]])))
            elif len(t) == 3 and t[1] in _PLY_TYPES:
                elements[-1][2].append((t[2], _PLY_TYPES[t[1]]))
            else:
                return None
    vertices = faces = None
    offset = start
    for name, count, props in elements:
        fields = []
        for prop, kind in props:
            if isinstance(kind, tuple):
                if name != "face" or prop not in ("vertex_indices", "vertex_index"):
                    return None  # other list properties: sizes vary, let trimesh read it
                fields += [("_n", order + kind[1]), ("_idx", order + kind[2], 3)]
            else:
                fields.append((prop, order + kind))
        dt = np.dtype(fields)
        data = np.fromfile(p, dtype=dt, count=count, offset=offset)
        if len(data) != count:
            return None
        offset += dt.itemsize * count
        if name == "vertex":
            if not {"x", "y", "z"} <= set(data.dtype.names):
                return None
            vertices = np.column_stack([data["x"], data["y"], data["z"]]).astype(np.float64)
        elif name == "face":
            if "_n" not in data.dtype.names or (data["_n"] != 3).any():
                return None  # polygons (or a face element of another layout)
            faces = data["_idx"].astype(np.int64)
        elif faces is None or vertices is None:
            return None  # an unknown element before the mesh: its size may vary
        del data
    if vertices is None or faces is None:
        return None
    return vertices, faces


def _read_obj(p: Path) -> tuple[np.ndarray, np.ndarray] | None:
    """OBJ ``v`` and all-triangle ``f`` lines as arrays; None for anything the fast path does
    not handle (polygons, relative indices, ``v`` lines with colours; trimesh reads those)."""
    data = p.read_bytes()
    if b"\0" in data[:4096]:
        return None
    # every v / f line, however indented or separated: if the plain "v " / "f " lines are
    # not all of them, the indices would be off, so trimesh reads the file instead
    n_v = len(re.findall(rb"^[ \t]*v[ \t]", data, re.M))
    n_f = len(re.findall(rb"^[ \t]*f[ \t]", data, re.M))
    lines = data.splitlines()
    del data
    v_lines = [ln[2:] for ln in lines if ln[:2] == b"v "]
    f_lines = [ln[2:] for ln in lines if ln[:2] == b"f "]
    del lines
    if not v_lines or not f_lines or len(v_lines) != n_v or len(f_lines) != n_f:
        return None
    try:
        v = np.fromstring(b" ".join(v_lines), sep=" ", dtype=np.float64)
        if len(v) != 3 * len(v_lines):
            return None
        joined = re.sub(rb"/\S*", b"", b" ".join(f_lines))
        f = np.fromstring(joined, sep=" ", dtype=np.int64)
    except ValueError:
        return None
    if len(f) != 3 * len(f_lines) or (f <= 0).any():
        return None
    return v.reshape(-1, 3), f.reshape(-1, 3) - 1


def _read_fast(p: Path, suffix: str) -> tuple[np.ndarray, np.ndarray] | None:
    """The direct readers (binary STL / PLY, OBJ) for big files; None: use trimesh."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # np.fromstring's "string ended early" means "not ours"
        try:
            if suffix == ".stl":
                return _read_binary_stl(p)
            if suffix == ".ply":
                return _read_binary_ply(p)
            if suffix == ".obj":
                return _read_obj(p)
        except (ValueError, TypeError, IndexError, OSError, DeprecationWarning):
            return None
    return None


def read_mesh(path) -> tuple[np.ndarray, np.ndarray]:
    """Read a triangle mesh file as raw arrays, without any processing.

    Returns vertices (n, 3) float and faces (m, 3) int (scenes are concatenated with their
    transforms applied). Binary STL and PLY and plain OBJ are parsed directly (numpy, no
    per-face Python: a 1.6M-face STL in well under a second); other files and layouts go
    through trimesh (``process=False``). STL corners come unshared (``repair_mesh`` merges
    them). Raises InputError for a missing, unknown or unreadable file.
    """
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
    fast = _read_fast(p, suffix)
    if fast is not None:
        vertices, faces = fast
        return _checked(p, suffix, vertices, faces)
    import trimesh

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
    return _checked(p, suffix, np.asarray(vertices, dtype=np.float64).reshape(-1, 3),
                    np.asarray(faces, dtype=np.int64))


def _checked(p: Path, suffix: str, vertices, faces) -> tuple[np.ndarray, np.ndarray]:
    if not len(faces):
        raise InputError(
            f"{p.name} contains no triangles (empty, or not a valid {suffix[1:].upper()} file)"
        )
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
    used = np.zeros(len(v), dtype=bool)  # a mask, not np.unique: 4.8M STL corners in ms
    used[f.ravel()] = True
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


def _edge_keys(faces, n: int | None = None) -> tuple[np.ndarray, np.ndarray, int]:
    """(directed keys a·n + b, undirected keys min·n + max, n) of the 3m face edges, in face
    order (edge k of face i at 3i + k): one int64 per edge, so sorting is cheap."""
    f = np.asarray(faces, dtype=np.int64)
    n = int(f.max()) + 1 if n is None else int(n)
    a, b = f.ravel(), f[:, [1, 2, 0]].ravel()
    return a * n + b, np.minimum(a, b) * n + np.maximum(a, b), n


def edge_counts(faces) -> tuple[int, int]:
    """(boundary edges, non-manifold edges) of a triangle mesh, by undirected edge use."""
    f = np.asarray(faces, dtype=np.int64)
    if not len(f):
        return 0, 0
    _, und, _ = _edge_keys(f)
    und.sort()
    starts = np.flatnonzero(np.r_[True, und[1:] != und[:-1]])
    counts = np.diff(np.r_[starts, len(und)])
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
    srt = np.sort(key)
    pos = np.minimum(np.searchsorted(srt, rev), len(srt) - 1)
    bnd = e[srt[pos] != rev]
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
    """(m,) body label of every face (faces sharing a manifold edge, one used by exactly
    two faces, are in one body; a face hanging on a non-manifold edge is on its own)."""
    return _topology(faces)[0]


def _topology(faces) -> tuple[np.ndarray, bool]:
    """(body label of every face, closed_and_oriented) from one sort of the edge keys.

    closed_and_oriented: every edge is used by exactly two faces, once in each direction
    (closed, manifold, consistently wound), so winding repair and hole filling have nothing
    to do.
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    f = np.asarray(faces, dtype=np.int64)
    m = len(f)
    directed, und, _ = _edge_keys(f)
    order = np.argsort(und)
    k = und[order]
    del und
    same = k[1:] == k[:-1]
    closed = bool(len(k) % 2 == 0 and same[0::2].all() and not same[1::2].any())
    # a pair (i, i+1) of equal keys whose neighbours differ: the edge is used exactly twice
    pair = same & np.r_[True, ~same[:-1]] & np.r_[~same[1:], True]
    del k, same
    a, b = order[:-1][pair] // 3, order[1:][pair] // 3
    del order, pair
    graph = coo_matrix((np.ones(len(a), dtype=np.int8), (a, b)), shape=(m, m))
    labels = connected_components(graph, directed=False)[1]
    oriented = False
    if closed:
        directed.sort()
        oriented = not (directed[1:] == directed[:-1]).any()
    return labels, oriented


def merge_vertices(vertices, faces) -> tuple[np.ndarray, np.ndarray]:
    """Vertices at the same position (to 2⁻²¹ of the bounding box, per axis) become one.

    One int64 key per vertex (21 bits per coordinate) and one sort: a 1.6M-face STL's 4.8M
    corners merge in about a second. Texture coordinates and normals are not looked at.
    Returns (vertices (k, 3) float64, faces (m, 3) int64); unreferenced vertices stay until
    ``compact``.
    """
    v = np.asarray(vertices)
    f = np.asarray(faces, dtype=np.int64)
    lo = v.min(axis=0).astype(np.float64)
    span = float((v.max(axis=0).astype(np.float64) - lo).max())
    step = span / float((1 << 21) - 2) if span > 0 else 1.0
    key = np.zeros(len(v), dtype=np.int64)
    for c in range(3):
        q = np.rint((v[:, c].astype(np.float64) - lo[c]) / step).astype(np.int64)
        key |= q << (21 * (2 - c))
        del q
    order = np.argsort(key)
    sk = key[order]
    del key
    new = np.r_[True, sk[1:] != sk[:-1]]
    del sk
    inv = np.empty(len(v), dtype=np.int64)
    inv[order] = np.cumsum(new) - 1
    return np.asarray(v[order[new]], dtype=np.float64), inv[f]


def compact(vertices, faces) -> tuple[np.ndarray, np.ndarray]:
    """Drop the vertices no face uses (vertex order kept)."""
    f = np.asarray(faces, dtype=np.int64)
    used = np.zeros(len(vertices), dtype=bool)
    used[f.ravel()] = True
    if used.all():
        return np.asarray(vertices, dtype=np.float64), f
    remap = np.cumsum(used) - 1
    return np.asarray(vertices, dtype=np.float64)[used], remap[f]


def _unique_face_mask(faces, n: int) -> np.ndarray:
    """(m,) True for the first face of every set of faces on the same three vertices."""
    s = np.sort(np.asarray(faces, dtype=np.int64), axis=1)
    if n ** 3 < 2 ** 62:
        _, first = np.unique((s[:, 0] * n + s[:, 1]) * n + s[:, 2], return_index=True)
    else:
        _, first = np.unique(s, axis=0, return_index=True)
    keep = np.zeros(len(s), dtype=bool)
    keep[first] = True
    return keep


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


def _face_volumes(v, f) -> np.ndarray:
    """(m,) signed volume of the tetrahedron (origin, face) of every face (× 6)."""
    c = v.mean(axis=0)  # about the centre: less cancellation far from the origin
    a, b, d = v[f[:, 0]] - c, v[f[:, 1]] - c, v[f[:, 2]] - c
    return np.einsum("ij,ij->i", a, np.cross(b, d))


def _repair_winding(v, f, diag: float, hole_fraction: float, repairs: list) -> tuple[np.ndarray, np.ndarray]:
    """Consistent winding (trimesh), small holes filled, every body outward: the path of
    meshes that are open or wound inconsistently."""
    import trimesh

    mesh = trimesh.Trimesh(v, f, process=False, validate=False)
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
    return np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces, dtype=np.int64)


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
    repairs: list[str] = []
    v = np.asarray(vertices)
    v = v.reshape(-1, 3) if v.dtype in (np.float32, np.float64) else \
        np.asarray(v, dtype=np.float64).reshape(-1, 3)
    f = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    if not len(f) or not len(v):
        raise InputError(f"{name} contains no triangles")
    if not np.isfinite(v).all():
        bad = int(np.count_nonzero(~np.isfinite(v).all(axis=1)))
        raise InputError(
            f"{name} has {bad} vertices with NaN or infinite coordinates; "
            "re-export it from the modelling tool"
        )

    used0 = np.zeros(len(v), dtype=bool)
    used0[f.ravel()] = True
    n0 = int(used0.sum())
    del used0
    v, f = compact(v, f)  # the merge step is a fraction of the bounding box of what faces use
    v, f = merge_vertices(v, f)
    v, f = compact(v, f)
    merged = n0 - len(v)
    if merged > 0:
        repairs.append(f"merged {merged} coincident vertices (ignoring texture coordinates and normals)")

    diag0 = float(np.linalg.norm(np.ptp(v, axis=0)))
    cross = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    keep = (f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 2] != f[:, 0]) & (
        np.einsum("ij,ij->i", cross, cross) > (FLAT_FRACTION * diag0) ** 4)
    del cross
    if not keep.all():
        f = f[keep]
        repairs.append(f"removed {int((~keep).sum())} degenerate faces")
    if len(f):
        uniq = _unique_face_mask(f, len(v))
        if not uniq.all():
            f = f[uniq]
            repairs.append(f"removed {int((~uniq).sum())} duplicate faces")
    if not len(f):
        raise InputError(f"{name} has only degenerate triangles (zero area)")
    v, f = compact(v, f)

    labels, oriented = _topology(f)
    sizes = np.bincount(labels)
    stray = sizes[labels] < MIN_BODY_FACES
    if stray.any() and not stray.all():
        f = f[~stray]
        v, f = compact(v, f)
        repairs.append(f"dropped {int(stray.sum())} stray faces (fragments of < {MIN_BODY_FACES} faces)")
        labels, oriented = _topology(f)

    extents = np.ptp(v, axis=0)
    diag = float(np.linalg.norm(extents))
    centred = v - v.mean(axis=0)
    _, _, vt = np.linalg.svd(centred, full_matrices=False)
    thickness = float(np.ptp(centred @ vt[-1]))
    del centred
    if not diag > 0 or thickness <= FLAT_FRACTION * diag or len(f) < MIN_BODY_FACES:
        raise GeometryError(
            f"{name} is flat (zero thickness: {' × '.join(f'{e:.4g}' for e in extents)}): "
            "a spring needs a closed solid; give it thickness in the modelling tool"
        )

    if oriented:
        # closed and consistently wound already (the usual case for a big scan or CAD
        # export): only whole bodies can be inside out, which their volumes tell
        vol = _face_volumes(v, f)
        inside_out = np.bincount(labels, weights=vol) < 0
        flip = inside_out[labels]
        if flip.any():
            f = f.copy()
            f[flip] = f[flip][:, ::-1]
            repairs.append(f"reoriented {int(flip.sum())} faces (consistent, outward winding)")
        del vol, flip
    else:
        v, f = _repair_winding(v, f, diag, hole_fraction, repairs)
        labels = None
    n_boundary, n_nonmanifold = (0, 0) if oriented else edge_counts(f)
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

    labels = _components(f) if labels is None else labels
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
            import trimesh

            v, f = united
            mesh = trimesh.Trimesh(v, f, process=False, validate=False)
            mesh.merge_vertices()
            trimesh.repair.fix_normals(mesh)
            v, f = np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces, dtype=np.int64)
            repairs.append(f"united {n_bodies} overlapping bodies into one solid (manifold3d)")

    volume = float(_face_volumes(v, f).sum() / 6.0)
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


# --------------------------------------------------------------------------- working copy


def surface_sample(vertices, faces, count: int = SAMPLE_POINTS, *, seed: int = 0) -> np.ndarray:
    """(count, 3) points spread uniformly by area over the surface (fixed seed: the same
    mesh gives the same points). Fidelity is measured against these instead of all faces
    of a big input: their spacing is about √(area / count)."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    a, b, c = v[f[:, 0]], v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]
    area = np.linalg.norm(np.cross(b, c), axis=1)
    cdf = np.cumsum(area)
    del area
    rng = np.random.default_rng(seed)
    pick = np.minimum(np.searchsorted(cdf, rng.random(int(count)) * cdf[-1]), len(f) - 1)
    r1, r2 = rng.random(int(count)), rng.random(int(count))
    flip = r1 + r2 > 1.0  # fold the unit square onto the triangle
    r1, r2 = np.where(flip, 1.0 - r1, r1), np.where(flip, 1.0 - r2, r2)
    return a[pick] + r1[:, None] * b[pick] + r2[:, None] * c[pick]


def _drop_bad_edges(v, f, rings: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Faces on edges that are not used exactly twice in opposite directions, and
    ``rings`` rings of faces around them, removed (their holes are left for the filler)."""
    directed, und, _ = _edge_keys(f, len(v))
    _, inv_d, cnt_d = np.unique(directed, return_inverse=True, return_counts=True)
    _, inv_u, cnt_u = np.unique(und, return_inverse=True, return_counts=True)
    bad_edge = (cnt_u[inv_u] != 2) | (cnt_d[inv_d] != 1)
    bad_vertex = np.zeros(len(v), dtype=bool)
    bad_vertex[f.ravel()[bad_edge]] = True
    bad_vertex[f[:, [1, 2, 0]].ravel()[bad_edge]] = True
    for _ in range(rings):
        ring = bad_vertex[f].any(axis=1)
        bad_vertex[f[ring].ravel()] = True
    return compact(v, f[~bad_vertex[f].any(axis=1)])


#: inputs with more faces than this are decimated in a child process (see ``_simplify``)
CHILD_DECIMATION_FACES = 300_000


#: fast-simplification's aggressiveness (0-10, its default 7): at 7 suzanne's 40k copy of
#: 224k faces closed a saddle of the head (8 parts where every face gives 9); at 3 the axis
#: and part count of the working copy are those of every face on all six shared meshes
DECIMATION_AGG = 3


def _quadric(v, f, target: int) -> tuple[np.ndarray, np.ndarray]:
    import fast_simplification

    dv, df = np.array(v, dtype=np.float64), np.array(f, dtype=np.int64)
    for _ in range(3):  # at agg 3 it can stop a little short (suzanne: 40,514 for 40,000)
        if len(df) <= int(target):
            break
        dv, df = fast_simplification.simplify(dv, df, target_reduction=1.0 - int(target) / len(df),
                                              agg=DECIMATION_AGG)
        dv, df = np.asarray(dv, dtype=np.float64), np.asarray(df, dtype=np.int64)
    return dv, df


def _simplify(v, f, target: int) -> tuple[np.ndarray, np.ndarray]:
    """fast-simplification's quadric decimation; for big meshes in a child process, because
    the library keeps its working vectors (≈170 bytes a face) as module globals that are
    never freed: 270 MB held to the end of a plan after a 1.6M-face input."""
    if len(f) <= CHILD_DECIMATION_FACES:
        return _quadric(v, f, target)
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    try:
        with ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn")) as pool:
            return pool.submit(_quadric, np.asarray(v), np.asarray(f), int(target)).result()
    except Exception as exc:  # no child processes here (sandbox, frozen app): same result
        log.info("decimating in this process (%s)", exc)
        return _quadric(v, f, target)


def _decimate_closed(v, f, target: int, name: str) -> tuple[np.ndarray, np.ndarray]:
    """Quadric decimation to ``target`` faces that is closed, one body and outward, or
    InputError/GeometryError. Decimation without a link test can leave a fold or a fin
    (a non-manifold edge): repaired like an input, else those faces cut out and the holes
    filled."""
    dv, df = _simplify(v, f, int(target))
    dv, df = compact(np.asarray(dv, dtype=np.float64), np.asarray(df, dtype=np.int64))
    labels, oriented = _topology(df)
    if oriented and labels.max() == 0 and _face_volumes(dv, df).sum() > 0:
        return dv, df  # closed, one body, outward: as good as the input
    try:
        return repair_mesh(dv, df, name=name, hole_fraction=WORKING_HOLES)[:2]
    except (InputError, GeometryError):
        dv, df = _drop_bad_edges(dv, df, rings=0)
        return repair_mesh(dv, df, name=name, hole_fraction=WORKING_HOLES)[:2]


def working_copy(mesh: InputMesh, max_faces: int = WORKING_FACES) -> InputMesh:
    """``mesh`` with its working copy (``InputMesh.working``) and a surface sample.

    Above ``max_faces`` the mesh is decimated by quadric error (fast-simplification: the
    silhouette and creases stay) to ``max_faces`` and repaired like an input (closed, one
    body, outward); if that fails the full mesh is its own working copy (slower, logged).
    The sample (``surface_sample``) is always taken on the full mesh.
    """
    v = np.asarray(mesh.vertices)
    f = np.asarray(mesh.faces)
    sample = mesh.sample if mesh.sample is not None else surface_sample(v, f)
    working = mesh.working
    if working is None and len(f) > int(max_faces):
        name = f"the working copy of {Path(mesh.source).name or 'the mesh'}"
        problem = None
        for target in (int(max_faces), int(0.9 * max_faces)):  # another collapse order
            try:
                wv, wf = _decimate_closed(v, f, target, name)
            except (InputError, GeometryError) as exc:
                problem = problem or exc
                continue
            working = InputMesh(vertices=wv, faces=wf, source=mesh.source,
                                repairs=(f"decimated {len(f)} → {len(wf)} faces",))
            log.info("working copy: %d of %d faces", len(wf), len(f))
            break
        else:
            log.warning("the decimated working copy is broken (%s); the axis search and "
                        "layering use all %d faces (slower)", problem, len(f))
    return InputMesh(vertices=v, faces=f, source=mesh.source, repairs=mesh.repairs,
                     working=working, sample=sample)


# --------------------------------------------------------------------------- load


def load_mesh(
    path,
    *,
    largest_body: bool = False,
    solidify: int | None = None,
    hole_fraction: float = HOLE_FRACTION,
    progress=None,
) -> InputMesh:
    """Read and repair a mesh file into an ``InputMesh`` (closed, outward, one body).

    path : OBJ, STL, PLY, OFF, GLB/GLTF or 3MF file
    largest_body : keep only the biggest body instead of refusing several disjoint ones
    solidify : rebuild a closed surface at this many voxels along the longest side first
    progress : ``name → context manager`` around each step ("intake: read",
        "intake: repair"; e.g. ``pipeline.Stages.stage``), so a long read is visible
    """
    step = progress if progress is not None else (lambda name: nullcontext())
    with step("intake: read"):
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
    with step("intake: repair"):
        v, f, repairs = repair_mesh(vertices, faces, name=name, largest_body=largest_body,
                                    hole_fraction=hole_fraction)
    del vertices, faces
    log.info("%s: %d vertices, %d faces; %s", name, len(v), len(f), "; ".join(pre + list(repairs)) or "no repairs")
    return InputMesh(vertices=v, faces=f, source=str(path), repairs=tuple(pre) + repairs,
                     unit=unit, origin=origin)
