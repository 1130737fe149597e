"""The applications of one ray tree (paper §1, Fig. 10): stereo, multi-view, depth of field, motion
blur and their combinations, each as a function of a :class:`~specwarp.client.Warper`.

Every output image is an exposure (see :mod:`specwarp.apps.rig`): the mean of S warps of the same
ray tree to S pinhole sample cameras. The tree is decoded and uploaded once
(``Warper.prepare``); each exposure is one ``Warper.warp_many`` batch (:mod:`specwarp.client.batch`:
the children's hole filling shared by the S samples, no host read until the end, ``dr.freeze``
replays with ``Warper(frozen=True)``), read back to NumPy once per output image (``expose(...,
batch=False)``: S ``Warper.warp`` calls instead). A stereo pair with depth of field is two batches
of S warps of one prepared tree.

>>> from specwarp.client import Warper                                  # doctest: +SKIP
>>> w = Warper(tree.camera.width, tree.camera.height)                   # doctest: +SKIP
>>> pair = stereo(w, tree, ipd=0.064, exposure=Exposure(samples=16, aperture=0.02, focus_distance=4.0))  # doctest: +SKIP
>>> pair.left.image.shape                                               # doctest: +SKIP
(720, 1280, 3)
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np

from ..backend import dr_module
from ..camera import Camera
from ..raytree import RayTree
from .rig import (
    AppError,
    Exposure,
    check_positive,
    eye_offsets,
    multiview_offsets,
)

METHODS = ("ours", "diffuse", "naive", "none")
SOLVERS = ("gn", "gd")
# guards against requests the warp cannot serve (a rig wider than the scene is deep)
MAX_RIG_FRACTION = 0.5


@dataclass
class Exposed:
    """One output image of an application.

    Attributes:
        image: (H, W, 3) float32 linear RGB, the mean of the sample warps (never NaN).
        cameras: the S sample cameras averaged.
        seconds: wall time of the S warps and the mean (synchronised).
        warp_ms: per-sample wall milliseconds.
        converged: {node path: mean fraction of converged specular pixels over the samples}.
    """

    image: np.ndarray
    cameras: list[Camera]
    seconds: float
    warp_ms: list[float] = field(default_factory=list)
    converged: dict[str, float] = field(default_factory=dict)


@dataclass
class StereoResult:
    """Left and right eye exposures (and the rig that made them)."""

    left: Exposed
    right: Exposed
    ipd: float
    eye: str

    @property
    def seconds(self) -> float:
        return self.left.seconds + self.right.seconds


@dataclass
class MultiviewResult:
    """``views`` exposures on a line, view 0 leftmost."""

    views: list[Exposed]
    baseline: float

    @property
    def images(self) -> list[np.ndarray]:
        return [v.image for v in self.views]

    @property
    def seconds(self) -> float:
        return sum(v.seconds for v in self.views)


# --------------------------------------------------------------------------- helpers
def check_method(method: str, solver: str) -> None:
    if method not in METHODS:
        raise AppError(f"method: expected one of {', '.join(METHODS)}, got {method!r}")
    if solver not in SOLVERS:
        raise AppError(f"solver: expected one of {', '.join(SOLVERS)}, got {solver!r}")


def scene_depth(tree: RayTree) -> float:
    """Median ray length of the tree's valid, finite root pixels (a typical subject distance)."""
    d = tree.nodes["D"]
    z = d.z[d.valid & np.isfinite(d.z)]
    if z.size == 0:
        raise AppError("tree: no valid finite root pixels (nothing to warp)")
    return float(np.median(z))


def check_rig_extent(name: str, value: float, tree: RayTree) -> float:
    """``value`` (a rig size in world units) must not exceed half the median scene depth."""
    limit = MAX_RIG_FRACTION * scene_depth(tree)
    return check_positive(name, value, allow_zero=True, upper=limit)


@dataclass
class PreparedTree:
    """A ray tree with its ``Warper.prepare`` result: pass it to every application to decode and
    upload the tree once for all of them."""

    tree: RayTree
    prepared: Any

    @property
    def camera(self) -> Camera:
        return self.tree.camera


