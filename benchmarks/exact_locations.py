"""What a perfect resampling client could reach (issue 12, the error budget's ceiling for small
curved bodies): every specular leaf of the new view read, bilinearly, from the old view's image of
that leaf at the old location that saw the same point.

The oracle, per leaf of the renderer's tree of the new view (a depth-1 R, a depth-2 TT, TR, RR, RT):
the old pixel of the same root material whose leaf hit is nearest to the new hit (a k-d tree over the
old hit points; for an R leaf at infinity, the reflected direction instead), refined to a sub-pixel
location by the old hit image's local Jacobian (one Gauss–Newton step, at most a pixel), accepted where
the refined point lies within a pixel footprint of the new hit; its colour is the bilinear read of the
old leaf image over the taps of that material (as the client's fetch within a surface). The composite
is the renderer's with each found leaf's colour replaced (exact root colour, exact Fresnel weights,
exact internal nodes): so only the resampling of the old leaf images is left. ``oracle`` keeps the
renderer's colour where a leaf was not found (an upper bound); ``strict`` takes the naive warp's
pixel wherever any leaf was not found (what a client without the new view could do at best there).

    PYTHONPATH=src python benchmarks/exact_locations.py [--scenes small-glass,far-mirrors] [--size 320x180]
        [--depth 0] [--motions sideways:0.1,sideways:0.03] [--json out.json]

Needs scipy (its k-d tree; ``pip install -e '.[test]'``). ``--depth 0``: each scene at the depth
of its row in docs/evaluation.md (small-glass 2, others 1).
Scenes: those of ``benchmarks/unseen_scenes.py`` (both sets). Prints the PSNR (dB, display values,
unfiltered / 2×2 box filter) of naive, ours and both oracles over the specular pixels and per root
material (the objects).
"""
from __future__ import annotations

import argparse
import sys
import tempfile

import numpy as np

import _common as C  # first: puts src/ on sys.path
import unseen_scenes as U
from specwarp import metrics as M  # noqa: E402

DEPTH = {"small-glass": 2}


def _bilinear(img, ok, y, x):
    """The bilinear read of ``img`` at (y, x) (pixel-centre coordinates) over the taps where ``ok``
    (renormalised), and whether any tap counted."""
    H, W = ok.shape
    y0, x0 = np.floor(y).astype(int), np.floor(x).astype(int)
    fy, fx = y - y0, x - x0
    acc, wsum = np.zeros(y.shape + (3,)), np.zeros(y.shape)
    for dy, dx, wt in ((0, 0, (1 - fy) * (1 - fx)), (1, 0, fy * (1 - fx)), (0, 1, (1 - fy) * fx), (1, 1, fy * fx)):
        yy, xx = y0 + dy, x0 + dx
        inb = (yy >= 0) & (yy < H) & (xx >= 0) & (xx < W)
        yy, xx = np.clip(yy, 0, H - 1), np.clip(xx, 0, W - 1)
        wt = np.where(inb & ok[yy, xx], wt, 0.0)
        acc += wt[..., None] * img[yy, xx]
        wsum += wt
    return acc / np.maximum(wsum, 1e-9)[..., None], wsum > 0


def _reflected(res, cam):
    """The reflected direction at every root pixel of a render (for R leaves at infinity)."""
    v = res.positions["D"] - np.asarray(cam.eye, np.float64)[None, None, :]
    v = v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-12)
    n = res.normals["D"]
    return v - 2.0 * np.sum(v * n, axis=-1, keepdims=True) * n


def _match(Xo, Xn, so, sn, rgb):
    """New pixels ``sn`` matched to the old hits ``Xo`` on ``so``: (rows, cols, colour) where found."""
    from scipy.spatial import cKDTree

    H, W = so.shape
    ys, xs = np.nonzero(so)
    yn, xn = np.nonzero(sn)
    _, idx = cKDTree(Xo[so]).query(Xn[sn])
    qy, qx = ys[idx], xs[idx]

    def diff(dy, dx):  # central differences on the same material, else one-sided
        y1, x1 = np.clip(qy + dy, 0, H - 1), np.clip(qx + dx, 0, W - 1)
        y2, x2 = np.clip(qy - dy, 0, H - 1), np.clip(qx - dx, 0, W - 1)
        g1, g2 = so[y1, x1], so[y2, x2]
        d1, d2 = Xo[y1, x1] - Xo[qy, qx], Xo[qy, qx] - Xo[y2, x2]
        return np.where((g1 & g2)[:, None], 0.5 * (d1 + d2), np.where(g1[:, None], d1, d2)), g1 | g2

    (jx, gx), (jy, gy) = diff(0, 1), diff(1, 0)
    J = np.stack([jx, jy], -1)
    r = Xn[sn] - Xo[qy, qx]
    JtJ = np.einsum("nki,nkj->nij", J, J) + 1e-12 * np.eye(2)
    step = np.clip(np.linalg.solve(JtJ, np.einsum("nki,nk->ni", J, r)[..., None])[..., 0], -1.0, 1.0)
    rest = np.linalg.norm(r - np.einsum("nkj,nj->nk", J, step), axis=1)
    foot = np.maximum(np.linalg.norm(jx, axis=1), np.linalg.norm(jy, axis=1))
    val, ok = _bilinear(rgb, so, qy + step[:, 1], qx + step[:, 0])
    good = ok & gx & gy & (rest < foot)
    return yn[good], xn[good], val[good]


