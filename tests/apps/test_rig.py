"""Camera-rig geometry of the applications against closed forms (no renderer, no warp)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from specwarp.apps import images
from specwarp.apps.rig import (
    AppError,
    Exposure,
    eye_offsets,
    fibonacci_disk,
    interpolate_camera,
    lens_cameras,
    multiview_cameras,
    path_cameras,
    shifted_pinhole,
    shutter_times,
    stereo_cameras,
)
from specwarp.camera import Camera
from specwarp.poses.interpolate import quaternion_to_rotation, rotation_to_quaternion, slerp


@pytest.fixture
def cam() -> Camera:
    return Camera.look_at([0.3, 1.2, 4.0], [0.0, 0.5, 0.0], [0, 1, 0], width=160, height=90, fov_y_deg=40)


def plane_points(camera: Camera, depth: float, n: int = 50, seed: int = 0) -> np.ndarray:
    """World points at view depth ``depth`` (Z = −depth in camera space) spread over the image."""
    rng = np.random.default_rng(seed)
    x = rng.uniform(0, camera.width, n)
    y = rng.uniform(0, camera.height, n)
    f, cx, cy = camera.intrinsics()
    pc = np.stack([(x - cx) / f * depth, (cy - y) / f * depth, -np.full(n, depth)], -1)
    return pc @ camera.cam_to_world[:3, :3].T + camera.eye


def test_shifted_pinhole_keeps_the_plane_and_has_the_closed_form_parallax(cam):
    f = cam.focal_px
    for dx, dy, d_plane in [(0.05, 0.0, 3.0), (-0.02, 0.03, 5.5), (0.1, -0.07, 1.7)]:
        moved = shifted_pinhole(cam, dx, dy, d_plane)
        # eye moved along the camera's own axes, rotation unchanged
        np.testing.assert_allclose(moved.eye, cam.eye + dx * cam.right + dy * cam.up, atol=1e-12)
        np.testing.assert_allclose(moved.world_to_cam[:3, :3], cam.world_to_cam[:3, :3], atol=1e-12)
        # points of the plane keep their pixels (tolerance 1e-8 px)
        p = plane_points(cam, d_plane)
        np.testing.assert_allclose(moved.project(p)[:, :2], cam.project(p)[:, :2], atol=1e-8)
        # a point at another view depth d moves by f·(dx, −dy)·(1/F − 1/d) pixels
        for d in (1.0, 2.5, 9.0):
            q = plane_points(cam, d, n=20, seed=1)
            shift = moved.project(q)[:, :2] - cam.project(q)[:, :2]
            expect = f * np.array([dx, -dy]) * (1.0 / d_plane - 1.0 / d)
            np.testing.assert_allclose(shift, np.broadcast_to(expect, shift.shape), atol=1e-8)


def test_lens_samples_image_the_focus_plane_identically(cam):
    focus, aperture = 3.2, 0.08
    lens = lens_cameras(cam, aperture, focus, 16)
    assert len(lens) == 16
    p = plane_points(cam, focus)
    ref = cam.project(p)[:, :2]
    offsets = []
    for c in lens:
        np.testing.assert_allclose(c.project(p)[:, :2], ref, atol=1e-8)
        d = c.eye - cam.eye
        assert abs(float(d @ cam.forward)) < 1e-12  # lens disk in the camera's X/Y plane
        offsets.append([d @ cam.right, d @ cam.up])
    offsets = np.array(offsets)
    assert np.max(np.linalg.norm(offsets, axis=1)) <= aperture + 1e-12
    # the circle of confusion of a point at depth d has the thin-lens diameter ≈ 2·f·A·|1/F − 1/d|
    q = plane_points(cam, 8.0, n=1, seed=3)
    spots = np.array([c.project(q)[0, :2] for c in lens])
    radius = np.max(np.linalg.norm(spots - cam.project(q)[0, :2], axis=1))
    expect = cam.focal_px * aperture * abs(1 / focus - 1 / 8.0)
    assert expect * 0.85 < radius <= expect * (1 + 1e-9)


def test_fibonacci_disk_is_an_equal_area_pattern():
    for n in (1, 2, 7, 16, 64):
        p = fibonacci_disk(n)
        assert p.shape == (n, 2)
        r2 = np.sum(p * p, axis=1)
        assert np.all(r2 <= 1.0 + 1e-12)
        if n > 1:
            # mean of r^2 over the uniform unit disk is exactly 1/2; so is this pattern's
            assert abs(r2.mean() - 0.5) < 1e-12
            assert np.linalg.norm(p.mean(axis=0)) < 1.5 / n
        assert np.array_equal(p, fibonacci_disk(n))  # deterministic


def test_stereo_eyes(cam):
    ipd = 0.064
    left, right = stereo_cameras(cam, ipd)
    np.testing.assert_allclose(0.5 * (left.eye + right.eye), cam.eye, atol=1e-12)
    np.testing.assert_allclose(right.eye - left.eye, ipd * cam.right, atol=1e-12)
    for e in (left, right):
        np.testing.assert_allclose(e.world_to_cam[:3, :3], cam.world_to_cam[:3, :3], atol=1e-12)
        assert e.principal_point == cam.principal_point
    l2, r2 = stereo_cameras(cam, ipd, eye="left")
    assert l2 == cam
    np.testing.assert_allclose(r2.eye, cam.eye + ipd * cam.right, atol=1e-12)
    # parallel rig: a point at view depth d has disparity f·ipd/d
    q = plane_points(cam, 2.0, n=10)
    disp = left.project(q)[:, 0] - right.project(q)[:, 0]
    np.testing.assert_allclose(disp, cam.focal_px * ipd / 2.0, atol=1e-8)
    # converged rig: zero disparity at the convergence plane
    lc, rc = stereo_cameras(cam, ipd, convergence=2.0)
    np.testing.assert_allclose(lc.project(q)[:, :2], rc.project(q)[:, :2], atol=1e-8)
    assert lc.principal_point[0] < cam.principal_point[0] < rc.principal_point[0]


def test_multiview_line(cam):
    views = multiview_cameras(cam, 5, 0.4)
    offs = [float((v.eye - cam.eye) @ cam.right) for v in views]
    np.testing.assert_allclose(offs, [-0.2, -0.1, 0.0, 0.1, 0.2], atol=1e-12)
    assert views[2] == cam
    conv = multiview_cameras(cam, 4, 0.3, convergence=3.0)
    p = plane_points(cam, 3.0)
    for v in conv:
        np.testing.assert_allclose(v.project(p)[:, :2], cam.project(p)[:, :2], atol=1e-8)
    assert len(multiview_cameras(cam, 1, 0.0)) == 1


def _rot_y(deg: float) -> np.ndarray:
    a = math.radians(deg)
    return np.array([[math.cos(a), 0, math.sin(a)], [0, 1, 0], [-math.sin(a), 0, math.cos(a)]])


def test_quaternion_round_trip_including_half_turns():
    rng = np.random.default_rng(5)
    mats = [np.eye(3), _rot_y(180.0), np.diag([1.0, -1.0, -1.0]), np.diag([-1.0, 1.0, -1.0]), np.diag([-1.0, -1.0, 1.0])]
    for _ in range(50):
        q = rng.normal(size=4)
        mats.append(quaternion_to_rotation(q / np.linalg.norm(q)))
    for r in mats:
        q = rotation_to_quaternion(r)
        assert abs(np.linalg.norm(q) - 1) < 1e-12
        np.testing.assert_allclose(quaternion_to_rotation(q), r, atol=1e-12)


def test_slerp_has_constant_angular_velocity():
    q0 = rotation_to_quaternion(np.eye(3))
    q1 = rotation_to_quaternion(_rot_y(50.0))
    for t in (0.0, 0.2, 0.5, 0.9, 1.0):
        np.testing.assert_allclose(quaternion_to_rotation(slerp(q0, q1, t)), _rot_y(50.0 * t), atol=1e-12)
    # the shorter arc: 350° about y is −10°
    q2 = rotation_to_quaternion(_rot_y(350.0))
    np.testing.assert_allclose(quaternion_to_rotation(slerp(q0, q2, 0.5)), _rot_y(-5.0), atol=1e-12)


def test_camera_path(cam):
    end = Camera.from_cam_to_world(
        np.block([[cam.cam_to_world[:3, :3] @ _rot_y(8.0), (cam.eye + [0.4, 0.0, -0.2])[:, None]], [np.zeros((1, 3)), np.ones((1, 1))]]),
        width=160, height=90, fov_y_deg=40,
    )
    assert interpolate_camera(cam, end, 0.0).eye.tolist() == pytest.approx(cam.eye.tolist(), abs=1e-12)
    np.testing.assert_allclose(interpolate_camera(cam, end, 1.0).world_to_cam, end.world_to_cam, atol=1e-12)
    mid = interpolate_camera(cam, end, 0.25)
    np.testing.assert_allclose(mid.eye, cam.eye + 0.25 * np.array([0.4, 0.0, -0.2]), atol=1e-12)
    np.testing.assert_allclose(mid.cam_to_world[:3, :3], cam.cam_to_world[:3, :3] @ _rot_y(2.0), atol=1e-12)
    np.testing.assert_allclose(shutter_times(4), [0.125, 0.375, 0.625, 0.875])
    np.testing.assert_allclose(shutter_times(2, (0.5, 1.0)), [0.625, 0.875])
    path = path_cameras(cam, end, 4)
    np.testing.assert_allclose([float((c.eye - cam.eye)[0]) for c in path], [0.05, 0.15, 0.25, 0.35], atol=1e-12)
    with pytest.raises(AppError, match="end_camera"):
        path_cameras(cam, end.with_size(320, 180), 4)


def test_combined_exposure_moves_the_rig_with_the_camera(cam):
    end = Camera.look_at(cam.eye + [0.5, 0, 0], [0.5, 0.5, 0.0], width=160, height=90, fov_y_deg=40)
    ex = Exposure(samples=8, aperture=0.03, focus_distance=3.0, end_camera=end)
    times = shutter_times(8)
    lens_r = set()
    for off in eye_offsets(0.064):
        cams = ex.cameras(cam, eye_offset=off)
        assert len(cams) == 8
        for c, t in zip(cams, times):
            body = interpolate_camera(cam, end, t)
            eye = shifted_pinhole(body, off, 0.0, None)
            d = c.eye - eye.eye
            assert abs(float(d @ body.forward)) < 1e-12
            lens_r.add(round(float(np.linalg.norm(d)), 9))
            assert np.linalg.norm(d) <= 0.03 + 1e-12
            p = plane_points(body, 3.0, n=10)
            np.testing.assert_allclose(c.project(p)[:, :2], eye.project(p)[:, :2], atol=1e-8)
    assert len(lens_r) == 8  # each time sample got its own lens point


@pytest.mark.parametrize(
    "call, field",
    [
        (lambda c: stereo_cameras(c, -0.1), "ipd"),
        (lambda c: stereo_cameras(c, float("nan")), "ipd"),
        (lambda c: stereo_cameras(c, 0.06, eye="right"), "eye"),
        (lambda c: lens_cameras(c, 0.01, 0.0, 4), "focus_distance"),
        (lambda c: lens_cameras(c, -1.0, 2.0, 4), "aperture"),
        (lambda c: lens_cameras(c, 0.01, 2.0, 0), "samples"),
        (lambda c: lens_cameras(c, 0.01, 2.0, 5000), "samples"),
        (lambda c: lens_cameras(c, 0.01, 2.0, True), "samples"),
        (lambda c: multiview_cameras(c, 0, 0.1), "views"),
        (lambda c: Exposure(samples=4, aperture=0.1), "focus_distance"),
        (lambda c: Exposure(samples=4, shutter=(0.8, 0.2)), "shutter"),
    ],
)
def test_bad_rig_parameters_name_the_field(cam, call, field):
    with pytest.raises(AppError, match=field):
        call(cam)


def test_stereo_and_quilt_images():
    rng = np.random.default_rng(0)
    left, right = rng.random((2, 9, 16, 3), dtype=np.float32)
    a = images.anaglyph(left, right)
    assert np.array_equal(a[..., 0], left[..., 0]) and np.array_equal(a[..., 1:], right[..., 1:])
    assert images.side_by_side(left, right).shape == (9, 32, 3)
    views = [np.full((4, 6, 3), i, np.float32) for i in range(5)]
    q = images.quilt(views)  # 3 columns x 2 rows; view 0 bottom-left, rows bottom to top
    assert q.shape == (8, 18, 3)
    assert q[7, 0, 0] == 0 and q[7, 6, 0] == 1 and q[7, 12, 0] == 2 and q[0, 0, 0] == 3 and q[0, 6, 0] == 4
    x = np.linspace(0, 1, 256, dtype=np.float32)
    np.testing.assert_allclose(images.srgb8_to_linear(images.linear_to_srgb8(x[None, :, None].repeat(3, 2)))[0, :, 0], x, atol=6e-3)
