"""Guard band: whole-image and border PSNR along the demo's head motion, per overscan fraction.

    PYTHONPATH=src python benchmarks/guard_band.py [--scene pool] [--width 640 --height 360]
        [--fractions 0,0.05,0.1,0.15] [--poses 6] [--out results/guard_band]

One ray tree per fraction, rendered at pose 0 of the demo's 150 ms head motion with
``guardband.overscan(camera, fraction)``; every pose is warped from it to the displayed camera
(``guardband.warp``) with ``naive`` and ``ours-gn`` and compared with the renderer's image of that
pose. "border" = the pixels whose visible surface lies outside the pose-0 displayed view
(``guardband.border_mask``): what a tree without a guard band never saw. Writes ``guard_band.json``
and ``guard_band.md`` (the table of docs/evaluation.md) to ``--out``.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "src"))

import numpy as np  # noqa: E402

import specwarp  # noqa: E402,F401
from specwarp import guardband as G  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scene", default="pool")
    ap.add_argument("--width", type=int, default=640)
    ap.add_argument("--height", type=int, default=360)
    ap.add_argument("--fractions", default="0,0.05,0.1,0.15")
    ap.add_argument("--poses", type=int, default=6)
    ap.add_argument("--out", default="results/guard_band")
    a = ap.parse_args(argv)
    from specwarp.client import Warper
    from specwarp import metrics as M
    from specwarp.poses import motions as MO
    from specwarp.evaluation.runner import machine
    from specwarp.roundtrip import render, warp
    from specwarp.server import load_scene

    sc = load_scene(a.scene)
    cams = MO.make("head", sc, 1.0, steps=a.poses, width=a.width, height=a.height)
    ts = MO.times("head", a.poses)
    gts = [render(sc, c) for c in cams]
    borders = [G.border_mask(g.positions["D"], g.tree.nodes["D"].valid, ~np.isfinite(g.tree.nodes["D"].z), c, cams[0])
               for g, c in zip(gts, cams)]
    fr = [float(x) for x in a.fractions.split(",")]
    rows = []
    for f in fr:
        tcam = G.overscan(cams[0], f)
        t0 = time.perf_counter()
        tree = render(sc, tcam).tree
        t_render = time.perf_counter() - t0
        warper = Warper(tcam.width, tcam.height)
        prep = warper.prepare(tree)
        for i, (cam, gt, bm) in enumerate(zip(cams, gts, borders)):
            ref = gt.composite
            row = {"fraction": f, "tree_size": [tcam.width, tcam.height], "pose": i, "t_ms": 1e3 * ts[i],
                   "border_fraction": float(bm.mean()), "render_s": t_render}
            for lab, meth in (("naive", "naive"), ("ours", "ours")):
                warp(warper, prep, cam, meth, solver="gn")  # warm
                t1 = time.perf_counter()
                img = warp(warper, prep, cam, meth, solver="gn").image
                row[f"warp_ms_{lab}"] = (time.perf_counter() - t1) * 1e3
                row[f"psnr_{lab}"] = M.psnr(ref, img)
                row[f"psnr_border_{lab}"] = M.psnr(ref, img, bm) if bm.any() else None
                row[f"psnr_inner_{lab}"] = M.psnr(ref, img, ~bm)
            rows.append(row)
            print(json.dumps({k: (round(v, 3) if isinstance(v, float) else v) for k, v in row.items()}), flush=True)
    os.makedirs(a.out, exist_ok=True)
    doc = {"machine": machine(), "scene": a.scene, "size": [a.width, a.height], "motion": "head", "rows": rows}
    with open(os.path.join(a.out, "guard_band.json"), "w") as fh:
        json.dump(doc, fh, indent=1)
    md = table(doc)
    with open(os.path.join(a.out, "guard_band.md"), "w") as fh:
        fh.write(md)
    print(md)
    return 0


def table(doc: dict) -> str:
    f = lambda v: "–" if v is None else f"{v:.2f}"  # noqa: E731
    rows = doc["rows"]
    last = max(r["pose"] for r in rows)
    s = ("| guard band | tree size | pixels | mean PSNR ours (poses 1–%d) | ours, last pose | ours border, last pose | "
         "naive, last pose | naive border, last pose | border share, last pose | warp ms ours |\n"
         "|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|\n") % last
    base = None
    for fr in dict.fromkeys(r["fraction"] for r in rows):
        rs = [r for r in rows if r["fraction"] == fr]
        moving = [r for r in rs if r["pose"] > 0]
        lr = [r for r in rs if r["pose"] == last][0]
        px = lr["tree_size"][0] * lr["tree_size"][1]
        base = base or px
        s += (f"| {fr:g} | {lr['tree_size'][0]}×{lr['tree_size'][1]} | {px / base:.2f}× | "
              f"{np.mean([r['psnr_ours'] for r in moving]):.2f} | {f(lr['psnr_ours'])} | {f(lr['psnr_border_ours'])} | "
              f"{f(lr['psnr_naive'])} | {f(lr['psnr_border_naive'])} | {100 * lr['border_fraction']:.1f} % | "
              f"{np.median([r['warp_ms_ours'] for r in rs]):.0f} |\n")
    return s


if __name__ == "__main__":
    sys.exit(main())
