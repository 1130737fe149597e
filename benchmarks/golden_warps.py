"""Bit-identity gauge for refactors (issue 14): renders a fixed set of small ray trees once (cached
as EXR in ``--trees``), warps each with every method × solver × frozen/instrumented × single/batched
(and with server-sent normals), and writes or checks the SHA-256 of every warped image and of the
statistics.  Floating-point results depend on the CPU's vector width, so a hash file is only
meaningful on the machine that wrote it: this is a tool for "before/after" on one machine, not a test.

    PYTHONPATH=src python benchmarks/golden_warps.py --write /tmp/golden.json [--trees DIR]
    PYTHONPATH=src python benchmarks/golden_warps.py --check /tmp/golden.json [--trees DIR]
"""
from __future__ import annotations

import argparse
import hashlib
import json
import os
import sys
import time

import numpy as np

SCENES = ("pool", "coated-floor", "chrome-sphere", "glass-slab", "glass-sphere", "showcase",
          "curved-mirrors", "gold-torus", "glass-torus", "glass-panes")
SIZE = (128, 72)
MOTIONS = ("sideways-turn", "turn")


def _h(a) -> str:
    return hashlib.sha256(np.ascontiguousarray(np.asarray(a, dtype=np.float32)).tobytes()).hexdigest()[:20]


def trees(tdir: str):
    """{(scene, depth): (tree, [cameras])}, rendered once and cached in ``tdir``."""
    from specwarp.poses import motions as MO
    from specwarp.roundtrip import Renderer
    from specwarp.raytree import RayTree

    os.makedirs(tdir, exist_ok=True)
    out = {}
    for depth in (1, 2):
        r = None
        for s in SCENES:
            path = os.path.join(tdir, f"{s}-d{depth}.exr")
            if r is None:
                r = Renderer(depth=depth, spp=1)
            sc = r.scene(s)
            cams = [MO.make(mo, sc, None, width=SIZE[0], height=SIZE[1])[1] for mo in MOTIONS]
            if not os.path.exists(path):
                cam0 = MO.make(MOTIONS[0], sc, None, width=SIZE[0], height=SIZE[1])[0]
                r.render(sc, cam0)[0].tree.save(path)
            out[(s, depth)] = (RayTree.load(path), cams)
    return out


def run(tdir: str) -> dict:
    from specwarp.client import Warper

    res = {}
    cache = trees(tdir)
    W, H = SIZE
    warpers = {fz: Warper(W, H, frozen=fz) for fz in (True, False)}
    for (s, depth), (tree, cams) in cache.items():
        for fz, wp in warpers.items():
            prep = wp.prepare(tree)
            res[f"{s}/d{depth}/prepare/old_composite/{'frozen' if fz else 'inst'}"] = _h(prep.old_composite.numpy())
            for method in ("ours", "naive", "diffuse", "none"):
                for solver in (("gn", "gd") if method == "ours" else ("gn",)):
                    for ci, cam in enumerate(cams):
                        r = wp.warp(prep, cam, method=method, solver=solver)
                        key = f"{s}/d{depth}/{method}/{solver}/{MOTIONS[ci]}/{'frozen' if fz else 'inst'}"
                        res[key] = _h(r.image)
                        res[key + "/stats"] = json.dumps([r.converged, r.holes, r.iterations], sort_keys=True)
            if depth == 1:
                fzk = 'frozen' if fz else 'inst'
                b = wp.warp_many(prep, cams, method="ours", solver="gn", mean=False)
                res[f"{s}/d{depth}/batch/ours/gn/{fzk}"] = _h(np.stack(b.images))
                b = wp.warp_many(prep, cams, method="ours", solver="gd", mean=True, fill="once")
                res[f"{s}/d{depth}/batch-mean-once/ours/gd/{fzk}"] = _h(b.image)
            if depth == 1 and not fz:
                r = wp.warp(prep, cams[0], method="ours", solver="gn", return_nodes=True, return_flows=True)
                res[f"{s}/d{depth}/nodes"] = _h(np.concatenate([v[0].ravel() for v in r.nodes.values()]))
                res[f"{s}/d{depth}/flows"] = _h(np.concatenate([np.nan_to_num(v, nan=-7).ravel() for v in r.flows.values()]))
    return res


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    g = ap.add_mutually_exclusive_group(required=True)
    g.add_argument("--write")
    g.add_argument("--check")
    g.add_argument("--check-render", action="store_true",
                   help="re-render the trees into a temporary folder and compare them with the cached ones")
    ap.add_argument("--trees", default="/work/golden/trees")
    a = ap.parse_args(argv)
    from specwarp import backend

    backend.init()
    t = time.perf_counter()
    if a.check_render:
        import tempfile

        from specwarp.raytree import RayTree

        cached = {k: v[0] for k, v in trees(a.trees).items()}
        bad = 0
        with tempfile.TemporaryDirectory() as d:
            fresh = {k: v[0] for k, v in trees(d).items()}
            for k, tr in cached.items():
                f = fresh[k]
                for p, nd in tr.nodes.items():
                    for fld in ("rgb", "z", "valid"):
                        x, y = getattr(nd, fld, None), getattr(f.nodes[p], fld, None)
                        if x is not None and not np.array_equal(np.asarray(x), np.asarray(y), equal_nan=True):
                            print(f"DIFF render {k} {p}.{fld}")
                            bad += 1
        print(f"renders: {bad} differences ({time.perf_counter() - t:.0f} s)")
        return 1 if bad else 0
    res = run(a.trees)
    print(f"{len(res)} hashes in {time.perf_counter() - t:.0f} s", file=sys.stderr)
    if a.write:
        with open(a.write, "w") as f:
            json.dump(res, f, indent=0, sort_keys=True)
        return 0
    want = json.load(open(a.check))
    bad = [k for k in sorted(want) if res.get(k) != want[k]]
    missing = [k for k in want if k not in res]
    for k in bad[:40]:
        print(f"DIFF {k}: {want[k]} -> {res.get(k)}")
    print(f"{len(want) - len(bad)}/{len(want)} identical" + (f", {len(missing)} missing" if missing else ""))
    return 1 if bad else 0


if __name__ == "__main__":
    raise SystemExit(main())
