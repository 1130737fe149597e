"""Camera rigs of the applications (paper §1, Fig. 10): stereo eyes, multi-view lines, thin-lens
samples and camera paths in time. Pure NumPy on :class:`~specwarp.camera.Camera` (docs/conventions.md §3
conventions: OpenGL camera looking along −Z, +X right, +Y up; y-down pixels).

Every output image of an application is an *exposure*: the average of S pinhole images, one per
sample camera. A sample camera is built from the tree's camera in this order:

1. **time** (motion blur): the camera at time ``t`` on the path from the start to the end camera —
   eye interpolated linearly, rotation by quaternion slerp, field of view linearly;
2. **eye** (stereo / multi-view): the eye moved by ``offset`` along that camera's own +X axis,
   rotation unchanged (parallel rig); with a ``convergence`` distance C the frustum is sheared so
   that the plane at view depth C keeps its pixels (off-axis rig, zero parallax at C);
3. **lens** (depth of field): the pinhole moved to a point ``(u, v)·aperture`` of the lens disk in
   the camera's X/Y plane, the frustum sheared so that the focus plane at view depth F images to the
   same pixels as through the lens centre — the thin-lens model as a sum of pinholes.

The shear of steps 2 and 3 is the same closed form: moving the pinhole by ``(dx, dy)`` in camera
space keeps the plane at view depth ``d`` fixed in the image iff the principal point moves by
``(f·dx/d, −f·dy/d)`` pixels (``x = cx + f·X/(−Z)``, ``y = cy − f·Y/(−Z)``).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..camera import Camera
from ..errors import SpecwarpError
from ..poses.interpolate import interpolate_camera, quaternion_to_rotation, rotation_to_quaternion, slerp  # noqa: F401

GOLDEN_ANGLE = math.pi * (3.0 - math.sqrt(5.0))
MAX_SAMPLES = 1024
MAX_VIEWS = 256


class AppError(SpecwarpError, ValueError):
    """An application parameter is out of range; the message names the field."""


# --------------------------------------------------------------------------- validation helpers
def check_positive(name: str, value, *, allow_zero: bool = False, upper: float | None = None) -> float:
    """A finite float > 0 (or ≥ 0), optionally ≤ ``upper``; else :class:`AppError` naming ``name``."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise AppError(f"{name}: expected a number, got {value!r}") from None
    lo_ok = v >= 0.0 if allow_zero else v > 0.0
    if not math.isfinite(v) or not lo_ok:
        raise AppError(f"{name}: expected a finite number {'>= 0' if allow_zero else '> 0'}, got {value!r}")
    if upper is not None and v > upper:
        raise AppError(f"{name}: expected at most {upper:.6g}, got {v:.6g}")
    return v


