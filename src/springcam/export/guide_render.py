"""Pictures for the assembly guide, drawn with matplotlib alone (no GUI, no OpenGL).

One fixed orthographic camera looks at the assembled object from above and in front. Every
part becomes a few hundred flat polygons: a strip its top face as quads along its curve
(resampled to a fixed budget for the whole object) plus its outer edge, a holder piece its
mid-plane cut into grid cells (split where other plates cross it, so that depth sorting
works where plates and strips pass through each other) plus its outline. Everything is
projected and sorted back to front once (painter's algorithm); each picture then draws the
subset it needs, in its own colours, as ONE ``PolyCollection``. A guide of twenty pictures
costs little more than one.

Also here: the top view with the plate angles, a holder piece drawn as cut (outline, what is
engraved on it, its notches numbered) and callout labels with leader lines.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
import shapely

from springcam.cam.holders import inward_side

#: quads spent on all strips together (the pictures do not need more)
STRIP_BUDGET = 3000
#: grid cells across the larger side of a holder piece
PLATE_CELLS = 14
#: camera: azimuth and elevation, degrees
AZIMUTH_DEG = -62.0
ELEVATION_DEG = 28.0

FACE, EDGE = 0, 1
#: colours (RGB 0..1)
STRIP_DONE = (0.80, 0.74, 0.64)
HOLDER_DONE = (0.70, 0.74, 0.80)
STRIP_FULL = (0.84, 0.59, 0.28)
HOLDER_FULL = (0.50, 0.62, 0.80)
HIGHLIGHT = ((0.84, 0.15, 0.16), (0.12, 0.47, 0.71), (0.17, 0.63, 0.17), (0.58, 0.40, 0.74),
             (1.00, 0.50, 0.05), (0.55, 0.34, 0.29), (0.89, 0.47, 0.76), (0.09, 0.75, 0.81))


def highlight(k: int) -> tuple[float, float, float]:
    return HIGHLIGHT[k % len(HIGHLIGHT)]


@dataclass(frozen=True)
class Camera:
    """Orthographic camera: screen x = p · right, screen y = p · up, depth = p · towards."""

    azimuth_deg: float = AZIMUTH_DEG
    elevation_deg: float = ELEVATION_DEG

    def axes(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return self._basis

    @functools.cached_property
    def _basis(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        # computed once: a scene projects every plate cell on its own (thousands of calls)
        az, el = np.radians(self.azimuth_deg), np.radians(self.elevation_deg)
        towards = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
        right = np.cross(-towards, (0.0, 0.0, 1.0))
        right /= np.linalg.norm(right)
        up = np.cross(right, -towards)
        for v in (right, up, towards):
            v.flags.writeable = False
        return right, up, towards

    def project(self, p) -> tuple[np.ndarray, np.ndarray]:
        """(..., 3) points → ((..., 2) screen, (...) depth; larger = nearer)."""
        right, up, towards = self._basis
        p = np.asarray(p, dtype=np.float64)
        return np.stack([p @ right, p @ up], axis=-1), p @ towards


@dataclass(frozen=True)
class Scene:
    """Every part as projected polygons, sorted back to front (see the module docstring).

    paths : polygons in draw order (closed matplotlib ``Path``, screen mm, made once for
    every picture); part : (m,) index into ``ids``;
    kind : (m,) FACE or EDGE; shade : (m,) brightness factor of faces;
    anchors : part id → (2,) a visible point of the part (for labels); bounds : (x0, x1,
    y0, y1) of the whole object on screen
    """

    ids: tuple[str, ...]
    kinds: tuple[str, ...]
    paths: tuple
    part: np.ndarray
    kind: np.ndarray
    shade: np.ndarray
    anchors: dict
    bounds: tuple[float, float, float, float]


def choose_camera(holders) -> Camera:
    """The camera that sees every plate face-on enough: the azimuth (5° steps) with the
    largest smallest |sin| between the view and any plate, nearest ``AZIMUTH_DEG`` on ties
    (a plate seen edge-on is a line in the picture)."""
    dirs = []
    for piece in holders.pieces if holders is not None else ():
        o, eu, _, _ = _plate_frame(piece.placement)
        if abs(eu[2]) < 0.9:  # a vertical plate: its direction in xy
            dirs.append(np.degrees(np.arctan2(eu[1], eu[0])))
    if not dirs:
        return Camera()
    az = np.arange(-180.0, 180.0, 5.0)
    rel = np.radians(az[:, None] - np.asarray(dirs)[None, :])
    score = np.round(np.abs(np.sin(rel)).min(axis=1), 2)
    off = np.abs((az - AZIMUTH_DEG + 180.0) % 360.0 - 180.0)
    best = np.lexsort((off, -score))[0]
    return Camera(azimuth_deg=float(az[best]))


def _resample(points: np.ndarray, n: int) -> np.ndarray:
    seg = np.linalg.norm(np.diff(points, axis=0), axis=1)
    s = np.r_[0.0, np.cumsum(seg)]
    t = np.linspace(0.0, s[-1], max(n, 2))
    return np.column_stack([np.interp(t, s, points[:, k]) for k in range(points.shape[1])])


def _strip_polys(sub, d: float, t: float, n: int):
    """(quads (n-1, 4, 3), outer edges (n-1, 2, 3)) of a strip's top face."""
    pts = np.asarray(sub.points, dtype=np.float64)
    keep = np.r_[True, np.linalg.norm(np.diff(pts[:, :2], axis=0), axis=1) > 1e-9]
    pts = pts[keep]
    if len(pts) < 2:
        return np.zeros((0, 4, 3)), np.zeros((0, 2, 3))
    side = inward_side(pts[:, :2])
    p = _resample(pts, n)
    tan = np.gradient(p[:, :2], axis=0)
    tan /= np.maximum(np.linalg.norm(tan, axis=1, keepdims=True), 1e-12)
    nrm = side * np.column_stack([-tan[:, 1], tan[:, 0], np.zeros(len(p))])
    top = p + (0.0, 0.0, t / 2)
    inner = top + d * nrm
    quads = np.stack([top[:-1], top[1:], inner[1:], inner[:-1]], axis=1)
    edges = np.stack([top[:-1], top[1:]], axis=1)
    return quads, edges


