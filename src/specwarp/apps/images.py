"""Output images of the applications: PNG/EXR writing, side-by-side and anaglyph stereo, quilts.

Images are (H, W, 3) float32 linear RGB (docs/conventions.md §3); PNGs are written sRGB-encoded, 8 bit.
"""
from __future__ import annotations

import math
import os

import numpy as np

from ..color import srgb8_to_linear, to_srgb8  # noqa: F401 (srgb8_to_linear: part of this module's API)
from ..imageio import ImageError
from ..imageio import save_image as _save_image
from .rig import AppError


linear_to_srgb8 = to_srgb8
"""(H, W, 3) linear float -> uint8 sRGB: :func:`specwarp.color.to_srgb8`."""


def check_output_path(name: str, path: str | os.PathLike, *, exts=(".png", ".exr")) -> str:
    """An output file path whose folder exists and whose extension is supported."""
    p = os.fspath(path)
    ext = os.path.splitext(p)[1].lower()
    if ext not in exts:
        raise AppError(f"{name}: expected a file ending in {' or '.join(exts)}, got {p!r}")
    d = os.path.dirname(os.path.abspath(p))
    if not os.path.isdir(d):
        raise AppError(f"{name}: folder {d!r} does not exist")
    return p


def save_image(path: str | os.PathLike, img: np.ndarray) -> None:
    """Write (H, W, 3) linear float RGB as ``.png`` (sRGB 8 bit) or ``.exr`` (float32, linear), with
    :func:`specwarp.imageio.save_image`; its errors come back as :class:`AppError`."""
    p = check_output_path("output", path)
    img = np.nan_to_num(np.asarray(img, dtype=np.float32))
    if img.ndim != 3 or img.shape[2] != 3:
        raise AppError(f"image: expected (H, W, 3), got {img.shape}")
    try:
        _save_image(p, img)
    except ImageError as e:
        raise AppError(f"output: {e}") from None


def side_by_side(left: np.ndarray, right: np.ndarray) -> np.ndarray:
    """(H, 2W, 3): left eye image on the left (parallel viewing)."""
    return np.concatenate([left, right], axis=1)


def anaglyph(left: np.ndarray, right: np.ndarray) -> np.ndarray:
    """Red-cyan colour anaglyph (linear RGB): red from the left eye, green and blue from the right."""
    out = np.array(right, dtype=np.float32, copy=True)
    out[..., 0] = left[..., 0]
    return out


def quilt_grid(views: int, cols: int | None = None) -> tuple[int, int]:
    """(cols, rows) of a quilt for ``views`` views; default cols = ceil(sqrt(views))."""
    if cols is None:
        cols = max(1, math.ceil(math.sqrt(views)))
    if cols < 1:
        raise AppError(f"quilt_cols: expected an integer >= 1, got {cols}")
    return cols, math.ceil(views / cols)


def quilt(images: list[np.ndarray], cols: int | None = None) -> np.ndarray:
    """Tile views into one light-field "quilt" image, as Looking Glass displays read it: view 0 at
    the bottom-left, views left to right, then rows bottom to top; unused tiles are black."""
    if not images:
        raise AppError("views: expected at least one image for a quilt")
    h, w, _ = images[0].shape
    cols, rows = quilt_grid(len(images), cols)
    out = np.zeros((rows * h, cols * w, 3), np.float32)
    for i, img in enumerate(images):
        r, c = divmod(i, cols)
        y0 = (rows - 1 - r) * h
        out[y0:y0 + h, c * w:(c + 1) * w] = img
    return out
