"""Fuzz the wire decoder with many mutated frames: zero crashes, zero hangs, every failure typed.

    PYTHONPATH=src python benchmarks/fuzz_wire.py --cases 100000 [--seed 0]

Prints the outcome counts (error classes), the strategies used, the slowest decode and any crash.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "tests"))

import specwarp  # noqa: E402,F401
from specwarp.wire import fuzz  # noqa: E402
from wire_trees import fuzz_frames  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--cases", type=int, default=100_000)
    ap.add_argument("--seed", type=int, default=12345)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    t0 = time.perf_counter()
    outcomes, crashes, worst, strategies = fuzz.run(fuzz_frames(), a.cases, seed=a.seed)
    dt = time.perf_counter() - t0
    res = {
        "cases": a.cases,
        "seed": a.seed,
        "seconds": round(dt, 1),
        "crashes": len(crashes),
        "worst_decode_ms": round(worst * 1e3, 2),
        "outcomes": dict(sorted(outcomes.items())),
        "strategies": dict(sorted(strategies.items())),
        "first_crashes": crashes[:10],
    }
    print(json.dumps(res, indent=2))
    return 1 if crashes else 0


if __name__ == "__main__":
    raise SystemExit(main())
