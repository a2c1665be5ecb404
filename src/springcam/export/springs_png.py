"""A headless PNG of the springs on the optimised shape, each sub-spring its own colour
(paper Fig. 2e), drawn with ``export.preview.render_png``."""

from __future__ import annotations

from springcam.geometry.model import SpringSet

#: surface colour under the springs
SURFACE = (0.90, 0.90, 0.92)


def springs_png(vertices, faces, springs: SpringSet, **options) -> bytes:
    """PNG bytes: the shape shaded light grey, every sub-spring a coloured polyline on top.

    vertices : (n, 3) float; faces : (m, 3) int (spring frame, mm); ``options`` go to
    ``render_png`` (views, size_px, …).
    """
    import matplotlib

    from springcam.export.preview import render_png

    cmap = matplotlib.colormaps["tab10"]
    subs = springs.sub_springs
    colors = [cmap(i % 10)[:3] for i in range(len(subs))]
    options.setdefault(
        "title", f"{len(springs.springs)} springs, {len(subs)} sub-springs "
        f"(h {springs.h:.1f} mm, d {springs.d:g} mm, g {springs.g:g} mm)"
    )
    return render_png(
        vertices, faces, SURFACE,
        polylines=[s.points for s in subs], polyline_colors=colors,
        legend=[(c, s.id) for c, s in zip(colors, subs, strict=True)], **options,
    )
