import json
import math

import numpy as np
import pytest

from specwarp import Camera, CameraError


def cam(**kw):
    d = dict(width=160, height=90, fov_y_deg=45.0)
    d.update(kw)
    return Camera.look_at([1.0, 2.0, 5.0], [0.0, 0.5, 0.0], [0, 1, 0], **d)


def test_target_projects_to_centre_and_distance():
    c = cam()
    x, y, d = c.project([0.0, 0.5, 0.0])
    assert abs(x - 80) < 1e-9 and abs(y - 45) < 1e-9
    assert abs(d - np.linalg.norm([1.0, 1.5, 5.0])) < 1e-12


def test_pixel_conventions_y_down_x_right():
    c = Camera.look_at([0, 0, 0], [0, 0, -1], [0, 1, 0], width=100, height=100, fov_y_deg=90)
    # tan(45°) = 1: a point at (1, 1, -1) (right, up) lands at the top-right corner
    x, y, _ = c.project([1.0, 1.0, -1.0])
    assert abs(x - 100) < 1e-9 and abs(y - 0) < 1e-9
    _, d = c.ray(50.0, 50.0)
    assert np.allclose(d, [0, 0, -1])


def test_unproject_project_roundtrip():
    c = cam()
    rng = np.random.default_rng(0)
    x = rng.uniform(0, 160, 100)
    y = rng.uniform(0, 90, 100)
    dist = rng.uniform(0.5, 50, 100)
    p = c.unproject(x, y, dist)
    q = c.project(p)
    assert np.allclose(q[:, 0], x, atol=1e-9) and np.allclose(q[:, 1], y, atol=1e-9)
    assert np.allclose(q[:, 2], dist, atol=1e-9)


def test_view_matrix_is_opengl():
    c = cam()
    m = c.world_to_cam
    assert np.allclose(m @ np.r_[c.eye, 1.0], [0, 0, 0, 1])
    fwd = m[:3, :3] @ c.forward
    assert np.allclose(fwd, [0, 0, -1])
    # OpenGL projection maps a point on the axis at distance near to NDC z = -1
    p = c.projection_matrix() @ np.array([0, 0, -c.near, 1.0])
    assert abs(p[2] / p[3] + 1) < 1e-9


def test_json_roundtrip(tmp_path):
    c = cam(near=0.1, far=200)
    f = tmp_path / "c.json"
    c.save(f)
    assert Camera.load(f) == c
    f.write_text(json.dumps({"width": 8, "height": 4, "fov_y_deg": 30, "eye": [0, 0, 1], "target": [0, 0, 0]}))
    c2 = Camera.load(f)
    assert np.allclose(c2.eye, [0, 0, 1])


@pytest.mark.parametrize(
    "patch,field",
    [
        ({"fov_y_deg": 180}, "fov_y_deg"),
        ({"fov_y_deg": 0}, "fov_y_deg"),
        ({"width": 0}, "width"),
        ({"height": -3}, "height"),
        ({"eye": [0, 0, 0]}, "eye/target"),
        ({"up": [0, 0, -1]}, "up"),
        ({"up": [0, 0, 0]}, "up"),
        ({"eye": [float("nan"), 0, 0]}, "eye"),
        ({"near": 10, "far": 1}, "near/far"),
    ],
)
def test_bad_camera_files_name_the_field(tmp_path, patch, field):
    d = {"width": 8, "height": 4, "fov_y_deg": 30, "eye": [0, 0, 1], "target": [0, 0, 0], "up": [0, 1, 0]}
    d.update(patch)
    f = tmp_path / "c.json"
    f.write_text(json.dumps(d))
    with pytest.raises(CameraError, match=field.replace("/", ".")):
        Camera.load(f)


def test_bad_view_matrix(tmp_path):
    f = tmp_path / "c.json"
    f.write_text(json.dumps({"width": 8, "height": 4, "fov_y_deg": 30, "view_matrix": (np.eye(4) * 2).tolist()}))
    with pytest.raises(CameraError, match="view_matrix"):
        Camera.load(f)
    f.write_text("{not json")
    with pytest.raises(CameraError, match="not valid JSON"):
        Camera.load(f)
    f.write_text('{"width": 8, "height": 4, "fov_y_deg": NaN, "eye": [0,0,1], "target": [0,0,0]}')
    with pytest.raises(CameraError, match="fov_y_deg"):
        Camera.load(f)


def test_principal_point_shift_and_projection_matrix():
    c = cam()
    s = c.with_principal_point(90.0, 40.0)
    x, y, _ = s.project([0.0, 0.5, 0.0])
    assert abs(x - 90) < 1e-9 and abs(y - 40) < 1e-9
    rng = np.random.default_rng(1)
    pts = rng.uniform(-2, 2, (50, 3))
    q = s.project(pts)
    clip = (s.projection_matrix() @ np.c_[s.to_camera(pts), np.ones(50)].T).T
    ndc = clip[:, :2] / clip[:, 3:4]
    assert np.allclose((ndc[:, 0] + 1) * 0.5 * s.width, q[:, 0], atol=1e-6)
    assert np.allclose((1 - ndc[:, 1]) * 0.5 * s.height, q[:, 1], atol=1e-6)
    assert Camera.from_dict(s.to_dict()) == s
    assert s.with_size(320, 180).principal_point == (180.0, 80.0)
