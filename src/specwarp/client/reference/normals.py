"""NumPy twin of :mod:`specwarp.client.normals` (stage 2, paper §3.3, float64): screen-space
normals from central differences ``W(l+1) − W(l−1)`` on each axis where both neighbours are valid,
of the same material and within ``CENTRAL_RATIO`` steps of each other, else the one-sided difference
to the valid, same-material neighbour with the smaller jump, then a separable 7×7 Gaussian-weighted
local-linear fit per axis (its value at the centre) over the neighbours with a raw normal, of the
same material and on the centre's tangent plane (sine of the angle ≤ ``plane_tol``); ``-dir_in``
where nothing counts. All arrays (H, W[, 3]).
"""
from __future__ import annotations

import numpy as np

#: as :data:`specwarp.client.normals_pixel.CENTRAL_RATIO` and ``LL_RIDGE``
CENTRAL_RATIO = 3.0
LL_RIDGE = 0.25


def _shift(a: np.ndarray, dy: int, dx: int, fill):
    """``out[y, x] = a[y + dy, x + dx]`` (``fill`` outside)."""
    out = np.full_like(a, fill)
    H, W = a.shape[:2]
    ys, yd = slice(max(dy, 0), H + min(dy, 0)), slice(max(-dy, 0), H + min(-dy, 0))
    xs, xd = slice(max(dx, 0), W + min(dx, 0)), slice(max(-dx, 0), W + min(-dx, 0))
    out[yd, xd] = a[ys, xs]
    return out


def raw_normals(P, valid, inf, material, dir_in, central: bool = True):
    """``(n, ok)``: unit raw normals facing against ``dir_in`` and where a neighbour pair exists
    (``central=False``: one-sided differences only)."""
    good = valid & ~inf
    mat = np.zeros(good.shape, np.int64) if material is None else material.astype(np.int64)

    def side(dy, dx):
        ok = good & _shift(good, dy, dx, False) & (_shift(mat, dy, dx, -1) == mat)
        return _shift(P, dy, dx, 0.0), ok

    def tangent(dy, dx):
        qf, okf = side(dy, dx)
        qb, okb = side(-dy, -dx)
        tf, tb = qf - P, P - qb
        nf, nb = np.sum(tf * tf, -1), np.sum(tb * tb, -1)
        use_f = okf & (~okb | (nf <= nb))
        r2 = CENTRAL_RATIO * CENTRAL_RATIO
        both = okf & okb & (nf <= r2 * nb) & (nb <= r2 * nf) & central
        return np.where(both[..., None], qf - qb, np.where(use_f[..., None], tf, tb)), okf | okb

    tx, okx = tangent(0, 1)
    ty, oky = tangent(1, 0)
    n = np.cross(ty, tx)
    ln = np.linalg.norm(n, axis=-1)
    ok = okx & oky & (ln > 0.0)
    n = np.where(ok[..., None], n / np.where(ln > 0, ln, 1.0)[..., None], 0.0)
    n = np.where((np.sum(n * dir_in, -1) > 0.0)[..., None], -n, n)
    return n, ok


def gaussian_kernel(radius: int = 3, sigma: float = 1.5) -> np.ndarray:
    w = np.exp(-0.5 * (np.arange(-radius, radius + 1) / sigma) ** 2)
    return w / w.sum()


def _local_linear(s0, s1, s2, m0, m1, ridge: float):
    """The value at offset 0 of the weighted least-squares line through the taps (as
    ``normals_pixel.local_linear``)."""
    c = s2 + ridge * s0
    d = s0 * c - s1 * s1
    has = s0 > 0.0
    a = m0 * c[..., None] - m1 * s1[..., None]
    return np.where(has[..., None], a / np.where(has, d, 1.0)[..., None], 0.0)


