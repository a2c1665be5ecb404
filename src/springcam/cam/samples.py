"""Analytic sub-springs (conical spirals) for tests, benchmarks and examples.

A conical spring of winding pitch p = d + g + extra: the flat curve is the Archimedean spiral
r(θ) = r0 − p·θ/2π, the 3D curve climbs h per turn. It lets the CAM stage be tested without
the geometry pipeline, with known strip width, gap and cut lengths.
"""

from __future__ import annotations

import numpy as np

from springcam.geometry.model import Spring, SpringSet, SubSpring


def spiral_sub_spring(
    id: str = "S1.1",
    *,
    r0: float = 60.0,
    turns: float = 3.0,
    d: float = 3.0,
    g: float = 1.0,
    extra: float = 0.0,
    h: float = 8.0,
    z0: float = 0.0,
    centre=(0.0, 0.0),
    step_mm: float = 0.5,
    f: int = 1,
    clockwise: bool = False,
) -> SubSpring:
    """One conical spiral sub-spring; ``f = +1`` starts outside and winds in while rising."""
    pitch = d + g + extra
    if r0 - pitch * turns <= d:
        raise ValueError("spiral reaches the centre; use fewer turns or a larger r0")
    # sample by arc length ~ step_mm
    r_mean = r0 - pitch * turns / 2
    n = max(int(2 * np.pi * r_mean * turns / step_mm), 16)
    t = np.linspace(0.0, 2 * np.pi * turns, n)
    r = r0 - pitch * t / (2 * np.pi)
    if f < 0:
        r = r[::-1]
    sign = -1.0 if clockwise else 1.0
    xy = np.c_[r * np.cos(sign * t), r * np.sin(sign * t)] + np.asarray(centre, float)
    z = z0 + h * t / (2 * np.pi)
    pts = np.c_[xy, z]
    length = float(np.linalg.norm(np.diff(pts, axis=0), axis=1).sum())
    return SubSpring(
        id=id,
        spring_id=id.split(".")[0],
        points=pts,
        flat=xy,
        f=f,
        turns=turns,
        length_mm=length,
        z_range=(float(z[0]), float(z[-1])),
        layers=(),
        min_gap_mm=g + extra,
    )


def spiral_spring_set(n: int = 4, *, d: float = 3.0, g: float = 1.0, h: float = 8.0,
                      r0: float = 60.0, turns: float = 3.0, step_mm: float = 0.5) -> SpringSet:
    """One spring of ``n`` stacked conical sub-springs, alternating f, shrinking radii."""
    subs = []
    z = 0.0
    for k in range(n):
        rk = r0 * 0.85**k
        tk = max(1.2, min(turns, (rk - d - 4.0) / (d + g) - 0.5))
        s = spiral_sub_spring(f"S1.{k + 1}", r0=rk, turns=tk, d=d, g=g, h=h, z0=z,
                              f=1 if k % 2 == 0 else -1, step_mm=step_mm)
        subs.append(s)
        z = s.z_range[1]
    a_min = (d + g) / np.hypot(d + g, h)
    return SpringSet(springs=(Spring(id="S1", sub_springs=tuple(subs)),), d=d, g=g, h=h,
                     a_min=float(a_min))


def cone_shape(*, a_min: float = 0.25):
    """A layered 120 mm cone (r 60 → 20 mm) standing in for an optimised shape: a ConeShape
    for CAM, holder and plan-folder tests without the shape stage."""
    from springcam.geometry.model import ConeShape, Segmentation
    from springcam.geometry.shapes import layered_revolution

    layered = layered_revolution(lambda z: 60.0 - 40.0 * np.asarray(z) / 120.0, height=120.0,
                                 slices=24, sections=48)
    v, f = layered.vertices, layered.faces
    nz = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])[:, 2]
    seg = Segmentation(f=np.where(layered.layer_normal_z() >= 0, 1, -1), cones=1,
                       mismatch=-1.0, switches=0,
                       branches=(tuple(range(layered.n_layers)),), parts_lower_bound=1)
    return ConeShape(layered=layered, segmentation=seg, vertices=v,
                     face_f=np.where(nz >= 0, 1, -1), a_min=a_min, min_fnz=a_min,
                     displacement=np.zeros(len(v)), max_deviation_mm=0.0,
                     mean_deviation_mm=0.0, iterations=0, solver_status="test")


def cone_row(n: int = 2, *, d: float = 3.0, g: float = 1.0, h: float = 8.0,
             radius: float = 40.0, spacing: float = 100.0, height: float = 56.0):
    """``n`` cones side by side on a slab, one spring of conical spirals on each (the first
    split in two sub-springs): a multi-spring (shape, SpringSet) for CAM, holders and guide tests
    without the geometry pipeline. The surfaces fall by d + g per turn, so the spirals lie on
    them and pack. Returns (ConeShape, SpringSet).
    """
    import trimesh

    from springcam.geometry.model import ConeShape, LayeredMesh, Segmentation, Spring
    from springcam.geometry.shapes import _manifold, _trimesh, revolve

    slope = (d + g) / h
    z = np.linspace(-3.0, height, 30)
    xs = [spacing * (k - (n - 1) / 2) for k in range(n)]
    # a slab under the cones joins them into one object (holders can tie the springs)
    base = trimesh.creation.box(extents=(spacing * (n - 1) + 2.0 * radius, radius, 4.0))
    base.apply_translation((0.0, 0.0, -4.0))
    solid = _manifold(base)
    for x in xs:
        c = revolve(radius - slope * z, z, sections=64)
        c.apply_translation((x, 0.0, 0.0))
        solid = solid + _manifold(c)
    mesh = _trimesh(solid)
    v, f = np.asarray(mesh.vertices), np.asarray(mesh.faces)
    lay = LayeredMesh(vertices=v, faces=f, heights=np.array([0.0]),
                      face_layer=np.zeros(len(f), int), layer_slab=np.array([0]),
                      vertex_plane=-np.ones(len(v), int), slices=(), layer_pairs=np.zeros((0, 2)))
    seg = Segmentation(f=np.array([1]), cones=1, mismatch=-1.0, switches=0, branches=((0,),),
                       parts_lower_bound=1)
    shape = ConeShape(layered=lay, segmentation=seg, vertices=v, face_f=np.ones(len(f), int),
                      a_min=0.2, min_fnz=0.2, displacement=np.zeros(len(v)),
                      max_deviation_mm=0.0, mean_deviation_mm=0.0, iterations=0,
                      solver_status="sample")

    def spiral(sid, x, z0, turns):
        return spiral_sub_spring(sid, r0=radius - slope * z0, turns=turns, d=d, g=g, h=h, z0=z0,
                                 centre=(x, 0.0), step_mm=1.0)

    springs = []
    for k, x in enumerate(xs, 1):
        if k == 1:
            subs = (spiral("S1.1", x, 2.0, 3.0), spiral("S1.2", x, 26.0, 2.5))
        else:
            subs = (spiral(f"S{k}.1", x, 2.0, 4.0 - 0.5 * (k % 2)),)
        springs.append(Spring(id=f"S{k}", sub_springs=subs, axis_xy=np.array([x, 0.0])))
    a_min = (d + g) / np.hypot(d + g, h)
    return shape, SpringSet(springs=tuple(springs), d=d, g=g, h=h, a_min=float(a_min))
