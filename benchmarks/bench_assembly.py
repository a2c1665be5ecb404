"""Assembly benchmark (issue 13): does every plan give one structure that stands, with no
web thinner than min web + kerf and no overlap beyond the tolerance?

For each generated shape (``geometry.shapes.CATALOGUE``: two_hills, branch, vase, …) and
each mesh of ``../shared/meshes`` named on the command line, the whole geometry chain
(``pipeline.plan_geometry``) runs, then ``pipeline.make_cam`` with its checks; prints one
row per input: springs, parts, connected, stands (margin), narrowest web vs min web + kerf,
worst overlap vs tolerance, webs repaired, seconds. A refused plan prints its reason.

    .venv/bin/python benchmarks/bench_assembly.py                      # generated shapes
    .venv/bin/python benchmarks/bench_assembly.py spot stanford-bunny  # + real meshes
    .venv/bin/python benchmarks/bench_assembly.py --cache /tmp/geo spot  # reuse geometry

Planning a real mesh takes 30–100 s (more on a loaded machine); ``--cache DIR`` keeps each
``PlanGeometry`` as a pickle so CAM can be measured again without it.
"""

from __future__ import annotations

import argparse
import dataclasses
import pickle
import sys
import tempfile
import time
from pathlib import Path

from springcam import pipeline
from springcam.cam.webs import narrowest_web
from springcam.errors import LayoutError, SpringcamError
from springcam.geometry.shapes import CATALOGUE
from springcam.params import DEFAULT_SPRING_PROFILE, load_profile

MESHES = Path(__file__).resolve().parents[1].parent / "shared" / "meshes"
GENERATED = ("two_hills", "branch", "vase")


def geometry(name: str, cache: Path | None):
    if cache is not None and (cache / f"{name}.pkl").is_file():
        return pickle.loads((cache / f"{name}.pkl").read_bytes()), 0.0
    t0 = time.perf_counter()
    if name in CATALOGUE:
        tmp = Path(tempfile.mkdtemp()) / f"{name}.stl"
        CATALOGUE[name]().export(tmp)
        geo = pipeline.plan_geometry(tmp)
    else:
        geo = pipeline.plan_geometry(MESHES / f"{name}.obj")
    if cache is not None:
        cache.mkdir(parents=True, exist_ok=True)
        (cache / f"{name}.pkl").write_bytes(pickle.dumps(geo))
    return geo, time.perf_counter() - t0


def row(name: str, cache: Path | None) -> dict:
    try:
        geo, t_geo = geometry(name, cache)
    except SpringcamError as exc:
        return {"name": name, "error": f"does not plan: {exc}"}
    t0 = time.perf_counter()
    prof = load_profile(geo.params.profile or DEFAULT_SPRING_PROFILE)
    note = ""
    try:
        cam = pipeline.make_cam(geo.springs, geo.shape, spring_profile=prof)
    except LayoutError as exc:
        if "does not fit" not in str(exc):
            return {"name": name, "error": f"refused by make_cam: {exc}"}
        # the assembly is what is measured here: a part bigger than the sheet goes on a
        # sheet big enough (``*`` in the table)
        prof = dataclasses.replace(prof, sheet_mm=(1200.0, 1200.0))
        note = "*"
        try:
            cam = pipeline.make_cam(geo.springs, geo.shape, spring_profile=prof)
        except SpringcamError as exc2:
            return {"name": name, "error": f"refused by make_cam: {exc2}"}
    except SpringcamError as exc:
        return {"name": name, "error": f"refused by make_cam: {exc}"}
    t_cam = time.perf_counter() - t0
    chk = cam.assembly_check
    sp, hp = cam.spring_profile, cam.holder_profile
    need = max(sp.min_web_mm + sp.kerf_mm, hp.min_web_mm + hp.kerf_mm)
    web = min(narrowest_web(p.shape) for p in cam.parts)
    return {
        "name": name + note, "springs": len(geo.springs.springs),
        "strips": len(geo.springs.sub_springs), "holders": len(cam.holders.pieces),
        "plates": len(cam.holders.plates),
        "connected": chk["connected"]["ok"], "groups": len(chk["connected"]["components"]),
        "stands": chk["stands"]["ok"], "margin": chk["stands"]["margin_mm"],
        "web": web, "need": need, "overlap": chk["overlap"]["worst"]["depth_mm"]
        if chk["overlap"]["worst"] else 0.0, "tol": chk["overlap"]["tolerance_mm"],
        "repairs": len(chk["webs"]["repaired"]), "t_geo": t_geo, "t_cam": t_cam,
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("meshes", nargs="*", help="mesh names in ../shared/meshes (no .obj)")
    ap.add_argument("--cache", type=Path, default=None, help="keep/reuse geometry here")
    ap.add_argument("--no-generated", action="store_true", help="skip the generated shapes")
    args = ap.parse_args(argv)
    names = ([] if args.no_generated else list(GENERATED)) + list(args.meshes)
    head = (f"{'input':<16} {'spr':>3} {'strips':>6} {'plates':>6} {'pieces':>6} "
            f"{'connected':>9} {'stands (margin)':>16} {'min web / need':>15} "
            f"{'overlap / tol':>14} {'repaired':>8} {'geo s':>6} {'cam s':>6}")
    print(head)
    print("-" * len(head))
    bad = 0
    for name in names:
        r = row(name, args.cache)
        if "error" in r:
            print(f"{name:<16} {r['error']}")
            bad += 1
            continue
        ok = r["connected"] and r["stands"] and r["web"] >= r["need"] - 1e-9 and \
            r["overlap"] <= r["tol"]
        bad += not ok
        web = f"≥{r['web']:.2f}" if r["web"] >= 3.0 else f"{r['web']:.2f}"
        conn = "yes" if r["connected"] else f"NO ({r['groups']})"
        print(f"{r['name']:<16} {r['springs']:>3} {r['strips']:>6} {r['plates']:>6} "
              f"{r['holders']:>6} {conn:>9} "
              f"{('yes' if r['stands'] else 'NO'):>5} ({r['margin']:7.2f} mm) "
              f"{web:>6} / {r['need']:.2f} mm {r['overlap']:6.3f} / {r['tol']:.2f} mm "
              f"{r['repairs']:>8} {r['t_geo']:6.1f} {r['t_cam']:6.1f}")
    print(f"{len(names) - bad} of {len(names)} inputs: connected, stand, webs ≥ min web + kerf,"
          " overlap ≤ tolerance (* parts laid out on a 1200 × 1200 mm sheet: the default "
          "sheet is too small at this height)")
    return 0 if bad == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
