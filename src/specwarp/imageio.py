"""Writing images: linear float RGB -> PNG (clip, sRGB-encode, 8 bit) or OpenEXR (float32).

Every area uses these two helpers so that images look the same everywhere::

    from specwarp.imageio import save_image
    save_image("out.png", img)   # img: (H, W, 3) float32 linear RGB
    save_image("out.exr", img)   # lossless float32
"""
from __future__ import annotations

import os

import numpy as np

from .color import srgb8_to_linear, srgb_encode, to_srgb8  # noqa: F401 (srgb_encode: part of this module's API)
from .errors import SpecwarpError
from .atomic import atomic_path


class ImageError(SpecwarpError, ValueError):
    """An image cannot be written (bad array, unknown extension, unwritable path)."""


def to_uint8(img: np.ndarray, exposure: float = 1.0) -> np.ndarray:
    """Tone-map linear RGB for display: scale by ``exposure``, clip to [0, 1], sRGB-encode, 8 bit
    (:func:`specwarp.color.to_srgb8`). NaN/Inf become 0 / 1 (never propagate into a PNG)."""
    return to_srgb8(img, exposure)


def _check(img) -> np.ndarray:
    a = np.asarray(img)
    if a.ndim == 2:
        a = a[..., None]
    if a.ndim != 3 or a.shape[2] not in (1, 3, 4) or a.shape[0] < 1 or a.shape[1] < 1:
        raise ImageError(f"image: expected shape (H, W), (H, W, 1), (H, W, 3) or (H, W, 4), got {np.asarray(img).shape}")
    return a


def save_image(path: str | os.PathLike, img: np.ndarray, exposure: float = 1.0) -> None:
    """Write ``img`` (H, W[, C]) linear float to ``path``: ``.png`` (tone-mapped 8-bit sRGB, see
    :func:`to_uint8`) or ``.exr`` (float32, channels R, G, B[, A] or Y; no tone mapping)."""
    path = str(path)
    a = _check(img)
    ext = os.path.splitext(path)[1].lower()
    d = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(d):
        raise ImageError(f"{path}: cannot write image (directory {d} does not exist)")
    if ext == ".png" or ext in (".jpg", ".jpeg"):
        import imageio.v3 as iio

        u8 = to_uint8(a, exposure)
        if u8.shape[2] == 1:
            u8 = u8[..., 0]
        try:
            with atomic_path(path, "image") as tmp:
                iio.imwrite(tmp, u8)
        except OSError as e:
            raise ImageError(f"{path}: cannot write image ({e.strerror or e})") from None
    elif ext == ".exr":
        import OpenEXR

        a = np.nan_to_num(a.astype(np.float32), nan=0.0)
        names = {1: "Y", 3: "RGB", 4: "RGBA"}[a.shape[2]]
        ch = {c: np.ascontiguousarray(a[..., i]) for i, c in enumerate(names)}
        header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
        try:
            with atomic_path(path, "image") as tmp, OpenEXR.File(header, ch) as f:
                f.write(tmp)
        except Exception as e:
            raise ImageError(f"{path}: cannot write image ({e})") from None
    else:
        raise ImageError(f"{path}: expected a .png or .exr file name, got extension {ext or '(none)'!r}")


def load_image(path: str | os.PathLike) -> np.ndarray:
    """Read a PNG (-> linear float32 via the inverse sRGB curve) or EXR (float32) as (H, W, 3)."""
    path = str(path)
    ext = os.path.splitext(path)[1].lower()
    if not os.path.isfile(path):
        raise ImageError(f"{path}: no such file")
    if ext == ".exr":
        import OpenEXR

        try:
            with OpenEXR.File(path, separate_channels=True) as f:
                ch = {k: np.asarray(v.pixels, np.float32) for k, v in f.channels().items()}
        except Exception as e:
            raise ImageError(f"{path}: unreadable OpenEXR ({e})") from None
        if all(c in ch for c in "RGB"):
            return np.stack([ch[c] for c in "RGB"], axis=-1)
        if "Y" in ch:
            return np.repeat(ch["Y"][..., None], 3, axis=-1)
        raise ImageError(f"{path}: expected channels R, G, B or Y, got {sorted(ch)[:6]}")
    import imageio.v3 as iio

    try:
        u = iio.imread(path)
    except Exception as e:
        raise ImageError(f"{path}: unreadable image ({e})") from None
    x = np.asarray(u)
    if x.ndim == 2:
        x = np.repeat(x[..., None], 3, axis=-1)
    return srgb8_to_linear(x[..., :3])
