"""Benchmark: the full ``ours`` warp of a depth-1 ray tree at 1280×720 (warm, synchronised,
median of N runs) for the gd and gn solvers, per stage (the paper's Table 1 layout), the first
call's compile time and peak memory above the loaded tree.

    PYTHONPATH=src python benchmarks/bench_warp.py [--scene pool] [--size 1280x720] [--runs 10] [--json out.json]
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import sys
import time

import numpy as np


def main() -> int:
    import specwarp  # noqa: F401
    from specwarp import backend
    from specwarp.camera import Camera

    ap = argparse.ArgumentParser()
    ap.add_argument("--scene", default="pool")
    ap.add_argument("--size", default="1280x720")
    ap.add_argument("--runs", type=int, default=10)
    ap.add_argument("--json")
    a = ap.parse_args()
    w, h = map(int, a.size.split("x"))
    backend.init()
    import drjit as dr
    from specwarp.client import Warper
    from specwarp.server import load_scene, render

    sc = load_scene(a.scene)
    cam = sc.default_camera(w, h)
    tree = render(sc, cam).tree
    c2w = cam.cam_to_world.copy()
    c2w[:3, 3] += 0.03 * sc.scale * cam.right
    cam2 = Camera.from_cam_to_world(c2w, width=w, height=h, fov_y_deg=cam.fov_y_deg)
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    out = {"scene": a.scene, "size": [w, h], "runs": a.runs, "backend": backend.describe(),
           "load": os.getloadavg(), "cpus": len(os.sched_getaffinity(0))}
    warper = Warper(w, h)
    t = time.perf_counter()
    prep = warper.prepare(tree)
    out["prepare_first_ms"] = (time.perf_counter() - t) * 1e3
    for solver in ("gn", "gd"):
        t = time.perf_counter()
        warper.warp(prep, cam2, solver=solver)
        first = (time.perf_counter() - t) * 1e3
        runs, stages = [], {}
        for i in range(a.runs):
            c = cam2.with_pose(cam2.world_to_cam)  # same pose, new camera object (new opaque values)
            t = time.perf_counter()
            r = warper.warp(prep, c, solver=solver)
            runs.append((time.perf_counter() - t) * 1e3)
            for k, v in r.timings.items():
                stages.setdefault(k, []).append(v)
        dec = []
        for i in range(max(3, a.runs // 3)):
            t = time.perf_counter()
            p2 = warper.prepare(tree)
            dr.sync_thread()
            dec.append(p2.timings)
        out[solver] = {
            "median_ms": statistics.median(runs),
            "min_ms": min(runs),
            "first_call_ms": first,
            "compile_ms_est": first - statistics.median(runs),
            "stages_median_ms": {k: statistics.median(v) for k, v in stages.items()},
            "decode_median_ms": {k: statistics.median([d[k] for d in dec]) for k in dec[0]},
            "converged": r.converged,
            "iterations": r.iterations,
        }
    out["peak_rss_above_tree_mib"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024 - rss0
    print(json.dumps(out, indent=1, default=str))
    if a.json:
        with open(a.json, "w") as f:
            json.dump(out, f, indent=1, default=str)
    return 0


if __name__ == "__main__":
    sys.exit(main())
