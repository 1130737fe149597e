"""Leaves whose hit surface is itself specular (their subtree collapsed into the leaf): the server
writes leaf material indices, they survive the EXR file and the wire, and ``ours`` reads the T leaf of
a glass ball through the root's diffuse flow instead of its own (wrong) specular flow. Also the
solver's iteration cap ``max_iter = 0`` (Δ at the starting guess).

Ground truth: the server's render of the new view; 320×180 (glass-sphere, showcase) or 160×90, a
sideways move of 3% of ``Scene.scale`` plus a 2° turn (as tests/client/test_scenes.py).
"""
from __future__ import annotations

import numpy as np
import pytest

import specwarp  # noqa: F401
from specwarp import RayTree
from specwarp.errors import WarpError

from client_scenes import moved, psnr

pytestmark = pytest.mark.slow  # renders glass-sphere, showcase and glass-slab: ~10 s

#: the tolerance of "ours >= naive" on glass-sphere and showcase (depth 1): measured margins are
#: +0.04 dB (glass-sphere, specular pixels) and +0.12 dB (showcase), see docs/client.md
TOL_DB = 0.1


@pytest.fixture(scope="session")
def glass_scenes(backend_name):
    from specwarp.server import load_scene, render

    out = {}
    for name in ("glass-sphere", "showcase", "glass-slab"):  # all at depth 1
        sc = load_scene(name)
        cam = sc.default_camera(320, 180)
        cam2 = moved(cam, sc.scale)
        out[name] = (sc, render(sc, cam), render(sc, cam2), cam2)
    return out


@pytest.fixture(scope="session")
def chrome_small(backend_name):
    from specwarp.server import load_scene, render

    sc = load_scene("chrome-sphere")
    cam = sc.default_camera(160, 90)
    cam2 = moved(cam, sc.scale)
    return render(sc, cam), render(sc, cam2), cam2


def _strip_leaf_materials(tree: RayTree) -> RayTree:
    t = tree.copy()
    t.material = {p: m for p, m in t.material.items() if tree.children(p)}
    return RayTree(t.camera, t.nodes, t.material, t.materials, t.meta)


def test_server_writes_leaf_materials(glass_scenes):
    sc, old, _, _ = glass_scenes["glass-sphere"]
    t = old.tree
    assert set(t.material) == {"D", "R", "T"}
    kinds = np.array([m.kind for m in sc.materials])
    hit_t = kinds[t.material["T"][t.nodes["T"].valid]]
    # the T ray enters the ball and hits its back face (dielectric) on nearly every pixel
    assert np.mean(hit_t == "dielectric") > 0.99
    # R leaves hit the room (diffuse) or leave the scene (index 0 = diffuse)
    assert np.all(kinds[t.material["R"][t.nodes["R"].valid]] != "dielectric")


def test_leaf_materials_round_trip_exr_and_wire(glass_scenes, tmp_path):
    from specwarp import wire

    t = glass_scenes["glass-sphere"][1].tree
    t.save(tmp_path / "tree.exr")
    u = RayTree.load(tmp_path / "tree.exr")
    v = wire.decode(wire.encode(t))
    for back in (u, v):
        assert set(back.material) == set(t.material) == {"D", "R", "T"}
        for p in t.material:
            assert np.array_equal(back.material[p], t.material[p]), p
    # a tree without leaf materials (an old file) still loads, has none, and round-trips
    old = _strip_leaf_materials(t)
    old.save(tmp_path / "old.exr")
    assert set(RayTree.load(tmp_path / "old.exr").material) == {"D"}
    assert set(wire.decode(wire.encode(old)).material) == {"D"}


@pytest.mark.parametrize("name", ["glass-sphere", "showcase", "glass-slab"])
def test_ours_not_below_naive_with_leaf_materials(glass_scenes, name):
    """Depth 1: ours >= naive (within TOL_DB) over the specular pixels and the whole image, and the
    refractive-hit T leaf read through the diffuse flow gains over its specular flow (glass-slab:
    the T leaf looks through a window, parallel faces, and mostly keeps its specular flow)."""
    from specwarp.client import Warper

    _, old, new, cam2 = glass_scenes[name]
    spec = new.tree.root_specular_mask()
    row = {}
    for label, w, meth in (("ours", Warper(320, 180), "ours"), ("naive", Warper(320, 180), "naive"),
                           ("specular", Warper(320, 180, leaf_flow="specular"), "ours")):
        img = w.warp(old.tree, cam2, method=meth).image
        assert np.isfinite(img).all()
        row[label] = (psnr(new.composite, img, spec), psnr(new.composite, img))
    print(name, row)
    assert row["ours"][0] >= row["naive"][0] - TOL_DB, row
    assert row["ours"][1] >= row["naive"][1] - TOL_DB, row
    # measured +2.8 / +0.7 / +0.13 dB before non-converged lanes took their best candidate instead
    # of a hole (stages.FALLBACK_DEG: both variants gain from it; glass-slab then −0.004 dB; −0.06
    # since an unverified candidate shares its pixel with the fill, options.UNVERIFIED_SHARE: the
    # specular variant's unconverged T leaves gain more from it)
    gain = {"glass-sphere": 2.0, "showcase": 0.4, "glass-slab": -0.1}[name]
    assert row["ours"][0] >= row["specular"][0] + gain, row


