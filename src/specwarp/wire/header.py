"""Preamble and header of a wire frame (:mod:`specwarp.wire.format`): parse and validate, one function
per field group, in the order the bytes come (sizes and limits, camera, node list, material table,
meta, plane descriptors, then the frame as a whole).

Everything is checked *before* anything of the image size is allocated; each failure raises the
:class:`~specwarp.wire.errors.WireError` subclass that names the field.
"""
from __future__ import annotations

import json
import math
import struct
import zlib
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..camera import Camera
from ..errors import CameraError, RayTreeError
from ..materials import KINDS, Material, MaterialTable
from .depth import NAMES as DEPTH_NAMES
from .depth import check_params
from .errors import (
    BadCamera, BadMagic, ChecksumMismatch, CorruptHeader, FrameTooLarge, TruncatedFrame,
    UnsupportedVersion, WireError,
)
from .format import (
    C_NONE, CAMERA_PRECISIONS, COMPRESSION_NAMES, DEFAULT_MAX_BYTES, DEFAULT_MAX_NODES,
    DEFAULT_MAX_PIXELS, DEPTH, DEPTH_KIND_RAY_LENGTH, F_DELTA, F_NONE, F_SHUFFLE, FILTER_NAMES, FIXED,
    HARD_MAX_BYTES, HARD_MAX_NODES, HARD_MAX_PIXELS, KIND_NAMES, MAGIC, MAT, MATERIAL, MAX_ABS,
    MAX_HEADER, MAX_META, NODE, NORMAL, NORMAL_OCT16, PLANE, PREAMBLE, RGB, RGB_LINEAR8, VALID,
    VALID_PACKED, VERSION, FrameInfo, PlaneInfo, check_material, code_path,
)

#: the filters each plane kind may use
_ALLOWED_FILTERS = {RGB: (F_NONE, F_DELTA), DEPTH: tuple(FILTER_NAMES), VALID: (F_NONE,), MATERIAL: (F_NONE,),
                    NORMAL: (F_NONE, F_SHUFFLE)}


class _Reader:
    def __init__(self, buf: memoryview, limit: int):
        self.buf, self.pos, self.limit = buf, 0, limit

    def take(self, n: int, what: str) -> memoryview:
        if self.pos + n > self.limit:
            raise CorruptHeader(f"header {what}: needs {n} bytes at offset {self.pos}, header_len is {self.limit}")
        out = self.buf[self.pos : self.pos + n]
        self.pos += n
        return out

    def unpack(self, st: struct.Struct, what: str) -> tuple:
        return st.unpack(self.take(st.size, what))


@dataclass(frozen=True)
class _Sizes:
    """The fixed header fields (after their checks)."""

    w: int
    h: int
    fov: float
    near: float
    far: float
    cx: float
    cy: float
    cprec: int
    n_nodes: int
    scale: float
    n_mat: int
    n_planes: int
    meta_len: int

    @property
    def pixels(self) -> int:
        return self.w * self.h


# ---------------------------------------------------------------------------------- entry points
def as_view(data: Any) -> memoryview:
    """``data`` as a flat byte memoryview (a :class:`WireError` for anything that is not bytes-like)."""
    if isinstance(data, str) or data is None:
        raise WireError(f"data: expected bytes, bytearray or memoryview, got {type(data).__name__}")
    try:
        mv = memoryview(data)
    except TypeError:
        raise WireError(f"data: expected bytes, bytearray or memoryview, got {type(data).__name__}") from None
    if mv.ndim != 1 or mv.itemsize != 1 or not mv.c_contiguous:
        mv = memoryview(mv.tobytes())
    return mv.cast("B") if mv.format != "B" else mv


def frame_length(data: Any) -> int | None:
    """Total length of the frame starting at ``data[0]`` once its preamble is there (for stream
    parsers), else None. Does not validate more than the preamble (:class:`BadMagic`, ...)."""
    mv = as_view(data)
    if len(mv) < PREAMBLE.size:
        return None
    hdr_len = _check_preamble(mv)
    if len(mv) < PREAMBLE.size + hdr_len:
        return None
    return parse_header(mv, DEFAULT_MAX_PIXELS, DEFAULT_MAX_BYTES, HARD_MAX_NODES, check_length=False).frame_bytes


