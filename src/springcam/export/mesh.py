"""Triangle meshes to files: binary little-endian PLY with optional per-vertex scalars.

``ply_bytes`` is a pure function (golden tests, other writers reuse it); ``write_ply`` is the
one atomic step that puts it on disk.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from springcam.export.files import atomic_write_bytes


def ply_bytes(vertices, faces, *, vertex_scalars: dict[str, np.ndarray] | None = None,
              comment: str = "springcam") -> bytes:
    """Binary PLY of a triangle mesh.

    vertices : (n, 3) float (written as float32, mm in the spring frame)
    faces : (m, 3) int
    vertex_scalars : name → (n,) float, written as extra ``float`` vertex properties
                     (e.g. ``displacement``)
    """
    v = np.asarray(vertices, dtype="<f4").reshape(-1, 3)
    f = np.asarray(faces, dtype="<i4").reshape(-1, 3)
    scalars = {k: np.asarray(s, dtype="<f4").reshape(-1) for k, s in (vertex_scalars or {}).items()}
    for name, s in scalars.items():
        if len(s) != len(v):
            raise ValueError(f"vertex scalar {name!r} has {len(s)} values for {len(v)} vertices")
        if not name.isidentifier():
            raise ValueError(f"vertex scalar name {name!r} is not a plain identifier")
    header = ["ply", "format binary_little_endian 1.0"]
    header += [f"comment {line}" for line in comment.splitlines()]
    header += [f"element vertex {len(v)}", "property float x", "property float y", "property float z"]
    header += [f"property float {name}" for name in scalars]
    header += [f"element face {len(f)}", "property list uchar int vertex_indices", "end_header"]
    fields = [("x", "<f4"), ("y", "<f4"), ("z", "<f4")] + [(k, "<f4") for k in scalars]
    vert = np.empty(len(v), dtype=fields)
    vert["x"], vert["y"], vert["z"] = v[:, 0], v[:, 1], v[:, 2]
    for k, s in scalars.items():
        vert[k] = s
    face = np.empty(len(f), dtype=[("n", "u1"), ("i", "<i4", (3,))])
    face["n"] = 3
    face["i"] = f
    return ("\n".join(header) + "\n").encode("ascii") + vert.tobytes() + face.tobytes()


def write_ply(path: str | Path, vertices, faces, **kwargs) -> Path:
    """Write ``ply_bytes(...)`` to ``path`` atomically."""
    return atomic_write_bytes(path, ply_bytes(vertices, faces, **kwargs))


def shape_ply(shape) -> bytes:
    """optimized.ply of a ``ConeShape``: optimised vertices, displacement and f per vertex."""
    layered = shape.layered
    # f of a vertex: the f of any face that uses it (the last one; vertices on a switch get either)
    vf = np.zeros(len(shape.vertices), np.float32)
    vf[np.asarray(layered.faces).ravel()] = np.repeat(np.asarray(shape.face_f), 3)
    return ply_bytes(
        shape.vertices,
        layered.faces,
        vertex_scalars={"displacement": shape.displacement, "f": vf},
        comment=f"springcam optimised shape (spring frame, mm), a_min {shape.a_min:g}",
    )


def shape_png(shape, *, title: str | None = None, view=(18.0, -60.0), input_mesh=None,
              **options) -> bytes:
    """preview/shape.png (paper Fig. 21): input | optimised by displacement | optimised by f.

    The three meshes are drawn side by side in one orthographic view; displacement is
    coloured on the viridis scale from 0 to its maximum (per vertex, averaged per face).
    input_mesh : (vertices, faces) of the input, spring frame (default: the shape's layered
        mesh, which is the input for IPOPT's moved copy but the derived mesh itself for a
        projected shape)
    """
    from matplotlib import colormaps

    from springcam.export.preview import f_colors, render_png

    layered = shape.layered
    v_out = np.asarray(shape.vertices, float)
    f = np.asarray(layered.faces)
    v_in, f_in = (layered.vertices, f) if input_mesh is None else input_mesh
    v_in, f_in = np.asarray(v_in, float), np.asarray(f_in, np.int64)
    width = float(max(np.ptp(v_in[:, 0]), np.ptp(v_out[:, 0]), 1e-9))
    gap = 1.25 * width
    # place copies along the view's screen-right direction so they appear side by side
    az = np.radians(view[1])
    right = np.array([-np.sin(az), np.cos(az), 0.0])
    disp = np.asarray(shape.displacement, float)
    top = float(disp.max(initial=0.0)) or 1.0
    face_disp = disp[f].mean(axis=1) / top
    cmap = colormaps["viridis"]
    colors = np.vstack([
        np.tile([0.75, 0.75, 0.78], (len(f_in), 1)),
        cmap(face_disp)[:, :3],
        f_colors(shape.face_f),
    ])
    verts = np.vstack([v_in - gap * right, v_out, v_out + gap * right])
    faces = np.vstack([f_in, f + len(v_in), f + len(v_in) + len(v_out)])
    legend = [
        ((0.75, 0.75, 0.78), "input"),
        (tuple(cmap(0.0)[:3]), "displacement 0"),
        (tuple(cmap(1.0)[:3]), f"displacement {top:.2f} mm"),
        ((0.22, 0.66, 0.32), "f = +1 (contracting)"),
        ((0.86, 0.27, 0.22), "f = −1 (expanding)"),
    ]
    return render_png(verts, faces, colors, views=[tuple(view)], title=title, legend=legend,
                      size_px=options.pop("size_px", (1500, 640)), **options)
