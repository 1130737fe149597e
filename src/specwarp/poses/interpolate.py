"""Camera interpolation: the one home of quaternions, slerp and the camera between two poses.

:func:`interpolate_camera` is what every timed pose source uses (a trajectory file between its
samples, a motion-blur shutter path): the eye linearly, the rotation by quaternion slerp along the
shorter arc, the field of view and the principal point linearly; size, near and far of the start
camera (docs/conventions.md §3 conventions).
"""
from __future__ import annotations

import math

import numpy as np

from ..camera import Camera


def rotation_to_quaternion(r: np.ndarray) -> np.ndarray:
    """(3, 3) rotation matrix -> unit quaternion (w, x, y, z) with w ≥ 0 (Shepperd's method)."""
    r = np.asarray(r, dtype=np.float64)
    tr = np.trace(r)
    if tr > 0:
        s = 2.0 * math.sqrt(tr + 1.0)
        q = [0.25 * s, (r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s]
    elif r[0, 0] > r[1, 1] and r[0, 0] > r[2, 2]:
        s = 2.0 * math.sqrt(1.0 + r[0, 0] - r[1, 1] - r[2, 2])
        q = [(r[2, 1] - r[1, 2]) / s, 0.25 * s, (r[0, 1] + r[1, 0]) / s, (r[0, 2] + r[2, 0]) / s]
    elif r[1, 1] > r[2, 2]:
        s = 2.0 * math.sqrt(1.0 + r[1, 1] - r[0, 0] - r[2, 2])
        q = [(r[0, 2] - r[2, 0]) / s, (r[0, 1] + r[1, 0]) / s, 0.25 * s, (r[1, 2] + r[2, 1]) / s]
    else:
        s = 2.0 * math.sqrt(1.0 + r[2, 2] - r[0, 0] - r[1, 1])
        q = [(r[1, 0] - r[0, 1]) / s, (r[0, 2] + r[2, 0]) / s, (r[1, 2] + r[2, 1]) / s, 0.25 * s]
    q = np.asarray(q)
    q /= np.linalg.norm(q)
    return q if q[0] >= 0 else -q


def quaternion_to_rotation(q: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z) -> (3, 3) rotation matrix."""
    w, x, y, z = np.asarray(q, dtype=np.float64) / np.linalg.norm(q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def slerp(q0: np.ndarray, q1: np.ndarray, t: float) -> np.ndarray:
    """Spherical linear interpolation of unit quaternions along the shorter arc."""
    q0 = np.asarray(q0, dtype=np.float64)
    q1 = np.asarray(q1, dtype=np.float64)
    d = float(np.dot(q0, q1))
    if d < 0.0:
        q1, d = -q1, -d
    if d > 0.9995:  # nearly parallel: normalised lerp is exact to ~1e-7
        q = q0 + t * (q1 - q0)
        return q / np.linalg.norm(q)
    theta = math.acos(min(1.0, d))
    s = math.sin(theta)
    return (math.sin((1 - t) * theta) * q0 + math.sin(t * theta) * q1) / s


def interpolate_camera(start: Camera, end: Camera, t: float) -> Camera:
    """The camera at time ``t`` ∈ [0, 1] from ``start`` (t = 0) to ``end`` (t = 1): eye linear,
    rotation slerp, field of view and principal point linear; size, near and far of ``start``."""
    t = float(t)
    q = slerp(rotation_to_quaternion(start.cam_to_world[:3, :3]), rotation_to_quaternion(end.cam_to_world[:3, :3]), t)
    c2w = np.eye(4)
    c2w[:3, :3] = quaternion_to_rotation(q)
    c2w[:3, 3] = (1 - t) * start.eye + t * end.eye
    fov = (1 - t) * start.fov_y_deg + t * end.fov_y_deg
    pp = tuple((1 - t) * np.asarray(start.principal_point) + t * np.asarray(end.principal_point))
    return Camera.from_cam_to_world(
        c2w, width=start.width, height=start.height, fov_y_deg=fov, near=start.near, far=start.far, principal_point=pp
    )
