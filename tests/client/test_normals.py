"""Stage 2 against ground truth: the root's reconstructed normals on small curved bodies (two balls
about 22 px across, a chrome and a glass one) against the renderer's exact shading normals.

The root's estimator (``normals.reconstruct_normals``: central differences where both neighbours
are on the surface, then the 7×7 Gaussian) against the paper's (one-sided differences to the
neighbour with the smaller step): the one-sided difference is the normal of the chord to the
neighbour, half a pixel off, 2–3° on a ball this small. (At the silhouette the Gaussian's window is
cut and leans towards the ball's centre: the larger rim error.)
"""
from __future__ import annotations

import numpy as np
import pytest

import specwarp  # noqa: F401

W, H = 160, 96


def _scene():
    from specwarp.server import scene_from_dict
    from specwarp.server.scenes import blocks as B

    d = {"type": "scene", "sky": {"type": "constant", "radiance": {"type": "rgb", "value": [0.6, 0.7, 0.9]}}}
    d["floor"] = B.plane([0, 0, 0], "+y", [6, 6], B.diffuse(B.checker([0.8, 0.8, 0.75], [0.2, 0.25, 0.35], 24)))
    d["chrome"] = B.sphere([-0.6, 0.35, 0.0], 0.35, {"type": "conductor", "material": "Ag"})
    d["glass"] = B.sphere([0.6, 0.35, 0.2], 0.35, {"type": "dielectric", "int_ior": 1.5, "ext_ior": 1.0})
    d.update(B.lights([2.0, 4.5, 3.0], [20.0, 19.0, 17.0]))
    return scene_from_dict(d, name="small-balls", camera={"eye": [0.0, 1.5, 4.0], "target": [0.0, 0.4, 0.0], "fov_y_deg": 40.0},
                           scale=4.0, ambient=(0.2, 0.21, 0.25))


@pytest.fixture(scope="module")
def small_balls(backend_name):
    from specwarp.client import Warper
    from specwarp.server import render

    sc = _scene()
    res = render(sc, sc.default_camera(W, H), depth=1)
    wp = Warper(W, H)
    return res, wp, wp.prepare(res.tree)


def _angles(a, b):
    return np.degrees(np.arccos(np.clip(np.sum(a * b, -1), -1.0, 1.0)))


def _host3(a):
    return np.stack([np.asarray(a[c].numpy()) for c in range(3)], -1).reshape(H, W, 3)


def test_root_normals_of_small_balls_match_the_renderer(small_balls):
    """Mean angle to the renderer's normals over the balls' pixels (about 830) ≤ 3° (measured
    2.53°; the paper's estimator 7.52°), away from the silhouette ≤ 1° (0.66°; paper's 5.29°), on
    the pixels touching it ≤ 11° (9.50°; paper's 15.84°); the paper's estimator on the same node at
    least twice as far off (so the test can fail)."""
    from specwarp.client.normals import reconstruct_normals

    res, wp, prep = small_balls
    nd = prep.nodes["D"]
    mat = res.tree.material["D"]
    valid = res.tree.nodes["D"].valid & np.isfinite(res.tree.nodes["D"].z)
    kinds = [m.kind for m in res.tree.materials]
    balls = valid & np.isin(mat, [i for i, k in enumerate(kinds) if k != "diffuse"])
    assert balls.sum() > 400
    same = np.pad(balls, 1)
    inner = np.ones_like(balls)
    for dy in range(3):
        for dx in range(3):
            inner &= same[dy:dy + H, dx:dx + W] & (np.pad(mat, 1, constant_values=-1)[dy:dy + H, dx:dx + W] == mat)
    rim = balls & ~inner
    din = _host3(nd.dir_in)
    exact = res.normals["D"] * np.where(np.sum(res.normals["D"] * din, -1, keepdims=True) > 0, -1.0, 1.0)
    ours = _angles(_host3(nd.normal), exact)
    paper = _angles(_host3(reconstruct_normals(wp.ctx, nd, central=False, linear=False)), exact)
    assert np.isfinite(ours[balls]).all()
    assert ours[balls].mean() <= 3.0
    assert ours[balls & ~rim].mean() <= 1.0
    assert ours[rim].mean() <= 11.0
    assert paper[balls].mean() >= 2.0 * ours[balls].mean()


