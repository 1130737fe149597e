"""Image fetches: the four bilinear taps of an image around continuous pixel coordinates, that
never interpolate across a depth discontinuity or a hole (docs/conventions.md §3: pixel centres
at +0.5). Used by the diffuse flow, the specular flow and the naive warp.
"""
from __future__ import annotations

import drjit as dr
from .context import Context

#: relative depth spread beyond which four bilinear taps are treated as a discontinuity
TAU_DIFFUSE = 0.10
TAU_SPECULAR = 0.15
#: a relative depth spread no finite taps exceed: they are read across their depth edges (a tap at
#: +inf, the environment, still ends a finite surface's read); a specular leaf's colour where the
#: motion's parallax is small (``specular_flow._across_edges``, ``options.LEAF_EDGE_PX``)
TAU_ACROSS = 1e30


def _nearest_tap(m, ok, w, zs, idx, valid_only: bool):
    """The nearest (valid) tap: the largest bilinear weight among them (the first of equals):
    ``(k, its key, its pixel)``."""
    best_w = m.Float(-1.0)
    best = m.UInt32(0)
    for k in range(4):
        better = (ok[k] & (w[k] > best_w)) if valid_only else (w[k] > best_w)
        best_w = dr.select(better, w[k], best_w)
        best = dr.select(better, k, best)
    z_best = dr.select(best == 0, zs[0], dr.select(best == 1, zs[1], dr.select(best == 2, zs[2], zs[3])))
    best_idx = dr.select(best == 0, idx[0], dr.select(best == 1, idx[1], dr.select(best == 2, idx[2], idx[3])))
    return best, z_best, best_idx


def _edge(m, ok, w, zs, idx, cont, tau: float):
    """Across an edge: interpolate only among the taps on the nearest tap's surface (renormalised),
    so that each surface extends continuously up to its rim. Returns ``(w0..w3, z_best, best_idx,
    s0..s3, inv, one_hot)`` (``s_k``: the tap takes part; ``inv``: the renormalisation)."""
    best, z_best, best_idx = _nearest_tap(m, ok, w, zs, idx, True)
    ws = []
    for k in range(4):
        # (where the nearest tap is +inf, ``|z − inf| <= tau·inf`` holds for finite taps too: they
        # join it. Measured: excluding them loses 1% of the diffuse flow under a pure rotation)
        same = ok[k] & ((dr.abs(zs[k] - z_best) <= tau * z_best) | (dr.isinf(zs[k]) & dr.isinf(z_best)))
        ws.append(dr.select(same, w[k], 0.0))
    tot = ws[0] + ws[1] + ws[2] + ws[3]
    one_hot = tot <= 1e-12
    inv = dr.rcp(dr.maximum(tot, 1e-12))
    same = [dr.select(w_ > 0.0, 1.0, 0.0) for w_ in ws]  # s_k of the renormalised weights
    wk = [dr.select(cont, w[k], dr.select(one_hot, dr.select(best == k, 1.0, 0.0), ws[k] * inv)) for k in range(4)]
    return (*wk, z_best, best_idx, *same, inv, one_hot)


def _smooth(m, ok, w, zs, idx):
    """Four continuous taps: the bilinear weights (:func:`_edge` gives the same there)."""
    _, z_best, best_idx = _nearest_tap(m, ok, w, zs, idx, False)
    one = m.Float(1.0)
    return (*w, z_best, best_idx, one, one, one, one, one, m.Bool(False))


