"""The client against ground truth: the server's render of the new view (issue 3, "Must show").

320×180, a sideways move of 3% of ``Scene.scale`` plus a 2° turn. PSNR over the specular pixels
(the ground-truth root has R or T) and over the whole image.
"""
from __future__ import annotations

import numpy as np
import pytest

import specwarp  # noqa: F401

from client_scenes import DEPTH, SCENES, moved, psnr

pytestmark = pytest.mark.slow  # renders four scenes twice at 320x180: ~12 s

W, H = 320, 180


@pytest.fixture(scope="session")
def renders(backend_name):
    from specwarp.server import load_scene, render

    out = {}
    for name in SCENES:
        sc = load_scene(name)
        cam = sc.default_camera(W, H)
        cam2 = moved(cam, sc.scale)
        d = DEPTH.get(name, 1)
        out[name] = (render(sc, cam, depth=d), render(sc, cam2, depth=d), cam2)
    return out


@pytest.fixture(scope="session")
def warper(backend_name):
    from specwarp.client import Warper

    return Warper(W, H)


@pytest.fixture(scope="session")
def table(renders, warper):
    rows = {}
    for name, (old, new, cam2) in renders.items():
        prep = warper.prepare(old.tree)
        spec = new.tree.root_specular_mask()
        row = {}
        for method in ("ours", "naive", "diffuse", "none"):
            img = warper.warp(prep, cam2, method=method, solver="gn").image
            assert np.isfinite(img).all()
            row[method] = (psnr(new.composite, img, spec), psnr(new.composite, img))
        rows[name] = row
    return rows


@pytest.mark.parametrize("name", SCENES)
def test_ours_beats_baselines_on_specular_pixels(table, name):
    row = table[name]
    ours_s, ours_all = row["ours"]
    assert ours_s >= row["naive"][0] + 3.0, row
    assert ours_s >= row["diffuse"][0] + 3.0, row
    assert ours_all >= row["naive"][1], row


@pytest.mark.parametrize("solver", ["gn", "gd"])
def test_solvers_converge_on_chrome_sphere(renders, warper, solver):
    """Δ < 1° on ≥ 95% of the chrome-sphere pixels whose reflected point is visible in both views
    (its nearest old reflected point lies within 1.5× the old local sampling spacing)."""
    from scipy.spatial import cKDTree

    old, new, cam2 = renders["chrome-sphere"]
    res = warper.warp(warper.prepare(old.tree), cam2, solver=solver, return_flows=True)
    ro, rn = old.tree.nodes["R"], new.tree.nodes["R"]
    po = old.positions["R"][ro.valid & np.isfinite(ro.z)]
    kd = cKDTree(po)
    spacing = kd.query(po, k=2)[0][:, 1]
    sel = rn.valid & np.isfinite(rn.z)  # every new R pixel with a finite hit (res.nodes is empty without return_nodes)
    q = new.positions["R"][sel]
    dist, j = kd.query(q)
    visible = dist < 1.5 * spacing[j] + 1e-6
    delta = res.delta["R"][sel][visible]
    frac = float(np.mean(np.nan_to_num(delta, nan=180.0) < 1.0))
    print(f"{solver}: Δ<1° on {frac:.3f} of {visible.sum()} visible pixels, mean iterations {res.iterations['R']:.2f}")
    assert visible.sum() > 1000
    assert frac >= 0.95, frac


@pytest.fixture(scope="session")
def slab_depth2(backend_name):
    """glass-slab at depth 2 (RR, RT, TR, TT), 160×90: the old view, a sideways move, a rotation."""
    from specwarp.server import load_scene, render

    sc = load_scene("glass-slab")
    cam = sc.default_camera(160, 90)
    rot = moved(cam, sc.scale, frac=0.0, turn_deg=2.0)
    mov = moved(cam, sc.scale)
    return render(sc, cam, depth=2), render(sc, mov, depth=2), mov, render(sc, rot, depth=2), rot


def test_depth2_tree_warps_every_node(slab_depth2):
    """Deeper nodes warp by the same rule from their warped parent: under a pure rotation every
    node's flow is the root's (closed form: project the new view's rays into the old camera); under
    a move, ours stays ahead of naive on the specular pixels."""
    from specwarp.client import Warper

    old, new, mov, newrot, rot = slab_depth2
    warper = Warper(160, 90)
    prep = warper.prepare(old.tree)
    res = warper.warp(prep, rot, return_flows=True)
    assert set(res.flows) == {"D", "R", "T", "RR", "RT", "TR", "TT"}
    d = rot.ray_directions()
    exp = old.tree.camera.project_direction(d)  # a rotation: every point moves with its ray
    for p in ("D", "T", "TT"):
        fl = res.flows[p]
        need = newrot.tree.nodes[p].valid
        ok = np.isfinite(fl[..., 0]) & need
        assert ok.sum() > 0.8 * need.sum(), (p, ok.sum(), need.sum())
        err = np.linalg.norm(fl - exp, axis=-1)[ok]
        assert np.percentile(err, 90) < 0.5, (p, np.percentile(err, 90))
    spec = new.tree.root_specular_mask()
    ours = psnr(new.composite, warper.warp(prep, mov).image, spec)
    naive = psnr(new.composite, warper.warp(prep, mov, method="naive").image, spec)
    assert ours > naive + 0.3, (ours, naive)
