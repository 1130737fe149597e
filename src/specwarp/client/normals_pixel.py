"""Stage 2 (paper §3.3) per pixel, at any width: the reference formulation of the normals
(:func:`raw_normals`, then :func:`blur_normals`), one Dr.Jit lane per pixel with gathers for
the neighbours. :func:`specwarp.client.normals.block_normals` computes the same values, bit for
bit (tested), in a block layout where the width is a multiple of 8; this path runs elsewhere.
"""
from __future__ import annotations

import drjit as dr

from .context import Context
from .kernels import gaussian_kernel, pixel_grid


def raw_normals(ctx: Context, P, valid, inf, material, dir_in):
    """Screen-space normals ``(W(l+(0,1)) − W(l)) × (W(l+(1,0)) − W(l))`` (paper §3.3), using on
    each axis the valid, same-material neighbour with the smaller depth jump (forward or backward
    difference), oriented to face against ``dir_in``. Returns ``(n, ok)``; ``n = 0`` where no
    neighbour pair exists."""
    m, width, height = ctx.m, ctx.width, ctx.height
    idx, _, _ = pixel_grid(m, width, height)
    yi = idx // width
    xi = idx - yi * width
    good = valid & ~inf
    mat = material if material is not None else m.UInt32(0)

    def side(di: int, inb):
        j = m.UInt32(m.Int32(idx) + di)
        ok = inb & good & dr.gather(m.Bool, good, j, inb & good)
        ok &= dr.gather(m.UInt32, mat, j, ok) == mat if material is not None else ok
        q = dr.gather(m.Array3f, P, j, ok)
        return q, ok

    def tangent(step: int, lo_ok, hi_ok):
        qf, okf = side(step, hi_ok)
        qb, okb = side(-step, lo_ok)
        tf, tb = qf - P, P - qb
        use_f = okf & (~okb | (dr.squared_norm(tf) <= dr.squared_norm(tb)))
        return dr.select(use_f, tf, tb), okf | okb

    tx, okx = tangent(1, xi > 0, xi + 1 < width)
    ty, oky = tangent(width, yi > 0, yi + 1 < height)
    n = dr.cross(ty, tx)
    ok = okx & oky & (dr.squared_norm(n) > 0.0)
    n = dr.select(ok, dr.normalize(n), 0.0)
    n = dr.select(dr.dot(n, dir_in) > 0.0, -n, n)
    return n, ok


def blur_normals(ctx: Context, n, ok, P, material, dir_in, radius: int = 3, sigma: float = 1.5, plane_tol: float = 0.15):
    """Separable ``(2r+1)²`` Gaussian of the raw normals (paper §3.3; 7×7 by default) that skips
    invalid neighbours and depth discontinuities: a neighbour counts only when it has a raw normal,
    the same material, and lies within ``plane_tol`` (sine of the angle) of the centre's tangent
    plane. Falls back to ``-dir_in`` where nothing counts. Returns unit normals facing ``-dir_in``."""
    m, width, height = ctx.m, ctx.width, ctx.height
    idx, _, _ = pixel_grid(m, width, height)
    yi = idx // width
    xi = idx - yi * width
    taps = gaussian_kernel(radius, sigma)
    n_c = n
    out = n
    for axis in (0, 1):
        acc = dr.zeros(m.Array3f, width * height)
        for k, wk in zip(range(-radius, radius + 1), taps):
            if axis == 0:
                inb = (m.Int32(xi) + k >= 0) & (m.Int32(xi) + k < width)
                j = m.UInt32(m.Int32(idx) + k)
            else:
                inb = (m.Int32(yi) + k >= 0) & (m.Int32(yi) + k < height)
                j = m.UInt32(m.Int32(idx) + k * width)
            use = inb & ok & dr.gather(m.Bool, ok, j, inb & ok)
            if material is not None:
                use &= dr.gather(m.UInt32, material, j, use) == material
            if k != 0:
                dp = dr.gather(m.Array3f, P, j, use) - P
                use &= dr.abs(dr.dot(dp, n_c)) <= plane_tol * dr.norm(dp)
            acc += dr.select(use, wk * dr.gather(m.Array3f, out, j, use), 0.0)
        out = acc
        dr.eval(out)
    good = dr.squared_norm(out) > 1e-12
    out = dr.select(good, dr.normalize(out), -dir_in)
    return dr.select(dr.dot(out, dir_in) > 0.0, -out, out)
