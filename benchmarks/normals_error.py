"""Issue 12: the angular error of the client's reconstructed normals (stage 2) against the
renderer's exact shading normals, per internal node and by distance to the silhouette.

For each scene (depth 2): the root ``D`` and its refracted child ``T`` (where the tree has them),
over the pixels of non-diffuse material, binned by the Chebyshev distance (px) to the nearest pixel
that is not of the same material (1: touching the silhouette or a depth edge between objects):

* ``client``: the decode's normals (``Warper.prepare``; central differences on the root, the
  paper's estimator on children; on a root pixel that places a refracted internal child, the quadric
  fit of ``normals_fit``);
* ``blur``: the root's central differences and Gaussian alone (``reconstruct_normals()``, the
  decode's before the quadric fit);
* ``paper``: the paper's estimator on the same root (one-sided differences, Gaussian mean;
  ``reconstruct_normals(central=False, linear=False)``; a child's ``client`` estimate is that one);
* ``linear fit``: the root's central differences with the Gaussian as a local-linear fit per axis
  (``reconstruct_normals(linear=True)``: measured, not the decode's);
* ``exact parent``: the node's normals when its parent's normals are the renderer's (the T node's
  positions then are exact: what its own reconstruction costs);
* ``blurred parent``: the node's normals when its parent's are the ``blur`` ones (the decode's
  before the quadric fit).

Scenes: those of ``unseen_scenes.py`` or ``specwarp.evaluation.custom_scenes.custom_scene`` (its
two, or a built-in).

    PYTHONPATH=src python benchmarks/normals_error.py [--size 320x180] [--scenes small-glass,glass-sphere]
"""
from __future__ import annotations

import argparse
import sys
import tempfile

import numpy as np

import _common as C  # first: puts src/ on sys.path

BINS = ((1, 1), (2, 2), (3, 3), (4, 5), (6, 99))


def _host3(a, h, w):
    return np.stack([np.asarray(a[c].numpy()) for c in range(3)], -1).reshape(h, w, 3)


def _distance(same: np.ndarray) -> np.ndarray:
    """Chebyshev distance (px) of each ``same`` pixel to the nearest pixel that is not (1: touches)."""
    d = np.full(same.shape, 99, int)
    cur = same.copy()
    for k in range(1, 12):
        p = np.pad(cur, 1)
        er = np.ones_like(cur)
        for dy in range(3):
            for dx in range(3):
                er &= p[dy:dy + cur.shape[0], dx:dx + cur.shape[1]]
        d[cur & ~er & (d == 99)] = k
        cur = er & cur
    return d


def _angles(n, exact, din):
    ex = exact * np.where(np.sum(exact * din, -1, keepdims=True) > 0, -1.0, 1.0)
    return np.degrees(np.arccos(np.clip(np.sum(n * ex, -1), -1.0, 1.0)))


def run(names, width, height):
    from specwarp.client import Warper
    from specwarp.client.normals import reconstruct_normals
    from specwarp.evaluation.custom_scenes import custom_scene
    from specwarp.server import render
    from unseen_scenes import scenes

    rows = []
    with tempfile.TemporaryDirectory(prefix="specwarp_normals_") as tmp:
        extra = scenes(tmp)
        for name in names:
            sc = extra[name] if name in extra else custom_scene(name)
            old = render(sc, sc.default_camera(width, height), depth=2)
            wp = Warper(width, height)
            prep = wp.prepare(old.tree)
            given = wp.prepare(old.tree, normals={"D": old.normals["D"]})
            blur = _host3(reconstruct_normals(wp.ctx, prep.nodes["D"], central=True, linear=False), height, width)
            blurred = wp.prepare(old.tree, normals={"D": blur.astype(np.float32)})
            for p in ("D", "T"):
                if p not in prep.nodes or not old.tree.children(p) or p not in old.tree.material:
                    continue
                nd = prep.nodes[p]
                mat = old.tree.material[p]
                valid = old.tree.nodes[p].valid & np.isfinite(old.tree.nodes[p].z)
                spec = valid & np.isin(mat, [i for i, m in enumerate(old.tree.materials) if m.kind != "diffuse"])
                dist = np.full(spec.shape, 99)
                for i in np.unique(mat[spec]):
                    s = valid & (mat == i)
                    dist = np.where(s, _distance(s), dist)
                din = _host3(nd.dir_in, height, width)
                if not spec.any():
                    continue
                est = {"client": _host3(nd.normal, height, width)}
                if p == "D":  # (a child's client estimate is the paper's)
                    est["blur"] = blur
                    est["paper"] = _host3(reconstruct_normals(wp.ctx, nd, central=False, linear=False), height, width)
                    est["linear fit"] = _host3(reconstruct_normals(wp.ctx, nd, central=True, linear=True), height, width)
                else:
                    est["exact parent"] = _host3(given.nodes[p].normal, height, width)
                    est["blurred parent"] = _host3(blurred.nodes[p].normal, height, width)
                for k, n in est.items():
                    a = _angles(n, old.normals[p], din)
                    row = {"scene": name, "node": p, "estimate": k, "pixels": int(spec.sum()), "mean": float(a[spec].mean()),
                           "bins": [float(a[spec & (dist >= lo) & (dist <= hi)].mean()) for lo, hi in BINS]}
                    rows.append(row)
                    print(f"| {name} | {p} | {k} | {row['pixels']} | {row['mean']:.2f} | "
                          + " | ".join(f"{v:.2f}" for v in row["bins"]) + " |", flush=True)
    return rows


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--size", default="320x180")
    ap.add_argument("--scenes", default="small-glass,glass-sphere,glass-torus-room,mixed,glass-torus,spheres-sky,au-torus,"
                                        "silver-torus")
    ap.add_argument("--json")
    a = ap.parse_args()
    w, h = map(int, a.size.split("x"))
    print("| scene | node | estimate | pixels | mean (°) | 1 px | 2 px | 3 px | 4–5 px | ≥ 6 px |\n"
          "|---|---|---|---:|---:|---:|---:|---:|---:|---:|")
    C.write_json(a.json, run(a.scenes.split(","), w, h))
    return 0


if __name__ == "__main__":
    sys.exit(main())
