"""Stage 4 (paper §3.4, docs/conventions.md §4): the backward diffuse flow of the root (forward
projection, depth-tested 64-bit scatter-min splat, 3×3 nearest hole closing, fixed-point
iterations; Bowles et al. 2012) and the nodes read through it (the root; every child for the
``diffuse`` baseline).
"""
from __future__ import annotations

import drjit as dr

from .kernels import KIND_DIFFUSE, CamParams, MaterialArrays, pixel_grid
from .taps import TAU_DIFFUSE, Taps
from .types import NewNode, OldNode
from .context import Context


#: a diffuse fixed-point lane stops when its step is below this (pixels): after that step its
#: error is about |1 − J|·FPI_STEP_TOL (J: the flow's local Jacobian, ≈ 1 for small motions).
#: Measured at 1280×720: 0.05 → 1.2–1.4 iterations per lane, 0.25 → 1.01–1.02, ≈ 3 ms less
#: single-thread; the PSNR table within ±0.06 dB
FPI_STEP_TOL = 0.25


U64_MAX = 0xFFFF_FFFF_FFFF_FFFF


def forward_project(m, cam: CamParams, node: OldNode):
    """Forward flow target of every old root pixel in the new camera: ``(target Array2f, dist, ok)``
    (``dist = +inf`` for environment pixels, which project by direction only)."""
    # one projection for both: a point relative to the eye, or the direction itself
    x, y, dist, front = cam.project(dr.select(node.inf, node.P + cam.eye, node.P))
    dist = dr.select(node.inf, dr.inf, dist)
    ok = node.valid & front
    return m.Array2f(x, y), dist, ok


def splat(ctx: Context, target, dist, ok, buf=None):
    """Depth-tested point splat: for every new pixel the old pixel nearest to the new eye among those
    landing in it: the minimum of the 64-bit keys ``float_bits(dist) << 32 | source`` landing there.
    ``buf``: an evaluated (N) UInt64 buffer of ``U64_MAX`` to splat into, in place (else one is
    allocated). Returns the (N) UInt64 key buffer (``U64_MAX`` = nothing landed).

    One ``Direct`` atomic ``scatter_reduce(Min)`` pass (the keys are unique: they hold the source
    index). (A plain scatter followed by an atomic pass of only the lanes below what their pixel
    then held was faster only where the CPU has a scatter instruction, AVX-512.)"""
    m, width, height = ctx.m, ctx.width, ctx.height
    n = width * height
    src = dr.arange(m.UInt32, n)
    xi = m.Int32(dr.floor(dr.clip(target.x, -1.0, width + 1.0)))
    yi = m.Int32(dr.floor(dr.clip(target.y, -1.0, height + 1.0)))
    inb = ok & (xi >= 0) & (xi < width) & (yi >= 0) & (yi < height)
    pix = m.UInt32(dr.clip(yi, 0, height - 1) * width + dr.clip(xi, 0, width - 1))
    bits = m.UInt64(dr.reinterpret_array(m.UInt32, m.Float(dist)))
    key = (bits << 32) | m.UInt64(src)
    if buf is None:
        buf = dr.full(m.UInt64, U64_MAX, n)
    dr.scatter_reduce(dr.ReduceOp.Min, buf, key, pix, inb, mode=dr.ReduceMode.Direct)
    return buf


#: the eight neighbours of a pixel, ``(dx, dy)``
_NEIGHBOURS = [(dx, dy) for dy in (-1, 0, 1) for dx in (-1, 0, 1) if (dx, dy) != (0, 0)]