def prepare(warper, tree: RayTree) -> PreparedTree:
    """Decode and upload ``tree`` once (``Warper.prepare``) for any number of applications."""
    if isinstance(tree, PreparedTree):
        return tree
    if not isinstance(tree, RayTree):
        raise AppError(f"tree: expected a RayTree or PreparedTree, got {type(tree).__name__}")
    _check_size(warper, tree.camera)
    return PreparedTree(tree, warper.prepare(tree))


def _check_size(warper, camera: Camera) -> None:
    w, h = getattr(warper, "width", camera.width), getattr(warper, "height", camera.height)
    if (w, h) != (camera.width, camera.height):
        raise AppError(f"tree: expected the warper's size {w}x{h}, got {camera.width}x{camera.height}")


def _to_numpy_hw3(x, h: int, w: int) -> np.ndarray:
    a = np.asarray(x, dtype=np.float32)
    if a.shape == (h, w, 3):
        return a
    if a.shape == (3, h * w):
        return np.ascontiguousarray(a.T.reshape(h, w, 3))
    if a.size == h * w * 3:
        return a.reshape(h, w, 3)
    raise AppError(f"warp image: expected {h * w * 3} values, got shape {a.shape}")


def _sync() -> None:
    import drjit as dr

    dr.sync_thread()


def expose(warper, prepared, cameras: Sequence[Camera], *, method: str = "ours", solver: str = "gn",
           height: int | None = None, width: int | None = None, on_sample=None, batch: bool = True,
           **batch_options) -> Exposed:
    """Mean of the warps of one prepared tree to ``cameras`` (the core of every application).

    Args:
        warper: the client (``Warper``).
        prepared: ``Warper.prepare(tree)`` (decoded once, reused for every camera).
        cameras: S >= 1 sample cameras of the tree's size.
        method, solver: passed to the warper.
        on_sample: optional callable run after each sample warp (progress bars).
        batch: ``True`` (default): one ``Warper.warp_many`` (hole filling once per exposure, the
            samples seeded from a reference sample: :mod:`specwarp.client.batch`; ``batch_options``
            are its ``seed``, ``fill``, ``seed_deg``). ``False``: S ``Warper.warp`` calls, the sum
            kept in Dr.Jit (``WarpResult.image_dr``), read back once.
    Raises:
        AppError: no cameras; WarpError: a camera of another size (from the warper).
    """
    import drjit as dr

    if not cameras:
        raise AppError("samples: expected at least one sample camera")
    h = height or cameras[0].height
    w = width or cameras[0].width
    t0 = time.perf_counter()
    if batch and hasattr(warper, "warp_many"):
        r = warper.warp_many(prepared, list(cameras), method=method, solver=solver, mean=True, on_sample=on_sample,
                             **batch_options)
        image = np.nan_to_num(r.image, nan=0.0, posinf=0.0, neginf=0.0).astype(np.float32, copy=False)
        return Exposed(image, list(cameras), time.perf_counter() - t0, list(r.sample_ms), r.mean_converged())
    acc = None
    ms: list[float] = []
    conv_sum: dict[str, float] = {}
    for cam in cameras:
        ts = time.perf_counter()
        res = warper.warp(prepared, cam, method=method, solver=solver)
        acc = res.image_dr if acc is None else acc + res.image_dr  # Array3f, N = H·W
        dr.eval(acc)
        ms.append((time.perf_counter() - ts) * 1e3)
        if on_sample is not None:
            on_sample()
        for k, v in (res.converged or {}).items():
            conv_sum[k] = conv_sum.get(k, 0.0) + float(v)
    s = len(cameras)
    m = getattr(warper, "m", None) or dr_module()
    acc = acc * dr.opaque(m.Float, 1.0 / s)  # S as data: one kernel for every S
    image = _to_numpy_hw3(acc.numpy(), h, w)
    _sync()
    image = np.nan_to_num(image, nan=0.0, posinf=0.0, neginf=0.0).astype(np.float32, copy=False)
    return Exposed(image, list(cameras), time.perf_counter() - t0, ms, {k: v / s for k, v in conv_sum.items()})


