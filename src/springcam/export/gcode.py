"""GRBL 1.1 laser G-code of one sheet's job.

What makes it run fast on real GRBL (see shared GRBL.md, "Laser mode"): one ``M4`` for the
whole job, the power as an ``S`` word on the motion lines (an S-only line or an M3/M4/M5
change is a full stop plus the ``$1`` delay), ``G0`` for travel (never fires in laser mode),
arcs as ``G2``/``G3`` where the curve fits one within the tolerance and polylines simplified
(Douglas–Peucker) so the 15-block look-ahead is not starved by needlessly short segments.
Every line stays ≤ 79 significant characters (``error:11`` otherwise).
"""

from __future__ import annotations

import math
import re

import numpy as np
import shapely
from shapely.geometry import LineString

from springcam import tol as tolerances
from springcam.errors import LayoutError
from springcam.export.kerf_note import kerf_note_lines

MAX_LINE = 79
ALLOWED_WORDS = {"G": {0, 1, 2, 3, 4, 21, 90}, "M": {4, 5}}
AXIS_WORDS = set("XYIJFSP")
MAX_ARC_RADIUS_MM = 5000.0
MAX_ARC_SWEEP = 1.5 * math.pi  # per G2/G3 line (never near a full circle: start ≠ end)
MIN_ARC_POINTS = 4


def _num(v: float) -> str:
    s = f"{v:.3f}".rstrip("0").rstrip(".")
    return "0" if s in ("-0", "") else s


# ----------------------------------------------------------------------------- fitting


def _circle(p0, p1, p2):
    """Centre and radius of the circle through three points (None if collinear)."""
    ax, ay = p0
    bx, by = p1
    cx, cy = p2
    d = 2 * (ax * (by - cy) + bx * (cy - ay) + cx * (ay - by))
    if abs(d) < 1e-12:
        return None
    a2, b2, c2 = ax * ax + ay * ay, bx * bx + by * by, cx * cx + cy * cy
    ux = (a2 * (by - cy) + b2 * (cy - ay) + c2 * (ay - by)) / d
    uy = (a2 * (cx - bx) + b2 * (ax - cx) + c2 * (bx - ax)) / d
    r = math.hypot(ax - ux, ay - uy)
    return np.array([ux, uy]), r


