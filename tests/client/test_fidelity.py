"""Issue 12: never worse than naive, clearly better on curved reflectors (suite part; the full
tables are benchmarks/error_budget.py and docs/evaluation.md, "Error budget").

Small renders (160×90, compared after a 2×2 box filter of the linear images, on display values:
:func:`specwarp.metrics.psnr_box2`) of a chrome
sphere, a gold torus mesh (an OBJ with smooth normals built in ``specwarp.evaluation.custom_scenes``) and a glass ball
at tree depth 2, all under noise-free lighting, against the renderer's image of the new view:

* 10% sideways: ours ≥ naive on the specular pixels (those whose ground-truth root has R or T);
* a pure 3° turn (naive is exact up to resampling): ours equals naive within 0.1 dB;
* per pixel, the Δ of the location each specular node was read from is never above the Δ of the
  parent flow's location (the naive warp's), by construction.
"""
from __future__ import annotations

import numpy as np
import pytest

from specwarp.evaluation.custom_scenes import custom_scene, move
from specwarp.metrics import psnr_box2

W, H = 160, 90
CASES = {"chrome-sphere": 1, "au-torus": 1, "glass-sphere": 2}
#: required ours − naive on the specular pixels at 10% sideways (dB, display values after the 2×2
#: box filter). Measured at 160×90: chrome sphere +2.50, gold torus +0.72 (+0.35 before an
#: unverified candidate shared its pixel with the fill, ``options.UNVERIFIED_SHARE``), glass ball
#: (depth 2) +2.64 (issue 12 asks +1 there; +0.34 before an internal node whose child is missing
#: took its old subtree through the parent's flow); the 320×180 budget is docs/evaluation.md,
#: "Error budget"
MIN_GAIN_SIDE10 = {"chrome-sphere": 2.0, "au-torus": 0.5, "glass-sphere": 1.0}


@pytest.fixture(scope="module")
def curved(backend_name):
    from specwarp.client import Warper
    from specwarp.server import render

    warper = Warper(W, H)
    out = {}
    for name, depth in CASES.items():
        sc = custom_scene(name)
        cam = sc.default_camera(W, H)
        old = render(sc, cam, depth=depth)
        out[name] = (sc, cam, old, warper.prepare(old.tree))
    return warper, out


def _scores(warper, case, motion):
    from specwarp.server import render

    sc, cam, old, prep = case
    cam2 = move(cam, sc.scale, motion)
    new = render(sc, cam2, depth=old.tree.depth)
    ref, spec = new.composite, new.tree.root_specular_mask()
    res = {}
    for m in ("ours", "naive"):
        img = warper.warp(prep, cam2, method=m).image
        assert np.isfinite(img).all()
        res[m] = (psnr_box2(ref, img, spec), psnr_box2(ref, img))
    return res


@pytest.mark.parametrize("name", list(CASES))
def test_ours_beats_naive_on_curved_objects_at_10_percent(curved, name):
    warper, cases = curved
    s = _scores(warper, cases[name], "side10")
    print(name, s)
    assert s["ours"][0] >= s["naive"][0] + MIN_GAIN_SIDE10[name], s
    assert s["ours"][1] >= s["naive"][1] - 0.1, s


@pytest.mark.parametrize("name", list(CASES))
def test_pure_rotation_equals_naive(curved, name):
    warper, cases = curved
    s = _scores(warper, cases[name], "turn3")
    print(name, s)
    for k in (0, 1):  # specular pixels, whole image
        assert abs(s["ours"][k] - s["naive"][k]) <= 0.1, s


@pytest.mark.parametrize("name", list(CASES))
def test_chosen_delta_never_above_parent_flow_delta(curved, name):
    warper, cases = curved
    sc, cam, old, prep = cases[name]
    res = warper.warp(prep, move(cam, sc.scale, "side3turn2"), return_flows=True)
    assert res.delta_parent and set(res.delta_parent) <= set(res.delta)
    n = 0
    for p, dp in res.delta_parent.items():
        d = res.delta[p]
        both = np.isfinite(d) & np.isfinite(dp)
        n += both.sum()
        # (1e-3°: the solver's Δ is formed from its chord residual, the guess's from an angle)
        assert np.all(d[both] <= dp[both] + 1e-3), (p, float(np.max(d[both] - dp[both])))
        # a lane whose parent-flow candidate was defined always has a Δ of its own
        assert not np.any(np.isfinite(dp) & ~np.isfinite(d)), p
    assert n > 100


