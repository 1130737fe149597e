"""The decode's per-stage process CPU time with one thread: ``dr.set_thread_count(0)`` runs every
kernel on the main thread, so a stage's CPU time is its work, which holds up better than wall time on
a shared machine. Median of ``--runs`` warm ``Warper(frozen=False).prepare`` calls on one tree (the
instrumented path: a synchronised, timed stage each), then the same for the default
``Warper().prepare`` (one ``dr.freeze`` replay of the whole decode; its stages are not timed).

    PYTHONPATH=src python benchmarks/decode_cpu.py [--scene pool] [--size 1280x720] [--runs 8]

Name the CPU with the numbers (printed first): the stages' costs differ between AVX2-only CPUs (slow
vector gathers) and AVX-512 ones.
"""
from __future__ import annotations

import argparse
import statistics

from _common import cpu_name


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scene", default="pool")
    ap.add_argument("--size", default="1280x720")
    ap.add_argument("--depth", type=int, default=1)
    ap.add_argument("--runs", type=int, default=8)
    a = ap.parse_args(argv)
    from specwarp import backend

    backend.init()
    import drjit as dr

    from specwarp.client import Warper
    from specwarp.poses import motions
    from specwarp.roundtrip import Renderer

    w, h = map(int, a.size.split("x"))
    r = Renderer(depth=a.depth, spp=1)
    sc = r.scene(a.scene)
    tree = r.render(sc, motions.make("sideways-turn", sc, None, width=w, height=h)[0])[0].tree
    dr.set_thread_count(0)
    runs = {}
    for frozen in (False, True):
        warper = Warper(w, h, frozen=frozen)
        runs[frozen] = []
        for _ in range(a.runs + 2):  # two warm-up calls
            dr.sync_thread()
            prep = warper.prepare(tree)
            dr.sync_thread()
            runs[frozen].append(prep.cpu_timings)
        runs[frozen] = runs[frozen][2:]
    print(f"CPU: {cpu_name()}; {a.scene} {w}x{h} depth {a.depth}, one thread, median of {a.runs} warm runs")
    print("| stage | process CPU ms |\n|---|---:|")
    inst = runs[False]
    for k in inst[0]:
        print(f"| {k} | {statistics.median(x[k] for x in inst):.1f} |")
    print(f"| **total** (instrumented, `Warper(frozen=False)`) | {statistics.median(sum(x.values()) for x in inst):.1f} |")
    print(f"| **total** (frozen, the default `Warper()`) | {statistics.median(sum(x.values()) for x in runs[True]):.1f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
