"""Headless PNG previews: any triangle mesh with per-face colours, from given views.

``render_png`` draws with matplotlib's Agg canvas (no pyplot, no display): each view is an
orthographic projection, back faces are culled, the rest are painted far to near as one
``PolyCollection`` with Lambert shading; polylines (springs, slice loops) are drawn on top.
``write_png`` writes the bytes atomically. ``segmentation_png`` is the ``analyze`` preview:
layers coloured by f (up-facing f = +1 green, down-facing f = −1 red, end caps grey).
"""

from __future__ import annotations

import io
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from springcam.export.files import atomic_write_bytes

#: (elevation, azimuth) in degrees: from above-front and from below-back
VIEWS: tuple[tuple[float, float], ...] = ((22.0, -60.0), (-22.0, 120.0))
#: colours of f = +1 / f = −1 faces and of end caps
UP = (0.22, 0.66, 0.32)
DOWN = (0.86, 0.27, 0.22)
CAP = (0.72, 0.72, 0.72)


def view_basis(elevation_deg: float, azimuth_deg: float) -> np.ndarray:
    """(3, 3) rows: screen right, screen up, towards the viewer (z is up on screen)."""
    el, az = np.radians(elevation_deg), np.radians(azimuth_deg)
    eye = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    right = np.array([-np.sin(az), np.cos(az), 0.0])
    up = np.cross(eye, right)
    return np.vstack([right, up, eye])


def _rgb(colors, m: int) -> np.ndarray:
    """(m, 4) RGBA from one colour or m colours (names, (m, 3) or (m, 4) floats)."""
    from matplotlib.colors import to_rgba, to_rgba_array

    try:
        return np.tile(np.asarray(to_rgba(colors)), (m, 1))
    except (ValueError, TypeError):
        pass
    rgba = to_rgba_array(np.clip(colors, 0.0, 1.0) if np.asarray(colors).dtype.kind in "fiu" else colors)
    if len(rgba) != m:
        raise ValueError(f"expected {m} colours, got {len(rgba)}")
    return rgba


