"""The wire encoder: a validated :class:`~specwarp.raytree.RayTree` -> one frame (layout in
:mod:`specwarp.wire.format`), and the linear tone map all nodes share (paper §3.2)."""
from __future__ import annotations

import json
import math
import struct
import zlib
from dataclasses import dataclass

import numpy as np

from ..materials import CHILDREN, KINDS, MaterialTable
from ..raytree import RayTree, preorder
from .bits import apply_filter, oct_encode, packbits_k
from .compression import compress_plane
from .depth import HALF_MAX, choose_params, mapping_id
from .depth import encode as encode_depth
from .errors import FrameTooLarge, WireError
from .format import (
    C_NONE, CAMERA_PRECISIONS, COMPRESSIONS, DEFAULT_LEVELS, DEPTH, DEPTH_KIND_RAY_LENGTH, F_DELTA,
    F_DELTA_SHUFFLE, F_NONE, F_SHUFFLE, FIXED, HARD_MAX_NODES, HARD_MAX_PIXELS, LEVEL_RANGES, MAGIC,
    MAT, MATERIAL, MAX_ABS, MAX_HEADER, MAX_META, NODE, NORMAL, NORMAL_OCT16, PLANE, PREAMBLE, RGB,
    RGB_LINEAR8, VALID, VALID_PACKED, VERSION, check_material, path_code,
)


# ---------------------------------------------------------------------------------- tone map
def composite_bound(tree: RayTree) -> np.ndarray:
    """(H, W, 3) an upper bound of the composite ``D + w_R·R + w_T·T`` (recursively) without normals:
    ``B(p) = rgb(p) + max(B(R), B(T))``. Exact reason: both children are valid only under a
    dielectric, where ``F·R + (1−F)·T <= max(R, T)``; elsewhere at most one child is valid (the other
    is zero in a validated tree) and every weight is <= 1."""

    def rec(p: str) -> np.ndarray:
        out = np.array(tree.nodes[p].rgb, np.float32)  # invalid pixels are zero in a validated tree
        ch = [rec(c) for c in tree.children(p)]
        if len(ch) == 1:
            out += ch[0]
        elif len(ch) == 2:
            out += np.maximum(ch[0], ch[1], out=ch[0])
        return out

    return rec("D")


def choose_tone_scale(tree: RayTree, percentile: float = 99.9, composite: np.ndarray | None = None) -> float:
    """The linear tone-map scale ``s`` (code = round(s·radiance), 0..255) for all nodes: the
    ``percentile`` of the composite's per-pixel maximum channel over valid root pixels maps to 255
    (paper §3.2: one setting for all nodes, chosen for the result image). ``composite`` is the exact
    composite if the caller has it (the server's render), else :func:`composite_bound` is used."""
    c = composite_bound(tree) if composite is None else np.asarray(composite, np.float32)
    if c.shape != tree.shape + (3,):
        raise WireError(f"composite: expected shape {tree.shape + (3,)}, got {c.shape}")
    v = np.maximum(np.maximum(c[..., 0], c[..., 1]), c[..., 2])[tree.nodes["D"].valid]
    v = v[np.isfinite(v)]
    top = float(np.percentile(v, percentile)) if v.size else 0.0
    if not math.isfinite(top) or top <= 1e-12:
        return 255.0
    return float(np.float32(255.0 / top))


