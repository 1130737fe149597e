"""``specwarp warp``: warp a ray tree file to a new camera (paper §3.4–3.5).

    specwarp warp tree.exr --camera new.json -o out.png [--method ours|diffuse|naive|none]
                  [--solver gd|gn] [--nodes DIR] [--flow flow.png] [--stats stats.json] [--tree-out new.exr]
"""
from __future__ import annotations

import json
import os
from specwarp.atomic import atomic_open


def register(sub) -> None:
    from specwarp.cli import add_command
    from specwarp.cli import options as opt

    p = add_command(sub, "warp", help="warp an RGBZ ray tree (.exr) to a new camera",
                    description="Warp every node of a ray tree with its own flow (diffuse, reflected, refracted), "
                                "fill holes and composite with Fresnel weights at the new view (Lochmann et al. 2014).")
    p.add_argument("tree", help="ray tree file (.exr, from `specwarp render`)")
    p.add_argument("--camera", required=True, help="new camera (camera.json); must have the tree's size")
    p.add_argument("-o", "--output", required=True, help="output image (.png or .exr)")
    p.add_argument("--method", choices=["ours", "diffuse", "naive", "none"], default="ours",
                   help="ours (every node its own flow, default), diffuse (every node through the diffuse flow), "
                        "naive (the old composite through the diffuse flow: depth-based timewarp), none (the old frame)")
    p.add_argument("--solver", choices=["gn", "gd"], default="gn", help="specular solver: Gauss-Newton/LM (gn) or the paper's gradient descent (gd)")
    p.add_argument("--nodes", metavar="DIR", help="also write every warped, hole-filled node as DIR/<node>.png")
    p.add_argument("--flow", metavar="PNG", help="write a colour-wheel visualisation of the flows (one panel per node)")
    p.add_argument("--stats", metavar="JSON", help="write per-stage ms (warm), compile ms, converged and hole fractions")
    p.add_argument("--tree-out", metavar="EXR", help="write the warped ray tree of the new view in the renderer's EXR format "
                   "(colour, Z, valid, material and Δ per node; methods ours and diffuse), to compare node by node with "
                   "`specwarp render --camera new.json -o`")
    p.add_argument("--px-tol", type=opt.real(gt=0, le=1e6), default=None, metavar="PX",
                   help="gn: also reject specular pixels whose stalled solve implies more than PX pixels of location error "
                        "(0.5: planar mirrors within half a pixel everywhere; default: the paper's 1 degree alone)")
    p.set_defaults(func=run)


def flow_to_rgb(flow, max_px: float | None = None):
    """Colour-wheel visualisation of a backward flow (H, W, 2) of old pixel coordinates: hue =
    direction of (old − new), saturation = magnitude / ``max_px``; undefined (NaN) pixels black."""
    import numpy as np

    h, w = flow.shape[:2]
    x, y = np.meshgrid(np.arange(w) + 0.5, np.arange(h) + 0.5)
    d = flow - np.stack([x, y], -1)
    ok = np.isfinite(d).all(-1)
    mag = np.where(ok, np.linalg.norm(np.nan_to_num(d), axis=-1), 0.0)
    if max_px is None:
        max_px = max(float(np.percentile(mag[ok], 99)) if ok.any() else 1.0, 1e-3)
    hue = (np.arctan2(np.nan_to_num(d[..., 1]), np.nan_to_num(d[..., 0])) / (2 * np.pi)) % 1.0
    sat = np.clip(mag / max_px, 0, 1)
    i = np.floor(hue * 6).astype(int) % 6
    f = hue * 6 - np.floor(hue * 6)
    v = np.ones_like(hue)
    p_, q, t = v * (1 - sat), v * (1 - f * sat), v * (1 - (1 - f) * sat)
    r = np.choose(i, [v, q, p_, p_, t, v])
    g = np.choose(i, [t, v, v, q, p_, p_])
    b = np.choose(i, [p_, p_, t, v, v, q])
    return np.where(ok[..., None], np.stack([r, g, b], -1), 0.0).astype(np.float32)


def run(args) -> int:
    import numpy as np

    from specwarp.camera import Camera
    from specwarp.errors import WarpError
    from specwarp.imageio import save_image
    from specwarp.raytree import RayTree
    from specwarp.client.warper import Warper

    from specwarp.atomic import check_folder, check_writable

    for opt_name, path in (("-o/--output", args.output), ("--flow", args.flow), ("--stats", args.stats),
                           ("--tree-out", args.tree_out)):
        if path:
            check_writable(path, opt_name)
    if args.nodes:
        check_folder(args.nodes, "--nodes")
    if args.tree_out is not None:
        if not args.tree_out.lower().endswith(".exr"):
            raise WarpError(f"--tree-out: expected a file name ending in .exr, got {args.tree_out!r}")
        if args.method not in ("ours", "diffuse"):
            raise WarpError(f"--tree-out: needs --method ours or diffuse (method {args.method} warps the composite, not the nodes)")
    tree = RayTree.load(args.tree)
    cam = Camera.load(args.camera)
    # --stats reports per-stage times: the instrumented path; otherwise the frozen default
    warper = Warper(tree.camera.width, tree.camera.height, px_tol=args.px_tol, frozen=not args.stats)
    if (cam.width, cam.height) != (tree.camera.width, tree.camera.height):
        raise WarpError(f"camera: expected size {tree.camera.width}x{tree.camera.height} (the tree's), got {cam.width}x{cam.height}")
    prep = warper.prepare(tree)
    want = bool(args.nodes or args.flow or args.tree_out)
    first = warper.warp(prep, cam, method=args.method, solver=args.solver, return_nodes=want, return_flows=want)
    warm = warper.warp(prep, cam, method=args.method, solver=args.solver) if args.stats else first
    save_image(args.output, first.image)
    if args.tree_out:
        from specwarp.client.treeout import warped_tree

        warped_tree(first, cam, tree.materials, {"source_tree": os.path.basename(args.tree), **{
            k: v for k, v in tree.meta.items() if k in ("scene", "depth")}}, source=tree).save(args.tree_out)
    if args.nodes:
        os.makedirs(args.nodes, exist_ok=True)
        for p, (rgb, _valid) in first.nodes.items():
            save_image(os.path.join(args.nodes, f"{p}.png"), rgb)
    if args.flow and first.flows:
        panels = [flow_to_rgb(f) for f in first.flows.values()]
        save_image(args.flow, np.concatenate(panels, axis=1))
    stats = {
        "method": args.method,
        "solver": args.solver,
        "size": [tree.camera.width, tree.camera.height],
        "stages_ms": {k: round(v, 3) for k, v in warm.timings.items()},
        "decode_ms": {k: round(v, 3) for k, v in prep.timings.items()},
        "first_call_ms": round(warper.first_call_ms or 0.0, 1),
        "compile_ms": round((warper.first_call_ms or 0.0) - warm.timings.get("total", 0.0), 1),
        "converged": first.converged,
        "holes": first.holes,
        "iterations": first.iterations,
    }
    if args.stats:
        with atomic_open(args.stats, "w", "stats") as f:
            json.dump(stats, f, indent=2)
    if args.json:
        print(json.dumps({"output": args.output, **stats}))
    else:
        print(f"wrote {args.output} ({args.method}/{args.solver}); converged {', '.join(f'{k} {v:.1%}' for k, v in first.converged.items())}")
    return 0
