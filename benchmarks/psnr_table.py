"""PSNR of the client against ground truth (issue 3 "Must show"): the four test scenes plus
glass-sphere and showcase at 320×180, a sideways move of 3% of ``Scene.scale`` plus a 2° turn;
ours/naive/diffuse/none, over the specular pixels (ground-truth root has R or T) and the whole image,
on display values (:mod:`specwarp.metrics`, docs/conventions.md §9).
``--leaf-flows`` adds one ``ours`` column pair per ``Warper(leaf_flow=...)`` variant (how a depth-1
leaf whose hit is refractive is warped).

    PYTHONPATH=src python benchmarks/psnr_table.py [--size 320x180] [--depth 1] [--solver gn] [--json out.json]
        [--leaf-flows parent,fallback,specular] [--srgb] [--px-tol 0.5]
"""
from __future__ import annotations

import argparse
import sys

import _common as C  # first: puts src/ on sys.path

SCENES = ["coated-floor", "chrome-sphere", "glass-slab", "pool"]
#: tree depth per scene: glass-slab is a thick free-standing box whose depth-1 T leaf carries
#: view-dependent radiance (docs/conventions.md §3); at depth 2 the TT node reaches the wall
DEPTH = {"glass-slab": 2}


def main() -> int:
    import specwarp  # noqa: F401
    from specwarp import backend
    from specwarp.poses.motions import make

    ap = argparse.ArgumentParser()
    ap.add_argument("--size", default="320x180")
    ap.add_argument("--depth", type=int, default=None, help="tree depth (default: the tests' choice, 2 for glass-slab, else 1)")
    ap.add_argument("--solver", default="gn")
    ap.add_argument("--scenes", default=",".join(SCENES + ["glass-sphere", "showcase"]))
    ap.add_argument("--leaf-flows", default="", help="extra ours variants, e.g. parent,fallback,specular")
    ap.add_argument("--srgb", action="store_true", help="accepted for old command lines: PSNR is always on display images")
    ap.add_argument("--px-tol", type=float, default=None, help="Warper(px_tol=...) for every ours column (gn)")
    ap.add_argument("--json")
    a = ap.parse_args()
    w, h = map(int, a.size.split("x"))
    backend.init()
    from specwarp.client import Warper
    from specwarp.roundtrip import psnr_pair, render, warp
    from specwarp.server import load_scene

    def score(ref, img, mask):  # (specular pixels, whole image)
        whole, spec = psnr_pair(ref, img, mask)
        return spec, whole

    warper = Warper(w, h, px_tol=a.px_tol)
    variants = [v for v in a.leaf_flows.split(",") if v]
    extra = {v: Warper(w, h, leaf_flow=v, px_tol=a.px_tol) for v in variants}
    cols = ["ours", "naive", "diffuse", "none"] + [f"ours:{v}" for v in variants]
    rows = {}
    print(f"| scene ({a.solver}) | depth | " + " | ".join(f"{c} spec" for c in cols) + " | " + " | ".join(f"{c} all" for c in cols) + " |")
    print("|---|---:|" + "---:|" * (2 * len(cols)))
    for name in a.scenes.split(","):
        sc = load_scene(name)
        cam = sc.default_camera(w, h)
        cam2 = make("sideways-turn", cam, 0.03, scale=sc.scale)[-1]  # 3 % sideways + 2° turn
        depth = a.depth if a.depth is not None else DEPTH.get(name, 1)
        old, new = render(sc, cam, depth=depth), render(sc, cam2, depth=depth)
        prep = warper.prepare(old.tree)
        spec = new.tree.root_specular_mask()
        row = {}
        for m in ("ours", "naive", "diffuse", "none"):
            row[m] = score(new.composite, warp(warper, prep, cam2, m, solver=a.solver).image, spec)
        for v, wv in extra.items():
            row[f"ours:{v}"] = score(new.composite, warp(wv, wv.prepare(old.tree), cam2, "ours", solver=a.solver).image, spec)
        rows[name] = row
        print(f"| {name} | {depth} | " + " | ".join(f"{row[m][0]:.2f}" for m in cols) + " | "
              + " | ".join(f"{row[m][1]:.2f}" for m in cols) + " |", flush=True)
    C.write_json(a.json, rows)
    return 0


if __name__ == "__main__":
    sys.exit(main())
