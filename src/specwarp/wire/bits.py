"""Bit-level plane coding of the wire format (:mod:`specwarp.wire.format`): k-bit index packing
(material planes), the row filters (``delta``, ``shuffle``) and octahedral 2 x 16-bit unit normals."""
from __future__ import annotations

import numpy as np

from .format import F_DELTA, F_DELTA_SHUFFLE, F_SHUFFLE


def packbits_k(values: np.ndarray, k: int) -> bytes:
    """(P,) integers < 2^k -> k bits each, MSB first, packed."""
    if k == 0:
        return b""
    bits = np.unpackbits(values.astype(np.uint8).reshape(-1, 1), axis=1)[:, 8 - k :]
    return np.packbits(bits.reshape(-1)).tobytes()


def unpackbits_k(buf: np.ndarray, k: int, count: int) -> np.ndarray:
    if k == 0:
        return np.zeros(count, np.uint8)
    # every 8 values fill exactly k bytes (MSB first): read each group as one big-endian uint64
    groups = (count + 7) // 8
    g = np.zeros((groups, 8), np.uint8)
    flat = np.zeros(groups * k, np.uint8)
    flat[: buf.size] = buf[: groups * k]
    g[:, 8 - k :] = flat.reshape(groups, k)
    words = g.view(">u8").reshape(groups, 1).astype(np.uint64)
    shifts = (np.arange(7, -1, -1, dtype=np.uint64) * np.uint64(k))[None, :]
    return ((words >> shifts) & np.uint64((1 << k) - 1)).astype(np.uint8).reshape(-1)[:count]


def padding_clear(buf: np.ndarray, nbits: int) -> bool:
    rem = nbits % 8
    if rem == 0 or buf.size == 0:
        return True
    return (int(buf[-1]) & ((1 << (8 - rem)) - 1)) == 0


def oct_encode(n: np.ndarray) -> np.ndarray:
    """(..., 3) unit vectors -> (2, ...) uint16 octahedral codes. The code (0, 0) is reserved for
    "no normal" (a zero vector); (0, 0, −1), which all four corners encode, takes (65535, 65535)."""
    n = np.asarray(n, np.float64)
    a = np.abs(n).sum(-1)
    none = a <= 0
    s = np.where(none, 1.0, a)
    x, y, z = n[..., 0] / s, n[..., 1] / s, n[..., 2]
    sx, sy = np.where(x >= 0, 1.0, -1.0), np.where(y >= 0, 1.0, -1.0)
    u = np.where(z < 0, (1 - np.abs(y)) * sx, x)
    v = np.where(z < 0, (1 - np.abs(x)) * sy, y)
    code = np.stack([np.rint((np.clip(c, -1, 1) * 0.5 + 0.5) * 65535) for c in (u, v)]).astype(np.uint16)
    corner = (code[0] == 0) & (code[1] == 0) & ~none
    code[:, corner] = 65535
    code[:, none] = 0
    return code


def oct_decode(code: np.ndarray) -> np.ndarray:
    """(2, ...) uint16 octahedral codes -> (..., 3) float32 unit vectors, zero where the code is
    (0, 0) (no normal; every other code decodes to a unit vector)."""
    u = code[0].astype(np.float32) * np.float32(2.0 / 65535) - np.float32(1.0)
    v = code[1].astype(np.float32) * np.float32(2.0 / 65535) - np.float32(1.0)
    z = np.float32(1.0) - np.abs(u) - np.abs(v)
    t = np.maximum(-z, np.float32(0.0))
    u = u - np.where(u >= 0, t, -t)
    v = v - np.where(v >= 0, t, -t)
    n = np.stack([u, v, z], -1)
    n = n / np.maximum(np.linalg.norm(n, axis=-1, keepdims=True), np.float32(1e-30))
    return np.where(((code[0] == 0) & (code[1] == 0))[..., None], np.float32(0.0), n).astype(np.float32)


def apply_filter(a: np.ndarray, f: int) -> bytes:
    """a: (..., W) uint8 or uint16 array -> filtered bytes."""
    if f in (F_DELTA, F_DELTA_SHUFFLE):
        d = a.copy()
        d[..., 1:] -= a[..., :-1]  # wraps modulo 2^bits
        a = d
    if f in (F_SHUFFLE, F_DELTA_SHUFFLE):
        b = np.ascontiguousarray(a, dtype="<u2").view(np.uint8).reshape(-1, 2)
        return b.T.tobytes()
    return np.ascontiguousarray(a, dtype=a.dtype.newbyteorder("<")).tobytes()


def undo_filter(buf: bytes, f: int, dtype, shape: tuple[int, ...]) -> np.ndarray:
    if f in (F_SHUFFLE, F_DELTA_SHUFFLE):
        b = np.frombuffer(buf, np.uint8).reshape(2, -1)
        a = np.ascontiguousarray(b.T).view("<u2").reshape(shape).astype(np.uint16)
    else:
        a = np.frombuffer(buf, np.dtype(dtype).newbyteorder("<")).reshape(shape).astype(dtype)
    if f in (F_DELTA, F_DELTA_SHUFFLE):
        a = np.cumsum(a, axis=-1, dtype=dtype)
    return a

