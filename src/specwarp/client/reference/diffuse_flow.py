"""NumPy twin of :mod:`specwarp.client.diffuse_flow` (stage 4, paper §3.4, float64): forward
projection of the root, the depth-tested point splat (per new pixel the old pixel nearest to the
new eye), 3×3 nearest hole closing, fixed-point iterations ``l ← l + (x − F(l))`` read through
:class:`~specwarp.client.reference.taps.Taps`, and the residual test.
"""
from __future__ import annotations

import numpy as np

from ...camera import Camera
from .taps import Taps

TAU_DIFFUSE = 0.10
FPI_STEP_TOL = 0.25


def forward_project(cam_new: Camera, P: np.ndarray, inf: np.ndarray, valid: np.ndarray):
    """``(target (H, W, 2), dist (H, W), ok)``: where every old root pixel lands in the new view."""
    q = np.where(inf[..., None], P + cam_new.eye, P)
    pc = (q - cam_new.eye) @ cam_new.world_to_cam[:3, :3].T
    zc = -pc[..., 2]
    f, cx, cy = cam_new.intrinsics()
    inv = 1.0 / np.maximum(zc, 1e-12)
    x, y = cx + f * pc[..., 0] * inv, cy - f * pc[..., 1] * inv
    dist = np.where(inf, np.inf, np.linalg.norm(pc, axis=-1))
    return np.stack([x, y], -1), dist, valid & (zc > 1e-9)


def splat(target: np.ndarray, dist: np.ndarray, ok: np.ndarray) -> np.ndarray:
    """(H, W) int64: the old pixel nearest to the new eye landing in each new pixel (-1: none)."""
    H, W = ok.shape
    xi = np.floor(np.clip(target[..., 0], -1.0, W + 1.0)).astype(np.int64)
    yi = np.floor(np.clip(target[..., 1], -1.0, H + 1.0)).astype(np.int64)
    inb = ok & (xi >= 0) & (xi < W) & (yi >= 0) & (yi < H)
    src = np.flatnonzero(inb)
    pix = (yi * W + xi).reshape(-1)[src]
    order = np.lexsort((src, dist.reshape(-1)[src].astype(np.float32), pix))  # per pixel: nearest, then lowest index
    pix, src = pix[order], src[order]
    first = np.ones(len(pix), bool)
    first[1:] = pix[1:] != pix[:-1]
    out = np.full(H * W, -1, np.int64)
    out[pix[first]] = src[first]
    return out.reshape(H, W)


def close_holes(buf: np.ndarray, dist_of_src: np.ndarray) -> np.ndarray:
    """A pixel nothing landed in takes the nearest source of its 3×3 neighbourhood."""
    H, W = buf.shape
    out = buf.copy()
    for y, x in zip(*np.nonzero(buf < 0)):
        cand = [buf[yy, xx] for yy in range(y - 1, y + 2) for xx in range(x - 1, x + 2)
                if 0 <= yy < H and 0 <= xx < W and buf[yy, xx] >= 0]
        if cand:
            out[y, x] = min(cand, key=lambda s: (np.float32(dist_of_src[s]), s))
    return out


def fixed_point(buf, target, fwd_key, iterations: int = 4, tol: float = 0.5):
    """``(loc (H, W, 2), converged)`` from the seeds ``buf`` (:func:`close_holes`)."""
    H, W = buf.shape
    ys, xs = np.mgrid[0:H, 0:W]
    xnew = np.stack([xs + 0.5, ys + 0.5], -1).astype(np.float64)
    seeded = buf >= 0
    src = np.where(seeded, buf, 0)
    t0 = target.reshape(-1, 2)[src]
    l = np.stack([src % W + 0.5, src // W + 0.5], -1) + (xnew - t0)
    active, rn = seeded.copy(), np.full((H, W), 1e9)
    for it in range(1, max(int(iterations), 1) + 1):
        taps = Taps(fwd_key, l[..., 0], l[..., 1], TAU_DIFFUSE, active)
        r = xnew - taps.lerp(target)
        r2 = np.sum(r * r, -1)
        step = active & taps.valid
        l = np.where(step[..., None], l + r, l)
        rn = np.where(active, np.where(step, r2, 1e9), rn)
        active = active & taps.valid & (r2 > FPI_STEP_TOL ** 2) & (it < iterations)
    recheck = seeded & (rn > FPI_STEP_TOL ** 2)
    taps = Taps(fwd_key, l[..., 0], l[..., 1], TAU_DIFFUSE, recheck)
    res = np.sum((xnew - taps.lerp(target)) ** 2, -1)
    rn = np.where(recheck, np.where(taps.valid, res, 1e9), rn)
    return l, seeded & (rn < tol * tol)


def diffuse_flow(cam_new: Camera, P, z, inf, valid, iterations: int = 4, tol: float = 0.5):
    """Stage 4: ``(loc, valid)``, for every new pixel the old location to read."""
    target, dist, ok = forward_project(cam_new, P, inf, valid)
    fwd_key = np.where(ok, np.where(inf, np.inf, z), -1.0)
    buf = close_holes(splat(target, dist, ok), dist.reshape(-1))
    return fixed_point(buf, target, fwd_key, iterations, tol)
