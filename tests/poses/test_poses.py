"""specwarp.poses: one meaning per motion name (eval, streaming, the trajectory file), the timed
playback of a motion against :func:`make`'s poses, and the one interpolation (slerp halfway)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from specwarp.camera import Camera
from specwarp.poses import LOOPS, MOTIONS, interpolate_camera, make, pose_source, timed, times
from specwarp.poses.trajectory import Trajectory, TrajectoryError, parse_poses

CAM = Camera.look_at([0.3, 1.2, 4.0], [0.0, 0.5, 0.0], width=64, height=36, fov_y_deg=40)


def test_names_never_overlap():
    assert not set(LOOPS) & set(MOTIONS)


@pytest.mark.parametrize("name", list(MOTIONS))
def test_a_motion_played_in_time_is_the_motion(name):
    """``timed`` (what ``--trajectory head`` plays) passes through ``make``'s poses at ``times`` and
    holds the end pose afterwards; ``pose_source`` gives the same."""
    cams = make(name, CAM, None, steps=4, scale=4.0)
    src, src2 = timed(name, CAM, 4.0), pose_source(name, CAM, 4.0, 5.0, 4.0)
    for c, t in zip(cams, times(name, 4)):
        np.testing.assert_allclose(src(t).world_to_cam, c.world_to_cam, atol=1e-12)
        np.testing.assert_allclose(src2(t).world_to_cam, c.world_to_cam, atol=1e-12)
    np.testing.assert_allclose(src(10.0).world_to_cam, cams[-1].world_to_cam, atol=1e-12)
    assert src(-1.0) == CAM


def test_interpolation_halfway_and_intrinsics():
    end = make("turn", CAM, 10.0, scale=4.0)[-1]
    end = Camera.from_cam_to_world(end.cam_to_world, width=64, height=36, fov_y_deg=50.0)
    mid = interpolate_camera(CAM, end, 0.5)
    rel = mid.cam_to_world[:3, :3] @ CAM.cam_to_world[:3, :3].T  # the rotation from the start
    ang = math.degrees(math.acos(np.clip((np.trace(rel) - 1) / 2, -1, 1)))
    assert ang == pytest.approx(5.0, abs=1e-9) and mid.fov_y_deg == pytest.approx(45.0)
    np.testing.assert_allclose(mid.eye, CAM.eye, atol=1e-12)
    tr = Trajectory((0.0, 2.0), (CAM, end))  # a trajectory file interpolates with the same function
    assert tr(1.0) == mid


def test_one_parser_for_every_form():
    d = CAM.to_dict()
    a = parse_poses([{"t": 0, **d}, {"t": 1, **d}])
    b = parse_poses({"poses": [{"t": 0, **d}, {"t": 1, **d}]})
    c = parse_poses({"samples": [{"t": 0, "camera": d}, {"t": 1, "camera": d}]})
    assert a[0] == b[0] == c[0] == [0.0, 1.0]
    with pytest.raises(TrajectoryError, match=r"poses\[1\]\.t: expected non-decreasing"):
        parse_poses([{"t": 1, **d}, {"t": 0, **d}])
