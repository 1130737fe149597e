"""The ray-tree renderer (DESIGN §5) on Mitsuba 3 / Dr.Jit, and the ground-truth composite.

Per pixel one primary ray through the pixel centre starts **at the eye** (not on the near plane as
Mitsuba's sensor does), so the root ``Z`` is the exact Euclidean ray length. Every hit is classified
through a per-shape material table (:func:`~specwarp.server.scenes.build_material_table`) into the
kinds of DESIGN §3, and the tree is built one level at a time on the whole image (one wavefront per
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
  ``L = local + Σ w_c · L_c``, compacting the active lanes per branch with ``dr.compress``.

The composite ``I = D + w_R·R + w_T·T`` (recursively) with the exact normals is the ground truth of
the view.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..camera import Camera
from ..errors import CameraError, SceneError
from ..materials import KINDS
from ..raytree import Node, RayTree, all_paths, child_path, parent_of

K_DIFFUSE, K_CONDUCTOR, K_DIELECTRIC, K_THIN, K_PLASTIC = (KINDS.index(k) for k in ("diffuse", "conductor", "dielectric", "thindielectric", "plastic"))
MAX_DEPTH = 4


@dataclass
class RenderResult:
    """The output of :func:`render`.

    Attributes:
        tree: the RGBZ ray tree (DESIGN §3).
        composite: (H, W, 3) float32, ``D + w_R·R + w_T·T`` recursively with the exact weights: the
            ground-truth image of the view.
        normals: {path: (H, W, 3) float32} exact unit shading normal at each node's hit, oriented
            towards the incoming ray (zero where the node is invalid or its ray left the scene).
        weights: {path: (H, W, 3) float32} exact Fresnel weight of each non-root node (0 where invalid).
        positions: {path: (H, W, 3) float32} world hit point of each node (0 where invalid / +inf).
        cos_theta: {path: (H, W) float32} signed cosine between the direction towards the viewer and
            the surface's *outward* normal at each internal node's hit (negative: the ray hit the
            surface from the interior side), as used for its children's weights.
        seconds: wall-clock render time (synchronised).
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


# ---------------------------------------------------------------------------------- kernel tables
class _Tables:
    """Dr.Jit copies of the material table and the shape -> material map (built once per scene)."""

    def __init__(self, scene) -> None:
        import drjit as dr
        import mitsuba as mi

        mats = scene.materials
        arr = mats.arrays()
        n_ids = (max(scene.shape_materials) + 1) if scene.shape_materials else 1
        smap = np.zeros(n_ids + 1, np.uint32)
        for sid, idx in scene.shape_materials.items():
            smap[sid] = idx
        self.shape_to_mat = mi.UInt32(smap)
        self.kind = mi.UInt32(arr["kind"].astype(np.uint32))
        self.eta = mi.Float(arr["eta"])
        self.perfect = mi.Bool(arr["perfect"].astype(bool))
        self.cond_eta = mi.Color3f(*[mi.Float(arr["cond_eta"][:, i]) for i in range(3)])
        self.cond_k = mi.Color3f(*[mi.Float(arr["cond_k"][:, i]) for i in range(3)])
        sr = np.array([m.specular_reflectance for m in mats], np.float32)
        st = np.array([m.specular_transmittance for m in mats], np.float32)
        self.spec_r = mi.Color3f(*[mi.Float(sr[:, i]) for i in range(3)])
        self.spec_t = mi.Color3f(*[mi.Float(st[:, i]) for i in range(3)])
        emitters = list(scene.mi_scene.emitters())
        self.delta_emitters = [e for e in emitters if mi.has_flag(e.flags(), mi.EmitterFlags.Delta)]
        self.other_emitters = [e for e in emitters if not mi.has_flag(e.flags(), mi.EmitterFlags.Delta)]
        amb = scene.ambient
        self.ambient = mi.Color3f(*amb) if amb is not None else None
        self._gi = None

    def gi_integrator(self, max_depth: int):
        import mitsuba as mi

        if self._gi is None or self._gi[0] != max_depth:
            self._gi = (max_depth, mi.load_dict({"type": "path", "max_depth": int(max_depth), "hide_emitters": False}))
        return self._gi[1]


