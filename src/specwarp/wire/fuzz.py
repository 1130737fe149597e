"""Hostile frames for testing decoders: random mutations of valid frames, with checksums repaired so
that the mutations reach past the CRC checks into the header, plane and tree validation.

Used by ``tests/wire/test_fuzz.py`` (a few thousand cases) and ``benchmarks/fuzz_wire.py`` (many
more); the streaming layer can use :func:`mutate` to emulate a corrupting link.
"""
from __future__ import annotations

import lzma
import struct
import zlib

import numpy as np

from .decoder import decode
from .format import C_LZMA, C_ZLIB, C_ZSTD, HARD_MAX_BYTES, HARD_MAX_PIXELS, MAGIC
from .format import PLANE as _PLANE
from .format import PREAMBLE as _PRE
from .header import inspect
_EXTREMES_F64 = [float("nan"), float("inf"), -float("inf"), 0.0, -1.0, 1e300, -1e300, 5e-324]
_EXTREMES_U32 = [0, 1, 0xFFFFFFFF, 0x7FFFFFFF, 0x10000, 0x10001, 65535]

STRATEGIES = (
    "flip", "truncate", "append", "garbage", "header_bytes", "header_field", "plane_bytes",
    "descriptor", "bomb", "splice",
)


def plane_table(frame: bytes) -> list[tuple[int, int, int]] | None:
    """[(descriptor offset in frame, payload offset, stored_len)] parsed leniently, or None."""
    try:
        info = inspect(frame, max_pixels=HARD_MAX_PIXELS, max_bytes=HARD_MAX_BYTES, max_nodes=255)
    except Exception:
        return None
    hdr_end = info.header_bytes
    first = hdr_end - _PLANE.size * len(info.planes)
    return [(first + i * _PLANE.size, p.offset, p.stored_len) for i, p in enumerate(info.planes)]


def fix_checksums(frame: bytes | bytearray, planes: list[tuple[int, int, int]] | None = None) -> bytes:
    """Recompute the plane CRCs (for the given plane table) and the header CRC."""
    b = bytearray(frame)
    if len(b) < _PRE.size:
        return bytes(b)
    hdr_len = struct.unpack_from("<I", b, 8)[0]
    if planes:
        for dpos, off, n in planes:
            if dpos + _PLANE.size <= len(b) and off + n <= len(b):
                struct.pack_into("<I", b, dpos + 40, zlib.crc32(b[off : off + n]))
    if _PRE.size + hdr_len <= len(b):
        struct.pack_into("<I", b, 12, zlib.crc32(b[_PRE.size : _PRE.size + hdr_len]))
    return bytes(b)


def _set_stored(b: bytearray, planes, i: int, payload: bytes, raw_len: int | None = None) -> bytes:
    """Replace plane i's payload (descriptor's stored_len, raw_len optionally), then fix checksums."""
    dpos, off, n = planes[i]
    out = b[:off] + payload + b[off + n :]
    struct.pack_into("<Q", out, dpos + 32, len(payload))
    if raw_len is not None:
        struct.pack_into("<Q", out, dpos + 24, raw_len)
    new = []
    delta = len(payload) - n
    for j, (dp, o, m) in enumerate(planes):
        if j == i:
            new.append((dp, o, len(payload)))
        elif o > off:
            new.append((dp, o + delta, m))
        else:
            new.append((dp, o, m))
    return fix_checksums(out, new)