def oracle(old, new, cams):
    """(oracle image, strict mask: every leaf of the pixel found, {leaf: (pixels, found)})."""
    to, tn = old.tree, new.tree
    H, W = tn.nodes["D"].valid.shape
    out = new.composite.astype(np.float64).copy()
    mo, mn = to.material["D"], tn.material["D"]
    every, stats = np.ones((H, W), bool), {}
    for p in (q for q in tn.paths if q != "D" and not tn.children(q)):
        no, nn = to.nodes[p], tn.nodes[p]
        wl = np.ones(out.shape)
        for k in range(1, len(p) + 1):
            wl = wl * new.weights[p[:k]]
        found, want = np.zeros((H, W), bool), nn.valid.copy()
        for inf in (False, True):
            if inf and p != "R":  # (a deeper leaf at infinity keeps the renderer's colour)
                want &= ~np.isinf(nn.z)
                continue
            oko = no.valid & (np.isinf(no.z) == inf)
            okn = nn.valid & (np.isinf(nn.z) == inf)
            Xo, Xn = (_reflected(old, cams[0]), _reflected(new, cams[1])) if inf else (old.positions[p], new.positions[p])
            for mat in np.unique(mn[okn]):
                so, sn = oko & (mo == mat), okn & (mn == mat)
                if so.any():
                    yy, xx, val = _match(Xo.astype(np.float64), Xn.astype(np.float64), so, sn, no.rgb.astype(np.float64))
                    out[yy, xx] += wl[yy, xx] * (val - nn.rgb[yy, xx])
                    found[yy, xx] = True
        every &= found | ~want
        stats[p] = (int(want.sum()), int(found.sum()))
    return out.astype(np.float32), every, stats


def run(names, size, depth, motions):
    from specwarp import backend

    backend.init()
    from specwarp.client import Warper
    from specwarp.poses import motions as MO
    from specwarp.server import render

    w, h = size
    rows = []
    with tempfile.TemporaryDirectory(prefix="specwarp_exact_") as tmp:
        scenes = U.scenes(tmp, "all")
        for name in names:
            sc = scenes[name]
            d = depth or DEPTH.get(name, 1)
            cam = sc.default_camera(w, h)
            old = render(sc, cam, depth=d)
            warper = Warper(w, h)
            prep = warper.prepare(old.tree)
            for mo in motions:
                motion, mag = mo.split(":")
                cam2 = MO.make(motion, sc, float(mag), width=w, height=h)[-1]
                new = render(sc, cam2, depth=d)
                ref, spec, mat = new.composite, new.tree.root_specular_mask(), new.tree.material["D"]
                naive = warper.warp(prep, cam2, method="naive").image
                orc, every, stats = oracle(old, new, (cam, cam2))
                imgs = {"naive": naive, "ours": warper.warp(prep, cam2).image, "oracle": orc,
                        "strict": np.where(every[..., None], orc, naive)}
                masks = {"specular": spec, **{f"material {int(i)}": spec & (mat == i) for i in np.unique(mat[spec])}}
                for label, mk in masks.items():
                    row = {"scene": name, "depth": d, "motion": mo, "size": f"{w}x{h}", "pixels": label, "n": int(mk.sum()),
                           "found": stats, **{k: (M.psnr(ref, im, mk), M.psnr_box2(ref, im, mk)) for k, im in imgs.items()}}
                    rows.append(row)
                    print(f"| {name} | {d} | {mo} | {label} ({row['n']} px) | "
                          + " | ".join(f"{row[k][0]:.2f} / {row[k][1]:.2f}" for k in imgs) + " |", flush=True)
    return rows


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenes", default="small-glass,far-mirrors")
    ap.add_argument("--size", default="320x180")
    ap.add_argument("--depth", type=int, default=0)
    ap.add_argument("--motions", default="sideways:0.1,sideways:0.03")
    ap.add_argument("--json")
    a = ap.parse_args()
    try:
        import scipy.spatial  # noqa: F401  (the matching's k-d tree)
    except ImportError:
        print("error: benchmarks/exact_locations.py needs scipy: pip install -e '.[test]'", file=sys.stderr)
        return 2
    w, h = map(int, a.size.split("x"))
    print("| scene | depth | motion | pixels | naive | ours | oracle | strict |\n|---|---:|---|---|---:|---:|---:|---:|")
    C.write_json(a.json, run(a.scenes.split(","), (w, h), a.depth, a.motions.split(",")))
    return 0


if __name__ == "__main__":
    sys.exit(main())
