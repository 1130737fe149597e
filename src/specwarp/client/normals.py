"""Stage 2 (paper §3.3, docs/conventions.md §4): screen-space normals of a node, in a block layout: each SIMD lane owns 8 horizontally adjacent pixels
(one *block*), so that every neighbour read of the 7×7 filter is a contiguous 32-byte packet load
(``dr.gather`` of an 8-wide packet) instead of a vector gather per pixel, tap and channel.

The same arithmetic as :func:`raw_normals` and
:func:`blur_normals`, in the same order, so the normals are bit-identical
(tested); only the memory access changes. Three kernels per node:

1. **raw** (:func:`_raw_pass`): the raw cross products of the block's 8 pixels (from the packets
   of the block and its two row neighbours on the rows above, at and below). Writes the raw
   normal and ``matok`` (the material index where the raw normal exists, else ``NO_MAT``: the
   validity and the same-material test in one UInt32).
2. **horizontal** (:func:`_row_blur`): the row pass of the blur from the raw normals and
   ``matok`` of the block and its two row neighbours. Until 2026-12-18 one kernel formed the raw
   normals and the row pass together, each block forming the 10 raw normals per half its 7-tap
   window reads (2.5 per pixel); formed once per pixel and read back: 720p pool, one thread,
   6.66 -> 3.59 + 2.06 ms (minima, load 6.7).
3. **vertical** (:func:`_column_blur`): the column pass from the 7 row-aligned packets above and
   below, then the normalisation and the orientation against ``dir_in``.

Each pass runs on the block's two halves of 4 pixels one after the other (16-byte packets):
a lane's live values for 8 pixels (positions, normals, masks of 3 or 7 rows) are far more than
AVX2's 16 registers, and the halves spill less (720p pool, one thread: 6.7 + 9.0 -> 6.5 + 8.2 ms).
Tried (720p pool, minima, load 6.7): lanes of 4 pixels (twice the lanes, so twice Dr.Jit's work
items of 16 384 lanes, whose few with the non-diffuse pixels one thread may take alone: 8 % more
operations, no gain resolved); the block rows permuted in chunks of 8 so that every work item holds
a share of the image (the column pass 8.0 -> 11.0 ms with one thread: its 7-row windows no longer
in the cache).

``used`` (optional Bool image): the pixels whose normal something reads at that very pixel (the
specular positions and Fresnel weights: the non-diffuse pixels). A fetch reads the bilinear taps
around a location whose nearest tap is used, so the normals are formed on the 3×3 dilation of
``used`` (block-wise: whole blocks within one row and one block of a used pixel), the row pass
on the blocks the column pass reads and the raw normals on those and their row neighbours; every
other block skips the passes (a symbolic ``if``: SIMD
packets of such blocks branch around the loads and the arithmetic) and gets ``-dir_in``. So every
normal a warp can read is the same as without ``used``.

Measured at 1280×720 on the 2-core AMD EPYC (AVX2) of this project, pool, single-thread kernel
time, in-process A/B: see docs/client.md ("Decode").
"""
from __future__ import annotations

import drjit as dr

from .kernels import gaussian_kernel
from .normals_pixel import blur_normals, ll_add, ll_zero, local_linear, pick_tangent, plane_ok, raw_normals
from .types import OldNode
from .context import Context

