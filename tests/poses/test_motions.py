"""Camera motions: magnitudes, scaling to the scene, rigidity, and the trajectory file round trip."""
from __future__ import annotations

import doctest
import json
import math
from types import SimpleNamespace

import numpy as np
import pytest

from specwarp.camera import Camera
from specwarp.poses import motions
from specwarp.poses import MotionError, load_trajectory, make, save_trajectory


def _cam():
    return Camera.look_at([1.0, 2.0, 6.0], [0.0, 0.5, 0.0], width=160, height=90, fov_y_deg=50)


def _angle_deg(a, b):
    return math.degrees(math.acos(np.clip(np.dot(a, b) / np.linalg.norm(a) / np.linalg.norm(b), -1, 1)))


def _rot_angle_deg(c0, c1):
    r = c1.world_to_cam[:3, :3] @ c0.world_to_cam[:3, :3].T
    return math.degrees(math.acos(np.clip((np.trace(r) - 1) / 2, -1, 1)))


class FakeScene:
    """Only what motions use of the server's Scene: ``default_camera(width, height)`` and ``scale``."""

    def __init__(self, scale):
        self.scale = scale

    def default_camera(self, width=640, height=360):
        return _cam().with_size(width, height)


def test_doctests():
    assert doctest.testmod(motions).failed == 0


def test_start_pose_is_the_camera_and_intrinsics_are_kept():
    c = _cam()
    for name in motions.names():
        cams = make(name, c, steps=5, scale=3.0)
        assert len(cams) == 5 and cams[0] == c
        for k in cams:
            assert (k.width, k.height, k.fov_y_deg, k.principal_point) == (160, 90, 50.0, c.principal_point)
            r = k.world_to_cam[:3, :3]
            np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-9)
            assert np.linalg.det(r) == pytest.approx(1.0, abs=1e-9)


@pytest.mark.parametrize("scale", [0.5, 4.0])
def test_translations_scale_with_the_scene(scale):
    c = _cam()
    s = make("sideways", FakeScene(scale), 0.03, width=160, height=90)
    d = s[-1].eye - s[0].eye
    assert np.linalg.norm(d) == pytest.approx(0.03 * scale, rel=1e-9)
    assert _angle_deg(d, c.right) == pytest.approx(0.0, abs=1e-5)
    assert _rot_angle_deg(s[0], s[-1]) == pytest.approx(0.0, abs=1e-5)
    f = make("forward", FakeScene(scale), 0.1, width=160, height=90)
    d = f[-1].eye - f[0].eye
    assert np.linalg.norm(d) == pytest.approx(0.1 * scale, rel=1e-9)
    assert _angle_deg(d, c.forward) == pytest.approx(0.0, abs=1e-5)


def test_turn_is_a_pure_rotation_about_world_up():
    c = _cam()
    t = make("turn", c, 5.0)
    np.testing.assert_allclose(t[-1].eye, c.eye, atol=1e-12)
    assert _rot_angle_deg(c, t[-1]) == pytest.approx(5.0, abs=1e-6)
    # positive yaw turns left: the forward vector rotates towards -right
    assert np.dot(t[-1].forward - c.forward, c.right) < 0


def test_orbit_keeps_the_pivot_fixed_and_on_axis():
    c = _cam()
    scale = 3.0
    pivot = c.eye + c.forward * scale
    o = make("orbit", c, 10.0, scale=scale, steps=4)
    for k in o:
        x, y, dist = k.project(pivot)
        assert (x, y) == pytest.approx((80.0, 45.0), abs=1e-6)
        assert dist == pytest.approx(scale, rel=1e-9)
    assert _rot_angle_deg(c, o[-1]) == pytest.approx(10.0, abs=1e-6)


def test_sideways_turn_matches_its_definition():
    c = _cam()
    k = make("sideways-turn", c, 0.03, scale=2.0)[-1]
    assert np.linalg.norm(k.eye - c.eye) == pytest.approx(0.06, rel=1e-9)
    assert _rot_angle_deg(c, k) == pytest.approx(2.0, abs=1e-6)


