"""Benchmark: the kernels of one frozen warp (the default ``Warper()``), from Dr.Jit's kernel
history: per kernel its lanes, IR operations, inputs, outputs and the minimum and median
``execution_time`` over N warm warps; the wall time of a warp and the summed kernel time (their
difference is the replay's own cost: launches and Python).

    PYTHONPATH=src python benchmarks/warp_kernels.py [--scene pool] [--width 1280 --height 720] [--methods ours,naive] [--runs 9] [--against REV] [--threads N] [--json out.json]

The pose is the old camera moved sideways by 3 % of the scene's scale. Kernels below ``--min-ms``
(median) are left out of the table, not of the sums. On a shared machine prefer the minima, and
compare two versions by running them alternately (the load changes from minute to minute):
``--against REV`` imports the client package of git revision REV into the same process
(``_common.import_client``), checks that both warp to the same image bits, and alternates
their warps run by run; each version's table also gives the process CPU time per warp (less
sensitive than the wall to other processes' load).
"""
from __future__ import annotations

import argparse
import os
import statistics
import time

import _common


def profile(versions: dict, camera, method: str, runs: int) -> dict:
    """Per version (``{name: (warper, prepared)}``, warped alternately): ``{"wall_ms": [...],
    "cpu_ms": [...], "kernels": [{size, ops, inputs, outputs, min_ms, median_ms}], "sum_ms": [...]}``."""
    import drjit as dr

    for _ in range(3):
        for warper, prep in versions.values():
            warper.warp(prep, camera, method=method)
    walls, cpus, hist = ({k: [] for k in versions} for _ in range(3))
    for _ in range(runs):
        for k, (warper, prep) in versions.items():
            dr.sync_thread()
            t, c = time.perf_counter(), time.process_time()
            warper.warp(prep, camera, method=method)
            dr.sync_thread()
            walls[k].append((time.perf_counter() - t) * 1e3)
            cpus[k].append((time.process_time() - c) * 1e3)
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    try:
        for _ in range(runs):
            for k, (warper, prep) in versions.items():
                dr.kernel_history()
                warper.warp(prep, camera, method=method)
                dr.sync_thread()
                hist[k].append([x for x in dr.kernel_history() if str(x["type"]) == "KernelType.JIT"])
    finally:
        dr.set_flag(dr.JitFlag.KernelHistory, False)
    out = {}
    for name, hs in hist.items():
        hs = [h for h in hs if len(h) == len(hs[0])]
        kernels = []
        for j, k in enumerate(hs[0]):
            t = [h[j]["execution_time"] for h in hs]
            kernels.append(dict(size=k["size"], ops=k["operation_count"], inputs=k["input_count"],
                                outputs=k["output_count"], min_ms=min(t), median_ms=statistics.median(t)))
        out[name] = dict(wall_ms=walls[name], cpu_ms=cpus[name],
                         sum_ms=[sum(k["execution_time"] for k in h) for h in hs], kernels=kernels)
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    _common.add_tree_args(ap, 1280, 720)
    ap.add_argument("--methods", default="ours,naive")
    ap.add_argument("--runs", type=int, default=9)
    ap.add_argument("--min-ms", type=float, default=0.2)
    ap.add_argument("--against", default=None, help="a git revision to compare with, alternately")
    ap.add_argument("--threads", type=int, default=None, help="dr.set_thread_count (default: Dr.Jit's)")
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    import specwarp  # noqa: F401
    import drjit as dr
    import numpy as np
    from specwarp.camera import Camera
    from specwarp.client import Warper
    from specwarp.server import load_scene

    tree = _common.load_tree(args)
    cam = tree.camera
    scale = load_scene(args.scene).scale if not args.tree else 1.0
    c2w = cam.cam_to_world.copy()
    c2w[:3, 3] += 0.03 * scale * cam.right
    new = Camera.from_cam_to_world(c2w, width=cam.width, height=cam.height, fov_y_deg=cam.fov_y_deg)
    if args.threads is not None:
        dr.set_thread_count(args.threads)
    versions = {}
    if args.against:
        versions[args.against] = _common.import_client(args.against).Warper(cam.width, cam.height)
    versions["this tree"] = Warper(cam.width, cam.height)
    versions = {k: (w, w.prepare(tree)) for k, w in versions.items()}
    out = {"cpu": _common.cpu_name(), "size": [cam.width, cam.height], "scene": args.scene, "runs": args.runs,
           "threads": dr.thread_count(), "load": os.getloadavg()[0]}
    for method in args.methods.split(","):
        if args.against:
            a, b = (w.warp(p, new, method=method).image for w, p in versions.values())
            print(f"{method}: images", "bit-identical" if np.array_equal(a, b) else "DIFFER")
        res = profile(versions, new, method, args.runs)
        out[method] = res["this tree"] if not args.against else {"versions": res}
        for name, r in res.items():
            label = method if not args.against else f"{method} ({name})"
            print(f"{label} {cam.width}x{cam.height}: wall median {statistics.median(r['wall_ms']):.1f} "
                  f"min {min(r['wall_ms']):.1f} ms; process CPU median {statistics.median(r['cpu_ms']):.1f} ms; "
                  f"kernels {len(r['kernels'])}, summed median {statistics.median(r['sum_ms']):.1f} "
                  f"min {min(r['sum_ms']):.1f} ms; load {os.getloadavg()[0]:.1f}")
            _common.print_kernels(r["kernels"], args.min_ms)
    print(f"({out['cpu']}, {out['threads']} threads)")
    _common.write_json(args.json, out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
