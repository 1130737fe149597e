"""Server-sent normals (``wire.encode(normals=...)``) through the frame pipeline: each case's tree
goes through the wire without and with the exact normals of its internal nodes, and naive and ours
are scored against the renderer's image of the new view (:mod:`specwarp.roundtrip`; 2×2
box-filtered specular PSNR on display values, :func:`specwarp.metrics.psnr_box2`); the table of
docs/evaluation.md, "Server-sent normals".

    PYTHONPATH=src python benchmarks/server_normals.py [--size 320x180] [--json out.json]
"""
from __future__ import annotations

import argparse
import sys

import _common as C  # first: puts src/ on sys.path

import specwarp  # noqa: E402,F401

CASES = [("glass-sphere", 2, ("turn3", "side3turn2", "side10")), ("spheres-sky", 1, ("turn3", "side3turn2", "side10")),
         ("au-torus", 1, ("side10",)), ("showcase", 2, ("turn3", "side3turn2", "side10"))]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--size", default="320x180")
    ap.add_argument("--json")
    a = ap.parse_args(argv)
    w, h = map(int, a.size.split("x"))
    from specwarp import backend
    from specwarp.client import Warper
    from specwarp.evaluation.custom_scenes import custom_scene, move
    from specwarp.metrics import psnr_box2
    from specwarp.roundtrip import render, transmit, warp

    backend.init()
    rows = []
    print("| scene | depth | frame bytes without / with | motion | naive | ours | naive + normals | ours + normals |")
    print("|---|---:|---|---|---:|---:|---:|---:|")
    for name, depth, motions in CASES:
        sc = custom_scene(name)
        cam = sc.default_camera(w, h)
        old = render(sc, cam, depth=depth)
        internal = {p: old.normals[p] for p in old.tree.paths if old.tree.children(p)}
        warper = Warper(w, h)
        (t0, n0), (t1, n1) = transmit(old.tree), transmit(old.tree, normals=internal)
        p0, p1 = warper.prepare(t0), warper.prepare(t1)
        for i, motion in enumerate(motions):
            cam2 = move(cam, sc.scale, motion)
            new = render(sc, cam2, depth=depth)
            ref, spec = new.composite, new.tree.root_specular_mask()
            s = {f"{m}{sfx}": psnr_box2(ref, warp(warper, prep, cam2, m).image, spec)
                 for m in ("naive", "ours-gn") for sfx, prep in (("", p0), ("+normals", p1))}
            rows.append({"scene": name, "depth": depth, "motion": motion, "bytes": [n0, n1], **s})
            head = f"| {name} | {depth} | {n0:,} / {n1:,} (+{100 * (n1 / n0 - 1):.0f} %)" if i == 0 else "| | |"
            print(f"{head} | {motion} | {s['naive']:.2f} | {s['ours-gn']:.2f} | {s['naive+normals']:.2f} | "
                  f"{s['ours-gn+normals']:.2f} |", flush=True)
    C.write_json(a.json, rows)
    return 0


if __name__ == "__main__":
    sys.exit(main())
