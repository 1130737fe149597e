"""Render times of the built-in scenes (warm: one untimed render first, then the median of N).

    PYTHONPATH=src python benchmarks/bench_render.py [--size 640x360] [--repeats 3] [--gi-spp 16]
        [--scenes pool,chrome-sphere] [--json out.json]

Each timed render is synchronised (``render`` ends with ``dr.sync_thread()``).
"""
from __future__ import annotations

import argparse
import json
import statistics
import sys
import time

import specwarp  # noqa: F401  (configures libLLVM before drjit)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--size", default="640x360")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--depth", type=int, default=1)
    ap.add_argument("--gi-spp", type=int, default=16, help="spp of the GI variant (0 = skip it)")
    ap.add_argument("--scenes", default=None, help="comma-separated built-in names (default: all)")
    ap.add_argument("--backend", default=None)
    ap.add_argument("--json", default=None, help="write the results as JSON here")
    a = ap.parse_args(argv)
    from specwarp import backend, server

    backend.init(a.backend)
    w, h = (int(v) for v in a.size.lower().split("x"))
    names = a.scenes.split(",") if a.scenes else server.builtin_scenes()
    rows = []
    for name in names:
        t = time.perf_counter()
        scene = server.load_scene(name)
        load_s = time.perf_counter() - t
        cam = scene.default_camera(w, h)
        variants = [("direct", 1, False)] + ([("gi", a.gi_spp, True)] if a.gi_spp > 0 else [])
        for label, spp, gi in variants:
            t = time.perf_counter()
            server.render(scene, cam, depth=a.depth, spp=spp, gi=gi)  # warm-up (JIT compilation)
            first = time.perf_counter() - t
            times = [server.render(scene, cam, depth=a.depth, spp=spp, gi=gi).seconds for _ in range(a.repeats)]
            row = {"scene": name, "variant": label, "spp": spp, "size": f"{w}x{h}", "depth": a.depth,
                   "load_s": round(load_s, 3), "first_s": round(first, 3), "median_s": round(statistics.median(times), 3),
                   "min_s": round(min(times), 3), "repeats": a.repeats}
            rows.append(row)
            print(json.dumps(row), flush=True)
    info = backend.describe()
    print(json.dumps({"backend": info}), flush=True)
    if a.json:
        with open(a.json, "w") as f:
            json.dump({"rows": rows, "backend": info}, f, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
