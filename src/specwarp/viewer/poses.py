"""Browser camera (viser) <-> specwarp camera, and the letterbox that matches the browser's aspect.

viser reports a camera as ``wxyz`` (the rotation R in ``P_world = R p_cam + t``, OpenCV axes:
+X right, +Y down, +Z forward), ``position`` (t), the vertical field of view ``fov`` (radians) and
the canvas size. specwarp cameras are OpenGL view matrices (+X right, +Y up, looking along -Z; docs/conventions.md
§3), so the camera -> world rotation is ``R · diag(1, -1, -1)``.

The ray tree has one fixed size W×H (the server renders it, the warper is built for it), while the
browser canvas can have any aspect. viser stretches the background image over the whole canvas, so
:func:`warp_camera` picks the W×H camera that shows exactly the browser camera's view over the part
of the canvas it covers (full height when the canvas is wider than W/H, full width otherwise), and
:func:`letterbox` pads the warped image to the canvas aspect. The picture is then undistorted and
lines up with the browser's own 3-D camera at any window shape.
"""
from __future__ import annotations

import math

import numpy as np

from ..camera import Camera
from ..poses.interpolate import quaternion_to_rotation

_FLIP = np.diag([1.0, -1.0, -1.0])


def quat_to_matrix(wxyz) -> np.ndarray:
    """(3, 3) rotation of a unit quaternion (w, x, y, z); the quaternion is normalised first."""
    q = np.asarray(wxyz, dtype=np.float64)
    n = float(np.linalg.norm(q))
    if q.shape != (4,) or not math.isfinite(n) or n < 1e-12:
        raise ValueError(f"wxyz: expected a non-zero finite quaternion, got {q.tolist()}")
    return quaternion_to_rotation(q)  # the one quaternion -> matrix (specwarp.poses.interpolate)


def viser_to_cam_to_world(wxyz, position) -> np.ndarray:
    """(4, 4) OpenGL camera -> world transform of a viser camera pose."""
    c2w = np.eye(4)
    c2w[:3, :3] = quat_to_matrix(wxyz) @ _FLIP
    p = np.asarray(position, dtype=np.float64)
    if p.shape != (3,) or not np.all(np.isfinite(p)):
        raise ValueError(f"position: expected 3 finite numbers, got {p.tolist()}")
    c2w[:3, 3] = p
    return c2w


def warp_geometry(fov_y_rad: float, aspect: float, width: int, height: int) -> tuple[float, int, int]:
    """-> (vertical fov of the W×H warp camera in degrees, canvas-aspect image width, height).

    ``aspect`` is the canvas' width / height (clamped to [0.2, 5]). The padded image has the
    canvas' aspect with the W×H warp in its centre.
    """
    a = min(max(float(aspect), 0.2), 5.0)
    r = width / height
    fov = min(max(float(fov_y_rad), math.radians(1.0)), math.radians(170.0))
    if a >= r:  # wider canvas: the warp spans its full height
        return math.degrees(fov), max(width, int(round(height * a))), height
    # taller canvas: the warp spans its full width; its vertical fov is the canvas' minus the bars
    fy = 2.0 * math.atan(math.tan(fov / 2.0) * a / r)
    return math.degrees(fy), width, max(height, int(round(width / a)))


def warp_camera(wxyz, position, fov_y_rad: float, aspect: float, width: int, height: int,
                near: float = 0.01, far: float = 1000.0) -> tuple[Camera, tuple[int, int]]:
    """The W×H camera to warp to for a browser camera, and the (width, height) of the canvas-aspect
    image that :func:`letterbox` makes of its warp."""
    fov_deg, pw, ph = warp_geometry(fov_y_rad, aspect, width, height)
    near = float(near) if math.isfinite(near) and near > 0 else 0.01
    far = float(far) if math.isfinite(far) and far > near else max(1000.0, 10 * near)
    cam = Camera.from_cam_to_world(viser_to_cam_to_world(wxyz, position), width=width, height=height,
                                   fov_y_deg=fov_deg, near=near, far=far)
    return cam, (pw, ph)


def letterbox(img: np.ndarray, size: tuple[int, int], fill: int = 24) -> np.ndarray:
    """Centre the (H, W, 3) uint8 ``img`` on a (size[1], size[0], 3) canvas of grey ``fill``."""
    pw, ph = size
    h, w = img.shape[:2]
    if (pw, ph) == (w, h):
        return img
    out = np.full((ph, pw, 3), fill, np.uint8)
    x0, y0 = (pw - w) // 2, (ph - h) // 2
    out[y0:y0 + h, x0:x0 + w] = img
    return out


def orbit_target(cam: Camera, distance: float) -> np.ndarray:
    """The point ``distance`` in front of ``cam`` (the orbit centre given to the browser)."""
    return cam.eye + cam.forward * float(distance)
