"""Stage 2 (paper §3.3) where a refracted child is placed from the normals: a local quadric fit to the
positions (an osculating jet), on the pixels whose surface spawns a refracted internal node.

A refracted internal node's positions are ``W_D + Z_T·refract(v, n_D)``, and its own normals are then
formed by differencing those positions (:mod:`specwarp.client.normals`): a small error in the *change*
of the parent's normal from pixel to pixel becomes a large error in the child's normals. The Gaussian
blur of the raw cross products has that error where the surface curves within its window (on a ball
25 px across: 0.3–0.9° inside, 7.8° on the rim pixel), and the T node's normals came out 19° off on
average (50° on its rim pixels) against 1.5° from the renderer's exact root normals
(docs/evaluation.md, "Reconstructed normals").

:func:`fit_normals` refines the blurred normal ``n0`` of each gated pixel: the neighbours of the same
surface in the 7×7 window (valid, finite, of the same material, and within
:data:`FIT_PLANE_TOL` (sine) of ``n0``'s tangent plane, against a depth edge of one material) are
expressed in the frame ``(t1, t2, n0)`` of the pixel's position, and the height
``h = b·u + c·v + d·u² + e·u·v + f·v²`` (through the pixel: the decoded position lies on the surface)
is fitted by Gaussian-weighted least squares (σ 2 px); the normal is ``n0 − b·t1 − c·t2``,
normalised. The fit is exact on a quadric to second order and needs neither a full window nor
central differences (the rim), and it has no threshold that a scene sets. Where fewer than
:data:`FIT_MIN_TAPS` neighbours count or the system is singular it keeps ``n0``.

Per pixel (one lane each, gathers of interleaved ``(P, material)`` packets) inside a symbolic ``if``:
SIMD packets without a gated pixel skip it.
"""
from __future__ import annotations

import math

import drjit as dr

from .context import Context
from .kernels import interleave, pixel_grid

#: the window's radius (7×7, the paper's) and the Gaussian's σ (px), measured on the T nodes of glass
#: balls and of glass torus meshes (docs/evaluation.md, "Reconstructed normals"): a 5×5 window (σ 1.5)
#: is as good on analytic balls but follows a mesh's flat facets where they span several pixels
#: (the built-in glass torus: T nodes 13.2° off, against 4.2° with this window and 11.0° unfitted)
FIT_RADIUS = 3
FIT_SIGMA = 2.0
#: a neighbour counts where its offset lies within this sine (45°) of the tangent plane of ``n0``: a
#: guard against a depth edge of one material (one mesh in front of itself); the fitted normals did
#: not change between 0.5 and 0.7 on the project's scenes
FIT_PLANE_TOL = 0.7
#: the fewest neighbours (of 48) for the five unknowns
FIT_MIN_TAPS = 6
#: the ridge added to the Jacobi-scaled normal equations' diagonal (a window whose taps lie on one
#: line leaves the curvature across it undetermined: it shrinks to 0 instead)
FIT_RIDGE = 1e-4


def _frame(m, n):
    """Two unit tangents ``(t1, t2)`` completing the unit ``n`` to a right-handed frame."""
    a = dr.select(dr.abs(n.x) < 0.9, m.Array3f(1.0, 0.0, 0.0), m.Array3f(0.0, 1.0, 0.0))
    t1 = dr.normalize(dr.cross(n, a))
    return t1, dr.cross(n, t1)


