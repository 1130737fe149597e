"""Cost of issue 12's leaf fallback and rigid-subtree rule on the warp (in-process A/B,
interleaved): ``Warper(fallback_deg=0.5, agree_px=0)`` against the default, on the same tree, warm, synchronised, median of N frozen (``dr.freeze``)
and N instrumented warps per round, rounds interleaved A/B/A/B.

    PYTHONPATH=src python benchmarks/bench_fidelity_cost.py [--scene pool] [--size 1280x720] [--runs 10] [--rounds 3]
"""
from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import time

import _common as C  # puts src/ on sys.path


def main() -> int:
    import specwarp  # noqa: F401
    from specwarp import backend

    ap = argparse.ArgumentParser()
    ap.add_argument("--scene", default="pool")
    ap.add_argument("--size", default="1280x720")
    ap.add_argument("--runs", type=int, default=10)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--json")
    a = ap.parse_args()
    w, h = map(int, a.size.split("x"))
    backend.init()
    import drjit as dr

    from specwarp.client import Warper
    from specwarp.poses import motions
    from specwarp.server import load_scene, render

    sc = load_scene(a.scene)
    cam = sc.default_camera(w, h)
    tree = render(sc, cam, depth=1).tree
    cam2 = motions.make("sideways-turn", sc, width=w, height=h)[-1]
    configs = {"before": {"fallback_deg": 0.5, "agree_px": 0.0}, "after": {}}
    state = {}

    def setup(name):
        if name not in state:
            wf, wi = Warper(w, h, frozen=True, **configs[name]), Warper(w, h, frozen=False, **configs[name])
            state[name] = (wf, wf.prepare(tree), wi, wi.prepare(tree))
        return state[name]

    def timed(warper, prep):
        ts = []
        for _ in range(a.runs):
            dr.sync_thread()
            t0 = time.perf_counter()
            warper.warp(prep, cam2)
            dr.sync_thread()
            ts.append((time.perf_counter() - t0) * 1e3)
        return ts

    res = {k: {"frozen": [], "instrumented": [], "stages": []} for k in configs}
    for r in range(a.rounds):
        for name in configs:
            wf, pf, wi, pi = setup(name)
            for _ in range(2):  # warm (the first call records / compiles)
                wf.warp(pf, cam2)
                wi.warp(pi, cam2)
            res[name]["frozen"] += timed(wf, pf)
            res[name]["instrumented"] += timed(wi, pi)
            res[name]["stages"].append(wi.warp(pi, cam2).timings)
    out = {"cpu": platform.processor() or platform.machine(), "load": os.getloadavg(), "size": [w, h], "scene": a.scene}
    print(f"{a.scene} {w}x{h}, {a.rounds} interleaved rounds x {a.runs} warps, load {out['load'][0]:.1f}")
    print("| config | frozen median ms | instrumented median ms |")
    print("|---|---:|---:|")
    for name, v in res.items():
        keys = sorted(set().union(*v["stages"]))
        st = {k: statistics.median(t.get(k, 0.0) for t in v["stages"]) for k in keys}
        out[name] = {"frozen_median_ms": statistics.median(v["frozen"]), "instrumented_median_ms": statistics.median(v["instrumented"]),
                     "stages_median_ms": st}
        print(f"| {name} | {out[name]['frozen_median_ms']:.1f} | {out[name]['instrumented_median_ms']:.1f} |")
    for mode in ("frozen", "instrumented"):
        out[f"ratio_{mode}"] = out["after"][f"{mode}_median_ms"] / out["before"][f"{mode}_median_ms"]
        print(f"after / before, {mode}: {out[f'ratio_{mode}']:.3f}")
    print("stages (instrumented, median ms, before -> after): " + ", ".join(
        f"{k} {out['before']['stages_median_ms'].get(k, 0):.1f} -> {out['after']['stages_median_ms'].get(k, 0):.1f}"
        for k in out["after"]["stages_median_ms"] if k != "total"))
    C.write_json(a.json, out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
