"""The ray-tree renderer (docs/conventions.md §5) on Mitsuba 3 / Dr.Jit, and the ground-truth composite.

Per pixel one primary ray through the pixel centre starts **at the eye** (not on the near plane as
Mitsuba's sensor does), so the root ``Z`` is the exact Euclidean ray length. Every hit is classified
through a per-shape material table (:func:`~specwarp.server.scenes.build_material_table`) into the
kinds of docs/conventions.md §3, and the tree is built one level at a time on the whole image (one wavefront per
node; a Python loop over tree nodes only):

* **local (diffuse) radiance** of a hit: diffuse and plastic bases are shaded with their diffuse
  reflectance ``ρ`` (``bsdf.eval_diffuse_reflectance``) as ``ρ/π · Σ_lights cos · E · V`` over the
  delta lights (point, spot, directional; shadow rays pass through dielectric interfaces unattenuated,
  so that a pool floor is lit), plus ``ρ · ambient`` (built-ins) or, for XML scenes, sampled direct
  light from area and environment emitters; with ``gi=True`` an ``spp``-sample cosine-weighted
  estimate of indirect light (Mitsuba's ``path`` integrator from the hit) replaces the ambient term.
  Conductor and dielectric hits have no local radiance; a ray that leaves the scene sees the
  environment.
* **children** (R, T) follow the material rules: mirror reflection; Snell refraction on the correct
  side (η inverted when the ray exits; total internal reflection: no T, ``w_R = 1``); thin dielectrics
  transmit undeviated. Child radiance carries the product of the filter colours
  (``specular_reflectance`` / ``specular_transmittance``) along its path, never the Fresnel weight.
* a **leaf** node carries the full radiance of its subtree: specular paths are followed recursively
  (up to ``max_bounces``, branches whose weight falls below ``prune`` are dropped) with
  ``L = local + Σ w_c · L_c``, compacting the active lanes per branch with ``dr.compress``. Its
  ``material`` index (of the surface its ray hit) is written too, like an internal node's: a leaf
  whose hit is specular carries view-dependent radiance that its Z cannot reproject.

The composite ``I = D + w_R·R + w_T·T`` (recursively) with the exact normals is the ground truth of
the view.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from ..camera import Camera
from ..errors import CameraError, SceneError
from ..raytree import Node, RayTree, all_paths, child_path, parent_of
from .tracer import Tracer, primary_rays, spawn_along

__all__ = ["RenderResult", "render", "render_composite", "composite_from_nodes", "primary_rays", "MAX_DEPTH"]

MAX_DEPTH = 4


@dataclass
class RenderResult:
    """The output of :func:`render`.

    Attributes:
        tree: the RGBZ ray tree (docs/conventions.md §3).
        composite: (H, W, 3) float32, ``D + w_R·R + w_T·T`` recursively with the exact weights: the
            ground-truth image of the view.
        normals: {path: (H, W, 3) float32} exact unit shading normal at each node's hit, oriented
            towards the incoming ray (zero where the node is invalid or its ray left the scene).
        weights: {path: (H, W, 3) float32} exact Fresnel weight of each non-root node (0 where invalid).
        positions: {path: (H, W, 3) float32} world hit point of each node (0 where invalid / +inf).
        cos_theta: {path: (H, W) float32} signed cosine between the direction towards the viewer and
            the surface's *outward* normal at each internal node's hit (negative: the ray hit the
            surface from the interior side), as used for its children's weights.
        seconds: wall-clock time of the whole call (kernels, transfers to NumPy, tree validation).
        spp, gi: shading settings used.
    """

    tree: RayTree
    composite: np.ndarray
    normals: dict[str, np.ndarray]
    weights: dict[str, np.ndarray]
    positions: dict[str, np.ndarray] = field(default_factory=dict)
    cos_theta: dict[str, np.ndarray] = field(default_factory=dict)
    seconds: float = 0.0
    spp: int = 1
    gi: bool = False


class _Planes:
    """What :func:`render` collects per node, as NumPy arrays (see :class:`RenderResult`)."""

    def __init__(self) -> None:
        self.nodes: dict[str, Node] = {}
        self.material, self.normals, self.weights, self.positions, self.cos_theta = {}, {}, {}, {}, {}


def _to_np(x, h: int, w: int, c: int | None = None) -> np.ndarray:
    a = np.asarray(x.numpy() if hasattr(x, "numpy") else x)
    if c is None:
        return a.reshape(h, w).copy()
    # Color3f/Vector3f .numpy() gives (3, N) or (N, 3) depending on version
    if a.shape[0] == c and a.ndim == 2 and a.shape[1] == h * w:
        a = a.T
    return np.ascontiguousarray(a.reshape(h, w, c), dtype=np.float32)


def _validate(scene, camera, depth, spp) -> None:
    from .scenes.scene import Scene

    if not isinstance(scene, Scene):
        raise SceneError(f"scene: expected a specwarp.server.Scene (from load_scene), got {type(scene).__name__}")
    if not isinstance(camera, Camera):
        raise CameraError(f"camera: expected a specwarp.camera.Camera, got {type(camera).__name__}")
    if not isinstance(depth, (int, np.integer)) or not 0 <= int(depth) <= MAX_DEPTH:
        raise SceneError(f"depth: expected an integer in [0, {MAX_DEPTH}], got {depth!r}")
    if not isinstance(spp, (int, np.integer)) or int(spp) < 1 or int(spp) > 4096:
        raise SceneError(f"spp: expected an integer in [1, 4096], got {spp!r}")


def render(scene, camera: Camera, depth: int = 1, spp: int = 1, gi: bool = False, *,
           max_bounces: int = 8, prune: float = 1e-3, seed: int = 0, gi_depth: int = 4, progress=None) -> RenderResult:
    """Render the RGBZ ray tree of ``camera``'s view of ``scene`` and its ground-truth composite.

    Args:
        scene: from :func:`~specwarp.server.load_scene`.
        camera: the view (any size; principal point honoured).
        depth: tree depth (1 = D, R, T as in the paper; up to 4).
        spp: samples per pixel of the diffuse GI estimate (``gi=True``) or of sampled area /
            environment light (XML scenes); built-ins with ``gi=False`` are noise-free.
        gi: add path-traced diffuse global illumination (replaces the analytic ambient term).
        max_bounces: cap of the specular recursion below the leaves (then local radiance only).
        prune: drop specular branches whose accumulated weight·filter (max channel) is below this.
        seed: sampler seed (renders are deterministic for a given seed).
        progress: optional callable ``progress(done_nodes, total_nodes)``.

    Returns:
        :class:`RenderResult`.
    """
    _validate(scene, camera, depth, spp)
    from ..memory import check as check_memory

    depth = int(depth)
    check_memory("render", camera.width, camera.height, depth)  # refuse (MemoryLimitError) rather than be killed by the OS
    t0 = time.perf_counter()
    ig = Tracer(scene, spp, gi, max_bounces, prune, seed, gi_depth)
    out, composite = _trace_tree(ig, camera, depth, max_bounces, progress)
    meta = {
        "scene": scene.name,
        "renderer": "specwarp.server",
        "depth": depth,
        "spp": int(spp),
        "gi": bool(gi),
        "max_bounces": int(max_bounces),
    }
    tree = RayTree(camera=camera, nodes=out.nodes, material=out.material, materials=scene.materials, meta=meta)
    seconds = time.perf_counter() - t0
    tree.meta["render_seconds"] = round(seconds, 4)
    return RenderResult(tree=tree, composite=composite, normals=out.normals, weights=out.weights, positions=out.positions,
                        cos_theta=out.cos_theta, seconds=seconds, spp=int(spp), gi=bool(gi))


def _trace_tree(ig: Tracer, camera: Camera, depth: int, max_bounces: int, progress) -> tuple[_Planes, np.ndarray]:
    """The tree one node at a time (one wavefront per node, in :func:`~specwarp.raytree.all_paths`
    order): ``(per-node planes, composite)``."""
    import drjit as dr
    import mitsuba as mi

    H, W = camera.height, camera.width
    o, d = primary_rays(camera)
    n_px = W * H
    ray0 = mi.Ray3f(o + dr.zeros(mi.Vector3f, n_px), d)
    paths = all_paths(depth)
    # per node: ray, active lanes, parent hit point, path filter, own weight, pruning weight,
    # product of the weights from the root (for the composite)
    one = mi.Color3f(1.0)
    pending: dict[str, tuple] = {"D": (ray0, dr.full(mi.Bool, True, n_px), None, one, one, one, one)}
    comp = dr.zeros(mi.Color3f, n_px)
    out = _Planes()
    for i, p in enumerate(paths):
        if p not in pending:
            continue
        comp += _trace_node(ig, p, pending, depth, max_bounces, out, H, W)  # I = D + w_R·R + w_T·T, recursively
        if progress is not None:
            progress(i + 1, len(paths))
    return out, _to_np(comp, H, W, 3)


def _trace_node(ig: Tracer, p: str, pending: dict, depth: int, max_bounces: int, out: _Planes, H: int, W: int):
    """Trace node ``p`` (its state popped from ``pending``), queue its children's states, store its
    planes in ``out``; returns its contribution to the composite (weight product · radiance)."""
    import drjit as dr

    ray, active, parent_p, filt, w_node, thr, wprod = pending.pop(p)
    si, hit, mat, kind = ig.intersect(ray, active)
    if parent_p is None:
        z = dr.select(hit, si.t, dr.inf)
    else:
        z = dr.select(hit, dr.norm(si.p - parent_p), dr.inf)
    z = dr.select(active, z, dr.inf)
    nrm = si.sh_frame.n
    nrm = dr.select(dr.dot(nrm, ray.d) > 0, -nrm, nrm)
    nrm = dr.select(hit, nrm, 0.0)
    level = 0 if p == "D" else len(p)
    if level < depth:
        rgb = filt * ig.local(si, ray.d, hit, kind)
        ch, cos_i = ig.children(si, ray.d, hit, mat, kind)
        for ev in ("R", "T"):
            act, cdir, w, cf = ch[ev]
            act = act & active
            cray = spawn_along(si, cdir)
            w_c = dr.select(act, w, 0.0)
            pending[child_path(p, ev)] = (cray, act, si.p, filt * cf, w_c, thr * w * cf, wprod * w_c)
        out.cos_theta[p] = _to_np(dr.select(hit, cos_i, 0.0), H, W)
    else:
        rgb = filt * ig.radiance_si(si, ray.d, hit, mat, kind, max_bounces, thr)
    # a leaf also carries the material of the surface its ray hit (depth 0: the root's): the
    # client needs to know when a leaf's radiance is itself view-dependent (its collapsed subtree
    # is specular), since such a leaf cannot be reprojected from its Z
    out.material[p] = _to_np(mat, H, W).astype(np.int32)
    rgb = dr.select(active, rgb, 0.0)
    contribution = wprod * rgb
    dr.eval(rgb, z, nrm)
    valid = _to_np(active, H, W).astype(bool)
    out.nodes[p] = Node(_to_np(rgb, H, W, 3), _to_np(z, H, W).astype(np.float32), valid)
    out.normals[p] = _to_np(nrm, H, W, 3)
    out.positions[p] = _to_np(dr.select(hit, si.p, 0.0), H, W, 3)
    if p != "D":
        out.weights[p] = _to_np(w_node, H, W, 3)
    return contribution


def composite_from_nodes(tree: RayTree, weights: dict[str, np.ndarray]) -> np.ndarray:
    """``I = Σ_p (Π weights along p) · rgb_p`` over valid nodes (= D + w_R·R + w_T·T recursively)."""
    h, w = tree.shape
    out = np.zeros((h, w, 3), np.float64)
    acc: dict[str, np.ndarray] = {}
    for p in tree.paths:
        n = tree.nodes[p]
        if p == "D":
            a = np.ones((h, w, 3))
        else:
            a = acc[parent_of(p)] * weights[p]
        a = np.where(n.valid[..., None], a, 0.0)
        acc[p] = a
        out += a * n.rgb
    return out.astype(np.float32)


def render_composite(scene, camera: Camera, depth: int = 1, spp: int = 1, gi: bool = False, **kw) -> np.ndarray:
    """The ground-truth image (H, W, 3) float32 of ``camera``'s view (see :func:`render`)."""
    return render(scene, camera, depth=depth, spp=spp, gi=gi, **kw).composite
