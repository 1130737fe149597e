"""NumPy references of the client (float64, plain array code, no Dr.Jit), one module per stage of
:mod:`specwarp.client`: ``decode`` (stages 1, 3), ``normals`` (2), ``diffuse_flow`` (4, with
``taps``), ``specular_flow`` (5: the objective Δ), ``holes`` (6), ``composite`` (7). Each is the twin
its tests (tests/client/test_reference.py) compare the Dr.Jit stage against, with a stated
tolerance. ``study``: what the wire's quantisation does downstream (``benchmarks/bench_wire.py``).
"""
from __future__ import annotations

from .study import angle_deg, positions, psnr, raw_normals, reference_normals, study_motion

__all__ = ["angle_deg", "positions", "psnr", "raw_normals", "reference_normals", "study_motion"]
