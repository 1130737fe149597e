"""The client's error budget (issue 12): replace one stage of ``ours`` at a time by its oracle from
the renderer and report the specular PSNR per scene, motion and object (root material).

Oracles (all from :func:`specwarp.server.render` of the old or the new view, noise-free lighting):

* ``normals``   exact shading normals of the old view's internal nodes (instead of the 7×7
                reconstruction from depth); the specular positions follow from them.
* ``flow``      the exact backward diffuse flow: every new root hit projected into the old camera,
                kept where the old view sees that point (else a hole), directions for the sky.
* ``geometry``  the exact position and normal of the root hit at the new view (so the reflected /
                refracted direction ω and the Fresnel weights are exact), ours' flow otherwise.
* ``fresnel``   the renderer's composite weights of every child node at the new view.
* ``nodes``     the renderer's subtree radiance of every child of the root at the new view
                (``rgb + Σ w·I`` of the nodes below it; valid where the new view has the node):
                the whole specular flow, its solver and its hole filling, at any depth.
* ``all``       flow + geometry + fresnel + nodes: what is left is the root's hole filling.

The oracle columns run with the rigid-subtree rule off (``Warper(agree_px=0)``, column
``ours-keep``: ours without it), since that rule replaces the recomposed nodes by the naive
warp's value where they move with the root and would hide what each stage costs.

Images are compared after a 2×2 box filter of the linear images (the aliasing floor of one ray per
pixel), on display values (:mod:`specwarp.metrics`, docs/conventions.md §9); "spec" = the 2×2 blocks
holding a pixel whose ground-truth root has an R or T child.

    PYTHONPATH=src python benchmarks/error_budget.py [--size 320x180] [--scenes ...] [--motions ...]
        [--oracles ...] [--depths 1,2] [--before] [--json out.json] [--markdown out.md]
"""
from __future__ import annotations

import argparse
import sys
import time

import numpy as np

import _common as C  # first: puts src/ on sys.path
from specwarp.evaluation.custom_scenes import MOTIONS, custom_scene, move  # noqa: E402
from specwarp.metrics import box2, box2_mask, psnr  # noqa: E402

ORACLES = ("normals", "flow", "geometry", "fresnel", "nodes", "all")


# ------------------------------------------------------------------ oracles
def exact_flow(old, new, cam_old, cam_new):
    """(loc (H, W, 2), valid (H, W)): the old-image location of every new root hit, where the old
    view sees it (its root Z within 1% there), and of every new sky pixel by direction."""
    H, W = cam_new.height, cam_new.width
    nd = new.tree.nodes["D"]
    hit = nd.valid & np.isfinite(nd.z)
    proj = cam_old.project(new.positions["D"])
    dirs = cam_new.ray_directions()
    pdir = cam_old.project_direction(dirs)
    x = np.where(hit, proj[..., 0], pdir[..., 0])
    y = np.where(hit, proj[..., 1], pdir[..., 1])
    inb = np.isfinite(x) & np.isfinite(y) & (x >= 0) & (x < W) & (y >= 0) & (y < H)
    xi = np.clip(np.floor(np.nan_to_num(x)).astype(int), 0, W - 1)
    yi = np.clip(np.floor(np.nan_to_num(y)).astype(int), 0, H - 1)
    zo = old.tree.nodes["D"].z[yi, xi]
    vo = old.tree.nodes["D"].valid[yi, xi]
    seen = np.where(hit, np.abs(zo - proj[..., 2]) <= 0.01 * proj[..., 2], np.isinf(zo))
    ok = inb & vo & seen & nd.valid
    return np.stack([np.nan_to_num(x), np.nan_to_num(y)], -1).astype(np.float32), ok