#: depth 2, conductors whose reflected nodes converge on few pixels (the gold torus mesh: 56 % at
#: 10 %; the two spheres under a sky): ours − naive on the specular pixels, 2×2 box filter, 160×90.
#: Measured: au-torus 10 % +0.24, 3 % + 2° +0.12; spheres-sky 10 % +1.81, 3 % + 2° −0.01; before
#: a reflected internal node's candidate on a surface without children was read as a leaf's and
#: unverified candidates shared their pixel with the fill: −1.49, −1.04, +1.28, −1.50
#: The two spheres at 3 % + 2° fell to −0.16 with the root's quadric-fit normals: the gold sphere's
#: reflection of the glass ball (an internal R node: 44 of those 92 pixels holes, block SSE 3.56
#: against naive's 0.75); with a reflected node's old subtree where not found and its old hit spawns
#: children (docs/client.md): +0.34 (SSE 0.88); au-torus 10 % +0.27 -> +0.68, 3 % + 2° +0.13 -> +0.45.
UNVERIFIED_CASES = [("au-torus", "side10"), ("au-torus", "side3turn2"), ("spheres-sky", "side10"),
                    ("spheres-sky", "side3turn2")]


@pytest.fixture(scope="module")
def depth2_conductors(backend_name):
    from specwarp.client import Warper
    from specwarp.server import render

    warper = Warper(W, H)
    out = {}
    for name in ("au-torus", "spheres-sky"):
        sc = custom_scene(name)
        cam = sc.default_camera(W, H)
        old = render(sc, cam, depth=2)
        out[name] = (sc, cam, old, warper.prepare(old.tree))
    return warper, out


@pytest.mark.parametrize("name,motion", UNVERIFIED_CASES)
def test_unconverged_reflections_at_depth_2_not_worse_than_naive(depth2_conductors, name, motion):
    """An unverified reflected node (Δ ≥ ε) at depth 2: its candidate, where its hit spawns no
    child, is read as a depth-1 leaf's, and shares its pixel with the hole filling
    (``options.UNVERIFIED_SHARE``); ours stays within 0.1 dB of naive or above it."""
    warper, cases = depth2_conductors
    s = _scores(warper, cases[name], motion)
    print(name, motion, s)
    assert s["ours"][0] >= s["naive"][0] - 0.1, s
    assert s["ours"][1] >= s["naive"][1] - 0.1, s


@pytest.mark.parametrize("name", ["au-torus", "chrome-sphere"])
def test_hole_with_small_parallax_keeps_naive(curved, name):
    """The parallax rule's unverified-node fallback (``specular_flow._hole_naive``): where a child
    of the root is needed but its solve did not reach Δ < ε (its best candidate, or a hole) and the eye's translation subtends less than ε at the root's hit
    (|t|/d < 1°), ours shows the naive warp's value."""
    from specwarp.poses.motions import make

    warper, cases = curved
    sc, cam, old, prep = cases[name]
    cams = make("sideways", sc, 0.01, width=W, height=H)  # 1% of the scene scale: |t|/d about 0.55°
    assert np.allclose(cams[0].world_to_cam, cam.world_to_cam)
    cam2 = cams[-1]
    res = warper.warp(prep, cam2, return_flows=True, return_nodes=True)
    nv = warper.warp(prep, cam2, method="naive").image
    d = np.linalg.norm(res.node_data["D"]["P"] - np.asarray(cam.eye), axis=-1)
    ang = np.degrees(np.linalg.norm(np.asarray(cam2.eye) - np.asarray(cam.eye)) / np.maximum(d, 1e-6))
    hole = np.isfinite(res.delta["R"]) & ~res.nodes["R"][1] & res.nodes["D"][1]
    sel = hole & (ang < 0.95)
    assert sel.sum() > 10, int(sel.sum())
    same = np.all(np.abs(res.image - nv) <= 1e-4, axis=-1)
    assert same[sel].mean() >= 0.99, float(same[sel].mean())


