"""Measuring what the wire's quantisation does downstream (used by ``benchmarks/bench_wire.py`` and the
tests): normals reconstructed from decoded depth, angular errors, PSNR.

:func:`reference_normals` is a NumPy reference of docs/conventions.md §4 step 2 (screen-space cross products of
neighbouring root positions, then a 7×7 Gaussian that skips invalid neighbours and depth
discontinuities). The study uses the client's own reconstruction (``specwarp.client``) when it is
available and says which one it used.
"""
from __future__ import annotations

import numpy as np

from ...camera import Camera
from ...metrics import psnr  # noqa: F401 (the one PSNR, docs/conventions.md §9)


def positions(camera: Camera, z: np.ndarray) -> np.ndarray:
    """(H, W, 3) float64 world positions ``eye + z·dir`` of a root node (NaN where z is +inf)."""
    d = camera.ray_directions()
    zz = np.where(np.isfinite(z), z, np.nan).astype(np.float64)
    return camera.eye + d * zz[..., None]


def _pick(fwd: np.ndarray, bwd: np.ndarray, jf: np.ndarray, jb: np.ndarray) -> np.ndarray:
    """Per pixel the one-sided difference with the smaller depth jump (NaN-aware)."""
    jf = np.where(np.isnan(jf), np.inf, jf)
    jb = np.where(np.isnan(jb), np.inf, jb)
    use_f = jf <= jb
    out = np.where(use_f[..., None], fwd, bwd)
    bad = np.isinf(np.minimum(jf, jb))
    out[bad] = np.nan
    return out


def raw_normals(camera: Camera, z: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """(H, W, 3) unit normals from cross products of neighbouring positions (one-sided differences
    towards the neighbour with the smaller depth jump), oriented towards the eye; NaN where none."""
    zz = np.where(valid & np.isfinite(z), z, np.nan).astype(np.float64)
    W = positions(camera, zz)
    pad = np.full_like(W[:, :1], np.nan)
    fx = np.concatenate([W[:, 1:] - W[:, :-1], pad], axis=1)
    bx = np.concatenate([pad, W[:, 1:] - W[:, :-1]], axis=1)
    padz = np.full_like(zz[:, :1], np.nan)
    jfx = np.abs(np.concatenate([zz[:, 1:] - zz[:, :-1], padz], axis=1))
    jbx = np.abs(np.concatenate([padz, zz[:, 1:] - zz[:, :-1]], axis=1))
    padr = np.full_like(W[:1], np.nan)
    fy = np.concatenate([W[1:] - W[:-1], padr], axis=0)
    by = np.concatenate([padr, W[1:] - W[:-1]], axis=0)
    padzr = np.full_like(zz[:1], np.nan)
    jfy = np.abs(np.concatenate([zz[1:] - zz[:-1], padzr], axis=0))
    jby = np.abs(np.concatenate([padzr, zz[1:] - zz[:-1]], axis=0))
    dx = _pick(fx, bx, jfx, jbx)
    dy = _pick(fy, by, jfy, jby)
    n = np.cross(dx, dy)
    ln = np.linalg.norm(n, axis=-1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        n = n / ln
    view = camera.ray_directions()
    flip = np.sum(n * view, axis=-1) > 0
    n[flip] *= -1
    return n


def _gauss_pass(n: np.ndarray, zz: np.ndarray, axis: int, k: np.ndarray, tau: float) -> np.ndarray:
    r = len(k) // 2
    acc = np.zeros_like(n)
    wsum = np.zeros(n.shape[:2])
    for o in range(-r, r + 1):
        ns = np.roll(n, -o, axis=axis)
        zs = np.roll(zz, -o, axis=axis)
        idx = np.arange(n.shape[axis]) + o
        inside = (idx >= 0) & (idx < n.shape[axis])
        inside = inside[:, None] if axis == 0 else inside[None, :]
        ok = inside & np.isfinite(zs) & np.isfinite(ns).all(-1) & (np.abs(zs - zz) <= tau * zz)
        w = k[o + r] * ok
        acc += np.where(ok[..., None], ns, 0.0) * w[..., None]
        wsum += w
    with np.errstate(invalid="ignore", divide="ignore"):
        return acc / wsum[..., None]


def reference_normals(camera: Camera, z: np.ndarray, valid: np.ndarray, sigma: float = 1.5, radius: int = 3, tau: float = 0.05) -> np.ndarray:
    """docs/conventions.md §4.2 normals: :func:`raw_normals`, then a separable (2·radius+1)² Gaussian skipping
    invalid neighbours and neighbours whose depth differs by more than ``tau`` relative; unit length."""
    zz = np.where(valid & np.isfinite(z), z, np.nan).astype(np.float64)
    n = raw_normals(camera, z, valid)
    k = np.exp(-0.5 * (np.arange(-radius, radius + 1) / sigma) ** 2)
    n = _gauss_pass(n, zz, 1, k, tau)
    n = _gauss_pass(n, zz, 0, k, tau)
    with np.errstate(invalid="ignore", divide="ignore"):
        n = n / np.linalg.norm(n, axis=-1, keepdims=True)
    return n


def angle_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Per-pixel angle in degrees between unit vectors (NaN where either is undefined)."""
    c = np.clip(np.sum(a * b, axis=-1), -1.0, 1.0)
    return np.degrees(np.arccos(c))


def study_motion(cam: Camera, scale: float) -> Camera:
    """The small head motion of the wire measurements (bench_wire, tests/wire/test_warp.py): 3 % of the
    scene scale right, 1.5 % up, and a 1.5° yaw about the camera's up axis."""
    c2w = cam.cam_to_world.copy()
    c2w[:3, 3] += 0.03 * scale * c2w[:3, 0] + 0.015 * scale * c2w[:3, 1]
    a = np.radians(1.5)
    rot = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
    c2w[:3, :3] = c2w[:3, :3] @ rot
    return Camera.from_cam_to_world(c2w, width=cam.width, height=cam.height, fov_y_deg=cam.fov_y_deg, near=cam.near, far=cam.far)
