"""Image-quality metrics of a warped frame against the ground-truth render (docs/conventions.md §7):
the one home of PSNR, SSIM and ꟻLIP for every command, benchmark and test.

**Convention (one for every metric and every figure; docs/conventions.md §9).** Images are
(H, W, 3) float32 *linear* RGB (docs/conventions.md §3). Every metric compares their *display*
images (:func:`specwarp.color.display`)::

    display(img) = srgb_encode(clip(img, 0, 1))          # (H, W, 3) float32 in [0, 1]

i.e. the linear radiance clipped to [0, 1] (exposure 1, no tone curve) and sRGB-encoded, which is
what a PNG of the frame shows and what ꟻLIP's LDR definition takes. Any filtering happens in
linear before the encoding: the 2×2 box filter of :func:`box2` (the aliasing floor of one ray per
pixel) is applied to the linear images, then they are scored as above (:func:`psnr_box2`). Then

* **PSNR** = ``10·log10(1 / MSE)`` over all pixels and channels of ``display`` (``data_range`` 1),
  in dB; an MSE below ``1e-10`` is reported as :data:`PSNR_CAP` = 100 dB (identical images).
* **SSIM** = scikit-image's ``structural_similarity`` with ``data_range=1``, ``channel_axis=-1``,
  Gaussian weights σ = 1.5 and population covariances (Wang et al. 2004); the per-pixel SSIM map
  (mean over channels) is averaged over the whole image or over the mask.
* **ꟻLIP** = NVIDIA's ꟻLIP (``flip_evaluator``, ``"LDR"``, inputs sRGB, 67 pixels per degree):
  the per-pixel error map, averaged over the whole image or over the mask. Lower is better.

A *mask* (H, W) bool selects pixels (e.g. the "specular pixels": the ground-truth tree's root has an
R or T child, :meth:`~specwarp.raytree.RayTree.root_specular_mask`); the metric is computed on the
full image and then restricted (PSNR: MSE over the masked pixels; SSIM/ꟻLIP: mean of the map over the
masked pixels), so windows near the mask border still see their neighbours. An empty mask gives
``None`` (no pixels to judge), never NaN.

>>> import numpy as np
>>> ref = np.full((16, 16, 3), 0.5, np.float32)
>>> round(psnr(ref, ref), 1), round(ssim(ref, ref), 6)
(100.0, 1.0)
"""
from __future__ import annotations

import math
from typing import Any

import numpy as np

from .color import display, to_srgb8
from .errors import SpecwarpError

PSNR_CAP = 100.0
"""PSNR reported for (numerically) identical images, in dB."""
MSE_FLOOR = 1e-10
MIN_SIZE = 7
"""Smallest image side SSIM (7×7 window) and ꟻLIP accept."""
FLIP_PPD = 67.0
METRIC_NAMES = ("psnr", "ssim", "flip")


class MetricError(SpecwarpError, ValueError):
    """The images or mask given to a metric are unusable (shape, dtype, NaN); names the argument."""


# ---------------------------------------------------------------------------------------- inputs
def to_uint8(img: np.ndarray) -> np.ndarray:
    """(H, W, 3) uint8 of :func:`display` (what PNGs and figures show): :func:`specwarp.color.to_srgb8`."""
    return to_srgb8(img)


def _check_image(name: str, a: Any) -> np.ndarray:
    try:
        arr = np.asarray(a)
    except Exception:
        raise MetricError(f"{name}: expected an (H, W, 3) float array, got {type(a).__name__}") from None
    if arr.dtype == object or not (np.issubdtype(arr.dtype, np.floating) or np.issubdtype(arr.dtype, np.integer)):
        raise MetricError(f"{name}: expected a float (H, W, 3) array, got dtype {arr.dtype}")
    if arr.ndim != 3 or arr.shape[2] != 3:
        raise MetricError(f"{name}: expected shape (H, W, 3), got {arr.shape}")
    if arr.shape[0] < MIN_SIZE or arr.shape[1] < MIN_SIZE:
        raise MetricError(f"{name}: expected at least {MIN_SIZE}x{MIN_SIZE} pixels, got {arr.shape[1]}x{arr.shape[0]}")
    if np.issubdtype(arr.dtype, np.integer):
        raise MetricError(f"{name}: expected linear float radiance, got integer dtype {arr.dtype} (convert /255 and decode sRGB first)")
    arr = arr.astype(np.float32, copy=False)
    if not np.all(np.isfinite(arr)):
        n = int((~np.isfinite(arr)).any(axis=-1).sum())
        raise MetricError(f"{name}: expected finite values, got NaN/Inf in {n} pixels")
    return arr


