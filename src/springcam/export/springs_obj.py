"""Springs as a Wavefront OBJ: one object ``o <sub-spring id>`` of ``l`` polylines each.

Spring frame, millimetres. A pure function returning text (writing is one atomic step
elsewhere), so golden-file tests are trivial.
"""

from __future__ import annotations

import io

import numpy as np

from springcam.geometry.model import SpringSet


def springs_obj(springs: SpringSet, *, precision: int = 4) -> str:
    """OBJ text: for every sub-spring its vertices ``v x y z`` and one ``l`` polyline."""
    out = io.StringIO()
    out.write("# springcam springs (spring frame, mm)\n")
    out.write(f"# d {springs.d:g} g {springs.g:g} h {springs.h:g} a_min {springs.a_min:g}\n")
    base = 1
    fmt = f"v %.{precision}f %.{precision}f %.{precision}f"
    for spring in springs.springs:
        for sub in spring.sub_springs:
            pts = np.asarray(sub.points)
            out.write(f"o {sub.id}\n")
            np.savetxt(out, pts, fmt=fmt)
            idx = np.arange(base, base + len(pts))
            out.write("l " + " ".join(map(str, idx.tolist())) + "\n")
            base += len(pts)
    return out.getvalue()


def read_springs_obj(text: str) -> dict[str, np.ndarray]:
    """Parse what ``springs_obj`` wrote: sub-spring id → (n, 3) polyline (for tests/tools)."""
    verts: list[list[float]] = []
    objects: dict[str, np.ndarray] = {}
    name = None
    joined = text.replace("\\\n", " ")
    for line in joined.splitlines():
        parts = line.split()
        if not parts or parts[0].startswith("#"):
            continue
        if parts[0] == "o":
            name = parts[1]
        elif parts[0] == "v":
            verts.append([float(x) for x in parts[1:4]])
        elif parts[0] == "l" and name is not None:
            idx = np.array([int(x) - 1 for x in parts[1:]])
            objects[name] = np.asarray(verts)[idx]
    return objects