def encode(
    tree: RayTree,
    depth_map: str = "log",
    compress: str | None = "zstd",
    *,
    level: int | None = None,
    predict: bool | None = None,
    shuffle: bool | None = None,
    rgb_predict: bool = False,
    camera_precision: int = 64,
    tone_scale: float | None = None,
    tone_percentile: float = 99.9,
    composite: np.ndarray | None = None,
    depth_range: tuple[float, float] | None = None,
    include_meta: bool = True,
    normals: dict | None = None,
) -> bytes:
    """Encode a ray tree as one wire frame (layout: :mod:`specwarp.wire.format`).

    Args:
        tree: a validated :class:`RayTree`.
        depth_map: 16-bit depth mapping of every node: ``log`` (default), ``linear``, ``inverse``, ``half``.
        compress: ``"zstd"`` (default), ``"zlib"``, ``"lzma"`` or ``None``/``"none"`` (lossless, per plane).
        level: compression level (zstd -7..22, default 3; zlib 0..9, default 6; lzma 0..9, default 1).
        predict: row-delta filter on the depth planes; default on when compressing.
        shuffle: byte-shuffle the uint16 depth planes; default on when compressing.
        rgb_predict: row-delta filter on the rgb planes too (default off: measured 9% larger with zstd).
        camera_precision: 64 (default), 32 or 16 bits per view-matrix entry (the paper sends 12 halves).
        tone_scale: the linear tone-map scale (code = round(scale·radiance)); default from
            :func:`choose_tone_scale` with ``tone_percentile`` and ``composite``.
        depth_range: ``(near, far)`` for every depth plane (clips outside); default each node's own range.
        include_meta: send ``tree.meta`` (JSON, at most 256 KiB).
        normals: optional {path: (H, W, 3) unit normals} (the renderer's, ``RenderResult.normals``):
            each internal node's is sent as a ``normal`` plane (octahedral 2 × 16 bit, on the pixels
            whose surface spawns a child, zero elsewhere); the decoded tree has them in
            ``RayTree.normals`` and the client uses them there instead of the normals it
            reconstructs from depth (issue 12; off by default, measured in docs/wire.md).

    Returns:
        the frame bytes; :func:`inspect` reports its sizes against the paper's formula.
    """
    if not isinstance(tree, RayTree):
        raise WireError(f"tree: expected a RayTree, got {type(tree).__name__}")
    opts = _options(depth_map, compress, level, predict, shuffle, camera_precision, depth_range)
    h, w = tree.shape
    if h * w > HARD_MAX_PIXELS:
        raise FrameTooLarge(f"image: {w}x{h} exceeds the hard cap of {HARD_MAX_PIXELS} pixels")
    paths = preorder(tree.nodes)
    if len(paths) > HARD_MAX_NODES:
        raise FrameTooLarge(f"nodes: at most {HARD_MAX_NODES}, got {len(paths)}")
    for i, m in enumerate(tree.materials):
        check_material(m, f"material {i}", err=WireError)
    s32 = np.float32(_tone_scale(tree, tone_scale, tone_percentile, composite))
    vm_bytes = _camera_bytes(tree, camera_precision)
    mat_bytes = _material_bytes(tree.materials)
    meta = _meta_bytes(tree, include_meta)
    planes = _Planes(opts.c, opts.level)
    _node_planes(planes, tree, paths, s32, opts, rgb_predict)
    if normals is not None:
        _normal_planes(planes, tree, paths, normals, opts.shuffle)
    cam = tree.camera
    fixed = FIXED.pack(
        w, h, cam.fov_y_deg, cam.near, cam.far, *cam.principal_point, camera_precision,
        DEPTH_KIND_RAY_LENGTH, len(paths), s32, len(tree.materials), len(planes.items), len(meta),
    )
    nodes_b = b"".join(NODE.pack(*path_code(p)) for p in paths)
    desc = b"".join(PLANE.pack(*d) for d, _ in planes.items)
    header = fixed + vm_bytes + nodes_b + mat_bytes + meta + desc
    if len(header) > MAX_HEADER:
        raise WireError(f"header: at most {MAX_HEADER} bytes, got {len(header)}")
    pre = PREAMBLE.pack(MAGIC, VERSION, 0, len(header), zlib.crc32(header))
    return b"".join([pre, header] + [s for _, s in planes.items])


# ---------------------------------------------------------------------------------- options
@dataclass(frozen=True)
class _Options:
    """The validated coding options of one :func:`encode` call."""

    mapping: int
    c: int
    level: int
    predict: bool
    shuffle: bool
    depth_range: tuple[float, float] | None