def check_count(name: str, value, lo: int, hi: int) -> int:
    """An integer in ``[lo, hi]``; else :class:`AppError` naming ``name``."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise AppError(f"{name}: expected an integer in [{lo}, {hi}], got {value!r}")
    if not lo <= int(value) <= hi:
        raise AppError(f"{name}: expected an integer in [{lo}, {hi}], got {value}")
    return int(value)


# --------------------------------------------------------------------------- sheared pinholes
def shifted_pinhole(camera: Camera, dx: float, dy: float, plane_depth: float | None) -> Camera:
    """The pinhole moved by ``(dx, dy)`` along the camera's own +X/+Y axes (rotation unchanged).

    With ``plane_depth`` = d (view-space depth, along −Z), the principal point moves by
    ``(f·dx/d, −f·dy/d)`` so that every point of the plane Z = −d projects to the same pixel as in
    ``camera`` (an off-axis / sheared frustum). ``None`` keeps the principal point (a parallel rig).

    Args:
        camera: the reference pinhole (may itself be sheared).
        dx, dy: offset in world units along ``camera.right`` and ``camera.up``.
        plane_depth: depth of the plane kept fixed, > 0, or ``None``.
    """
    if dx == 0.0 and dy == 0.0:
        return camera
    c2w = camera.cam_to_world.copy()
    c2w[:3, 3] = camera.eye + dx * camera.right + dy * camera.up
    cx, cy = camera.principal_point
    if plane_depth is not None:
        f = camera.focal_px
        cx, cy = cx + f * dx / plane_depth, cy - f * dy / plane_depth
    return Camera.from_cam_to_world(
        c2w, width=camera.width, height=camera.height, fov_y_deg=camera.fov_y_deg,
        near=camera.near, far=camera.far, principal_point=(cx, cy),
    )


# --------------------------------------------------------------------------- lens samples
def fibonacci_disk(n: int) -> np.ndarray:
    """(n, 2) deterministic points of the unit disk, equal-area Fibonacci (Vogel) spiral.

    Point i: radius ``sqrt((i + 0.5)/n)``, angle ``i·golden_angle``; the centroid is near 0 and
    each point stands for an equal area π/n, so the mean over the points approximates the mean
    over the disk. n = 1 gives the centre.
    """
    n = check_count("samples", n, 1, MAX_SAMPLES)
    if n == 1:
        return np.zeros((1, 2))
    i = np.arange(n, dtype=np.float64)
    r = np.sqrt((i + 0.5) / n)
    a = i * GOLDEN_ANGLE
    return np.stack([r * np.cos(a), r * np.sin(a)], axis=-1)


def lens_cameras(camera: Camera, aperture: float, focus_distance: float, samples: int) -> list[Camera]:
    """Pinhole cameras at ``samples`` points of the thin lens of radius ``aperture``, focused at
    view depth ``focus_distance`` (every one images the focus plane exactly like ``camera``)."""
    aperture = check_positive("aperture", aperture, allow_zero=True)
    focus_distance = check_positive("focus_distance", focus_distance)
    pts = fibonacci_disk(samples) * aperture
    return [shifted_pinhole(camera, float(u), float(v), focus_distance) for u, v in pts]


# --------------------------------------------------------------------------- stereo and multi-view
EYES = ("cyclopean", "left")


def stereo_cameras(camera: Camera, ipd: float, *, eye: str = "cyclopean", convergence: float | None = None) -> tuple[Camera, Camera]:
    """(left, right) eye cameras of a stereo rig.

    ``eye="cyclopean"``: ``camera`` is the midpoint, the eyes sit at ∓ipd/2 along its +X axis;
    ``eye="left"``: ``camera`` is the left eye and the right eye sits at +ipd. Rotations equal
    ``camera``'s (parallel axes); ``convergence`` (view depth of the zero-parallax plane) shears
    both frusta so that this plane images exactly as in ``camera`` in both eyes (zero disparity),
    ``None`` keeps them parallel (zero parallax at infinity).
    """
    offsets = eye_offsets(ipd, eye)
    if convergence is not None:
        convergence = check_positive("convergence", convergence)
    return tuple(shifted_pinhole(camera, o, 0.0, convergence) for o in offsets)  # type: ignore[return-value]


def multiview_cameras(camera: Camera, views: int, baseline: float, *, convergence: float | None = None) -> list[Camera]:
    """``views`` cameras evenly spaced on a line along ``camera``'s +X axis, centred on it, the
    outermost ``baseline`` apart (view 0 leftmost). ``convergence`` shears them to a common
    zero-parallax plane (as light-field displays want); ``None`` = parallel."""
    views = check_count("views", views, 1, MAX_VIEWS)
    baseline = check_positive("baseline", baseline, allow_zero=True)
    if convergence is not None:
        convergence = check_positive("convergence", convergence)
    if views == 1:
        offsets = [0.0]
    else:
        offsets = list(np.linspace(-0.5 * baseline, 0.5 * baseline, views))
    return [shifted_pinhole(camera, float(o), 0.0, convergence) for o in offsets]


# --------------------------------------------------------------------------- motion in time
def check_end_camera(start: Camera, end: Camera) -> Camera:
    """The end camera of a motion must have the start's image size; returns it."""
    if not isinstance(end, Camera):
        raise AppError(f"end_camera: expected a Camera, got {type(end).__name__}")
    if end.shape != start.shape:
        raise AppError(
            f"end_camera: expected the ray tree's size {start.width}x{start.height}, got {end.width}x{end.height}"
        )
    return end


def shutter_times(samples: int, shutter: tuple[float, float] = (0.0, 1.0)) -> np.ndarray:
    """(samples,) stratified, deterministic times: the midpoints of ``samples`` equal slices of the
    shutter interval ``[open, close]`` ⊆ [0, 1] (one sample: the interval's midpoint)."""
    samples = check_count("samples", samples, 1, MAX_SAMPLES)
    try:
        t0, t1 = (float(v) for v in shutter)
    except (TypeError, ValueError):
        raise AppError(f"shutter: expected (open, close), got {shutter!r}") from None
    if not (math.isfinite(t0) and math.isfinite(t1) and 0.0 <= t0 <= t1 <= 1.0):
        raise AppError(f"shutter: expected 0 <= open <= close <= 1, got {shutter!r}")
    return t0 + (np.arange(samples) + 0.5) / samples * (t1 - t0)


def path_cameras(start: Camera, end: Camera, samples: int, shutter: tuple[float, float] = (0.0, 1.0)) -> list[Camera]:
    """Cameras at the :func:`shutter_times` on the path ``start`` -> ``end``."""
    end = check_end_camera(start, end)
    return [interpolate_camera(start, end, t) for t in shutter_times(samples, shutter)]