def _check_pair(ref: Any, img: Any, mask: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    r = _check_image("ref", ref)
    i = _check_image("img", img)
    if r.shape != i.shape:
        raise MetricError(f"img: expected the shape of ref {r.shape}, got {i.shape}")
    if mask is None:
        return r, i, None
    m = np.asarray(mask)
    if m.shape != r.shape[:2]:
        raise MetricError(f"mask: expected shape {r.shape[:2]}, got {m.shape}")
    if m.dtype != bool:
        if not (np.issubdtype(m.dtype, np.integer) and np.isin(m, (0, 1)).all()):
            raise MetricError(f"mask: expected a bool (H, W) array, got dtype {m.dtype}")
        m = m.astype(bool)
    return r, i, m


def _masked_mean(err: np.ndarray, mask: np.ndarray | None) -> float | None:
    if mask is None:
        return float(err.mean())
    if not mask.any():
        return None
    return float(err[mask].mean())


# ---------------------------------------------------------------------------------------- metrics
def _psnr_of(se: np.ndarray, mask: np.ndarray | None) -> float | None:
    mse = _masked_mean(se, mask)
    if mse is None:
        return None
    return PSNR_CAP if mse < MSE_FLOOR else float(min(PSNR_CAP, 10.0 * math.log10(1.0 / mse)))


def psnr(ref: np.ndarray, img: np.ndarray, mask: np.ndarray | None = None) -> float | None:
    """PSNR in dB of ``img`` against ``ref`` on display images (module convention).

    Args:
        ref: (H, W, 3) float linear RGB, the ground truth.
        img: (H, W, 3) float linear RGB, the image judged.
        mask: optional (H, W) bool; the MSE is taken over the masked pixels (all channels).

    Returns:
        ``10·log10(1/MSE)``, at most :data:`PSNR_CAP`; ``None`` for an empty mask.
    """
    r, i, m = _check_pair(ref, img, mask)
    return _psnr_of(np.mean((display(r) - display(i)) ** 2, axis=-1), m)


def psnr_display(ref: np.ndarray, img: np.ndarray, mask: np.ndarray | None = None) -> float | None:
    """:func:`psnr` of images that are display values already (in [0, 1]; e.g. 8-bit screenshots
    divided by 255), so ``psnr(a, b) == psnr_display(display(a), display(b))``."""
    r, i, m = _check_pair(ref, img, mask)
    return _psnr_of(np.mean((r - i) ** 2, axis=-1), m)


def box2(img: np.ndarray) -> np.ndarray:
    """The 2×2 box filter of a linear image (the mean of each 2×2 block; an odd last row/column is
    dropped), float32: compared after it, one ray per pixel aliases less."""
    a = np.asarray(img, dtype=np.float32)
    h, w = a.shape[0] // 2 * 2, a.shape[1] // 2 * 2
    a = a[:h, :w]
    return 0.25 * (a[0::2, 0::2] + a[1::2, 0::2] + a[0::2, 1::2] + a[1::2, 1::2])


def box2_mask(mask: np.ndarray) -> np.ndarray:
    """The blocks of :func:`box2` that hold any masked pixel, (H/2, W/2) bool."""
    return box2(np.asarray(mask).astype(np.float32)) > 0


def psnr_box2(ref: np.ndarray, img: np.ndarray, mask: np.ndarray | None = None) -> float | None:
    """:func:`psnr` of the 2×2 box-filtered linear images (the filter before the display encoding);
    a block counts as masked where any of its pixels is (:func:`box2_mask`)."""
    mb = None if mask is None else box2_mask(mask)
    if mb is not None and not mb.any():
        return None
    return psnr(box2(ref), box2(img), mb)


def ssim_map(ref: np.ndarray, img: np.ndarray) -> np.ndarray:
    """(H, W) float32 SSIM map (mean over channels) of the display images (module convention)."""
    from skimage.metrics import structural_similarity

    r, i, _ = _check_pair(ref, img, None)
    _, s = structural_similarity(
        display(r), display(i), data_range=1.0, channel_axis=-1, gaussian_weights=True, sigma=1.5,
        use_sample_covariance=False, full=True,
    )
    return s.mean(axis=-1).astype(np.float32)


def ssim(ref: np.ndarray, img: np.ndarray, mask: np.ndarray | None = None) -> float | None:
    """Mean SSIM in [-1, 1] (1 = identical) over the image or the mask; ``None`` for an empty mask."""
    r, i, m = _check_pair(ref, img, mask)
    return _masked_mean(ssim_map(r, i), m)


def flip_map(ref: np.ndarray, img: np.ndarray) -> np.ndarray:
    """(H, W) float32 ꟻLIP error map in [0, 1] of the display images (LDR, sRGB, 67 ppd).

    Inputs are validated (and made contiguous float32 in [0, 1]) before ``flip_evaluator`` sees them,
    because it calls ``sys.exit(1)`` on arguments it does not like (docs/conventions.md §8).
    """
    import flip_evaluator

    r, i, _ = _check_pair(ref, img, None)
    dr_ = np.ascontiguousarray(display(r), dtype=np.float32)
    di = np.ascontiguousarray(display(i), dtype=np.float32)
    try:
        err, _mean, _params = flip_evaluator.evaluate(dr_, di, "LDR", inputsRGB=True, applyMagma=False,
                                                      computeMeanError=False, parameters={"ppd": FLIP_PPD})
    except SystemExit:  # pragma: no cover - guarded by the checks above
        raise MetricError("flip: flip_evaluator rejected the inputs") from None
    err = np.asarray(err, dtype=np.float32)
    return err.reshape(err.shape[0], err.shape[1])


def flip(ref: np.ndarray, img: np.ndarray, mask: np.ndarray | None = None) -> float | None:
    """Mean ꟻLIP error in [0, 1] (0 = identical) over the image or the mask; ``None`` for an empty mask."""
    r, i, m = _check_pair(ref, img, mask)
    return _masked_mean(flip_map(r, i), m)


def error_maps(ref: np.ndarray, img: np.ndarray) -> dict[str, np.ndarray]:
    """Per-pixel maps for figures: ``abs`` (mean |Δ| of display images), ``ssim``, ``flip``; (H, W) float32."""
    r, i, _ = _check_pair(ref, img, None)
    return {
        "abs": np.abs(display(r) - display(i)).mean(axis=-1).astype(np.float32),
        "ssim": ssim_map(r, i),
        "flip": flip_map(r, i),
    }


def all_metrics(ref: np.ndarray, img: np.ndarray, mask: np.ndarray | None = None) -> dict:
    """Every metric over the whole image and over ``mask`` (the specular pixels).

    Returns:
        ``{"psnr": float, "ssim": float, "flip": float, "psnr_spec": float|None, "ssim_spec": ...,
        "flip_spec": ..., "spec_fraction": float}`` (``*_spec`` are ``None`` when the mask is empty
        or not given; ``spec_fraction`` is the masked share of pixels, 0 without a mask). SSIM and ꟻLIP
        maps are computed once and reused for both.
    """
    r, i, m = _check_pair(ref, img, mask)
    dr_, di = display(r), display(i)
    se = np.mean((dr_ - di) ** 2, axis=-1)
    smap = ssim_map(r, i)
    fmap = flip_map(r, i)

    out = {"psnr": _psnr_of(se, None), "ssim": _masked_mean(smap, None), "flip": _masked_mean(fmap, None)}
    has = m is not None and bool(m.any())
    out["psnr_spec"] = _psnr_of(se, m) if has else None
    out["ssim_spec"] = _masked_mean(smap, m) if has else None
    out["flip_spec"] = _masked_mean(fmap, m) if has else None
    out["spec_fraction"] = float(m.mean()) if m is not None else 0.0
    return out