@dr.syntax
def close_holes(ctx: Context, buf):
    """3×3 nearest hole closing: a pixel nothing landed in takes the nearest (smallest key) of its
    3×3 neighbourhood (paper §3.4, Fig. 4c)."""
    m, width, height = ctx.m, ctx.width, ctx.height
    idx, _, _ = pixel_grid(m, width, height)
    yi = m.Int32(idx // width)
    xi = m.Int32(idx) - yi * width
    hole = buf == U64_MAX
    best = m.UInt64(buf)  # the key the pixel keeps

    # a symbolic ``if``: SIMD packets without a hole (most) skip the eight gathers
    if dr.hint(hole, label="close holes"):
        best = m.UInt64(U64_MAX)
        for dx, dy in _NEIGHBOURS:
            inb = hole & (xi + dx >= 0) & (xi + dx < width) & (yi + dy >= 0) & (yi + dy < height)
            k = dr.gather(m.UInt64, buf, m.UInt32(m.Int32(idx) + dy * width + dx), inb)
            best = dr.select(inb & (k < best), k, best)
    return best


def fixed_point(ctx: Context, buf, tk, fwd_key, iterations: int = 4, tol: float = 0.5):
    """Fixed-point iterations ``l ← x − F(l)`` (F: forward flow, read bilinearly without crossing
    discontinuities) from the splatted seed ``l0 = s + (x − target(s))``, at least one and at most
    ``iterations``; a lane stops when its step is below ``FPI_STEP_TOL`` px. ``converged`` where the residual
    ``|l + F(l) − x|`` at the final location is below ``tol`` pixels (tested by a second fetch only
    where the last step was not below ``FPI_STEP_TOL``). ``tk``: (4N) Float, the forward target
    and key interleaved per pixel ``(x, y, key, key)``; ``fwd_key``: (N) Float, the key alone.
    Returns ``(loc Array2f, converged)``."""
    m, width, height = ctx.m, ctx.width, ctx.height
    _, x, y = pixel_grid(m, width, height)
    xnew = m.Array2f(x, y)
    seeded = buf != U64_MAX
    src = m.UInt32(buf & m.UInt64(0xFFFF_FFFF))
    sy = src // width
    sx = src - sy * width
    v = dr.gather(m.Array4f, tk, src, seeded)
    t0 = m.Array2f(v[0], v[1])
    l0 = m.Array2f(m.Float(sx) + 0.5, m.Float(sy) + 0.5) + (xnew - t0)
    l, rn = _fpi_loop(ctx, xnew, l0, tk, fwd_key, max(int(iterations), 1), seeded)
    # a lane that stopped on a step below FPI_STEP_TOL moved by that step towards the fixed point: its
    # residual needs no second fetch. A lane that ran out of iterations (or left the surface) is
    # tested at its final location, as a symbolic ``if``: packets without such a lane skip it
    rn = _final_residual(ctx, xnew, l, tk, fwd_key, rn, seeded & (rn > FPI_STEP_TOL * FPI_STEP_TOL))
    return l, seeded & (rn < tol * tol)


@dr.syntax
def _final_residual(ctx: Context, xnew, l, tk, fwd_key, rn, recheck):
    """The squared residual ``|x − F(l)|²`` re-read where ``recheck`` (a symbolic ``if``: packets
    without such a lane skip the fetch), ``rn`` elsewhere."""
    if dr.hint(recheck, label="diffuse FPI check"):
        taps = Taps(ctx, fwd_key, l.x, l.y, TAU_DIFFUSE, recheck, pk=tk)
        rn = dr.select(recheck & taps.valid, dr.squared_norm(xnew - _lerp_target(ctx.m, taps)), 1e9)
    return rn


def _lerp_target(m, taps: Taps):
    """The forward target ``(x, y)`` interpolated from the taps' packets ``(x, y, key, key)``."""
    out = m.Array2f(0.0)
    for k in range(4):
        out += taps.w[k] * m.Array2f(taps._pv[k].x, taps._pv[k].y)
    return out


@dr.syntax
def _fpi_loop(ctx: Context, xnew, l0, tk, fwd_key, n_iter: int, seeded):
    """The fixed-point loop of :func:`fixed_point`: ``(l, rn)``, the final locations and the squared
    length of each lane's last step (1e9 where its last fetch was invalid)."""
    m = ctx.m
    # ------------------------------------------------------------------ loop state
    l = m.Array2f(l0)                    # old-image location, from the splatted seed
    it = m.UInt32(0)                     # iterations done
    rn = dr.full(m.Float, 1e9, ctx.n)    # squared step of the last iteration (1e9: none valid)
    active = m.Bool(seeded)              # lanes still iterating

    while dr.hint(active, max_iterations=n_iter, label="diffuse FPI"):
        taps = Taps(ctx, fwd_key, l.x, l.y, TAU_DIFFUSE, active, pk=tk)
        r = xnew - _lerp_target(m, taps)
        r2 = dr.squared_norm(r)
        step = active & taps.valid
        l = dr.select(step, l + r, l)
        rn = dr.select(active, dr.select(step, r2, 1e9), rn)
        it += 1
        active &= taps.valid & (r2 > FPI_STEP_TOL * FPI_STEP_TOL) & (it < n_iter)
    return l, rn


def diffuse_flow(ctx: Context, cam_new: CamParams, root: OldNode, iterations: int = 4, tol: float = 0.5):
    """Stage 4: the backward diffuse flow of the root (simplified Iterative Image Warping).

    Returns ``(loc Array2f, valid Bool)``: for every new pixel the old location to read."""
    m = ctx.m
    target, dist, ok = forward_project(m, cam_new, root)
    fwd_key = dr.select(ok, dr.select(root.inf, dr.inf, root.z), -1.0)
    # the splat buffer (all ``U64_MAX``) is written by the same kernel, not by a separate
    # single-threaded memset (1.1 ms at 720p); ``fwd_key`` is never below −1, so this is all ones
    buf = dr.select(fwd_key < -2.0, m.UInt64(0), m.UInt64(U64_MAX))
    # the fixed point reads the target and the key of each tap as one 16-byte packet:
    # ``(x, y, key, key)`` interleaved, written by this kernel
    tk = dr.ravel(m.Array4f(target.x, target.y, fwd_key, fwd_key))
    # (the target itself is formed again by the splat's kernel, with the distance it reads: two
    # full-size outputs fewer)
    dr.eval(tk, buf)
    buf = splat(ctx, target, dist, ok, buf)
    dr.eval(buf)
    buf = close_holes(ctx, buf)
    dr.eval(buf)
    return fixed_point(ctx, buf, tk, fwd_key, iterations, tol)


def fetch_node(ctx: Context, old: OldNode, loc, active, tau: float = TAU_DIFFUSE, with_dir: bool = True,
               root: bool = False) -> dict:
    """Read every attribute of an old node at old-image locations ``loc`` (bilinear within a
    surface, nearest across edges). Returns a dict of the :class:`NewNode` fields plus ``ok``."""
    m = ctx.m
    taps = Taps(ctx, old.key, loc.x, loc.y, tau, active, branch=False)
    ok = active & taps.valid
    out = {
        "ok": ok,
        "rgb": taps.lerp(m.Array3f, old.rgb),
        "P": taps.lerp(m.Array3f, old.P),
        "inf": taps.nearest_inf(),  # = select(ok, nearest(inf), False): ok = taps.valid
    }
    if with_dir:
        out["dir_in"] = dr.normalize(taps.lerp(m.Array3f, old.dir_in))
    if old.material is not None:
        out["material"] = dr.select(ok, taps.nearest(m.UInt32, old.material), 0)
        n = taps.lerp(m.Array3f, old.normal)
        out["normal"] = dr.select(dr.squared_norm(n) > 1e-12, dr.normalize(n), 0.0)
        # root rays start outside every medium: no gather
        out["inside"] = dr.zeros(m.Bool, dr.width(ok)) if root else dr.select(ok, taps.nearest(m.Bool, old.inside), False)
    return out


def warp_root(ctx: Context, cam_new: CamParams, root: OldNode, loc, valid, mats: MaterialArrays | None = None) -> NewNode:
    """The root node read through the diffuse flow; ``dir_in`` becomes the new view ray.

    With ``mats``, the geometry that only the children and the Fresnel weights read (``P``,
    ``normal``, ``dir_in``) is formed only where the material is not diffuse, in a symbolic ``if``
    (SIMD packets of diffuse pixels skip its gathers), and is 0 elsewhere. The colours are read
    with the key from ``root.pk``, the geometry from ``root.pn`` (interleaved per pixel, see
    :func:`specwarp.client.decode.decode_tree`); with ``root.spec_old`` (or ``root.pn``, which
    carries it) the colour read is the old composite (``NewNode.naive``, the naive warp's value,
    read by the same taps)."""
    m, width, height = ctx.m, ctx.width, ctx.height
    if mats is None or root.material is None:
        return _warp_root_all(ctx, cam_new, root, loc, valid)
    taps = Taps(ctx, root.key, loc.x, loc.y, TAU_DIFFUSE, valid, pk=root.pk)
    ok = valid & taps.valid
    inf = taps.nearest_inf()  # = select(ok, nearest(inf), False): ok = taps.valid
    material = dr.select(ok, taps.nearest(m.UInt32, root.material), 0)
    # with ``spec_old`` the colour read through ``pk`` is the old composite (the naive warp's
    # value); the root's own colour is that minus the old children's contribution, read on
    # non-diffuse pixels only. On a diffuse new pixel the root keeps the composite's read: where
    # its taps reach a specular neighbour on the same surface that is the naive warp's value
    comp_aos = root.spec_old is not None or root.pn is not None  # (``pn`` carries ``spec_old``)
    rgb_read = taps.lerp_p(root.rgb) if not comp_aos else taps.lerp_p(None)
    P, v, n, s = _root_geometry(ctx, cam_new, root, taps, inf, ok & (mats.kind_of(material, ok) != KIND_DIFFUSE))
    return NewNode(
        valid=ok, needed=m.Bool(True) | ok, loc=loc, P=P, inf=inf, dir_in=v,
        rgb=dr.select(ok, rgb_read - s, 0.0), material=material, normal=n,
        inside=dr.zeros(m.Bool, width * height), delta=dr.zeros(m.Float, width * height),
        naive=dr.select(ok, rgb_read, 0.0) if comp_aos else None,
    )


def _geometry_at(ctx: Context, cam_new: CamParams, root: OldNode, taps: Taps, inf, x, y):
    """The root's warped hit, new view ray, normal (facing the ray) and old specular part."""
    m = ctx.m
    if root.pn is not None:  # three packets per tap: (P, s.x), (normal, s.y), (s.z, …)
        a, b, c = (taps.lerp_packets(x, 1)[0] for x in root.pn)
        P, n, s = m.Array3f(a.x, a.y, a.z), m.Array3f(b.x, b.y, b.z), m.Array3f(a.w, b.w, c.x)
    else:
        P, n = taps.lerp(m.Array3f, root.P), taps.lerp(m.Array3f, root.normal)
        s = taps.lerp(m.Array3f, root.spec_old) if root.spec_old is not None else m.Array3f(0.0)
    v = dr.select(inf, cam_new.ray_dir(x, y), dr.normalize(P - cam_new.eye))
    n = dr.select(dr.squared_norm(n) > 1e-12, dr.normalize(n), 0.0)
    return P, v, dr.select(dr.dot(n, v) > 0.0, -n, n), s


@dr.syntax
def _root_geometry(ctx: Context, cam_new: CamParams, root: OldNode, taps: Taps, inf, geo):
    """:func:`_geometry_at` where ``geo`` (a symbolic ``if``: SIMD packets of diffuse pixels skip
    its gathers), 0 elsewhere."""
    m = ctx.m
    _, x, y = pixel_grid(m, ctx.width, ctx.height)
    P = m.Array3f(0.0)  # warped hit
    v = m.Array3f(0.0)  # new view ray
    n = m.Array3f(0.0)  # normal facing v
    s = m.Array3f(0.0)  # old specular part of the colour read
    if dr.hint(geo, label="root geometry"):
        P, v, n, s = _geometry_at(ctx, cam_new, root, taps, inf, x, y)
    return P, v, n, s


def _warp_root_all(ctx: Context, cam_new: CamParams, root: OldNode, loc, valid) -> NewNode:
    """The root node read through the diffuse flow; ``dir_in`` becomes the new view ray."""
    m, width, height = ctx.m, ctx.width, ctx.height
    f = fetch_node(ctx, root, loc, valid, with_dir=False, root=True)
    ok = f["ok"]
    _, x, y = pixel_grid(m, width, height)
    ray = cam_new.ray_dir(x, y)
    P = f["P"]
    v = dr.select(f["inf"], ray, dr.normalize(P - cam_new.eye))
    n = f.get("normal")
    if n is not None:
        n = dr.select(dr.dot(n, v) > 0.0, -n, n)
    return NewNode(
        valid=ok, needed=m.Bool(True) | ok, loc=loc, P=P, inf=f["inf"], dir_in=v,
        rgb=dr.select(ok, f["rgb"], 0.0), material=f.get("material"), normal=n, inside=f.get("inside"),
        delta=dr.zeros(m.Float, width * height),
    )


def warp_diffuse_child(ctx: Context, mats: MaterialArrays, event: str, parent: NewNode, old: OldNode, loc):
    """Baseline ``diffuse``: a child node read through the *diffuse* flow of the root."""
    needed = parent.valid & mats.has_child(parent.material, event, parent.valid)
    f = fetch_node(ctx, old, loc, needed)
    ok = f["ok"]
    nd = NewNode(
        valid=ok, needed=needed, loc=loc, P=f["P"], inf=f["inf"], dir_in=f["dir_in"],
        rgb=dr.select(ok, f["rgb"], 0.0), material=f.get("material"), normal=f.get("normal"), inside=f.get("inside"),
    )
    return nd