def _options(depth_map, compress, level, predict, shuffle, camera_precision, depth_range) -> _Options:
    try:
        mapping = mapping_id(depth_map)
    except ValueError as e:
        raise WireError(str(e)) from None
    cname = "none" if compress is None else compress
    if cname not in COMPRESSIONS:
        raise WireError(f"compress: expected one of zstd, zlib, lzma, none, got {compress!r}")
    c = COMPRESSIONS[cname]
    lvl = DEFAULT_LEVELS[c] if level is None else level
    lo_l, hi_l = LEVEL_RANGES[c]
    if isinstance(lvl, bool) or not isinstance(lvl, (int, np.integer)) or not lo_l <= int(lvl) <= hi_l:
        raise WireError(f"level: expected an integer in [{lo_l}, {hi_l}] for {cname}, got {level!r}")
    if camera_precision not in CAMERA_PRECISIONS:
        raise WireError(f"camera_precision: expected 64, 32 or 16, got {camera_precision!r}")
    if depth_range is not None:
        try:
            lo_r, hi_r = (float(v) for v in depth_range)
        except (TypeError, ValueError):
            raise WireError(f"depth_range: expected (near, far), got {depth_range!r}") from None
        if not (math.isfinite(lo_r) and math.isfinite(hi_r) and 0 <= lo_r <= hi_r):
            raise WireError(f"depth_range: expected finite 0 <= near <= far, got {depth_range!r}")
        depth_range = (lo_r, hi_r)
    predict = c != C_NONE if predict is None else predict
    shuffle = c != C_NONE if shuffle is None else shuffle
    return _Options(mapping, c, int(lvl), predict, shuffle, depth_range)


def _tone_scale(tree: RayTree, tone_scale, tone_percentile, composite) -> float:
    if tone_scale is None:
        if isinstance(tone_percentile, bool) or not isinstance(tone_percentile, (int, float)) or not 0 < tone_percentile <= 100:
            raise WireError(f"tone_percentile: expected a number in (0, 100], got {tone_percentile!r}")
        return choose_tone_scale(tree, tone_percentile, composite)
    scale = float(np.float32(tone_scale))
    if not math.isfinite(scale) or not 1e-30 <= scale <= 1e30:
        raise WireError(f"tone_scale: expected a finite value in [1e-30, 1e30], got {tone_scale!r}")
    return scale


# ---------------------------------------------------------------------------------- header fields
def _camera_bytes(tree: RayTree, camera_precision: int) -> bytes:
    """The view matrix (3 x 4, row-major) at ``camera_precision`` bits per entry."""
    cam = tree.camera
    vm = np.asarray(cam.world_to_cam, np.float64)[:3].reshape(-1)
    cam_vals = [cam.fov_y_deg, cam.near, cam.far, *cam.principal_point, *vm.tolist()]
    if not all(abs(v) <= MAX_ABS for v in cam_vals):
        raise WireError(f"camera: expected values of magnitude <= {MAX_ABS:g}")
    if camera_precision == 16 and np.abs(vm).max() > HALF_MAX:
        raise WireError("camera_precision: 16-bit floats cannot hold a view-matrix entry > 65504")
    return struct.pack(CAMERA_PRECISIONS[camera_precision], *vm.tolist())


def _material_bytes(materials: MaterialTable) -> bytes:
    mat_bytes = bytearray()
    for m in materials:
        cond = m.cond_eta is not None
        name = m.name.encode("utf-8")[:255]
        while True:  # do not cut a UTF-8 sequence in half
            try:
                name.decode("utf-8")
                break
            except UnicodeDecodeError:
                name = name[:-1]
        mat_bytes += MAT.pack(
            KINDS.index(m.kind), 1 if cond else 0, m.eta,
            *(m.cond_eta if cond else (0.0, 0.0, 0.0)), *(m.cond_k if cond else (0.0, 0.0, 0.0)),
            *m.specular_reflectance, *m.specular_transmittance, len(name),
        ) + name
    return bytes(mat_bytes)


def _meta_bytes(tree: RayTree, include_meta: bool) -> bytes:
    try:
        meta = json.dumps(tree.meta, separators=(",", ":"), allow_nan=False).encode("utf-8") if (include_meta and tree.meta) else b""
    except (TypeError, ValueError) as e:
        raise WireError(f"meta: expected JSON-serialisable metadata without NaN/Inf ({e})") from None
    if len(meta) > MAX_META:
        raise WireError(f"meta: at most {MAX_META} bytes of JSON, got {len(meta)}")
    return meta