@pytest.mark.parametrize("motion,mag", [("sideways", 0.1)])
def test_small_balls_at_depth_2_not_worse_than_naive(backend_name, motion, mag):
    """The same two balls at tree depth 2 (the glass ball's T node refracts twice), 10 % sideways:
    ours ≥ naive − 0.1 dB on the specular pixels after the 2×2 filter (measured +0.59 with the root's
    quadric fit, +0.52 before it; −1.60 before the root's central differences and the refracted-node
    hole rule). The root's normals place the T node, whose normals refract its children; where the
    T solve finds nothing, its old subtree through the root's flow shares the pixel with the fill
    (docs/client.md). Not yet met on this scene, with the fit:
    3 % sideways −0.12 (before it −0.16), 3 % + 2° −0.10, the head motion −0.29 (before −0.25)."""
    from specwarp import metrics as M
    from specwarp.client import Warper
    from specwarp.poses import motions as MO
    from specwarp.server import render

    sc = _scene()
    old = render(sc, sc.default_camera(W, H), depth=2)
    wp = Warper(W, H)
    prep = wp.prepare(old.tree)
    cam2 = MO.make(motion, sc, mag, width=W, height=H)[-1]
    new = render(sc, cam2, depth=2)
    ref, spec = new.composite, new.tree.root_specular_mask()
    gain = M.psnr_box2(ref, wp.warp(prep, cam2).image, spec) - M.psnr_box2(ref, wp.warp(prep, cam2, method="naive").image, spec)
    assert gain >= -0.1, (motion, gain)


def test_refracted_node_normals_of_a_small_glass_ball_match_the_renderer(backend_name):
    """Depth 2: the root's normals on the glass ball (about 22 px across), refined by the quadric
    fit (``normals_fit``: on the pixels that place a refracted internal child), and its T node's
    normals, formed from the T positions those normals place, against the renderer's exact shading
    normals. Root: mean ≤ 0.3° (measured 0.08°; 2.4° blurred, without the fit), on the pixels
    touching the silhouette ≤ 1° (0.20°; 9.3°); T node: mean ≤ 5° (measured 2.7°). The T node
    placed by the blurred root normals (given to ``prepare``) is measured too, so that the test can
    fail: ≥ 3× the fit's (measured 23.4°)."""
    from specwarp.client import Warper
    from specwarp.client.normals import reconstruct_normals
    from specwarp.server import render

    sc = _scene()
    res = render(sc, sc.default_camera(W, H), depth=2)
    wp = Warper(W, H)
    prep = wp.prepare(res.tree)
    kinds = [m.kind for m in res.tree.materials]
    glass = [i for i, k in enumerate(kinds) if k == "dielectric"]
    assert len(glass) == 1
    ex = {}
    for p in ("D", "T"):
        din = _host3(prep.nodes[p].dir_in)
        ex[p] = res.normals[p] * np.where(np.sum(res.normals[p] * din, -1, keepdims=True) > 0, -1.0, 1.0)
    nd = res.tree.nodes["D"]
    ball = nd.valid & np.isfinite(nd.z) & (res.tree.material["D"] == glass[0])
    assert ball.sum() > 300
    same = np.pad(ball, 1)
    inner = np.ones_like(ball)
    for dy in range(3):
        for dx in range(3):
            inner &= same[dy:dy + H, dx:dx + W]
    rim = ball & ~inner
    t = res.tree.nodes["T"]
    tv = t.valid & np.isfinite(t.z) & (res.tree.material["T"] == glass[0])
    assert tv.sum() > 300
    root = _angles(_host3(prep.nodes["D"].normal), ex["D"])
    tn = _angles(_host3(prep.nodes["T"].normal), ex["T"])
    blurred = _host3(reconstruct_normals(wp.ctx, prep.nodes["D"], central=True)).astype(np.float32)
    prep0 = Warper(W, H).prepare(res.tree, normals={"D": blurred})
    root0 = _angles(blurred, ex["D"])
    tn0 = _angles(_host3(prep0.nodes["T"].normal), ex["T"])
    assert np.isfinite(root[ball]).all() and np.isfinite(tn[tv]).all()
    assert root[ball].mean() <= 0.3 and root[rim].mean() <= 1.0, (root[ball].mean(), root[rim].mean())
    assert root0[ball].mean() >= 3.0 * root[ball].mean()
    assert tn[tv].mean() <= 5.0, tn[tv].mean()
    assert tn0[tv].mean() >= 3.0 * tn[tv].mean(), (tn0[tv].mean(), tn[tv].mean())
