"""Regenerate ``docs/evaluation_results.md`` (and its figures under ``docs/images/eval/``) with one command:

    PYTHONPATH=src python benchmarks/evaluation_results.py [--quick] [--out results/evaluation_results]

1. The original six scenes × six motions × every method, depth 1 (what ``specwarp eval`` does by
   default on them, with its sweep and solver convergence): the tables of ``results.md``.
2. The curved, mesh and glass scenes of issue 12 (chrome-sphere, glass-sphere, curved-mirrors,
   gold-torus, glass-torus, glass-panes and the shipped XML scene room-xml with its environment as an
   analytic ambient, so every reference is noise-free) at tree depth 1 and 2, under a pure 3° turn,
   3 % and 10 % sideways and the head motion, with naive, diffuse and ours-gn: specular and whole-image
   PSNR, the same after a 2×2 box filter, per-node PSNR, and figures of the curved cases
   (naive | ours | ground truth | ꟻLIP error of ours).

All at 320×180, 1 ray per pixel. ``--quick``: 160×90, two motions (a smoke run of this script).
The raw documents go to ``--out`` (``core/results.json``, ``curved.json``).
"""
from __future__ import annotations

import argparse
import datetime as _dt
import json
import os
import sys
import time

ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..")
sys.path.insert(0, os.path.join(ROOT, "src"))

import numpy as np  # noqa: E402

import specwarp  # noqa: E402,F401

CORE = ["pool", "coated-floor", "chrome-sphere", "glass-slab", "glass-sphere", "showcase"]
CURVED = ["chrome-sphere", "glass-sphere", "curved-mirrors", "gold-torus", "glass-torus", "glass-panes", "room-xml",
          # the other built-ins, so that the issue-12 tables hold every built-in scene at depth 1 and 2
          "pool", "coated-floor", "glass-slab", "showcase"]
CURVED_MOTIONS = [("turn", 3.0), ("sideways", 0.03), ("sideways", 0.1), ("head", 1.0)]
CURVED_METHODS = ["naive", "diffuse", "ours-gn"]
FIGURE_CASES = {(s, 1, "sideways", 0.1) for s in CURVED[:7]} | {(s, 2, "sideways", 0.1) for s in ("glass-sphere", "glass-torus", "gold-torus")}


def _f(v, nd=2):
    return "–" if v is None else f"{v:.{nd}f}"


def _gain(a, b):
    return None if a is None or b is None else a - b