# ---------------------------------------------------------------------------------- planes
class _Planes:
    """The frame's planes in order: ``items`` = [(descriptor fields, stored bytes)]."""

    def __init__(self, c: int, level: int):
        self.c, self.level = c, level
        self.items: list[tuple[tuple, bytes]] = []

    def add(self, kind, ni, enc, filt, raw: bytes, p0=0.0, p1=0.0) -> None:
        stored, pc, pl = compress_plane(raw, self.c, self.level), self.c, self.level
        if pc != C_NONE and len(stored) >= len(raw):  # incompressible (noise, random masks): store raw
            stored, pc, pl = raw, C_NONE, 0
        self.items.append(((kind, ni, enc, filt, pc, pl & 0xFF, 0, 0, p0, p1, len(raw), len(stored), zlib.crc32(stored), 0), stored))


def _node_planes(planes: _Planes, tree: RayTree, paths: list[str], s32: np.float32, opts: _Options,
                 rgb_predict: bool) -> None:
    """Every node's rgb, depth and valid planes, then the material planes."""
    for ni, p in enumerate(paths):
        n = tree.nodes[p]
        valid = np.asarray(n.valid, bool)
        rgb = np.asarray(n.rgb, np.float32)
        t = np.multiply(rgb, s32)  # round half up: floor(clip(s·L) + 0.5), error <= 0.5 LSB
        np.clip(t, 0.0, 255.0, out=t)
        t += 0.5
        q = np.ascontiguousarray(np.moveaxis(t.astype(np.uint8), -1, 0))
        q *= valid
        f = F_DELTA if rgb_predict else F_NONE
        planes.add(RGB, ni, RGB_LINEAR8, f, apply_filter(q, f))
        z = np.asarray(n.z, np.float32)
        lo, hi = choose_params(opts.mapping, z, valid, opts.depth_range)
        code = encode_depth(opts.mapping, z, valid, lo, hi)
        if opts.predict:
            f = F_DELTA_SHUFFLE if opts.shuffle else F_DELTA
        else:
            f = F_SHUFFLE if opts.shuffle else F_NONE
        planes.add(DEPTH, ni, opts.mapping, f, apply_filter(code, f), lo, hi)
        planes.add(VALID, ni, VALID_PACKED, F_NONE, np.packbits(valid.reshape(-1)).tobytes())
    k = tree.materials.bits
    for ni, p in enumerate(paths):
        if p in tree.material:
            m = np.where(tree.nodes[p].valid, np.asarray(tree.material[p]), 0).reshape(-1)
            planes.add(MATERIAL, ni, k, F_NONE, packbits_k(m, k))


def _normal_planes(planes: _Planes, tree: RayTree, paths: list[str], normals, shuffle: bool) -> None:
    """Each internal node's normal plane (octahedral, zero where its surface spawns no child)."""
    if not isinstance(normals, dict):
        raise WireError(f"normals: expected {{path: (H, W, 3) array}}, got {type(normals).__name__}")
    h, w = tree.shape
    for ni, p in enumerate(paths):
        if p in normals and tree.children(p):
            nrm = np.asarray(normals[p], np.float32)
            if nrm.shape != (h, w, 3) or not np.all(np.isfinite(nrm)):
                raise WireError(f"normals {p}: expected a finite ({h}, {w}, 3) array, got shape {nrm.shape}")
            # only where the node's surface spawns a child (the client needs no other normal;
            # a constant code elsewhere compresses to nothing)
            spec = np.array([bool(CHILDREN[m.kind]) for m in tree.materials] + [False] * (256 - len(tree.materials)))
            used = tree.nodes[p].valid & spec[np.clip(np.asarray(tree.material[p]), 0, 255)]
            code = oct_encode(np.where(used[..., None], nrm, 0.0))
            f = F_SHUFFLE if shuffle else F_NONE
            planes.add(NORMAL, ni, NORMAL_OCT16, f, apply_filter(code, f))
