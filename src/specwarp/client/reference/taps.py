"""NumPy twin of :mod:`specwarp.client.taps` (float64): the four bilinear taps of an image around
continuous pixel coordinates; bilinear weights where the four are valid and continuous
(``max − min <= tau·min``, or all +inf), else the weights of the taps on the nearest valid tap's
surface, renormalised (one-hot where none of them has weight).
"""
from __future__ import annotations

import numpy as np


class Taps:
    """``key``: (H, W) depth key (< 0 invalid); ``x``, ``y``: (...) continuous pixel coordinates."""

    def __init__(self, key: np.ndarray, x, y, tau: float, active=True):
        H, W = key.shape
        x = np.clip(np.asarray(x, np.float64), -4.0, W + 4.0)
        y = np.clip(np.asarray(y, np.float64), -4.0, H + 4.0)
        x0, y0 = np.floor(x - 0.5), np.floor(y - 0.5)
        fx, fy = x - 0.5 - x0, y - 0.5 - y0
        self.fx, self.fy = fx, fy
        self.idx, self.ok, self.z, w = [], [], [], []
        for dx, dy, wt in ((0, 0, (1 - fx) * (1 - fy)), (1, 0, fx * (1 - fy)), (0, 1, (1 - fx) * fy), (1, 1, fx * fy)):
            xx, yy = x0.astype(np.int64) + dx, y0.astype(np.int64) + dy
            inb = (xx >= 0) & (xx < W) & (yy >= 0) & (yy < H) & active
            i = np.clip(yy, 0, H - 1) * W + np.clip(xx, 0, W - 1)
            z = np.where(inb, key.reshape(-1)[i], -1.0)
            ok = inb & (z >= 0.0)
            self.idx.append(i)
            self.ok.append(ok)
            self.z.append(np.where(ok, z, 0.0))
            w.append(wt)
        zs, ok = self.z, self.ok
        zmin, zmax = np.minimum.reduce(zs), np.maximum.reduce(zs)
        with np.errstate(invalid="ignore"):
            self.cont = ok[0] & ok[1] & ok[2] & ok[3] & ((zmax - zmin <= tau * zmin) | np.isinf(zmin))
        self.valid = ok[0] | ok[1] | ok[2] | ok[3]
        best_w = np.full(np.shape(fx), -1.0)
        best = np.zeros(np.shape(fx), np.int64)
        for k in range(4):
            better = ok[k] & (w[k] > best_w)
            best_w, best = np.where(better, w[k], best_w), np.where(better, k, best)
        self.best = best
        self.z_best = np.choose(best, zs)
        with np.errstate(invalid="ignore"):
            same = [ok[k] & ((np.abs(zs[k] - self.z_best) <= tau * self.z_best)
                             | (np.isinf(zs[k]) & np.isinf(self.z_best))) for k in range(4)]
        ws = [np.where(same[k], w[k], 0.0) for k in range(4)]
        tot = ws[0] + ws[1] + ws[2] + ws[3]
        one_hot = tot <= 1e-12
        self.w = [np.where(self.cont, w[k], np.where(one_hot, (best == k) * 1.0, ws[k] / np.maximum(tot, 1e-12)))
                  for k in range(4)]

    def lerp(self, img: np.ndarray) -> np.ndarray:
        """The fetched value of ``img`` ((H, W) or (H, W, C))."""
        flat = img.reshape(-1, *img.shape[2:])
        out = 0.0
        for k in range(4):
            v = flat[self.idx[k]]
            wk = np.where(self.ok[k] & (self.w[k] > 0), self.w[k], 0.0)
            out = out + (wk[..., None] * v if v.ndim > wk.ndim else wk * v)
        return out

    def inside(self) -> np.ndarray:
        """The pixel whose footprint contains the location is valid."""
        right, down = self.fx >= 0.5, self.fy >= 0.5
        return np.where(down, np.where(right, self.ok[3], self.ok[2]), np.where(right, self.ok[1], self.ok[0]))
