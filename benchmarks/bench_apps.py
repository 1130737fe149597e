"""Benchmark: S sample warps of one ray tree, batched (``Warper.prepare`` once, then S warps of the
prepared tree, the sum kept in Dr.Jit) against S independent ``Warper.warp(tree, camera)`` calls
(each decoding and uploading the tree again), for depth of field and a stereo pair; the batched path
also with ``Warper(frozen=True)`` (the client's ``dr.freeze`` replay, no per-warp tracing).

    PYTHONPATH=src /work/venv/bin/python benchmarks/bench_apps.py --scene showcase --width 1280 --height 720 --samples 16

Warm (a first untimed round of both variants compiles every kernel), runs interleaved, synchronised (``dr.sync_thread()``),
median of ``--repeat`` runs. Prints a table and, with ``--json``, a JSON object.
"""
from __future__ import annotations

import argparse
import json
import statistics
import sys
import time

import specwarp  # noqa: F401  (libLLVM before drjit)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scene", default="pool")
    ap.add_argument("--tree", default=None, help="use this ray tree (.exr) instead of rendering --scene")
    ap.add_argument("--width", type=int, default=1280)
    ap.add_argument("--height", type=int, default=720)
    ap.add_argument("--samples", type=int, default=16)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--method", default="ours")
    ap.add_argument("--solver", default="gn")
    ap.add_argument("--backend", default=None)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)

    import drjit as dr

    from specwarp import backend
    from specwarp.apps import Exposure, eye_offsets
    from specwarp.apps.views import expose, scene_depth
    from specwarp.client import Warper
    from specwarp.raytree import RayTree

    be = backend.init(args.backend)
    if args.tree:
        tree = RayTree.load(args.tree)
    else:
        from specwarp.server import load_scene, render

        scene = load_scene(args.scene)
        tree = render(scene, scene.default_camera(args.width, args.height), depth=1).tree
    cam = tree.camera
    depth = scene_depth(tree)
    s = args.samples
    dof = Exposure(samples=s, aperture=0.02 * depth, focus_distance=depth)
    dof_cams = dof.cameras(cam)
    ipd = 0.03 * depth
    stereo_cams = [c for o in eye_offsets(ipd) for c in Exposure(samples=s // 2, aperture=0.02 * depth, focus_distance=depth).cameras(cam, eye_offset=o)]
    w = Warper(cam.width, cam.height)
    wf = Warper(cam.width, cam.height, frozen=True)  # dr.freeze replay: no per-warp tracing
    kw = dict(method=args.method, solver=args.solver)

    def batched(cams, w=w):
        dr.sync_thread()
        t0 = time.perf_counter()
        prep = w.prepare(tree)
        t1 = time.perf_counter()
        expose(w, prep, cams, **kw)
        dr.sync_thread()
        t2 = time.perf_counter()
        return (t2 - t0) * 1e3, (t1 - t0) * 1e3

    def single(cams):
        dr.sync_thread()
        t0 = time.perf_counter()
        for c in cams:
            r = w.warp(tree, c, **kw)
            _ = r.image  # each single call hands back a host image
        dr.sync_thread()
        return (time.perf_counter() - t0) * 1e3

    rows = []
    for name, cams in (("dof", dof_cams), ("stereo+dof", stereo_cams)):
        batched(cams), batched(cams, wf), single(cams)  # warm-up: compile / record every kernel
        b, bf, sg = [], [], []
        for _ in range(args.repeat):  # interleaved, so that load changes hit all alike
            b.append(batched(cams))
            bf.append(batched(cams, wf))
            sg.append(single(cams))
        bm = statistics.median(x[0] for x in b)
        pm = statistics.median(x[1] for x in b)
        fm = statistics.median(x[0] for x in bf)
        fpm = statistics.median(x[1] for x in bf)
        sm = statistics.median(sg)
        rows.append({"app": name, "samples": len(cams), "batched_ms": bm, "prepare_ms": pm,
                     "batched_per_warp_ms": (bm - pm) / len(cams), "frozen_ms": fm,
                     "frozen_per_warp_ms": (fm - fpm) / len(cams), "single_ms": sm,
                     "single_per_warp_ms": sm / len(cams), "speedup": sm / bm, "speedup_frozen": sm / fm})
    info = {"backend": be, "device": backend.describe() if hasattr(backend, "describe") else be,
            "size": f"{cam.width}x{cam.height}", "scene": args.tree or args.scene, "method": args.method,
            "solver": args.solver, "repeat": args.repeat, "rows": rows}
    if args.json:
        print(json.dumps(info, indent=2, default=str))
        return 0
    from rich.console import Console
    from rich.table import Table

    t = Table(title=f"S={s} sample warps at {cam.width}x{cam.height}, {args.method}/{args.solver}, {be} (median of {args.repeat})")
    for c in ("app", "warps", "batched ms", "prepare ms", "per warp ms", "batched frozen ms", "per warp ms",
              "S single calls ms", "per call ms", "speed-up", "speed-up frozen"):
        t.add_column(c)
    for r in rows:
        t.add_row(r["app"], str(r["samples"]), f"{r['batched_ms']:.0f}", f"{r['prepare_ms']:.0f}", f"{r['batched_per_warp_ms']:.1f}",
                  f"{r['frozen_ms']:.0f}", f"{r['frozen_per_warp_ms']:.1f}",
                  f"{r['single_ms']:.0f}", f"{r['single_per_warp_ms']:.1f}", f"{r['speedup']:.2f}x", f"{r['speedup_frozen']:.2f}x")
    Console().print(t)
    return 0


if __name__ == "__main__":
    sys.exit(main())