def _plate_frame(placement):
    """(origin (3,), e_u (3,), e_z (3,), normal (3,)) of a plate's mid-plane."""
    o = placement.to_world([[0.0, 0.0]])[0]
    eu = placement.to_world([[1.0, 0.0]])[0] - o
    ez = placement.to_world([[0.0, 1.0]])[0] - o
    n = np.cross(eu, ez)
    return o, eu, ez, n / max(np.linalg.norm(n), 1e-12)


def _splits(piece, others) -> list[float]:
    """u where other plates' planes cross this one (cell edges go there)."""
    o, eu, _, _ = _plate_frame(piece.placement)
    out = []
    for q in others:
        if q is piece:
            continue
        qo, _, _, qn = _plate_frame(q.placement)
        den = float(eu @ qn)
        if abs(den) > 1e-6:
            out.append(float((qo - o) @ qn / den))
    return out


def _grid(lo: float, hi: float, step: float, extra) -> np.ndarray:
    cuts = list(np.arange(lo, hi, step)) + [hi] + [x for x in extra if lo < x < hi]
    return np.unique(np.round(cuts, 6))


def _plate_polys(piece, others):
    """(cells: list of (k, 3), outline segments (m, 2, 3), normal (3,)) of a holder piece."""
    poly = piece.polygon
    u0, z0, u1, z1 = poly.bounds
    step = max(u1 - u0, z1 - z0) / PLATE_CELLS
    us = _grid(u0, u1, step, _splits(piece, others))
    zs = _grid(z0, z1, step, ())
    ua, za = np.meshgrid(np.arange(len(us) - 1), np.arange(len(zs) - 1))
    ua, za = ua.ravel(), za.ravel()
    boxes = shapely.box(us[ua], zs[za], us[ua + 1], zs[za + 1])
    cells = shapely.intersection(poly, boxes)
    parts = shapely.get_parts(cells[~shapely.is_empty(cells)])
    parts = parts[shapely.get_type_id(parts) == 3]
    holed = shapely.get_num_interior_rings(parts) > 0
    if holed.any():
        tri = shapely.get_parts(shapely.constrained_delaunay_triangles(parts[holed]))
        parts = np.r_[parts[~holed], tri]
    o, eu, ez, n = _plate_frame(piece.placement)

    def world(uz):
        uz = np.asarray(uz, dtype=np.float64)
        return o + uz[..., :1] * eu + uz[..., 1:2] * ez

    faces = [world(shapely.get_coordinates(shapely.get_exterior_ring(c))[:-1]) for c in parts]
    rings = shapely.segmentize(shapely.get_rings(poly), step)
    segs = []
    for ring in rings:
        c = shapely.get_coordinates(ring)
        segs.append(np.stack([c[:-1], c[1:]], axis=1))
    segs = world(np.concatenate(segs)) if segs else np.zeros((0, 2, 3))
    return faces, segs, n


