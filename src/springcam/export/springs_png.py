"""A headless PNG of the springs on the optimised shape, each sub-spring its own colour
(paper Fig. 2e). Used when ``export.preview`` offers no spring view."""

from __future__ import annotations

import io

import numpy as np

from springcam.geometry.model import SpringSet


def springs_png(vertices, faces, springs: SpringSet, *, size_px: int = 900, elev: float = 20.0,
                azim: float = -60.0) -> bytes:
    """PNG bytes: the shape as a light translucent surface, the sub-springs as coloured lines.

    vertices : (n, 3) float; faces : (m, 3) int (spring frame, mm)
    """
    import matplotlib

    matplotlib.use("Agg", force=False)
    from matplotlib.figure import Figure
    from mpl_toolkits.mplot3d.art3d import Line3DCollection, Poly3DCollection

    v = np.asarray(vertices, dtype=float)
    f = np.asarray(faces, dtype=np.int64)
    fig = Figure(figsize=(size_px / 100, size_px / 100), dpi=100)
    ax = fig.add_subplot(projection="3d")
    ax.add_collection3d(Poly3DCollection(v[f], facecolor=(0.85, 0.85, 0.88, 0.25),
                                         edgecolor="none"))
    cmap = matplotlib.colormaps["tab10"]
    subs = springs.sub_springs
    for i, sub in enumerate(subs):
        p = np.asarray(sub.points)
        segs = np.stack([p[:-1], p[1:]], axis=1)
        ax.add_collection3d(Line3DCollection(segs, colors=[cmap(i % 10)], linewidths=1.2,
                                             label=sub.id))
    lo, hi = v.min(axis=0), v.max(axis=0)
    c, r = (lo + hi) / 2, (hi - lo).max() / 2 or 1.0
    ax.set_xlim(c[0] - r, c[0] + r)
    ax.set_ylim(c[1] - r, c[1] + r)
    ax.set_zlim(c[2] - r, c[2] + r)
    ax.set_box_aspect((1, 1, 1))
    ax.view_init(elev=elev, azim=azim)
    ax.set_axis_off()
    if subs:
        ax.legend(loc="upper left", fontsize=8, frameon=False)
    ax.set_title(f"{len(springs.springs)} springs, {len(subs)} sub-springs", fontsize=10)
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    return buf.getvalue()