def _tables(scene):
    if scene._kernel_tables is None:
        scene._kernel_tables = _Tables(scene)
    return scene._kernel_tables


# ---------------------------------------------------------------------------------- Fresnel in Dr.Jit
def fresnel_conductor_dr(cos_theta_i, eta, k):
    """Conductor Fresnel reflectance (same formula as :func:`specwarp.materials.fresnel_conductor`),
    ``cos_theta_i``: Float, ``eta``/``k``: Color3f -> Color3f."""
    import drjit as dr

    c = dr.clip(dr.abs(cos_theta_i), 0.0, 1.0)
    c2 = c * c
    s2 = 1.0 - c2
    n2, k2 = eta * eta, k * k
    t0 = n2 - k2 - s2
    a2b2 = dr.sqrt(dr.maximum(t0 * t0 + 4.0 * n2 * k2, 0.0))
    t1 = a2b2 + c2
    a = dr.sqrt(dr.maximum(0.5 * (a2b2 + t0), 0.0))
    t2 = 2.0 * c * a
    rs = (t1 - t2) / (t1 + t2)
    t3 = c2 * a2b2 + s2 * s2
    t4 = t2 * s2
    rp = rs * (t3 - t4) / (t3 + t4)
    return 0.5 * (rp + rs)


def fresnel_dielectric_dr(cos_theta_i, eta):
    """Dielectric Fresnel ``(F, cos_theta_t, eta_ti)`` via ``mi.fresnel`` (signed cosine convention
    of :func:`specwarp.materials.fresnel_dielectric`)."""
    import mitsuba as mi

    F, cos_t, _eta_it, eta_ti = mi.fresnel(cos_theta_i, eta)
    return F, cos_t, eta_ti