def oracle_stages_class():
    import drjit as dr

    from dataclasses import replace

    from specwarp.client import packets
    from specwarp.client.diffuse_flow import diffuse_flow, warp_root
    from specwarp.client.pipeline import Stages
    from specwarp.client.types import NewNode

    class OracleStages(Stages):
        """The client's stages, each replaceable by the renderer's (``self.oracle``: a dict of
        Dr.Jit arrays set per warp; instrumented path only)."""

        oracle: dict = {}

        def root(self, ctx, opts, inp, method):
            m, o = ctx.m, self.oracle
            if "flow" in o:
                loc, valid = o["flow"]
            else:
                loc, valid = diffuse_flow(ctx, inp.cam_new, inp.nodes["D"], opts.fpi_iterations)
            if method == "naive":
                return NewNode(valid=valid, needed=m.Bool(valid) | True, loc=loc, P=None, inf=None, dir_in=None, rgb=None)
            rootw = warp_root(ctx, inp.cam_new, inp.nodes["D"], loc, valid, inp.materials(ctx))
            if "geometry" in o:
                P, n, ok = o["geometry"]["D"]
                ok = ok & rootw.valid & ~rootw.inf
                rootw.P = dr.select(ok, P, rootw.P)
                v = dr.normalize(rootw.P - inp.cam_new.eye)
                rootw.dir_in = dr.select(ok, v, rootw.dir_in)
                rootw.normal = dr.select(ok, n, rootw.normal)
            return rootw

        def child(self, ctx, opts, inp, p, parent, rootw, method, solver, sibling=None, parent_delta=False):
            nw = super().child(ctx, opts, inp, p, parent, rootw, method, solver, sibling, parent_delta)
            # (the fields as lazy reads of the node's packets, which are dropped: fields replaced below
            # must be what the later stages read)
            nw = replace(packets.unpack(ctx.m, ctx.n, nw), packets=None)
            o = self.oracle
            if "nodes" in o and p in o["nodes"]:
                if o["nodes"][p] is None:  # (below a child of the root: inside its subtree radiance)
                    nw.valid = nw.converged = ctx.m.Bool(False) & nw.needed
                    nw.rgb = ctx.m.Array3f(0.0)
                else:
                    rgb, ok = o["nodes"][p]
                    nw.valid = ok & nw.needed
                    nw.converged = nw.valid  # (the renderer's colour is verified: the fill keeps all of it)
                    nw.rgb = dr.select(nw.valid, rgb, 0.0)
                    nw.sub = nw.unsure = None  # (exact: no old subtree stands in for its children)
            if "geometry" in o and p in o["geometry"] and nw.normal is not None:
                P, n, ok = o["geometry"][p]
                ok = ok & nw.valid
                nw.P = dr.select(ok, P, nw.P)
                nw.normal = dr.select(ok, n, nw.normal)
            if "fresnel" in o and p in o["fresnel"]:
                nw.weight = o["fresnel"][p]
            return nw

    return OracleStages


def upload_oracles(m, names, old, new, cam_old, cam_new):
    import drjit as dr

    def f1(a):
        return m.Float(np.asarray(a, np.float32).reshape(-1))

    def f3(a):
        a = np.asarray(a, np.float32)
        return m.Array3f(*(f1(a[..., c]) for c in range(3)))

    def b1(a):
        return m.Bool(np.asarray(a, bool).reshape(-1))

    o = {}
    if "flow" in names:
        loc, ok = exact_flow(old, new, cam_old, cam_new)
        o["flow"] = (m.Array2f(f1(loc[..., 0]), f1(loc[..., 1])), b1(ok))
    if "geometry" in names:
        o["geometry"] = {}
        for p, nd in new.tree.nodes.items():
            if p in new.tree.material and new.tree.children(p):
                ok = nd.valid & np.isfinite(nd.z)
                o["geometry"][p] = (f3(new.positions[p]), dr.normalize(f3(new.normals[p]) + m.Array3f(0.0, 0.0, 1e-30)), b1(ok))
    if "fresnel" in names:
        o["fresnel"] = {p: f3(w) for p, w in new.weights.items()}
    if "nodes" in names:
        # a child of the root takes the renderer's whole subtree radiance I(p) = rgb(p) + Σ_c w_c·I(c)
        # (the new view's composite below it), and the nodes below it contribute nothing: their
        # geometry and needed pixels would otherwise come from ours' warp of their parent, so that a
        # parent ours did not find would drop its subtree (depth 2 on glass: the oracle 8 dB below ours)
        t = new.tree

        def subtree(p):
            nd = t.nodes[p]
            rad = np.where(nd.valid[..., None], nd.rgb, 0.0).astype(np.float32)
            for c in t.children(p):
                if c in t.nodes:
                    rad = rad + new.weights[c] * subtree(c)
            return rad

        o["nodes"] = {p: ((f3(subtree(p)), b1(nd.valid)) if len(p) == 1 else None)
                      for p, nd in t.nodes.items() if p != "D"}
    return o


# ------------------------------------------------------------------ metrics
def object_masks(new):
    """{object label: (H/2, W/2) bool}: 2×2 blocks whose ground-truth root is specular (has an R or
    T child), per root material; plus "spec" (all of them) and "all" (the whole image)."""
    spec = new.tree.root_specular_mask()
    mat = new.tree.material["D"]
    out = {"spec": box2_mask(spec)}
    for i in np.unique(mat[spec]):
        mt = new.tree.materials[int(i)]
        label = f"{mt.kind} #{int(i)}" + (f" ({mt.name})" if mt.name and mt.name != "bsdf" else "")
        out[label] = box2_mask(spec & (mat == i))
    out["all"] = None
    return out


