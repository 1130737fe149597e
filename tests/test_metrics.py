"""Metrics against closed forms (module convention: display = sRGB(clip(linear, 0, 1)))."""
from __future__ import annotations

import doctest
import math

import numpy as np
import pytest

from specwarp import metrics
from specwarp.metrics import MetricError, all_metrics, display, flip, psnr, ssim


def srgb_decode(v):
    v = np.asarray(v, np.float64)
    return np.where(v <= 0.04045, v / 12.92, ((v + 0.055) / 1.055) ** 2.4).astype(np.float32)


def _img(seed=0, h=40, w=48):
    rng = np.random.default_rng(seed)
    return rng.uniform(0.05, 0.8, (h, w, 3)).astype(np.float32)


def test_doctests():
    assert doctest.testmod(metrics).failed == 0


def test_display_is_srgb_of_clipped_linear():
    x = np.array([[[-1.0, 0.0, 0.0031308]], [[0.5, 1.0, 7.0]]], np.float32).reshape(2, 1, 3)
    d = display(x)
    assert d.dtype == np.float32
    np.testing.assert_allclose(d[0, 0], [0.0, 0.0, 12.92 * 0.0031308], atol=1e-6)
    np.testing.assert_allclose(d[1, 0], [1.055 * 0.5 ** (1 / 2.4) - 0.055, 1.0, 1.0], atol=1e-6)
    np.testing.assert_allclose(srgb_decode(display(np.full((1, 1, 3), 0.3, np.float32))), 0.3, atol=1e-6)


@pytest.mark.parametrize("offset", [0.1, 0.02, 0.3])
def test_psnr_of_constant_display_offset(offset):
    # display values d and d + offset (both inside [0, 1]) -> MSE = offset², PSNR = -20·log10(offset)
    rng = np.random.default_rng(1)
    d = rng.uniform(0.0, 0.6, (32, 32, 3))
    ref, img = srgb_decode(d), srgb_decode(d + offset)
    assert psnr(ref, img) == pytest.approx(-20 * math.log10(offset), abs=1e-3)


def test_psnr_identical_is_capped_and_values_above_one_clip():
    a = _img()
    assert psnr(a, a) == metrics.PSNR_CAP
    # radiance above 1 displays as white: 2.0 vs 5.0 are the same display image
    b = np.full((16, 16, 3), 2.0, np.float32)
    assert psnr(b, b * 2.5) == metrics.PSNR_CAP


def test_psnr_mask_selects_pixels():
    d = np.full((20, 30, 3), 0.5)
    e = d.copy()
    e[:, :10] += 0.2  # error only in the left third
    ref, img = srgb_decode(d), srgb_decode(e)
    left = np.zeros((20, 30), bool)
    left[:, :10] = True
    assert psnr(ref, img, left) == pytest.approx(-20 * math.log10(0.2), abs=1e-3)
    assert psnr(ref, img, ~left) == metrics.PSNR_CAP
    # whole image: MSE = 0.04 / 3
    assert psnr(ref, img) == pytest.approx(10 * math.log10(3 / 0.04), abs=1e-3)
    assert psnr(ref, img, np.zeros((20, 30), bool)) is None


def test_ssim_identical_is_one_and_drops_with_noise():
    a = _img(2)
    assert ssim(a, a) == pytest.approx(1.0, abs=1e-6)
    noisy = np.clip(a + np.random.default_rng(3).normal(0, 0.1, a.shape).astype(np.float32), 0, None)
    s = ssim(a, noisy)
    assert 0.0 < s < 0.9
    # ssim of a masked identical region stays 1 even when the rest differs far away
    b = a.copy()
    b[:, 30:] = noisy[:, 30:]
    m = np.zeros(a.shape[:2], bool)
    m[:, :20] = True  # > 3σ (Gaussian window radius 3.5 px) away from column 30
    assert ssim(a, b, m) == pytest.approx(1.0, abs=1e-6)
    assert ssim(a, b, ~m) < 0.95


def test_flip_identical_zero_and_positive_when_different():
    a = _img(4)
    assert flip(a, a) == pytest.approx(0.0, abs=1e-7)
    b = a.copy()
    b[10:20, 10:20] = 0.0
    m = np.zeros(a.shape[:2], bool)
    m[10:20, 10:20] = True
    fm, fw = flip(a, b, m), flip(a, b)
    assert fm > 0.1
    # the whole-image mean is the masked mean diluted by the (nearly zero-error) rest
    assert 0 < fw < fm
    fmap = metrics.flip_map(a, b)
    assert fmap.shape == (40, 48) and fmap.dtype == np.float32
    assert fw == pytest.approx(float(fmap.mean()), rel=1e-5)


def test_all_metrics_keys_and_consistency():
    a = _img(5)
    b = np.clip(a * 1.1, 0, 1).astype(np.float32)
    m = np.zeros(a.shape[:2], bool)
    m[5:15, 5:25] = True
    r = all_metrics(a, b, m)
    assert set(r) == {"psnr", "ssim", "flip", "psnr_spec", "ssim_spec", "flip_spec", "spec_fraction"}
    assert r["psnr"] == pytest.approx(psnr(a, b))
    assert r["psnr_spec"] == pytest.approx(psnr(a, b, m))
    assert r["ssim_spec"] == pytest.approx(ssim(a, b, m))
    assert r["flip"] == pytest.approx(flip(a, b))
    assert r["spec_fraction"] == pytest.approx(200 / (40 * 48))
    e = all_metrics(a, b, np.zeros(a.shape[:2], bool))
    assert e["psnr_spec"] is None and e["flip_spec"] is None and e["spec_fraction"] == 0.0
    assert all_metrics(a, b)["ssim_spec"] is None


@pytest.mark.parametrize(
    "ref,img,mask,field",
    [
        (np.zeros((10, 10, 3)), np.zeros((10, 12, 3)), None, "img"),
        (np.zeros((10, 10)), np.zeros((10, 10)), None, "ref"),
        (np.zeros((10, 10, 3), np.uint8), np.zeros((10, 10, 3), np.uint8), None, "ref"),
        (np.zeros((10, 10, 3)), np.full((10, 10, 3), np.nan), None, "img"),
        (np.zeros((4, 4, 3)), np.zeros((4, 4, 3)), None, "ref"),
        (np.zeros((10, 10, 3)), np.zeros((10, 10, 3)), np.zeros((9, 10), bool), "mask"),
        (np.zeros((10, 10, 3)), np.zeros((10, 10, 3)), np.full((10, 10), 0.5), "mask"),
        ("x", np.zeros((10, 10, 3)), None, "ref"),
    ],
)
def test_bad_inputs_raise_typed_errors_naming_the_argument(ref, img, mask, field):
    for fn in (psnr, ssim, flip, all_metrics):
        with pytest.raises(MetricError, match=f"^{field}:"):
            fn(ref, img, mask)
