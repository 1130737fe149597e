"""Benchmark: how far this tree's warped images drift from another revision's (issue 13's "images
bit-identical or within 0.05 dB of today's on the six built-ins × both solvers"): both clients in
one process (``_common.import_client``), each built-in scene × motion × solver warped by both
(``ours``), each scored against the renderer's ground truth of the new view (PSNR on display
values, :func:`specwarp.roundtrip.psnr_pair`: the specular pixels, where the new view's root has an
R or T child, and the whole image); per case the two PSNRs and this tree's minus the other's.

    PYTHONPATH=src python benchmarks/image_drift.py --against REV [--size 320x180] [--depth 1]
        [--scenes pool,...] [--motions sideways-turn,...] [--solvers gn,gd] [--json out.json]

The motions are ``specwarp eval``'s (their default magnitudes); a case whose images are bit-identical
prints ``=``. The last lines give the lowest and the largest differences.
"""
from __future__ import annotations

import argparse
import sys

import _common as C  # first: puts src/ on sys.path

SCENES = "pool,coated-floor,chrome-sphere,glass-slab,glass-sphere,showcase"


def _d(a, b) -> float | None:
    return None if a is None or b is None else b - a


def main() -> int:
    import specwarp  # noqa: F401
    from specwarp import backend
    from specwarp.cli.evaluate import DEFAULT_EVAL_MOTIONS

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--against", required=True, help="the git revision to compare with")
    ap.add_argument("--size", default="320x180")
    ap.add_argument("--depth", type=int, default=1)
    ap.add_argument("--scenes", default=SCENES)
    ap.add_argument("--motions", default=DEFAULT_EVAL_MOTIONS)
    ap.add_argument("--solvers", default="gn,gd")
    ap.add_argument("--json")
    a = ap.parse_args()
    w, h = map(int, a.size.split("x"))
    backend.init()
    import numpy as np

    from specwarp.client import Warper
    from specwarp.poses.motions import make
    from specwarp.roundtrip import psnr_pair, render
    from specwarp.server import load_scene

    other = C.import_client(a.against)
    rows = []
    print(f"| scene | motion | solver | {a.against} spec | this spec | Δ spec | {a.against} whole | this whole | Δ whole |")
    print("|---|---|---|---:|---:|---:|---:|---:|---:|")
    for name in a.scenes.split(","):
        sc = load_scene(name)
        cam = sc.default_camera(w, h)
        tree = render(sc, cam, depth=a.depth).tree
        # (one Warper per scene and version: a recording per tree shape)
        versions = {v: (W, W.prepare(tree)) for v, W in (("other", other.Warper(w, h)), ("this", Warper(w, h)))}
        for motion in a.motions.split(","):
            cam2 = make(motion, cam, scale=sc.scale)[-1]
            new = render(sc, cam2, depth=a.depth)
            spec = new.tree.root_specular_mask()
            for solver in a.solvers.split(","):
                img = {v: np.asarray(W.warp(p, cam2, method="ours", solver=solver).image) for v, (W, p) in versions.items()}
                (wo, so), (wt, st) = (psnr_pair(new.composite, img[v], spec) for v in ("other", "this"))
                same = img["other"].tobytes() == img["this"].tobytes()
                r = dict(scene=name, motion=motion, solver=solver, identical=same, spec=[so, st], whole=[wo, wt],
                         d_spec=_d(so, st), d_whole=_d(wo, wt))
                rows.append(r)
                f = (lambda x: "–" if x is None else f"{x:.2f}")  # noqa: E731
                g = (lambda x: "=" if same else ("–" if x is None else f"{x:+.3f}"))  # noqa: E731
                print(f"| {name} | {motion} | {solver} | {f(so)} | {f(st)} | {g(r['d_spec'])} | {f(wo)} | {f(wt)} | "
                      f"{g(r['d_whole'])} |", flush=True)
    for k in ("d_spec", "d_whole"):
        vals = [(r[k], r) for r in rows if r[k] is not None]
        lo = min(vals, key=lambda x: x[0])
        hi = max(vals, key=lambda x: abs(x[0]))
        print(f"{k}: lowest {lo[0]:+.3f} ({lo[1]['scene']} {lo[1]['motion']} {lo[1]['solver']}), largest |Δ| "
              f"{hi[0]:+.3f} ({hi[1]['scene']} {hi[1]['motion']} {hi[1]['solver']}); "
              f"{sum(r['identical'] for r in rows)}/{len(rows)} cases bit-identical")
    C.write_json(a.json, dict(against=a.against, size=[w, h], depth=a.depth, rows=rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