def mutate(frame: bytes, rng: np.random.Generator, strategy: str | None = None) -> tuple[str, bytes]:
    """One hostile variant of a valid ``frame``: (strategy name, bytes)."""
    s = strategy or STRATEGIES[int(rng.integers(len(STRATEGIES)))]
    b = bytearray(frame)
    n = len(b)
    planes = plane_table(frame)
    hdr_len = struct.unpack_from("<I", b, 8)[0]
    hdr_end = _PRE.size + hdr_len
    if s == "flip":
        for _ in range(int(rng.integers(1, 17))):
            i = int(rng.integers(n))
            b[i] ^= 1 << int(rng.integers(8))
        return s, bytes(b)
    if s == "truncate":
        return s, bytes(b[: int(rng.integers(0, n))])
    if s == "append":
        return s, bytes(b) + rng.bytes(int(rng.integers(1, 64)))
    if s == "garbage":
        g = rng.bytes(int(rng.integers(0, 2048)))
        return s, (MAGIC + g if rng.random() < 0.5 else g)
    if s == "header_bytes":
        for _ in range(int(rng.integers(1, 9))):
            i = int(rng.integers(_PRE.size, hdr_end))
            b[i] = int(rng.integers(256))
        if rng.random() < 0.3:  # also the preamble's version/flags/header_len
            i = int(rng.integers(4, 12))
            b[i] = int(rng.integers(256))
        return s, fix_checksums(b, planes)
    if s == "header_field":
        pos = _PRE.size + 8 * int(rng.integers(0, (hdr_len - 8) // 8))
        if rng.random() < 0.5:
            struct.pack_into("<d", b, pos, _EXTREMES_F64[int(rng.integers(len(_EXTREMES_F64)))])
        else:
            struct.pack_into("<I", b, pos + 4 * int(rng.integers(2)), _EXTREMES_U32[int(rng.integers(len(_EXTREMES_U32)))])
        return s, fix_checksums(b, planes)
    if s == "plane_bytes" and planes:
        i = int(rng.integers(len(planes)))
        dpos, off, m = planes[i]
        if m:
            for _ in range(int(rng.integers(1, 9))):
                j = off + int(rng.integers(m))
                b[j] = int(rng.integers(256))
        return s, fix_checksums(b, planes)
    if s == "descriptor" and planes:
        i = int(rng.integers(len(planes)))
        dpos = planes[i][0]
        f = int(rng.integers(8))
        b[dpos + f] = int(rng.integers(256)) if rng.random() < 0.5 else (b[dpos + f] + 1) % 256
        return s, fix_checksums(b, planes)
    if s == "bomb" and planes:
        i = int(rng.integers(len(planes)))
        dpos, off, m = planes[i]
        raw_len = struct.unpack_from("<Q", b, dpos + 24)[0]
        big = b"\0" * (raw_len * 64 + 4096)
        kind = int(rng.integers(4))
        if kind == 0:  # zstd without a content size
            import zstandard

            payload, comp = zstandard.ZstdCompressor(level=1, write_content_size=False).compress(big), C_ZSTD
        elif kind == 1:  # zstd claiming the right size but holding more
            import zstandard

            payload, comp = zstandard.ZstdCompressor(level=1).compress(big), C_ZSTD
        elif kind == 2:
            payload, comp = zlib.compress(big, 9), C_ZLIB
        else:
            payload, comp = lzma.compress(big, preset=0), C_LZMA
        b[dpos + 4] = comp
        return s, _set_stored(b, planes, i, payload)
    if s == "splice" and planes and len(planes) > 1:  # another plane's payload in place of one
        i, j = (int(x) for x in rng.choice(len(planes), 2, replace=False))
        _, oj, mj = planes[j]
        return s, _set_stored(b, planes, i, bytes(b[oj : oj + mj]))
    return "flip", mutate(frame, rng, "flip")[1]


def run(frames: list[bytes], n: int, seed: int = 0, decode_kw: dict | None = None):
    """Decode ``n`` mutations of ``frames`` (round robin). Returns ``(outcomes, crashes, worst_s,
    strategies)``: a Counter of error class names (and ``accepted``), a list of ``(strategy, repr)``
    for every exception that is not a :class:`WireError` (a crash), the slowest decode in seconds
    and a Counter of the strategies used. Accepted trees are re-validated."""
    import time
    from collections import Counter

    from ..errors import WireError

    rng = np.random.default_rng(seed)
    outcomes, strategies, crashes, worst = Counter(), Counter(), [], 0.0
    for i in range(n):
        s, g = mutate(frames[i % len(frames)], rng)
        strategies[s] += 1
        t0 = time.perf_counter()
        try:
            t = decode(g, **(decode_kw or {}))
            t.validate()
            for node in t.nodes.values():
                if not (np.isfinite(node.rgb).all() and not np.isnan(node.z).any()):
                    raise AssertionError("accepted tree holds NaN/Inf radiance or NaN depth")
        except WireError as e:
            outcomes[type(e).__name__] += 1
        except Exception as e:  # noqa: BLE001 - a crash is what we look for
            crashes.append((s, repr(e)))
        else:
            outcomes["accepted"] += 1
        worst = max(worst, time.perf_counter() - t0)
    return outcomes, crashes, worst, strategies
