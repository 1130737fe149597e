"""specwarp.roundtrip, the one frame pipeline: each stage is the thing it names (the wire round trip
is decode(encode(tree)) with its byte count; a method label is the client's method and solver; a
score is specwarp.metrics'), and ``warp_and_score`` ranks ours above the stale frame on a mirror."""
from __future__ import annotations

import numpy as np
import pytest

W, H = 48, 32


@pytest.fixture(scope="module")
def frame(backend_name):
    from specwarp.poses import make
    from specwarp.roundtrip import Renderer

    r = Renderer(depth=1)
    sc = r.scene("chrome-sphere")
    cams = make("sideways", sc, None, width=W, height=H)
    (old, t_old), (new, _) = r.render(sc, cams[0]), r.render(sc, cams[-1])
    assert t_old > 0 and r.scene("chrome-sphere") is sc  # the scene is loaded once
    return sc, cams, old, new


def test_stages_are_what_they_name(frame):
    from specwarp import metrics, wire
    from specwarp.client import Warper
    from specwarp.roundtrip import METHODS, psnr_pair, transmit, warp, warper_for

    sc, cams, old, new = frame
    tree, nbytes = transmit(old.tree)
    assert nbytes == len(wire.encode(old.tree)) and tree.paths == old.tree.paths
    np.testing.assert_array_equal(tree.nodes["D"].z, wire.decode(wire.encode(old.tree)).nodes["D"].z)
    cache: dict = {}
    warper = warper_for(cache, W, H, "chrome-sphere")
    assert warper_for(cache, W, H, "chrome-sphere") is warper and warper_for(cache, W, H, "pool") is not warper
    prep = warper.prepare(tree)
    ref, spec = new.composite, new.tree.root_specular_mask()
    for label, (method, solver) in METHODS.items():
        a = warp(warper, prep, cams[-1], label).image
        b = Warper(W, H).warp(tree, cams[-1], method=method, **({"solver": solver} if solver else {})).image
        np.testing.assert_array_equal(a, b)
        assert psnr_pair(ref, a, spec) == (metrics.psnr(ref, a), metrics.psnr(ref, a, spec))
    assert psnr_pair(ref, ref, np.zeros_like(spec)) == (metrics.PSNR_CAP, None)


def test_warp_and_score(frame):
    from specwarp import metrics
    from specwarp.roundtrip import warp_and_score, warper_for

    sc, cams, old, new = frame
    warper = warper_for({}, W, H)
    prep = warper.prepare(old.tree)
    ref, spec = new.composite, new.tree.root_specular_mask()
    stale = warp_and_score(warper, prep, cams[-1], "none", ref, spec, repeats=1)
    assert stale.metrics == metrics.all_metrics(ref, stale.image, spec)  # the score is specwarp.metrics'
    assert np.abs(stale.image - old.composite).mean() < 0.02  # "none" shows the old frame (the client's composite of it)
    ours = warp_and_score(warper, prep, cams[-1], "ours-gn", ref, spec, repeats=2)
    assert ours.metrics["psnr_spec"] > stale.metrics["psnr_spec"] + 1.0  # chrome sphere, 3 % sideways: ours moves the reflection (+2.5 dB)
    assert set(ours.to_json()) >= {"psnr", "psnr_spec", "timings_ms", "total_ms", "wall_ms", "converged"}
