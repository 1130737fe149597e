"""The specwarp wire frame (``.swt``): ids, limits, byte layouts and the parsed-header types.

One frame carries one RGBZ ray tree (paper §3.2 "Transmitted data", docs/conventions.md §6): per node 8-bit RGB
after one linear tone-map scale shared by all nodes, 16-bit depth (:mod:`specwarp.wire.depth`) and a
validity bit; the material index of every internal node (and of every leaf that has one) at ``MaterialTable.bits`` bits per pixel; the
material table; the camera. All integers little-endian. Byte layout (``docs/wire.md`` has the table):

* preamble, 16 bytes: ``magic "SWRT" | version u16 = 1 | flags u16 = 0 | header_len u32 | header_crc u32``
* header, ``header_len`` bytes (CRC32 in the preamble): sizes, camera, tone scale, node list, material
  table, JSON meta, and one 48-byte descriptor per plane: ``kind, node, encoding, filter,
  compression, level, 2 reserved | p0 f64 | p1 f64 | raw_len u64 | stored_len u64 | crc32 u32 | 4 reserved``
* payload: the stored planes, back to back, in descriptor order; nothing after the last one.

Plane kinds: ``rgb`` (3·P bytes, planar R, G, B, each H×W row-major), ``depth`` (2·P bytes, uint16),
``valid`` (ceil(P/8) bytes, ``np.packbits`` MSB-first), ``material`` (ceil(P·k/8) bytes, k-bit indices
MSB-first). The ``encoding`` id says how raw bytes map to values (rgb: 0 = linear 8 bit; depth: the
mapping id; material: k), so a lossy colour coding is a new encoding id, not a new format. Filters:
``delta`` (row-wise difference modulo 2^8 / 2^16) and ``shuffle`` (uint16 planes: low bytes, then high
bytes) make the planes compress better. Compression ids: 0 none, 1 zstd, 2 zlib, 3 lzma.

The codec's modules: this one (the format's ids, limits, struct layouts and parsed-header types),
:mod:`.bits` (k-bit packing, row filters, octahedral normals), :mod:`.compression` (per-plane
compression, bounded decompression), :mod:`.header` (preamble + header: parse and validate, one
function per field group; :func:`~.header.inspect`), :mod:`.encoder` (:func:`~.encoder.encode`, the
tone map) and :mod:`.decoder` (:func:`~.decoder.decode`: planes -> validated tree). The decoder
trusts nothing; every failure is a :class:`~specwarp.wire.errors.WireError` subclass naming the field.
"""
from __future__ import annotations

import struct
from dataclasses import dataclass

from ..camera import Camera
from ..materials import Material, MaterialTable
from .depth import HALF
from .depth import NAMES as DEPTH_NAMES
from .errors import CorruptHeader

MAGIC = b"SWRT"
VERSION = 1
#: decoder defaults: at most this many pixels (4096x4096) and this many bytes of decoded tree
DEFAULT_MAX_PIXELS = 4096 * 4096
DEFAULT_MAX_BYTES = 1 << 30
DEFAULT_MAX_NODES = 63
#: hard caps that no argument lifts
HARD_MAX_PIXELS = 8192 * 8192
HARD_MAX_BYTES = 16 << 30
HARD_MAX_NODES = 255  # the plane descriptor's node index is one byte
MAX_HEADER = 1 << 20
MAX_META = 256 << 10
#: magnitude limit of every camera / material float (keeps float32 client kernels finite)
MAX_ABS = 1e15

RGB, DEPTH, VALID, MATERIAL, NORMAL = 0, 1, 2, 3, 4
KIND_NAMES = {RGB: "rgb", DEPTH: "depth", VALID: "valid", MATERIAL: "material", NORMAL: "normal"}
#: the optional normal plane (``encode(normals=...)``, issue 12): per pixel of an internal node
#: its unit normal where its surface spawns a child (zero vector elsewhere), octahedral,
#: 2 × 16 bit (planar u then v), max error 0.03°
NORMAL_OCT16 = 0
F_NONE, F_DELTA, F_SHUFFLE, F_DELTA_SHUFFLE = 0, 1, 2, 3
FILTER_NAMES = {F_NONE: "none", F_DELTA: "delta", F_SHUFFLE: "shuffle", F_DELTA_SHUFFLE: "delta+shuffle"}
C_NONE, C_ZSTD, C_ZLIB, C_LZMA = 0, 1, 2, 3
COMPRESSIONS = {"none": C_NONE, "zstd": C_ZSTD, "zlib": C_ZLIB, "lzma": C_LZMA}
COMPRESSION_NAMES = {v: k for k, v in COMPRESSIONS.items()}
DEFAULT_LEVELS = {C_NONE: 0, C_ZSTD: 3, C_ZLIB: 6, C_LZMA: 1}
LEVEL_RANGES = {C_NONE: (0, 0), C_ZSTD: (-7, 22), C_ZLIB: (0, 9), C_LZMA: (0, 9)}
RGB_LINEAR8 = 0
VALID_PACKED = 0
CAMERA_PRECISIONS = {64: "<12d", 32: "<12f", 16: "<12e"}
DEPTH_KIND_RAY_LENGTH = 0  # root: Euclidean ray length from the eye; children: from the parent hit

PREAMBLE = struct.Struct("<4sHHII")
FIXED = struct.Struct("<II5dBBHfHHI")  # w, h, fov, near, far, cx, cy, cam_prec, depth_kind, n_nodes, tone, n_mat, n_planes, meta_len
MAT = struct.Struct("<BBd3d3d3d3dB")
PLANE = struct.Struct("<8BddQQII")
NODE = struct.Struct("<BB")


