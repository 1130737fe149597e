"""Guard band (issue 12): an overscanned tree, cropped, is the displayed view; after a head turn its
border pixels match the ground truth far better than a tree without one."""
from __future__ import annotations

import numpy as np
import pytest

from specwarp import guardband as G
from specwarp.camera import Camera
from specwarp.errors import CameraError


def test_overscan_geometry_is_a_whole_pixel_window():
    disp = Camera.look_at([0, 1, 5], [0, 0.5, 0], width=200, height=100, fov_y_deg=40).with_principal_point(97.0, 52.0)
    t = G.overscan(disp, 0.1)
    assert (t.width, t.height) == (240, 120)
    assert abs(t.focal_px - disp.focal_px) < 1e-9 * disp.focal_px
    assert G.window(t, disp) == (20, 10)
    # a world point projects to the same pixel, shifted by the window's offset
    p = np.array([[0.3, 0.7, -0.4], [-1.0, 0.2, 1.0]])
    np.testing.assert_allclose(t.project(p)[:, :2] - [20, 10], disp.project(p)[:, :2], atol=1e-9)
    assert G.overscan(disp, 0.0) is disp
    assert G.window(disp, disp) == (0, 0)
    with pytest.raises(CameraError, match="focal length"):
        G.window(t, Camera(100, 50, 60.0, disp.world_to_cam))
    with pytest.raises(CameraError, match="guard_band"):
        G.check_fraction(-0.1)
    with pytest.raises(CameraError, match="guard_band"):
        G.check_fraction(float("nan"))


def test_cropped_overscan_render_is_the_displayed_render(backend_name):
    from specwarp.server import load_scene, render

    sc = load_scene("chrome-sphere")
    disp = sc.default_camera(64, 36)
    t = G.overscan(disp, 0.125)
    x0, y0 = G.window(t, disp)
    big = render(sc, t).composite
    small = render(sc, disp).composite
    assert np.abs(G.crop(big, x0, y0, 64, 36) - small).max() < 1e-4


@pytest.fixture(scope="module")
def turned(backend_name):
    """pool at 128x72, a 7° turn to the left (the left border is new), trees without and with a 0.15 guard band."""
    from specwarp.client import Warper
    from specwarp.poses import motions as MO
    from specwarp.server import load_scene, render

    sc = load_scene("pool")
    cams = MO.make("turn", sc, 7.0, width=128, height=72)
    gt = render(sc, cams[1])
    border = G.border_mask(gt.positions["D"], gt.tree.nodes["D"].valid, ~np.isfinite(gt.tree.nodes["D"].z), cams[1], cams[0])
    out = {}
    for f in (0.0, 0.15):
        tc = G.overscan(cams[0], f)
        w = Warper(tc.width, tc.height)
        prep = w.prepare(render(sc, tc).tree)
        out[f] = {m: G.warp(w, prep, cams[1], method=m, solver="gn") for m in ("ours", "naive")}
    return gt, border, out


@pytest.mark.slow
def test_guard_band_fixes_the_border_after_a_turn(turned):
    """Tolerance: with a guard band the border pixels (13 % of the image) gain ≥ 8 dB and reach
    ≥ 26 dB (measured: ours 16.3 -> 29.0 dB, naive 16.2 -> 29.1; the margin covers the whole 7°
    turn, the rest is the resampling of a 1-spp checker), the other pixels are not worse (within
    0.1 dB) and the whole image gains ≥ 1.5 dB (measured +2.2 and +2.4 dB)."""
    from specwarp.metrics import psnr

    gt, border, out = turned
    ref = gt.composite
    assert 0.05 < border.mean() < 0.2 and border[:, :8].mean() > 0.9 and not border[:, -8:].any()
    for m in ("ours", "naive"):
        off, on = out[0.0][m].image, out[0.15][m].image
        assert on.shape == off.shape == ref.shape
        b_off, b_on = psnr(ref, off, border), psnr(ref, on, border)
        assert b_on >= 26.0 and b_on >= b_off + 8.0, (m, b_off, b_on)
        assert psnr(ref, on, ~border) >= psnr(ref, off, ~border) - 0.1, m
        assert psnr(ref, on) >= psnr(ref, off) + 1.5, m


@pytest.mark.slow
def test_guard_band_crops_nodes_and_flows(turned):
    gt, border, out = turned
    from specwarp.client import Warper
    from specwarp.poses import motions as MO
    from specwarp.server import load_scene, render

    sc = load_scene("pool")
    cams = MO.make("turn", sc, 7.0, width=128, height=72)
    tc = G.overscan(cams[0], 0.15)
    w = Warper(tc.width, tc.height)
    prep = w.prepare(render(sc, tc).tree)
    res = G.warp(w, prep, cams[1], method="ours", return_nodes=True, return_flows=True)
    assert res.image.shape == (72, 128, 3)
    assert all(rgb.shape == (72, 128, 3) and v.shape == (72, 128) for rgb, v in res.nodes.values())
    assert all(f.shape == (72, 128, 2) for f in res.flows.values())
    # flows are in the tree's (overscanned) pixel coordinates: a left turn reads further left there
    x0, _ = G.window(tc, cams[1])
    assert np.nanmedian(res.flows["D"][..., 0]) < x0 + 64


def test_streaming_frames_carry_the_guard_band(backend_name):
    """serve/simulate render the trees overscanned (on by default); the wire carries the rendered
    camera, from which the client finds the displayed window."""
    from specwarp.streaming.render import SceneRenderer
    from specwarp.streaming.server import ServerConfig, ServerConfigError, tree_size
    from specwarp.streaming.simulate import SimConfig
    from specwarp.wire import decode

    assert ServerConfig().guard_band == SimConfig().guard_band == G.DEFAULT_GUARD_BAND > 0
    r = SceneRenderer("pool", 64, 36, guard_band=0.125)
    payload, cam, _ = r.render_encode(r.info.camera)
    tree = decode(payload)
    assert (tree.camera.width, tree.camera.height) == r.tree_size == tree_size(64, 36, 0.125) == (cam.width, cam.height)
    assert G.window(tree.camera, r.info.camera) == G.margins(64, 36, 0.125)
    with pytest.raises(ServerConfigError, match="guard_band"):
        ServerConfig(guard_band=0.9).validate()