def build_scene(holders, springs, *, strip_thickness: float = 1.0,
                camera: Camera | None = None) -> Scene:
    """Project and depth-sort every strip and holder piece once (see the module docstring).

    holders : ``cam.holders.Holders`` or None; springs : ``SpringSet`` or None.
    """
    camera = camera or choose_camera(holders)
    right, up, towards = camera.axes()
    light = towards + 0.6 * right + 0.8 * up
    light /= np.linalg.norm(light)
    ids, kinds = [], []
    polys, part, kind, shade, depth = [], [], [], [], []
    anchors = {}

    def add_edges(segs, k):
        """Outline segments of part k, drawn just in front of its faces; their projection."""
        scr, dep = camera.project(segs)
        polys.extend(scr)
        depth.append(dep.mean(axis=1) + 1e-3)
        part.extend([k] * len(segs))
        kind.extend([EDGE] * len(segs))
        shade.append(np.ones(len(segs)))
        return scr, dep

    subs = list(springs.sub_springs) if springs is not None else []
    if subs:
        d = float(springs.d)
        lengths = np.array([float(np.linalg.norm(np.diff(np.asarray(s.points), axis=0),
                                                 axis=1).sum()) for s in subs])
        total = max(float(lengths.sum()), 1e-9)
        for sub, length in zip(subs, lengths, strict=True):
            n = int(np.clip(STRIP_BUDGET * length / total, 8, STRIP_BUDGET))
            quads, edges = _strip_polys(sub, d, strip_thickness, n)
            if not len(quads):
                continue
            k = len(ids)
            ids.append(sub.id)
            kinds.append("strip")
            scr, dep = camera.project(quads)
            polys += list(scr)
            depth.append(dep.mean(axis=1))
            part += [k] * len(quads)
            kind += [FACE] * len(quads)
            shade.append(np.full(len(quads), 0.78 + 0.22 * abs(light[2])))
            escr, edep = add_edges(edges, k)
            # label anchor: the outer edge point nearest the camera, halfway up the strip
            pts = edges[:, 0]
            mid = np.abs(np.arange(len(pts)) - len(pts) / 2) / len(pts)
            anchors[sub.id] = escr[int(np.argmax(edep[:, 0] - 0.3 * np.ptp(edep) * mid)), 0]
    pieces = list(holders.pieces) if holders is not None else []
    for piece in pieces:
        faces, segs, n = _plate_polys(piece, pieces)
        if not faces:
            continue
        k = len(ids)
        ids.append(piece.id)
        kinds.append("holder")
        for f in faces:
            scr, dep = camera.project(f)
            polys.append(scr)
            depth.append(np.array([dep.mean()]))
        part += [k] * len(faces)
        kind += [FACE] * len(faces)
        shade.append(np.full(len(faces), 0.62 + 0.38 * abs(float(n @ light))))
        add_edges(segs, k)
        # label anchor: the top of the piece (nearest the camera among the highest points)
        c = shapely.get_coordinates(piece.polygon)
        top = c[c[:, 1] >= c[:, 1].max() - 1e-6]
        p3 = piece.placement.to_world(top)
        s3, d3 = camera.project(p3)
        anchors[piece.id] = s3[int(np.argmax(d3))]
    if not polys:
        return Scene((), (), (), np.zeros(0, int), np.zeros(0, int), np.zeros(0), {},
                     (0.0, 1.0, 0.0, 1.0))
    from matplotlib.path import Path

    depth = np.concatenate(depth)
    order = np.argsort(depth, kind="stable")
    paths = tuple(Path(np.concatenate([polys[i], polys[i][:1]]), closed=True) for i in order)
    allpts = np.concatenate(polys)
    x0, y0 = allpts.min(axis=0)
    x1, y1 = allpts.max(axis=0)
    return Scene(tuple(ids), tuple(kinds), paths, np.asarray(part)[order],
                 np.asarray(kind)[order], np.concatenate(shade)[order], anchors,
                 (float(x0), float(x1), float(y0), float(y1)))