# ---------------------------------------------------------------------------------- descriptors
@dataclass(frozen=True)
class PlaneInfo:
    """One plane descriptor: what it holds, how it is coded, where it lies in the frame."""

    kind: int
    node: int
    encoding: int
    filter: int
    compression: int
    level: int
    p0: float
    p1: float
    raw_len: int
    stored_len: int
    crc: int
    offset: int = 0
    path: str = ""

    @property
    def name(self) -> str:
        return f"{self.path}.{KIND_NAMES.get(self.kind, '?')}"

    def to_dict(self) -> dict:
        d = {
            "plane": self.name,
            "encoding": DEPTH_NAMES.get(self.encoding, self.encoding) if self.kind == DEPTH else self.encoding,
            "filter": FILTER_NAMES.get(self.filter, self.filter),
            "compression": COMPRESSION_NAMES.get(self.compression, self.compression),
            "level": self.level,
            "raw_bytes": self.raw_len,
            "stored_bytes": self.stored_len,
        }
        if self.kind == DEPTH and self.encoding != HALF:
            d["near"], d["far"] = self.p0, self.p1
        return d


@dataclass
class FrameInfo:
    """Everything the header says about a frame (from :func:`inspect`, no payload decoded)."""

    version: int
    width: int
    height: int
    camera: Camera
    camera_precision: int
    tone_scale: float
    paths: list[str]
    materials: MaterialTable
    meta: dict
    planes: list[PlaneInfo]
    header_bytes: int
    frame_bytes: int

    @property
    def pixels(self) -> int:
        return self.width * self.height

    @property
    def depth(self) -> int:
        return max(0 if p == "D" else len(p) for p in self.paths)

    @property
    def raw_bytes(self) -> int:
        """Size of the frame with every plane stored uncompressed."""
        return self.header_bytes + sum(p.raw_len for p in self.planes)

    @property
    def stored_bytes(self) -> int:
        return self.frame_bytes

    @property
    def specular_materials(self) -> int:
        return sum(1 for m in self.materials if m.is_specular)

    @property
    def paper_bits(self) -> int:
        return paper_formula_bits(self.pixels, len(self.paths), self.depth, self.specular_materials)

    def depth_maps(self) -> dict[str, str]:
        return {p.path: DEPTH_NAMES.get(p.encoding, "?") for p in self.planes if p.kind == DEPTH}

    def size_report(self) -> dict:
        """Sizes against the paper's formula ``P·(N·40 + D + M) + 12·16`` bits (§3.2)."""
        P, N = self.pixels, len(self.paths)
        paper_bytes = self.paper_bits / 8
        payload_raw = sum(p.raw_len for p in self.planes)
        return {
            "width": self.width,
            "height": self.height,
            "nodes": N,
            "depth": self.depth,
            "specular_materials": self.specular_materials,
            "material_bits": self.materials.bits,
            "paper_formula_bytes": paper_bytes,
            "raw_bytes": self.raw_bytes,
            "raw_bits_per_pixel": 8 * payload_raw / P,
            "header_bytes": self.header_bytes,
            "frame_bytes": self.frame_bytes,
            "bits_per_pixel": 8 * self.frame_bytes / P,
            "raw_vs_paper": self.raw_bytes / paper_bytes,
            "compression_ratio": self.raw_bytes / self.frame_bytes,
            "frame_vs_paper": self.frame_bytes / paper_bytes,
            "depth_maps": sorted(set(self.depth_maps().values())),
            "compression": sorted({COMPRESSION_NAMES.get(p.compression, "?") for p in self.planes}),
            "tone_scale": self.tone_scale,
            "camera_precision": self.camera_precision,
        }

    def to_dict(self) -> dict:
        return {
            "version": self.version,
            "nodes": self.paths,
            "camera": self.camera.to_dict(),
            "materials": self.materials.to_list(),
            "meta": self.meta,
            "planes": [p.to_dict() for p in self.planes],
            "size": self.size_report(),
        }


def paper_formula_bits(pixels: int, nodes: int, depth: int, specular_materials: int) -> int:
    """The paper's uncompressed frame size ``P·(N·40 + D + M) + 12·16`` bits (§3.2), taken literally
    (``D`` = tree depth, ``M`` = number of specular materials)."""
    return pixels * (nodes * 40 + depth + specular_materials) + 12 * 16


def path_code(p: str) -> tuple[int, int]:
    """A node path as its header code ``(length, bits)``: bit i set where event i is ``T``."""
    if p == "D":
        return (0, 0)
    return (len(p), sum((1 << i) for i, e in enumerate(p) if e == "T"))


def code_path(n: int, bits: int) -> str:
    return "D" if n == 0 else "".join("T" if (bits >> i) & 1 else "R" for i in range(n))


def check_material(m: Material, where: str, err=CorruptHeader) -> None:
    vals = [m.eta]
    for v in (m.cond_eta, m.cond_k, m.specular_reflectance, m.specular_transmittance):
        if v is not None:
            vals += list(v)
    if not 1e-3 <= m.eta <= 1e3:
        raise err(f"{where} eta: expected a value in [1e-3, 1e3], got {m.eta}")
    if not all(0.0 <= v <= 1e3 for v in vals):
        raise err(f"{where}: expected IOR and filter values in [0, 1e3], got {vals}")

