"""Peak resident memory of ``specwarp render`` and ``specwarp warp`` at several sizes and depths,
against the estimate of :mod:`specwarp.memory` (which these numbers calibrate).

Each job is its own process (``python -m specwarp ...``); its peak is ``ru_maxrss`` from
``os.wait4`` (what ``/usr/bin/time -f %M`` reports).

    PYTHONPATH=src python benchmarks/memory_peak.py                          # 320x180 .. 2560x1440, depth 1-3
    PYTHONPATH=src python benchmarks/memory_peak.py --sizes 320x180,640x360 --depths 1
"""
from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile

from _common import subprocess_env

from specwarp import memory


def peak_mib(args: list[str], env) -> float:
    p = subprocess.Popen([sys.executable, "-m", "specwarp", *args], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=env)
    _, status, ru = os.wait4(p.pid, 0)
    err = p.stderr.read().decode()
    p.stderr.close()
    if os.waitstatus_to_exitcode(status) != 0:
        raise SystemExit(f"{' '.join(args)} failed: {err[-500:]}")
    return ru.ru_maxrss / 1024


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scene", default="pool")
    ap.add_argument("--sizes", default="320x180,640x360,1280x720,2560x1440")
    ap.add_argument("--depths", default="1,2,3", help="depths > 1 are measured at the second size only")
    args = ap.parse_args()
    env = subprocess_env()
    sizes = [tuple(int(v) for v in s.split("x")) for s in args.sizes.split(",")]
    depths = [int(d) for d in args.depths.split(",")]
    jobs = [(w, h, 1) for w, h in sizes if 1 in depths] + [(*sizes[min(1, len(sizes) - 1)], d) for d in depths if d > 1]
    print("| job | size | depth (nodes) | peak RSS MiB | estimate + base MiB |")
    print("|---|---|---|---:|---:|")
    with tempfile.TemporaryDirectory() as d:
        for w, h, depth in jobs:
            tree, cam = os.path.join(d, f"t{w}_{depth}.exr"), os.path.join(d, f"c{w}.json")
            r = peak_mib(["render", args.scene, "--width", str(w), "--height", str(h), "--depth", str(depth),
                          "-o", tree, "--save-camera", cam, "--json"], env)
            wp = peak_mib(["warp", tree, "--camera", cam, "-o", os.path.join(d, "w.png")], env)
            n = memory.nodes_of_depth(depth)
            for job, v in (("render", r), ("warp", wp)):
                est = (memory.estimate(job, w, h, depth) + memory.BASE_BYTES) / 2**20
                print(f"| {job} | {w}x{h} | {depth} ({n}) | {v:.0f} | {est:.0f} |", flush=True)


if __name__ == "__main__":
    main()
