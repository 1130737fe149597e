"""Stage 2 (paper §3.3) per pixel, at any width: the reference formulation of the normals
(:func:`raw_normals`, then :func:`blur_normals`), one Dr.Jit lane per pixel with gathers for
the neighbours. :func:`specwarp.client.normals.block_normals` computes the same values, bit for
bit (tested), in a block layout where the width is a multiple of 8; this path runs elsewhere.
"""
from __future__ import annotations

import drjit as dr

from .context import Context
from .kernels import gaussian_kernel, pixel_grid


#: the central difference ``W(l+1) − W(l−1)`` replaces the one-sided ones on an axis where both
#: neighbours are on the surface and neither step is more than this many times the other (a jump
#: that large is a depth discontinuity of one material, e.g. a mesh occluding itself, not the
#: foreshortening of one smooth surface; the normals do not change between 3 and 100 on the
#: project's scenes). The one-sided difference is the normal of the chord to the neighbour: half a
#: pixel off, which on a ball 25 px across is 2–3° (measured against the renderer's normals).
CENTRAL_RATIO = 3.0
#: the blur's plane test (sine of the angle off the centre's tangent plane)
PLANE_TOL = 0.15


def pick_tangent(P, qf, okf, qb, okb, central: bool = True):
    """One axis of :func:`raw_normals` from the neighbours ``qf`` / ``qb`` (0 where not ``okf`` /
    ``okb``): the central difference ``qf − qb`` where both are on the surface and their steps
    are within :data:`CENTRAL_RATIO` of each other, else the one-sided difference with the smaller
    step. Returns ``(tangent, ok)``."""
    tf, tb = qf - P, P - qb
    nf, nb = dr.squared_norm(tf), dr.squared_norm(tb)
    use_f = okf & (~okb | (nf <= nb))
    if not central:
        return dr.select(use_f, tf, tb), okf | okb
    r2 = CENTRAL_RATIO * CENTRAL_RATIO
    both = okf & okb & (nf <= r2 * nb) & (nb <= r2 * nf)
    return dr.select(both, qf - qb, dr.select(use_f, tf, tb)), okf | okb


def raw_normals(ctx: Context, P, valid, inf, material, dir_in, central: bool = True):
    """Screen-space normals ``(W(l+(0,1)) − W(l−(0,1))) × (W(l+(1,0)) − W(l−(1,0)))`` (paper §3.3,
    with central differences): on each axis the central difference where both neighbours are
    valid, of the same material and at comparable steps, else the one-sided difference to the
    valid, same-material neighbour with the smaller depth jump (:func:`pick_tangent`); oriented to
    face against ``dir_in``. Returns ``(n, ok)``; ``n = 0`` where no neighbour exists on an axis."""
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
        return pick_tangent(P, qf, okf, qb, okb, central)

    tx, okx = tangent(1, xi > 0, xi + 1 < width)
    ty, oky = tangent(width, yi > 0, yi + 1 < height)
    n = dr.cross(ty, tx)
    ok = okx & oky & (dr.squared_norm(n) > 0.0)
    n = dr.select(ok, dr.normalize(n), 0.0)
    n = dr.select(dr.dot(n, dir_in) > 0.0, -n, n)
    return n, ok


#: the ridge (px²) added to the offsets' variance in :func:`local_linear` (a prior that the normal
#: field is flat: with one tap, or taps on one side only, the slope shrinks towards 0 instead of
#: extrapolating; 1/9 of the full window's variance σ² = 2.25; the normals change by < 0.1° mean
#: between 0.1 and 1 on the project's scenes)
LL_RIDGE = 0.25


def ll_zero(m, n: int):
    """The empty sums of one 1-D local-linear fit: ``(Σw, Σw·k, Σw·k², Σw·v, Σw·k·v)``."""
    z = dr.zeros(m.Float, n)
    return (z, z, z, dr.zeros(m.Array3f, n), dr.zeros(m.Array3f, n))