def eye_exposures(warper, tree, offsets: Sequence[float], *, exposure: Exposure | None = None,
                  convergence: float | None = None, method: str = "ours", solver: str = "gn",
                  on_sample=None, batch: bool = True, batch_options: dict | None = None) -> list[Exposed]:
    """One exposure per eye of a rig on the camera's +X axis, all from one ``prepare``.

    Args:
        warper: the client.
        tree: a RayTree, or a :class:`PreparedTree` to share one ``prepare`` between calls.
        offsets: eye offsets along the tree camera's +X axis (world units).
        exposure: lens and shutter integration (default: one pinhole sample per eye).
        convergence: view depth of the zero-parallax plane (``None`` = parallel rig).
        on_sample: optional callable run after each sample warp.
        batch, batch_options: :func:`expose`'s ``batch`` and its ``Warper.warp_many`` options.
    """
    check_method(method, solver)
    exposure = exposure or Exposure()
    pt = prepare(warper, tree)
    if exposure.has_lens:
        check_rig_extent("aperture", exposure.aperture, pt.tree)
    return [
        expose(warper, pt.prepared, exposure.cameras(pt.camera, eye_offset=o, convergence=convergence), method=method, solver=solver,
               on_sample=on_sample, batch=batch, **(batch_options or {}))
        for o in offsets
    ]


# --------------------------------------------------------------------------- the applications
def stereo(warper, tree, ipd: float = 0.064, *, eye: str = "cyclopean", convergence: float | None = None,
           exposure: Exposure | None = None, method: str = "ours", solver: str = "gn") -> StereoResult:
    """Both eyes of a stereo pair from one ray tree (paper Fig. 10, middle row).

    ``eye="cyclopean"``: the tree's camera is the midpoint of the eyes; ``"left"``: it is the left
    eye. With ``exposure`` each eye gets depth of field and/or motion blur (Fig. 10, bottom row).
    ``ipd`` (world units) is at most half the median scene depth.
    """
    offs = eye_offsets(ipd, eye)
    tree = prepare(warper, tree)
    check_rig_extent("ipd", ipd, tree.tree)
    left, right = eye_exposures(warper, tree, offs, exposure=exposure, convergence=convergence, method=method, solver=solver)
    return StereoResult(left, right, float(ipd), eye)


def multiview(warper, tree, views: int, baseline: float, *, convergence: float | None = None,
              exposure: Exposure | None = None, method: str = "ours", solver: str = "gn") -> MultiviewResult:
    """``views`` views evenly spaced over ``baseline`` on the camera's +X axis, centred on it."""
    offs = multiview_offsets(views, baseline)
    tree = prepare(warper, tree)
    check_rig_extent("baseline", baseline, tree.tree)
    return MultiviewResult(eye_exposures(warper, tree, offs, exposure=exposure, convergence=convergence, method=method, solver=solver), float(baseline))


def depth_of_field(warper, tree, aperture: float, focus_distance: float, samples: int = 16, *,
                   end_camera: Camera | None = None, shutter=(0.0, 1.0), method: str = "ours", solver: str = "gn") -> Exposed:
    """A thin-lens image: the mean of ``samples`` warps to pinholes on the lens disk of radius
    ``aperture``, each sheared to image the plane at view depth ``focus_distance`` like the lens
    centre (Fig. 10, top/centre left). ``end_camera`` adds motion blur."""
    aperture = check_positive("aperture", aperture)
    ex = Exposure(samples=samples, aperture=aperture, focus_distance=focus_distance, end_camera=end_camera, shutter=shutter)
    return eye_exposures(warper, tree, [0.0], exposure=ex, method=method, solver=solver)[0]


def motion_blur(warper, tree, end_camera: Camera, samples: int = 16, *, shutter=(0.0, 1.0),
                aperture: float = 0.0, focus_distance: float | None = None, method: str = "ours", solver: str = "gn") -> Exposed:
    """The mean of ``samples`` warps along the camera path from the tree's camera to
    ``end_camera`` over the shutter interval (eye linear, rotation slerp). ``aperture`` adds DoF."""
    if end_camera is None:
        raise AppError("end_camera: required for motion blur")
    ex = Exposure(samples=samples, aperture=aperture, focus_distance=focus_distance, end_camera=end_camera, shutter=shutter)
    return eye_exposures(warper, tree, [0.0], exposure=ex, method=method, solver=solver)[0]


__all__ = [
    "PreparedTree", "prepare", "Exposed", "StereoResult", "MultiviewResult", "expose", "eye_exposures", "stereo", "multiview",
    "depth_of_field", "motion_blur", "scene_depth", "METHODS", "SOLVERS",
]
