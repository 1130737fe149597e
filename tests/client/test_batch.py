"""``Warper.warp_many`` (specwarp.client.batch): the batched exposure of S sample cameras.

Scene ``pool`` at 160x90 (planar reflection + refraction), a depth-1 tree, S = 4 thin-lens samples
(lens radius 0.03·d focused at the median depth d, as docs/apps.md).

* ``fill="each"`` (default) is the computation of S single warps: equal to the mean of S
  ``Warper.warp`` calls to 1e-5 (float32 summation order), with the same per-sample statistics;
  ``mean=False`` gives each of them; ``Warper(frozen=True)`` (``dr.freeze`` replays) the same.
* ``fill="once"`` (hole filling shared by the samples): equal to that mean to 1e-4 on every pixel
  where no sample needs hole filling (root found, every needed child converged; "needed" taken from
  the renderer's own tree of the sample camera, so the check does not use the code under test),
  and within 1 dB of the single warps' PSNR against the renderer's ground truth (the mean of the S
  renders; measured 0.2–0.8 dB lower at 320x180, docs/apps.md).
* Bad input is a ``WarpError`` (``AppError`` through the applications) naming the field; never NaN.
"""
from __future__ import annotations

import numpy as np
import pytest

W, H, S = 160, 90, 4


@pytest.fixture(scope="session")
def batch_setup(backend_name):
    from specwarp.apps.rig import Exposure
    from specwarp.apps.views import scene_depth
    from specwarp.client import Warper
    from specwarp.server import load_scene, render

    scene = load_scene("pool")
    tree = render(scene, scene.default_camera(W, H), depth=1).tree
    d = scene_depth(tree)
    cams = Exposure(samples=S, aperture=0.03 * d, focus_distance=d).cameras(tree.camera)
    gts = [render(scene, c, depth=1) for c in cams]
    warper = Warper(W, H, frozen=False)  # the instrumented path (test_frozen_batch_equals_instrumented)
    prep = warper.prepare(tree)
    singles = [warper.warp(prep, c, return_nodes=True) for c in cams]
    # pixels where no sample needs hole filling: the root found, and each child the renderer's tree
    # has there (a root hit with that child) converged
    # (not within a pixel of where the renderer's child masks change: there the warp's own root
    # material, read through its flow, may differ from the renderer's)
    complete = np.ones((H, W), bool)
    for r, g in zip(singles, gts):
        ok = r.nodes["D"][1].copy()
        for p in ("R", "T"):
            need = g.tree.nodes[p].valid
            ok &= (r.nodes[p][1] | ~need) & ~_near_change(need)
        complete &= ok
    return warper, prep, cams, gts, singles, complete


def _near_change(mask):
    """Pixels whose 3x3 neighbourhood (edge-clamped) holds both values of ``mask``."""
    pad = np.pad(mask, 1, mode="edge")
    lo = np.ones_like(mask)
    hi = np.zeros_like(mask)
    for dy in range(3):
        for dx in range(3):
            win = pad[dy:dy + mask.shape[0], dx:dx + mask.shape[1]]
            lo &= win
            hi |= win
    return hi & ~lo


def _psnr(ref, img):
    from specwarp.metrics import psnr

    return psnr(ref, img)


def test_per_sample_fill_is_the_mean_of_single_warps(batch_setup):
    warper, prep, cams, _, singles, _ = batch_setup
    r = warper.warp_many(prep, cams)
    np.testing.assert_allclose(r.image, np.mean([s.image for s in singles], axis=0), atol=1e-5)
    assert r.fill == "each" and len(r.sample_ms) == S
    for p, v in singles[1].converged.items():
        assert r.converged[p][1] == pytest.approx(v, abs=1e-9)
        assert r.holes[p][1] == pytest.approx(singles[1].holes[p], abs=1e-9)
    for p, v in singles[1].iterations.items():
        assert r.iterations[p][1] == pytest.approx(v, rel=1e-6)
    many = warper.warp_many(prep, cams, mean=False)
    assert many.image is None and len(many.images) == S
    for img, s in zip(many.images, singles):
        np.testing.assert_allclose(img, s.image, atol=1e-5)


def test_shared_fill_equals_single_warps_where_nothing_is_filled(batch_setup):
    warper, prep, cams, gts, singles, complete = batch_setup
    mean_single = np.mean([s.image for s in singles], axis=0)
    r = warper.warp_many(prep, cams, fill="once")
    assert r.fill == "once"
    assert complete.mean() > 0.7, "the comparison should cover most pixels"
    np.testing.assert_allclose(r.image[complete], mean_single[complete], atol=1e-4)
    assert np.isfinite(r.image).all() and r.image.shape == (H, W, 3)
    assert 0.9 < r.coverage <= 1.0


def test_shared_fill_quality_against_ground_truth(batch_setup):
    warper, prep, cams, gts, singles, _ = batch_setup
    gt = np.mean([g.composite for g in gts], axis=0)
    mean_single = np.mean([s.image for s in singles], axis=0)
    r = warper.warp_many(prep, cams, fill="once")
    assert _psnr(gt, r.image) >= _psnr(gt, mean_single) - 1.0