def test_head_motion_has_typical_head_speeds():
    c = _cam()
    scale = 4.0  # the subject 4 scene units away stands for VIEW_DISTANCE_M metres
    m_per_unit = motions.VIEW_DISTANCE_M / scale
    cams = make("head", c, 1.0, scale=scale, steps=6)
    ts = motions.times("head", 6)
    assert ts[0] == 0.0 and ts[-1] == pytest.approx(0.150)
    speeds, rates = [], []
    for a, b, ta, tb in zip(cams, cams[1:], ts, ts[1:]):
        speeds.append(np.linalg.norm(b.eye - a.eye) * m_per_unit / (tb - ta))
        rates.append(_rot_angle_deg(a, b) / (tb - ta))
    # 0.1-0.3 m/s translation and 30-100 °/s rotation: a typical head (the neck pivot adds a little)
    assert all(0.1 < s < 0.3 for s in speeds), speeds
    assert all(30 < r < 100 for r in rates), rates
    # double magnitude = double the rotation over the window
    a1 = _rot_angle_deg(c, cams[-1])
    a2 = _rot_angle_deg(c, make("head", c, 2.0, scale=scale)[-1])
    assert a2 == pytest.approx(2 * a1, rel=0.02)


def test_trajectory_file_round_trip(tmp_path):
    c = _cam().with_principal_point(70.0, 40.0)
    cams = make("head", c, 1.0, scale=3.0, steps=5)
    ts = motions.times("head", 5)
    p = tmp_path / "trajectory.json"
    save_trajectory(p, cams, ts)
    data = json.loads(p.read_text())
    assert isinstance(data, list) and len(data) == 5 and data[0]["t"] == 0.0 and "view_matrix" in data[0]
    t2, c2 = load_trajectory(p)
    assert t2 == pytest.approx(ts)
    for a, b in zip(cams, c2):
        np.testing.assert_allclose(a.world_to_cam, b.world_to_cam, atol=1e-12)
        assert a.principal_point == b.principal_point and a.width == b.width
    # the {"poses": [...]} form and eye/target/up cameras are accepted
    p.write_text(json.dumps({"poses": [{"t": 0, "width": 8, "height": 8, "fov_y_deg": 40,
                                         "eye": [0, 0, 1], "target": [0, 0, 0]}]}))
    t3, c3 = load_trajectory(p)
    assert t3 == [0.0] and c3[0].eye.tolist() == [0, 0, 1]


@pytest.mark.parametrize(
    "content,match",
    [
        ("not json", "not valid JSON"),
        ("[]", "non-empty"),
        ('[{"width": 8, "height": 8, "fov_y_deg": 40, "eye": [0,0,1], "target": [0,0,0]}]', r"poses\[0\]\.t: missing"),
        ('[{"t": 0, "width": 8, "height": 8, "fov_y_deg": 400, "eye": [0,0,1], "target": [0,0,0]}]', r"poses\[0\].*fov_y_deg"),
        ('[{"t": 1, "width": 8, "height": 8, "fov_y_deg": 40, "eye": [0,0,1], "target": [0,0,0]},'
         ' {"t": 0, "width": 8, "height": 8, "fov_y_deg": 40, "eye": [0,0,1], "target": [0,0,0]}]', "non-decreasing"),
        ('[{"t": "x", "width": 8, "height": 8, "fov_y_deg": 40, "eye": [0,0,1], "target": [0,0,0]}]', r"poses\[0\]\.t"),
    ],
)
def test_bad_trajectory_files(tmp_path, content, match):
    p = tmp_path / "t.json"
    p.write_text(content)
    with pytest.raises(MotionError, match=match):
        load_trajectory(p)
    with pytest.raises(MotionError, match="cannot read"):
        load_trajectory(tmp_path / "missing.json")


def test_bad_arguments():
    c = _cam()
    with pytest.raises(MotionError, match="^motion:"):
        make("spin", c)
    with pytest.raises(MotionError, match="^magnitude:"):
        make("turn", c, float("nan"))
    with pytest.raises(MotionError, match="^steps:"):
        make("turn", c, steps=1)
    with pytest.raises(MotionError, match="^scale:"):
        make("sideways", c, scale=-1.0)
    with pytest.raises(MotionError, match="^scene_or_camera:"):
        make("turn", SimpleNamespace())
