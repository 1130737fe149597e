"""Per-plane compression of the wire format (ids in :mod:`specwarp.wire.format`) and the decoder's
bounded decompression: exactly ``raw_len`` bytes come out, never more is allocated."""
from __future__ import annotations

import lzma
import zlib

from .errors import CorruptPlane, WireError
from .format import C_LZMA, C_NONE, C_ZLIB, C_ZSTD


def compress_plane(raw: bytes, c: int, level: int) -> bytes:
    if c == C_NONE:
        return raw
    if c == C_ZSTD:
        import zstandard

        return zstandard.ZstdCompressor(level=level, write_content_size=True, write_checksum=False).compress(raw)
    if c == C_ZLIB:
        return zlib.compress(raw, level)
    if c == C_LZMA:
        return lzma.compress(raw, format=lzma.FORMAT_XZ, check=lzma.CHECK_NONE, preset=level)
    raise WireError(f"compress: unknown compression id {c}")


def decompress_plane(stored: memoryview, c: int, raw_len: int, name: str) -> bytes:
    """Bounded decompression to exactly ``raw_len`` bytes (never more is allocated)."""
    if c == C_NONE:
        return bytes(stored)
    try:
        if c == C_ZSTD:
            import zstandard

            try:
                size = zstandard.frame_content_size(stored)
            except zstandard.ZstdError as e:
                raise CorruptPlane(f"plane {name}: not a zstd frame ({e})") from None
            if size != raw_len:
                raise CorruptPlane(f"plane {name}: zstd content size: expected {raw_len}, got {size}")
            out = zstandard.ZstdDecompressor(max_window_size=1 << 27).decompress(
                stored, max_output_size=raw_len, allow_extra_data=False
            )
        elif c == C_ZLIB:
            d = zlib.decompressobj()
            out = d.decompress(stored, raw_len + 1)
            if not d.eof or d.unused_data or d.unconsumed_tail:
                raise CorruptPlane(f"plane {name}: zlib stream does not end after {raw_len} bytes")
        elif c == C_LZMA:
            d = lzma.LZMADecompressor(format=lzma.FORMAT_XZ, memlimit=256 << 20)
            out = d.decompress(stored, raw_len + 1)
            if not d.eof or d.unused_data:
                raise CorruptPlane(f"plane {name}: xz stream does not end after {raw_len} bytes")
        else:  # pragma: no cover - ids are checked in the header
            raise CorruptPlane(f"plane {name}: compression id {c} unknown")
    except WireError:
        raise
    except (zlib.error, lzma.LZMAError, MemoryError, ValueError, EOFError) as e:
        raise CorruptPlane(f"plane {name}: cannot decompress ({type(e).__name__}: {e})") from None
    except Exception as e:  # zstandard.ZstdError and anything else from the C libraries
        raise CorruptPlane(f"plane {name}: cannot decompress ({type(e).__name__}: {e})") from None
    if len(out) != raw_len:
        raise CorruptPlane(f"plane {name}: decompressed size: expected {raw_len} bytes, got {len(out)}")
    return out