def inspect(data: Any, *, max_pixels: int | None = None, max_bytes: int | None = None, max_nodes: int | None = None,
            partial: bool = False) -> FrameInfo:
    """Parse and validate the header of a frame (sizes, camera, node list, planes, total length)
    without decoding the planes. Raises the same typed errors as :func:`~specwarp.wire.decode`.

    Args:
        partial: accept a prefix holding at least the preamble and header (header-only peeking,
            e.g. before the payload has arrived); the total length is then not checked."""
    mv = as_view(data)
    return parse_header(
        mv,
        _limit(max_pixels, DEFAULT_MAX_PIXELS, HARD_MAX_PIXELS, "max_pixels"),
        _limit(max_bytes, DEFAULT_MAX_BYTES, HARD_MAX_BYTES, "max_bytes"),
        _limit(max_nodes, DEFAULT_MAX_NODES, HARD_MAX_NODES, "max_nodes"),
        check_length=not partial,
    )


def _limit(v: Any, default: int, hard: int, name: str) -> int:
    if v is None:
        return default
    if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v <= 0:
        raise WireError(f"{name}: expected a positive integer, got {v!r}")
    return min(int(v), hard)


def parse_header(mv: memoryview, max_pixels: int, max_bytes: int, max_nodes: int, check_length: bool = True) -> FrameInfo:
    """The validated header of the frame ``mv`` (limits already resolved, see :func:`inspect`)."""
    hdr_len, r = _header_reader(mv)
    s = _parse_sizes(r, max_pixels, max_nodes)
    camera = _parse_camera(r, s)
    paths, internal = _parse_nodes(r, s.n_nodes)
    materials = _parse_materials(r, s.n_mat)
    meta = _parse_meta(r, s.meta_len)
    planes, offset = _parse_planes(r, s, paths, internal, materials.bits, PREAMBLE.size + hdr_len)
    if r.pos != hdr_len:
        raise CorruptHeader(f"header_len: {hdr_len} bytes declared, {r.pos} parsed")
    _check_plane_set(paths, internal, planes)
    _check_frame_size(mv, s, planes, offset, max_bytes, check_length)
    return FrameInfo(VERSION, s.w, s.h, camera, s.cprec, float(s.scale), paths, materials, meta, planes,
                     hdr_len + PREAMBLE.size, offset)


# ---------------------------------------------------------------------------------- preamble, sizes
def _check_preamble(mv: memoryview) -> int:
    if len(mv) < PREAMBLE.size:
        raise TruncatedFrame(f"preamble: expected {PREAMBLE.size} bytes, got {len(mv)}")
    magic, ver, flags, hdr_len, _ = PREAMBLE.unpack(mv[: PREAMBLE.size])
    if magic != MAGIC:
        raise BadMagic(f"magic: expected {MAGIC!r} (a specwarp wire frame), got {bytes(magic)!r}")
    if ver != VERSION:
        raise UnsupportedVersion(f"version: expected {VERSION}, got {ver}")
    if flags != 0:
        raise UnsupportedVersion(f"flags: expected 0 in version {VERSION}, got {flags:#06x}")
    if hdr_len > MAX_HEADER:
        raise FrameTooLarge(f"header_len: at most {MAX_HEADER} bytes, got {hdr_len}")
    if hdr_len < FIXED.size:
        raise CorruptHeader(f"header_len: at least {FIXED.size} bytes, got {hdr_len}")
    return hdr_len


def _header_reader(mv: memoryview) -> tuple[int, _Reader]:
    """The preamble's checks, the header's presence and CRC: ``(header_len, reader over the header)``."""
    hdr_len = _check_preamble(mv)
    if len(mv) < PREAMBLE.size + hdr_len:
        raise TruncatedFrame(f"header: declares {hdr_len} bytes, frame has {len(mv) - PREAMBLE.size} after the preamble")
    crc = PREAMBLE.unpack(mv[: PREAMBLE.size])[4]
    hb = mv[PREAMBLE.size : PREAMBLE.size + hdr_len]
    if zlib.crc32(hb) != crc:
        raise ChecksumMismatch(f"header_crc: expected {crc:#010x}, got {zlib.crc32(hb):#010x}")
    return hdr_len, _Reader(hb, hdr_len)


