"""Stage 6 (paper §3.5): hierarchical push–pull hole filling (Gortler et al. 1996) of several
images in lockstep.
"""
from __future__ import annotations

import drjit as dr
from .context import Context
from .kernels import sum1


def push_pull(ctx: Context, rgb, valid, count: list | None = None):
    """Stage 6: hierarchical push–pull hole filling (Gortler et al. 1996). Pull: 2×2 weighted means
    of the valid pixels, weights clamped to 1; push: each level's holes take the bilinear upsampling
    of the coarser level, ``c = w·c_fine + (1 − w)·c_coarse``. Valid pixels are kept as they are;
    an image without valid pixels comes back black. Returns Array3f (N). ``count``: receives the
    number of valid pixels (a 1-entry Float, see :func:`push_pull_many`)."""
    return push_pull_many(ctx, [(rgb, valid)], branch=True, counts=count)[0]


def _pull(m, w0: int, h0: int, lv0, reads, prev, sums: list | None = None):
    """One pull level of :func:`push_pull_many`: [(colour, weight)] of the ``w0 × h0`` level's
    2×2 weighted means (``prev``: that level, None for the inputs ``lv0``)."""
    w1, h1 = (w0 + 1) // 2, (h0 + 1) // 2
    i = dr.arange(m.UInt32, w1 * h1)
    y = i // w1
    x = i - y * w1
    js = []
    for dy in (0, 1):
        for dx in (0, 1):
            xx, yy = 2 * x + dx, 2 * y + dy
            js.append((yy * w0 + xx, (xx < w0) & (yy < h0)))
    taps = _block_taps(m, w0, h0, x, y, js)

    def read(k, j, active):  # the finest level's colour of item k at pixels j
        return reads[k](j, active) if reads[k] is not None else dr.gather(m.Array3f, lv0[k][0], j, active)

    nxt = []
    for k in range(len(lv0)):
        cs = dr.zeros(m.Array3f, w1 * h1)
        ws = dr.zeros(m.Float, w1 * h1)
        if prev is None and isinstance(lv0[k][1], m.Bool):  # weight 1 where valid, 0 elsewhere
            oks = taps(m.Bool, lv0[k][1])
            cols = taps(m.Array3f, lv0[k][0]) if reads[k] is None else None
            for t, (j, _) in enumerate(js):
                a = dr.select(oks[t], 1.0, 0.0)
                cs += read(k, j, oks[t]) if cols is None else dr.select(oks[t], cols[t], 0.0)
                ws += a
        else:
            c0, a0 = (lv0[k][0], lv0[k][1]) if prev is None else prev[k]
            wts = taps(m.Float, a0)
            cols = taps(m.Array3f, c0) if prev is not None or reads[k] is None else None
            for t, (j, inb) in enumerate(js):
                a = wts[t]
                cs += a * (read(k, j, inb & (a > 0.0)) if cols is None else dr.select(a > 0.0, cols[t], 0.0))
                ws += a
        if sums is not None:  # (the summed weights, before the clamp)
            sums.append(ws)
        nxt.append((dr.select(ws > 0.0, cs / dr.maximum(ws, 1e-20), 0.0), dr.minimum(ws, 1.0)))
    return nxt


