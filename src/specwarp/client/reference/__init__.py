"""NumPy references of the client (float64, plain array code, no Dr.Jit): one module per stage of
:mod:`specwarp.client` (``decode``, ``normals``, ``diffuse_flow``, ``specular_flow``, ``holes``,
``composite``), each the twin its tests compare the Dr.Jit stage against with a stated tolerance,
and ``study``: what the wire's quantisation does downstream (``benchmarks/bench_wire.py``).
"""
from __future__ import annotations

from .study import angle_deg, positions, psnr, raw_normals, reference_normals, study_motion

__all__ = ["angle_deg", "positions", "psnr", "raw_normals", "reference_normals", "study_motion"]
