"""The RGBZ ray tree (paper §3.2, docs/conventions.md §3): data model and its OpenEXR file.

Nodes are named by their path of events from the root: ``D`` (root: the first surface hit),
``R``/``T`` (reflection/refraction at the D hit), ``RR``, ``RT``, ``TR``, ``TT``, ... Each node has

* ``rgb``:   (H, W, 3) float32, linear radiance arriving along the node's ray, with the view-independent
             filter colours multiplied in and **without** the Fresnel weight;
* ``z``:     (H, W) float32, ray length from the parent hit (for ``D``: from the eye, Euclidean),
             ``+inf`` = the ray left the scene (environment);
* ``valid``: (H, W) bool.

Every internal (non-leaf) node has a per-pixel material index ``material[path]`` (H, W) int32 into
the :class:`~specwarp.materials.MaterialTable`: the material of the surface that node's ray hit, which
decides its children and their Fresnel weights. A leaf may have one too (the server writes it): it
tells the client where the leaf's hit is itself specular (its radiance is view-dependent); trees
without leaf materials stay valid. Invalid pixels hold zeros after validation.

File layout (one single-part OpenEXR, float32 channels): ``<node>.R``, ``<node>.G``, ``<node>.B``,
``<node>.Z``, ``<node>.valid`` for every node; ``material`` for the root's material index and
``<node>.material`` for deeper internal nodes; optionally ``<node>.delta`` (a warped tree from
``specwarp warp --tree-out``: the solver's final angular error Δ in degrees, NaN where not solved); a header string attribute ``specwarp`` holding JSON
``{"format": "specwarp-raytree", "version": 1, "camera": {...}, "materials": [...],
"nodes": [...], "depth_kind": "ray_length_from_eye", "meta": {...}}``.
"""
from __future__ import annotations

import json
import os
from dataclasses import dataclass, field

import numpy as np

from .camera import Camera
from .errors import CameraError, RayTreeError
from .materials import CHILDREN, KINDS, MaterialTable
from .atomic import OutputError, atomic_path
from .nodepaths import PATH_RE as _PATH_RE
from .nodepaths import all_paths, child_path, node_depth, parent_of, preorder  # noqa: F401  (the tree's path API)

FORMAT = "specwarp-raytree"
VERSION = 1
DEPTH_KIND = "ray_length_from_eye"
HEADER_KEY = "specwarp"
MAX_PIXELS = 8192 * 8192