def set_title(ax, text: str, **kw) -> None:
    """``ax.set_title(text, **kw)`` at the height matplotlib would choose for our axes.

    Its automatic placement (no fixed ``y``) lays out the y tick labels once more on every
    draw, only to learn that nothing is above the axes; with tick labels below the axes (or
    none) the title sits at y = 1 plus its pad either way.
    """
    ax.set_title(text, y=1.0, **kw)


def draw_scene(ax, scene: Scene, colours: dict, *, edge_dark: float = 0.45,
               margin: float = 0.04) -> None:
    """Draw the parts named in ``colours`` (part id → RGB) in one collection on ``ax``.

    Faces get their colour times their shade, edges a darker tone of it; the axes' limits are
    the whole object's (every picture of a guide frames the same way). The collection is
    rasterised in vector output: thousands of small polygons cost seconds per page as PDF
    paths, a fraction of that as one image.
    """
    from matplotlib.collections import PathCollection

    x0, x1, y0, y1 = scene.bounds
    pad = margin * max(x1 - x0, y1 - y0)
    ax.set_xlim(x0 - pad, x1 + pad)
    ax.set_ylim(y0 - pad, y1 + pad)
    ax.set_aspect("equal")
    ax.set_axis_off()
    table = np.full((len(scene.ids), 3), np.nan)
    for i, pid in enumerate(scene.ids):
        if pid in colours:
            table[i] = colours[pid]
    if not len(scene.paths):
        return
    base = table[scene.part]
    sel = np.nonzero(~np.isnan(base[:, 0]))[0]
    if not len(sel):
        return
    base = base[sel]
    is_edge = scene.kind[sel] == EDGE
    face = np.clip(base * scene.shade[sel, None], 0, 1)
    rgba_face = np.column_stack([face, np.where(is_edge, 0.0, 1.0)])
    edge = np.where(is_edge[:, None], base * edge_dark, face)
    rgba_edge = np.column_stack([edge, np.ones(len(sel))])
    # one line width for all: per-item widths make matplotlib scale dashes per item
    coll = PathCollection([scene.paths[i] for i in sel], facecolors=rgba_face,
                          edgecolors=rgba_edge, linewidths=0.5, antialiaseds=True)
    coll.set_rasterized(True)
    # the limits are the scene's (set above): data limits over every path would cost a
    # pass over ~10^4 paths per picture for nothing
    ax.add_collection(coll, autolim=False)


