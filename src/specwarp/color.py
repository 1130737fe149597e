"""sRGB: the one transfer function and the one 8-bit rounding of specwarp (docs/conventions.md §3).

Images are (H, W, 3) float32 *linear* RGB. What a screen, a PNG or a metric sees is the *display*
value: the linear radiance clipped to [0, 1] (exposure 1, no tone curve) and sRGB-encoded
(IEC 61966-2-1); 8 bit rounds it to the nearest of 0..255 (``np.round``: halves to even). NaN
becomes 0, +Inf 1 (never propagated into a pixel).

* :func:`srgb_encode` / :func:`srgb_decode`: the curve and its inverse, float32.
* :func:`display`: ``srgb_encode(clip(linear, 0, 1))``, what every metric compares
  (:mod:`specwarp.metrics`).
* :func:`to_srgb8` / :func:`srgb8_to_linear`: 8-bit display bytes and back (PNGs, recorded frames).
* :func:`to_srgb8_fast`: the same bytes as :func:`to_srgb8` through two small tables (the
  interactive viewer's path, several times faster at 640×360).

>>> import numpy as np
>>> to_srgb8(np.array([[[0.0, 0.5, 1.0]]], np.float32)).tolist()
[[[0, 188, 255]]]
"""
from __future__ import annotations

import numpy as np

_A = 0.0031308  # the linear segment's end
_A8 = 0.04045  # ... in encoded values


def srgb_encode(linear: np.ndarray) -> np.ndarray:
    """The sRGB curve of linear values in [0, 1] (values outside are clipped first); float32 out."""
    x = np.clip(np.asarray(linear, dtype=np.float32), 0.0, 1.0)
    return np.where(x <= _A, 12.92 * x, 1.055 * np.power(x, 1.0 / 2.4) - 0.055).astype(np.float32)


def srgb_decode(encoded: np.ndarray) -> np.ndarray:
    """The inverse curve: sRGB-encoded values in [0, 1] -> linear, float32."""
    s = np.asarray(encoded, dtype=np.float32)
    return np.where(s <= _A8, s / 12.92, ((s + 0.055) / 1.055) ** 2.4).astype(np.float32)


def display(img: np.ndarray, exposure: float = 1.0) -> np.ndarray:
    """The display image: ``srgb_encode(clip(img · exposure, 0, 1))``, float32; NaN -> 0, +Inf -> 1."""
    x = np.asarray(img, dtype=np.float32)
    if exposure != 1.0:
        x = x * float(exposure)
    if not np.all(np.isfinite(x)):
        x = np.nan_to_num(x, nan=0.0, posinf=1.0, neginf=0.0)
    return srgb_encode(x)


def to_srgb8(img: np.ndarray, exposure: float = 1.0) -> np.ndarray:
    """8-bit display bytes of linear RGB: ``round(255 · display(img · exposure))`` as uint8."""
    return np.round(display(img, exposure) * 255.0).astype(np.uint8)


def srgb8_to_linear(img8: np.ndarray) -> np.ndarray:
    """8-bit sRGB (0..255) -> linear float32 (the inverse curve of ``img8 / 255``)."""
    return srgb_decode(np.asarray(img8, dtype=np.float32) / 255.0)


# --------------------------------------------------------------------------- the fast 8-bit path
_FAST: tuple[np.ndarray, np.ndarray] | None = None
_SHIFT = 13  # bucket = float32 bits >> 13: 10 mantissa bits, at most one 8-bit step per bucket


def _thresholds() -> np.ndarray:
    """(257,) float32: ``t[k]`` = the smallest float32 x in [0, 1] with ``to_srgb8(x) >= k`` for
    k = 1..255 (found by bisection on the float32 bit patterns); ``t[0] = -inf``, ``t[256] = inf``."""
    lo = np.zeros(255, np.int64)  # bits of 0.0: to_srgb8 = 0 < k
    hi = np.full(255, np.float32(1.0).view(np.int32), np.int64)  # bits of 1.0: to_srgb8 = 255 >= k
    k = np.arange(1, 256)
    while np.any(hi - lo > 1):
        mid = (lo + hi) // 2
        ok = to_srgb8(mid.astype(np.int32).view(np.float32)) >= k
        hi = np.where(ok, mid, hi)
        lo = np.where(ok, lo, mid)
    t = hi.astype(np.int32).view(np.float32)
    return np.concatenate([[-np.inf], t, [np.inf]]).astype(np.float32)


def _fast_tables() -> tuple[np.ndarray, np.ndarray]:
    global _FAST
    if _FAST is None:
        t = _thresholds()
        n = (int(np.float32(1.0).view(np.int32)) >> _SHIFT) + 1
        first = (np.arange(n, dtype=np.int64) << _SHIFT).astype(np.int32).view(np.float32)
        base = (np.searchsorted(t[1:256], first, side="right")).astype(np.uint8)  # level of each bucket's first value
        _FAST = (base, t)
    return _FAST


def to_srgb8_fast(img: np.ndarray) -> np.ndarray:
    """:func:`to_srgb8` (exposure 1), the same bytes, through tables: the level at the start of the
    value's float32 bucket, plus one if the value reaches the next level's threshold (a bucket
    spans less than one 8-bit step; ``tests/test_color.py`` checks every threshold)."""
    base, t = _fast_tables()
    x = np.asarray(img, np.float32)
    if not np.all(np.isfinite(x)):
        x = np.nan_to_num(x, nan=0.0, posinf=1.0, neginf=0.0)
    x = np.clip(x, 0.0, 1.0)
    x += np.float32(0.0)  # -0.0 becomes +0.0 (its sign bit would index outside the table)
    k = base[x.view(np.int32) >> _SHIFT]
    k += x >= t[1:][k]  # t[1:][k] = t[k + 1], the next level's threshold
    return k
