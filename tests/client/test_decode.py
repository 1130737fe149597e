"""The fast decode and fetches (issue 13) against the reference code paths they replace, on real renders: the
block-layout normals (``specwarp.client.normals``) bit-identical to ``stages.raw_normals`` +
``stages.blur_normals`` (everywhere, and on the 3×3 neighbourhood of the used pixels when only those
are formed), and whole warps of the six built-in scenes bit-identical with the fast paths on and off
(also the packet reads of ``kernels.PACKET`` and ``stages.FPI_PACKET``)."""
from __future__ import annotations

import numpy as np
import pytest

import specwarp  # noqa: F401

W, H = 160, 96  # a multiple of the 8-pixel block


def _bits(a):
    return np.asarray(a, np.float32).view(np.uint32)


def _img3(dr, a, h, w):
    return np.stack([np.asarray(a[c].numpy()) for c in range(3)], -1).reshape(h, w, 3)


@pytest.fixture(scope="module")
def trees(backend_name):
    from specwarp.server import load_scene, render

    out = {}
    for name, depth in (("showcase", 1), ("glass-slab", 2), ("pool", 1)):
        sc = load_scene(name)
        out[name] = (sc, render(sc, sc.default_camera(W, H), depth=depth))
    return out


def _dilate3(mask):
    p = np.pad(mask, 1)
    out = np.zeros_like(mask)
    for dy in range(3):
        for dx in range(3):
            out |= p[dy:dy + mask.shape[0], dx:dx + mask.shape[1]]
    return out


@pytest.mark.parametrize("name,node", [("showcase", "D"), ("glass-slab", "D"), ("glass-slab", "T"), ("pool", "D")])
def test_block_normals_bit_identical(trees, name, node):
    import drjit as dr

    from specwarp.client import Warper
    from specwarp.client import stages as S
    from specwarp.client.kernels import KIND_DIFFUSE

    _, res = trees[name]
    w = Warper(W, H)
    prep = w.prepare(res.tree)
    nd = prep.nodes[node]
    m = w.m
    old = S.BLOCK_NORMALS
    try:
        S.BLOCK_NORMALS = False
        ref = _img3(dr, S.reconstruct_normals(m, W, H, nd), H, W)
        S.BLOCK_NORMALS = True
        blk = _img3(dr, S.reconstruct_normals(m, W, H, nd), H, W)
        used = nd.valid & (prep.mats.kind_of(nd.material, nd.valid) != KIND_DIFFUSE)
        part = _img3(dr, S.reconstruct_normals(m, W, H, nd, used=used), H, W)
    finally:
        S.BLOCK_NORMALS = old
    assert np.isfinite(blk).all() and np.isfinite(part).all()
    assert np.array_equal(_bits(ref), _bits(blk))
    u = np.asarray(used.numpy()).reshape(H, W)
    assert u.any()
    near = _dilate3(u)
    assert np.array_equal(_bits(ref[near]), _bits(part[near]))
    # the prepared tree's own normals are the restricted ones
    got = _img3(dr, nd.normal, H, W)
    assert np.array_equal(_bits(ref[near]), _bits(got[near]))


def test_block_normals_fall_back_on_odd_widths(backend_name):
    """A width that is not a multiple of 8 runs the reference path (same result as forced)."""
    import drjit as dr

    from specwarp.client import Warper
    from specwarp.client import stages as S
    from specwarp.server import load_scene, render

    sc = load_scene("chrome-sphere")
    w_, h_ = 100, 60
    tree = render(sc, sc.default_camera(w_, h_)).tree
    wp = Warper(w_, h_)
    prep = wp.prepare(tree)
    nd = prep.nodes["D"]
    a = _img3(dr, S.reconstruct_normals(wp.m, w_, h_, nd), h_, w_)
    old = S.BLOCK_NORMALS
    try:
        S.BLOCK_NORMALS = False
        b = _img3(dr, S.reconstruct_normals(wp.m, w_, h_, nd), h_, w_)
    finally:
        S.BLOCK_NORMALS = old
    assert np.array_equal(_bits(a), _bits(b))


def test_upload_rgb_bit_identical_and_sanitised(backend_name):
    import drjit as dr

    from specwarp import backend
    from specwarp.client import normals as NB

    m = backend.dr_module()
    rng = np.random.default_rng(3)
    host = rng.normal(size=(6, 16, 3)).astype(np.float32)
    host[0, 0, 1], host[2, 5, 0], host[5, 15, 2] = np.nan, np.inf, -np.inf
    flat = m.Float(host.reshape(-1))
    got = np.stack([np.asarray(c.numpy()) for c in NB.upload_rgb(m, flat, 96)], -1)
    want = np.where(np.isfinite(host), host, 0.0).reshape(-1, 3)
    assert np.array_equal(_bits(got), _bits(want))


#: every fast path of issue 13 (each has the reference code path it replaces behind its flag)
FAST = [("stages", "BLOCK_NORMALS"), ("stages", "NORMALS_ONLY_USED"), ("normals", "PACKET_UPLOAD"),
        ("warper", "FUSE_DECODE"), ("kernels", "PACKET"), ("stages", "FPI_PACKET")]
#: the reference value of each flag (the fast paths set it to ``fast``; ``SPLAT_TWO_PHASE`` is the
#: other way round: the reference is the two-phase splat)
INVERTED = {("stages", "SPLAT_TWO_PHASE")}
FAST = FAST + sorted(INVERTED)


def test_fast_paths_give_the_same_warps(backend_name):
    """The six built-ins × both solvers (and the naive warp): the warped images and the old
    composite with every fast decode and fetch path on are bit-identical to the reference paths."""
    import importlib

    import drjit as dr

    from specwarp.client import Warper
    from specwarp.server import load_scene, render
    from client_scenes import DEPTH, moved

    mods = {n: importlib.import_module(f"specwarp.client.{n}") for n, _ in FAST}
    saved = {(n, f): getattr(mods[n], f) for n, f in FAST}
    w_, h_ = 96, 56
    try:
        for name in ("coated-floor", "chrome-sphere", "glass-slab", "pool", "glass-sphere", "showcase"):
            sc = load_scene(name)
            cam = sc.default_camera(w_, h_)
            tree = render(sc, cam, depth=DEPTH.get(name, 1)).tree
            cam2 = moved(cam, sc.scale)
            out = {}
            for fast in (True, False):
                for n, f in FAST:
                    setattr(mods[n], f, (not fast) if (n, f) in INVERTED else fast)
                wp = Warper(w_, h_, frozen=False)
                prep = wp.prepare(tree)
                imgs = [np.asarray(dr.ravel(prep.old_composite).numpy())]
                imgs += [wp.warp(prep, cam2, method=meth, solver=s).image
                         for meth, s in (("ours", "gn"), ("ours", "gd"), ("naive", "gn"))]
                out[fast] = imgs
            for a, b in zip(out[True], out[False]):
                assert np.array_equal(_bits(a), _bits(b)), name
    finally:
        for (n, f), v in saved.items():
            setattr(mods[n], f, v)
