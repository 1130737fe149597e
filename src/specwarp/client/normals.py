"""Stage 2 (paper §3.3, docs/conventions.md §4): screen-space normals of a node, in a block layout: each SIMD lane owns 8 horizontally adjacent pixels
(one *block*), so that every neighbour read of the 7×7 filter is a contiguous 32-byte packet load
(``dr.gather`` of an 8-wide packet) instead of a vector gather per pixel, tap and channel.

The same arithmetic as :func:`raw_normals` and
:func:`blur_normals`, in the same order, so the normals are bit-identical
(tested); only the memory access changes. Two kernels per node:

1. **raw + horizontal** (:func:`_raw_and_row_blur`): the raw cross products of the 14 pixels a
   block's 7-tap row window needs (from the packets of the block and its two row neighbours on
   the rows above, at and below), then the row pass of the blur. Writes the row-blurred normal,
   the raw normal and ``matok`` (the material index where the raw normal exists, else
   ``NO_MAT``: the validity and the same-material test in one UInt32).
2. **vertical** (:func:`_column_blur`): the column pass from the 7 row-aligned packets above and
   below, then the normalisation and the orientation against ``dir_in``.

``used`` (optional Bool image): the pixels whose normal something reads at that very pixel (the
specular positions and Fresnel weights: the non-diffuse pixels). A fetch reads the bilinear taps
around a location whose nearest tap is used, so the normals are formed on the 3×3 dilation of
``used`` (block-wise: whole blocks within one row and one block of a used pixel), and the row pass
on the blocks the column pass reads; every other block skips both passes (a symbolic ``if``: SIMD
packets of such blocks branch around the loads and the arithmetic) and gets ``-dir_in``. So every
normal a warp can read is the same as without ``used``.

Measured at 1280×720 on the 2-core AMD EPYC (AVX2) of this project, pool, single-thread kernel
time, in-process A/B: see docs/client.md ("Decode").
"""
from __future__ import annotations

import drjit as dr

from .kernels import gaussian_kernel, pixel_grid
from .types import OldNode
from .context import Context

#: pixels per lane (the packet width)
BLOCK = 8
#: ``matok`` of a pixel without a raw normal (no material index reaches it)
NO_MAT = 0xFFFF_FFFF
#: the plane test of the blur (sine of the angle off the centre's tangent plane)
PLANE_TOL = 0.15


def supported(width: int, height: int) -> bool:
    """The block layout needs rows of whole blocks."""
    return width % BLOCK == 0 and width >= BLOCK and height >= 1