def test_old_trees_and_diffuse_hit_leaves_warp_as_before(glass_scenes, chrome_small):
    """Without leaf materials (old trees) the warp is exactly the specular-flow warp; with leaf
    materials whose hits are diffuse (chrome-sphere) the default equals it too."""
    from specwarp.client import Warper

    _, old, _, cam2 = glass_scenes["glass-sphere"]
    stripped = _strip_leaf_materials(old.tree)
    w = Warper(320, 180)
    assert w.prepare(stripped).leaf_specular == {}
    a = w.warp(stripped, cam2).image
    b = Warper(320, 180, leaf_flow="specular").warp(old.tree, cam2).image
    assert np.array_equal(a, b)
    old_c, _, cam2_c = chrome_small
    a = Warper(160, 90).warp(old_c.tree, cam2_c).image
    b = Warper(160, 90, leaf_flow="specular").warp(old_c.tree, cam2_c).image
    assert np.array_equal(a, b)


def test_frozen_replay_with_leaf_materials(glass_scenes):
    from specwarp.client import Warper

    _, old, _, cam2 = glass_scenes["glass-sphere"]
    a, b = Warper(320, 180, frozen=False), Warper(320, 180, frozen=True)
    pa, pb = a.prepare(old.tree), b.prepare(old.tree)
    for _ in range(2):
        ra, rb = a.warp(pa, cam2), b.warp(pb, cam2)
        assert np.allclose(ra.image, rb.image, atol=1e-5)
        assert ra.converged == pytest.approx(rb.converged)


def test_leaf_flow_variants_and_bad_value(glass_scenes):
    from specwarp.client import Warper

    with pytest.raises(WarpError, match="leaf_flow"):
        Warper(32, 18, leaf_flow="virtual")
    _, old, new, cam2 = glass_scenes["glass-sphere"]
    res = Warper(320, 180, leaf_flow="fallback").warp(old.tree, cam2, return_nodes=True, return_flows=True)
    assert np.isfinite(res.image).all() and 0.9 < res.converged["T"] <= 1.0
    # "parent": the T lanes read through the diffuse flow are not solved (Δ undefined there)
    res = Warper(320, 180).warp(old.tree, cam2, return_flows=True)
    t_got = np.isfinite(res.flows["T"][..., 0])
    unsolved = t_got & np.isnan(res.delta["T"])
    assert unsolved.sum() > 0.9 * t_got.sum()  # a ball: nearly no "window" pixels keep the solve
    assert np.array_equal(res.flows["T"][unsolved], res.flows["D"][unsolved])


@pytest.mark.parametrize("solver", ["gn", "gd"])
def test_max_iter_zero_returns_the_starting_guess(chrome_small, solver):
    """``Warper.max_iter = 0`` runs no solver step: Δ and the flow are those of the initial guess
    (the same for both solvers); ``max_iter = 1`` improves on it."""
    from specwarp.client import Warper

    old, _, cam2 = chrome_small
    r0 = Warper(160, 90, max_iter=0).warp(old.tree, cam2, solver=solver, return_flows=True)
    ref = Warper(160, 90, max_iter=0).warp(old.tree, cam2, solver="gd" if solver == "gn" else "gn", return_flows=True)
    r1 = Warper(160, 90, max_iter=1).warp(old.tree, cam2, solver=solver, return_flows=True)
    assert r0.iterations["R"] == 0.0 and r1.iterations["R"] > 0.5
    d0, d1 = r0.delta["R"], r1.delta["R"]
    np.testing.assert_allclose(np.nan_to_num(d0, nan=-1), np.nan_to_num(ref.delta["R"], nan=-1), atol=2e-3)
    np.testing.assert_array_equal(np.isnan(r0.flows["R"]), np.isnan(ref.flows["R"]))
    ok = np.isfinite(r0.flows["R"])
    assert np.allclose(r0.flows["R"][ok], ref.flows["R"][ok], atol=1e-4)
    both = np.isfinite(d0) & np.isfinite(d1)
    assert both.sum() > 500
    assert np.all(d1[both] <= d0[both] + 1e-3)  # steps are only accepted when Δ decreases
    assert np.median(d1[both]) < np.median(d0[both])
