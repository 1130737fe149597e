"""The wire's loss seen through the client: the warp of a decoded tree against the warp of the float
tree, both against the server's ground truth of the new view (issue 5, "Must show").

Every built-in scene, default encoder settings (log depth, zstd), 160×90, a move of 3% of
``Scene.scale`` sideways and 1.5% up with a 1.5° turn. Tolerance: at most 0.5 dB lost.
"""
from __future__ import annotations

import numpy as np
import pytest

import specwarp  # noqa: F401
from specwarp import Camera, wire
from specwarp.wire import study

W, H = 160, 90


def moved(cam: Camera, scale: float) -> Camera:
    c2w = cam.cam_to_world.copy()
    c2w[:3, 3] += 0.03 * scale * c2w[:3, 0] + 0.015 * scale * c2w[:3, 1]
    a = np.radians(1.5)
    rot = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
    c2w[:3, :3] = c2w[:3, :3] @ rot
    return Camera.from_cam_to_world(c2w, width=cam.width, height=cam.height, fov_y_deg=cam.fov_y_deg, near=cam.near, far=cam.far)


@pytest.fixture(scope="module")
def warper(backend_name):
    from specwarp.client import Warper

    return Warper(W, H)


def _scenes():
    try:
        from specwarp.server import builtin_scenes

        return builtin_scenes()
    except ImportError:  # the server area is not merged
        return []


@pytest.mark.parametrize("name", _scenes())
def test_decoded_tree_warps_within_half_a_db(name, warper, backend_name):
    from specwarp.server import load_scene, render, render_composite

    sc = load_scene(name)
    cam = sc.default_camera(W, H)
    tree = render(sc, cam, depth=1).tree
    cam2 = moved(cam, sc.scale)
    gt = render_composite(sc, cam2, depth=1)
    data = wire.encode(tree)
    dec = wire.decode(data)
    p_float = study.psnr(gt, warper.warp(tree, cam2).image)
    p_wire = study.psnr(gt, warper.warp(dec, cam2).image)
    assert np.isfinite(p_float) and p_float > 15, p_float  # the warp itself works on this scene
    assert p_wire >= p_float - 0.5, (name, p_float, p_wire)