@pytest.mark.slow
def test_server_sent_normals_roundtrip_and_gain(curved):
    """``wire.encode(normals=...)``: each internal node's normal as an octahedral 2×16-bit plane on
    the pixels whose surface spawns a child; decoded within 0.03° (``RayTree.normals``), absent
    by default; the client uses them (glass ball, depth 2, whose refracted nodes' normals are
    reconstructed from depth: measured +1.08 dB at 10% sideways, 160×90, with the root's quadric
    fit; +4.2 before it)."""
    from specwarp import wire
    from specwarp.server import render
    from specwarp.materials import CHILDREN

    warper, cases = curved
    sc, cam, old, prep = cases["glass-sphere"]
    t0 = wire.decode(wire.encode(old.tree))
    t1 = wire.decode(wire.encode(old.tree, normals=old.normals))
    assert t0.normals == {} and set(t1.normals) == {p for p in old.tree.paths if old.tree.children(p)}
    sent = 0
    for p, n in t1.normals.items():
        spec = np.array([bool(CHILDREN[m.kind]) for m in old.tree.materials])[old.tree.material[p]] & old.tree.nodes[p].valid
        cos = np.sum(n[spec] * old.normals[p][spec], axis=-1)
        assert np.degrees(np.arccos(np.clip(cos, -1, 1))).max(initial=0.0) < 0.05
        assert not np.any(n[~spec])
        sent += spec.sum()
    assert sent > 1000
    cam2 = move(cam, sc.scale, "side10")
    new = render(sc, cam2, depth=2)
    ref, m = new.composite, new.tree.root_specular_mask()
    s0, s1 = (psnr_box2(ref, warper.warp(warper.prepare(t), cam2).image, m) for t in (t0, t1))
    assert s1 >= s0 + 0.5, (s0, s1)


#: refracted internal nodes whose normals turn fast (``parallax.unsure_at``): ours − naive
#: at depth 2, 160×90, unfiltered / 2×2 (specular pixels), measured without -> with the rule:
#: glass-torus head −0.36 / −0.33 -> +0.04 / +0.06; room-xml 3 % sideways −1.20 / −1.67 -> +0.05 / +0.27
UNSURE_CASES = [("glass-torus", "head", 1.0), ("room-xml", "sideways", 0.03)]


@pytest.mark.parametrize("scene_name,motion,mag", UNSURE_CASES)
def test_refracted_subtree_with_unsure_normals_not_worse_than_naive(backend_name, scene_name, motion, mag):
    """Depth 2, curved glass (a torus tube, a small ball): where the normals that place a refracted
    node and refract its children turn fast, ours keeps the old subtree through the parent's flow
    and stays within 0.1 dB of naive on the specular pixels and the whole image, unfiltered and
    after the 2×2 box filter, against the renderer's image of the new view."""
    from specwarp.client import Warper
    from specwarp.metrics import psnr
    from specwarp.poses.motions import make
    from specwarp.server import load_scene, render

    sc = load_scene(scene_name, environment="ambient")
    cams = make(motion, sc, mag, width=W, height=H)
    old, new = render(sc, cams[0], depth=2), render(sc, cams[-1], depth=2)
    ref, spec = new.composite, new.tree.root_specular_mask()
    warper = Warper(W, H)
    prep = warper.prepare(old.tree)
    img = {m: warper.warp(prep, cams[-1], method=m).image for m in ("ours", "naive")}
    for f in (psnr, psnr_box2):
        for mask in (spec, None):
            o, n = f(ref, img["ours"], mask), f(ref, img["naive"], mask)
            assert o >= n - 0.1, (f.__name__, mask is None, o, n)