def callouts(ax, labels, *, fontsize: float = 8.0) -> None:
    """Labels outside the object with leader lines: ``labels`` = [(text, (x, y), RGB)].

    Left of the object for anchors on its left half, right otherwise; stacked so that they
    do not overlap.
    """
    if not labels:
        return
    x0, x1 = ax.get_xlim()
    y0, y1 = ax.get_ylim()
    cx = 0.5 * (x0 + x1)
    gap = 0.045 * (y1 - y0) * fontsize / 8.0
    for left in (True, False):
        side = sorted((lab for lab in labels if (lab[1][0] < cx) == left),
                      key=lambda lab: lab[1][1])
        if not side:
            continue
        ys = np.array([lab[1][1] for lab in side], dtype=np.float64)
        for i in range(1, len(ys)):  # push up to keep the spacing, then shift all into view
            ys[i] = max(ys[i], ys[i - 1] + gap)
        over = ys[-1] - (y1 - gap / 2)
        if over > 0:
            ys -= over
        for i in range(len(ys) - 2, -1, -1):
            ys[i] = min(ys[i], ys[i + 1] - gap)
        xt = x0 + 0.02 * (x1 - x0) if left else x1 - 0.02 * (x1 - x0)
        for (text, (ax_, ay), rgb), yt in zip(side, ys, strict=True):
            # the leader starts at the label's centre, under its opaque box: clipping it to
            # the box (matplotlib's default patchA) costs a Bezier search per label per draw
            ax.annotate(text, (ax_, ay), xytext=(xt, yt), fontsize=fontsize, weight="bold",
                        color=rgb, ha="left" if left else "right", va="center",
                        arrowprops={"arrowstyle": "-", "color": rgb, "lw": 0.7,
                                    "patchA": None, "shrinkA": 0, "shrinkB": 0},
                        bbox={"boxstyle": "round,pad=0.15", "fc": "white", "ec": rgb,
                              "lw": 0.6})
            ax.plot([ax_], [ay], "o", ms=2.5, color=rgb)


def _arc(ax, centre, r, a0, a1, colour, text=None):
    t = np.radians(np.linspace(a0, a1, 40))
    ax.plot(centre[0] + r * np.cos(t), centre[1] + r * np.sin(t), color=colour, lw=0.7)
    if text:
        m = np.radians(0.5 * (a0 + a1))
        ax.text(centre[0] + 1.12 * r * np.cos(m), centre[1] + 1.12 * r * np.sin(m), text,
                fontsize=7, color=colour, ha="center", va="center")