def curved_tables(cases: list[dict]) -> str:
    out = []
    for depth in sorted({c["depth"] for c in cases}):
        cs = [c for c in cases if c["depth"] == depth]
        out.append(f"\n### Tree depth {depth}\n\n")
        out.append("| scene | motion | spec % | naive spec | ours spec | gain spec | naive whole | ours whole | gain whole | "
                   "gain spec 2×2 | gain whole 2×2 |\n|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|\n")
        for c in cs:
            n, o = c["methods"]["naive"], c["methods"]["ours-gn"]
            out.append(f"| {c['scene']} | {c['motion']} {c['magnitude']:g} | {100 * c['spec_fraction']:.0f} | "
                       f"{_f(n['psnr_spec'])} | {_f(o['psnr_spec'])} | **{_f(_gain(o['psnr_spec'], n['psnr_spec']))}** | "
                       f"{_f(n['psnr'])} | {_f(o['psnr'])} | {_f(_gain(o['psnr'], n['psnr']))} | "
                       f"{_f(_gain(o['psnr_spec_box2'], n['psnr_spec_box2']))} | {_f(_gain(o['psnr_box2'], n['psnr_box2']))} |\n")
    return "".join(out)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default="results/evaluation_results")
    ap.add_argument("--docs", default=os.path.join(ROOT, "docs"))
    ap.add_argument("--quick", action="store_true")
    a = ap.parse_args(argv)
    from specwarp.evaluation import figures as F
    from specwarp import metrics as M
    from specwarp.poses import motions as MO
    from specwarp.cli.evaluate import DEFAULT_EVAL_MOTIONS
    from specwarp.evaluation.evaluate import parse_motions, results_markdown, run_eval
    from specwarp.evaluation.runner import machine, node_table, run_case
    from specwarp.roundtrip import DEFAULT_METHODS, Renderer, jsonable

    w, h = (160, 90) if a.quick else (320, 180)
    t0 = time.perf_counter()
    os.makedirs(a.out, exist_ok=True)
    imgdir = os.path.join(a.docs, "images", "eval")
    os.makedirs(imgdir, exist_ok=True)
    # ---------------------------------------------------------------- 1. the original six scenes
    core = run_eval(scenes=CORE[:2] if a.quick else CORE,
                    motions=parse_motions("turn,head" if a.quick else DEFAULT_EVAL_MOTIONS), methods=list(DEFAULT_METHODS),
                    width=w, height=h, depth=1, out=os.path.join(a.out, "core"),
                    sweep=None if a.quick else ("chrome-sphere", "sideways", None),
                    convergence=None if a.quick else ("chrome-sphere", "sideways", 0.1), figures=False, quiet=True)
    t_core = time.perf_counter() - t0
    # ---------------------------------------------------------------- 2. curved, mesh and glass scenes
    cases = []
    motions = CURVED_MOTIONS[:2] if a.quick else CURVED_MOTIONS
    scenes = CURVED[2:4] if a.quick else CURVED
    figs = []
    for depth in (1, 2):
        renderer = Renderer(depth=depth, spp=1, environment="ambient")
        warpers: dict = {}
        for scene in scenes:
            for motion, mag in motions:
                case = run_case(renderer, warpers, scene, motion, mag, CURVED_METHODS, w, h, repeats=1, flows_for=None)
                cj = dict(case["json"], depth=depth)
                cases.append(cj)
                print(f"{scene} d{depth} {motion} {mag:g}: naive {_f(cj['methods']['naive']['psnr_spec'])} "
                      f"ours {_f(cj['methods']['ours-gn']['psnr_spec'])} dB spec", flush=True)
                if (scene, depth, motion, mag) in FIGURE_CASES:
                    res = case["results"]
                    err = M.flip_map(case["ref"], res["ours-gn"].image)
                    row = F.labelled_row([("naive", res["naive"].image), ("ours (gn)", res["ours-gn"].image),
                                          ("ground truth", case["ref"]), ("FLIP error of ours", np.repeat(err[..., None], 3, -1))])
                    name = f"{scene}_d{depth}_{motion}{mag:g}.png"
                    from PIL import Image

                    Image.fromarray(row).save(os.path.join(imgdir, name), optimize=True)
                    figs.append((scene, depth, motion, mag, name, cj))
    doc = jsonable({"created": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"), "machine": machine(),
                    "size": [w, h], "cases": cases})
    with open(os.path.join(a.out, "curved.json"), "w") as fh:
        json.dump(doc, fh, indent=1)
    # ---------------------------------------------------------------- the document
    mach = doc["machine"]
    txt = [results_markdown(core),
           "\n# Curved mirrors, conductor meshes and glass (issue 12)\n\n",
           f"{w}×{h}, 1 ray per pixel, noise-free lighting (built-ins: point + directional lights and the analytic "
           "ambient; room-xml: its two point lights, its constant sky as the analytic ambient, `load_scene(..., "
           "environment=\"ambient\")`). Sampled environment light — an XML scene's default, 16 samples — is noise "
           "that caps PSNR near 23 dB against any reference, so these references do without it. Methods naive and "
           "ours-gn (the diffuse method's numbers are in the per-node table); *gain* = ours − naive in dB; "
           "\"2×2\" = both images and the ground truth 2×2 box-filtered first (a block is specular where any of its "
           "pixels is), which lowers the aliasing floor of one ray per pixel. Motions: a pure 3° turn (naive is exact "
           "up to resampling), 3 % and 10 % of the scene scale sideways, the 150 ms head motion.\n",
           curved_tables(cases),
           "\n### Per node, depth 2 (each node's own warped colour against the renderer's tree of the new view)\n\n",
           "PSNR over the pixels where both trees have the node; found % = share of the renderer's pixels of that "
           "node where the warp found it (before hole filling).\n\n",
           node_table([c for c in cases if c["depth"] == 2], CURVED_METHODS),
           "\n### Figures: naive | ours | ground truth | ꟻLIP error of ours\n\n"]
    for scene, depth, motion, mag, name, cj in figs:
        n, o = cj["methods"]["naive"], cj["methods"]["ours-gn"]
        txt.append(f"**{scene}**, depth {depth}, {motion} {mag:g}: specular PSNR naive {_f(n['psnr_spec'])}, ours "
                   f"{_f(o['psnr_spec'])} dB.\n\n![{scene} depth {depth}](images/eval/{name})\n\n")
    txt.append(f"\nGenerated by `PYTHONPATH=src python benchmarks/evaluation_results.py` in {time.perf_counter() - t0:.0f} s "
               f"(the original six: {t_core:.0f} s) on {mach.get('cpu', '?')} ({mach.get('cpu_count')} cores, load "
               f"{mach.get('load_average_1m', '?')}), {doc['created']}.\n")
    path = os.path.join(a.docs, "evaluation_results.md")
    with open(path, "w") as fh:
        fh.write("".join(txt))
    print(f"wrote {path} and {len(figs)} figures in {imgdir} ({time.perf_counter() - t0:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
