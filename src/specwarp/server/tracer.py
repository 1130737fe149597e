"""The renderer's wavefront kernels on Mitsuba 3 / Dr.Jit (docs/conventions.md §5): primary rays
from the eye, intersection and material lookup, local (diffuse) radiance, the specular children
with their Fresnel weights (:mod:`specwarp.materials`), and the full radiance of a leaf."""
from __future__ import annotations

import math

from ..camera import Camera
from ..materials import KINDS, fresnel_conductor_dr, fresnel_dielectric_dr, thin_dielectric_dr
from .tables import tables

K_DIFFUSE, K_CONDUCTOR, K_DIELECTRIC, K_THIN, K_PLASTIC = (KINDS.index(k) for k in ("diffuse", "conductor", "dielectric", "thindielectric", "plastic"))


class Tracer:
    """The kernels of one :func:`~specwarp.server.render` call (its scene, shading settings and seed)."""

    def __init__(self, scene, spp: int, gi: bool, max_bounces: int, prune: float, seed: int, gi_depth: int) -> None:
        self.scene = scene
        self.ms = scene.mi_scene
        self.tab = tables(scene)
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

        import drjit as dr

        s = mi.load_dict({"type": "independent"})
        # the seed is data (opaque), not a literal: a new seed or call must not recompile kernels
        s.seed(dr.opaque(mi.UInt32, (self.seed * 7919 + self._calls) & 0xFFFFFFFF), n)
        self._calls += 1
        return s

    def intersect(self, ray, active):
        """-> (si, hit, material index, kind)."""
        import drjit as dr
        import mitsuba as mi

        si = self.ms.ray_intersect(ray, mi.RayFlags.All, False, active)
        # materialise the interaction once: otherwise every later kernel that reads a field of
        # ``si`` would re-run the ray trace and the shape's surface-interaction virtual call
        dr.eval(si)
        hit = active & si.is_valid()
        sid = dr.reinterpret_array(mi.UInt32, si.shape)
        mat = dr.gather(mi.UInt32, self.tab.shape_to_mat, sid, hit)
        mat = dr.select(hit, mat, 0)
        kind = dr.gather(mi.UInt32, self.tab.kind, mat, hit)
        kind = dr.select(hit, kind, K_DIFFUSE)
        dr.eval(hit, mat, kind)
        return si, hit, mat, kind

    def _visibility(self, si, target, active):
        """Shadow rays towards ``target``; dielectric interfaces do not block them (so that the floor
        of a pool is lit): they are traced in a scene of the opaque shapes."""
        ray = si.spawn_ray_to(target)
        return active & ~self.tab.shadow_scene.ray_test(ray, active)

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
            Lr += rho * self._indirect(si, n, shade)
        elif self.tab.ambient is not None:
            Lr += rho * self.tab.ambient
        L += dr.select(shade, Lr, 0.0)
        return L

    def _indirect(self, si, n, shade):
        """Cosine-weighted ``spp``-sample estimate of the incident radiance E/π at each shading lane,
        ``(1/N) Σ L_i(ω_k)``, with ``L_i`` from Mitsuba's ``path`` integrator. All samples of all
        lanes form one wavefront (chunked to about 2^21 paths)."""
        import drjit as dr
        import mitsuba as mi

        integ = self.tab.gi_integrator(self.gi_depth)
        idx = dr.compress(shade)
        m = dr.width(idx)
        acc = dr.zeros(mi.Color3f, dr.width(shade))
        if m == 0:
            return acc
        p = dr.gather(mi.Point3f, si.p, idx)
        nn = mi.Vector3f(dr.gather(type(n), n, idx))
        eps = (1.0 + dr.max(dr.abs(p))) * mi.math.RayEpsilon
        dr.eval(p, nn, eps)
        chunk = max(1, min(self.spp, (1 << 21) // max(m, 1)))
        done = 0
        while done < self.spp:
            k = min(chunk, self.spp - done)
            j = dr.arange(mi.UInt32, m * k)
            src = j // k
            pj = dr.gather(mi.Point3f, p, src)
            nj = dr.gather(mi.Vector3f, nn, src)
            ej = dr.gather(mi.Float, eps, src)
            sampler = self._sampler(m * k)
            wo = mi.Frame3f(nj).to_world(mi.warp.square_to_cosine_hemisphere(sampler.next_2d()))
            ray = mi.Ray3f(pj + nj * ej, wo)
            Li, _valid, _aov = integ.sample(self.ms, sampler, ray, None, True)
            Li = dr.select(dr.isfinite(Li[0]) & dr.isfinite(Li[1]) & dr.isfinite(Li[2]), mi.Color3f(Li), 0.0)
            part = dr.zeros(mi.Color3f, m)
            dr.scatter_add(part, Li, src)
            dr.scatter_add(acc, part * (1.0 / self.spp), idx)
            dr.eval(acc)
            done += k
        return acc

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
        F, cos_t, _eta_it, eta_ti = fresnel_dielectric_dr(cos_i, eta)
        sin2_t = (1.0 - cos_i * cos_i) * eta_ti * eta_ti
        tir = sin2_t >= 1.0
        F = dr.select(tir, 1.0, F)
        t_dir = dr.normalize(n * (cos_i * eta_ti + cos_t) - wi * eta_ti)
        # thin dielectric
        r_thin = thin_dielectric_dr(fresnel_dielectric_dr(dr.abs(cos_i), eta)[0])
        wR = dr.select(is_cond, w_cond, mi.Color3f(dr.select(is_thin, r_thin, F)))
        wT = mi.Color3f(dr.select(is_thin, 1.0 - r_thin, 1.0 - F))
        out = {
            "R": (is_cond | is_diel | is_thin | is_plas, r_dir, wR, spec_r),
            "T": ((is_diel & ~tir) | is_thin, dr.select(is_thin, d, t_dir), wT, spec_t),
        }
        return out, cos_i

    # ------------------------------------------------------------ full radiance (leaves)
    def radiance_si(self, si, d, hit, mat, kind, bounces: int, thr):
        """Full radiance of each lane whose ray hit ``si``: ``L = local + Σ_c w_c · filter_c · L_c``,
        recursively up to ``bounces`` specular events.

        Evaluated breadth-first as a wavefront of specular paths: every bounce gathers the R and T
        children of all live paths whose weight ``thr · w · filter`` (max channel) exceeds
        ``prune`` into one compacted wavefront (``dr.compress``), traces it, and scatter-adds
        ``thr · local`` into the owning lane. Paths below the threshold are dropped.
        """
        import drjit as dr
        import mitsuba as mi

        n = dr.width(hit)
        L = self.local(si, d, hit, kind)
        acc = dr.zeros(mi.Color3f, n)
        owner = dr.arange(mi.UInt32, n)
        beta = mi.Color3f(1.0)  # path weight relative to the leaf (thr: absolute, for pruning)
        for _ in range(bounces):
            ch, _ = self.children(si, d, hit, mat, kind)
            parts = []
            for ev in ("R", "T"):
                act, cdir, w, filt = ch[ev]
                t_c = thr * w * filt
                need = act & (dr.max(t_c) > self.prune)
                idx = dr.compress(need)
                if dr.width(idx) == 0:
                    continue
                parts.append((idx, spawn_along(si, cdir), t_c, beta * w * filt))
            if not parts:
                break
            if len(parts) == 1:
                idx, ray, t_c, b_c = parts[0]
                ray = dr.gather(mi.Ray3f, ray, idx)
                thr = dr.gather(mi.Color3f, t_c, idx)
                beta = dr.gather(mi.Color3f, b_c, idx)
                owner = dr.gather(mi.UInt32, owner, idx)
            else:  # concatenate the R and T wavefronts
                (ia, ra, ta, ba), (ib, rb, tb, bb) = parts
                na, nb = dr.width(ia), dr.width(ib)
                j = dr.arange(mi.UInt32, na + nb)
                in_b = j >= na
                ja = dr.select(in_b, 0, j)
                jb = dr.select(in_b, j - na, 0)
                sa = dr.gather(mi.UInt32, ia, ja, ~in_b)
                sb = dr.gather(mi.UInt32, ib, jb, in_b)
                ray_a = dr.gather(mi.Ray3f, ra, sa, ~in_b)
                ray_b = dr.gather(mi.Ray3f, rb, sb, in_b)
                ray = mi.Ray3f(dr.select(in_b, ray_b.o, ray_a.o), dr.select(in_b, ray_b.d, ray_a.d),
                               dr.select(in_b, ray_b.maxt, ray_a.maxt), ray_a.time, ray_a.wavelengths)
                thr = dr.select(in_b, dr.gather(mi.Color3f, tb, sb, in_b), dr.gather(mi.Color3f, ta, sa, ~in_b))
                beta = dr.select(in_b, dr.gather(mi.Color3f, bb, sb, in_b), dr.gather(mi.Color3f, ba, sa, ~in_b))
                owner = dr.select(in_b, dr.gather(mi.UInt32, owner, sb, in_b), dr.gather(mi.UInt32, owner, sa, ~in_b))
            dr.eval(ray, thr, beta, owner)
            si, hit, mat, kind = self.intersect(ray, dr.full(mi.Bool, True, dr.width(owner)))
            d = ray.d
            dr.scatter_add(acc, beta * self.local(si, d, hit, kind), owner)
            dr.eval(acc)
        return L + acc


def spawn_along(si, d):
    """A ray from ``si.p`` in direction ``d`` whose origin is offset *along* ``d`` (not along the
    normal, as ``si.spawn_ray`` does), so that its hit lies exactly on the line ``si.p + t·d`` and
    the child Z = |hit − si.p| decodes back to the hit (docs/conventions.md §4.3). The offset reaches Mitsuba's
    normal offset (``si.spawn_ray``) in the normal direction, up to grazing angles (|cos| < 0.02).
    """
    import drjit as dr
    import mitsuba as mi

    ref = si.spawn_ray(d)
    delta = dr.norm(ref.o - si.p)
    cos = dr.abs(dr.dot(d, si.n))
    o = si.p + d * (delta / dr.maximum(cos, 0.02))
    return mi.Ray3f(o, d, dr.inf, ref.time, ref.wavelengths)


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
