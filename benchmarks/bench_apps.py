"""Benchmark: the S sample warps of one exposure, batched (``Warper.warp_many``) against S single
``Warper.warp`` calls on the same prepared tree, and against S calls that each decode the tree again
(``Warper.warp(tree, camera)``), for depth of field (S lens samples) and a stereo pair with depth of
field (2 eyes x S/2 lens samples, one ``warp_many`` per eye); each also with ``Warper(frozen=True)``
(``dr.freeze`` replays, no per-warp Python tracing), and ``warp_many(fill="once")`` (the hole filling
shared by the samples).

    PYTHONPATH=src /work/venv/bin/python benchmarks/bench_apps.py --scene pool --width 1280 --height 720 --samples 16

Warm (a first untimed round of every variant compiles / records every kernel), runs interleaved (so
that load changes hit all alike), synchronised (``dr.sync_thread()``), median of ``--repeat`` runs;
the batched and prepared variants exclude the one ``prepare`` (reported separately). Every variant
hands back the exposure as a host image. ``--threads N`` sets Dr.Jit's thread pool (0: the calling
thread only, the least noisy on a shared machine). Prints a table (and the load average before and
after) and, with ``--json``, a JSON object.
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time

import _common as C  # first: puts src/ on sys.path
import specwarp  # noqa: F401  (libLLVM before drjit)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    C.add_tree_args(ap, width=1280, height=720)
    ap.add_argument("--samples", type=int, default=16)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--method", default="ours")
    ap.add_argument("--solver", default="gn")
    ap.add_argument("--fill", default="each", help="warp_many fill of the first two variants: each | once")
    ap.add_argument("--apps", nargs="+", default=["dof", "stereo+dof"], choices=("dof", "stereo+dof"))
    ap.add_argument("--threads", type=int, default=None, help="Dr.Jit thread count (default: all cores)")
    ap.add_argument("--kernel-time", action="store_true",
                    help="also one run per variant with dr.JitFlag.KernelHistory: the summed kernel execution time "
                         "(with --threads 0: the single-thread kernel work, robust to other load)")
    ap.add_argument("--backend", default=None)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)

    import drjit as dr
    import numpy as np

    from specwarp import backend
    from specwarp.apps import Exposure, eye_offsets
    from specwarp.apps.views import scene_depth
    from specwarp.client import Warper

    be = backend.init(args.backend)
    if args.threads is not None:
        dr.set_thread_count(args.threads)
    tree = C.load_tree(args)
    cam = tree.camera
    depth = scene_depth(tree)
    s = args.samples
    lens = dict(aperture=0.02 * depth, focus_distance=depth)
    apps = {
        "dof": [Exposure(samples=s, **lens).cameras(cam)],
        "stereo+dof": [Exposure(samples=s // 2, **lens).cameras(cam, eye_offset=o) for o in eye_offsets(0.03 * depth)],
    }
    w = Warper(cam.width, cam.height)
    wf = Warper(cam.width, cam.height, frozen=True)
    dr.sync_thread()
    t0 = time.perf_counter()
    prep = w.prepare(tree)
    dr.sync_thread()
    prepare_ms = (time.perf_counter() - t0) * 1e3
    prep_f = wf.prepare(tree)
    kw = dict(method=args.method, solver=args.solver)

    def timed(fn):
        dr.sync_thread()
        t = time.perf_counter()
        fn()
        dr.sync_thread()
        return (time.perf_counter() - t) * 1e3

    def batched(groups, warper, prepared, fill=None):
        return [warper.warp_many(prepared, cams, fill=fill or args.fill, **kw).image for cams in groups]

    def singles(groups, warper, target):
        out = []
        for cams in groups:
            acc = None
            for c in cams:
                r = warper.warp(target, c, **kw)
                acc = r.image_dr if acc is None else acc + r.image_dr
            out.append(np.asarray(dr.ravel(acc * (1.0 / len(cams))).numpy()))  # one host image per exposure
        return out

    variants = {
        "warp_many": lambda g: batched(g, w, prep),
        "warp_many frozen": lambda g: batched(g, wf, prep_f),
        "warp_many frozen fill=once": lambda g: batched(g, wf, prep_f, "once"),
        "S warp(prepared)": lambda g: singles(g, w, prep),
        "S warp(prepared) frozen": lambda g: singles(g, wf, prep_f),
        "S warp(tree) (decode each)": lambda g: singles(g, w, tree),
    }
    load_before = os.getloadavg()
    rows = []
    for name in args.apps:
        groups = apps[name]
        for fn in variants.values():  # warm-up: compile / record every kernel
            fn(groups)
        times = {k: [] for k in variants}
        for _ in range(args.repeat):
            for k, fn in variants.items():
                times[k].append(timed(lambda: fn(groups)))
        med = {k: statistics.median(v) for k, v in times.items()}
        kernel_ms = {}
        if args.kernel_time:
            dr.set_flag(dr.JitFlag.KernelHistory, True)
            try:
                for k, fn in variants.items():
                    kernel_ms[k] = C.kernel_work(lambda: fn(groups))[0]
            finally:
                dr.set_flag(dr.JitFlag.KernelHistory, False)
        warps = sum(len(c) for c in groups)
        base = med["warp_many"]
        rows.append({"app": name, "warps": warps, "median_ms": med, "runs_ms": times,
                     "per_warp_ms": {k: v / warps for k, v in med.items()}, "kernel_ms": kernel_ms,
                     "ratio_to_warp_many": {k: v / base for k, v in med.items()},
                     "ratio_to_warp_many_frozen": {k: v / med["warp_many frozen"] for k, v in med.items()}})
    load_after = os.getloadavg()
    info = {"backend": be, "device": backend.describe() if hasattr(backend, "describe") else be,
            "size": f"{cam.width}x{cam.height}", "scene": args.tree or args.scene, "method": args.method,
            "solver": args.solver, "fill": args.fill, "repeat": args.repeat, "threads": args.threads,
            "prepare_ms": prepare_ms, "loadavg_before": load_before, "loadavg_after": load_after,
            "time_utc": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()), "rows": rows}
    if args.json:
        print(json.dumps(info, indent=2, default=str))
        return 0
    from rich.console import Console
    from rich.table import Table

    th = "all cores" if args.threads is None else f"{args.threads} thread(s)"
    t = Table(title=f"S={s} sample warps at {cam.width}x{cam.height}, {args.method}/{args.solver}, {be}, {th} "
                    f"(median of {args.repeat}; prepare {prepare_ms:.0f} ms once)")
    for c in ("app", "variant", "total ms", "per warp ms", "x warp_many", "x warp_many frozen", "kernel ms"):
        t.add_column(c)
    for r in rows:
        for k in variants:
            kms = r["kernel_ms"].get(k)
            t.add_row(r["app"], k, f"{r['median_ms'][k]:.0f}", f"{r['per_warp_ms'][k]:.1f}",
                      f"{r['ratio_to_warp_many'][k]:.2f}", f"{r['ratio_to_warp_many_frozen'][k]:.2f}",
                      "" if kms is None else f"{kms:.0f}")
    Console().print(t)
    print(f"load average before {load_before}, after {load_after}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
