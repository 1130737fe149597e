"""The :class:`Scene` (a loaded ``mi.Scene`` and what the renderer needs about it), the built-in
scene record :class:`Builtin`, and the one conversion of Mitsuba's sensor frame (+X left, +Y up, +Z
forward, ``to_world``) to our OpenGL camera (+X right, +Y up, looking along −Z): :func:`camera_from_mitsuba`.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from ...camera import Camera
from ...errors import CameraError, SceneError
from ...materials import MaterialTable


# ---------------------------------------------------------------------------------- camera conversion
def camera_from_mitsuba(to_world, fov_deg: float, fov_axis: str, width: int, height: int, *, near: float = 0.01, far: float = 1000.0) -> Camera:
    """Convert a Mitsuba perspective sensor to a :class:`~specwarp.camera.Camera`.

    Mitsuba's camera space is +X left, +Y up, +Z forward; ours (OpenGL) is +X right, +Y up,
    −Z forward, so ``cam_to_world = to_world · diag(−1, 1, −1, 1)``. The fov is measured along
    ``fov_axis`` (``x``, ``y``, ``diagonal``, ``smaller``, ``larger``; Mitsuba's meaning) and
    converted to our vertical fov: ``tan(fy/2) = tan(f/2) · (H / L)`` where L is the image extent
    along that axis.

    Args:
        to_world: (4, 4) Mitsuba sensor ``to_world`` (camera -> world), may include no scale.
        fov_deg: the field of view in degrees along ``fov_axis``.
        fov_axis: which image extent ``fov_deg`` spans.
        width, height: image size in pixels.
    """
    m = np.asarray(to_world, dtype=np.float64)
    if m.shape != (4, 4) or not np.all(np.isfinite(m)):
        raise CameraError(f"sensor to_world: expected a finite 4x4 matrix, got shape {m.shape}")
    axis = str(fov_axis).lower()
    w, h = float(width), float(height)
    extents = {"x": w, "y": h, "diagonal": math.hypot(w, h), "smaller": min(w, h), "larger": max(w, h)}
    if axis not in extents:
        raise CameraError(f"sensor fov_axis: expected one of {', '.join(extents)}, got {fov_axis!r}")
    if not (0.0 < float(fov_deg) < 180.0):
        raise CameraError(f"sensor fov: expected a value in (0, 180) degrees, got {fov_deg!r}")
    t = math.tan(math.radians(float(fov_deg)) / 2.0) * h / extents[axis]
    fov_y = math.degrees(2.0 * math.atan(t))
    c2w = m @ np.diag([-1.0, 1.0, -1.0, 1.0])
    # remove any uniform scale Mitsuba would tolerate in to_world
    for i in range(3):
        n = np.linalg.norm(c2w[:3, i])
        if n <= 0:
            raise CameraError("sensor to_world: degenerate (zero) axis")
        c2w[:3, i] /= n
    return Camera.from_cam_to_world(c2w, width=int(width), height=int(height), fov_y_deg=fov_y, near=near, far=far)


def camera_from_sensor(sensor) -> Camera:
    """The :class:`Camera` of a loaded Mitsuba perspective sensor (its film size, ``x_fov``, ``to_world``)."""
    import mitsuba as mi

    params = mi.traverse(sensor)
    keys = set(params.keys())
    if "x_fov" not in keys or "to_world" not in keys:
        raise SceneError(f"sensor: expected a perspective sensor (with x_fov and to_world), got {sensor.class_name()}")
    size = sensor.film().size()
    w, h = int(size[0]), int(size[1])
    xfov = float(np.asarray(params["x_fov"]).reshape(-1)[0])
    to_world = np.asarray(params["to_world"].matrix, dtype=np.float64).reshape(4, 4)
    near = float(np.asarray(params["near_clip"]).reshape(-1)[0]) if "near_clip" in keys else 0.01
    far = float(np.asarray(params["far_clip"]).reshape(-1)[0]) if "far_clip" in keys else 1000.0
    return camera_from_mitsuba(to_world, xfov, "x", w, h, near=near, far=max(far, near * 2))


# ---------------------------------------------------------------------------------- the Scene
@dataclass
class Scene:
    """A loaded scene and what the renderer needs about it.

    Attributes:
        name: built-in name or the XML path.
        mi_scene: the ``mi.Scene``.
        scale: a typical camera-to-subject distance (scene units), for sizing camera motions.
        description: one line.
        materials: the material table (entry 0 diffuse).
        shape_materials: {shape id: material index}.
        ambient: (3,) analytic ambient radiance (albedo · ambient is added to diffuse shading when
            ``gi=False``) or None.
        light_with_environment: whether non-delta emitters (area lights, the environment) light
            the scene by sampled direct lighting; False for built-ins (the analytic ambient term
            replaces the sky light, so renders are noise-free).
        environment_as_ambient: XML scenes loaded with ``environment="ambient"``: the environment
            emitter does not light diffuse surfaces by samples; its mean radiance is the analytic
            ``ambient`` instead (unoccluded, noise-free). Area lights stay sampled.
    """

    name: str
    mi_scene: Any
    scale: float
    description: str = ""
    materials: MaterialTable = field(default_factory=MaterialTable)
    shape_materials: dict = field(default_factory=dict)
    ambient: tuple[float, float, float] | None = None
    light_with_environment: bool = True
    environment_as_ambient: bool = False
    _camera: dict | Camera | None = None
    _kernel_tables: Any = field(default=None, repr=False)

    @property
    def native_size(self) -> tuple[int, int] | None:
        """(width, height) of the XML sensor's film, or None (built-ins, sensorless XML)."""
        c = self._camera
        return (c.width, c.height) if isinstance(c, Camera) else None

    def default_camera(self, width: int = 640, height: int = 360) -> Camera:
        """The scene's default view at ``width`` × ``height`` (built-ins: a fixed look-at; XML: its sensor)."""
        c = self._camera
        if isinstance(c, Camera):
            if (c.width, c.height) == (width, height):
                return c
            # keep the horizontal extent of the XML sensor when the aspect changes? keep vertical fov
            return c.with_size(width, height)
        if isinstance(c, dict):
            return Camera.look_at(c["eye"], c["target"], c.get("up", (0, 1, 0)), width=width, height=height, fov_y_deg=c["fov_y_deg"])
        # no sensor: look at the bounding box from the +Z side
        bb = self.mi_scene.bbox()
        lo, hi = np.array(bb.min, dtype=np.float64).reshape(-1), np.array(bb.max, dtype=np.float64).reshape(-1)
        ctr = 0.5 * (lo + hi)
        r = max(float(np.linalg.norm(hi - lo)) * 0.5, 1e-3)
        eye = ctr + np.array([0.0, 0.35 * r, 2.2 * r])
        return Camera.look_at(eye, ctr, (0, 1, 0), width=width, height=height, fov_y_deg=45.0, near=1e-3 * r, far=100 * r)

    def __repr__(self) -> str:
        return f"Scene({self.name!r}, {len(self.mi_scene.shapes())} shapes, {len(self.materials)} materials)"



@dataclass(frozen=True)
class Builtin:
    """A built-in scene: its Mitsuba dictionary builder, one-line description, default look-at
    camera ``{"eye", "target", "fov_y_deg"}``, typical camera-to-subject distance and analytic ambient."""

    build: Callable[[], dict]
    description: str
    camera: dict
    scale: float
    ambient: tuple[float, float, float] = (0.2, 0.21, 0.25)