def _parse_sizes(r: _Reader, max_pixels: int, max_nodes: int) -> _Sizes:
    """The fixed fields: sizes and limits (before anything of the image size exists)."""
    (w, h, fov, near, far, cx, cy, cprec, dkind, n_nodes, scale, n_mat, n_planes, meta_len) = r.unpack(FIXED, "sizes")
    if not (1 <= w <= 65536 and 1 <= h <= 65536):
        raise CorruptHeader(f"width/height: expected 1..65536 each, got {w}x{h}")
    P = w * h
    if P > max_pixels:
        raise FrameTooLarge(f"width/height: {w}x{h} = {P} pixels exceeds the limit of {max_pixels}")
    if not 1 <= n_nodes <= max_nodes:
        raise FrameTooLarge(f"n_nodes: expected 1..{max_nodes}, got {n_nodes}")
    if dkind != DEPTH_KIND_RAY_LENGTH:
        raise CorruptHeader(f"depth_kind: expected {DEPTH_KIND_RAY_LENGTH} (ray length), got {dkind}")
    if cprec not in CAMERA_PRECISIONS:
        raise CorruptHeader(f"camera_precision: expected 64, 32 or 16, got {cprec}")
    if not (math.isfinite(scale) and 1e-30 <= scale <= 1e30):
        raise CorruptHeader(f"tone_scale: expected a finite value in [1e-30, 1e30], got {scale}")
    if not 1 <= n_mat <= 256:
        raise CorruptHeader(f"n_materials: expected 1..256, got {n_mat}")
    if meta_len > MAX_META:
        raise CorruptHeader(f"meta_len: at most {MAX_META}, got {meta_len}")
    return _Sizes(w, h, fov, near, far, cx, cy, cprec, n_nodes, scale, n_mat, n_planes, meta_len)


# ---------------------------------------------------------------------------------- camera, nodes
def _parse_camera(r: _Reader, s: _Sizes) -> Camera:
    fmt = CAMERA_PRECISIONS[s.cprec]
    vm = np.array(struct.unpack(fmt, r.take(struct.calcsize(fmt), "view_matrix")), np.float64)
    cam_vals = np.array([s.fov, s.near, s.far, s.cx, s.cy, *vm])
    if not np.all(np.isfinite(cam_vals)):
        raise BadCamera(f"camera: expected finite fov/near/far/principal point/view matrix, got {cam_vals.tolist()}")
    if np.abs(cam_vals).max() > MAX_ABS:
        raise BadCamera(f"camera: expected values of magnitude <= {MAX_ABS:g}")
    m4 = np.eye(4)
    m4[:3] = vm.reshape(3, 4)
    if s.cprec < 64:  # re-orthonormalise the rotation (nearest rotation: polar decomposition)
        try:
            u, _, vt = np.linalg.svd(m4[:3, :3])
        except np.linalg.LinAlgError:
            raise BadCamera("camera view_matrix: rotation is not decomposable") from None
        rot = u @ vt
        if np.linalg.det(rot) > 0 and np.abs(rot - m4[:3, :3]).max() < 5e-3:
            m4[:3, :3] = rot
    try:
        return Camera(s.w, s.h, s.fov, m4, s.near, s.far, (s.cx, s.cy))
    except CameraError as e:
        raise BadCamera(f"camera: {e}") from None


def _parse_nodes(r: _Reader, n_nodes: int) -> tuple[list[str], set[str]]:
    """The node list: ``(paths in header order, the internal nodes)``."""
    paths: list[str] = []
    for i in range(n_nodes):
        ln, bits = r.unpack(NODE, f"node {i}")
        if ln > 8 or bits >= (1 << ln):
            raise CorruptHeader(f"node {i}: expected a path of at most 8 events, got length {ln} bits {bits:#x}")
        paths.append(code_path(ln, bits))
    if len(set(paths)) != len(paths):
        raise CorruptHeader(f"nodes: duplicate node paths in {paths}")
    if "D" not in paths:
        raise CorruptHeader(f"nodes: the root node D is required, got {paths}")
    for p in paths:
        par = None if p == "D" else ("D" if len(p) == 1 else p[:-1])
        if par is not None and par not in paths:
            raise CorruptHeader(f"nodes: node {p} has no parent {par}")
    internal = {p for p in paths if any((("" if p == "D" else p) + e) in paths for e in "RT")}
    return paths, internal


