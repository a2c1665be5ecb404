"""export.preview / export.mesh previews: what is drawn, and where it lands in the picture."""

from __future__ import annotations

import io

import numpy as np
import trimesh
from PIL import Image

from springcam.export.mesh import shape_png
from springcam.export.preview import render_png
from springcam.geometry.shapes import layered_revolution
from springcam.geometry.springs import as_cone_shape


def _drawn(png: bytes) -> np.ndarray:
    """(h, w) bool: the pixels that are not the white background."""
    rgb = np.asarray(Image.open(io.BytesIO(png)).convert("RGB"), dtype=np.int64)
    return (rgb.sum(axis=2) < 3 * 250)


def _box(extents):
    m = trimesh.creation.box(extents=extents)
    return np.asarray(m.vertices), np.asarray(m.faces)


def test_one_view_fills_its_panel_several_share_one_scale():
    """A long bar seen in one view spans most of a wide picture (its own extent, not a
    square around its bounding sphere); in two views both are drawn at the sphere's scale."""
    v, f = _box((300.0, 40.0, 40.0))
    one = _drawn(render_png(v, f, views=[(0.0, -90.0)], size_px=(900, 300)))
    cols = np.flatnonzero(one.any(axis=0))
    assert cols[-1] - cols[0] > 0.85 * one.shape[1]
    two = _drawn(render_png(v, f, views=[(0.0, -90.0), (0.0, 90.0)], size_px=(1200, 400)))
    left, right = two[:, :600], two[:, 600:]
    width = [np.ptp(np.flatnonzero(half.any(axis=0))) for half in (left, right)]
    assert abs(width[0] - width[1]) <= 3
    assert max(width) < 0.9 * 600  # the sphere's square leaves room around the bar


def test_the_shape_preview_draws_the_input_it_is_given_first():
    """shape.png's first panel is the input mesh passed (a projected shape's layered mesh
    is its own derived mesh): a twice-as-high input is drawn twice as high as the shape
    beside it."""
    lay = layered_revolution(lambda z: 30.0 - 0.2 * z, height=60.0, slices=6, sections=48)
    shape = as_cone_shape(lay)
    tall = (lay.vertices * [1.0, 1.0, 2.0], lay.faces)
    plain = _drawn(shape_png(shape))[:560]  # above the legend
    given = _drawn(shape_png(shape, input_mesh=tall))[:560]

    def heights(img):
        """Drawn height of each of the panels (runs of drawn columns), left to right."""
        cols = img.any(axis=0)
        edges = np.flatnonzero(np.diff(cols.astype(int)))
        runs = zip(edges[::2] + 1, edges[1::2] + 1, strict=False)
        return [int(np.ptp(np.flatnonzero(img[:, a:b].any(axis=1)))) for a, b in runs]

    p, g = heights(plain), heights(given)
    assert len(p) == len(g) == 3
    assert abs(p[0] / p[1] - 1.0) < 0.05  # input and shape alike: the layered mesh twice
    assert g[0] / g[1] > 1.6  # the input given, twice as high as the shape beside it
