"""Quality of the applications against the renderer's ground truth, ``ours`` vs ``naive``; writes the
table of docs/apps.md and one figure per application to docs/images/.

    PYTHONPATH=src /work/venv/bin/python benchmarks/apps_quality.py --scene showcase --width 320 --height 180 --samples 16

For depth of field it also renders a converged thin-lens reference (``--gt-samples`` lens samples,
default 64) and reports how far the S-sample images (warped and rendered) are from it.

``--batch off on`` runs every case unbatched (S ``Warper.warp`` calls) and batched
(``Warper.warp_many``, options ``--seed`` ``--fill``) against the same ground truth (rendered once),
one row each (docs/apps.md, "Batching").
"""
from __future__ import annotations

import argparse
import json
import os
import sys

import specwarp  # noqa: F401


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scene", nargs="+", default=["pool", "chrome-sphere", "glass-sphere"])
    ap.add_argument("--width", type=int, default=320)
    ap.add_argument("--height", type=int, default=180)
    ap.add_argument("--samples", type=int, default=16)
    ap.add_argument("--gt-samples", type=int, default=64)
    ap.add_argument("--depth", type=int, default=1, help="ray-tree depth (1: D, R, T as the paper)")
    ap.add_argument("--cases", nargs="+", default=None, help="subset of the cases (default all)")
    ap.add_argument("--solver", default="gn")
    ap.add_argument("--figures", default=None, help="folder for the figures (e.g. docs/images)")
    ap.add_argument("--json", default=None, help="write all numbers to this JSON file")
    ap.add_argument("--backend", default=None)
    ap.add_argument("--batch", nargs="+", choices=("on", "off"), default=["on"],
                    help="exposures batched (Warper.warp_many, default) and/or unbatched")
    ap.add_argument("--seed", default=None, help="warp_many seed: none | specular | all")
    ap.add_argument("--fill", default=None, help="warp_many fill: once | each")
    args = ap.parse_args(argv)
    bopts = {k: v for k, v in (("seed", args.seed), ("fill", args.fill)) if v is not None}

    import numpy as np

    from specwarp import backend
    from specwarp.apps.compare import run_case, standard_cases
    from specwarp.apps.groundtruth import compare, render_exposure
    from specwarp.apps.rig import Exposure
    from specwarp.apps.views import prepare
    from specwarp.client import Warper
    from specwarp.evaluation.figures import comparison_grid
    from specwarp.metrics import all_metrics
    from specwarp.roundtrip import render
    from specwarp.server import load_scene

    be = backend.init(args.backend)
    rows = []
    for name in args.scene:
        scene = load_scene(name)
        tree = render(scene, scene.default_camera(args.width, args.height), depth=args.depth).tree
        warper = Warper(args.width, args.height)
        prep = prepare(warper, tree)
        for case in standard_cases(tree, samples=args.samples, names=args.cases):
            gt = None
            for bmode in args.batch:
                r = run_case(scene, tree, warper, case, ("ours", "naive"), solver=args.solver, prepared=prep, gt=gt,
                             batch=bmode == "on", batch_options=bopts)
                gt = r.gt
                row = {"scene": name, "depth": args.depth, "app": case.name, "batch": bmode, **bopts,
                       "eyes": len(case.offsets), "samples": case.exposure.samples,
                       "warps": case.warps, **{f"{m}_{k}": v for m, d in r.metrics.items() for k, v in d.items()},
                       "warp_s": r.seconds, "specular_fraction": float(r.specular.mean())}
                if case.name == "dof":
                    ex = case.exposure
                    big = Exposure(samples=args.gt_samples, aperture=ex.aperture, focus_distance=ex.focus_distance)
                    conv = render_exposure(scene, big.cameras(tree.camera))
                    row["gt_samples"] = args.gt_samples
                    row["ours_vs_converged"] = compare(conv.image, r.images["ours"][0], r.specular | conv.specular)
                    row["render_S_vs_converged"] = compare(conv.image, r.reference, r.specular | conv.specular)
                rows.append(row)
                print(json.dumps(row, default=float), flush=True)
                if args.figures:
                    os.makedirs(args.figures, exist_ok=True)
                    ref, spec = r.reference, r.specular
                    imgs = {m: r.side_by_side(m) for m in ("naive", "ours")}
                    mets = {m: all_metrics(ref, imgs[m], spec) for m in imgs}
                    for m in mets:  # the grid's titles read psnr_spec
                        mets[m].setdefault("psnr_spec", r.metrics[m]["psnr_specular"])
                    title = f"{name}: {case.name}, {case.warps} warps of one ray tree ({len(case.offsets)} eye(s) x S={case.exposure.samples})"
                    comparison_grid(os.path.join(args.figures, f"apps_{name}_{case.name.replace('+', '_')}.png"), ref, imgs,
                                    mask=spec, metrics=mets, title=title)
    print()
    print(f"| scene | tree depth | application | batched | warps | PSNR ours | PSNR naive | specular PSNR ours | specular PSNR naive | ours s | naive s |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['scene']} | {r['depth']} | {r['app']} | {r['batch']} | {r['warps']} | {r['ours_psnr']:.2f} | {r['naive_psnr']:.2f} | "
              f"{r['ours_psnr_specular']:.2f} | {r['naive_psnr_specular']:.2f} | {r['warp_s']['ours']:.2f} | {r['warp_s']['naive']:.2f} |")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"backend": be, "size": [args.width, args.height], "rows": rows}, f, indent=2, default=float)
    return 0


if __name__ == "__main__":
    sys.exit(main())