# --------------------------------------------------------------------------- exposures
def _coprime_stride(n: int) -> int:
    """An integer near n/φ that is coprime to n (decorrelates lens samples from time samples)."""
    if n <= 2:
        return 1
    k = max(1, int(round(n / ((1 + math.sqrt(5)) / 2))))
    while math.gcd(k, n) != 1:
        k += 1
    return k


@dataclass(frozen=True)
class Exposure:
    """How one output image integrates over the lens and the shutter.

    Args:
        samples: S pinhole images averaged (one sample = a pinhole at the lens centre, mid-shutter).
        aperture: thin-lens radius in world units (0 = pinhole, no depth of field), as Mitsuba's
            ``thinlens`` ``aperture_radius``.
        focus_distance: view depth (along the optical axis) of the plane in focus; required when
            ``aperture > 0``.
        end_camera: the camera at the end of the shutter interval (``None`` = no motion blur); the
            start is the eye's camera.
        shutter: ``(open, close)`` fractions of the path start -> end that the shutter is open.

    Sample i uses time ``shutter_times(S)[i]`` and lens point ``fibonacci_disk(S)[(i·k) mod S]``
    with k coprime to S, so that each time gets a different, well spread lens point.
    """

    samples: int = 1
    aperture: float = 0.0
    focus_distance: float | None = None
    end_camera: Camera | None = field(default=None, repr=False)
    shutter: tuple[float, float] = (0.0, 1.0)

    def __post_init__(self) -> None:
        object.__setattr__(self, "samples", check_count("samples", self.samples, 1, MAX_SAMPLES))
        object.__setattr__(self, "aperture", check_positive("aperture", self.aperture, allow_zero=True))
        if self.aperture > 0.0:
            if self.focus_distance is None:
                raise AppError("focus_distance: required when aperture > 0")
        if self.focus_distance is not None:
            object.__setattr__(self, "focus_distance", check_positive("focus_distance", self.focus_distance))
        shutter_times(1, self.shutter)  # validates

    @property
    def has_lens(self) -> bool:
        return self.aperture > 0.0

    @property
    def has_motion(self) -> bool:
        return self.end_camera is not None

    def cameras(self, start: Camera, eye_offset: float = 0.0, convergence: float | None = None,
                end: Camera | None = None) -> list[Camera]:
        """The S sample cameras of this exposure for the eye at ``eye_offset`` along the camera's
        +X axis (0 = the camera itself), following the order time -> eye -> lens of the module doc.

        Args:
            start: the camera at shutter time 0 (usually the ray tree's).
            eye_offset, convergence: the eye's place in the rig (see :func:`stereo_cameras`).
            end: overrides ``self.end_camera`` (the same rig offset is applied to it per sample).
        """
        end = end if end is not None else self.end_camera
        s = self.samples
        if end is not None:
            check_end_camera(start, end)
            times = shutter_times(s, self.shutter)
            bodies = [interpolate_camera(start, end, t) for t in times]
        else:
            bodies = [start] * s
        lens = fibonacci_disk(s) * self.aperture if self.has_lens else np.zeros((s, 2))
        k = _coprime_stride(s)
        out = []
        for i, body in enumerate(bodies):
            cam = shifted_pinhole(body, eye_offset, 0.0, convergence) if (eye_offset or convergence) else body
            if self.has_lens:
                u, v = lens[(i * k) % s]
                cam = shifted_pinhole(cam, float(u), float(v), self.focus_distance)
            out.append(cam)
        return out


def eye_offsets(ipd: float, eye: str = "cyclopean") -> tuple[float, float]:
    """(left, right) offsets along the camera's +X axis of the two eyes (see :func:`stereo_cameras`)."""
    ipd = check_positive("ipd", ipd)
    if eye not in EYES:
        raise AppError(f"eye: expected one of {', '.join(EYES)}, got {eye!r}")
    return (-0.5 * ipd, 0.5 * ipd) if eye == "cyclopean" else (0.0, ipd)


def multiview_offsets(views: int, baseline: float) -> list[float]:
    """Offsets along +X of ``views`` evenly spaced cameras spanning ``baseline`` (centred)."""
    views = check_count("views", views, 1, MAX_VIEWS)
    baseline = check_positive("baseline", baseline, allow_zero=True)
    if views == 1:
        return [0.0]
    return [float(o) for o in np.linspace(-0.5 * baseline, 0.5 * baseline, views)]


__all__ = [
    "AppError", "Exposure", "fibonacci_disk", "lens_cameras", "stereo_cameras", "multiview_cameras",
    "interpolate_camera", "path_cameras", "shutter_times", "shifted_pinhole", "slerp",
    "rotation_to_quaternion", "quaternion_to_rotation", "eye_offsets", "multiview_offsets", "check_end_camera",
]