# ---------------------------------------------------------------------------------- materials, meta
def _parse_material(r: _Reader, i: int) -> Material:
    f = r.unpack(MAT, f"material {i}")
    kind, flags, eta = f[0], f[1], f[2]
    if kind >= len(KINDS) or flags > 1:
        raise CorruptHeader(f"material {i}: kind/flags: expected kind < {len(KINDS)} and flags <= 1, got {kind}, {flags}")
    name_b = bytes(r.take(f[-1], f"material {i} name"))
    try:
        name = name_b.decode("utf-8")
    except UnicodeDecodeError:
        raise CorruptHeader(f"material {i} name: expected UTF-8") from None
    vals = np.array(f[2:-1], np.float64)
    if not np.all(np.isfinite(vals)):
        raise CorruptHeader(f"material {i}: expected finite numbers, got {vals.tolist()}")
    cond = flags == 1
    try:
        m = Material(KINDS[kind], eta, f[3:6] if cond else None, f[6:9] if cond else None, f[9:12], f[12:15], name)
    except RayTreeError as e:
        raise CorruptHeader(f"material {i}: {e}") from None
    check_material(m, f"material {i}")
    return m


def _parse_materials(r: _Reader, n_mat: int) -> MaterialTable:
    mats = [_parse_material(r, i) for i in range(n_mat)]
    try:
        return MaterialTable(tuple(mats))
    except RayTreeError as e:
        raise CorruptHeader(f"material table: {e}") from None


def _parse_meta(r: _Reader, meta_len: int) -> dict:
    meta_b = bytes(r.take(meta_len, "meta"))
    meta: dict = {}
    if meta_len:
        try:
            meta = json.loads(meta_b.decode("utf-8"))
        except (UnicodeDecodeError, ValueError, RecursionError) as e:
            raise CorruptHeader(f"meta: expected UTF-8 JSON ({type(e).__name__})") from None
        if not isinstance(meta, dict):
            raise CorruptHeader(f"meta: expected a JSON object, got {type(meta).__name__}")
    return meta