class _Blocks:
    """Lane ``l`` = block ``(bx, by)``: the pixels ``by·W + 8·bx + i``, ``i < 8``."""

    def __init__(self, m, width: int, height: int):
        self.m, self.W, self.H = m, width, height
        self.Wb = width // BLOCK
        self.L = self.Wb * height
        lane = dr.arange(m.UInt32, self.L)
        by = lane // self.Wb
        self.by = m.Int32(by)
        self.bx = m.Int32(lane - by * self.Wb)

    def inb(self, dy: int, db: int):
        """Block ``(bx + db, by + dy)`` lies in the image."""
        yy, xx = self.by + dy, self.bx + db
        ok = True
        if dy:
            ok = (yy >= 0) & (yy < self.H)
        if db:
            okx = (xx >= 0) & (xx < self.Wb)
            ok = okx if ok is True else ok & okx
        return ok

    def load(self, tp, src, dy: int, db: int = 0):
        """The 8 values of block ``(bx + db, by + dy)`` of the flat image ``src`` (zeros outside)."""
        m = self.m
        xt = {m.Float: m.ArrayXf, m.UInt32: m.ArrayXu, m.Bool: m.ArrayXb}[tp]
        inb = self.inb(dy, db)
        if inb is True:
            blk = dr.arange(m.UInt32, self.L) if not (dy or db) else m.UInt32((self.by + dy) * self.Wb + self.bx + db)
            a = dr.gather(xt, src, blk, shape=(BLOCK, self.L))
        else:
            yy = dr.clip(self.by + dy, 0, self.H - 1)
            xx = dr.clip(self.bx + db, 0, self.Wb - 1)
            a = dr.gather(xt, src, m.UInt32(yy * self.Wb + xx), inb, shape=(BLOCK, self.L))
        return [a[i] for i in range(BLOCK)]

    def load3(self, src, dy: int, db: int = 0):
        """:meth:`load` of the three channels of an Array3f image: 8 Array3f."""
        ch = [self.load(self.m.Float, src[c], dy, db) for c in range(3)]
        return [self.m.Array3f(ch[0][i], ch[1][i], ch[2][i]) for i in range(BLOCK)]

    def row(self, tp, src, dy: int):
        """24 values: the blocks ``bx − 1, bx, bx + 1`` of row ``by + dy`` (index = column − 8·bx + 8)."""
        return self.load(tp, src, dy, -1) + self.load(tp, src, dy, 0) + self.load(tp, src, dy, 1)

    def row3(self, src, dy: int):
        ch = [self.row(self.m.Float, src[c], dy) for c in range(3)]
        return [self.m.Array3f(ch[0][i], ch[1][i], ch[2][i]) for i in range(3 * BLOCK)]

    def col_in(self, r: int):
        """Column ``8·bx − 8 + r`` lies in the image (``r`` in 0..23)."""
        if r < BLOCK:
            return self.bx > 0
        if r >= 2 * BLOCK:
            return self.bx < self.Wb - 1
        return True

    def row_in(self, dy: int):
        return True if dy == 0 else (self.by + dy >= 0) & (self.by + dy < self.H)

    def store(self, vals):
        """8 Float (or UInt32) per lane -> one flat image (a packet store per lane)."""
        m = self.m
        xt = m.ArrayXu if isinstance(vals[0], m.UInt32) else m.ArrayXf
        return dr.ravel(xt(*vals))


def _and(a, b):
    if a is True:
        return b
    if b is True:
        return a
    return a & b


def _raw_at(m, B: _Blocks, r: int, g0, gu, gd, P0, Pu, Pd, d0):
    """The raw normal (as ``stages.raw_normals``) of relative column ``r`` of the block's row:
    ``(n, ok)``. ``g*``: ``matg`` of the rows at, above and below; ``P*`` positions; ``d0`` dir_in."""
    P = P0[r]
    gp = g0[r]
    good_p = gp != NO_MAT

    def side(q, gq, inb):
        ok = _and(inb, good_p & (gq == gp))
        return dr.select(ok, q, 0.0), ok

    def tangent(qf_, gf, hi, qb_, gb, lo):
        qf, okf = side(qf_, gf, hi)
        qb, okb = side(qb_, gb, lo)
        tf, tb = qf - P, P - qb
        use_f = okf & (~okb | (dr.squared_norm(tf) <= dr.squared_norm(tb)))
        return dr.select(use_f, tf, tb), okf | okb

    # x: the columns r ± 1 of this row (in the image when their block is); y: the rows above/below
    tx, okx = tangent(P0[r + 1], g0[r + 1], B.col_in(r + 1), P0[r - 1], g0[r - 1], B.col_in(r - 1))
    ty, oky = tangent(Pd[r], gd[r], B.row_in(1), Pu[r], gu[r], B.row_in(-1))
    n = dr.cross(ty, tx)
    ok = okx & oky & (dr.squared_norm(n) > 0.0)
    n = dr.select(ok, dr.normalize(n), 0.0)
    n = dr.select(dr.dot(n, d0[r]) > 0.0, -n, n)
    return n, ok


def _blur_tap(acc, use, wk, n_j, dp, n_c, k):
    if k != 0:
        use = use & (dr.abs(dr.dot(dp, n_c)) <= PLANE_TOL * dr.norm(dp))
    return acc + dr.select(use, wk * n_j, 0.0)