def _solve5(A, b):
    """``x`` with ``A x = b`` for the symmetric positive 5×5 ``A`` (``A[i][j]``, i ≥ j, Float) by
    Cholesky after Jacobi scaling (``FIT_RIDGE`` on the scaled diagonal); ``ok`` False where a pivot
    is not positive."""
    n = 5
    s = [dr.rsqrt(dr.maximum(A[i][i], 1e-30)) for i in range(n)]
    a = [[A[i][j] * s[i] * s[j] for j in range(i + 1)] for i in range(n)]
    for i in range(n):
        a[i][i] = a[i][i] + FIT_RIDGE
    L = [[None] * n for _ in range(n)]
    ok = True
    inv = [None] * n
    for j in range(n):
        d = a[j][j]
        for k in range(j):
            d = d - L[j][k] * L[j][k]
        ok = ok & (d > 0.0) if ok is not True else d > 0.0
        inv[j] = dr.rsqrt(dr.maximum(d, 1e-30))
        L[j][j] = d * inv[j]
        for i in range(j + 1, n):
            v = a[i][j]
            for k in range(j):
                v = v - L[i][k] * L[j][k]
            L[i][j] = v * inv[j]
    y = [None] * n
    for i in range(n):
        v = b[i] * s[i]
        for k in range(i):
            v = v - L[i][k] * y[k]
        y[i] = v * inv[i]
    x = [None] * n
    for i in reversed(range(n)):
        v = y[i]
        for k in range(i + 1, n):
            v = v - L[k][i] * x[k]
        x[i] = v * inv[i]
    return [x[i] * s[i] for i in range(n)], ok


def fit_normals(ctx: Context, P, good, material, n0, gate, radius: int = FIT_RADIUS, sigma: float = FIT_SIGMA):
    """The quadric-fit normals (module doc) on the pixels ``gate`` (Bool), ``n0`` elsewhere.

    Args:
        P: Array3f positions; good: Bool (valid and finite); material: UInt32 or None; n0: Array3f
            unit normals (the blurred estimate: the fit's frame and its fallback); gate: Bool.
    Returns:
        Array3f unit normals, facing as ``n0``.
    """
    m, width, height = ctx.m, ctx.width, ctx.height
    gate = gate & good
    mat = material if material is not None else m.UInt32(0)
    # (P, material or a value no material has) interleaved: one 16-byte load per neighbour
    tag = dr.reinterpret_array(m.Float, dr.select(good, mat, 0xFFFF_FFFF))
    buf = interleave(m, [P.x, P.y, P.z, tag])
    dr.eval(buf)
    idx, _, _ = pixel_grid(m, width, height)
    yi = m.Int32(idx // width)
    xi = m.Int32(idx) - yi * width

    def compute(n0, gate):
        c = dr.gather(m.Array4f, buf, idx, gate)
        p, tc = m.Array3f(c.x, c.y, c.z), c.w
        t1, t2 = _frame(m, n0)
        A = [[m.Float(0.0) for _ in range(i + 1)] for i in range(5)]
        rhs = [m.Float(0.0) for _ in range(5)]
        cnt = m.Int32(0)
        for dy in range(-radius, radius + 1):
            for dx in range(-radius, radius + 1):
                if dx == 0 and dy == 0:
                    continue
                inb = gate & (xi + dx >= 0) & (xi + dx < width) & (yi + dy >= 0) & (yi + dy < height)
                q = dr.gather(m.Array4f, buf, m.UInt32(m.Int32(idx) + dy * width + dx), inb)
                d = m.Array3f(q.x, q.y, q.z) - p
                u, v, h = dr.dot(d, t1), dr.dot(d, t2), dr.dot(d, n0)
                ok = inb & (dr.reinterpret_array(m.UInt32, q.w) == dr.reinterpret_array(m.UInt32, tc))
                ok &= h * h <= (FIT_PLANE_TOL * FIT_PLANE_TOL) * dr.squared_norm(d)
                w = dr.select(ok, math.exp(-0.5 * (dx * dx + dy * dy) / (sigma * sigma)), 0.0)
                f = [u, v, u * u, u * v, v * v]
                wf = [w * x for x in f]
                for i in range(5):
                    for j in range(i + 1):
                        A[i][j] = dr.fma(wf[i], f[j], A[i][j])
                    rhs[i] = dr.fma(wf[i], h, rhs[i])
                cnt += dr.select(ok, 1, 0)
        x, ok = _solve5(A, rhs)
        g = n0 - x[0] * t1 - x[1] * t2
        ok = ok & (cnt >= FIT_MIN_TAPS) & dr.all(dr.isfinite(g)) & (dr.squared_norm(g) > 0.0)
        return dr.select(ok, dr.normalize(g), n0)

    return dr.if_stmt(args=(m.Array3f(n0), m.Bool(gate)), cond=m.Bool(gate), true_fn=compute,
                      false_fn=lambda n0, gate: n0, label="normals: quadric fit")
