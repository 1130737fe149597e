"""The wire format: one RGBZ ray tree per frame as versioned, checksummed bytes (paper §3.2, docs/conventions.md §6).

>>> from specwarp.wire import encode, decode, inspect
>>> data = encode(tree)                      # doctest: +SKIP  (log depth, zstd)
>>> tree2 = decode(data, max_pixels=1920 * 1080)  # doctest: +SKIP  (validated RayTree)
>>> inspect(data).size_report()              # doctest: +SKIP  (sizes vs the paper's formula)

Layout, depth mappings, limits and measurements: ``docs/wire.md``. The codec's modules:
:mod:`~specwarp.wire.format` (ids, limits, byte layouts, :class:`FrameInfo`), :mod:`~specwarp.wire.bits`
(bit packing, filters, octahedral normals), :mod:`~specwarp.wire.compression`,
:mod:`~specwarp.wire.header` (parse + validate; :func:`inspect`), :mod:`~specwarp.wire.encoder`,
:mod:`~specwarp.wire.decoder`; the depth mappings :mod:`specwarp.wire.depth`.
"""
from __future__ import annotations

from . import depth
from .decoder import decode
from .encoder import choose_tone_scale, composite_bound, encode
from .format import (
    COMPRESSIONS,
    DEFAULT_MAX_BYTES,
    DEFAULT_MAX_NODES,
    DEFAULT_MAX_PIXELS,
    HARD_MAX_BYTES,
    HARD_MAX_PIXELS,
    MAGIC,
    VERSION,
    FrameInfo,
    PlaneInfo,
    paper_formula_bits,
)
from .header import frame_length, inspect
from .depth import MAPPINGS as DEPTH_MAPPINGS
from . import errors
from .errors import *  # noqa: F403  (WireError and its subclasses, errors.__all__)

__all__ = [
    "encode",
    "decode",
    "inspect",
    "frame_length",
    "FrameInfo",
    "PlaneInfo",
    "paper_formula_bits",
    "choose_tone_scale",
    "composite_bound",
    "depth",
    "DEPTH_MAPPINGS",
    "COMPRESSIONS",
    "MAGIC",
    "VERSION",
    "DEFAULT_MAX_PIXELS",
    "DEFAULT_MAX_BYTES",
    "DEFAULT_MAX_NODES",
    "HARD_MAX_PIXELS",
    "HARD_MAX_BYTES",
    *errors.__all__,
]
