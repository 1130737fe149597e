"""Linear cost (issue 13): decode and warp time and peak memory against image size and tree depth.

    PYTHONPATH=src python benchmarks/scaling.py [--scene pool] [--sizes 320x180,640x360,1280x720,2560x1440]
        [--depths 1,2,3] [--runs 5] [--json out.json]

For every (size, depth): the ray tree of ``--scene`` at its default camera is rendered (in a
subprocess of its own, saved as EXR), then a fresh subprocess loads it and measures, after warm-up,
the median of ``--runs`` synchronised calls of ``Warper.prepare`` (decode) and of the frozen warp
(the default ``Warper``) with ``ours``/``gn`` and ``naive`` to the end pose of ``sideways-turn``; and
the peak resident memory of that process above what it held after loading the tree (``ru_maxrss``:
decode + warp buffers, Dr.Jit's allocation cache included). One subprocess per point, so no peak
hides another. Prints a Markdown table with ms per megapixel (constant for linear cost) and the
machine (CPU, cores, load average).
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile

from _common import cpu_name, subprocess_env


def _render(scene: str, w: int, h: int, depth: int, out: str) -> None:
    import pickle

    import specwarp  # noqa: F401
    from specwarp.poses import motions as MO
    from specwarp.roundtrip import Renderer

    r = Renderer(depth=depth, spp=1)
    sc = r.scene(scene)
    cams = MO.make("sideways-turn", sc, None, width=w, height=h)
    start, _ = r.render(sc, cams[0])
    start.tree.save(out + ".exr")
    with open(out + ".cam.pkl", "wb") as f:
        pickle.dump(cams[-1], f)


def _measure(path: str, runs: int) -> dict:
    import pickle
    import resource
    import time

    import specwarp  # noqa: F401
    from specwarp import backend
    from specwarp.raytree import RayTree

    backend.init()
    import drjit as dr

    from specwarp.client import Warper

    tree = RayTree.load(path + ".exr")
    with open(path + ".cam.pkl", "rb") as f:
        cam = pickle.load(f)
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    W, H = tree.camera.width, tree.camera.height
    w = Warper(W, H)

    def timed(fn):
        out = []
        for _ in range(runs):
            dr.sync_thread()
            t = time.perf_counter()
            r = fn()
            dr.sync_thread()
            out.append((time.perf_counter() - t) * 1e3)
        return statistics.median(out), r

    for _ in range(2):
        prep = w.prepare(tree)
    dec, prep = timed(lambda: w.prepare(tree))
    res = {"nodes": tree.paths, "decode_ms": dec}
    for label, meth in (("ours-gn", "ours"), ("naive", "naive")):
        for _ in range(2):
            w.warp(prep, cam, method=meth, solver="gn")
        res[f"{label}_ms"], _ = timed(lambda: w.warp(prep, cam, method=meth, solver="gn"))
    res["peak_mib"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0 - rss0
    return res


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scene", default="pool")
    ap.add_argument("--sizes", default="320x180,640x360,1280x720,2560x1440")
    ap.add_argument("--depths", default="1,2,3")
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--json")
    ap.add_argument("--_render", nargs=5, help=argparse.SUPPRESS)
    ap.add_argument("--_measure", nargs=2, help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a._render:
        scene, w, h, d, out = a._render
        _render(scene, int(w), int(h), int(d), out)
        return 0
    if a._measure:
        print(json.dumps(_measure(a._measure[0], int(a._measure[1]))))
        return 0
    sizes = [tuple(map(int, s.split("x"))) for s in a.sizes.split(",")]
    depths = [int(d) for d in a.depths.split(",")]
    env = subprocess_env()
    rows = []
    load0 = os.getloadavg()[0]
    with tempfile.TemporaryDirectory() as tmp:
        for d in depths:
            for w, h in sizes:
                path = os.path.join(tmp, f"{a.scene}_{w}x{h}_d{d}")
                subprocess.run([sys.executable, __file__, "--_render", a.scene, str(w), str(h), str(d), path],
                               env=env, check=True, stdout=subprocess.DEVNULL)
                out = subprocess.run([sys.executable, __file__, "--_measure", path, str(a.runs)], env=env, check=True,
                                     capture_output=True, text=True).stdout.strip().splitlines()[-1]
                r = dict(json.loads(out), width=w, height=h, depth=d)
                rows.append(r)
                mp = w * h / 1e6
                print(f"depth {d} {w}x{h}: decode {r['decode_ms']:.1f} ms, ours-gn {r['ours-gn_ms']:.1f} ms, naive "
                      f"{r['naive_ms']:.1f} ms, peak +{r['peak_mib']:.0f} MiB ({mp:.2f} MP)", file=sys.stderr, flush=True)
    load1 = os.getloadavg()[0]
    cpu = cpu_name() or platform.machine()
    print(f"{a.scene}, sideways-turn, median of {a.runs} runs, frozen warp (the default Warper), backend llvm; "
          f"{cpu}, {os.cpu_count()} cores, load average {load0:.1f} before / {load1:.1f} after\n")
    print("| depth | nodes | size | MP | decode ms | ours-gn ms | naive ms | decode+ours ms/MP | peak MiB | MiB/MP |")
    print("|---:|---:|---|---:|---:|---:|---:|---:|---:|---:|")
    for r in rows:
        mp = r["width"] * r["height"] / 1e6
        print(f"| {r['depth']} | {len(r['nodes'])} | {r['width']}×{r['height']} | {mp:.2f} | {r['decode_ms']:.1f} | "
              f"{r['ours-gn_ms']:.1f} | {r['naive_ms']:.1f} | {(r['decode_ms'] + r['ours-gn_ms']) / mp:.1f} | "
              f"{r['peak_mib']:.0f} | {r['peak_mib'] / mp:.0f} |")
    if a.json:
        with open(a.json, "w") as f:
            json.dump({"machine": {"cpu": cpu, "cores": os.cpu_count(), "load": [load0, load1]}, "rows": rows}, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
