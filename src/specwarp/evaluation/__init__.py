"""Evaluation of specwarp: scenes × motions × methods against ground truth, figures, and the
``specwarp eval`` / ``demo`` / ``bench`` commands (docs/conventions.md §7).

Below this package (apps and streaming use them too): :mod:`specwarp.metrics` (PSNR, SSIM, ꟻLIP;
one display convention), :mod:`specwarp.poses` (named motions, the trajectory file) and
:mod:`specwarp.roundtrip` (render → encode → decode → warp → score, once).

* :mod:`.figures`: the comparison grid (paper Fig. 7), the convergence plot (Fig. 8), flows, sweeps.
* :mod:`.runner`: render → warp → measure for scenes × motions × methods (used by the commands).
* :mod:`.custom_scenes`: the curved scenes built in code and the error budget's motions.
"""
from __future__ import annotations

from .. import metrics
from ..metrics import all_metrics, flip, psnr, ssim
from ..poses import load_trajectory, make, motions, save_trajectory

__all__ = ["metrics", "motions", "all_metrics", "psnr", "ssim", "flip", "make", "load_trajectory", "save_trajectory"]