#: pixels per lane (the packet width)
BLOCK = 8
#: the column pass runs on parts of a block (4 pixels: fewer live registers; measured, 720p pool,
#: one thread: 10.2 -> 8.9 ms)
PARTS = 2
#: ``matok`` of a pixel without a raw normal (no material index reaches it)
NO_MAT = 0xFFFF_FFFF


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

    def load(self, tp, src, dy: int, db: int = 0, part: int | None = None):
        """The 8 values of block ``(bx + db, by + dy)`` of the flat image ``src`` (zeros outside);
        ``part`` (0 to ``PARTS`` − 1): only that part of them (a smaller packet)."""
        m = self.m
        xt = {m.Float: m.ArrayXf, m.UInt32: m.ArrayXu, m.Bool: m.ArrayXb}[tp]
        inb = self.inb(dy, db)
        if inb is True:
            blk = dr.arange(m.UInt32, self.L) if not (dy or db) else m.UInt32((self.by + dy) * self.Wb + self.bx + db)
        else:
            yy = dr.clip(self.by + dy, 0, self.H - 1)
            xx = dr.clip(self.bx + db, 0, self.Wb - 1)
            blk = m.UInt32(yy * self.Wb + xx)
        n = BLOCK if part is None else BLOCK // PARTS
        if part is not None:
            blk = blk * PARTS + part
        mask = () if inb is True else (inb,)
        a = dr.gather(xt, src, blk, *mask, shape=(n, self.L))
        return [a[i] for i in range(n)]

    def load3(self, src, dy: int, db: int = 0, part: int | None = None):
        """:meth:`load` of the three channels of an Array3f image: 8 (or 4) Array3f."""
        ch = [self.load(self.m.Float, src[c], dy, db, part) for c in range(3)]
        return [self.m.Array3f(ch[0][i], ch[1][i], ch[2][i]) for i in range(len(ch[0]))]

    def row_part(self, tp, src, dy: int, h: int) -> dict:
        """{r: value} of the 12 columns ``r = 4 + 4·h .. 15 + 4·h`` of row ``by + dy`` (``r``: the
        column − 8·bx + 8, of the blocks ``bx − 1 .. bx + 1``): three 16-byte packets."""
        out = {}
        for c0 in range(4 + 4 * h, 16 + 4 * h, 4):
            vals = self.load(tp, src, dy, c0 // BLOCK - 1, part=(c0 % BLOCK) // 4)
            out.update({c0 + i: v for i, v in enumerate(vals)})
        return out

    def row_part3(self, src, dy: int, h: int) -> dict:
        ch = [self.row_part(self.m.Float, src[c], dy, h) for c in range(3)]
        return {r: self.m.Array3f(ch[0][r], ch[1][r], ch[2][r]) for r in ch[0]}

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

    def beside(self, act):
        """The block mask ``act`` (evaluated) or that of a row neighbour (lazy: formed in the kernel
        that reads it; gathers at clamped indices, unmasked)."""
        out = act
        for db in (-1, 1):
            xx = dr.clip(self.bx + db, 0, self.Wb - 1)
            out = out | (dr.gather(self.m.Bool, act, self.m.UInt32(self.by * self.Wb + xx)) & self.inb(0, db))
        return out


def _and(a, b):
    if a is True:
        return b
    if b is True:
        return a
    return a & b


def _raw_at(m, B: _Blocks, r: int, g0, gu, gd, P0, Pu, Pd, d0, central=True):
    """The raw normal (as ``stages.raw_normals``) of relative column ``r`` of the block's row:
    ``(n, ok)``. ``g*``: ``matg`` of the rows at, above and below; ``P*`` positions; ``d0`` dir_in."""
    P = P0[r]
    gp = g0[r]
    good_p = gp != NO_MAT

    def side(q, gq, inb):
        # (``q`` unmasked: ``pick_tangent`` reads a neighbour only where its ``ok`` holds, and a
        # pixel without a neighbour pair gets no normal)
        return q, _and(inb, good_p & (gq == gp))

    def tangent(qf_, gf, hi, qb_, gb, lo):
        qf, okf = side(qf_, gf, hi)
        qb, okb = side(qb_, gb, lo)
        return pick_tangent(P, qf, okf, qb, okb, central)

    # x: the columns r ± 1 of this row (in the image when their block is); y: the rows above/below
    tx, okx = tangent(P0[r + 1], g0[r + 1], B.col_in(r + 1), P0[r - 1], g0[r - 1], B.col_in(r - 1))
    ty, oky = tangent(Pd[r], gd[r], B.row_in(1), Pu[r], gu[r], B.row_in(-1))
    n = dr.cross(ty, tx)
    ok = okx & oky & (dr.squared_norm(n) > 0.0)
    n = dr.select(ok, dr.normalize(n), 0.0)
    n = dr.select(dr.dot(n, d0[r]) > 0.0, -n, n)
    return n, ok


def _blur_tap(acc, use, wk, n_j, dp, n_c, k, linear):
    """One tap of the blur (as ``normals_pixel.blur_normals``): the plane test, then the tap's
    share of the local-linear sums. (``dp`` matters only where ``use``: the test is and-ed.)"""
    if k != 0:
        use = use & plane_ok(dp, n_c)
    return ll_add(acc, use, wk, k, n_j, linear)


def _raw_pass(m, B: _Blocks, P, matg, dir_in, active, central):
    """Kernel 1: the raw normals of the block's 8 pixels (from the packets of the block and its two
    row neighbours on the rows above, at and below): flat images ``(rn Array3f, matok UInt32)``."""

    def half(h):
        # the block's 4 pixels of half ``h`` (columns 8 + 4·h ..), from 16-byte packets (fewer
        # values live at a time than for all 8 pixels: fewer spilled registers)
        g0, gu, gd = (B.row_part(m.UInt32, matg, dy, h) for dy in (0, -1, 1))
        P0, Pu, Pd = (B.row_part3(P, dy, h) for dy in (0, -1, 1))
        lo = BLOCK + 4 * h
        d0 = dict(zip(range(lo, lo + 4), B.load3(dir_in, 0, part=h)))
        raw = [_raw_at(m, B, r, g0, gu, gd, P0, Pu, Pd, d0, central) for r in range(lo, lo + 4)]
        return [n for n, _ in raw], [dr.select(ok, g0[r], NO_MAT) for r, (_, ok) in zip(range(lo, lo + 4), raw)]

    def compute():
        (rn0, mo0), (rn1, mo1) = half(0), half(1)
        rn, mo = rn0 + rn1, mo0 + mo1
        return tuple([rn[i][c] for c in range(3) for i in range(BLOCK)] + mo)

    if active is None:
        outs = compute()
    else:
        def skip():
            z = dr.zeros(m.Float, B.L)
            return tuple([z] * (3 * BLOCK)) + tuple([dr.full(m.UInt32, NO_MAT, B.L)] * BLOCK)

        outs = dr.if_stmt(args=(), cond=active, true_fn=compute, false_fn=skip, label="normals: raw")
    st = [B.store(list(outs[i * BLOCK:(i + 1) * BLOCK])) for i in range(4)]
    return m.Array3f(st[0], st[1], st[2]), st[3]


def _row_blur(m, B: _Blocks, P, rn, matok, taps, active, linear):
    """Kernel 2: the row pass of the blur from the raw normals of the block and its two row
    neighbours (formed on every block the window reaches): the flat image ``hb`` (Array3f)."""
    R = (len(taps) - 1) // 2

    def half(h):
        rk = B.row_part3(rn, 0, h)
        mk = B.row_part(m.UInt32, matok, 0, h)
        P0 = B.row_part3(P, 0, h)
        hb = []
        for r in range(BLOCK + 4 * h, BLOCK + 4 * h + 4):
            ok_p = mk[r] != NO_MAT  # (``matok`` holds the material exactly where the raw normal exists)
            acc = ll_zero(m, B.L)
            for k, wk in zip(range(-R, R + 1), taps):
                j = r + k
                use = _and(B.col_in(j), ok_p & (mk[j] == mk[r]))
                acc = _blur_tap(acc, use, wk, rk[j], P0[j] - P0[r], rk[r], k, linear)
            hb.append(local_linear(acc, linear))
        return hb

    def compute():
        if R > 4 or PARTS != 2:  # (the halves' windows hold radius 4 at most)
            raise ValueError("block normals: radius > 4")
        hb = half(0) + half(1)
        return tuple(hb[i][c] for c in range(3) for i in range(BLOCK))

    if active is None:
        outs = compute()
    else:
        outs = dr.if_stmt(args=(), cond=active, true_fn=compute,
                          false_fn=lambda: tuple([dr.zeros(m.Float, B.L)] * (3 * BLOCK)), label="normals: rows")
    return m.Array3f(*(B.store(list(outs[c * BLOCK:(c + 1) * BLOCK])) for c in range(3)))


def _column_blur(m, B: _Blocks, P, hb, rn, matok, dir_in, taps, active, linear):
    """Kernel 2: the column pass, normalised and facing against ``dir_in`` (Array3f image)."""
    R = (len(taps) - 1) // 2
    d0 = B.load3(dir_in, 0)

    def half(h):
        # the block's 4 pixels of half ``h`` (16-byte packets), row by row (k outer), so that
        # only one row's packets of 4 pixels are live at a time (fewer spilled registers)
        mo0 = B.load(m.UInt32, matok, 0, part=h)
        P0 = B.load3(P, 0, part=h)
        nc = B.load3(rn, 0, part=h)
        n = len(mo0)
        ok_p = [mo0[i] != NO_MAT for i in range(n)]
        acc = [ll_zero(m, B.L) for _ in range(n)]
        for k, wk in zip(range(-R, R + 1), taps):
            mk = mo0 if k == 0 else B.load(m.UInt32, matok, k, part=h)
            Pk = P0 if k == 0 else B.load3(P, k, part=h)
            hk = B.load3(hb, k, part=h)
            for i in range(n):
                use = _and(B.row_in(k), ok_p[i] & (mk[i] == mo0[i]))
                acc[i] = _blur_tap(acc[i], use, wk, hk[i], Pk[i] - P0[i], nc[i], k, linear)
        outs = []
        for i in range(n):
            d = d0[h * n + i]
            a = local_linear(acc[i], linear, scaled=True)
            good = dr.squared_norm(a) > 1e-12
            out = dr.select(good, dr.normalize(a), -d)
            out = dr.select(dr.dot(out, d) > 0.0, -out, out)
            outs.append(out)
        return outs

    def compute():
        outs = [o for h in range(PARTS) for o in half(h)]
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
    (the column pass), and within ``reach_h`` rows (the row pass). Separable (a block row's
    dilation by one block, then the rows', ``reach_h``'s as shifted copies of ``reach_v``'s), with
    gathers at clamped indices that need no mask: on AMD's AVX2 CPUs a masked gather is a branch per
    lane (720p: 3.2 → 0.4 ms), and a gather of a Bool costs ~0.1 ms per 115 200 lanes with one
    thread (720p, one thread: the rows' dilations in one kernel of 8 gathers 1.04 ms, as two
    kernels of 2 each 0.29 + 0.29)."""
    any_ = None
    for v in B.load(m.Bool, used, 0):
        any_ = v if any_ is None else any_ | v
    dr.eval(any_)

    def at(src, dy: int, db: int):
        """``src`` of block ``(bx + db, by + dy)`` (False outside the image)."""
        yy = dr.clip(B.by + dy, 0, B.H - 1)
        xx = dr.clip(B.bx + db, 0, B.Wb - 1)
        g = dr.gather(m.Bool, src, m.UInt32(yy * B.Wb + xx))
        inb = B.inb(dy, db)
        return g if inb is True else g & inb

    row = at(any_, 0, -1) | any_ | at(any_, 0, 1)
    dr.eval(row)
    nv = row
    for dy in range(1, reach_v + 1):
        nv = nv | at(row, -dy, 0) | at(row, dy, 0)
    dr.eval(nv)
    # the rows' dilation by ``reach_h`` as shifted copies of ``nv`` (each covers 2·reach_v + 1 rows)
    span = reach_h - reach_v
    nh = nv
    for dy in sorted(set(range(-span, span + 1, 2 * reach_v + 1)) | {span}) if span > 0 else ():
        if dy:
            nh = nh | at(nv, dy, 0)
    dr.eval(nh)
    return nv, nh


#: :func:`block_normals`' ``dr.freeze`` recordings (one per size, radius and input kinds): the two
#: kernels are ≈ 5 000 traced operations, whose tracing took longer than the kernels
_FROZEN: dict = {}


def block_normals(ctx: Context, P, valid, inf, material, dir_in, used=None, radius: int = 3,
                  sigma: float = 1.5, central: bool = True, linear: bool = False):
    """The filtered normals of a node (``stages.raw_normals`` + ``stages.blur_normals``) in the
    block layout; ``used``: see the module doc (None: every pixel). Returns Array3f."""
    m, width, height = ctx.m, ctx.width, ctx.height
    if dr.flag(dr.JitFlag.FreezingScope):  # (inside a recording: part of it)
        return _block_normals(m, width, height, P, valid, inf, material, dir_in, used, radius, sigma, central, linear)
    key = (m.__name__, width, height, radius, sigma, material is None, used is None, central, linear)
    fn = _FROZEN.get(key)
    if fn is None:
        def run(P, valid, inf, material, dir_in, used):
            return _block_normals(m, width, height, P, valid, inf, material, dir_in, used, radius, sigma, central,
                                  linear)

        fn = _FROZEN[key] = dr.freeze(run, auto_opaque=False)
    return fn(m.Array3f(P), m.Bool(valid), m.Bool(inf), material, m.Array3f(dir_in), used)


def _block_normals(m, width, height, P, valid, inf, material, dir_in, used, radius, sigma, central, linear):
    B = _Blocks(m, width, height)
    taps = gaussian_kernel(radius, sigma)
    good = valid & ~inf
    matg = dr.select(good, material if material is not None else m.UInt32(0), NO_MAT)
    dr.eval(matg, used)  # (one kernel: both read the node's validity and material)
    act_v = act_h = act_r = None
    if used is not None:
        # the column pass reads rows ± radius; a used pixel's taps read the 3×3 around it; the row
        # pass reads the raw normals of the blocks beside it
        act_v, act_h = _block_masks(m, B, used, 1, 1 + radius)
        act_r = B.beside(act_h)
    rn, matok = _raw_pass(m, B, P, matg, dir_in, act_r, central)
    dr.eval(rn, matok)
    hb = _row_blur(m, B, P, rn, matok, taps, act_h, linear)
    dr.eval(hb)
    return _column_blur(m, B, P, hb, rn, matok, dir_in, taps, act_v, linear)


def reconstruct_normals(ctx: Context, node: OldNode, radius: int = 3, sigma: float = 1.5, used=None,
                        central: bool = True, linear: bool = False):
    """Stage 2: screen-space normals of ``node`` (raw cross products, then the filtered blur):
    :func:`block_normals` where the width is a multiple of 8 (bit-identical), else the reference
    :func:`raw_normals` + :func:`blur_normals`. ``used``: the pixels whose own normal is read (see
    the module doc; the normals of their 3×3 neighbourhoods are exact, elsewhere they may be
    ``-dir_in``); None: all."""
    width, height = ctx.width, ctx.height
    if supported(width, height):
        return block_normals(ctx, node.P, node.valid, node.inf, node.material, node.dir_in, used,
                             radius, sigma, central, linear)
    n, ok = raw_normals(ctx, node.P, node.valid, node.inf, node.material, node.dir_in, central)
    dr.eval(n, ok)
    return blur_normals(ctx, n, ok, node.P, node.material, node.dir_in, radius, sigma, linear)