# ---------------------------------------------------------------------------------- plane descriptors
def _parse_planes(r: _Reader, s: _Sizes, paths: list[str], internal: set[str], k: int,
                  offset: int) -> tuple[list[PlaneInfo], int]:
    """The plane descriptors, payload offsets from ``offset`` on: ``(planes, end of the last payload)``."""
    P = s.pixels
    expected_len = {RGB: 3 * P, DEPTH: 2 * P, VALID: (P + 7) // 8, MATERIAL: (P * k + 7) // 8, NORMAL: 4 * P}
    planes: list[PlaneInfo] = []
    seen: set[tuple[int, int]] = set()
    for i in range(s.n_planes):
        kind, ni, enc, filt, comp, lvl, r0, r1, p0, p1, raw_len, stored_len, pcrc, r2 = r.unpack(PLANE, f"plane {i}")
        where = f"plane {i}"
        if kind not in KIND_NAMES:
            raise CorruptHeader(f"{where} kind: expected 0..4, got {kind}")
        if ni >= s.n_nodes:
            raise CorruptHeader(f"{where} node: expected < {s.n_nodes}, got {ni}")
        path = paths[ni]
        where = f"plane {i} ({path}.{KIND_NAMES[kind]})"
        if (kind, ni) in seen:
            raise CorruptHeader(f"{where}: duplicate plane")
        seen.add((kind, ni))
        if r0 or r1 or r2:
            raise CorruptHeader(f"{where} reserved: expected 0")
        if comp not in COMPRESSION_NAMES:
            raise CorruptHeader(f"{where} compression: expected 0..3, got {comp}")
        if filt not in _ALLOWED_FILTERS[kind]:
            raise CorruptHeader(f"{where} filter: expected one of {_ALLOWED_FILTERS[kind]}, got {filt}")
        _check_encoding(where, kind, enc, p0, p1, path in internal, k, s.n_mat)
        _check_lengths(where, comp, raw_len, stored_len, expected_len[kind], s)
        planes.append(PlaneInfo(kind, ni, enc, filt, comp, lvl, p0, p1, raw_len, stored_len, pcrc, offset, path))
        offset += stored_len
    return planes, offset


def _check_encoding(where: str, kind: int, enc: int, p0: float, p1: float, internal: bool, k: int, n_mat: int) -> None:
    """A descriptor's encoding id and parameters (p0, p1) against its plane kind."""
    if kind == RGB and enc != RGB_LINEAR8:
        raise CorruptHeader(f"{where} encoding: expected {RGB_LINEAR8} (linear 8 bit), got {enc}")
    if kind == DEPTH:
        if enc not in DEPTH_NAMES:
            raise CorruptHeader(f"{where} encoding: expected a depth mapping id 0..3, got {enc}")
        bad = check_params(enc, p0, p1)
        if bad:
            raise CorruptHeader(f"{where} near/far: {bad}")
    elif p0 != 0.0 or p1 != 0.0:
        raise CorruptHeader(f"{where} p0/p1: expected 0, got ({p0}, {p1})")
    if kind == VALID and enc != VALID_PACKED:
        raise CorruptHeader(f"{where} encoding: expected {VALID_PACKED} (bit-packed), got {enc}")
    if kind == MATERIAL and enc != k:
        raise CorruptHeader(f"{where} encoding: expected {k} bits for {n_mat} materials, got {enc}")
    if kind == NORMAL and (enc != NORMAL_OCT16 or not internal):
        raise CorruptHeader(f"{where}: expected encoding {NORMAL_OCT16} (octahedral 2x16) on an internal node, got {enc}")


def _check_lengths(where: str, comp: int, raw_len: int, stored_len: int, expected: int, s: _Sizes) -> None:
    if raw_len != expected:
        raise CorruptHeader(f"{where} raw_len: expected {expected} for {s.w}x{s.h}, got {raw_len}")
    bound = raw_len if comp == C_NONE else raw_len + raw_len // 64 + 1024
    if stored_len > bound or (comp == C_NONE and stored_len != raw_len):
        raise CorruptHeader(f"{where} stored_len: expected {'==' if comp == C_NONE else '<='} {bound}, got {stored_len}")


# ---------------------------------------------------------------------------------- the frame as a whole
def _check_plane_set(paths: list[str], internal: set[str], planes: list[PlaneInfo]) -> None:
    """Every node has its rgb, depth and valid planes; the root and every internal node a material plane."""
    seen = {(pl.kind, pl.node) for pl in planes}
    for ni, p in enumerate(paths):
        for kind in (RGB, DEPTH, VALID):
            if (kind, ni) not in seen:
                raise CorruptHeader(f"planes: node {p} has no {KIND_NAMES[kind]} plane")
        if (p in internal or p == "D") and (MATERIAL, ni) not in seen:
            raise CorruptHeader(f"planes: internal node {p} has no material plane")


def _check_frame_size(mv: memoryview, s: _Sizes, planes: list[PlaneInfo], offset: int, max_bytes: int,
                      check_length: bool) -> None:
    """The decoded tree's memory against ``max_bytes``; the frame's length (unless a prefix is peeked at)."""
    n_mplanes = sum(1 for pl in planes if pl.kind == MATERIAL)
    n_nplanes = sum(1 for pl in planes if pl.kind == NORMAL)
    decoded = s.pixels * (17 * s.n_nodes + 4 * n_mplanes + 12 * n_nplanes) + sum(pl.raw_len for pl in planes)
    if decoded > max_bytes:
        raise FrameTooLarge(f"frame: decoding needs ~{decoded} bytes, more than the limit of {max_bytes}")
    if check_length:
        if len(mv) < offset:
            raise TruncatedFrame(f"payload: expected {offset} bytes in all, got {len(mv)}")
        if len(mv) > offset:
            raise CorruptHeader(f"payload: {len(mv) - offset} bytes after the last plane")
