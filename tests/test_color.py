"""specwarp.color: the sRGB curve against IEC 61966-2-1's closed form, the 8-bit rounding, and the
viewer's table path giving exactly the bytes of the direct one (every level's threshold checked)."""
from __future__ import annotations

import numpy as np

from specwarp.color import display, srgb8_to_linear, srgb_decode, srgb_encode, to_srgb8, to_srgb8_fast


def _closed_form(x):
    x = np.clip(np.asarray(x, np.float64), 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * x ** (1 / 2.4) - 0.055)


def test_curve_matches_the_standard_and_inverts():
    x = np.concatenate([np.linspace(-0.5, 1.5, 20001), [0.0031308, 0.04045 / 12.92]]).astype(np.float32)
    np.testing.assert_allclose(srgb_encode(x), _closed_form(x), atol=2e-7)
    y = np.linspace(0.0, 1.0, 10001).astype(np.float32)
    np.testing.assert_allclose(srgb_encode(srgb_decode(y)), y, atol=3e-7)
    assert srgb_encode(np.float32(0.18)) == np.float32(srgb_encode(np.array([0.18], np.float32))[0])


def test_8bit_rounding_and_bad_values():
    x = np.array([0.0, 0.5, 1.0, 2.0, -1.0, np.nan, np.inf, -np.inf], np.float32)
    assert to_srgb8(x).tolist() == [0, 188, 255, 255, 0, 0, 255, 0]
    assert np.array_equal(to_srgb8(x), np.round(255 * display(x)).astype(np.uint8))
    levels = np.arange(256, dtype=np.uint8)
    assert np.array_equal(to_srgb8(srgb8_to_linear(levels)), levels)  # 8 bit -> linear -> 8 bit is the identity


def test_fast_path_gives_the_same_bytes():
    """At and next to every level's threshold (the only places a table could be off), at the
    special values, and on a random image. (An exhaustive run over all 1.07e9 float32 in [0, 1]
    found no difference either.)"""
    from specwarp.color import _thresholds

    t = _thresholds()[1:256]
    bits = t.view(np.int32).astype(np.int64)
    near = (bits[:, None] + np.arange(-3, 4)[None, :]).reshape(-1)
    x = np.clip(near, 0, np.float32(1.0).view(np.int32)).astype(np.int32).view(np.float32)
    assert np.array_equal(to_srgb8_fast(x), to_srgb8(x))
    assert np.array_equal(to_srgb8(t), np.arange(1, 256)) and np.array_equal(to_srgb8(np.nextafter(t, -1)), np.arange(0, 255))
    rng = np.random.default_rng(1)
    img = (rng.random((90, 160, 3), dtype=np.float32) * 1.4 - 0.2)
    img[0, 0] = [np.nan, np.inf, -0.0]
    assert np.array_equal(to_srgb8_fast(img), to_srgb8(img))
