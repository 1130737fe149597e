"""The client's schedule (specwarp.client.pipeline): the Stages seam that the error budget's
oracles use, the named statistics, and the fidelity options validated at the Warper."""
from __future__ import annotations

import numpy as np
import pytest

from specwarp.errors import WarpError

from client_scenes import moved

W, H = 96, 56


@pytest.fixture(scope="module")
def pool(backend_name):
    from specwarp.server import load_scene, render

    sc = load_scene("pool")
    cam = sc.default_camera(W, H)
    return sc, cam, render(sc, cam).tree


def test_a_stages_subclass_replaces_the_composite_weights(pool):
    """With every child's composite weight 0 (``NewNode.weight``) and the rigid rule off, the warp
    is the root's own colour hole-filled: exactly ``WarpResult.nodes["D"]``."""
    import drjit as dr

    from specwarp.client import Warper
    from specwarp.client.pipeline import Stages

    class NoChildren(Stages):
        def child(self, ctx, opts, inp, p, parent, rootw, method, solver, sibling=None, parent_delta=False):
            nw = super().child(ctx, opts, inp, p, parent, rootw, method, solver, sibling, parent_delta)
            nw.weight = dr.zeros(ctx.m.Array3f, ctx.n)
            return nw

    sc, cam, tree = pool
    cam2 = moved(cam, sc.scale)
    plain = Warper(W, H, frozen=False, agree_px=0.0)
    wp = Warper(W, H, frozen=False, agree_px=0.0, stages=NoChildren())
    res = wp.warp(wp.prepare(tree), cam2, return_nodes=True)
    assert np.array_equal(res.image, res.nodes["D"][0])
    full = plain.warp(plain.prepare(tree), cam2)
    assert np.abs(full.image - res.image).max() > 0.01  # the pool's water reflects: the children count


def test_named_statistics_give_the_fractions(pool):
    """``converged``/``holes``/``iterations`` per node from the named statistics: fractions in
    [0, 1] that add up, the root's share of valid pixels, iterations within the solver's cap."""
    from specwarp.client import Warper

    sc, cam, tree = pool
    wp = Warper(W, H)
    prep = wp.prepare(tree)
    res = wp.warp(prep, moved(cam, sc.scale))
    assert set(res.converged) == set(prep.paths) == set(res.holes)
    for p in prep.paths:
        assert 0.0 <= res.converged[p] <= 1.0 and res.converged[p] + res.holes[p] == pytest.approx(1.0)
    for p in prep.paths[1:]:
        assert 0.0 <= res.iterations[p] <= wp.iterations("gn", p)
    naive = wp.warp(prep, moved(cam, sc.scale), method="naive")
    assert set(naive.converged) == {"D"} and not naive.iterations
    assert wp.warp(prep, cam, method="none").converged == {}


@pytest.mark.parametrize("kw,field", [({"fallback_deg": -1.0}, "fallback_deg"), ({"agree_px": float("nan")}, "agree_px"),
                                      ({"agree_mode": "both"}, "agree_mode"), ({"max_iter": -1}, "max_iter")])
def test_bad_options_give_typed_errors(backend_name, kw, field):
    from specwarp.client import Warper

    with pytest.raises(WarpError, match=field):
        Warper(W, H, **kw)
