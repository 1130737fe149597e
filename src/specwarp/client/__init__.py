"""specwarp client: warp an RGBZ ray tree to a new camera (paper §3.3–3.5, docs/conventions.md §4).

Public API: :class:`Warper` (one per image size and backend), :meth:`Warper.prepare` ->
:class:`Prepared` (a decoded tree, reusable for many cameras), :meth:`Warper.warp` ->
:class:`WarpResult`, :meth:`Warper.warp_many` -> :class:`BatchResult`, and the module-level
:func:`warp`. One module per paper stage (``decode``, ``normals``, ``diffuse_flow``,
``specular_flow`` + ``specular_solve``, ``holes``, ``composite``), each with its NumPy twin in
``reference``; the schedule in ``pipeline`` (single) and ``batch``; the data types in ``types``;
the Dr.Jit building blocks in ``kernels`` and ``taps``.
"""
from __future__ import annotations

from ..errors import WarpError
from .types import BatchResult, Prepared, WarpResult
from .warper import METHODS, SOLVERS, Warper, warp

__all__ = ["Warper", "Prepared", "WarpResult", "BatchResult", "warp", "WarpError", "METHODS", "SOLVERS"]
