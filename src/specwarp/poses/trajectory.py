"""Timed poses: the trajectory file, the periodic loops of streaming, and pose sources.

A *pose source* is a function of time ``t`` (seconds) -> :class:`~specwarp.camera.Camera`; the
streaming client and ``specwarp simulate`` take one from ``--trajectory`` (:func:`pose_source`):

* a **trajectory file** (``trajectory.json``, written by :func:`save_trajectory` /
  :meth:`Trajectory.save`, read by :func:`load_trajectory` / :meth:`Trajectory.load`, one parser):
  a JSON list of timestamped camera dictionaries, each the ``camera.json`` object of
  docs/conventions.md §3 plus ``"t"`` (seconds), times non-decreasing::

      [{"t": 0.0, "width": 640, "height": 360, "fov_y_deg": 45.0, "view_matrix": [[...]], ...}, ...]

  ``{"poses": [...]}`` of the same, or ``{"samples": [{"t", "camera"}, ...]}``, are read too.
  Between samples a :class:`Trajectory` interpolates (:func:`~specwarp.poses.interpolate.interpolate_camera`),
  and it holds its first / last pose outside them;
* a **loop** (:func:`generated`, periodic, around the scene's default camera; ``magnitude`` and
  ``period`` apply to these only): ``head-wander`` (an HMD-like wandering head: a sum of
  incommensurate sinusoids in yaw/pitch of ±``magnitude`` degrees plus a few centimetres of
  translation scaled by ``Scene.scale``), ``orbit-swing`` (the eye swings on a circle about the
  look-at point ``scale`` ahead, ±``magnitude`` degrees of yaw, period ``period`` s) and ``sway``
  (pure sideways translation of ±``magnitude`` % of ``Scene.scale``, no rotation: the parallax case
  of latency hiding);
* a **named motion** of :mod:`specwarp.poses.motions` (``head``, ``orbit``, ``sideways``, ``turn``, …:
  the very motions of ``specwarp eval``, at their default magnitude) played in time
  (:func:`~specwarp.poses.motions.timed`: 150 ms, then held at its end pose).

Until the redesign of issue 14 the streaming loops were called ``head`` and ``orbit``, names that
meant other motions in ``specwarp eval``; each name now has one meaning (docs/conventions.md §9).
"""
from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass
from typing import Callable

import numpy as np

from ..atomic import atomic_open
from ..camera import Camera
from ..errors import CameraError
from ..jsonfile import read_json
from .interpolate import interpolate_camera
from .motions import HEAD_DURATION_S, MOTIONS, MotionError, timed


class TrajectoryError(MotionError):
    """A trajectory file or name is invalid."""


PoseSource = Callable[[float], Camera]

interpolate = interpolate_camera
"""The camera between two samples (:func:`specwarp.poses.interpolate.interpolate_camera`)."""


def save_trajectory(path: str | os.PathLike, cameras: list[Camera], t: list[float] | None = None) -> None:
    """Write a trajectory file (module doc). ``t`` defaults to ``i / (n-1) · 0.15`` s (a motion's duration)."""
    if not cameras:
        raise TrajectoryError("cameras: expected at least one camera, got none")
    if t is None:
        t = [HEAD_DURATION_S * i / max(1, len(cameras) - 1) for i in range(len(cameras))]
    if len(t) != len(cameras):
        raise TrajectoryError(f"t: expected {len(cameras)} timestamps, got {len(t)}")
    poses = []
    for i, (ti, c) in enumerate(zip(t, cameras)):
        if not isinstance(c, Camera):
            raise TrajectoryError(f"cameras[{i}]: expected a Camera, got {type(c).__name__}")
        poses.append({"t": float(ti), **c.to_dict()})
    _check_times([p["t"] for p in poses], str(path))
    with atomic_open(path, "w", "trajectory") as f:
        json.dump(poses, f, indent=1)


def _check_times(ts: list, source: str) -> None:
    prev = -math.inf
    for i, ti in enumerate(ts):
        if isinstance(ti, bool) or not isinstance(ti, (int, float)) or not math.isfinite(ti):
            raise TrajectoryError(f"{source}: poses[{i}].t: expected a finite number of seconds, got {ti!r}")
        if ti < prev:
            raise TrajectoryError(f"{source}: poses[{i}].t: expected non-decreasing times, got {ti} after {prev}")
        prev = ti


def load_trajectory(path: str | os.PathLike) -> tuple[list[float], list[Camera]]:
    """Read a trajectory file: ``(times in seconds, cameras)``; errors name the pose and field."""
    return parse_poses(read_json(path, "trajectory", TrajectoryError, 64 << 20), str(path))


def parse_poses(data, source: str = "trajectory") -> tuple[list[float], list[Camera]]:
    """The poses of a decoded trajectory document (module doc): ``(times in seconds, cameras)``;
    errors name the pose and the field."""
    if isinstance(data, dict):
        if isinstance(data.get("samples"), list):
            data = [{"t": s.get("t"), **s["camera"]} if isinstance(s, dict) and isinstance(s.get("camera"), dict) else s
                    for s in data["samples"]]
        elif "poses" in data:
            data = data["poses"]
        else:
            raise TrajectoryError(f"{source}: expected a JSON list of poses or an object with 'poses'")
    if not isinstance(data, list) or not data:
        raise TrajectoryError(f"{source}: expected a non-empty JSON list of timestamped cameras")
    ts, cams = [], []
    for i, p in enumerate(data):
        if not isinstance(p, dict):
            raise TrajectoryError(f"{source}: poses[{i}]: expected an object, got {type(p).__name__}")
        if "t" not in p:
            raise TrajectoryError(f"{source}: poses[{i}].t: missing (seconds from the first pose)")
        ts.append(p["t"])
        try:
            cams.append(Camera.from_dict({k: v for k, v in p.items() if k != "t"}, source=f"{source}: poses[{i}]"))
        except CameraError as e:
            raise TrajectoryError(str(e)) from None
    _check_times(ts, source)
    return [float(x) for x in ts], cams


