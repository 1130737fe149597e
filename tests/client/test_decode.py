"""The fast decode (issue 13) against the reference code paths, on real renders: the block-layout
normals (``specwarp.client.normals.block_normals``) bit-identical to ``normals.raw_normals`` +
``normals.blur_normals`` (everywhere, and on the 3×3 neighbourhood of the used pixels when only those
are formed); the packet upload of the colours against NumPy; the root's ray directions in the
block layout against ``CamParams.ray_dir``."""
from __future__ import annotations

import numpy as np
import pytest

import specwarp  # noqa: F401
from specwarp.raytree import child_path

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


#: (central differences, local-linear fit): the root's estimator, a child's (the paper's), the fit
ESTIMATORS = {"root": (True, False), "child": (False, False), "linear": (True, True)}


def _reference(ctx, nd, fit=ESTIMATORS["root"]):
    from specwarp.client import normals as NB

    n, ok = NB.raw_normals(ctx, nd.P, nd.valid, nd.inf, nd.material, nd.dir_in, central=fit[0])
    return NB.blur_normals(ctx, n, ok, nd.P, nd.material, nd.dir_in, linear=fit[1])


@pytest.mark.parametrize("est", list(ESTIMATORS))
@pytest.mark.parametrize("name,node", [("showcase", "D"), ("glass-slab", "D"), ("glass-slab", "T"), ("pool", "D")])
def test_block_normals_bit_identical(trees, name, node, est):
    """Every estimator (the root's central differences, a child's one-sided differences, the
    local-linear fit): block layout = per-pixel reference, bit for bit; the decode's own normals
    are the root's on the root and a child's on children."""
    import drjit as dr

    from specwarp.client import Warper
    from specwarp.client import normals as NB
    from specwarp.client.kernels import KIND_DIFFUSE

    _, res = trees[name]
    w = Warper(W, H)
    prep = w.prepare(res.tree)
    nd = prep.nodes[node]
    fit = ESTIMATORS[est]
    ref = _img3(dr, _reference(w.ctx, nd, fit), H, W)
    blk = _img3(dr, NB.reconstruct_normals(w.ctx, nd, central=fit[0], linear=fit[1]), H, W)
    used = nd.valid & (prep.mats.kind_of(nd.material, nd.valid) != KIND_DIFFUSE)
    part = _img3(dr, NB.reconstruct_normals(w.ctx, nd, used=used, central=fit[0], linear=fit[1]), H, W)
    assert np.isfinite(blk).all() and np.isfinite(part).all()
    assert np.array_equal(_bits(ref), _bits(blk))
    u = np.asarray(used.numpy()).reshape(H, W)
    assert u.any()
    near = _dilate3(u)
    assert np.array_equal(_bits(ref[near]), _bits(part[near]))
    if est == ("root" if node == "D" else "child"):  # the prepared tree's own normals are the restricted ones
        got = _img3(dr, nd.normal, H, W)
        if child_path(node, "T") in prep.paths and res.tree.children(child_path(node, "T")):
            # (a refracted internal child: refined by the quadric fit on the dielectric pixels)
            from specwarp.client.kernels import KIND_DIELECTRIC
            from specwarp.client.normals_fit import fit_normals

            gate = used & (prep.mats.kind_of(nd.material, nd.valid) == KIND_DIELECTRIC)
            n0 = NB.reconstruct_normals(w.ctx, nd, used=used, central=fit[0], linear=fit[1])
            ref = _img3(dr, fit_normals(w.ctx, nd.P, nd.valid & ~nd.inf, nd.material, n0, gate), H, W)
            assert np.asarray(gate.numpy()).any()
        assert np.array_equal(_bits(ref[near]), _bits(got[near]))


def test_block_normals_fall_back_on_odd_widths(backend_name):
    """A width that is not a multiple of 8 runs the reference path."""
    import drjit as dr

    from specwarp.client import Warper
    from specwarp.client import normals as NB
    from specwarp.server import load_scene, render

    sc = load_scene("chrome-sphere")
    w_, h_ = 100, 60
    tree = render(sc, sc.default_camera(w_, h_)).tree
    wp = Warper(w_, h_)
    prep = wp.prepare(tree)
    nd = prep.nodes["D"]
    assert not NB.supported(w_, h_)
    a = _img3(dr, NB.reconstruct_normals(wp.ctx, nd), h_, w_)
    b = _img3(dr, _reference(wp.ctx, nd), h_, w_)
    assert np.array_equal(_bits(a), _bits(b))


@pytest.mark.parametrize("n", [96, 13])
def test_upload_rgb_bit_identical_and_sanitised(backend_name, n):
    """The packet upload (n a multiple of 8) and the plain one: NumPy's values, non-finite ones 0
    (and, given the node's ``valid``, invalid ones 0)."""
    from specwarp import backend
    from specwarp.client.decode import upload_rgb

    m = backend.dr_module()
    rng = np.random.default_rng(3)
    host = rng.normal(size=(n, 3)).astype(np.float32)
    host[0, 1], host[5, 0], host[n - 1, 2] = np.nan, np.inf, -np.inf
    flat = m.Float(host.reshape(-1))
    got = np.stack([np.asarray(c.numpy()) for c in upload_rgb(m, flat, n)], -1)
    want = np.where(np.isfinite(host), host, 0.0)
    assert np.array_equal(_bits(got), _bits(want))
    # a node's colour: also 0 where not valid (one pixel valid with a NaN: 0 as well)
    valid = rng.random(n) < 0.6
    valid[0] = True
    got = np.stack([np.asarray(c.numpy()) for c in upload_rgb(m, flat, n, m.Bool(valid))], -1)
    assert np.array_equal(_bits(got), _bits(np.where(valid[:, None], want, 0.0).astype(np.float32)))