def _block_taps(m, w0: int, h0: int, x, y, js):
    """``taps(tp, src)``: the four pixels of each lane's 2×2 block of the ``w0 × h0`` image ``src``
    (a Bool, Float or Array3f of planes), in the order of ``js`` (0 outside the image). Where
    ``w0`` is even, a block row's two pixels are one 8-byte packet load per plane
    (``dr.gather(Array2f)`` at the pair's index; 720p: the image's first pull level 4.1 -> 2.0 ms
    with 2 threads, the same values); else one gather per pixel."""
    pair = {bool: m.Array2b, float: m.Array2f}
    if w0 % 2:
        return lambda tp, src: [dr.gather(tp, src, j, inb) for j, inb in js]
    rows = [((2 * y + dy) * (w0 // 2) + x, 2 * y + dy < h0) for dy in (0, 1)]

    def plane(src, kind):
        out = []
        for q, inb in rows:
            v = dr.gather(pair[kind], src, q, inb)
            out += [v[0], v[1]]
        return out

    def taps(tp, src):
        if tp is m.Array3f:
            ch = [plane(src[c], float) for c in range(3)]
            return [m.Array3f(ch[0][t], ch[1][t], ch[2][t]) for t in range(4)]
        return plane(src, bool if tp is m.Bool else float)
    return taps


def push_pull_many(ctx: Context, items, branch: bool = False, lazy: bool = False, counts: list | None = None):
    """:func:`push_pull` of several images ``[(rgb, valid), …]`` in lockstep: one kernel per
    pyramid level for all of them (shared index arithmetic, half the launches for R and T).

    ``valid`` is a Bool mask, or a Float weight in [0, 1] (clipped): a pixel then keeps
    ``a·rgb + (1 − a)·(the coarser levels' estimate)`` (``a = 1`` kept as it is, ``a = 0`` a
    hole; used to fill a batch of samples by the share that found each pixel).

    The finest level is read straight from the inputs (a masked gather of ``rgb`` where ``valid``),
    so the masked colour and the 0/1 weight of the full-size level are never written to memory;
    only the coarser levels are. An item ``(rgb, valid, read)`` gives ``read(index, active)``: the
    same values as ``dr.gather(Array3f, rgb, index, active)`` from where ``rgb`` is stored (a lazy
    read of a packet, :func:`specwarp.client.packets.reader`), which is then not evaluated.

    ``branch``: the finest level's push as a symbolic ``if`` on its holes, for an image with few
    (the warped image: SIMD packets without a hole skip the coarser level's gathers; measured at
    720p pool, 2 threads, the warp's finish kernel 10.4 -> 3.0 ms, the naive warp's 10.0 -> 2.0);
    not for the children's images, whose holes are in most packets (the composite's kernel took
    1.7x as long).

    ``lazy``: each item's finest level as a function that forms it (:func:`_lazy_finest`).
    ``counts``: receives per item the sum of its finest weights (a 1-entry Float; with a Bool
    ``valid``, the number of valid pixels), summed over the first pull level's lanes in its kernel
    (a quarter of the atomic adds of a sum over the pixels; the same integers)."""
    m, width, height = ctx.m, ctx.width, ctx.height
    lv0 = [(it[0], it[1] if isinstance(it[1], m.Bool) else dr.clip(it[1], 0.0, 1.0)) for it in items]
    reads = [it[2] if len(it) > 2 and it[2] is not None else None for it in items]
    # evaluate the inputs together first: the gathers below would otherwise evaluate a lazy input
    # one channel at a time (the whole composite three times over inside a frozen recording)
    dr.eval([v for _, v in lv0], [c for (c, _), r in zip(lv0, reads) if r is None])

    levels = _pull_levels(m, width, height, lv0, reads, counts)
    # push
    def finest(c, v):  # (colour, weight) of the finest level (the colour read only where it weighs)
        return (dr.select(v, c, 0.0), dr.select(v, 1.0, 0.0)) if isinstance(v, m.Bool) else (_weighed(c, v), v)

    ups = [c for c, _ in levels[-1][2]] if levels[-1][2] is not None else [finest(c, v)[0] for c, v in lv0]
    for lv in range(len(levels) - 2, -1, -1):
        if lv == 0 and lazy and len(levels) > 1:
            return [_lazy_finest(m, width, height, levels[1][0], levels[1][1], c, v, r, u)
                    for (c, v), r, u in zip(lv0, reads, ups)]
        w0, h0, cur = levels[lv]
        if cur is None:
            cur = [finest(c, v) for c, v in lv0]
        w1, h1 = levels[lv + 1][0], levels[lv + 1][1]
        taps = _upsample_taps(m, w0, h0, w1, h1)
        new_ups = []
        for (c0, a0), c_up in zip(cur, ups):
            need = a0 < 1.0  # only pixels that are not fully valid read the coarser level

            def fill(c0, a0, need, c_up=c_up, taps=taps, w1=w1):
                return _push(m, c0, a0, need, c_up, taps, w1)

            if lv > 0 or not branch:
                new_ups.append(fill(c0, a0, need))
            else:
                # the finest level as a symbolic ``if``: SIMD packets without a hole skip its gathers
                # (the final select below reads it only where ``need``; elsewhere any value does)
                new_ups.append(dr.if_stmt(args=(c0, a0, need), cond=need, true_fn=fill,
                                          false_fn=lambda c0, a0, need: m.Array3f(c0), label="push: finest level"))
        if lv > 0:
            # (each coarse level's push as (r, g, b, 0) packets: the next finer level's bilinear
            # taps load one 16-byte packet each instead of three scalar gathers; 720p pool, four
            # variants as recordings in one process, one thread, minima of 25 warps: the children's
            # level-1 push 2.95 -> 2.21 ms, the composite (their finest level) 18.0 -> 17.5, the
            # finish 3.03 -> 2.38, the image's level-1 push 1.16 -> 1.39. The pull levels as
            # (r, g, b, weight) packets: level 1's 3.11 -> 4.44 ms, not done)
            new_ups = [dr.ravel(m.Array4f(u[0], u[1], u[2], m.Float(0.0))) for u in new_ups]
            dr.eval(new_ups)
        ups = new_ups
    return [dr.select(v, c, u) if isinstance(v, m.Bool) else dr.select(v < 1.0, u, c) for (c, v), u in zip(lv0, ups)]


def _pull_levels(m, width: int, height: int, lv0, reads, counts):
    """The pull pyramid of :func:`push_pull_many`: ``[(w, h, [(colour, weight)] or None for the
    inputs)]`` from the finest level up, each level evaluated (``counts``: see there)."""
    levels = [(width, height, None)]
    while levels[-1][0] > 1 or levels[-1][1] > 1:
        w0, h0, prev = levels[-1]
        sums = [] if counts is not None and prev is None else None
        nxt = _pull(m, w0, h0, lv0, reads, prev, sums)
        if sums is not None:  # (scheduled before the level's evaluation: summed in its kernel)
            counts.extend(sum1(m, ws) for ws in sums)
        dr.eval(nxt)
        levels.append(((w0 + 1) // 2, (h0 + 1) // 2, nxt))
    if counts is not None and len(levels) == 1:  # (a 1×1 image: no pull level)
        counts.extend(sum1(m, dr.select(v, 1.0, 0.0) if isinstance(v, m.Bool) else v) for _, v in lv0)
    return levels


def _lazy_finest(m, w0: int, h0: int, w1: int, h1: int, c, v, read, c_up):
    """The finest level of one item of :func:`push_pull_many` (``lazy``) as a function of no
    arguments that forms it, its reads included (the colour by ``read``, the coarser level's taps
    by gathers; the same operations as the eager path), so that a reader inside a symbolic ``if``
    forms it there and SIMD packets outside the branch load none of it (Dr.Jit places a read
    formed outside a branch before it)."""
    def form():
        idx = dr.arange(m.UInt32, w0 * h0)
        c0 = read(idx, True) if read is not None else c
        a = dr.gather(type(v), v, idx)  # (evaluated by push_pull_many: a gather, not a load in place)
        a0 = dr.select(a, 1.0, 0.0) if isinstance(v, m.Bool) else a
        cf = dr.select(a, c0, 0.0) if isinstance(v, m.Bool) else _weighed(c0, a)
        u = _push(m, cf, a0, a0 < 1.0, c_up, _upsample_taps(m, w0, h0, w1, h1), w1)
        return dr.select(a, c0, u) if isinstance(v, m.Bool) else dr.select(a < 1.0, u, c0)
    return form


def _push(m, c0, a0, need, c_up, taps, w1: int):
    """One push step: ``a0·c0 + (1 − a0)·up``, ``up`` the bilinear upsample of the coarser level
    ``c_up`` (``w1`` wide) at the taps of :func:`_upsample_taps`, read only where ``need``."""
    x0, x1, y0, y1, fx, fy = taps
    up = ((1 - fx) * (1 - fy)) * _tap(m, c_up, y0 * w1 + x0, need) \
        + (fx * (1 - fy)) * _tap(m, c_up, y0 * w1 + x1, need) \
        + ((1 - fx) * fy) * _tap(m, c_up, y1 * w1 + x0, need) \
        + (fx * fy) * _tap(m, c_up, y1 * w1 + x1, need)
    return a0 * c0 + (1.0 - a0) * up


def _weighed(c, a):
    """The colour ``c`` where its weight ``a`` is positive, 0 elsewhere: a hole's own value, which
    may be undefined (a specular node's packets where it is not needed, ``NewNode``), never enters
    ``a·c + (1 − a)·up`` (0·NaN is NaN; the same bits for every finite ``c ≥ 0``)."""
    return dr.select(a > 0.0, c, 0.0)


def _upsample_taps(m, w0: int, h0: int, w1: int, h1: int):
    """The bilinear upsample of a ``w1 × h1`` level onto the ``w0 × h0`` one below it (continuous
    coordinates ``(x + 0.5) / 2``): the four taps' columns ``x0, x1``, rows ``y0, y1`` and the
    weights ``fx, fy`` of every finer pixel."""
    i = dr.arange(m.UInt32, w0 * h0)
    y = i // w0
    x = i - y * w0
    cx = dr.clip((m.Float(x) + 0.5) * 0.5 - 0.5, 0.0, w1 - 1.0)
    cy = dr.clip((m.Float(y) + 0.5) * 0.5 - 0.5, 0.0, h1 - 1.0)
    x0, y0 = m.UInt32(dr.floor(cx)), m.UInt32(dr.floor(cy))
    fx, fy = cx - m.Float(x0), cy - m.Float(y0)
    return x0, dr.minimum(x0 + 1, w1 - 1), y0, dr.minimum(y0 + 1, h1 - 1), fx, fy


def _tap(m, c, idx, active):
    """A push level's colour (Array3f, or (r, g, b, 0) packets: a Float array of 4 entries per
    pixel) at the pixels ``idx``."""
    if isinstance(c, m.Float):
        v = dr.gather(m.Array4f, c, idx, active)
        return m.Array3f(v[0], v[1], v[2])
    return dr.gather(m.Array3f, c, idx, active)