def _arc_ok(pts: np.ndarray, i: int, j: int, tol: float):
    """Arc through pts[i], pts[(i+j)//2], pts[j] fitting every point of i..j within ``tol``
    (radial error plus the sagitta of each chord). Returns (centre, ccw) or None."""
    fit = _circle(pts[i], pts[(i + j) // 2], pts[j])
    if fit is None:
        return None
    c, r = fit
    if r > MAX_ARC_RADIUS_MM:
        return None
    seg = pts[i : j + 1] - c
    rad_err = np.abs(np.hypot(seg[:, 0], seg[:, 1]) - r)
    ang = np.arctan2(seg[:, 1], seg[:, 0])
    # the steps between neighbours, unwrapped into (−π, π] (np.unwrap's, at a fifth of
    # its cost: this test runs once per polyline point of every part)
    dang = (ang[1:] - ang[:-1] + math.pi) % (2.0 * math.pi) - math.pi
    if not ((dang > 0).all() or (dang < 0).all()):
        return None
    if abs(float(dang.sum())) > MAX_ARC_SWEEP:
        return None
    sag = r * (1 - np.cos(np.abs(dang) / 2))
    err = np.maximum(rad_err[:-1], rad_err[1:]) + sag
    if err.max() > tol:
        return None
    return c, bool(dang[0] > 0)


def fit_segments(points, tol: float = tolerances.ARC_MM):
    """A polyline ((n, 2)) → G-code segments within ``tol`` of it.

    Returns a list of ``("L", end)`` and ``("A", end, centre, ccw)`` tuples (the start is
    ``points[0]``). Arcs are grown greedily (doubling, then bisection) from each point; the
    points between arcs are simplified with Douglas–Peucker.
    """
    pts = np.asarray(points, dtype=np.float64)
    keep = np.r_[True, np.linalg.norm(np.diff(pts, axis=0), axis=1) > 1e-9]
    pts = pts[keep]
    n = len(pts)
    out: list[tuple] = []
    run = [0]  # indices of a pending line run

    def flush_run():
        if len(run) >= 2:
            line = LineString(pts[run])
            simple = np.asarray(shapely.simplify(line, tol, preserve_topology=False).coords)
            if len(simple) < 2:
                simple = pts[[run[0], run[-1]]]
            for q in simple[1:]:
                out.append(("L", q))

    i = 0
    while i < n - 1:
        best = None
        step = MIN_ARC_POINTS - 1
        j = i + step
        lo = None
        while j <= n - 1:
            fit = _arc_ok(pts, i, j, tol)
            if fit is None:
                break
            lo, best = j, fit
            step *= 2
            j = i + step
        if lo is None and 2 <= n - 1 - i < MIN_ARC_POINTS - 1:  # short tail: a 3-point arc
            fit = _arc_ok(pts, i, n - 1, tol)
            if fit is not None:
                lo, best, j = n - 1, fit, n
        if lo is not None:
            hi = min(j, n)  # first failing (or beyond the end)
            while hi - lo > 1:
                mid = (lo + hi) // 2
                fit = _arc_ok(pts, i, mid, tol)
                if fit is None:
                    hi = mid
                else:
                    lo, best = mid, fit
            flush_run()
            c, ccw = best
            out.append(("A", pts[lo], c, ccw))
            i = lo
            run[:] = [i]
        else:
            i += 1
            run.append(i)
    flush_run()
    return out


def sample_segments(start, segments, step: float = 0.05) -> np.ndarray:
    """Dense points along fitted segments (for checks)."""
    out = [np.asarray(start, float)]
    cur = np.asarray(start, float)
    for seg in segments:
        if seg[0] == "L":
            end = np.asarray(seg[1])
            k = max(int(np.ceil(np.linalg.norm(end - cur) / step)), 1)
            out.append(cur + (end - cur) * np.linspace(0, 1, k + 1)[1:, None])
        else:
            end, c, ccw = np.asarray(seg[1]), np.asarray(seg[2]), seg[3]
            a0 = math.atan2(*(cur - c)[::-1])
            a1 = math.atan2(*(end - c)[::-1])
            if ccw and a1 <= a0:
                a1 += 2 * math.pi
            if not ccw and a1 >= a0:
                a1 -= 2 * math.pi
            r = np.linalg.norm(cur - c)
            k = max(int(np.ceil(abs(a1 - a0) * r / step)), 1)
            t = np.linspace(a0, a1, k + 1)[1:]
            out.append(c + r * np.c_[np.cos(t), np.sin(t)])
        cur = np.asarray(seg[1], float)
    return np.vstack([np.atleast_2d(o) for o in out])


# ----------------------------------------------------------------------------- writing


def power_s(power_pct: float, machine) -> int:
    """Profile power (% of full) → GRBL ``S`` on the machine's ``$31..$30`` range."""
    s_min, s_max = machine.settings.get(31, 0.0), machine.s_max
    return int(round(s_min + (s_max - s_min) * power_pct / 100.0))


def gcode_lines(job, *, machine, origin=(0.0, 0.0), arc_tol: float = tolerances.ARC_MM,
                title: str = "") -> list[str]:
    """The job as GRBL 1.1 lines (see module docstring for the rules they follow)."""
    prof = job.profile
    sheet = job.sheet
    ox, oy = float(origin[0]), float(origin[1])
    bw, bh = machine.bed_mm
    W, H = sheet.size_mm
    if ox < 0 or oy < 0 or ox + W > bw + 1e-6 or oy + H > bh + 1e-6:
        raise LayoutError(
            f"sheet {sheet.id} ({W:g} × {H:g} mm) at origin ({ox:g}, {oy:g}) does not fit the "
            f"{machine.name} bed {bw:g} × {bh:g} mm; choose another --origin or a smaller sheet"
        )
    ops = {"cut": prof.cut, "engrave": prof.engrave}
    s_of = {k: power_s(op.power_pct, machine) for k, op in ops.items()}
    head = [
        "; springcam" + (f" {title}" if title else ""),
        f"; material: {prof.material} ({prof.name}), {prof.thickness_mm:g} mm, kerf "
        f"{prof.kerf_mm:g} mm",
        f"; sheet: {sheet.id} {W:g} x {H:g} mm, origin X{_num(ox)} Y{_num(oy)}, "
        f"{len(sheet.placements)} parts",
        f"; machine: {machine.name}, $30={_num(machine.s_max)} $31="
        f"{_num(machine.settings.get(31, 0))}",
        f"; cut: F{_num(prof.cut.speed_mm_min)} S{s_of['cut']} ({prof.cut.power_pct:g}%) "
        f"x{prof.cut.passes}",
        f"; engrave: F{_num(prof.engrave.speed_mm_min)} S{s_of['engrave']} "
        f"({prof.engrave.power_pct:g}%) x{prof.engrave.passes}",
        "; expects $32=1 (laser mode: M4 dynamic power, G0 laser off)",
        *(f"; {x}" for x in kerf_note_lines(prof.kerf_mm)),
        "G21 G90",
        "M4 S0",
    ]
    lines = [x[:MAX_LINE] for x in head]  # long profile names: keep comment lines short too
    cur_f = cur_s = None
    pos = None

    def xy(p):
        return f"X{_num(p[0] + ox)} Y{_num(p[1] + oy)}"

    cur_op = None
    for path in job.paths:
        feed, s_val = ops[path.op].speed_mm_min, s_of[path.op]
        if path.op != cur_op:
            lines.append(f"; operation: {path.op}")
            cur_op = path.op
        for k in range(path.passes):
            pts = path.points
            if k % 2 == 1 and not path.closed:
                pts = pts[::-1]
            if pos is None or np.linalg.norm(pts[0] - pos) > 1e-4:
                lines.append(f"G0 {xy(pts[0])}")
            pos = np.asarray(pts[0], float)
            for seg in fit_segments(pts, arc_tol):
                word = ""
                if cur_f != feed:
                    word += f" F{_num(feed)}"
                    cur_f = feed
                if cur_s != s_val:
                    word += f" S{s_val}"
                    cur_s = s_val
                if seg[0] == "L":
                    lines.append(f"G1 {xy(seg[1])}{word}")
                else:
                    c, ccw = seg[2], seg[3]
                    ij = f"I{_num(c[0] - pos[0])} J{_num(c[1] - pos[1])}"
                    lines.append(f"{'G3' if ccw else 'G2'} {xy(seg[1])} {ij}{word}")
                pos = np.asarray(seg[1], float)
    lines += ["M5", f"G0 X{_num(ox)} Y{_num(oy)}"]
    return lines


def to_gcode(job, *, machine, origin=(0.0, 0.0), arc_tol: float = tolerances.ARC_MM,
             title: str = "") -> str:
    """The job as G-code text (one string, ``\\n`` line ends)."""
    return "\n".join(gcode_lines(job, machine=machine, origin=origin, arc_tol=arc_tol,
                                 title=title)) + "\n"


# ----------------------------------------------------------------------------- checking

_WORD = re.compile(r"([A-Z])([-+]?(?:\d+\.?\d*|\.\d+))")


def significant(line: str) -> str:
    """A line as GRBL counts it: comments and spaces removed, upper case."""
    line = re.sub(r"\(.*?\)", "", line.split(";", 1)[0])
    return line.replace(" ", "").upper()


def check_line(line: str) -> str | None:
    """Why GRBL 1.1 (laser use) would reject ``line`` or we do not allow it, else None."""
    sig = significant(line)
    if len(sig) > MAX_LINE:
        return f"{len(sig)} significant characters (> {MAX_LINE})"
    if not sig:
        return None
    pos, words = 0, []
    for m in _WORD.finditer(sig):
        if m.start() != pos:
            return f"cannot parse {sig[pos:]!r}"
        words.append((m.group(1), m.group(2)))
        pos = m.end()
    if pos != len(sig):
        return f"cannot parse {sig[pos:]!r}"
    letters = [w for w, _ in words]
    for w, v in words:
        if w in ALLOWED_WORDS:
            if float(v) != int(float(v)) or int(float(v)) not in ALLOWED_WORDS[w]:
                return f"word {w}{v} not allowed"
        elif w not in AXIS_WORDS:
            return f"word {w} not allowed"
    for w in set(letters) - {"G"}:
        if letters.count(w) > 1:
            return f"repeated word {w} (error:25)"
    gs = [int(float(v)) for w, v in words if w == "G"]
    motion = [g for g in gs if g in (0, 1, 2, 3)]
    if len(motion) > 1:
        return "two motion commands (error:21)"
    if "S" in letters and not motion and "M" not in letters:
        return "S without motion (a full stop on GRBL)"
    if motion and motion[0] in (2, 3) and not {"I", "J"} & set(letters):
        return "arc without I/J (error:35)"
    if ("I" in letters or "J" in letters) and not (motion and motion[0] in (2, 3)):
        return "I/J without an arc (error:36)"
    return None


def check_gcode(text: str) -> list[str]:
    """Every problem of a program, as "line N: why"; also one M4, M5 at the end."""
    problems = []
    lines = text.splitlines()
    m4 = 0
    for n, line in enumerate(lines, 1):
        why = check_line(line)
        if why:
            problems.append(f"line {n}: {why}")
        sig = significant(line)
        m4 += len(re.findall(r"M0*4(?!\d)", sig))
        if re.search(r"M0*3(?!\d)", sig):
            problems.append(f"line {n}: M3")
    if m4 != 1:
        problems.append(f"{m4} M4 commands (want exactly 1)")
    sig_lines = [significant(x) for x in lines if significant(x)]
    if "M5" not in sig_lines[-3:]:
        problems.append("no M5 at the end")
    return problems
