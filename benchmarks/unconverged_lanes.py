"""Why a reflected node's lanes do not converge (issue 12): classify the R lanes of one warp that end
with Δ ≥ ε against the renderer's tree of the new view.

For every lane of the root's R child (depth 1, the instrumented warp; the solver's inputs and
outputs are captured per lane), with the renderer's new-view R hit ``X``:

* ``inf``: the true reflected ray leaves to the environment;
* ``seen``: ``X`` is seen in the old R image (the nearest old R hit, exact positions, within 2 % of
  the ray length), with the distance of the solver's ``p*`` and of the parent's flow ``p_d`` from
  that old pixel, and the client's own Δ there (its ``ω`` and decoded positions);
* ``disoccluded``: ``X`` is finite and not seen in the old R image; ``direct``: of those, seen by
  the old camera directly (its root depth within 2 %).

Also: the share that ran into the iteration cap (the rest stopped on the damping limit or a
vanishing step), the share without any valid fetch, the angle between the client's ``ω`` and the
true ray (the normals the client reconstructs from depth), and the colour error (mean squared
display error, nearest old pixel, of the R node against the renderer's) of the best candidate
``p*`` (what ours reads), the parent's flow (naive's location) and, where ``X`` is seen, the
true old pixel.

    PYTHONPATH=src python benchmarks/unconverged_lanes.py [--size 320x180] [--cases gold-torus:sideways:0.1,...]
"""
from __future__ import annotations

import argparse
import sys
import tempfile

import numpy as np

import _common as C  # noqa: F401  (first: puts src/ on sys.path)

CASES = "gold-torus:sideways:0.1,gold-torus:sideways:0.03,silver-torus:sideways:0.1,silver-torus:sideways:0.03"


def _scene(name: str, tmp: str):
    """A built-in or shipped scene by name, else one of ``unseen_scenes.py``'s (either set)."""
    from specwarp.errors import SceneError
    from specwarp.server import load_scene

    try:
        return load_scene(name)
    except SceneError:
        import unseen_scenes

        sets = unseen_scenes.scenes(tmp, "all")
        if name not in sets:
            raise
        return sets[name]


def _capture():
    """Wrap ``specular_flow._solve`` to keep each R solve's lanes on the host."""
    import drjit as dr

    import specwarp.client.specular_flow as SF

    cap, orig = [], SF._solve

    def solve(ctx, cam_old, old, event, ln, omega, act, *a):
        p, e, it = orig(ctx, cam_old, old, event, ln, omega, act, *a)
        if event == "R":
            dr.eval(p, e, it)
            h = lambda v: np.asarray(v.numpy())  # noqa: E731
            cap.append(dict(idx=h(ln.idx), act=h(act).astype(bool), w=np.stack([h(c) for c in ln.w], -1),
                            om=np.stack([h(c) for c in omega], -1), p=np.stack([h(p.x), h(p.y)], -1),
                            pd=np.stack([h(ln.p_d.x), h(ln.p_d.y)], -1), e=h(e), it=h(it)))
        return p, e, it

    SF._solve = solve
    return cap


def _angle(a, b):
    c = np.sum(a * b, -1) / (np.linalg.norm(a, axis=-1) * np.linalg.norm(b, axis=-1) + 1e-30)
    return np.degrees(np.arccos(np.clip(c, -1.0, 1.0)))