def blur_normals(n, ok, P, material, dir_in, radius: int = 3, sigma: float = 1.5, plane_tol: float = 0.15,
                 ridge: float = LL_RIDGE, linear: bool = False):
    """The filtered unit normals facing against ``dir_in``: per axis (rows first, then columns) the
    Gaussian-weighted local-linear fit of the taps that count, evaluated at the centre
    (``linear=False``: their weighted sum, the paper's Gaussian)."""
    mat = np.zeros(ok.shape, np.int64) if material is None else material.astype(np.int64)
    taps = gaussian_kernel(radius, sigma)
    out = n
    for axis in (0, 1):
        s0, s1, s2 = (np.zeros(ok.shape) for _ in range(3))
        m0, m1 = np.zeros_like(n), np.zeros_like(n)
        for k, wk in zip(range(-radius, radius + 1), taps):
            dy, dx = (0, k) if axis == 0 else (k, 0)
            use = ok & _shift(ok, dy, dx, False) & (_shift(mat, dy, dx, -1) == mat)
            if k != 0:
                dp = _shift(P, dy, dx, 0.0) - P
                use &= np.abs(np.sum(dp * n, -1)) <= plane_tol * np.linalg.norm(dp, axis=-1)
            w = np.where(use, wk, 0.0)
            v = _shift(out, dy, dx, 0.0)
            s0, s1, s2 = s0 + w, s1 + w * k, s2 + w * k * k
            m0, m1 = m0 + w[..., None] * v, m1 + (w * k)[..., None] * v
        out = _local_linear(s0, s1, s2, m0, m1, ridge) if linear else m0
    ln = np.linalg.norm(out, axis=-1, keepdims=True)
    good = ln[..., 0] ** 2 > 1e-12
    out = np.where(good[..., None], out / np.where(good[..., None], ln, 1.0), -dir_in)
    return np.where((np.sum(out * dir_in, -1) > 0.0)[..., None], -out, out)


def normals(P, valid, inf, material, dir_in, radius: int = 3, sigma: float = 1.5, central: bool = True,
            linear: bool = False):
    """Stage 2 of a node: :func:`raw_normals` then :func:`blur_normals` (the root's estimator;
    ``central=linear=False``: a child's)."""
    n, ok = raw_normals(P, valid, inf, material, dir_in, central)
    return blur_normals(n, ok, P, material, dir_in, radius, sigma, linear=linear)


def fit_normals(P, good, material, n0, gate, radius: int = 3, sigma: float = 2.0, plane_tol: float = 0.7,
                min_taps: int = 6, ridge: float = 1e-4):
    """Twin of :func:`specwarp.client.normals_fit.fit_normals`: on the ``gate`` pixels, the height
    ``h = b·u + c·v + d·u² + e·u·v + f·v²`` of the same-surface neighbours (``good``, the same
    material, within ``plane_tol`` (sine) of ``n0``'s tangent plane) in the frame ``(t1, t2, n0)``,
    Gaussian-weighted least squares (the normal equations Jacobi-scaled, ``ridge`` on the scaled
    diagonal); the normal ``n0 − b·t1 − c·t2``, normalised; ``n0`` where fewer than ``min_taps``
    neighbours count and off the gate."""
    mat = np.zeros(good.shape, np.int64) if material is None else material.astype(np.int64)
    a = np.where((np.abs(n0[..., 0]) < 0.9)[..., None], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0])
    t1 = np.cross(n0, a)
    t1 /= np.maximum(np.linalg.norm(t1, axis=-1, keepdims=True), 1e-30)
    t2 = np.cross(n0, t1)
    A = np.zeros(good.shape + (5, 5))
    b = np.zeros(good.shape + (5,))
    cnt = np.zeros(good.shape, int)
    for dy in range(-radius, radius + 1):
        for dx in range(-radius, radius + 1):
            if dx == 0 and dy == 0:
                continue
            d = _shift(P, dy, dx, 0.0) - P
            u, v, h = np.sum(d * t1, -1), np.sum(d * t2, -1), np.sum(d * n0, -1)
            ok = gate & good & _shift(good, dy, dx, False) & (_shift(mat, dy, dx, -1) == mat)
            ok &= h * h <= plane_tol * plane_tol * np.sum(d * d, -1)
            w = np.where(ok, np.exp(-0.5 * (dx * dx + dy * dy) / sigma ** 2), 0.0)
            f = np.stack([u, v, u * u, u * v, v * v], -1)
            A += w[..., None, None] * f[..., :, None] * f[..., None, :]
            b += (w * h)[..., None] * f
            cnt += ok
    out = n0.copy()
    g = gate & (cnt >= min_taps)
    s = 1.0 / np.sqrt(np.maximum(np.diagonal(A[g], axis1=-2, axis2=-1), 1e-30))
    As = A[g] * s[:, :, None] * s[:, None, :] + ridge * np.eye(5)
    x = np.linalg.solve(As, (b[g] * s)[..., None])[..., 0] * s
    nn = n0[g] - x[:, 0:1] * t1[g] - x[:, 1:2] * t2[g]
    out[g] = nn / np.linalg.norm(nn, axis=-1, keepdims=True)
    return out