@dataclass(frozen=True)
class Trajectory:
    """Timed camera samples as a pose source: ``traj(t)`` interpolates between the samples around
    ``t`` and holds the first / last pose outside them (module doc)."""

    times: tuple[float, ...]
    cameras: tuple[Camera, ...]

    def __post_init__(self) -> None:
        if len(self.times) == 0 or len(self.times) != len(self.cameras):
            raise TrajectoryError(f"samples: expected at least one (t, camera), got {len(self.times)} times, {len(self.cameras)} cameras")
        if any(not math.isfinite(t) for t in self.times) or any(b < a for a, b in zip(self.times, self.times[1:])):
            raise TrajectoryError("t: expected finite, non-decreasing times")

    @property
    def duration(self) -> float:
        return self.times[-1] - self.times[0]

    def __call__(self, t: float) -> Camera:
        ts = self.times
        if t <= ts[0]:
            return self.cameras[0]
        if t >= ts[-1]:
            return self.cameras[-1]
        i = int(np.searchsorted(ts, t, side="right")) - 1
        a = (t - ts[i]) / (ts[i + 1] - ts[i])
        return interpolate_camera(self.cameras[i], self.cameras[i + 1], a)

    def with_size(self, width: int, height: int) -> "Trajectory":
        return Trajectory(self.times, tuple(c.with_size(width, height) for c in self.cameras))

    def to_list(self) -> list[dict]:
        return [{"t": t, **c.to_dict()} for t, c in zip(self.times, self.cameras)]

    def save(self, path: str | os.PathLike) -> None:
        save_trajectory(path, list(self.cameras), list(self.times))

    @classmethod
    def from_json(cls, d, source: str = "trajectory") -> "Trajectory":
        ts, cams = parse_poses(d, source)
        return cls(tuple(ts), tuple(cams))

    @classmethod
    def load(cls, path: str | os.PathLike) -> "Trajectory":
        ts, cams = load_trajectory(path)
        return cls(tuple(ts), tuple(cams))


def _rot_y(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def _rot_x(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def generated(name: str, base: Camera, scale: float = 1.0, magnitude: float = 5.0,
              period: float = 4.0) -> PoseSource:
    """The loop ``name`` (one of :data:`LOOPS`) around ``base`` (the scene's default camera); module doc."""
    target = base.eye + base.forward * float(scale)
    c2w = base.cam_to_world
    kw = dict(width=base.width, height=base.height, fov_y_deg=base.fov_y_deg, near=base.near, far=base.far)
    mag = math.radians(float(magnitude))
    if name == "orbit-swing":
        def orbit(t: float) -> Camera:
            r = _rot_y(mag * math.sin(2 * math.pi * t / period))
            eye = target + r @ (base.eye - target)
            m = np.eye(4)
            m[:3, :3] = r @ c2w[:3, :3]
            m[:3, 3] = eye
            return Camera.from_cam_to_world(m, **kw)
        return orbit
    if name == "sway":
        amp = float(magnitude) / 100.0 * float(scale)

        def sway(t: float) -> Camera:
            m = c2w.copy()
            m[:3, 3] = base.eye + base.right * (amp * math.sin(2 * math.pi * t / period))
            return Camera.from_cam_to_world(m, **kw)
        return sway
    if name == "head-wander":
        w = 2 * math.pi / period

        def head(t: float) -> Camera:
            yaw = mag * (0.7 * math.sin(w * t) + 0.3 * math.sin(2.37 * w * t + 0.5))
            pitch = 0.4 * mag * math.sin(1.61 * w * t + 1.1)
            r = c2w[:3, :3] @ _rot_y(yaw) @ _rot_x(pitch)
            off = 0.02 * scale * np.array([math.sin(w * t), 0.5 * math.sin(1.3 * w * t), 0.0])
            m = np.eye(4)
            m[:3, :3] = r
            m[:3, 3] = base.eye + c2w[:3, :3] @ off
            return Camera.from_cam_to_world(m, **kw)
        return head
    raise TrajectoryError(f"trajectory: expected a loop ({', '.join(LOOPS)}), got {name!r}")


LOOPS = ("head-wander", "orbit-swing", "sway")
"""The periodic loops of :func:`generated` (module doc)."""
GENERATED = LOOPS


def pose_source(spec: str, base: Camera, scale: float = 1.0, magnitude: float = 5.0,
                period: float = 4.0) -> PoseSource:
    """``spec``: a loop name (``magnitude``, ``period`` apply), a named motion of
    :mod:`specwarp.poses.motions` (at its default magnitude) or a trajectory file path (its cameras
    get ``base``'s size, its time starts at 0); module doc."""
    if spec in LOOPS:
        return generated(spec, base, scale, magnitude, period)
    if spec in MOTIONS:
        return timed(spec, base, scale)
    if not os.path.isfile(spec):
        raise TrajectoryError(f"trajectory: expected a trajectory file, a loop ({', '.join(LOOPS)}) or a motion "
                              f"({', '.join(MOTIONS)}), got {spec!r} (no such file)")
    traj = Trajectory.load(spec).with_size(base.width, base.height)
    t0 = traj.times[0]
    return lambda t: traj(t0 + t)


def sample(source: PoseSource, duration: float, rate: float) -> Trajectory:
    n = max(2, int(round(duration * rate)) + 1)
    ts = tuple(i / rate for i in range(n))
    return Trajectory(ts, tuple(source(t) for t in ts))