def ll_add(acc, use, wk: float, k: int, v, linear: bool = False):
    """Add the tap ``v`` (Array3f) at offset ``k`` with weight ``wk`` where ``use`` to the sums
    (``linear=False``: only ``Σw·v``, the plain blur)."""
    s0, s1, s2, m0, m1 = acc
    w = dr.select(use, wk, 0.0)
    if not linear:
        return (s0, s1, s2, m0 + w * v, m1)
    if k == 0:
        return (s0 + w, s1, s2, m0 + w * v, m1)
    wx = w * float(k)
    return (s0 + w, s1 + wx, s2 + wx * float(k), m0 + w * v, m1 + wx * v)


def local_linear(acc, linear: bool = False, scaled: bool = False):
    """The value at offset 0 of the weighted least-squares line ``v ≈ a + b·k`` through the taps
    (ridge :data:`LL_RIDGE` on the slope, i.e. added to the offsets' variance): ``a = (Σw·v ·
    (Σw·k² + r·Σw) − Σw·k·v · Σw·k) / D``, ``D = Σw · (Σw·k² + r·Σw) − (Σw·k)²`` (= ``(Σw)²`` times
    the variance plus the ridge: > 0 wherever a tap counts); 0 without taps. ``scaled``: ``a·D``
    (the same direction, no division: for a value normalised next). Where the window is
    symmetric (``Σw·k = 0``) this is the weighted mean, i.e. the Gaussian blur; where it is
    truncated (a rim, a silhouette, a discontinuity skipped) the mean would lean towards the side
    that remains, and the line removes that first-order bias. ``linear=False``: ``Σw·v`` (the
    Gaussian blur, unnormalised)."""
    s0, s1, s2, m0, m1 = acc
    if not linear:
        return m0
    c = s2 + LL_RIDGE * s0
    a = m0 * c - m1 * s1
    if scaled:
        return a
    d = s0 * c - s1 * s1
    return dr.select(s0 > 0.0, a * dr.rcp(d), 0.0)


def plane_ok(dp, n_c):
    """The blur's plane test: the neighbour offset ``dp`` lies within :data:`PLANE_TOL` (sine of the
    angle) of the tangent plane of the raw normal ``n_c`` (squared: no square root)."""
    d = dr.dot(dp, n_c)
    return d * d <= (PLANE_TOL * PLANE_TOL) * dr.squared_norm(dp)


def blur_normals(ctx: Context, n, ok, P, material, dir_in, radius: int = 3, sigma: float = 1.5,
                 linear: bool = False):
    """Separable ``(2r+1)²`` Gaussian of the raw normals (paper §3.3: 7×7, σ 1.5 px) that skips
    invalid neighbours and depth discontinuities: a neighbour counts only when it has a raw normal,
    the same material, and lies within :data:`PLANE_TOL` (sine of the angle) of the centre's
    tangent plane. Falls back to ``-dir_in`` where nothing counts. ``linear=True``: the Gaussian as
    a local-linear fit per axis (:func:`local_linear`; measured, not the decode's: its normals are
    closer to the renderer's at silhouettes, its warps were not better, docs/evaluation.md,
    "Reconstructed normals"). Returns unit normals facing ``-dir_in``."""
    m, width, height = ctx.m, ctx.width, ctx.height
    idx, _, _ = pixel_grid(m, width, height)
    yi = idx // width
    xi = idx - yi * width
    taps = gaussian_kernel(radius, sigma)
    n_c = n
    out = n
    for axis in (0, 1):
        acc = ll_zero(m, width * height)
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
                use &= plane_ok(dp, n_c)
            acc = ll_add(acc, use, wk, k, dr.gather(m.Array3f, out, j, use), linear)
        out = local_linear(acc, linear, scaled=axis == 1)
        dr.eval(out)
    good = dr.squared_norm(out) > 1e-12
    out = dr.select(good, dr.normalize(out), -dir_in)
    return dr.select(dr.dot(out, dir_in) > 0.0, -out, out)
