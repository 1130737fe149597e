"""The wire's loss seen through the client: the warp of a decoded tree against the warp of the float
tree, both against the server's ground truth of the new view (issue 5, "Must show").

Every built-in scene, default encoder settings (log depth, zstd), 320×180, a move of 3% of
``Scene.scale`` sideways and 1.5% up with a 1.5° turn. Tolerance: at most 0.5 dB lost per scene
(the issue's bound); measured at most 0.04 dB (chrome-sphere), so the mean over the scenes must
also stay within 0.1 dB (half-float depth loses up to 0.35 dB here).
"""
from __future__ import annotations

import numpy as np
import pytest

import specwarp  # noqa: F401
from specwarp import wire
from specwarp.server import builtin_scenes
from specwarp.client import reference as study

pytestmark = pytest.mark.slow  # renders every built-in scene twice: ~10 s

W, H = 320, 180


#: the six original scenes (the curved ones have tests of their own); an import error here fails
#: the collection loudly instead of leaving no parameters to run
SCENES = builtin_scenes()[:6]


@pytest.fixture(scope="module")
def psnrs(backend_name):
    """{scene: (PSNR of the float tree's warp, PSNR of the decoded tree's warp)} against ground truth."""
    from specwarp.client import Warper
    from specwarp.server import load_scene, render, render_composite

    warper = Warper(W, H)
    out = {}
    for name in SCENES:
        sc = load_scene(name)
        cam = sc.default_camera(W, H)
        tree = render(sc, cam, depth=1).tree
        cam2 = study.study_motion(cam, sc.scale)
        gt = render_composite(sc, cam2, depth=1)
        dec = wire.decode(wire.encode(tree))
        out[name] = (study.psnr(gt, warper.warp(tree, cam2).image), study.psnr(gt, warper.warp(dec, cam2).image))
    return out


@pytest.mark.parametrize("name", SCENES)
def test_decoded_tree_warps_within_half_a_db(name, psnrs):
    p_float, p_wire = psnrs[name]
    assert np.isfinite(p_float) and p_float > 15, p_float  # the warp itself works on this scene
    assert p_wire >= p_float - 0.5, (name, p_float, p_wire)


def test_mean_warp_loss_is_small(psnrs):
    assert len(SCENES) == 6 and set(psnrs) == set(SCENES), sorted(psnrs)
    loss = [f - w for f, w in psnrs.values()]
    assert np.mean(loss) <= 0.1, psnrs
