"""Benchmark: the kernels of one frozen warp (the default ``Warper()``), from Dr.Jit's kernel
history: per kernel its lanes, IR operations, inputs, outputs and the minimum and median
``execution_time`` over N warm warps; the wall time of a warp and the summed kernel time (their
difference is the replay's own cost: launches and Python).

    PYTHONPATH=src python benchmarks/warp_kernels.py [--scene pool] [--width 1280 --height 720] [--methods ours,naive] [--runs 9] [--json out.json]

The pose is the old camera moved sideways by 3 % of the scene's scale. Kernels below ``--min-ms``
(median) are left out of the table, not of the sums. On a shared machine prefer the minima, and
compare two versions by running them alternately (the load changes from minute to minute).
"""
from __future__ import annotations

import argparse
import os
import statistics
import time

import _common


def profile(warper, prep, camera, method: str, runs: int) -> dict:
    """``{"wall_ms": [...], "kernels": [{size, ops, inputs, outputs, min_ms, median_ms}], "sum_ms": [...]}``."""
    import drjit as dr

    for _ in range(3):
        warper.warp(prep, camera, method=method)
    walls = []
    for _ in range(runs):
        dr.sync_thread()
        t = time.perf_counter()
        warper.warp(prep, camera, method=method)
        dr.sync_thread()
        walls.append((time.perf_counter() - t) * 1e3)
    hist = []
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    try:
        for _ in range(runs):
            dr.kernel_history()
            warper.warp(prep, camera, method=method)
            dr.sync_thread()
            hist.append([k for k in dr.kernel_history() if str(k["type"]) == "KernelType.JIT"])
    finally:
        dr.set_flag(dr.JitFlag.KernelHistory, False)
    hist = [h for h in hist if len(h) == len(hist[0])]
    kernels = []
    for j, k in enumerate(hist[0]):
        t = [h[j]["execution_time"] for h in hist]
        kernels.append(dict(size=k["size"], ops=k["operation_count"], inputs=k["input_count"],
                            outputs=k["output_count"], min_ms=min(t), median_ms=statistics.median(t)))
    return dict(wall_ms=walls, sum_ms=[sum(k["execution_time"] for k in h) for h in hist], kernels=kernels)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    _common.add_tree_args(ap, 1280, 720)
    ap.add_argument("--methods", default="ours,naive")
    ap.add_argument("--runs", type=int, default=9)
    ap.add_argument("--min-ms", type=float, default=0.2)
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    import specwarp  # noqa: F401
    from specwarp.camera import Camera
    from specwarp.client import Warper
    from specwarp.server import load_scene

    tree = _common.load_tree(args)
    cam = tree.camera
    scale = load_scene(args.scene).scale if not args.tree else 1.0
    c2w = cam.cam_to_world.copy()
    c2w[:3, 3] += 0.03 * scale * cam.right
    new = Camera.from_cam_to_world(c2w, width=cam.width, height=cam.height, fov_y_deg=cam.fov_y_deg)
    warper = Warper(cam.width, cam.height)
    prep = warper.prepare(tree)
    out = {"cpu": _common.cpu_name(), "size": [cam.width, cam.height], "scene": args.scene, "runs": args.runs}
    for method in args.methods.split(","):
        res = profile(warper, prep, new, method, args.runs)
        out[method] = res
        print(f"{method} {cam.width}x{cam.height}: wall median {statistics.median(res['wall_ms']):.1f} "
              f"min {min(res['wall_ms']):.1f} ms; kernels {len(res['kernels'])}, summed median "
              f"{statistics.median(res['sum_ms']):.1f} min {min(res['sum_ms']):.1f} ms; load {os.getloadavg()[0]:.1f}")
        _common.print_kernels(res["kernels"], args.min_ms)
    print(f"({out['cpu']})")
    _common.write_json(args.json, out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