# ------------------------------------------------------------------ main
def run(scene_names, motions, oracles, size, depth_of, solver="gn", verbose=True, before=None):
    import specwarp  # noqa: F401
    from specwarp import backend

    backend.init()
    from specwarp.client import Warper
    from specwarp.roundtrip import render

    w, h = size
    stages = oracle_stages_class()()
    warper = Warper(w, h, frozen=False, stages=stages, **(before or {}))
    # the oracle rows run with the rigid-subtree rule off (``Warper(agree_px=0)``): it replaces
    # the recomposed nodes by the naive warp's value, and so would hide them
    plain = Warper(w, h, frozen=False, stages=stages, **{**(before or {}), "agree_px": 0.0})
    m = warper.m
    rows = []
    for name in scene_names:
        sc = custom_scene(name)
        cam = sc.default_camera(w, h)
        for depth in depth_of(name):
            old = render(sc, cam, depth=depth)
            prep = warper.prepare(old.tree)
            prep_n = None
            for motion in motions:
                cam2 = move(cam, sc.scale, motion)
                new = render(sc, cam2, depth=depth)
                ref = box2(new.composite)
                masks = object_masks(new)
                res = {}

                def score(label, img):
                    f = box2(img)
                    res[label] = {k: (psnr(ref, f, mk) if mk is None or mk.any() else None) for k, mk in masks.items()}

                stages.oracle = {}
                t0 = time.perf_counter()
                score("naive", warper.warp(prep, cam2, method="naive").image)
                score("ours", warper.warp(prep, cam2, method="ours", solver=solver).image)
                # (the oracle rows: ``plain``, the rigid-subtree rule off)
                if warper.options.agree_px > 0:
                    score("ours-keep", plain.warp(prep, cam2, method="ours", solver=solver).image)
                for o in oracles:
                    names = ("flow", "geometry", "fresnel", "nodes") if o == "all" else (o,)
                    if o == "normals":
                        if prep_n is None:
                            internal = {p: old.normals[p] for p in old.tree.paths if old.tree.children(p)}
                            prep_n = plain.prepare(old.tree, normals=internal)
                        stages.oracle = {}
                        score("+normals", plain.warp(prep_n, cam2, method="ours", solver=solver).image)
                        continue
                    stages.oracle = upload_oracles(m, names, old, new, cam, cam2)
                    score("+" + o, plain.warp(prep, cam2, method="ours", solver=solver).image)
                    if o == "flow":
                        score("naive+flow", plain.warp(prep, cam2, method="naive").image)
                stages.oracle = {}
                row = {"scene": name, "depth": depth, "motion": motion, "psnr": res, "seconds": time.perf_counter() - t0}
                rows.append(row)
                if verbose:
                    s = res
                    print(f"{name} d{depth} {motion}: " + "  ".join(
                        f"{k} {s[k]['spec']:.2f}" for k in s if s[k]['spec'] is not None), flush=True)
    return rows


def markdown(rows, oracles) -> str:
    keep = any("ours-keep" in r["psnr"] for r in rows)
    cols = ["naive", "ours"] + (["ours-keep"] if keep else []) + ["+" + o for o in oracles] \
        + (["naive+flow"] if "flow" in oracles else [])
    out = ["| scene | depth | motion | object | " + " | ".join(cols) + " |", "|---|---:|---|---|" + "---:|" * len(cols)]
    for r in rows:
        objs = list(r["psnr"]["ours"].keys())
        for ob in objs:
            vals = [r["psnr"].get(c, {}).get(ob) for c in cols]
            if vals[1] is None:
                continue
            label = "**specular pixels**" if ob == "spec" else ("whole image" if ob == "all" else ob)
            out.append(f"| {r['scene']} | {r['depth']} | {r['motion']} | {label} | "
                       + " | ".join("–" if v is None else f"{v:.2f}" for v in vals) + " |")
    return "\n".join(out)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--size", default="320x180")
    ap.add_argument("--scenes", default="chrome-sphere,au-torus,glass-sphere,spheres-sky,showcase")
    ap.add_argument("--motions", default=",".join(MOTIONS))
    ap.add_argument("--oracles", default=",".join(ORACLES))
    ap.add_argument("--depths", default="1", help="tree depths, e.g. 1,2 (glass-sphere also at 2 by default)")
    ap.add_argument("--solver", default="gn")
    ap.add_argument("--before", action="store_true",
                    help="the client without issue 12's leaf fallback and rigid-subtree rule (Warper(fallback_deg=0.5, agree_px=0); the root's composite read of issue 12 stays)")
    ap.add_argument("--json")
    ap.add_argument("--markdown")
    a = ap.parse_args()
    w, h = map(int, a.size.split("x"))
    depths = [int(d) for d in a.depths.split(",")]
    oracles = [o for o in a.oracles.split(",") if o]
    for o in oracles:
        if o not in ORACLES:
            print(f"error: --oracles: unknown oracle {o!r} (expected {', '.join(ORACLES)})", file=sys.stderr)
            return 2

    before = {"fallback_deg": 0.5, "agree_px": 0.0} if a.before else None

    def depth_of(name):
        return sorted(set(depths) | ({2} if name == "glass-sphere" else set()))

    rows = run(a.scenes.split(","), a.motions.split(","), oracles, (w, h), depth_of, a.solver, before=before)
    md = markdown(rows, oracles)
    print(md)
    C.write_json(a.json, rows)
    C.write_text(a.markdown, md)
    return 0


if __name__ == "__main__":
    sys.exit(main())