def test_frozen_batch_equals_instrumented(batch_setup):
    """``Warper(frozen=True)``: the per-sample stages replayed by ``dr.freeze`` give the same mean
    (1e-5), also on a second batch with other cameras (replays, not the recording)."""
    from specwarp.client import Warper

    warper, prep, cams, _, _, _ = batch_setup
    wf = Warper(W, H, frozen=True)
    from specwarp.server import load_scene, render

    scene = load_scene("pool")
    tree = render(scene, scene.default_camera(W, H), depth=1).tree
    prep_f = wf.prepare(tree)
    for cs, fill in ((cams, "each"), (cams[::-1][:3], "each"), (cams, "once"), (cams[:2], "once")):
        a = wf.warp_many(prep_f, cs, fill=fill)
        b = warper.warp_many(prep, cs, fill=fill)
        assert a.frozen and not b.frozen
        np.testing.assert_allclose(a.image, b.image, atol=1e-5)
        for k in b.converged:
            assert a.converged[k] == pytest.approx(b.converged[k])


def test_naive_and_none(batch_setup):
    warper, prep, cams, _, _, _ = batch_setup
    none = warper.warp_many(prep, cams, method="none")
    np.testing.assert_allclose(none.image, warper.warp(prep, cams[0], method="none").image, atol=1e-6)
    naive_single = np.mean([warper.warp(prep, c, method="naive").image for c in cams], axis=0)
    naive = warper.warp_many(prep, cams, method="naive")
    np.testing.assert_allclose(naive.image, naive_single, atol=1e-5)
    assert naive.converged["D"][2] == pytest.approx(warper.warp(prep, cams[2], method="naive").converged["D"], abs=1e-9)
    once = warper.warp_many(prep, cams, method="naive", fill="once")
    assert _psnr(naive_single, once.image) > 35.0


def test_bad_input_is_a_clear_error(batch_setup):
    from specwarp.apps.rig import AppError
    from specwarp.apps.views import expose
    from specwarp.errors import WarpError

    warper, prep, cams, _, _, _ = batch_setup
    with pytest.raises(WarpError, match="cameras: expected at least one camera"):
        warper.warp_many(prep, [])
    with pytest.raises(WarpError, match=r"cameras\[1\]: expected size 160x90"):
        warper.warp_many(prep, [cams[0], cams[1].with_size(80, 45)])
    with pytest.raises(WarpError, match="cameras: expected a sequence"):
        warper.warp_many(prep, 3)
    with pytest.raises(WarpError, match="prepared: expected the result of Warper.prepare"):
        warper.warp_many("tree.exr", cams)
    for kw, field in ((dict(method="fast"), "method"), (dict(solver="x"), "solver"), (dict(fill="x"), "fill")):
        with pytest.raises(WarpError, match=f"^{field}: expected"):
            warper.warp_many(prep, cams, **kw)
    with pytest.raises(AppError, match="samples: expected at least one"):
        expose(warper, prep, [])
    with pytest.raises(WarpError, match=r"cameras\[0\]: expected size"):
        expose(warper, prep, [cams[0].with_size(80, 45)])


def test_depth2_batch_parity_with_single_warps(backend_name):
    """A depth-2 glass torus (refracted internal nodes: the old-subtree rules of
    ``composite.unverified_subtree``): ``mean=False`` gives each single warp's image (1e-5), and
    ``fill="once"`` of one camera equals the single warp (1e-4) wherever the root and every needed
    node were found: an internal child whose own child is missing (or whose normals are unsure)
    takes its old subtree in both, so it counts as complete, not as a hole to fill. (A node read at
    an unverified candidate, Δ ≥ ε, shares its pixel with its neighbours' fill in a single warp,
    ``options.UNVERIFIED_SHARE``; ``fill="once"`` has no per-sample fill and keeps the candidate.)"""
    from specwarp.client import Warper
    from specwarp.poses.motions import make
    from specwarp.server import load_scene, render

    scene = load_scene("glass-torus", environment="ambient")
    cams = [make("head", scene, 1.0, width=W, height=H)[-1], make("sideways", scene, 0.03, width=W, height=H)[-1]]
    tree = render(scene, scene.default_camera(W, H), depth=2).tree
    warper = Warper(W, H, frozen=False)
    prep = warper.prepare(tree)
    singles = [warper.warp(prep, c, return_nodes=True, return_flows=True) for c in cams]
    many = warper.warp_many(prep, cams, mean=False)
    for img, s in zip(many.images, singles):
        np.testing.assert_allclose(img, s.image, atol=1e-5)
    for cam, s in zip(cams, singles):
        once = warper.warp_many(prep, [cam], fill="once").image
        ok = s.nodes["D"][1].copy()
        for p in s.delta:  # every specular node, R, T and their children
            ok &= s.nodes[p][1] | ~np.isfinite(s.delta[p])  # found where solved
        assert ok.mean() > 0.5
        np.testing.assert_allclose(once[ok], s.image[ok], atol=1e-4)
