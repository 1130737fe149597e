"""Named, parameterised camera motions scaled to the scene: the one meaning of each motion name.

A motion turns a start camera into a list of cameras ``[start, ..., end]`` (``steps`` poses,
evenly spaced in time, intrinsics unchanged). Translations are given as a fraction of the scene's
typical camera-to-subject distance ``Scene.scale`` (so "3 %" means the same parallax on every scene);
rotations in degrees. All motions are rigid (the camera stays orthonormal).

=============  =========================================================  ==================
name           what the camera does                                       magnitude (default)
=============  =========================================================  ==================
``sideways``   translate along its right axis (+x)                         fraction of scale (0.03)
``forward``    translate along its view direction                          fraction of scale (0.05)
``orbit``      rotate about the world-vertical axis through the point      degrees (3)
               ``scale`` ahead of the eye (keeps looking at it)
``turn``       yaw about the eye (pure rotation, world +Y axis)            degrees (2)
``sideways-turn``  ``sideways`` by m and ``turn`` by ``m / 0.015`` degrees  fraction of scale (0.03:
               the other way (keeps the subject in view)                   3 % and 2°)
``head``       a head-motion trajectory: 150 ms of a head moving at a      speed multiplier (1)
               typical speed (0.2 m/s sideways with a little bob, 40°/s
               yaw and 10°/s pitch, rotating about a neck pivot 10 cm
               behind and below the eyes); metres are converted to scene
               units assuming the subject is :data:`VIEW_DISTANCE_M` away
=============  =========================================================  ==================

Each motion lasts :data:`HEAD_DURATION_S` (150 ms): pose ``i`` of :func:`make` is at time
``times(name, steps)[i]``, and :func:`timed` plays a motion as a function of time (held at its end
pose afterwards), which is how the streaming client and ``specwarp simulate`` take these names.
The periodic loops of streaming (``head-wander``, ``orbit-swing``, ``sway``) and the trajectory
file are :mod:`specwarp.poses.trajectory`; names never overlap (docs/conventions.md §9).

>>> from specwarp.camera import Camera
>>> cam = Camera.look_at([0, 1, 5], [0, 1, 0], width=64, height=36, fov_y_deg=45)
>>> cams = make("sideways", cam, 0.1, scale=5.0)
>>> [round(float(v), 6) for v in cams[-1].eye - cams[0].eye]
[0.5, 0.0, 0.0]
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from ..camera import Camera
from ..errors import SpecwarpError

HEAD_DURATION_S = 0.150
"""Duration of the ``head`` trajectory: a typical remote-rendering / HMD latency to hide."""
HEAD_SPEED_M_S = 0.20
"""Typical lateral head translation speed (m/s)."""
HEAD_BOB_M_S = 0.05
"""Vertical head translation speed (m/s)."""
HEAD_YAW_DEG_S = 40.0
"""Typical head yaw rate (deg/s); comfortable head turns run 30-100 °/s."""
HEAD_PITCH_DEG_S = 10.0
NECK_PIVOT_M = (0.0, -0.10, 0.10)
"""Neck pivot in camera space, metres (below and behind the eyes): head rotations move the eyes."""
VIEW_DISTANCE_M = 2.0
"""Assumed real-world distance of the subject (``Scene.scale``) for converting metres to scene units."""


class MotionError(SpecwarpError, ValueError):
    """Unknown motion name, bad magnitude / step count, or a bad trajectory file (names the field)."""


@dataclass(frozen=True)
class Motion:
    """A named motion: ``apply(camera, scale, magnitude, s)`` gives the pose at progress ``s`` in [0, 1]."""

    name: str
    default: float
    unit: str
    help: str
    apply: Callable[[Camera, float, float, float], Camera]
    duration_s: float = HEAD_DURATION_S


# ---------------------------------------------------------------------------------------- geometry
def _rot(axis: np.ndarray, deg: float) -> np.ndarray:
    """(3, 3) rotation by ``deg`` degrees about the unit ``axis`` (right-handed)."""
    a = np.asarray(axis, dtype=np.float64)
    a = a / np.linalg.norm(a)
    t = math.radians(deg)
    k = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + math.sin(t) * k + (1 - math.cos(t)) * (k @ k)


def _rigid(cam: Camera, rot_world: np.ndarray | None = None, pivot: np.ndarray | None = None,
           translate: np.ndarray | None = None) -> Camera:
    """Move the camera rigidly: rotate its frame by ``rot_world`` about ``pivot`` (world), then translate."""
    c2w = cam.cam_to_world.copy()
    if rot_world is not None:
        p = cam.eye if pivot is None else np.asarray(pivot, np.float64)
        c2w[:3, :3] = rot_world @ c2w[:3, :3]
        c2w[:3, 3] = p + rot_world @ (c2w[:3, 3] - p)
    if translate is not None:
        c2w[:3, 3] = c2w[:3, 3] + np.asarray(translate, np.float64)
    # re-orthonormalise (accumulated float error must not trip Camera's rigidity check)
    u, _, vt = np.linalg.svd(c2w[:3, :3])
    c2w[:3, :3] = u @ vt
    return Camera.from_cam_to_world(c2w, width=cam.width, height=cam.height, fov_y_deg=cam.fov_y_deg,
                                    near=cam.near, far=cam.far, principal_point=cam.principal_point)


_UP = np.array([0.0, 1.0, 0.0])


def _sideways(cam: Camera, scale: float, m: float, s: float) -> Camera:
    return _rigid(cam, translate=cam.right * (m * scale * s))


def _forward(cam: Camera, scale: float, m: float, s: float) -> Camera:
    return _rigid(cam, translate=cam.forward * (m * scale * s))


def _orbit(cam: Camera, scale: float, m: float, s: float) -> Camera:
    pivot = cam.eye + cam.forward * scale
    return _rigid(cam, rot_world=_rot(_UP, m * s), pivot=pivot)


def _turn(cam: Camera, scale: float, m: float, s: float) -> Camera:
    return _rigid(cam, rot_world=_rot(_UP, m * s))


def _sideways_turn(cam: Camera, scale: float, m: float, s: float) -> Camera:
    # move right and turn left (positive yaw about +Y turns the view to the left)
    moved = _rigid(cam, translate=cam.right * (m * scale * s))
    return _rigid(moved, rot_world=_rot(_UP, (m / 0.015) * s))


def _head(cam: Camera, scale: float, m: float, s: float) -> Camera:
    """Head motion at progress s over HEAD_DURATION_S: smooth (ease-in/out is not used: a head that
    is already moving when the frame was rendered, which is the case latency hiding must handle)."""
    units_per_m = scale / VIEW_DISTANCE_M
    t = s * HEAD_DURATION_S
    # lateral translation at constant speed, a vertical bob (half a sine period over the window)
    dx = m * HEAD_SPEED_M_S * t
    dy = m * HEAD_BOB_M_S * HEAD_DURATION_S / math.pi * math.sin(math.pi * s)
    yaw = -m * HEAD_YAW_DEG_S * t  # turning right while moving right (following the motion)
    pitch = m * HEAD_PITCH_DEG_S * t * (1.0 - 0.5 * s)
    pivot = cam.eye + (cam.cam_to_world[:3, :3] @ np.asarray(NECK_PIVOT_M)) * units_per_m
    r = _rot(_UP, yaw) @ _rot(cam.right, pitch)
    moved = _rigid(cam, rot_world=r, pivot=pivot)
    return _rigid(moved, translate=(cam.right * dx + cam.up * dy) * units_per_m)


MOTIONS: dict[str, Motion] = {
    m.name: m
    for m in (
        Motion("sideways", 0.03, "fraction of scene scale", "translate right", _sideways),
        Motion("forward", 0.05, "fraction of scene scale", "translate along the view direction", _forward),
        Motion("orbit", 3.0, "degrees", "orbit about the vertical axis through the subject", _orbit),
        Motion("turn", 2.0, "degrees", "yaw about the eye (pure rotation)", _turn),
        Motion("sideways-turn", 0.03, "fraction of scene scale", "translate right and turn left (3 % + 2°)", _sideways_turn),
        Motion("head", 1.0, "times a typical head speed", "150 ms head motion (0.2 m/s, 40°/s)", _head),
    )
}


def names() -> list[str]:
    """The motion names, in a stable order."""
    return list(MOTIONS)


def _start(scene_or_camera: Any, scale: float | None, width: int | None, height: int | None) -> tuple[Camera, float]:
    if isinstance(scene_or_camera, Camera):
        cam = scene_or_camera
        sc = 1.0 if scale is None else scale
        if width is not None or height is not None:
            cam = cam.with_size(width or cam.width, height or cam.height)
    elif hasattr(scene_or_camera, "default_camera") and hasattr(scene_or_camera, "scale"):
        kw = {}
        if width is not None:
            kw["width"] = width
        if height is not None:
            kw["height"] = height
        cam = scene_or_camera.default_camera(**kw)
        sc = float(scene_or_camera.scale) if scale is None else scale
    else:
        raise MotionError(f"scene_or_camera: expected a Scene or a Camera, got {type(scene_or_camera).__name__}")
    try:
        sc = float(sc)
    except (TypeError, ValueError):
        raise MotionError(f"scale: expected a positive number, got {sc!r}") from None
    if not math.isfinite(sc) or sc <= 0:
        raise MotionError(f"scale: expected a finite positive number, got {sc!r}")
    return cam, sc


def make(name: str, scene_or_camera: Any, magnitude: float | None = None, *, steps: int = 2,
         scale: float | None = None, width: int | None = None, height: int | None = None) -> list[Camera]:
    """Cameras of motion ``name`` from the start pose to the end pose.

    Args:
        name: one of :func:`names` (see the module table).
        scene_or_camera: a ``Scene`` (its ``default_camera(width, height)`` is the start and its
            ``scale`` the unit of translation) or a start :class:`~specwarp.camera.Camera`.
        magnitude: size of the motion in the motion's unit (module table); default per motion.
        steps: number of poses (>= 2), evenly spaced from start (index 0) to end (index -1).
        scale: override of the scene scale (required to be meaningful with a bare camera; default 1).
        width, height: image size of the cameras (default: the scene's / camera's).

    Returns:
        ``steps`` cameras with the start camera's intrinsics; ``[0]`` is the start camera itself.
    """
    if name not in MOTIONS:
        raise MotionError(f"motion: expected one of {', '.join(MOTIONS)}, got {name!r}")
    mot = MOTIONS[name]
    mag = mot.default if magnitude is None else magnitude
    try:
        mag = float(mag)
    except (TypeError, ValueError):
        raise MotionError(f"magnitude: expected a number, got {magnitude!r}") from None
    if not math.isfinite(mag) or abs(mag) > 1e4:
        raise MotionError(f"magnitude: expected a finite number of moderate size, got {magnitude!r}")
    if isinstance(steps, bool) or not isinstance(steps, (int, np.integer)) or not 2 <= steps <= 10000:
        raise MotionError(f"steps: expected an integer in [2, 10000], got {steps!r}")
    cam, sc = _start(scene_or_camera, scale, width, height)
    return [cam] + [mot.apply(cam, sc, mag, i / (steps - 1)) for i in range(1, steps)]


def times(name: str, steps: int) -> list[float]:
    """Timestamps (s) of the ``steps`` poses of :func:`make`: evenly over the motion's duration (150 ms)."""
    if name not in MOTIONS:
        raise MotionError(f"motion: expected one of {', '.join(MOTIONS)}, got {name!r}")
    d = MOTIONS[name].duration_s
    return [d * i / (steps - 1) for i in range(steps)]


def describe(name: str, magnitude: float | None = None) -> str:
    """One line such as ``sideways 0.03 (fraction of scene scale)``."""
    mot = MOTIONS[name]
    mag = mot.default if magnitude is None else magnitude
    return f"{name} {mag:g} ({mot.unit})"


def timed(name: str, base: Camera, scale: float = 1.0, magnitude: float | None = None) -> Callable[[float], Camera]:
    """Motion ``name`` from ``base`` as a function of time ``t`` in seconds: the pose at progress
    ``clip(t / duration, 0, 1)`` (so :func:`make`'s poses at :func:`times`; held at the end pose)."""
    if name not in MOTIONS:
        raise MotionError(f"motion: expected one of {', '.join(MOTIONS)}, got {name!r}")
    mot = MOTIONS[name]
    cam, sc = _start(base, scale, None, None)
    mag = mot.default if magnitude is None else float(magnitude)

    def pose(t: float) -> Camera:
        s = min(1.0, max(0.0, float(t) / mot.duration_s))
        return cam if s == 0.0 else mot.apply(cam, sc, mag, s)
    return pose
