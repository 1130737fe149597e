"""NumPy twin of :mod:`specwarp.client.holes` (stage 6, float64): push–pull hole filling (Gortler
et al. 1996). Pull: 2×2 weighted means of the valid pixels, weights clamped to 1; push: each
level's holes take the bilinear upsampling (pixel centres at +0.5, clamped at the border) of the
coarser level, ``c = w·c_fine + (1 − w)·c_coarse``; valid pixels are kept.
"""
from __future__ import annotations

import numpy as np


def _pull(c: np.ndarray, w: np.ndarray):
    H, W = w.shape
    H1, W1 = (H + 1) // 2, (W + 1) // 2
    cs = np.zeros((H1, W1, 3))
    ws = np.zeros((H1, W1))
    for dy in (0, 1):
        for dx in (0, 1):
            ys, xs = np.arange(H1) * 2 + dy, np.arange(W1) * 2 + dx
            inb = (ys < H)[:, None] & (xs < W)[None, :]
            yy, xx = np.minimum(ys, H - 1), np.minimum(xs, W - 1)
            a = np.where(inb, w[yy][:, xx], 0.0)
            cs += a[..., None] * np.where(inb[..., None], c[yy][:, xx], 0.0)
            ws += a
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = np.where((ws > 0)[..., None], cs / np.maximum(ws, 1e-20)[..., None], 0.0)
    return mean, np.minimum(ws, 1.0)


def _upsample(c: np.ndarray, H: int, W: int) -> np.ndarray:
    H1, W1 = c.shape[:2]
    cy = np.clip((np.arange(H) + 0.5) * 0.5 - 0.5, 0.0, H1 - 1.0)
    cx = np.clip((np.arange(W) + 0.5) * 0.5 - 0.5, 0.0, W1 - 1.0)
    y0, x0 = np.floor(cy).astype(int), np.floor(cx).astype(int)
    fy, fx = (cy - y0)[:, None, None], (cx - x0)[None, :, None]
    y1, x1 = np.minimum(y0 + 1, H1 - 1), np.minimum(x0 + 1, W1 - 1)
    return ((1 - fx) * (1 - fy) * c[y0][:, x0] + fx * (1 - fy) * c[y0][:, x1]
            + (1 - fx) * fy * c[y1][:, x0] + fx * fy * c[y1][:, x1])


def push_pull(rgb: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """(H, W, 3) ``rgb`` with the holes (``~valid``, or a weight in [0, 1]) filled."""
    w = valid.astype(np.float64) if valid.dtype == bool else np.clip(valid, 0.0, 1.0)
    c = np.where((w > 0)[..., None], rgb, 0.0).astype(np.float64)
    levels = [(c, w)]
    while levels[-1][1].shape[0] > 1 or levels[-1][1].shape[1] > 1:
        levels.append(_pull(*levels[-1]))
    up = levels[-1][0]
    for c_l, w_l in reversed(levels[:-1]):
        up = w_l[..., None] * c_l + (1.0 - w_l[..., None]) * _upsample(up, *w_l.shape)
    return np.where((w >= 1.0)[..., None], rgb, up)