def test_parallax_of_a_virtual_image_closed_form(backend_name):
    """``parallax.parallax_px`` / ``parallax_deg`` (the rigid and unverified-node rules): for a point
    at distance d straight ahead and a virtual image Z behind it, a sideways move t gives
    f·t·(1/d − 1/(d + Z)) pixels and atan(t/d) degrees (image at infinity); a move along the ray
    gives 0, a pure rotation 0 (float32 tolerances)."""
    import math

    from specwarp.camera import Camera
    from specwarp.client import Warper
    from specwarp.client.kernels import CamParams
    from specwarp.client.parallax import parallax_deg, parallax_px

    m = Warper(W, H).m
    kw = dict(width=W, height=H, fov_y_deg=50.0)
    cam = Camera.look_at([0.0, 0.0, 0.0], [0.0, 0.0, -1.0], **kw)
    d, z, t = 4.0, 6.0, 0.3
    w = m.Array3f([0.0], [0.0], [-d])

    def moved(eye):
        return CamParams.upload(m, Camera.look_at(eye, [eye[0], eye[1], eye[2] - 1.0], **kw))

    old = CamParams.upload(m, cam)
    side, fwd = moved([t, 0.0, 0.0]), moved([0.0, 0.0, -t])
    f = cam.focal_px
    assert float(parallax_px(old, side, w, m.Float(z))[0]) == pytest.approx(f * t * (1 / d - 1 / (d + z)), rel=1e-4)
    assert float(parallax_px(old, side, w, m.Float(math.inf))[0]) == pytest.approx(f * t / d, rel=1e-4)
    assert float(parallax_deg(old, side, w)[0]) == pytest.approx(math.degrees(math.atan(t / d)), rel=1e-3)
    assert float(parallax_px(old, fwd, w, m.Float(z))[0]) == pytest.approx(0.0, abs=1e-3)
    assert float(parallax_deg(old, fwd, w)[0]) == pytest.approx(0.0, abs=1e-2)
    turned = CamParams.upload(m, Camera.look_at([0.0, 0.0, 0.0], [0.3, 0.0, -1.0], **kw))
    assert float(parallax_px(old, turned, w, m.Float(z))[0]) == pytest.approx(0.0, abs=1e-3)


def test_shrink_to_parent_closed_form(backend_name, monkeypatch):
    """``parallax.shrink_to_parent`` (a node below a specular node): with the parent's normal turn
    ``turn`` per pixel, σ = g·NORMAL_ERR·turn² (g = 2 for a reflection, |1 − η| for a refraction); a
    lane keeps ``p_d`` and its Δ where Δ(p_d) ≤ σ, takes the solve's ``(p*, Δ*)`` where Δ(p_d) ≥ 2σ,
    and the share s = Δ(p_d)/σ − 1 of the move between (Δ linear in s); inactive lanes, a parent flow
    without a Δ (1e9), and a flat parent (turn 0) keep the solve. Exact to float32 rounding."""
    from types import SimpleNamespace

    from specwarp.client import Warper, parallax
    from specwarp.client.options import NORMAL_ERR

    m = Warper(W, H).m
    turn = [2.0, 2.0, 2.0, 2.0, 2.0, 0.0, 2.0, 2.0]
    e_d = [0.1, 0.5, 1.5, 1.2, 3.0, 0.1, 0.1, 1e9]
    act = [True, True, True, True, True, True, False, True]
    monkeypatch.setattr(parallax, "warped_normal_turn", lambda ctx, parent, ln: m.Float(turn))
    n = len(turn)
    ln = SimpleNamespace(p_d=m.Array2f([10.0] * n, [20.0] * n))
    p = m.Array2f([14.0] * n, [17.0] * n)
    e = m.Float([0.05] * n)
    for event, g, refr in (("R", 2.0, None), ("T", abs(1.0 - 1.5), (m.Float([1.5] * n),))):
        px, de, tr = parallax.shrink_to_parent(None, None, ln, p, e, m.Float(e_d), m.Bool(act), event, refr)
        px, de = np.array(px), np.array(de)
        assert np.array_equal(np.array(tr), np.float32(turn))
        for i in range(n):
            sig = g * NORMAL_ERR * turn[i] ** 2
            s = 1.0 if (not act[i] or e_d[i] >= 1e8 or sig == 0) else min(max(e_d[i] / sig - 1.0, 0.0), 1.0)
            want_p = (10.0 + s * 4.0, 20.0 - s * 3.0)
            want_e = (1.0 - s) * e_d[i] + s * 0.05 if s < 1.0 else 0.05
            assert px[:, i] == pytest.approx(want_p, abs=1e-5), (event, i, s)
            assert de[i] == pytest.approx(want_e, rel=1e-5, abs=1e-7), (event, i, s)
        if event == "R":  # the cases cover all three branches: kept, shared, solved
            shares = [min(max(e_d[i] / (g * NORMAL_ERR * turn[i] ** 2) - 1, 0), 1) for i in range(5)]
            assert shares[0] == 0.0 and 0.0 < shares[2] < 1.0 and shares[4] == 1.0