def aligned(a, dtype, align: int = 64) -> np.ndarray:
    """A C-contiguous copy of ``a`` as ``dtype`` whose data starts on an ``align``-byte boundary (the
    client maps such an array into Dr.Jit without a copy, see ``client.kernels.host_array``)."""
    a = np.asarray(a)
    isz = np.dtype(dtype).itemsize
    buf = np.empty(a.size + align // isz, dtype)
    off = (-buf.ctypes.data % align) // isz
    out = buf[off:off + a.size].reshape(a.shape)
    np.copyto(out, a, casting="unsafe")
    return out


@dataclass
class Node:
    """One node image: ``rgb`` (H, W, 3) float32, ``z`` (H, W) float32, ``valid`` (H, W) bool."""

    rgb: np.ndarray
    z: np.ndarray
    valid: np.ndarray

    @classmethod
    def empty(cls, h: int, w: int) -> "Node":
        return cls(np.zeros((h, w, 3), np.float32), np.full((h, w), np.inf, np.float32), np.zeros((h, w), bool))


@dataclass
class RayTree:
    """An RGBZ ray tree: nodes, material indices and table, and the camera it was rendered with.

    Args:
        camera: the camera of the frame (its size is the size of every image).
        nodes: {path: Node}, at least ``D``; every node's parent present.
        material: {path: (H, W) int32} material index per internal node (``D`` required), and
            optionally per leaf (the material its ray hit).
        materials: the material table.
        meta: free-form JSON-serialisable metadata (scene, spp, render time, ...).
        delta: {path: (H, W) float32} optional per-node Δ in degrees (warped trees; NaN = not solved).
        normals: optional {path: (H, W, 3) float32} unit normals of internal nodes sent with the
            tree (``wire.encode(normals=...)``; the client then skips their reconstruction). Not
            written to EXR.
    """

    camera: Camera
    nodes: dict[str, Node]
    material: dict[str, np.ndarray]
    materials: MaterialTable = field(default_factory=MaterialTable)
    meta: dict = field(default_factory=dict)
    delta: dict = field(default_factory=dict)
    normals: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.validate()

    # ------------------------------------------------------------------ structure
    @property
    def shape(self) -> tuple[int, int]:
        return self.camera.shape

    @property
    def paths(self) -> list[str]:
        return preorder(self.nodes)

    @property
    def depth(self) -> int:
        return max(node_depth(p) for p in self.nodes)

    def children(self, path: str) -> list[str]:
        return [c for c in (child_path(path, "R"), child_path(path, "T")) if c in self.nodes]

    def root_specular_mask(self) -> np.ndarray:
        """(H, W) bool: pixels whose root has a valid R or T child (the 'specular pixels')."""
        m = np.zeros(self.shape, bool)
        for c in ("R", "T"):
            if c in self.nodes:
                m |= self.nodes[c].valid
        return m

    # ------------------------------------------------------------------ validation
    def validate(self) -> None:
        """Check shapes, dtypes, ranges and consistency; zero invalid pixels. Raises RayTreeError."""
        if not isinstance(self.camera, Camera):
            raise RayTreeError(f"camera: expected a Camera, got {type(self.camera).__name__}")
        if not isinstance(self.materials, MaterialTable):
            raise RayTreeError("materials: expected a MaterialTable")
        h, w = self.shape
        if not self.nodes or "D" not in self.nodes:
            raise RayTreeError(f"nodes: the root node D is required, got {sorted(self.nodes)}")
        for p, n in self.nodes.items():
            self._validate_node(p, n, h, w)
        for p in list(self.material):
            if p not in self.nodes:
                raise RayTreeError(f"material {p}: no such node")
        for p in self.nodes:
            if p in self.material:
                self._validate_material(p, h, w)
            elif p == "D" or self.children(p):
                raise RayTreeError(f"material {p}: a material index is required for internal node {p}")
        for p in list(self.delta):
            if p not in self.nodes:
                raise RayTreeError(f"delta {p}: no such node")
            d = np.asarray(self.delta[p], np.float32)
            if d.shape != (h, w):
                raise RayTreeError(f"delta {p}: expected shape {(h, w)}, got {d.shape}")
            self.delta[p] = d
        try:
            json.dumps(self.meta)
        except (TypeError, ValueError):
            raise RayTreeError("meta: expected JSON-serialisable metadata") from None

    def _validate_node(self, p, n, h: int, w: int) -> None:
        """Node ``p``: its path and parent, shapes, validity under the parent's, depth and radiance
        ranges; stores float32/bool copies with invalid pixels zeroed (z = +inf)."""
        if not isinstance(p, str) or not _PATH_RE.match(p):
            raise RayTreeError(f"node {p!r}: expected a path D, R, T, RR, RT, ... (at most 8 events)")
        par = parent_of(p)
        if par is not None and par not in self.nodes:
            raise RayTreeError(f"node {p}: its parent {par} is missing")
        if not isinstance(n, Node):
            raise RayTreeError(f"node {p}: expected a Node")
        rgb, z, valid = np.asarray(n.rgb), np.asarray(n.z), np.asarray(n.valid)
        for name, a, shape in (("rgb", rgb, (h, w, 3)), ("z", z, (h, w)), ("valid", valid, (h, w))):
            if a.shape != shape:
                raise RayTreeError(f"node {p} {name}: expected shape {shape}, got {a.shape}")
        rgb, z, valid = aligned(rgb, np.float32), aligned(z, np.float32), aligned(valid, bool)
        if par is not None:
            bad = valid & ~self.nodes[par].valid
            if bad.any():
                raise RayTreeError(f"node {p} valid: {int(bad.sum())} pixels valid where parent {par} is not")
        vz = z[valid]
        if np.isnan(vz).any() or (vz < 0).any() or np.isneginf(vz).any():
            raise RayTreeError(f"node {p} z: expected ray lengths >= 0 or +inf on valid pixels, got NaN/negative values")
        if p == "D" and (vz <= 0).any():
            raise RayTreeError("node D z: expected ray lengths > 0 on valid pixels")
        vc = rgb[valid]
        if not np.isfinite(vc).all() or (vc < 0).any():
            raise RayTreeError(f"node {p} rgb: expected finite non-negative radiance on valid pixels")
        rgb[~valid] = 0.0
        z[~valid] = np.inf
        n.rgb, n.z, n.valid = rgb, z, valid

    def _validate_material(self, p: str, h: int, w: int) -> None:
        """Node ``p``'s material indices: shape, integers in the table's range, and only children
        its materials spawn; stores them as int32 (0 on invalid pixels)."""
        m = np.asarray(self.material[p])
        if m.shape != (h, w):
            raise RayTreeError(f"material {p}: expected shape {(h, w)}, got {m.shape}")
        if not np.issubdtype(m.dtype, np.integer):
            if not np.all(np.isfinite(m)) or not np.all(m == np.round(m)):
                raise RayTreeError(f"material {p}: expected integer indices")
        m = np.where(self.nodes[p].valid, m.astype(np.int64), 0)
        if (m < 0).any() or (m >= len(self.materials)).any():
            raise RayTreeError(
                f"material {p}: expected indices in [0, {len(self.materials) - 1}], got range [{m.min()}, {m.max()}]"
            )
        kinds = np.array([KINDS.index(x.kind) for x in self.materials])[m]
        for c in self.children(p):
            event = c[-1]
            allowed = np.array([event in CHILDREN[k] for k in KINDS])[kinds]
            bad = self.nodes[c].valid & ~allowed
            if bad.any():
                raise RayTreeError(f"node {c} valid: {int(bad.sum())} pixels where the material of {p} has no {event} child")
        self.material[p] = aligned(m, np.int32)

    # ------------------------------------------------------------------ file I/O
    def header_json(self) -> dict:
        return {
            "format": FORMAT,
            "version": VERSION,
            "camera": self.camera.to_dict(),
            "materials": self.materials.to_list(),
            "nodes": self.paths,
            "depth_kind": DEPTH_KIND,
            "meta": self.meta,
        }

    def save(self, path: str | os.PathLike) -> None:
        """Write one multi-layer float32 OpenEXR (see module doc)."""
        import OpenEXR

        ch: dict[str, np.ndarray] = {}
        for p in self.paths:
            n = self.nodes[p]
            for i, c in enumerate("RGB"):
                ch[f"{p}.{c}"] = np.ascontiguousarray(n.rgb[..., i], np.float32)
            ch[f"{p}.Z"] = np.ascontiguousarray(n.z, np.float32)
            ch[f"{p}.valid"] = n.valid.astype(np.float32)
        for p, m in self.material.items():
            ch["material" if p == "D" else f"{p}.material"] = m.astype(np.float32)
        for p, d in getattr(self, "delta", {}).items():
            ch[f"{p}.delta"] = np.ascontiguousarray(d, np.float32)
        header = {
            "compression": OpenEXR.ZIP_COMPRESSION,
            "type": OpenEXR.scanlineimage,
            HEADER_KEY: json.dumps(self.header_json()),
        }
        try:
            with atomic_path(path, "ray tree") as tmp, OpenEXR.File(header, ch) as f:
                f.write(tmp)
        except OutputError:
            raise
        except Exception as e:  # OpenEXR raises plain RuntimeError
            raise RayTreeError(f"{path}: cannot write ray tree ({e})") from None

    @classmethod
    def load(cls, path: str | os.PathLike) -> "RayTree":
        """Read and validate a ray tree file; anything wrong is a :class:`RayTreeError` naming it."""
        path = str(path)
        hdr = _read_exr_header(path)
        meta, camera, materials, node_list = _parse_tree_header(path, hdr)
        h, w = camera.shape
        chans = _read_channels(path)
        nodes, material, delta = _planes_from_channels(path, chans, node_list, h, w)
        mm = meta.get("meta", {})
        return cls(camera=camera, nodes=nodes, material=material, materials=materials, meta=mm if isinstance(mm, dict) else {},
                   delta=delta)

    # ------------------------------------------------------------------ helpers
    def copy(self) -> "RayTree":
        return RayTree(
            camera=self.camera,
            nodes={p: Node(n.rgb.copy(), n.z.copy(), n.valid.copy()) for p, n in self.nodes.items()},
            material={p: m.copy() for p, m in self.material.items()},
            materials=self.materials,
            meta=json.loads(json.dumps(self.meta)),
            delta={p: d.copy() for p, d in getattr(self, "delta", {}).items()},
            normals={p: n.copy() for p, n in self.normals.items()},
        )

    def nbytes(self) -> int:
        return sum(n.rgb.nbytes + n.z.nbytes + n.valid.nbytes for n in self.nodes.values()) + sum(
            m.nbytes for m in self.material.values()
        )


# ---------------------------------------------------------------------------------- reading a tree file
def _read_exr_header(path: str) -> dict:
    """The EXR header of ``path`` after checking that it is an EXR (and not a wire frame)."""
    import OpenEXR

    if not os.path.isfile(path):
        raise RayTreeError(f"{path}: no such file")
    try:
        with open(path, "rb") as fh:
            magic = fh.read(4)
    except OSError as e:
        raise RayTreeError(f"{path}: cannot read ({e.strerror})") from None
    if magic == b"SWRT":  # specwarp.wire.format.MAGIC
        raise RayTreeError(f"{path}: this is a wire frame, not a ray tree EXR; convert it first with "
                           f"`specwarp decode {path} -o tree.exr`")
    if magic != b"\x76\x2f\x31\x01":
        raise RayTreeError(f"{path}: not an OpenEXR file (bad magic number)")
    try:
        with OpenEXR.File(path, separate_channels=True, header_only=True) as f:
            return dict(f.header())
    except Exception as e:
        raise RayTreeError(f"{path}: unreadable OpenEXR header ({e})") from None


def _parse_tree_header(path: str, hdr: dict) -> tuple[dict, Camera, MaterialTable, list[str]]:
    """The specwarp header attribute: ``(its JSON, camera, material table, node list)``, checked
    against the EXR's size."""
    raw = hdr.get(HEADER_KEY)
    if raw is None:
        raise RayTreeError(f"{path}: not a specwarp ray tree (no '{HEADER_KEY}' header attribute)")
    if isinstance(raw, bytes):
        raw = raw.decode("utf-8", "replace")
    try:
        meta = json.loads(str(raw))
    except json.JSONDecodeError as e:
        raise RayTreeError(f"{path}: header '{HEADER_KEY}' is not valid JSON ({e.msg})") from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise RayTreeError(f"{path}: header '{HEADER_KEY}': expected format {FORMAT!r}")
    if meta.get("version") != VERSION:
        raise RayTreeError(f"{path}: header version: expected {VERSION}, got {meta.get('version')!r}")
    try:
        camera = Camera.from_dict(meta.get("camera"), source="header camera")
    except CameraError as e:
        raise RayTreeError(f"{path}: {e}") from None
    materials = MaterialTable.from_list(meta.get("materials"))
    node_list = meta.get("nodes")
    if not isinstance(node_list, list) or not all(isinstance(p, str) and _PATH_RE.match(p) for p in node_list):
        raise RayTreeError(f"{path}: header nodes: expected a list of node paths, got {node_list!r}")
    if meta.get("depth_kind") != DEPTH_KIND:
        raise RayTreeError(f"{path}: header depth_kind: expected {DEPTH_KIND!r}, got {meta.get('depth_kind')!r}")
    h, w = camera.shape
    if h * w > MAX_PIXELS:
        raise RayTreeError(f"{path}: image size {w}x{h} exceeds the limit of {MAX_PIXELS} pixels")
    dw = hdr.get("dataWindow")
    if dw is not None:
        try:
            (x0, y0), (x1, y1) = dw
            if (x1 - x0 + 1, y1 - y0 + 1) != (w, h):
                raise RayTreeError(
                    f"{path}: data window {x1 - x0 + 1}x{y1 - y0 + 1} does not match camera size {w}x{h}"
                )
        except (TypeError, ValueError):
            pass
    return meta, camera, materials, node_list


def _read_channels(path: str) -> dict[str, np.ndarray]:
    import OpenEXR

    try:
        with OpenEXR.File(path, separate_channels=True) as f:
            return {k: np.asarray(v.pixels) for k, v in f.channels().items()}
    except Exception as e:
        raise RayTreeError(f"{path}: unreadable OpenEXR pixel data (truncated or corrupt: {e})") from None


def _planes_from_channels(path: str, chans: dict, node_list: list[str], h: int, w: int) -> tuple[dict, dict, dict]:
    """``(nodes, material, delta)`` from the EXR channels; every channel present, of the right
    shape, and none unknown."""
    expected = set()
    for p in node_list:
        expected |= {f"{p}.{c}" for c in ("R", "G", "B", "Z", "valid")}
    missing = sorted(expected - set(chans))
    if missing:
        raise RayTreeError(f"{path}: missing channels {missing[:6]}{' ...' if len(missing) > 6 else ''}")

    def get(name: str) -> np.ndarray:
        a = chans[name]
        if a.shape != (h, w):
            raise RayTreeError(f"{path}: channel {name}: expected shape {(h, w)}, got {a.shape}")
        return a.astype(np.float32)

    nodes = {}
    for p in node_list:
        rgb = np.stack([get(f"{p}.{c}") for c in "RGB"], axis=-1)
        v = get(f"{p}.valid")
        if not np.isin(v, (0.0, 1.0)).all():
            raise RayTreeError(f"{path}: channel {p}.valid: expected 0 or 1")
        nodes[p] = Node(rgb, get(f"{p}.Z"), v > 0.5)
    material = {}
    for p in node_list:
        name = "material" if p == "D" else f"{p}.material"
        if name in chans:
            material[p] = get(name)
    delta = {p: chans[f"{p}.delta"].astype(np.float32) for p in node_list if f"{p}.delta" in chans}
    for p, d in delta.items():
        if d.shape != (h, w):
            raise RayTreeError(f"{path}: channel {p}.delta: expected shape {(h, w)}, got {d.shape}")
    unknown = set(chans) - expected - {"material"} - {f"{p}.material" for p in node_list} - {f"{p}.delta" for p in node_list}
    if unknown:
        raise RayTreeError(f"{path}: unexpected channels {sorted(unknown)[:6]}")
    return nodes, material, delta