def _raw_and_row_blur(m, B: _Blocks, P, matg, dir_in, taps, active):
    """Kernel 1: returns flat images ``(hb Array3f, rn Array3f, matok UInt32)``."""
    R = (len(taps) - 1) // 2

    def compute():
        g0, gu, gd = B.row(m.UInt32, matg, 0), B.row(m.UInt32, matg, -1), B.row(m.UInt32, matg, 1)
        P0, Pu, Pd = B.row3(P, 0), B.row3(P, -1), B.row3(P, 1)
        d0 = B.row3(dir_in, 0)
        raw = {}
        for r in range(BLOCK - R, 2 * BLOCK + R):
            raw[r] = _raw_at(m, B, r, g0, gu, gd, P0, Pu, Pd, d0)
        matok = {r: dr.select(raw[r][1], g0[r], NO_MAT) for r in raw}
        hb = []
        for r in range(BLOCK, 2 * BLOCK):
            n_c, ok_p = raw[r]
            acc = dr.zeros(m.Array3f, B.L)
            for k, wk in zip(range(-R, R + 1), taps):
                j = r + k
                use = _and(B.col_in(j), ok_p & (matok[j] == matok[r]))
                acc = _blur_tap(acc, use, wk, raw[j][0], dr.select(use, P0[j], 0.0) - P0[r], n_c, k)
            hb.append(acc)
        outs = [hb[i][c] for c in range(3) for i in range(BLOCK)]
        outs += [raw[BLOCK + i][0][c] for c in range(3) for i in range(BLOCK)]
        outs += [matok[BLOCK + i] for i in range(BLOCK)]
        return tuple(outs)

    if active is None:
        outs = compute()
    else:
        def skip():
            z = dr.zeros(m.Float, B.L)
            return tuple([z] * (6 * BLOCK)) + tuple([dr.full(m.UInt32, NO_MAT, B.L)] * BLOCK)

        outs = dr.if_stmt(args=(), cond=active, true_fn=compute, false_fn=skip, label="normals: raw + rows")
    st = [B.store(list(outs[i * BLOCK:(i + 1) * BLOCK])) for i in range(7)]
    return m.Array3f(st[0], st[1], st[2]), m.Array3f(st[3], st[4], st[5]), st[6]


def _column_blur(m, B: _Blocks, P, hb, rn, matok, dir_in, taps, active):
    """Kernel 2: the column pass, normalised and facing against ``dir_in`` (Array3f image)."""
    R = (len(taps) - 1) // 2
    d0 = B.load3(dir_in, 0)

    def compute():
        # row by row (k outer), so that only one row's packets are live at a time
        mo0 = B.load(m.UInt32, matok, 0)
        P0 = B.load3(P, 0)
        nc = B.load3(rn, 0)
        ok_p = [mo0[i] != NO_MAT for i in range(BLOCK)]
        acc = [dr.zeros(m.Array3f, B.L) for _ in range(BLOCK)]
        for k, wk in zip(range(-R, R + 1), taps):
            mk = mo0 if k == 0 else B.load(m.UInt32, matok, k)
            Pk = P0 if k == 0 else B.load3(P, k)
            hk = B.load3(hb, k)
            for i in range(BLOCK):
                use = _and(B.row_in(k), ok_p[i] & (mk[i] == mo0[i]))
                acc[i] = _blur_tap(acc[i], use, wk, hk[i], dr.select(use, Pk[i], 0.0) - P0[i], nc[i], k)
        outs = []
        for i in range(BLOCK):
            good = dr.squared_norm(acc[i]) > 1e-12
            out = dr.select(good, dr.normalize(acc[i]), -d0[i])
            out = dr.select(dr.dot(out, d0[i]) > 0.0, -out, out)
            outs.append(out)
        return tuple(outs[i][c] for c in range(3) for i in range(BLOCK))

    if active is None:
        outs = compute()
    else:
        outs = dr.if_stmt(args=(), cond=active, true_fn=compute,
                          false_fn=lambda: tuple(-d0[i][c] for c in range(3) for i in range(BLOCK)),
                          label="normals: columns")
    return m.Array3f(*(B.store(list(outs[c * BLOCK:(c + 1) * BLOCK])) for c in range(3)))


