"""Benchmark: the full ``ours`` warp of a depth-1 ray tree at 1280×720 (warm, synchronised,
median of N runs) for the gd and gn solvers, per stage (the paper's Table 1 layout), the first
call's compile time and peak memory above the loaded tree.

    PYTHONPATH=src python benchmarks/bench_warp.py [--scene pool] [--size 1280x720] [--runs 10] [--threads N] [--json out.json]

Reports wall time AND process CPU time per warp (all threads): the machine is shared, so the CPU
time is the steadier number. ``--threads N`` calls ``dr.set_thread_count(N)`` first (Dr.Jit's
default on this machine: 2 worker threads + the main thread). Steady-state page faults per warp
are reported too (0 means every buffer comes from Dr.Jit's allocation cache).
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


def print_table(out) -> None:
    """The paper's Table 1 layout: stage, node, median ms (gn, gd)."""
    rows = [("Decoding", "Diffuse", "decode_positions"), ("", "Normal", "normals"), ("", "Specular", "specular_positions"),
            ("Warp", "Diffuse", "diffuse_flow"), ("", "Diffuse gather", "warp_nodes.D"),
            ("", "Reflection", "specular_flow.R"), ("", "Refraction", "specular_flow.T"),
            ("Hole filling", "Diffuse", "hole_fill.D"), ("", "Reflection + Refraction", "hole_fill.R+T"),
            ("Compositing", "", "composite")]
    print(f"| Stage | Node | gn ms | gd ms |\n|---|---|---:|---:|")
    tot = {"gn": 0.0, "gd": 0.0}
    for st, node, key in rows:
        vals = []
        for s in ("gn", "gd"):
            d = out[s]["decode_median_ms"] if key in out[s]["decode_median_ms"] else out[s]["stages_median_ms"]
            v = d.get(key, 0.0)
            tot[s] += v
            vals.append(v)
        print(f"| {st} | {node} | {vals[0]:.1f} | {vals[1]:.1f} |")
    print(f"| Total (decode + warp, instrumented) | | {tot['gn']:.1f} | {tot['gd']:.1f} |")
    print(f"| Warp, instrumented (median / min) | | {out['gn']['median_ms']:.1f} / {out['gn']['min_ms']:.1f} | {out['gd']['median_ms']:.1f} / {out['gd']['min_ms']:.1f} |")
    print(f"| Warp, frozen (median / min) | | {out['gn']['frozen_median_ms']:.1f} / {out['gn']['frozen_min_ms']:.1f} | {out['gd']['frozen_median_ms']:.1f} / {out['gd']['frozen_min_ms']:.1f} |")
    print(f"| Process CPU per warp (all threads), instrumented / frozen | | {out['gn']['cpu_ms_median']:.0f} / {out['gn']['frozen_cpu_ms_median']:.0f} | {out['gd']['cpu_ms_median']:.0f} / {out['gd']['frozen_cpu_ms_median']:.0f} |")
    print(f"| Minor page faults per warp (steady state), instrumented / frozen | | {out['gn']['minflt_per_warp']:.0f} / {out['gn']['frozen_minflt_per_warp']:.0f} | {out['gd']['minflt_per_warp']:.0f} / {out['gd']['frozen_minflt_per_warp']:.0f} |")
    print(f"| First call (compile), instrumented | | {out['gn']['first_call_ms']:.0f} | {out['gd']['first_call_ms']:.0f} |")
    print(f"| Load average (1 min) before / after | | {out['load'][0]:.1f} / {out['gn']['load_after'][0]:.1f} | {out['gn']['load_after'][0]:.1f} / {out['gd']['load_after'][0]:.1f} |")


def main() -> int:
    import specwarp  # noqa: F401
    from specwarp import backend
    from specwarp.camera import Camera

    ap = argparse.ArgumentParser()
    ap.add_argument("--scene", default="pool")
    ap.add_argument("--size", default="1280x720")
    ap.add_argument("--runs", type=int, default=10)
    ap.add_argument("--threads", type=int, help="dr.set_thread_count(N) before warping (default: Dr.Jit's)")
    ap.add_argument("--json")
    a = ap.parse_args()
    w, h = map(int, a.size.split("x"))
    backend.init()
    import drjit as dr
    from specwarp.client import Warper

    if a.threads is not None:
        dr.set_thread_count(a.threads)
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
    import drjit as dr
    out["drjit_threads"] = dr.thread_count()
    warper = Warper(w, h)
    t = time.perf_counter()
    prep = warper.prepare(tree)
    out["prepare_first_ms"] = (time.perf_counter() - t) * 1e3
    for solver in ("gn", "gd"):
        t = time.perf_counter()
        warper.warp(prep, cam2, solver=solver)
        first = (time.perf_counter() - t) * 1e3
        runs, cpu, stages = [], [], {}
        flt0 = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
        for i in range(a.runs):
            c = cam2.with_pose(cam2.world_to_cam)  # same pose, new camera object (new opaque values)
            t, tc = time.perf_counter(), time.process_time()
            r = warper.warp(prep, c, solver=solver)
            runs.append((time.perf_counter() - t) * 1e3)
            cpu.append((time.process_time() - tc) * 1e3)
            for k, v in r.timings.items():
                stages.setdefault(k, []).append(v)
        minflt = (resource.getrusage(resource.RUSAGE_SELF).ru_minflt - flt0) / a.runs
        # frozen replay (dr.freeze): the display-rate path, total time only
        fw = Warper(w, h, frozen=True)
        fprep = fw.prepare(tree)
        t = time.perf_counter()
        fw.warp(fprep, cam2, solver=solver)
        ffirst = (time.perf_counter() - t) * 1e3
        fr, fc = [], []
        for i in range(a.runs + 2):
            if i == 2:
                fflt0 = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
            c = cam2.with_pose(cam2.world_to_cam)
            t, tc = time.perf_counter(), time.process_time()
            fres = fw.warp(fprep, c, solver=solver)
            fr.append((time.perf_counter() - t) * 1e3)
            fc.append((time.process_time() - tc) * 1e3)
        fminflt = (resource.getrusage(resource.RUSAGE_SELF).ru_minflt - fflt0) / a.runs
        fr, fc = fr[2:], fc[2:]  # the second call re-records once (auto-opaque detection)
        assert np.abs(fres.image - r.image).max() < 1e-4
        dec = []
        for i in range(max(3, a.runs // 3)):
            t = time.perf_counter()
            p2 = warper.prepare(tree)
            dr.sync_thread()
            dec.append(p2.timings)
        out[solver] = {
            "frozen_median_ms": statistics.median(fr),
            "frozen_min_ms": min(fr),
            "frozen_cpu_ms_median": statistics.median(fc),
            "frozen_first_call_ms": ffirst,
            "minflt_per_warp": minflt,
            "frozen_minflt_per_warp": fminflt,
            "median_ms": statistics.median(runs),
            "min_ms": min(runs),
            "cpu_ms_median": statistics.median(cpu),
            "load_after": os.getloadavg(),
            "first_call_ms": first,
            "compile_ms_est": first - statistics.median(runs),
            "stages_median_ms": {k: statistics.median(v) for k, v in stages.items()},
            "decode_median_ms": {k: statistics.median([d[k] for d in dec]) for k in dec[0]},
            "converged": r.converged,
            "iterations": r.iterations,
        }
    print_table(out)
    out["peak_rss_above_tree_mib"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024 - rss0
    print(json.dumps(out, indent=1, default=str))
    if a.json:
        with open(a.json, "w") as f:
            json.dump(out, f, indent=1, default=str)
    return 0


if __name__ == "__main__":
    sys.exit(main())