def draw_top_view(ax, holders, springs, colours: dict | None = None, *, marks=()) -> None:
    """Looking down the spring axis: the windings, every plate as the line it stands on with
    its id and angle, the 0° direction (+x) and each plate's angle drawn as an arc.

    Each plate's arrowhead marks its +u end (the way its engraved text reads).
    colours : piece id → RGB of pieces to highlight (others grey); marks : xy of crossings
    to mark with an x (where plates are slotted together)
    """
    colours = colours or {}
    ax.set_aspect("equal")
    ax.tick_params(labelsize=6)
    subs = list(springs.sub_springs) if springs is not None else []
    for sub in subs:
        p = np.asarray(sub.flat)[:, :2]
        step = max(1, len(p) // 400)
        ax.plot(p[::step, 0], p[::step, 1], color=STRIP_DONE, lw=0.6, zorder=1)
    pieces = list(holders.pieces) if holders is not None else []
    if not pieces:
        return
    allxy = np.concatenate([np.asarray(s.flat)[:, :2] for s in subs] +
                           [p.placement.to_world(shapely.get_coordinates(p.polygon))[:, :2]
                            for p in pieces])
    span = float(np.ptp(allxy, axis=0).max()) or 1.0
    origins: dict[tuple, list] = {}
    for piece in pieces:
        c = shapely.get_coordinates(piece.polygon)
        u_lo, u_hi = float(c[:, 0].min()), float(c[:, 0].max())
        a, b = piece.placement.to_world([[u_lo, 0.0], [u_hi, 0.0]])[:, :2]
        # with highlighted pieces, the others are thin grey lines without labels
        shown = not colours or piece.id in colours
        rgb = colours.get(piece.id, (0.45, 0.5, 0.6) if not colours else (0.72, 0.74, 0.78))
        ax.plot([a[0], b[0]], [a[1], b[1]], color=rgb, lw=3.0 if shown else 1.2,
                solid_capstyle="butt", zorder=3 if shown else 2)
        if not shown:
            continue
        ax.annotate("", b, xytext=b - 0.06 * span * (b - a) / max(np.linalg.norm(b - a), 1e-9),
                    arrowprops={"arrowstyle": "-|>", "color": rgb, "lw": 1.0,
                                "mutation_scale": 9}, zorder=4)
        ang = float(getattr(piece.placement, "angle_deg", np.degrees(np.arctan2(*(b - a)[::-1]))))
        u = (b - a) / max(np.linalg.norm(b - a), 1e-9)
        tip = b + 0.03 * span * u
        ax.text(tip[0], tip[1], f"{piece.id} {ang % 360:.0f}°", fontsize=7, color=rgb,
                weight="bold", ha="left" if u[0] > 0.3 else "right" if u[0] < -0.3 else "center",
                va="bottom" if u[1] > 0.3 else "top" if u[1] < -0.3 else "center", zorder=5,
                bbox={"boxstyle": "round,pad=0.1", "fc": "white", "ec": "none", "alpha": 0.8})
        key = tuple(np.round(piece.placement.to_world([[0.0, 0.0]])[0, :2], 1))
        origins.setdefault(key, []).append((ang, rgb, piece.id))
    for key, plates in origins.items():
        o = np.asarray(key, dtype=np.float64)
        r0 = 0.16 * span
        ax.annotate("", o + (0.3 * span, 0.0), xytext=o,
                    arrowprops={"arrowstyle": "-|>", "color": "black", "lw": 0.8,
                                "ls": "--", "mutation_scale": 8})
        ax.text(o[0] + 0.31 * span, o[1], "0°", fontsize=7, va="center")
        seen = set()
        for k, (ang, rgb, _pid) in enumerate(sorted(plates)):
            a = ang % 360
            if round(a, 1) in seen or abs(a) < 0.5:
                continue
            seen.add(round(a, 1))
            _arc(ax, o, r0 * (0.6 + 0.25 * k), 0.0, a, rgb, f"{a:.0f}°")
        ax.plot([o[0]], [o[1]], "k+", ms=6)
    for xy in marks:
        ax.plot([xy[0]], [xy[1]], "x", color="black", ms=7, mew=1.5, zorder=6)
    pad = 0.15 * span  # room for the labels
    lo, hi = allxy.min(axis=0) - pad, allxy.max(axis=0) + pad
    if origins:  # and the 0° arrows
        hi[0] = max(hi[0], max(k[0] for k in origins) + 0.4 * span)
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_xlabel("x (mm)", fontsize=7)
    ax.set_ylabel("y (mm)", fontsize=7)


def thin_numbers(numbered, spacing: float):
    """The (notch, number) pairs whose numbers can be printed ``spacing`` apart along z on
    each side: always the lowest and highest of a run, between them greedily from the
    bottom, preferring multiples of 5 when space is short."""
    out = []
    for inward in (1, -1):
        side = sorted((p for p in numbered if int(p[0].inward) == inward),
                      key=lambda p: p[0].z)
        if not side:
            continue
        step = 1
        for step in (1, 2, 5, 10, 20, 50, 100):
            pick = [p for p in side if p[1] % step == 0 or p is side[0] or p is side[-1]]
            zs = np.array([p[0].z for p in pick])
            if len(zs) < 2 or np.diff(zs)[:-1].min(initial=np.inf) >= spacing:
                break
        kept = [pick[0]]
        for p in pick[1:]:
            if p[0].z - kept[-1][0].z >= spacing:
                kept.append(p)
        if kept[-1] is not side[-1] and len(side) > 1:
            if side[-1][0].z - kept[-1][0].z < spacing and len(kept) > 1:
                kept.pop()
            kept.append(side[-1])
        out += kept
    return out


def _panel(fig, rect, xlim, ylim):
    """(data → display transform, clip box, (width, height) in inches) of a picture with
    equal aspect in ``rect`` (figure fraction): the box that an axes at ``rect`` with these
    limits and ``set_aspect("equal")`` shrinks to, centred in ``rect``."""
    from matplotlib.transforms import Affine2D, Bbox, TransformedBbox

    fw, fh = fig.get_size_inches()
    x, y, w, h = rect
    dx, dy = xlim[1] - xlim[0], ylim[1] - ylim[0]
    k = min(w * fw / dx, h * fh / dy)  # inches per data unit
    bw, bh = k * dx, k * dy
    bx, by = x * fw + (w * fw - bw) / 2, y * fh + (h * fh - bh) / 2
    trans = Affine2D().translate(-xlim[0], -ylim[0]).scale(k).translate(bx, by)
    return (trans + fig.dpi_scale_trans,
            TransformedBbox(Bbox.from_bounds(bx, by, bw, bh), fig.dpi_scale_trans), (bw, bh))


def draw_piece(fig, rect, part, piece, numbered, colour, *, title: str | None = None,
               layer: int = 0) -> None:
    """A holder piece as cut, engraved face towards the viewer (+u right, z up), in ``rect``
    (figure fraction): outline, engraving, and the notches in ``numbered`` ((Notch, number)
    pairs) filled in ``colour`` with their number beside them.

    Drawn straight on the figure, as an axes with equal aspect and no axis would draw it
    (``_panel``): a strip's page has up to six pieces, and an axes costs more to make than
    its piece to draw. A higher ``layer`` draws over a lower one, as a later axes would.
    """
    import matplotlib as mpl
    from matplotlib.collections import LineCollection
    from matplotlib.lines import Line2D
    from matplotlib.patches import Polygon, Rectangle
    from matplotlib.text import Text
    from matplotlib.transforms import ScaledTranslation

    poly = piece.polygon
    u0, z0, u1, z1 = poly.bounds
    pad = 0.12 * max(u1 - u0, z1 - z0)
    trans, clip, (bw, bh) = _panel(fig, rect, (u0 - pad, u1 + pad),
                                   (z0 - 0.03 * pad, z1 + 0.03 * pad))

    def add(artist, clipped=True):  # an axes clips what it draws to its box, not text
        artist.set_zorder(artist.get_zorder() + 5 * layer)
        artist.set_transform(trans)
        if clipped:
            artist.set_clip_box(clip)
        fig.add_artist(artist)

    rings = shapely.get_rings(poly)  # exterior first, then the holes
    for i, ring in enumerate(rings):
        c = shapely.get_coordinates(ring)
        add(Polygon(c, closed=True, color=(0.91, 0.93, 0.96) if i == 0 else "white", lw=0,
                    zorder=0))
        add(Line2D(c[:, 0], c[:, 1], color=HOLDER_FULL, lw=0.6, zorder=1))
    if part is not None and part.engrave:
        add(LineCollection([np.asarray(e) for e in part.engrave], colors=[(0.1, 0.3, 0.9)],
                           linewidths=0.4))
    fs = 6.0
    # the text height in data units: numbers closer than that along an edge are thinned out
    scale = max((z1 - z0 + 0.06 * pad) / max(bh * 72.0, 1e-9),  # mm per point
                (u1 - u0 + 2 * pad) / max(bw * 72.0, 1e-9))
    for n, _number in numbered:
        lo = n.z_lo if np.isfinite(n.z_lo) else n.z - n.height / 2
        hi = n.z_hi if np.isfinite(n.z_hi) else n.z + n.height / 2
        a, b = sorted((n.u, n.u + n.inward * n.depth))
        add(Rectangle((a, lo), b - a, hi - lo, color=colour, lw=0, zorder=3))
    for n, number in thin_numbers(numbered, 1.15 * fs * scale):
        x = n.u - n.inward * 0.02 * (u1 - u0)
        add(Text(x, n.z, str(number), fontsize=fs, color=colour, weight="bold",
                 ha="right" if n.inward > 0 else "left", va="center", zorder=4), clipped=False)
    if title:  # where an axes puts its title: top centre, axes.titlepad above
        pad_in = mpl.rcParams["axes.titlepad"] / 72.0
        t = Text((u0 + u1) / 2, z1 + 0.03 * pad, title, fontsize=7, weight="bold",
                 ha="center", va="baseline")
        t.set_transform(trans + ScaledTranslation(0.0, pad_in, fig.dpi_scale_trans))
        t.set_zorder(t.get_zorder() + 5 * layer)
        fig.add_artist(t)


__all__ = ["Camera", "Scene", "build_scene", "callouts", "draw_piece", "draw_scene",
           "draw_top_view", "highlight", "set_title"]
