"""Pinhole camera with the conventions of docs/conventions.md §3.

* World: right-handed, +Y up.
* ``world_to_cam``: an OpenGL view matrix (world -> camera); the camera looks along -Z, +Y up, +X right.
* Pixels: ``x`` to the right, ``y`` **down**, origin at the top-left corner of the image; pixel
  ``(i, j)`` (column, row) has its centre at continuous coordinates ``(i + 0.5, j + 0.5)``.
* ``fov_y_deg``: vertical field of view; square pixels (aspect = width / height).
* ``principal_point``: optional ``(cx, cy)`` in pixels where the optical axis meets the image
  (default the centre ``(W/2, H/2)``); an off-centre one gives the sheared frusta of thin-lens
  samples and stereo rigs. ``x = cx + f·X/(−Z)``, ``y = cy − f·Y/(−Z)`` with ``f = (H/2)/tan(fov_y/2)``.
* Depth of a root node: Euclidean ray length from the eye, not view-space z.

The camera file (``camera.json``) is
``{"width", "height", "fov_y_deg", "eye": [x,y,z], "target": [x,y,z], "up": [x,y,z]}`` with optional
``"near"``, ``"far"``, or ``"view_matrix"`` (4x4 row-major, world -> camera) in place of eye/target/up.

>>> cam = Camera.look_at([0, 0, 5], [0, 0, 0], [0, 1, 0], width=160, height=90, fov_y_deg=45)
>>> [round(float(v), 6) for v in cam.project([0, 0, 0])]   # the target lands on the image centre
[80.0, 45.0, 5.0]
"""
from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .errors import CameraError
from .jsonfile import read_json

_REQUIRED = ("width", "height", "fov_y_deg")


def _finite_vec(name: str, v: Any, n: int) -> np.ndarray:
    try:
        a = np.asarray(v, dtype=np.float64)
    except (TypeError, ValueError):
        raise CameraError(f"{name}: expected {n} numbers, got {v!r}") from None
    if a.shape != (n,):
        raise CameraError(f"{name}: expected {n} numbers, got shape {a.shape} ({v!r})")
    if not np.all(np.isfinite(a)):
        raise CameraError(f"{name}: expected finite numbers, got {a.tolist()}")
    return a


def _positive_int(name: str, v: Any) -> int:
    if isinstance(v, bool) or not isinstance(v, (int, np.integer)) and not (
        isinstance(v, float) and float(v).is_integer()
    ):
        raise CameraError(f"{name}: expected a positive integer, got {v!r}")
    iv = int(v)
    if iv <= 0 or iv > 65536:
        raise CameraError(f"{name}: expected an integer in [1, 65536], got {v!r}")
    return iv


