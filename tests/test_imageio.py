"""specwarp.imageio: PNG = clip + sRGB + 8 bit; EXR = lossless float32; clear errors."""
from __future__ import annotations

import numpy as np
import pytest

from specwarp.imageio import ImageError, load_image, save_image, srgb_encode, to_uint8


def test_srgb_curve_known_values():
    np.testing.assert_allclose(srgb_encode(np.array([0.0, 0.0031308, 0.18, 1.0, 2.0])), [0.0, 0.04045, 0.46136, 1.0, 1.0], atol=2e-5)
    assert to_uint8(np.array([[np.nan, np.inf, -1.0]])).tolist() == [[0, 255, 0]]


def test_png_and_exr_round_trip(tmp_path):
    rng = np.random.default_rng(0)
    img = rng.uniform(0, 1.5, (7, 11, 3)).astype(np.float32)
    save_image(tmp_path / "a.exr", img)
    np.testing.assert_array_equal(load_image(tmp_path / "a.exr"), img)
    save_image(tmp_path / "a.png", img)
    back = load_image(tmp_path / "a.png")
    assert (np.abs(back - img.clip(0, 1)) <= 0.004 + 0.02 * img.clip(0, 1)).all()  # 8-bit sRGB quantisation


def test_errors_name_the_problem(tmp_path):
    with pytest.raises(ImageError, match="expected shape"):
        save_image(tmp_path / "a.png", np.zeros((3, 3, 2)))
    with pytest.raises(ImageError, match="extension"):
        save_image(tmp_path / "a.tif", np.zeros((3, 3, 3)))
    with pytest.raises(ImageError, match="does not exist"):
        save_image(tmp_path / "no" / "a.png", np.zeros((3, 3, 3)))
