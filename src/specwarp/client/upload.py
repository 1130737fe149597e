"""The decode's block-layout kernels on the uploaded planes (8 pixels of a row per SIMD lane, read
and written as packets: no stride-3 gathers, the per-row terms once per lane): a node's colour
(and key) from its interleaved upload, and the root's ray directions. Bit-identical to the
per-pixel formulation (tested). Used by :mod:`specwarp.client.decode`.
"""
from __future__ import annotations

import drjit as dr

from .kernels import finite3
from .normals import BLOCK


def upload_rgb(m, flat, n: int, valid=None, z=None, planes: bool = True, key: bool = False):
    """An uploaded interleaved ``(r, g, b)`` image (``flat``: 3·n Float) as an Array3f with
    non-finite values set to 0 (and, with ``valid`` (an evaluated (n) Bool), 0 where not valid:
    a decoded node's colour). Where ``n`` is a multiple of 8, each lane reads the 24 floats of 8
    pixels as three packets (and their 8 ``valid`` as one) and writes each channel as one packet
    (instead of three stride-3 gathers per pixel); bit-identical. With ``z`` (block layout only)
    also the colour and the key ``select(valid, z, -1)`` interleaved per pixel: ``(rgb, ck)``;
    ``planes=False``: ``ck`` alone (the colour and the key only inside it); ``key=True``: the key
    as a plane of its own instead of ``ck``: ``(rgb, key)`` (the root's)."""
    if n % BLOCK:
        rgb = finite3(m, dr.unravel(m.Array3f, flat))
        return rgb if valid is None else dr.select(valid, rgb, 0.0)
    L = n // BLOCK
    lane = dr.arange(m.UInt32, L)
    v = []
    for k in range(3):
        a = dr.gather(m.ArrayXf, flat, lane * 3 + k, shape=(BLOCK, L))
        v += [a[i] for i in range(BLOCK)]
    ok = None if valid is None else dr.gather(m.ArrayXb, valid, lane, shape=(BLOCK, L))
    ch = []
    for c in range(3):
        vals = [dr.select(dr.isfinite(x), x, 0.0) for x in (v[3 * i + c] for i in range(BLOCK))]
        if ok is not None:
            vals = [dr.select(ok[i], x, 0.0) for i, x in enumerate(vals)]
        ch.append(vals)
    rgb = m.Array3f(*(dr.ravel(m.ArrayXf(*vals)) for vals in ch)) if planes or z is None else None
    if z is None:
        return rgb
    zz = dr.gather(m.ArrayXf, z, lane, shape=(BLOCK, L))
    kv = [dr.select(ok[i], zz[i], -1.0) for i in range(BLOCK)]
    if key:
        return rgb, dr.ravel(m.ArrayXf(*kv))
    ck = dr.ravel(m.ArrayXf(*[x for i in range(BLOCK) for x in (ch[0][i], ch[1][i], ch[2][i], kv[i])]))
    return (rgb, ck) if planes else ck


def block_ray_dirs(m, cam, width: int, height: int, z, valid):
    """The root's unit ray directions (``CamParams.ray_dir`` at the pixel centres, the same
    operations: the same bits) and ``valid & (z > 0)``, in the block layout of
    :func:`upload_rgb` (a lane's 8 pixels share a row: its ``y`` term and the index arithmetic are
    formed once per lane; the depths and masks read as packets, the outputs stored as packets).
    ``width`` a multiple of 8. Returns ``(dir Array3f, valid Bool)`` (lazy)."""
    Wb = width // BLOCK
    L = Wb * height
    lane = dr.arange(m.UInt32, L)
    by = lane // Wb
    bx = lane - by * Wb
    y = m.Float(by) + 0.5
    dcy = (cam.cy - y) / cam.f
    zz = dr.gather(m.ArrayXf, z, lane, shape=(BLOCK, L))
    vv = dr.gather(m.ArrayXb, valid, lane, shape=(BLOCK, L))
    ds, ok = [], []
    for i in range(BLOCK):
        x = m.Float(bx * BLOCK + i) + 0.5
        dc = type(cam.eye)((x - cam.cx) / cam.f, dcy, -1.0)
        ds.append(dr.normalize(cam.to_world_dir(dc)))
        ok.append(vv[i] & (zz[i] > 0.0))
    d = m.Array3f(*(dr.ravel(m.ArrayXf(*[v[c] for v in ds])) for c in range(3)))
    return d, dr.ravel(m.ArrayXb(*ok))