def test_block_ray_dirs_bit_identical(backend_name):
    """The root's ray directions in the block layout (``upload.block_ray_dirs``) are
    ``CamParams.ray_dir`` at the pixel centres bit for bit, and its mask is ``valid & (z > 0)``
    (NaN, 0, negative and +inf depths among them)."""
    from specwarp import backend
    from specwarp.camera import Camera
    from specwarp.client.kernels import CamParams, pixel_grid
    from specwarp.client.upload import block_ray_dirs

    m = backend.dr_module()
    cam = Camera.look_at([0.3, 1.7, 4.1], [-0.2, 0.1, -1.0], fov_y_deg=53.0, width=W, height=H)
    cp = CamParams.upload(m, cam)
    rng = np.random.default_rng(5)
    z = rng.uniform(-1.0, 9.0, W * H).astype(np.float32)
    z[::7], z[::11], z[::13] = np.nan, np.inf, 0.0
    valid = rng.random(W * H) < 0.8
    d, ok = block_ray_dirs(m, cp, W, H, m.Float(z), m.Bool(valid))
    _, x, y = pixel_grid(m, W, H)
    want = cp.ray_dir(x, y)
    for c in range(3):
        assert np.array_equal(_bits(d[c].numpy()), _bits(want[c].numpy()))
    with np.errstate(invalid="ignore"):
        assert np.array_equal(ok.numpy(), valid & (z > 0))


def test_frozen_prepare_replays_across_trees(trees):
    """``Warper.prepare`` is a ``dr.freeze`` recording per tree shape: two depth-1 trees of the same
    shape (5 and 2 materials: the number of table entries is in the code) prepared by one warper, each
    twice, equal the instrumented decode bit for bit, and the second tree of a size replays."""
    import drjit as dr

    from specwarp.client import Warper

    fz, ref = Warper(W, H), Warper(W, H, frozen=False)
    for name in ("showcase", "pool", "showcase", "pool"):
        tree = trees[name][1].tree
        a, b = fz.prepare(tree), ref.prepare(tree)
        for p in a.paths:
            for f in ("valid", "key", "P", "dir_in", "rgb", "normal", "pk", "ck", "pn", "spec_old"):
                x, y = getattr(a.nodes[p], f), getattr(b.nodes[p], f)
                assert (x is None) == (y is None), (name, p, f)
                if x is not None:
                    if isinstance(x, tuple):  # (pn: three packet arrays)
                        xv, yv = (np.concatenate([a.numpy() for a in t]) for t in (x, y))
                    else:
                        xv = dr.ravel(x).numpy() if dr.depth_v(x) > 1 else x.numpy()
                        yv = dr.ravel(y).numpy() if dr.depth_v(y) > 1 else y.numpy()
                    same = np.array_equal(_bits(xv), _bits(yv)) if xv.dtype == np.float32 else np.array_equal(xv, yv)
                    assert same, (name, p, f)
        assert np.array_equal(_bits(a.old_composite_k.numpy()), _bits(b.old_composite_k.numpy())), name
    rec = [r.n_recordings for k, r in fz.ctx.recordings.items() if k[0] == "decode"]
    assert sum(rec) == 2, rec  # one per table length: the second tree of each replays


def test_frozen_warp_reads_the_table_entries(trees):
    """The warp reads the material table by select chains among its entries (``Prepared.entries``,
    one recording per table length): frozen warps of two trees of the same shape (5 and 2
    materials), alternately and twice each, give the image and statistics of the instrumented
    warp gathering the table (``entries=None``), and the second warp of each tree replays."""
    from dataclasses import replace

    from specwarp.camera import Camera
    from specwarp.client import Warper

    fz, ref = Warper(W, H), Warper(W, H, frozen=False)
    preps = {}
    for name in ("showcase", "pool"):
        tree = trees[name][1].tree
        preps[name] = (fz.prepare(tree), replace(ref.prepare(tree), entries=None), tree.camera, trees[name][0].scale)
        assert preps[name][0].entries is not None and len(preps[name][0].entries["kind"]) == len(tree.materials)
    assert len(preps["showcase"][0].entries["kind"]) != len(preps["pool"][0].entries["kind"])
    for name in ("showcase", "pool", "showcase", "pool"):
        pa, pb, cam, scale = preps[name]
        c2w = cam.cam_to_world.copy()
        c2w[:3, 3] += 0.03 * scale * cam.right
        new = Camera.from_cam_to_world(c2w, width=W, height=H, fov_y_deg=cam.fov_y_deg)
        ra, rb = fz.warp(pa, new), ref.warp(pb, new)
        assert np.array_equal(_bits(ra.image), _bits(rb.image)), name
        assert ra.converged == rb.converged and ra.iterations == rb.iterations, name
    rec = [r.n_recordings for k, r in fz.ctx.recordings.items() if k[0] != "decode"]
    assert rec and max(rec) == 1, rec  # a recording per stage and table length, replayed