@dataclass(frozen=True)
class Camera:
    """A pinhole camera: size, vertical field of view and an OpenGL world->camera matrix.

    Args:
        width, height: image size in pixels.
        fov_y_deg: vertical field of view in degrees, in (0, 180).
        world_to_cam: (4, 4) float64 rigid transform, world -> camera (OpenGL view matrix).
        near, far: clip distances (used by depth mappings and renderers), 0 < near < far.
    """

    width: int
    height: int
    fov_y_deg: float
    world_to_cam: np.ndarray = field(repr=False)
    near: float = 0.01
    far: float = 1000.0
    principal_point: tuple[float, float] | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "width", _positive_int("width", self.width))
        object.__setattr__(self, "height", _positive_int("height", self.height))
        try:
            fov = float(self.fov_y_deg)
        except (TypeError, ValueError):
            raise CameraError(f"fov_y_deg: expected a number, got {self.fov_y_deg!r}") from None
        if not math.isfinite(fov) or not 0.0 < fov < 180.0:
            raise CameraError(f"fov_y_deg: expected a value in (0, 180) degrees, got {self.fov_y_deg!r}")
        object.__setattr__(self, "fov_y_deg", fov)
        for name in ("near", "far"):
            try:
                val = float(getattr(self, name))
            except (TypeError, ValueError):
                raise CameraError(f"{name}: expected a number, got {getattr(self, name)!r}") from None
            if not math.isfinite(val) or val <= 0:
                raise CameraError(f"{name}: expected a finite positive number, got {val!r}")
            object.__setattr__(self, name, val)
        if self.near >= self.far:
            raise CameraError(f"near/far: expected near < far, got near={self.near}, far={self.far}")
        m = np.asarray(self.world_to_cam, dtype=np.float64)
        if m.shape != (4, 4):
            raise CameraError(f"view_matrix: expected a 4x4 matrix, got shape {m.shape}")
        if not np.all(np.isfinite(m)):
            raise CameraError("view_matrix: expected finite numbers, got NaN or Inf")
        if not np.allclose(m[3], [0, 0, 0, 1], atol=1e-6):
            raise CameraError(f"view_matrix: expected last row [0, 0, 0, 1], got {m[3].tolist()}")
        r = m[:3, :3]
        if not np.allclose(r @ r.T, np.eye(3), atol=1e-4) or np.linalg.det(r) < 0:
            raise CameraError(
                "view_matrix: expected a rigid transform (orthonormal rotation, det +1, no scale), "
                f"got rotation rows {np.round(r, 4).tolist()}"
            )
        m = m.copy()
        m.setflags(write=False)
        object.__setattr__(self, "world_to_cam", m)
        if self.principal_point is None:
            pp = (self.width / 2.0, self.height / 2.0)
        else:
            pp = tuple(_finite_vec("principal_point", self.principal_point, 2).tolist())
        object.__setattr__(self, "principal_point", (float(pp[0]), float(pp[1])))

    # ------------------------------------------------------------------ constructors
    @classmethod
    def look_at(
        cls,
        eye,
        target,
        up=(0.0, 1.0, 0.0),
        *,
        width: int,
        height: int,
        fov_y_deg: float,
        near: float = 0.01,
        far: float = 1000.0,
        principal_point: tuple[float, float] | None = None,
    ) -> "Camera":
        """A camera at ``eye`` looking at ``target`` with ``up`` as the approximate up vector."""
        e = _finite_vec("eye", eye, 3)
        t = _finite_vec("target", target, 3)
        u = _finite_vec("up", up, 3)
        fwd = t - e
        if np.linalg.norm(fwd) < 1e-9:
            raise CameraError(f"eye/target: expected distinct points, got eye == target == {e.tolist()}")
        fwd /= np.linalg.norm(fwd)
        if np.linalg.norm(u) < 1e-9:
            raise CameraError("up: expected a non-zero vector, got [0, 0, 0]")
        right = np.cross(fwd, u)
        if np.linalg.norm(right) < 1e-6 * np.linalg.norm(u):
            raise CameraError(f"up: expected a vector not parallel to the view direction, got {u.tolist()}")
        right /= np.linalg.norm(right)
        true_up = np.cross(right, fwd)
        cam_to_world = np.eye(4)
        cam_to_world[:3, 0] = right
        cam_to_world[:3, 1] = true_up
        cam_to_world[:3, 2] = -fwd
        cam_to_world[:3, 3] = e
        return cls.from_cam_to_world(
            cam_to_world, width=width, height=height, fov_y_deg=fov_y_deg, near=near, far=far, principal_point=principal_point
        )

    @classmethod
    def from_view_matrix(cls, world_to_cam, *, width: int, height: int, fov_y_deg: float, near: float = 0.01, far: float = 1000.0, principal_point=None) -> "Camera":
        """A camera from an OpenGL view matrix (4x4, world -> camera)."""
        return cls(width, height, fov_y_deg, np.asarray(world_to_cam, dtype=np.float64), near, far, principal_point)

    @classmethod
    def from_cam_to_world(cls, cam_to_world, *, width: int, height: int, fov_y_deg: float, near: float = 0.01, far: float = 1000.0, principal_point=None) -> "Camera":
        """A camera from its camera -> world transform (columns: right, up, back, eye)."""
        c2w = np.asarray(cam_to_world, dtype=np.float64)
        if c2w.shape != (4, 4) or not np.all(np.isfinite(c2w)):
            raise CameraError(f"cam_to_world: expected a finite 4x4 matrix, got shape {c2w.shape}")
        w2c = np.eye(4)
        r = c2w[:3, :3]
        w2c[:3, :3] = r.T
        w2c[:3, 3] = -r.T @ c2w[:3, 3]
        return cls(width, height, fov_y_deg, w2c, near, far, principal_point)

    # ------------------------------------------------------------------ derived quantities
    @property
    def cam_to_world(self) -> np.ndarray:
        """(4, 4) camera -> world transform."""
        r = self.world_to_cam[:3, :3]
        out = np.eye(4)
        out[:3, :3] = r.T
        out[:3, 3] = -r.T @ self.world_to_cam[:3, 3]
        return out

    @property
    def eye(self) -> np.ndarray:
        """(3,) camera position in world space."""
        return self.cam_to_world[:3, 3]

    @property
    def forward(self) -> np.ndarray:
        """(3,) unit viewing direction (the camera's -Z axis) in world space."""
        return -self.world_to_cam[2, :3]

    @property
    def up(self) -> np.ndarray:
        """(3,) unit up direction (the camera's +Y axis) in world space."""
        return self.world_to_cam[1, :3].copy()

    @property
    def right(self) -> np.ndarray:
        """(3,) unit right direction (the camera's +X axis) in world space."""
        return self.world_to_cam[0, :3].copy()

    @property
    def aspect(self) -> float:
        return self.width / self.height

    @property
    def tan_half_fov_y(self) -> float:
        return math.tan(math.radians(self.fov_y_deg) / 2.0)

    @property
    def focal_px(self) -> float:
        """Focal length in pixels: ``(height / 2) / tan(fov_y / 2)``."""
        return 0.5 * self.height / self.tan_half_fov_y

    @property
    def shape(self) -> tuple[int, int]:
        """(H, W)."""
        return (self.height, self.width)

    @property
    def is_centred(self) -> bool:
        return self.principal_point == (self.width / 2.0, self.height / 2.0)

    def projection_matrix(self) -> np.ndarray:
        """(4, 4) OpenGL perspective projection (camera -> clip) with this camera's near/far
        and principal point."""
        f = 1.0 / self.tan_half_fov_y
        n, fa = self.near, self.far
        cx, cy = self.principal_point
        p = np.zeros((4, 4))
        p[0, 0] = f / self.aspect
        p[1, 1] = f
        p[0, 2] = -(2.0 * cx / self.width - 1.0)
        p[1, 2] = 2.0 * cy / self.height - 1.0
        p[2, 2] = (fa + n) / (n - fa)
        p[2, 3] = 2 * fa * n / (n - fa)
        p[3, 2] = -1.0
        return p

    def with_size(self, width: int, height: int) -> "Camera":
        """The same pose and vertical fov at another image size (principal point scaled)."""
        cx, cy = self.principal_point
        pp = (cx * width / self.width, cy * height / self.height)
        return Camera(width, height, self.fov_y_deg, self.world_to_cam, self.near, self.far, pp)

    def with_pose(self, world_to_cam) -> "Camera":
        """The same intrinsics with another world -> camera matrix."""
        return Camera(self.width, self.height, self.fov_y_deg, np.asarray(world_to_cam, dtype=np.float64), self.near, self.far, self.principal_point)

    def with_principal_point(self, cx: float, cy: float) -> "Camera":
        return Camera(self.width, self.height, self.fov_y_deg, self.world_to_cam, self.near, self.far, (cx, cy))

    def intrinsics(self) -> tuple[float, float, float]:
        """``(f, cx, cy)`` in pixels: ``x = cx + f·X/(−Z)``, ``y = cy − f·Y/(−Z)`` (camera space)."""
        return (self.focal_px, self.principal_point[0], self.principal_point[1])

    # ------------------------------------------------------------------ rays and projection
    def pixel_grid(self) -> tuple[np.ndarray, np.ndarray]:
        """Continuous coordinates of pixel centres: x (H, W) and y (H, W), float64."""
        x = np.arange(self.width, dtype=np.float64) + 0.5
        y = np.arange(self.height, dtype=np.float64) + 0.5
        return np.meshgrid(x, y)

    def directions_cam(self, x, y) -> np.ndarray:
        """Unit camera-space directions through continuous pixel coordinates x, y: (..., 3)."""
        x = np.asarray(x, dtype=np.float64)
        y = np.asarray(y, dtype=np.float64)
        f, cx, cy = self.intrinsics()
        xc = (x - cx) / f
        yc = (cy - y) / f
        d = np.stack([xc, yc, -np.ones_like(xc)], axis=-1)
        return d / np.linalg.norm(d, axis=-1, keepdims=True)

    def ray(self, x, y) -> tuple[np.ndarray, np.ndarray]:
        """World-space ray through continuous pixel coordinates: origin (3,), unit direction (..., 3)."""
        d = self.directions_cam(x, y) @ self.world_to_cam[:3, :3]  # R^T applied to row vectors
        return self.eye, d

    def ray_directions(self) -> np.ndarray:
        """(H, W, 3) float64 unit world directions through every pixel centre."""
        x, y = self.pixel_grid()
        return self.ray(x, y)[1]

    def unproject(self, x, y, dist) -> np.ndarray:
        """World points at ray length ``dist`` from the eye through pixel coordinates x, y: (..., 3)."""
        o, d = self.ray(x, y)
        return o + d * np.asarray(dist, dtype=np.float64)[..., None]

    def to_camera(self, points) -> np.ndarray:
        """World points (..., 3) -> camera-space points (..., 3)."""
        p = np.asarray(points, dtype=np.float64)
        return p @ self.world_to_cam[:3, :3].T + self.world_to_cam[:3, 3]

    def project(self, points) -> np.ndarray:
        """World points (..., 3) -> (..., 3) ``(x, y, dist)``: continuous pixel coordinates and ray length.

        Points behind the camera (view-space z >= 0) get x = y = NaN.
        """
        pc = self.to_camera(points)
        zc = -pc[..., 2]
        f, cx, cy = self.intrinsics()
        with np.errstate(divide="ignore", invalid="ignore"):
            x = cx + f * pc[..., 0] / zc
            y = cy - f * pc[..., 1] / zc
        behind = zc <= 0
        x = np.where(behind, np.nan, x)
        y = np.where(behind, np.nan, y)
        return np.stack([x, y, np.linalg.norm(pc, axis=-1)], axis=-1)

    def project_direction(self, dirs) -> np.ndarray:
        """World directions (..., 3) (points at infinity) -> (..., 2) continuous pixel coordinates."""
        dc = np.asarray(dirs, dtype=np.float64) @ self.world_to_cam[:3, :3].T
        zc = -dc[..., 2]
        f, cx, cy = self.intrinsics()
        with np.errstate(divide="ignore", invalid="ignore"):
            x = cx + f * dc[..., 0] / zc
            y = cy - f * dc[..., 1] / zc
        return np.stack([np.where(zc > 0, x, np.nan), np.where(zc > 0, y, np.nan)], axis=-1)

    # ------------------------------------------------------------------ files
    def to_dict(self) -> dict:
        """The camera.json dictionary (with ``view_matrix``, plus eye/target/up for readability)."""
        return {
            "width": self.width,
            "height": self.height,
            "fov_y_deg": self.fov_y_deg,
            "near": self.near,
            "far": self.far,
            "view_matrix": self.world_to_cam.tolist(),
            **({} if self.is_centred else {"principal_point": list(self.principal_point)}),
        }

    @classmethod
    def from_dict(cls, d: Any, *, source: str = "camera") -> "Camera":
        """Parse a camera.json dictionary; errors name the field (``source: field: ...``)."""
        if not isinstance(d, dict):
            raise CameraError(f"{source}: expected a JSON object, got {type(d).__name__}")
        try:
            for k in _REQUIRED:
                if k not in d:
                    raise CameraError(f"{k}: missing (required fields: {', '.join(_REQUIRED)})")
            kw = dict(width=d["width"], height=d["height"], fov_y_deg=d["fov_y_deg"])
            for k in ("near", "far", "principal_point"):
                if k in d:
                    kw[k] = d[k]
            if "view_matrix" in d:
                if any(k in d for k in ("eye", "target")):
                    raise CameraError("view_matrix: give either view_matrix or eye/target/up, not both")
                m = d["view_matrix"]
                try:
                    m = np.asarray(m, dtype=np.float64)
                except (TypeError, ValueError):
                    raise CameraError(f"view_matrix: expected a 4x4 array of numbers, got {d['view_matrix']!r}") from None
                return cls.from_view_matrix(m, **kw)
            for k in ("eye", "target"):
                if k not in d:
                    raise CameraError(f"{k}: missing (give eye, target and up, or view_matrix)")
            return cls.look_at(d["eye"], d["target"], d.get("up", [0.0, 1.0, 0.0]), **kw)
        except CameraError as e:
            raise CameraError(f"{source}: {e}") from None

    def save(self, path: str | os.PathLike) -> None:
        from .atomic import atomic_open

        with atomic_open(path, "w", "camera") as f:
            json.dump(self.to_dict(), f, indent=2)

    @classmethod
    def load(cls, path: str | os.PathLike) -> "Camera":
        """Read a camera.json; a missing file, bad JSON or bad value is a :class:`CameraError`."""
        d = read_json(path, "camera", CameraError, 1 << 20, parse_constant=lambda c: float(c))
        return cls.from_dict(d, source=str(path))

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Camera):
            return NotImplemented
        return (
            self.width == other.width
            and self.height == other.height
            and self.fov_y_deg == other.fov_y_deg
            and self.near == other.near
            and self.far == other.far
            and np.array_equal(self.world_to_cam, other.world_to_cam)
            and self.principal_point == other.principal_point
        )

    def __hash__(self) -> int:
        return hash((self.width, self.height, self.fov_y_deg, self.world_to_cam.tobytes()))
