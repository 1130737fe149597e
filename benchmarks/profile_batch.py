"""Single-thread kernel work of the stages of one sample warp, as ``Warper.warp_many`` runs them:
the root and child stages, a single warp's finish (per-node push–pull, composite, root push–pull),
``fill="once"``'s accumulation, the statistics. Sums ``execution_time`` of ``dr.kernel_history()``
with ``dr.set_thread_count(0)``; median and minimum of ``--repeat`` runs (docs/apps.md, "Batching").

    PYTHONPATH=src /work/venv/bin/python benchmarks/profile_batch.py --scene pool --width 1280 --height 720
"""
from __future__ import annotations

import argparse
import statistics
import sys

import _common as C  # first: puts src/ on sys.path
import specwarp  # noqa: F401  (libLLVM before drjit)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    C.add_tree_args(ap, width=1280, height=720)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--backend", default=None)
    args = ap.parse_args(argv)

    import drjit as dr

    from specwarp import backend
    from specwarp.apps import Exposure
    from specwarp.apps.views import scene_depth
    from specwarp.client import Warper
    from specwarp.client import batch as B
    from specwarp.client.kernels import CamParams
    from specwarp.client.pipeline import StageInputs
    from specwarp.raytree import parent_of

    backend.init(args.backend)
    tree = C.load_tree(args)
    W, H = tree.camera.width, tree.camera.height
    d = scene_depth(tree)
    cam = Exposure(samples=4, aperture=0.02 * d, focus_distance=d).cameras(tree.camera)[1]
    w = Warper(W, H)
    prep = w.prepare(tree)
    m = w.m
    inp = StageInputs(cam_new=CamParams.upload(m, cam), cam_old=prep.cam, nodes=prep.nodes, mats=prep.mats.as_dict(),
                      old_composite_k=prep.old_composite_k, leaf_specular=prep.leaf_specular)
    paths = prep.paths
    ctx, opts, st = w.ctx, w.options, w.stages  # (no clock: each stage's outputs evaluated, untimed)

    def stages():
        r = st.root(ctx, opts, inp, "ours")
        nn = {"D": r}
        for p in paths[1:]:
            nn[p] = st.child(ctx, opts, inp, p, nn[parent_of(p)], r, "ours", "gn")
        return nn

    nn = stages()
    mats = inp.materials(ctx)
    acc = B._accumulate(ctx, opts, mats, inp, "ours", paths, nn, None)
    dr.eval(acc)
    fns = {
        "root + child stages": stages,
        "single warp's finish": lambda: dr.eval(st.finish(ctx, opts, inp, nn, {}, "ours", paths)["image"]),
        "fill='once' accumulation": lambda: dr.eval(B._accumulate(ctx, opts, mats, inp, "ours", paths, nn, acc)),
        "statistics": lambda: dr.eval(B._stats(ctx, "ours", paths, nn)),
    }
    for f in fns.values():
        f()
    dr.set_thread_count(0)
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    res = {k: [] for k in fns}
    for _ in range(args.repeat):
        for k, f in fns.items():
            res[k].append(C.kernel_work(f))
    dr.set_flag(dr.JitFlag.KernelHistory, False)
    print(f"{W}x{H}, one sample, single thread, {args.repeat} runs")
    for k, v in res.items():
        print(f"{k:28s} kernel ms median {statistics.median(x[0] for x in v):7.2f}  min {min(x[0] for x in v):7.2f}  launches {v[0][1]}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