# ---------------------------------------------------------------------------------- the integrator
class _Integrator:
    def __init__(self, scene, spp: int, gi: bool, max_bounces: int, prune: float, seed: int, gi_depth: int) -> None:
        import mitsuba as mi

        self.scene = scene
        self.ms = scene.mi_scene
        self.tab = _tables(scene)
        self.spp = int(spp)
        self.gi = bool(gi)
        self.max_bounces = int(max_bounces)
        self.prune = float(prune)
        self.seed = int(seed)
        self.gi_depth = int(gi_depth)
        self._calls = 0
        self.env = self.ms.environment()

    # ------------------------------------------------------------ helpers
    def _sampler(self, n: int):
        import mitsuba as mi

        s = mi.load_dict({"type": "independent"})
        s.seed(self.seed * 7919 + self._calls, n)
        self._calls += 1
        return s

    def intersect(self, ray, active):
        """-> (si, hit, material index, kind)."""
        import drjit as dr
        import mitsuba as mi

        si = self.ms.ray_intersect(ray, active)
        hit = active & si.is_valid()
        sid = dr.reinterpret_array(mi.UInt32, si.shape)
        mat = dr.gather(mi.UInt32, self.tab.shape_to_mat, sid, hit)
        mat = dr.select(hit, mat, 0)
        kind = dr.gather(mi.UInt32, self.tab.kind, mat, hit)
        kind = dr.select(hit, kind, K_DIFFUSE)
        return si, hit, mat, kind

    def _visibility(self, si, target, active):
        """Shadow rays towards ``target`` that pass through dielectric interfaces (up to 4)."""
        import drjit as dr
        import mitsuba as mi

        ray = si.spawn_ray_to(target)
        vis = mi.Bool(active)
        alive = mi.Bool(active)
        for _ in range(4):
            s2 = self.ms.ray_intersect(ray, alive)
            h2 = alive & s2.is_valid()
            sid = dr.reinterpret_array(mi.UInt32, s2.shape)
            m2 = dr.gather(mi.UInt32, self.tab.shape_to_mat, sid, h2)
            k2 = dr.gather(mi.UInt32, self.tab.kind, m2, h2)
            passes = h2 & ((k2 == K_DIELECTRIC) | (k2 == K_THIN))
            vis &= ~(h2 & ~passes)
            alive = passes
            nxt = s2.spawn_ray_to(target)
            ray = mi.Ray3f(dr.select(alive, nxt.o, ray.o), dr.select(alive, nxt.d, ray.d), dr.select(alive, nxt.maxt, ray.maxt), ray.time, ray.wavelengths)
        return vis

    def local(self, si, d, hit, kind):
        """Local (view-independent diffuse) radiance of each lane: Color3f."""
        import drjit as dr
        import mitsuba as mi

        L = mi.Color3f(0.0)
        # rays that left the scene see the environment
        miss = ~hit
        if self.env is not None:
            L += dr.select(miss, self.env.eval(si, miss), 0.0)
        # emitters hit directly (area lights of XML scenes)
        em = si.emitter(self.ms, hit)
        L += dr.select(hit, em.eval(si, hit), 0.0)
        shade = hit & ((kind == K_DIFFUSE) | (kind == K_PLASTIC))
        if not dr.any(shade):
            return L
        bsdf = si.bsdf()
        rho = bsdf.eval_diffuse_reflectance(si, shade)
        n = si.sh_frame.n
        n = dr.select(dr.dot(n, -d) < 0, -n, n)  # towards the viewer
        E = mi.Color3f(0.0)
        for e in self.tab.delta_emitters:
            ds, w = e.sample_direction(si, mi.Point2f(0.5, 0.5), shade)
            cos = dr.dot(n, ds.d)
            ok = shade & (cos > 0) & (ds.pdf > 0)
            vis = self._visibility(si, ds.p, ok)
            E += dr.select(vis, w * cos, 0.0)
        if not self.gi and self.scene.light_with_environment and self.tab.other_emitters:
            ns = max(self.spp, 16)
            sampler = self._sampler(dr.width(hit))
            for e in self.tab.other_emitters:
                acc = mi.Color3f(0.0)
                for _ in range(ns):
                    ds, w = e.sample_direction(si, sampler.next_2d(shade), shade)
                    cos = dr.dot(n, ds.d)
                    ok = shade & (cos > 0) & (ds.pdf > 0)
                    vis = self._visibility(si, ds.p, ok)
                    acc += dr.select(vis, w * cos, 0.0)
                E += acc / ns
        Lr = rho * E * (1.0 / math.pi)
        if self.gi:
            integ = self.tab.gi_integrator(self.gi_depth)
            sampler = self._sampler(dr.width(hit))
            frame = mi.Frame3f(n)
            acc = mi.Color3f(0.0)
            for _ in range(self.spp):
                wo = mi.warp.square_to_cosine_hemisphere(sampler.next_2d(shade))
                ray = si.spawn_ray(frame.to_world(wo))
                Li, _valid, _aov = integ.sample(self.ms, sampler, ray, None, shade)
                acc += dr.select(shade, mi.Color3f(Li), 0.0)
                sampler.advance()
            Lr += rho * acc / self.spp
        elif self.tab.ambient is not None:
            Lr += rho * self.tab.ambient
        L += dr.select(shade, Lr, 0.0)
        return L

    def children(self, si, d, hit, mat, kind):
        """The specular children of each lane: {event: (active, direction, weight Color3f, filter Color3f)},
        plus the signed cosine with the outward normal."""
        import drjit as dr
        import mitsuba as mi

        t = self.tab
        n = si.sh_frame.n  # outward (the shape's orientation)
        wi = -d
        cos_i = dr.dot(wi, n)
        eta = dr.gather(mi.Float, t.eta, mat, hit)
        spec_r = dr.gather(mi.Color3f, t.spec_r, mat, hit)
        spec_t = dr.gather(mi.Color3f, t.spec_t, mat, hit)
        r_dir = dr.normalize(d - 2.0 * dr.dot(d, n) * n)
        is_cond = hit & (kind == K_CONDUCTOR)
        is_diel = hit & (kind == K_DIELECTRIC)
        is_thin = hit & (kind == K_THIN)
        is_plas = hit & (kind == K_PLASTIC)
        # conductor
        perfect = dr.gather(mi.Bool, t.perfect, mat, hit)
        ce = dr.gather(mi.Color3f, t.cond_eta, mat, hit)
        ck = dr.gather(mi.Color3f, t.cond_k, mat, hit)
        w_cond = dr.select(perfect, mi.Color3f(1.0), fresnel_conductor_dr(cos_i, ce, ck))
        # dielectric (signed cosine: eta inverted when the ray leaves the medium)
        F, cos_t, eta_ti = fresnel_dielectric_dr(cos_i, eta)
        sin2_t = (1.0 - cos_i * cos_i) * eta_ti * eta_ti
        tir = sin2_t >= 1.0
        F = dr.select(tir, 1.0, F)
        t_dir = dr.normalize(n * (cos_i * eta_ti + cos_t) - wi * eta_ti)
        # thin dielectric
        Fa, _, _ = fresnel_dielectric_dr(dr.abs(cos_i), eta)
        r_thin = Fa + (1.0 - Fa) * (1.0 - Fa) * Fa / dr.maximum(1.0 - Fa * Fa, 1e-12)
        wR = dr.select(is_cond, w_cond, mi.Color3f(dr.select(is_thin, r_thin, F)))
        wT = mi.Color3f(dr.select(is_thin, 1.0 - r_thin, 1.0 - F))
        out = {
            "R": (is_cond | is_diel | is_thin | is_plas, r_dir, wR, spec_r),
            "T": ((is_diel & ~tir) | is_thin, dr.select(is_thin, d, t_dir), wT, spec_t),
        }
        return out, cos_i

    # ------------------------------------------------------------ full radiance (leaves)
    def radiance_si(self, si, d, hit, mat, kind, bounces_left: int, thr):
        """Full radiance of compacted lanes with hits ``si``: local + Σ w · filter · L(child)."""
        import drjit as dr
        import mitsuba as mi

        L = self.local(si, d, hit, kind)
        if bounces_left <= 0:
            return L
        ch, _ = self.children(si, d, hit, mat, kind)
        for ev in ("R", "T"):
            act, cdir, w, filt = ch[ev]
            contrib = w * filt
            need = act & (dr.max(thr * contrib) > self.prune)
            dr.eval(need)
            if not dr.any(need):
                continue
            idx = dr.compress(need)
            ray = si.spawn_ray(cdir)
            ray_c = dr.gather(mi.Ray3f, ray, idx)
            thr_c = dr.gather(mi.Color3f, thr * contrib, idx)
            si_c, hit_c, mat_c, kind_c = self.intersect(ray_c, mi.Bool(True))
            Lc = self.radiance_si(si_c, ray_c.d, hit_c, mat_c, kind_c, bounces_left - 1, thr_c)
            full = dr.zeros(mi.Color3f, dr.width(need))
            dr.scatter(full, Lc, idx)
            L += contrib * full
            dr.eval(L)
        return L