def classify(sc, W: int, H: int, motion: str, mag: float, cap: list) -> dict:
    from scipy.spatial import cKDTree

    from specwarp.client import Warper
    from specwarp.poses import motions as MO
    from specwarp.server import render

    cam = sc.default_camera(W, H)
    old = render(sc, cam, depth=1)
    cam2 = MO.make(motion, sc, mag, width=W, height=H)[-1]
    new = render(sc, cam2, depth=1)
    warper = Warper(W, H, frozen=False)
    prep = warper.prepare(old.tree)
    cap.clear()
    warper.warp(prep, cam2)
    c = cap[0]
    a = c["act"]
    idx, e, it, p, pd, w, om = (c[k][a] for k in ("idx", "e", "it", "p", "pd", "w", "om"))
    conv = e < warper.options.eps_deg
    o_r, n_r = old.tree.nodes["R"], new.tree.nodes["R"]
    z_t = n_r.z.reshape(-1)[idx]
    fin = n_r.valid.reshape(-1)[idx] & np.isfinite(z_t)
    X = new.positions["R"].reshape(-1, 3)[idx]
    ok_old = (o_r.valid & np.isfinite(o_r.z)).reshape(-1)
    old_idx = np.where(ok_old)[0]
    dist, k = cKDTree(old.positions["R"].reshape(-1, 3)[old_idx]).query(X)
    q = old_idx[k]
    seen = fin & (dist < 0.02 * np.maximum(z_t, 1e-6))
    qxy = np.stack([q % W + 0.5, q // W + 0.5], -1)
    # the client's decoded old R positions: its own Δ at the true old pixel
    from specwarp.client.decode import full_node  # (a leaf's P: in its packets only)

    P_c = np.stack([np.asarray(c_.numpy()) for c_ in full_node(warper.ctx, prep.mats, prep.nodes, "R").P], -1)
    e_q = _angle(P_c[q] - w, om)
    om_err = np.where(fin, _angle(om, X - new.positions["D"].reshape(-1, 3)[idx]), np.nan)
    # seen directly by the old camera
    pr = cam.project(np.where(fin[:, None], X, 0.0))
    xi = np.clip(np.floor(np.nan_to_num(pr[..., 0])).astype(int), 0, W - 1)
    yi = np.clip(np.floor(np.nan_to_num(pr[..., 1])).astype(int), 0, H - 1)
    z_d = old.tree.nodes["D"].z.reshape(-1)[yi * W + xi]
    direct = fin & (np.abs(z_d - pr[..., 2]) <= 0.02 * pr[..., 2])
    # colour errors of the R node (display values)
    gt = n_r.rgb.reshape(-1, 3)[idx]
    rgb = o_r.rgb.reshape(-1, 3)

    def at(xy):
        return rgb[np.clip(xy[:, 1].astype(int), 0, H - 1) * W + np.clip(xy[:, 0].astype(int), 0, W - 1)]

    def mse(v):
        f = lambda x: np.clip(x, 0, 1) ** (1 / 2.2)  # noqa: E731
        return np.mean((f(v) - f(gt)) ** 2, -1)

    err = {"best candidate": mse(at(p)), "parent flow": mse(at(pd)), "true old pixel": mse(rgb[q])}
    nc = ~conv
    groups = {"converged": conv, "not converged": nc, "· inf": nc & ~fin, "· seen": nc & seen,
              "· disoccluded": nc & fin & ~seen}
    rows = {}
    for g, m in groups.items():
        n = int(m.sum())
        r = {"lanes": n, "share": n / max(len(e), 1)}
        if n:
            r.update(iter_cap=float(np.mean(it[m] >= warper.options.iterations("gn"))),
                     omega_err_med=float(np.nanmedian(om_err[m])) if fin[m].any() else None,
                     no_valid_fetch=float(np.mean(e[m] >= 1e8)), delta_med=float(np.median(e[m])),
                     **{f"mse {k}": float(v[m].mean()) for k, v in err.items() if k != "true old pixel"})
            if (m & seen).any():  # (the true old pixel only where the old R image sees X)
                r["mse true old pixel (seen)"] = float(err["true old pixel"][m & seen].mean())
            if g in ("· seen", "converged"):
                ms = m & seen
                r.update(px_from_true=float(np.median(np.linalg.norm(p[ms] - qxy[ms], axis=-1))) if ms.any() else None,
                         pd_from_true=float(np.median(np.linalg.norm(pd[ms] - qxy[ms], axis=-1))) if ms.any() else None,
                         delta_at_true_med=float(np.median(e_q[ms])) if ms.any() else None,
                         delta_at_true_lower=float(np.mean(e_q[ms] < e[ms])) if ms.any() else None)
            if g == "· disoccluded":
                r["direct"] = float(np.mean(direct[m]))
        rows[g] = r
    return rows


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--size", default="320x180")
    ap.add_argument("--cases", default=CASES)
    ap.add_argument("--json")
    a = ap.parse_args()
    W, H = map(int, a.size.split("x"))
    from specwarp import backend

    backend.init()
    cap = _capture()
    out = []
    with tempfile.TemporaryDirectory(prefix="specwarp_lanes_") as tmp:
        for case in a.cases.split(","):
            name, motion, mag = case.split(":")
            rows = classify(_scene(name, tmp), W, H, motion, float(mag), cap)
            out.append({"case": case, "rows": rows})
            print(f"\n{case} ({W}×{H})")
            for g, r in rows.items():
                print(f"  {g:15s} " + ", ".join(f"{k} {v:.3f}" if isinstance(v, float) else f"{k} {v}" for k, v in r.items()))
    C.write_json(a.json, out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