def render_png(
    vertices,
    faces,
    face_colors=UP,
    *,
    views: Sequence[tuple[float, float]] = VIEWS,
    titles: Sequence[str] | None = None,
    title: str | None = None,
    size_px: tuple[int, int] | None = None,
    dpi: int = 100,
    cull: bool = True,
    polylines: Sequence = (),
    polyline_colors=None,
    polyline_width: float = 1.2,
    legend: Sequence[tuple[object, str]] = (),
    background="white",
) -> bytes:
    """PNG bytes of a mesh seen from every view in ``views``, side by side.

    vertices : (n, 3) float; faces : (m, 3) int, outward (for culling and shading)
    face_colors : one colour, or (m, 3|4) floats, or m colour names
    views : (elevation, azimuth) degrees per panel; titles : one per view
    polylines : (k_i, 3) float curves drawn over the mesh (not occluded); polyline_colors :
        one colour or one per polyline
    legend : (colour, label) entries shown under the panels
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.collections import LineCollection, PolyCollection
    from matplotlib.figure import Figure
    from matplotlib.patches import Patch

    v = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
    f = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    rgba = _rgb(face_colors, len(f)) if len(f) else np.zeros((0, 4))
    tri = v[f]
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    length = np.linalg.norm(normal, axis=1, keepdims=True)
    normal = normal / np.where(length > 0, length, 1.0)
    lines = [np.asarray(p, dtype=np.float64).reshape(-1, 3) for p in polylines]
    if polyline_colors is None:
        line_rgba = None
    else:
        line_rgba = _rgb(polyline_colors, len(lines)) if len(lines) else None
    n_views = max(len(views), 1)
    if size_px is None:
        size_px = (560 * n_views, 600 if legend or title else 560)
    fig = Figure(figsize=(size_px[0] / dpi, size_px[1] / dpi), dpi=dpi, facecolor=background)
    FigureCanvasAgg(fig)
    pts_all = np.vstack([v] + lines) if lines else v
    centre = 0.5 * (pts_all.min(axis=0) + pts_all.max(axis=0)) if len(pts_all) else np.zeros(3)
    radius = float(np.linalg.norm(pts_all - centre, axis=1).max()) if len(pts_all) else 1.0
    radius = radius if radius > 0 else 1.0
    for i, (el, az) in enumerate(views):
        ax = fig.add_subplot(1, n_views, i + 1)
        ax.set_axis_off()
        ax.set_aspect("equal")
        basis = view_basis(el, az)
        if n_views == 1 and len(pts_all):
            # one view fills its panel with what it shows (shape.png: three copies side by
            # side, a third of the panel's width within a square for the whole scene)
            seen = (pts_all - centre) @ basis[:2].T
            lo, hi = seen.min(axis=0), seen.max(axis=0)
            pad = 0.03 * float(max(hi - lo)) or 1.0
            ax.set_xlim(lo[0] - pad, hi[0] + pad)
            ax.set_ylim(lo[1] - pad, hi[1] + pad)
        else:  # every view at one scale: the bounding sphere's
            ax.set_xlim(-1.05 * radius, 1.05 * radius)
            ax.set_ylim(-1.05 * radius, 1.05 * radius)
        if len(f):
            screen = (v - centre) @ basis.T
            facing = normal @ basis[2]
            keep = facing > 0 if cull else np.ones(len(f), dtype=bool)
            idx = np.nonzero(keep)[0]
            depth = screen[f[idx], 2].mean(axis=1)
            idx = idx[np.argsort(depth, kind="stable")]
            light = basis[2] * 0.8 + basis[1] * 0.45 - basis[0] * 0.25
            light /= np.linalg.norm(light)
            shade = 0.38 + 0.62 * np.abs(normal[idx] @ light)
            colors = rgba[idx].copy()
            colors[:, :3] *= shade[:, None]
            polys = screen[f[idx]][:, :, :2]
            ax.add_collection(
                PolyCollection(polys, facecolors=colors, edgecolors=colors, linewidths=0.25, antialiased=True),
                autolim=False,  # the limits are set above (the data limits of 100k faces: 0.3 s)
            )
        if lines:
            segs = [((p - centre) @ basis.T)[:, :2] for p in lines]
            ax.add_collection(
                LineCollection(
                    segs,
                    colors=line_rgba if line_rgba is not None else "black",
                    linewidths=polyline_width,
                ),
                autolim=False,
            )
        if titles is not None and i < len(titles):
            ax.set_title(titles[i], fontsize=10)
    if title:
        fig.suptitle(title, fontsize=11)
    if legend:
        fig.legend(
            handles=[Patch(facecolor=c, edgecolor="none", label=lab) for c, lab in legend],
            loc="lower center",
            ncol=len(legend),
            frameon=False,
            fontsize=9,
        )
    fig.subplots_adjust(left=0.01, right=0.99, bottom=0.06 if legend else 0.01, top=0.92 if title or titles else 0.99, wspace=0.02)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi, facecolor=background)
    return buf.getvalue()


def write_png(path: str | Path, png: bytes) -> Path:
    """Write PNG bytes atomically (temporary file + rename)."""
    return atomic_write_bytes(path, png)


def write_mesh_preview(path: str | Path, vertices, faces, face_colors=UP, **options) -> Path:
    """``render_png`` straight to ``path`` (atomically)."""
    return write_png(path, render_png(vertices, faces, face_colors, **options))


def f_colors(face_f, caps=None) -> np.ndarray:
    """(m, 3) RGB: f = +1 green, f = −1 red, faces flagged in ``caps`` (bool or ids) grey."""
    ff = np.asarray(face_f)
    out = np.where((ff > 0)[:, None], np.array(UP), np.array(DOWN))
    if caps is not None:
        caps = np.asarray(caps)
        out[caps] = CAP
    return out


def segmentation_png(layered, segmentation, *, views=VIEWS, title: str | None = None, **options) -> bytes:
    """Preview of a segmented ``LayeredMesh``: faces by f, alternate layers a little darker."""
    colors = f_colors(segmentation.face_f(layered), getattr(segmentation, "end_caps", None))
    band = (np.asarray(layered.layer_slab)[layered.face_layer] % 2 == 1)
    colors[band] *= 0.88
    return render_png(
        layered.vertices,
        layered.faces,
        colors,
        views=views,
        titles=[f"elevation {el:g}°, azimuth {az:g}°" for el, az in views],
        title=title,
        legend=[(UP, "f = +1 (up-facing, contracting)"), (DOWN, "f = −1 (down-facing, expanding)"), (CAP, "end cap")],
        **options,
    )
