"""Benchmark: the kernels of one frozen decode (``Warper().prepare``, the default), from Dr.Jit's
kernel history: per kernel its lanes, IR operations, inputs, outputs and the minimum and median
``execution_time`` over N warm prepares, the wall time of a prepare and the summed kernel time.

    PYTHONPATH=src python benchmarks/decode_kernels.py [--scene pool] [--width 1280 --height 720] [--runs 15] [--against REV] [--json out.json]

``--against REV`` (a git revision of this repository): the client package of that revision is
imported into the same process (as ``specwarp._client_REV``) and its prepares alternate with this
tree's (the load of a shared machine then falls on both alike); the prepared fields of both are
compared bit for bit first. On a shared machine prefer the minima.
"""
from __future__ import annotations

import argparse
import dataclasses
import os
import statistics
import sys
import time

import _common


def same_fields(a, b, full=(None, None)) -> list[str]:
    """The fields of two prepared trees whose bits differ (empty: identical). ``full``: per tree,
    ``(prepared, path) -> OldNode`` with every field (a leaf's formed from its packets), or None."""
    import numpy as np

    def node(prep, fn, p):
        return prep.nodes[p] if fn is None else fn(prep, p)

    def bits(name, x):
        if name == "pn":  # (the root's geometry packets: 12 floats per pixel, as 3 arrays or in 16)
            if isinstance(x, tuple):
                return np.concatenate([np.asarray(a).reshape(-1, 4) for a in x], axis=1).tobytes()
            return np.asarray(x).reshape(-1, 16)[:, :12].tobytes()
        return np.asarray(x).tobytes()

    bad = []
    for p in a.nodes:
        na, nb = node(a, full[0], p), node(b, full[1], p)
        for f in dataclasses.fields(na):
            x, y = getattr(na, f.name), getattr(nb, f.name)
            if (x is None) != (y is None) or (x is not None and bits(f.name, x) != bits(f.name, y)):
                bad.append(f"{p}.{f.name}")
    for f in ("old_composite", "old_composite_k"):
        if np.asarray(getattr(a, f)).tobytes() != np.asarray(getattr(b, f)).tobytes():
            bad.append(f)
    bad += [f"leaf_specular.{p}" for p in set(a.leaf_specular) | set(b.leaf_specular)
            if p not in a.leaf_specular or p not in b.leaf_specular
            or np.asarray(a.leaf_specular[p]).tobytes() != np.asarray(b.leaf_specular[p]).tobytes()]
    return bad


def full_node(warper):
    """``(prepared, path) -> OldNode`` of ``warper``'s client (its ``decode.full_node``), or None
    (a client whose decode keeps every field)."""
    fn = getattr(sys.modules[type(warper).__module__.rsplit(".", 1)[0] + ".decode"], "full_node", None)
    return None if fn is None else (lambda prep, p: fn(warper.ctx, prep.mats, prep.nodes, p))


def profile(warpers: dict, tree, runs: int) -> dict:
    """{name: {"wall_ms", "sum_ms", "kernels"}} of ``runs`` prepares per warper, alternating."""
    import drjit as dr

    names = list(warpers)
    for w in warpers.values():
        for _ in range(2):
            w.prepare(tree)
    walls = {k: [] for k in names}
    hist = {k: [] for k in names}
    prep = {}
    for i in range(runs):
        for kh in (False, True):
            for k in (names if i % 2 == 0 else names[::-1]):
                prep[k] = None  # (its arrays back to Dr.Jit's cache)
                dr.set_flag(dr.JitFlag.KernelHistory, kh)
                dr.kernel_history()
                dr.sync_thread()
                t = time.perf_counter()
                prep[k] = warpers[k].prepare(tree)
                dr.sync_thread()
                if kh:
                    hist[k].append([x for x in dr.kernel_history() if str(x["type"]) == "KernelType.JIT"])
                else:
                    walls[k].append((time.perf_counter() - t) * 1e3)
                dr.set_flag(dr.JitFlag.KernelHistory, False)
    out = {}
    for k in names:
        h = [x for x in hist[k] if len(x) == len(hist[k][0])]
        kernels = []
        for j, x in enumerate(h[0]):
            t = [r[j]["execution_time"] for r in h]
            kernels.append(dict(size=x["size"], ops=x["operation_count"], inputs=x["input_count"],
                                outputs=x["output_count"], min_ms=min(t), median_ms=statistics.median(t)))
        out[k] = dict(wall_ms=walls[k], sum_ms=[sum(x["execution_time"] for x in r) for r in h], kernels=kernels)
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    _common.add_tree_args(ap, 1280, 720)
    ap.add_argument("--runs", type=int, default=15)
    ap.add_argument("--against", default=None, help="a git revision to compare with, alternately")
    ap.add_argument("--threads", type=int, default=None, help="dr.set_thread_count (default: Dr.Jit's)")
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    import specwarp  # noqa: F401
    import drjit as dr

    from specwarp.client import Warper

    if args.threads is not None:
        dr.set_thread_count(args.threads)
    tree = _common.load_tree(args)
    w, h = tree.camera.width, tree.camera.height
    warpers = {}
    if args.against:
        warpers[args.against] = _common.import_client(args.against).Warper(w, h)
    warpers["this tree"] = Warper(w, h)
    if args.against:
        a, b = (x.prepare(tree) for x in warpers.values())
        bad = same_fields(a, b, tuple(full_node(w) for w in warpers.values()))
        print("prepared fields:", "bit-identical" if not bad else "differ: " + ", ".join(bad))
    load0 = os.getloadavg()[0]
    res = profile(warpers, tree, args.runs)
    out = {"cpu": _common.cpu_name(), "size": [w, h], "scene": args.scene, "runs": args.runs,
           "threads": dr.thread_count(), "load": [load0, os.getloadavg()[0]], "versions": res}
    for k, r in res.items():
        print(f"{k}, {w}x{h}: wall median {statistics.median(r['wall_ms']):.1f} min {min(r['wall_ms']):.1f} ms; "
              f"{len(r['kernels'])} kernels, sum of minima {sum(x['min_ms'] for x in r['kernels']):.1f} ms, "
              f"summed median {statistics.median(r['sum_ms']):.1f}")
        _common.print_kernels(r["kernels"])
    print(f"({out['cpu']}, {out['threads']} threads, load {load0:.1f} -> {os.getloadavg()[0]:.1f})")
    _common.write_json(args.json, out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
