"""Toolpaths: per sheet one ``Job`` — engraving first, then cuts inside-out, short travel.

Order rules. Engrave everything while the sheet is still whole and flat. A cut whose
region lies inside another closed cut (a hole, a single-style gap line, a part sitting in a
spiral's middle) is cut before that enclosing cut, so nothing drops out or shifts before it
is finished. Within those rules the travel is kept short: greedy nearest neighbour (closed
paths start at their vertex nearest the head, open paths from their nearer end), then 2-opt
moves that keep the precedence. Passes from the profile repeat a path right away, so a
part is finished while it is still held by the sheet.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely
from shapely.geometry import LineString, Polygon

from springcam import tol as tolerances
from springcam.cam import kerf as kerf_mod
from springcam.cam.layout import place_points
from springcam.cam.model import Sheet
from springcam.typed import FloatArray, frozen


@dataclass(frozen=True)
class ToolPath:
    """One continuous laser-on path in the sheet frame (mm).

    points : (k, 2) float; closed paths repeat the first point at the end
    op : "engrave" | "cut"
    part_id : the part it belongs to
    passes : how many times it is run in a row
    """

    points: FloatArray
    op: str
    part_id: str
    closed: bool = False
    passes: int = 1

    def __post_init__(self):
        object.__setattr__(self, "points", frozen(self.points, np.float64))

    @property
    def length_mm(self) -> float:
        return float(np.linalg.norm(np.diff(self.points, axis=0), axis=1).sum())


@dataclass(frozen=True)
class Job:
    """Everything the laser does on one sheet, in order."""

    sheet: Sheet
    profile: object  # params.Profile
    paths: tuple[ToolPath, ...]

    def length_mm(self, op: str) -> float:
        """Laser-on length of ``op`` including passes."""
        return float(sum(p.length_mm * p.passes for p in self.paths if p.op == op))

    @property
    def travel_mm(self) -> float:
        pos = np.zeros(2)
        total = 0.0
        for p in self.paths:
            total += float(np.linalg.norm(p.points[0] - pos))
            pos = p.points[-1]
        return total


def _rotate_closed(pts: np.ndarray, here: np.ndarray) -> np.ndarray:
    ring = pts[:-1]
    i = int(np.argmin(((ring - here) ** 2).sum(axis=1)))
    ring = np.roll(ring, -i, axis=0)
    return np.vstack([ring, ring[:1]])


def _order(paths: list[ToolPath], before: list[set[int]], start=(0.0, 0.0)) -> list[ToolPath]:
    """Greedy nearest neighbour with precedence ``before[i]`` (paths that must come before i),
    then precedence-keeping 2-opt on fixed orientations of open paths."""
    n = len(paths)
    if n == 0:
        return []
    starts = np.array([p.points[0] for p in paths])
    ends = np.array([p.points[-1] for p in paths])
    closed = np.array([p.closed for p in paths])
    open_ = ~closed
    done = np.zeros(n, bool)
    waiting = np.array([len(b) for b in before])
    after = [[] for _ in range(n)]
    for i, b in enumerate(before):
        for j in b:
            after[j].append(i)
    here = np.asarray(start, float)
    seq, flip = [], []
    for _ in range(n):
        ok = ~done & (waiting == 0)
        ds = ((starts - here) ** 2).sum(axis=1)
        de = np.where(open_, ((ends - here) ** 2).sum(axis=1), np.inf)
        cost = np.minimum(ds, de)
        # closed paths: distance to their nearest vertex
        cand = np.flatnonzero(ok)
        cl = cand[closed[cand]]
        for i in cl:
            cost[i] = ((paths[i].points - here) ** 2).sum(axis=1).min()
        cost[~ok] = np.inf
        i = int(np.argmin(cost))
        f = bool(open_[i] and de[i] < ds[i])
        seq.append(i)
        flip.append(f)
        done[i] = True
        for j in after[i]:
            waiting[j] -= 1
        if closed[i]:
            pts = _rotate_closed(paths[i].points, here)
            paths[i] = ToolPath(pts, paths[i].op, paths[i].part_id, True, paths[i].passes)
            starts[i] = ends[i] = pts[0]
            here = pts[0]
        else:
            here = starts[i] if f else ends[i]
    out = []
    for i, f in zip(seq, flip, strict=True):
        p = paths[i]
        out.append(ToolPath(p.points[::-1], p.op, p.part_id, p.closed, p.passes) if f else p)
    return _two_opt(out, [set(seq.index(j) for j in before[i]) for i in seq], start)


def _two_opt(paths: list[ToolPath], before_pos: list[set[int]], start, sweeps: int = 4):
    """Reverse segments of the sequence when that shortens travel and keeps precedence."""
    n = len(paths)
    if n < 4:
        return paths
    paths = list(paths)
    # a reversal of [a, b] is illegal if a precedence pair lies inside it
    pairs = [(j, i) for i in range(n) for j in before_pos[i]]
    for _ in range(sweeps):
        improved = False
        s = np.array([p.points[0] for p in paths])
        e = np.array([p.points[-1] for p in paths])
        prev_end = np.vstack([np.asarray(start, float)[None], e[:-1]])
        for a in range(n - 1):
            # segment a..b reversed: travel prev_end[a]→s[a] and e[b]→s[b+1] become
            # prev_end[a]→e[b] and s[a]→s[b+1]
            bmax = n - 1
            for pj, pi in pairs:
                if pj >= a and pi <= bmax and pi > pj:
                    bmax = min(bmax, pi - 1)
            if bmax <= a:
                continue
            b = np.arange(a + 1, bmax + 1)
            nxt = np.vstack([s[1:], [np.nan, np.nan]])
            old = np.linalg.norm(s[a] - prev_end[a]) + np.nan_to_num(
                np.linalg.norm(nxt[b] - e[b], axis=1))
            new = np.linalg.norm(e[b] - prev_end[a], axis=1) + np.nan_to_num(
                np.linalg.norm(nxt[b] - s[a], axis=1))
            gain = old - new
            k = int(np.argmax(gain))
            if gain[k] > 1e-6:
                bb = int(b[k])
                seg = [
                    ToolPath(p.points[::-1], p.op, p.part_id, p.closed, p.passes)
                    for p in reversed(paths[a : bb + 1])
                ]
                paths[a : bb + 1] = seg
                # positions inside the segment are mirrored
                mapping = {old_i: a + bb - old_i for old_i in range(a, bb + 1)}
                new_before = [set() for _ in range(n)]
                for i in range(n):
                    ni = mapping.get(i, i)
                    new_before[ni] = {mapping.get(j, j) for j in before_pos[i]}
                before_pos = new_before
                pairs = [(j, i) for i in range(n) for j in before_pos[i]]
                s = np.array([p.points[0] for p in paths])
                e = np.array([p.points[-1] for p in paths])
                prev_end = np.vstack([np.asarray(start, float)[None], e[:-1]])
                improved = True
        if not improved:
            break
    return paths


def simplify_path(points, tol: float = tolerances.PATH_SIMPLIFY_MM) -> np.ndarray:
    """Douglas–Peucker within ``tol`` (keeps the ends; closed rings stay closed)."""
    pts = np.asarray(points, dtype=np.float64)
    if tol <= 0 or len(pts) < 3:
        return pts
    out = shapely.get_coordinates(shapely.simplify(LineString(pts), tol, preserve_topology=False))
    return out if len(out) >= 2 else pts[[0, -1]]


def sheet_paths(sheet: Sheet, parts_by_id, profile) -> tuple[list[ToolPath], list[ToolPath]]:
    """(engrave, cut) paths of every part on ``sheet``, in the sheet frame, unordered.

    Paths are simplified within ``tol.PATH_SIMPLIFY_MM`` (a fraction of the kerf's own
    precision) so dense input curves do not bloat the files.
    """
    engrave, cut = [], []
    for pl in sheet.placements:
        part = parts_by_id[pl.part_id]
        for e in part.engrave:
            if len(e) >= 2:
                engrave.append(ToolPath(simplify_path(place_points(e, pl)), "engrave", part.id, False,
                                        profile.engrave.passes))
        for line in part.cut_lines:
            cut.append(ToolPath(simplify_path(place_points(line, pl)), "cut", part.id, False,
                                profile.cut.passes))
        for ring, _is_hole in kerf_mod.cut_paths(part.shape, profile.kerf_mm):
            cut.append(ToolPath(simplify_path(place_points(ring, pl)), "cut", part.id, True,
                                profile.cut.passes))
    return engrave, cut


def _precedence(cut: list[ToolPath]) -> list[set[int]]:
    """before[i] = the cuts lying inside closed cut i (they must run before it)."""
    n = len(cut)
    before = [set() for _ in range(n)]
    closed = [i for i, p in enumerate(cut) if p.closed and len(p.points) >= 4]
    if not closed:
        return before
    polys = [Polygon(cut[i].points) for i in closed]
    polys = [p if p.is_valid else p.buffer(0) for p in polys]
    probe = np.array([p.points[len(p.points) // 2] for p in cut])
    tree = shapely.STRtree(polys)
    pts = shapely.points(probe)
    q_pt, q_poly = tree.query(pts, predicate="within")
    for ip, jp in zip(q_pt, q_poly, strict=True):
        outer = closed[int(jp)]
        if outer != int(ip):
            before[outer].add(int(ip))
    return before


def make_job(sheet: Sheet, parts_by_id, profile, *, start=(0.0, 0.0)) -> Job:
    """Ordered toolpaths of one sheet."""
    engrave, cut = sheet_paths(sheet, parts_by_id, profile)
    e_order = _order(engrave, [set() for _ in engrave], start)
    here = e_order[-1].points[-1] if e_order else np.asarray(start, float)
    c_order = _order(cut, _precedence(cut), here)
    return Job(sheet=sheet, profile=profile, paths=tuple(e_order + c_order))


def check_order(job: Job) -> list[str]:
    """Problems with a job's order (engraving after a cut, a cut after its enclosing cut)."""
    problems = []
    ops = [p.op for p in job.paths]
    if "cut" in ops and "engrave" in ops[ops.index("cut"):]:
        problems.append("engraving after a cut")
    cut = [p for p in job.paths if p.op == "cut"]
    for i, before in enumerate(_precedence(cut)):
        for j in before:
            if j > i:
                problems.append(f"cut {j} of {cut[j].part_id} runs after enclosing cut {i}")
    return problems