@pytest.mark.parametrize("name", ["chrome-sphere", "glass-sphere"])
def test_forward_move_not_worse_than_naive(curved, name):
    """5 % forward (the eye moves along its view ray): the parallax of the rigid and unverified-node
    rules is measured in the new camera (``parallax.parallax_px``), which near the image centre is
    far below the sideways bound ``f·|t|/d``, so ours keeps the naive value there and stays within
    0.1 dB of naive (specular pixels and whole image, unfiltered and 2×2). Measured at 160×90
    (spec, 2×2 spec), sideways bound -> projected: chrome sphere −0.28, −0.37 -> +0.01, −0.04; glass
    ball at depth 2 −0.66, −0.64 -> −0.07, −0.06."""
    from specwarp.metrics import psnr
    from specwarp.poses.motions import make
    from specwarp.server import render

    warper, cases = curved
    sc, cam, old, prep = cases[name]
    cam2 = make("forward", sc, 0.05, width=W, height=H)[-1]
    new = render(sc, cam2, depth=old.tree.depth)
    ref, spec = new.composite, new.tree.root_specular_mask()
    img = {m: warper.warp(prep, cam2, method=m).image for m in ("ours", "naive")}
    for f in (psnr, psnr_box2):
        for mask in (spec, None):
            o, n = f(ref, img["ours"], mask), f(ref, img["naive"], mask)
            assert o >= n - 0.1, (f.__name__, mask is None, o, n)


def _gold_cube_hall():
    """A gold cube (flat faces, sharp edges) far down a checker hall under a uniform sky: every
    reflected ray ends on a diffuse surface or the sky, so a depth-2 tree has no node below R."""
    from specwarp.server import scene_from_dict
    from specwarp.server.scenes import blocks as B

    T = B.transform()
    d = {"type": "scene", "sky": {"type": "constant", "radiance": {"type": "rgb", "value": [0.6, 0.7, 0.9]}},
         "floor": B.plane([0, 0, -6], "+y", [4, 12], B.diffuse(B.checker([0.8, 0.8, 0.75], [0.2, 0.25, 0.35], 16, 48))),
         "back": B.plane([0, 2, -16], "+z", [4, 2], B.diffuse(B.checker([0.85, 0.3, 0.2], [0.9, 0.9, 0.8], 8, 4))),
         "left": B.plane([-4, 2, -6], "+x", [12, 2], B.diffuse(B.checker([0.2, 0.5, 0.8], [0.9, 0.9, 0.95], 24, 4))),
         "cube": {"type": "cube", "to_world": T.translate([-0.5, 0.5, -10.0]) @ T.rotate([0, 1, 0], 30.0) @ T.scale(0.5),
                  "bsdf": {"type": "conductor", "material": "Au"}}}
    d.update(B.lights([1.0, 4.0, -6.0], [40.0, 38.0, 34.0]))
    return scene_from_dict(d, name="gold-cube-hall", camera={"eye": [0.0, 1.3, 0.0], "target": [0.0, 0.4, -10.0], "fov_y_deg": 40.0},
                           scale=10.0, ambient=(0.2, 0.21, 0.25))