def _to_np(x, h: int, w: int, c: int | None = None) -> np.ndarray:
    import drjit as dr

    a = np.asarray(x.numpy() if hasattr(x, "numpy") else x)
    if c is None:
        return a.reshape(h, w).copy()
    # Color3f/Vector3f .numpy() gives (3, N) or (N, 3) depending on version
    if a.shape[0] == c and a.ndim == 2 and a.shape[1] == h * w:
        a = a.T
    return np.ascontiguousarray(a.reshape(h, w, c), dtype=np.float32)


def primary_rays(camera: Camera):
    """(origin Point3f, unit direction Vector3f) for every pixel centre (row-major, y down), in Dr.Jit;
    the camera enters as opaque arrays (no recompilation per pose)."""
    import drjit as dr
    import mitsuba as mi

    W, H = camera.width, camera.height
    f, cx, cy = camera.intrinsics()
    m = camera.world_to_cam
    idx = dr.arange(mi.UInt32, W * H)
    x = mi.Float(idx % W) + 0.5
    y = mi.Float(idx // W) + 0.5
    fo = dr.opaque(mi.Float, 1.0 / f)
    cxo = dr.opaque(mi.Float, cx)
    cyo = dr.opaque(mi.Float, cy)
    xc = (x - cxo) * fo
    yc = (cyo - y) * fo
    right = dr.opaque(mi.Vector3f, m[0, :3].tolist())
    up = dr.opaque(mi.Vector3f, m[1, :3].tolist())
    back = dr.opaque(mi.Vector3f, m[2, :3].tolist())
    d = dr.normalize(xc * right + yc * up - back)
    o = dr.opaque(mi.Point3f, camera.eye.tolist())
    return o, d


def _validate(scene, camera, depth, spp) -> None:
    from .scenes import Scene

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
    import drjit as dr
    import mitsuba as mi

    depth = int(depth)
    H, W = camera.height, camera.width
    t0 = time.perf_counter()
    ig = _Integrator(scene, spp, gi, max_bounces, prune, seed, gi_depth)
    o, d = primary_rays(camera)
    n_px = W * H
    ray0 = mi.Ray3f(o + dr.zeros(mi.Vector3f, n_px), d)

    paths = all_paths(depth)
    # per node state: ray, active, parent point, path filter, accumulated weight
    pending: dict[str, tuple] = {"D": (ray0, dr.full(mi.Bool, True, n_px), None, mi.Color3f(1.0), mi.Color3f(1.0), mi.Color3f(1.0))}
    nodes: dict[str, Node] = {}
    material: dict[str, np.ndarray] = {}
    normals: dict[str, np.ndarray] = {}
    weights: dict[str, np.ndarray] = {}
    positions: dict[str, np.ndarray] = {}
    cos_out: dict[str, np.ndarray] = {}
    for i, p in enumerate(paths):
        if p not in pending:
            continue
        ray, active, parent_p, filt, w_node, thr = pending.pop(p)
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
                cray = si.spawn_ray(cdir)
                pending[child_path(p, ev)] = (cray, act, si.p, filt * cf, dr.select(act, w, 0.0), thr * w * cf)
            cos_out[p] = _to_np(dr.select(hit, cos_i, 0.0), H, W)
            material[p] = _to_np(mat, H, W).astype(np.int32)
        else:
            rgb = filt * ig.radiance_si(si, ray.d, hit, mat, kind, max_bounces, thr)
            if p == "D":  # depth 0: a plain RGBZ image, still with its material index
                material[p] = _to_np(mat, H, W).astype(np.int32)
        rgb = dr.select(active, rgb, 0.0)
        dr.eval(rgb, z, nrm)
        valid = _to_np(active, H, W).astype(bool)
        nodes[p] = Node(_to_np(rgb, H, W, 3), _to_np(z, H, W).astype(np.float32), valid)
        normals[p] = _to_np(nrm, H, W, 3)
        positions[p] = _to_np(dr.select(hit, si.p, 0.0), H, W, 3)
        if p != "D":
            weights[p] = _to_np(w_node, H, W, 3)
        if progress is not None:
            progress(i + 1, len(paths))
    dr.sync_thread()
    seconds = time.perf_counter() - t0
    meta = {
        "scene": scene.name,
        "renderer": "specwarp.server",
        "depth": depth,
        "spp": int(spp),
        "gi": bool(gi),
        "max_bounces": int(max_bounces),
        "render_seconds": round(seconds, 4),
    }
    tree = RayTree(camera=camera, nodes=nodes, material=material, materials=scene.materials, meta=meta)
    comp = composite_from_nodes(tree, weights)
    return RenderResult(tree=tree, composite=comp, normals=normals, weights=weights, positions=positions,
                        cos_theta=cos_out, seconds=seconds, spp=int(spp), gi=bool(gi))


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
