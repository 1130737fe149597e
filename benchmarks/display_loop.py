"""Display-loop frame time of the streaming client: warp the newest tree to the current pose.

One tick of the client's display loop is ``Warper.warp(prepared, camera(t))`` (plus ``prepare`` when
a new tree arrived, and ``wire.decode`` on the decoder thread). This measures each, warm (first call
excluded), synchronised (``dr.sync_thread()``), median of ``--reps`` ticks along a head motion.

    PYTHONPATH=src python benchmarks/display_loop.py --sizes 640x360,1280x720 --scene pool --reps 10
"""
from __future__ import annotations

import argparse
import json
import platform
import statistics
import time

import specwarp  # noqa: F401  (libLLVM before drjit)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scene", default="pool")
    ap.add_argument("--sizes", default="640x360,1280x720")
    ap.add_argument("--methods", default="ours,naive,none")
    ap.add_argument("--reps", type=int, default=10)
    ap.add_argument("--backend", default=None)
    ap.add_argument("--json", default=None, help="write results here")
    args = ap.parse_args()

    from specwarp import backend

    b = backend.init(args.backend)
    import drjit as dr

    from specwarp.client import Warper
    from specwarp.server import load_scene, render
    from specwarp.poses.trajectory import pose_source
    from specwarp.wire import decode, encode

    scene = load_scene(args.scene)
    results = []
    for size in args.sizes.split(","):
        w, h = (int(v) for v in size.split("x"))
        base = scene.default_camera(w, h)
        src = pose_source("head-wander", base, scene.scale, 5.0, 4.0)
        t = time.perf_counter()
        tree = render(scene, src(0.0)).tree
        render_s = time.perf_counter() - t
        data = encode(tree)
        dec = []
        for _ in range(3):
            t = time.perf_counter()
            tree2 = decode(data)
            dec.append((time.perf_counter() - t) * 1e3)
        warper = Warper(w, h)
        prep = []
        for _ in range(3):
            t = time.perf_counter()
            p = warper.prepare(tree2)
            dr.sync_thread()
            prep.append((time.perf_counter() - t) * 1e3)
        row = {"size": size, "scene": args.scene, "backend": b, "render_s": render_s, "wire_bytes": len(data),
               "decode_ms": statistics.median(dec), "prepare_ms": statistics.median(prep[1:])}
        for m in args.methods.split(","):
            warper.warp(p, src(0.1), method=m)  # warm-up (JIT)
            ts = []
            for k in range(args.reps):
                cam = src(0.1 + k / 60.0)
                t = time.perf_counter()
                warper.warp(p, cam, method=m)
                dr.sync_thread()
                ts.append((time.perf_counter() - t) * 1e3)
            row[f"warp_{m}_ms"] = statistics.median(ts)
        results.append(row)
        print(json.dumps(row), flush=True)
    info = {"machine": f"{platform.node()} {platform.processor() or platform.machine()}", "results": results}
    if args.json:
        with open(args.json, "w") as f:
            json.dump(info, f, indent=2)


if __name__ == "__main__":
    main()
