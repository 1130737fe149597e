"""Typed errors of the wire format. Every one is a :class:`specwarp.errors.WireError` (a ``ValueError``).

The decoder raises exactly these (never ``struct.error``, ``MemoryError``, ``zstd.ZstdError``, ...);
each message names the field: ``"<field>: expected ..., got ..."``.
"""
from __future__ import annotations

from ..errors import WireError

__all__ = [
    "WireError",
    "TruncatedFrame",
    "BadMagic",
    "UnsupportedVersion",
    "ChecksumMismatch",
    "FrameTooLarge",
    "CorruptHeader",
    "BadCamera",
    "CorruptPlane",
    "InconsistentTree",
]


class TruncatedFrame(WireError):
    """The frame ends before the header or a plane it declares."""


class BadMagic(WireError):
    """The first four bytes are not ``SWRT`` (not a specwarp frame)."""


class UnsupportedVersion(WireError):
    """The frame's format version (or a flag it sets) is unknown to this decoder."""


class ChecksumMismatch(WireError):
    """The CRC32 of the header or of a plane's stored bytes does not match."""


class FrameTooLarge(WireError):
    """The declared image, node count or decoded size exceeds the decoder's limits."""


class CorruptHeader(WireError):
    """A header field is out of range or inconsistent with another (sizes, node list, planes, table)."""


class BadCamera(CorruptHeader):
    """The camera in the header is not finite or not a rigid transform."""


class CorruptPlane(WireError):
    """A plane's payload does not decompress to its declared size or holds illegal codes."""


class InconsistentTree(WireError):
    """The decoded planes do not form a valid ray tree (child valid where its parent is not, ...)."""
