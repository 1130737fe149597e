"""The renderer's ground truth of the applications, and their comparison with it.

* stereo / multi-view: the server's render of each eye camera;
* depth of field: the mean of renders at the lens-sample pinholes (the same sheared cameras the
  warps use, so that the comparison measures the warp alone; a reference with many more lens
  samples measures the lens-sampling error of S on top);
* motion blur: the mean of renders at the sampled times of the camera path.

The "specular pixels" of an exposure are the union over its sample cameras of the ground-truth
trees' root-has-R-or-T masks (:meth:`~specwarp.raytree.RayTree.root_specular_mask`).
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from ..camera import Camera


@dataclass
class GroundTruth:
    """Mean of the renders of S cameras.

    Attributes:
        image: (H, W, 3) float32 linear RGB, the mean composite.
        specular: (H, W) bool, union of the renders' root specular masks.
        cameras: the cameras rendered.
        seconds: render wall time.
    """

    image: np.ndarray
    specular: np.ndarray
    cameras: list[Camera]
    seconds: float


def render_exposure(scene, cameras: Sequence[Camera], *, depth: int = 1, on_sample=None) -> GroundTruth:
    """Render every camera with the server (:func:`specwarp.roundtrip.render`) and average the composites."""
    from ..roundtrip import render

    t0 = time.perf_counter()
    acc = None
    spec = None
    for cam in cameras:
        r = render(scene, cam, depth=depth)
        img = np.asarray(r.composite, dtype=np.float64)
        acc = img if acc is None else acc + img
        m = r.tree.root_specular_mask()
        spec = m if spec is None else (spec | m)
        if on_sample is not None:
            on_sample()
    return GroundTruth((acc / len(cameras)).astype(np.float32), spec, list(cameras), time.perf_counter() - t0)


def compare(ref: np.ndarray, img: np.ndarray, specular: np.ndarray) -> dict[str, float | None]:
    """PSNR (dB, display images, :mod:`specwarp.metrics` convention) over the whole
    image and over the specular pixels: ``{"psnr": ..., "psnr_specular": ...}``
    (:func:`specwarp.roundtrip.psnr_pair`)."""
    from ..roundtrip import psnr_pair

    whole, spec = psnr_pair(ref, img, specular)
    return {"psnr": whole, "psnr_specular": spec}