class Taps:
    """The four bilinear taps of an image around continuous pixel coordinates ``(x, y)``.

    ``key``: (N) Float per pixel; ``< 0`` marks an invalid pixel, otherwise a depth used to detect
    discontinuities: the four taps are *continuous* when all are valid and
    ``max − min <= tau · min`` (or all are ``+inf``). Continuous -> bilinear weights; otherwise the
    bilinear weights of the taps on the nearest valid tap's surface, renormalised (so that no value
    is interpolated across an edge or a hole, and each surface reaches its rim continuously).
    ``valid``: at least one valid tap. ``cont``: the four taps were continuous.
    """

    def __init__(self, ctx: Context, key, x, y, tau: float, active=True, branch: bool = True,
                 pk=None):
        m, width, height = ctx.m, ctx.width, ctx.height
        x = dr.clip(x, -4.0, width + 4.0)
        y = dr.clip(y, -4.0, height + 4.0)
        xf, yf = x - 0.5, y - 0.5
        x0, y0 = dr.floor(xf), dr.floor(yf)
        fx, fy = xf - x0, yf - y0
        xi, yi = m.Int32(x0), m.Int32(y0)
        self.m = m
        self.fx, self.fy = fx, fy
        self.idx, self.ok, w, zs = [], [], [], []
        self._pv = [] if pk is not None else None
        for dx, dy, wt in ((0, 0, (1 - fx) * (1 - fy)), (1, 0, fx * (1 - fy)), (0, 1, (1 - fx) * fy), (1, 1, fx * fy)):
            xx, yy = xi + dx, yi + dy
            inb = (xx >= 0) & (xx < width) & (yy >= 0) & (yy < height) & active
            i = m.UInt32(dr.clip(yy, 0, height - 1) * width + dr.clip(xx, 0, width - 1))
            if pk is not None:
                # ``pk``: ``(a, b, c, key)`` interleaved: one 16-byte packet load per lane
                v = dr.gather(m.Array4f, pk, i, inb)
                z = v[3]
                self._pv.append(m.Array3f(v[0], v[1], v[2]))
            else:
                z = dr.gather(m.Float, key, i, inb)
            ok = inb & (z >= 0.0)
            self.idx.append(i)
            self.ok.append(ok)
            w.append(wt)
            zs.append(dr.select(ok, z, 0.0))
        all_ok = self.ok[0] & self.ok[1] & self.ok[2] & self.ok[3]
        zmin = dr.minimum(dr.minimum(zs[0], zs[1]), dr.minimum(zs[2], zs[3]))
        zmax = dr.maximum(dr.maximum(zs[0], zs[1]), dr.maximum(zs[2], zs[3]))
        all_inf = dr.isinf(zmin)
        self.cont = all_ok & ((zmax - zmin <= tau * zmin) | all_inf)
        self.valid = self.ok[0] | self.ok[1] | self.ok[2] | self.ok[3]
        if branch:
            # a symbolic ``if``: SIMD packets whose taps are all continuous skip the edge case
            # (``branch=False``: the edge case on every lane, faster where most lanes read many
            # attributes, as the root's full read of ``diffuse_flow.fetch_node``)
            outs = dr.if_stmt(args=(), cond=~self.cont, true_fn=lambda: _edge(m, self.ok, w, zs, self.idx, self.cont, tau),
                              false_fn=lambda: _smooth(m, self.ok, w, zs, self.idx), label="Taps edge")
        else:
            outs = _edge(m, self.ok, w, zs, self.idx, self.cont, tau)
        self.w = list(outs[0:4])
        #: the key at the nearest valid tap (0 where no tap is valid): ``nearest(Float, key)``
        #: without a second gather
        self.z_best = outs[4]
        self.best_idx = outs[5]
        self._same = list(outs[6:10])
        self._inv, self._one_hot = outs[10], outs[11]

    def lerp(self, tp, source):
        """The fetched value of ``source`` (an image of type ``tp``): bilinear or nearest."""
        return self.lerp_values(tp, self.values(tp, source))

    def values(self, tp, source):
        """The four taps' values of ``source`` (0 at a tap that takes no part in the fetch)."""
        return [dr.gather(tp, source, self.idx[k], self.ok[k] & (self.w[k] > 0.0)) for k in range(4)]

    def lerp_values(self, tp, vals):
        """The fetched value from the four taps' ``vals`` (:meth:`values`): ``Σ w_k·vals_k``."""
        out = dr.zeros(tp)
        for k in range(4):
            out += self.w[k] * vals[k]
        return out

    def inside(self):
        """Whether the pixel whose footprint contains the fetch location (the tap of largest
        bilinear weight) is valid: the location lies on the image's own pixels, not in the
        continuation of the nearest surface beyond its rim."""
        right, down = self.fx >= 0.5, self.fy >= 0.5
        return dr.select(down, dr.select(right, self.ok[3], self.ok[2]), dr.select(right, self.ok[1], self.ok[0]))

    def weight_gradients(self):
        """``(∂w_k/∂x, ∂w_k/∂y)`` of the four weights with respect to the fetch location (the
        weights are bilinear, or renormalised bilinear over the nearest surface's taps, or one-hot:
        gradient 0), for analytic Jacobians of fetched values."""
        fx, fy = self.fx, self.fy
        bx = [-(1.0 - fy), 1.0 - fy, -fy, fy]
        by = [-(1.0 - fx), -fx, 1.0 - fx, fx]
        s = self._same
        tx = s[0] * bx[0] + s[1] * bx[1] + s[2] * bx[2] + s[3] * bx[3]
        ty = s[0] * by[0] + s[1] * by[1] + s[2] * by[2] + s[3] * by[3]
        gx, gy = [], []
        for k in range(4):
            rx = (s[k] * bx[k] - self.w[k] * tx) * self._inv
            ry = (s[k] * by[k] - self.w[k] * ty) * self._inv
            gx.append(dr.select(self.cont, bx[k], dr.select(self._one_hot, 0.0, rx)))
            gy.append(dr.select(self.cont, by[k], dr.select(self._one_hot, 0.0, ry)))
        return gx, gy

    def lerp_p(self, source):
        """:meth:`lerp` of ``source`` (an Array3f image) from the values read with the key (``pk``:
        ``source`` and the key interleaved), if any."""
        if self._pv is None:
            return self.lerp(self.m.Array3f, source)
        out = self.m.Array3f(0.0)
        for k in range(4):
            out += self.w[k] * self._pv[k]
        return out

    def lerp_packets(self, arr, count: int, stride: int | None = None):
        """:meth:`lerp` of the first ``count`` 16-byte packets per pixel of ``arr`` (``stride``
        packets per pixel, default ``count``): ``count`` Array4f interpolants, one packet load per
        tap and packet."""
        m = self.m
        stride = count if stride is None else stride
        out = [m.Array4f(0.0) for _ in range(count)]
        for k in range(4):
            a = self.ok[k] & (self.w[k] > 0.0)
            for j in range(count):
                out[j] += self.w[k] * dr.gather(m.Array4f, arr, self.idx[k] * stride + j, a)
        return out

    def lerp_grad_p(self, source):
        """:meth:`lerp_grad` of an Array3f image, from the values read with the key if any (see
        :meth:`lerp_p`)."""
        if self._pv is None:
            return self.lerp_grad(self.m.Array3f, source)
        return self._lerp_grad(self.m.Array3f, self._pv)

    def lerp_grad(self, tp, source):
        """The fetched value of ``source`` (as :meth:`lerp`) and its derivatives with respect to
        the fetch location ``x`` and ``y`` (one gather per tap)."""
        # continuous taps: all four are read, since a weight that is 0 (on a texel centre) still
        # has a derivative
        vals = [dr.gather(tp, source, self.idx[k], self.ok[k] & ((self.w[k] > 0.0) | self.cont)) for k in range(4)]
        return self._lerp_grad(tp, vals)

    def _lerp_grad(self, tp, vals):
        """The interpolant of the four tap values ``vals`` and its derivatives in ``x``, ``y``."""
        gx, gy = self.weight_gradients()
        out, dx, dy = dr.zeros(tp), dr.zeros(tp), dr.zeros(tp)
        for k in range(4):
            out += self.w[k] * vals[k]
            dx += gx[k] * vals[k]
            dy += gy[k] * vals[k]
        return out, dx, dy

    def nearest_inf(self):
        """``nearest(Bool, inf)`` of a node whose ``inf`` is ``valid & isinf(z)`` and whose key is
        ``z`` where valid: read from the key already fetched (no gather)."""
        return self.valid & dr.isinf(self.z_best)

    def nearest(self, tp, source):
        """The value of ``source`` at the nearest valid tap (for integer attributes)."""
        return dr.gather(tp, source, self.best_idx, self.valid)
