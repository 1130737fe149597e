"""The wire decoder: one frame -> a validated :class:`~specwarp.raytree.RayTree`. The header is
checked first (:mod:`specwarp.wire.header`); then per plane the CRC, a bounded decompression and the
legality of the codes; last the tree's cross-node consistency."""
from __future__ import annotations

import zlib
from typing import Any

import numpy as np

from ..materials import CHILDREN
from ..raytree import Node, RayTree
from .bits import oct_decode, padding_clear, undo_filter, unpackbits_k
from .compression import decompress_plane
from .depth import decode as decode_depth
from .depth import illegal_codes
from .errors import ChecksumMismatch, CorruptPlane, InconsistentTree
from .format import DEPTH, NORMAL, RGB, VALID, FrameInfo
from .header import as_view, inspect


def decode(
    data: Any,
    max_pixels: int | None = None,
    *,
    max_bytes: int | None = None,
    max_nodes: int | None = None,
    verify: bool = True,
) -> RayTree:
    """Decode one frame into a validated :class:`RayTree`.

    Args:
        data: the frame (bytes, bytearray or memoryview), exactly one frame long.
        max_pixels: refuse images larger than this (default 4096², never more than 8192²).
        max_bytes: refuse frames whose decoded tree would need more memory (default 1 GiB).
        max_nodes: refuse trees with more nodes (default 63).
        verify: check each plane's CRC32 (default True).

    Raises:
        TruncatedFrame, BadMagic, UnsupportedVersion, ChecksumMismatch, FrameTooLarge,
        CorruptHeader (BadCamera), CorruptPlane, InconsistentTree: all :class:`WireError`.
    """
    mv = as_view(data)
    info = inspect(mv, max_pixels=max_pixels, max_bytes=max_bytes, max_nodes=max_nodes)
    with np.errstate(all="ignore"):
        return _decode_planes(mv, info, verify)


def _decode_planes(mv: memoryview, info: FrameInfo, verify: bool) -> RayTree:
    h, w = info.height, info.width
    P = h * w
    inv_scale = np.float32(1.0 / info.tone_scale)
    rgb: dict[str, np.ndarray] = {}
    zs: dict[str, np.ndarray] = {}
    valid: dict[str, np.ndarray] = {}
    mat: dict[str, np.ndarray] = {}
    nrm: dict[str, np.ndarray] = {}
    for pl in info.planes:
        stored = mv[pl.offset : pl.offset + pl.stored_len]
        if verify and zlib.crc32(stored) != pl.crc:
            raise ChecksumMismatch(f"plane {pl.name} crc32: expected {pl.crc:#010x}, got {zlib.crc32(stored):#010x}")
        raw = decompress_plane(stored, pl.compression, pl.raw_len, pl.name)
        if pl.kind == RGB:
            rgb[pl.path] = undo_filter(raw, pl.filter, np.uint8, (3, h, w))  # planar codes; radiance below
        elif pl.kind == DEPTH:
            code = undo_filter(raw, pl.filter, np.uint16, (h, w))
            bad = illegal_codes(pl.encoding, code)
            if bad.any():
                raise CorruptPlane(f"plane {pl.name}: {int(bad.sum())} codes are NaN or negative half floats")
            zs[pl.path] = decode_depth(pl.encoding, code, pl.p0, pl.p1)
        elif pl.kind == NORMAL:
            nrm[pl.path] = oct_decode(undo_filter(raw, pl.filter, np.uint16, (2, h, w)))
        elif pl.kind == VALID:
            b = np.frombuffer(raw, np.uint8)
            if not padding_clear(b, P):
                raise CorruptPlane(f"plane {pl.name}: padding bits after the last pixel are not zero")
            valid[pl.path] = np.unpackbits(b, count=P).astype(bool).reshape(h, w)
        else:
            b = np.frombuffer(raw, np.uint8)
            k = pl.encoding
            if not padding_clear(b, P * k):
                raise CorruptPlane(f"plane {pl.name}: padding bits after the last pixel are not zero")
            mat[pl.path] = unpackbits_k(b, k, P).reshape(h, w)
    tree = _build_tree(info, rgb, zs, valid, mat, inv_scale)
    tree.normals = {p: np.where(valid[p][..., None], n, np.float32(0.0)) for p, n in nrm.items()}
    return tree


def _build_tree(info: FrameInfo, rgb: dict, zs: dict, valid: dict, mat: dict, inv_scale: np.float32) -> RayTree:
    """The checks of :meth:`RayTree.validate` that decoded planes can fail, vectorised on the
    decoder's own dtypes (radiance is finite and >= 0 and depths are >= 0 or +inf by construction),
    then the tree. ``tests/wire/test_fuzz.py`` re-validates every accepted tree with ``validate()``."""
    n_mat = len(info.materials)
    kinds = [m.kind for m in info.materials]
    for p in info.paths:
        v = valid[p]
        par = None if p == "D" else ("D" if len(p) == 1 else p[:-1])
        if par is not None:
            bad = v & ~valid[par]
            if bad.any():
                raise InconsistentTree(f"node {p} valid: {int(bad.sum())} pixels valid where parent {par} is not")
            lut = np.zeros(256, bool)
            lut[:n_mat] = [p[-1] in CHILDREN[k] for k in kinds]
            bad = v & ~lut[mat[par]]
            if bad.any():
                raise InconsistentTree(f"node {p} valid: {int(bad.sum())} pixels where the material of {par} has no {p[-1]} child")
        elif (v & ~(zs[p] > 0)).any():
            raise InconsistentTree("node D z: expected ray lengths > 0 on valid pixels")
        np.copyto(zs[p], np.inf, where=~v)
        q = rgb[p]
        if not q.flags.writeable:
            q = q.copy()
        q *= v  # zero radiance on invalid pixels (planar: no size-3 inner loops)
        out = np.empty(q.shape[1:] + (3,), np.float32)
        np.multiply(np.moveaxis(q, 0, -1), inv_scale, out=out)
        rgb[p] = out
    material = {}
    for p, m8 in mat.items():
        m8 = np.where(valid[p], m8, 0)
        if m8.max(initial=0) >= n_mat:
            raise InconsistentTree(f"material {p}: expected indices in [0, {n_mat - 1}], got up to {int(m8.max())}")
        material[p] = m8.astype(np.int32)
    tree = RayTree.__new__(RayTree)  # every check of RayTree.validate has been made above
    tree.camera, tree.materials, tree.meta = info.camera, info.materials, info.meta
    tree.nodes = {p: Node(rgb[p], zs[p], valid[p]) for p in info.paths}
    tree.material = material
    tree.normals = {}
    tree.delta = {}  # RayTree's optional per-node solver residuals (warped trees only): none in a frame
    return tree
