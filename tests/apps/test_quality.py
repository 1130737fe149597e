"""Each application from one ray tree against the renderer's ground truth (the same sample cameras
rendered and averaged) and against the same application done by ``naive`` warping.

Scene ``pool`` at 160x90 (water: planar reflection and refraction over tiles), depth-1 tree, rig sizes
of :mod:`specwarp.apps.compare` (fractions of the median depth d: ipd 0.03·d, lens radius 0.03·d
focused at d, motion 3 % of d plus 2°), S = 6 samples per eye (small, for CI time; the table in
docs/apps.md uses S = 16 at 320x180).

Tolerances: ``ours`` within the whole-image PSNR floor below of the ground truth, and ``ours`` at
least as good as ``naive`` over the specular pixels (the paper's claim); a margin of 0.0 dB, the
claim itself, not a tuned number.
"""
from __future__ import annotations

import numpy as np
import pytest

pytestmark = pytest.mark.slow  # renders pool with 6 exposures and their ground truth: ~8 s of setup

SCENE = "pool"
W, H = 160, 90
S = 6
# whole-image PSNR floor (dB) of `ours` against ground truth, per case (measured values are in
# docs/apps.md; the floor is several dB below them, so that the test catches a broken rig or
# averaging — a wrong lens shear or eye side costs far more — without flaking on noise)
PSNR_FLOOR = 24.0


@pytest.fixture(scope="session")
def apps_setup(backend_name):
    from specwarp.apps.views import prepare
    from specwarp.client import Warper
    from specwarp.server import load_scene, render

    scene = load_scene(SCENE)
    tree = render(scene, scene.default_camera(W, H), depth=1).tree
    warper = Warper(W, H, frozen=False)  # (the instrumented path: test_frozen_* compare with it)
    return scene, tree, warper, prepare(warper, tree)


@pytest.fixture(scope="session")
def case_results(apps_setup):
    from specwarp.apps.compare import run_case, standard_cases

    scene, tree, warper, prep = apps_setup
    out = {}
    for case in standard_cases(tree, samples=S, names=("stereo", "dof", "motion-blur", "stereo+dof+motion", "multiview")):
        out[case.name] = run_case(scene, tree, warper, case, prepared=prep)
    return out


@pytest.mark.parametrize("name", ["stereo", "multiview", "dof", "motion-blur", "stereo+dof+motion"])
def test_application_matches_ground_truth_and_beats_naive(case_results, name):
    r = case_results[name]
    ours, naive = r.metrics["ours"], r.metrics["naive"]
    assert r.specular.any(), "the scene must have specular pixels in every view"
    for imgs in r.images.values():
        for img in imgs:
            assert img.shape == (H, W, 3) and np.isfinite(img).all()
    assert ours["psnr"] >= PSNR_FLOOR, r.metrics
    assert ours["psnr_specular"] >= naive["psnr_specular"], r.metrics
    assert ours["psnr"] >= naive["psnr"] - 0.5, r.metrics


def test_stereo_eyes_differ_and_sides_are_not_swapped(case_results):
    """The left eye's warp must match the left ground truth better than the right one does."""
    from specwarp.metrics import psnr

    r = case_results["stereo"]
    (gl, gr), (left, right) = r.gt, r.images["ours"]
    assert psnr(gl.image, left) > psnr(gr.image, left) + 1.0
    assert psnr(gr.image, right) > psnr(gl.image, right) + 1.0


def test_dof_blurs_off_focus_and_keeps_the_focus_plane(case_results, apps_setup):
    """Depth of field must blur: the mean of the lens warps differs from the pinhole warp, and
    matches the ground-truth lens average far better than the pinhole image does."""
    from specwarp.metrics import psnr

    _, tree, warper, prep = apps_setup
    r = case_results["dof"]
    pinhole = warper.warp(prep.prepared, tree.camera, method="ours").image
    assert psnr(r.reference, r.images["ours"][0]) > psnr(r.reference, pinhole) + 1.0


def test_batched_exposure_equals_the_mean_of_single_warps(apps_setup):
    """The batched exposure (``Warper.warp_many``, one prepare) and the unbatched one
    (``batch=False``: S warps of the prepared tree, the sum kept in Dr.Jit) give the mean of
    independent ``Warper.warp(tree, camera)`` calls (tolerance 1e-5, float32 summation order);
    more in tests/client/test_batch.py."""
    from specwarp.apps.rig import Exposure
    from specwarp.apps.views import expose, scene_depth

    _, tree, warper, prep = apps_setup
    d = scene_depth(tree)
    cams = Exposure(samples=3, aperture=0.03 * d, focus_distance=d).cameras(tree.camera)
    single = np.mean([warper.warp(tree, c).image for c in cams], axis=0)
    for batch in (True, False):
        np.testing.assert_allclose(expose(warper, prep.prepared, cams, batch=batch).image, single, atol=1e-5)


def test_new_sample_cameras_compile_no_new_kernels(apps_setup):
    """Sample cameras, S and the lens are data (STYLE 9): after one exposure, another with other
    cameras, another S and another aperture/focus compiles no kernel (``dr.kernel_history``)."""
    import drjit as dr

    from specwarp.apps.rig import Exposure
    from specwarp.apps.views import expose, scene_depth

    _, tree, warper, prep = apps_setup
    d = scene_depth(tree)
    expose(warper, prep.prepared, Exposure(samples=2, aperture=0.03 * d, focus_distance=d).cameras(tree.camera))
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    try:
        dr.kernel_history()  # clear
        expose(warper, prep.prepared, Exposure(samples=3, aperture=0.05 * d, focus_distance=0.8 * d).cameras(tree.camera))
        jit = [k for k in dr.kernel_history() if k["type"] == dr.KernelType.JIT]
    finally:
        dr.set_flag(dr.JitFlag.KernelHistory, False)
    assert jit, "expected the warps to launch kernels"
    assert not [k for k in jit if not k["cache_hit"]], "a new sample camera compiled a kernel"


def test_frozen_warper_gives_the_same_exposure(apps_setup):
    """The CLI uses ``Warper(frozen=True)`` (dr.freeze replay) for multi-sample exposures: same
    image as the instrumented warper (tolerance 1e-5)."""
    from specwarp.apps.rig import Exposure
    from specwarp.apps.views import expose, prepare, scene_depth
    from specwarp.client import Warper

    _, tree, warper, prep = apps_setup
    d = scene_depth(tree)
    cams = Exposure(samples=3, aperture=0.03 * d, focus_distance=d).cameras(tree.camera)
    wf = Warper(W, H, frozen=True)
    frozen = expose(wf, prepare(wf, tree).prepared, cams).image
    np.testing.assert_allclose(frozen, expose(warper, prep.prepared, cams).image, atol=1e-5)