def _block_masks(m, B: _Blocks, used, reach_v: int, reach_h: int):
    """Per block: whether a used pixel lies within ``reach_v`` rows and one block column of it
    (the column pass), and within ``reach_h`` rows (the row pass)."""
    any_ = None
    for v in B.load(m.Bool, used, 0):
        any_ = v if any_ is None else any_ | v
    dr.eval(any_)

    def near(rows):
        out = m.Bool(False)
        for dy in range(-rows, rows + 1):
            for db in (-1, 0, 1):
                inb = B.inb(dy, db)
                yy = dr.clip(B.by + dy, 0, B.H - 1)
                xx = dr.clip(B.bx + db, 0, B.Wb - 1)
                out |= dr.gather(m.Bool, any_, m.UInt32(yy * B.Wb + xx), inb)
        return out

    nv = near(reach_v)
    nh = near(reach_h)
    dr.eval(nv, nh)
    return nv, nh


#: :func:`block_normals`' ``dr.freeze`` recordings (one per size, radius and input kinds): the two
#: kernels are ≈ 5 000 traced operations, whose tracing took longer than the kernels
_FROZEN: dict = {}


def block_normals(ctx: Context, P, valid, inf, material, dir_in, used=None, radius: int = 3,
                  sigma: float = 1.5):
    """The filtered normals of a node (``stages.raw_normals`` + ``stages.blur_normals``) in the
    block layout; ``used``: see the module doc (None: every pixel). Returns Array3f."""
    m, width, height = ctx.m, ctx.width, ctx.height
    if dr.flag(dr.JitFlag.FreezingScope):  # (inside a recording: part of it)
        return _block_normals(m, width, height, P, valid, inf, material, dir_in, used, radius, sigma)
    key = (m.__name__, width, height, radius, sigma, material is None, used is None)
    fn = _FROZEN.get(key)
    if fn is None:
        def run(P, valid, inf, material, dir_in, used):
            return _block_normals(m, width, height, P, valid, inf, material, dir_in, used, radius, sigma)

        fn = _FROZEN[key] = dr.freeze(run, auto_opaque=False)
    return fn(m.Array3f(P), m.Bool(valid), m.Bool(inf), material, m.Array3f(dir_in), used)


def _block_normals(m, width, height, P, valid, inf, material, dir_in, used, radius, sigma):
    B = _Blocks(m, width, height)
    taps = gaussian_kernel(radius, sigma)
    good = valid & ~inf
    matg = dr.select(good, material if material is not None else m.UInt32(0), NO_MAT)
    dr.eval(matg)
    act_v = act_h = None
    if used is not None:
        # the column pass reads rows ± radius; a used pixel's taps read the 3×3 around it
        act_v, act_h = _block_masks(m, B, used, 1, 1 + radius)
    hb, rn, matok = _raw_and_row_blur(m, B, P, matg, dir_in, taps, act_h)
    dr.eval(hb, rn, matok)
    return _column_blur(m, B, P, hb, rn, matok, dir_in, taps, act_v)


# =================================================================================== the reference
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


def reconstruct_normals(ctx: Context, node: OldNode, radius: int = 3, sigma: float = 1.5, used=None):
    """Stage 2: screen-space normals of ``node`` (raw cross products, then the filtered blur):
    :func:`block_normals` where the width is a multiple of 8 (bit-identical), else the reference
    :func:`raw_normals` + :func:`blur_normals`. ``used``: the pixels whose own normal is read (see
    the module doc; the normals of their 3×3 neighbourhoods are exact, elsewhere they may be
    ``-dir_in``); None: all."""
    width, height = ctx.width, ctx.height
    if supported(width, height):
        return block_normals(ctx, node.P, node.valid, node.inf, node.material, node.dir_in, used,
                             radius, sigma)
    n, ok = raw_normals(ctx, node.P, node.valid, node.inf, node.material, node.dir_in)
    dr.eval(n, ok)
    return blur_normals(ctx, n, ok, node.P, node.material, node.dir_in, radius, sigma)