@pytest.mark.parametrize("motion,mag", [("head", 1.0), ("sideways", 0.03)])
def test_childless_reflected_node_at_depth_2_reads_as_the_depth_1_leaf(backend_name, motion, mag):
    """A reflected internal node whose hit spawns no child is a leaf there, and is read as the
    depth-1 leaf is, the leaf edge rule included (``specular_flow._across_edges``: across its own
    depth edges where the parallax is below ``options.LEAF_EDGE_PX``). On a tree without nodes below
    R the depth-2 warp is the depth-1 warp (to 1e-4), and ours is within 0.1 dB of naive or above
    it on the specular pixels against the renderer's image (2×2 box filter). Measured (160×90): the
    head motion, before the rule held for internal nodes, depth 2 differed from depth 1 by up to
    0.18 (linear RGB) and gained +0.14 dB over naive (specular, unfiltered) against depth 1's
    +0.42; the unseen scenes' ``far-mirrors`` at depth 2 (320×180) −0.26 -> +0.00."""
    from specwarp.client import Warper
    from specwarp.poses.motions import make
    from specwarp.server import render

    sc = _gold_cube_hall()
    cam = sc.default_camera(W, H)
    cam2 = make(motion, sc, mag, width=W, height=H)[-1]
    warper = Warper(W, H)
    img = {}
    for depth in (1, 2):
        prep = warper.prepare(render(sc, cam, depth=depth).tree)
        img[depth] = warper.warp(prep, cam2).image
    assert np.isfinite(img[2]).all()
    assert float(np.abs(img[2] - img[1]).max()) <= 1e-4
    new = render(sc, cam2, depth=2)
    spec = new.tree.root_specular_mask()
    assert spec.sum() > 150, int(spec.sum())
    naive = warper.warp(prep, cam2, method="naive").image
    assert psnr_box2(new.composite, img[2], spec) >= psnr_box2(new.composite, naive, spec) - 0.1


def test_children_of_a_refracted_node_solve_longer(curved):
    """``gn``'s cap on the children of a refracted node (``specular_solve.GN_MAX_ITER_REFRACTED``,
    10; 6 elsewhere): the glass ball at depth 2, 10 % sideways, 160×90 — its TT leaf's old locations
    lie farther from the start than a mirror's. Measured: TT converged 77.7 % with the cap 6 (
    ``Warper(max_iter=6)``) -> 86.7 %, mean iterations 4.4 -> 5.1, ours − naive on the specular
    pixels after the 2×2 filter +4.43 -> +4.55 dB. Asserted: the cap itself, TT converged at least
    5 points more than with 6, and the gain over naive not lower (within 0.02 dB)."""
    from specwarp.client import Warper
    from specwarp.client.specular_solve import GN_MAX_ITER, GN_MAX_ITER_REFRACTED
    from specwarp.server import render

    warper, cases = curved
    sc, cam, old, prep = cases["glass-sphere"]
    assert (warper.iterations("gn", "T"), warper.iterations("gn", "TT"), warper.iterations("gn", "TR")) == \
        (GN_MAX_ITER, GN_MAX_ITER_REFRACTED, GN_MAX_ITER_REFRACTED)
    assert warper.iterations("gd", "TT") == 10 and Warper(W, H, max_iter=3).iterations("gn", "TT") == 3
    cam2 = move(cam, sc.scale, "side10")
    new = render(sc, cam2, depth=2)
    ref, spec = new.composite, new.tree.root_specular_mask()
    six = Warper(W, H, max_iter=GN_MAX_ITER)
    r10, r6 = warper.warp(prep, cam2), six.warp(six.prepare(old.tree), cam2)
    naive = warper.warp(prep, cam2, method="naive").image
    assert r10.iterations["TT"] <= GN_MAX_ITER_REFRACTED and r10.converged["TT"] >= r6.converged["TT"] + 0.05
    g10, g6 = (psnr_box2(ref, r.image, spec) - psnr_box2(ref, naive, spec) for r in (r10, r6))
    assert g10 >= g6 - 0.02, (g10, g6)
