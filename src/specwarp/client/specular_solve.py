"""Stage 5's solvers (paper §3.4): the angular error ``Δ(p) = ∠(ω, Ws(p) − w)`` of an old-image
location ``p`` and its analytic Jacobian, the paper's finite-difference gradient descent
(:func:`solve_gd`) and Gauss–Newton/Levenberg–Marquardt (:func:`solve_gn`), each a Dr.Jit loop
over the compacted lanes of one child node.
"""
from __future__ import annotations

import math

import drjit as dr

from .kernels import KIND_THIN, angle_deg
from .packets import gather as packed_at
from .taps import TAU_SPECULAR, Taps
from .types import OldNode
from .context import Context


#: Levenberg–Marquardt damping at which a ``gn`` lane gives up: μ starts at 1e-3 and grows ×8 per
#: rejected step, so 10 is the fifth rejection in a row (1e6, before: never within 10 iterations).
#: Measured at 1280×720 (pool): with 1e6, 4–5 % of the lanes ran all 10 iterations and held 12 %
#: of the SIMD packets there; with 10, 0.6–0.8 % and 4–6 % (mean packet iterations R 1.46 -> 1.30);
#: converged R 96.09 -> 96.14 %, T 97.12 -> 97.07 %; chrome-sphere Δ<1° 96.0 -> 95.9 %; the PSNR
#: table within 0.01 dB. (1.0 saved twice as much but cost chrome-sphere 0.5 %.)
GN_MU_MAX = 10.0


#: ``gn``'s default iteration cap (``Warper(max_iter=None)``; ``gd`` keeps the paper's 10). Measured
#: at 1280×720 (pool): 6 instead of 10 converges R 96.21 % (96.14) and T 97.04 % (97.07);
#: chrome-sphere Δ<1° 95.8 % (95.9); the PSNR table within 0.02 dB
GN_MAX_ITER = 6

#: ``gn``'s default iteration cap on the children of a refracted node (TT, TR, … of a depth ≥ 2
#: tree). A small glass ball images a minified, inverted room behind itself, so its TT leaf's old
#: locations move tens of pixels across a map that turns several degrees per pixel, and the solve
#: walks farther than a mirror's. Measured (320×180, benchmarks/unseen_scenes.py, the three 25-px
#: balls at depth 2, 10 % sideways, ours − naive on the specular pixels, unfiltered / 2×2): cap 6
#: +0.70 / +0.52, 8 +1.19 / +1.45, 10 +1.25 / +1.49, 12 +1.25 / +1.49, 16 +1.26 / +1.49. Depth-1
#: trees have no such node.
GN_MAX_ITER_REFRACTED = 10


#: ``gn`` stops a lane below this Δ (degrees)
GN_TOL_DEG = 0.01


#: Newton steps of :func:`refraction_point` (from the new view's own point: on pool at 3 % sideways
#: its error after 3 steps is below float32's resolution)
REFRACT_NEWTON = 3


def refraction_point(eye, w, n, q, eta_rel, steps: int = REFRACT_NEWTON):
    """The point ``x`` of the tangent plane ``(w, n)`` (``n`` facing ``eye``) where a ray from
    ``eye`` refracts (relative IOR ``eta_rel = n1/n2``) towards ``q`` below it: ``(x, ok)``, ``ok``
    where ``eye`` lies above the plane and ``q`` below. Snell's law in the plane of incidence,
    ``η·s/√(s² + H²) = (L − s)/√((L − s)² + D²)`` (``H``, ``D`` the heights of ``eye`` and ``q``
    over the plane, ``L`` the distance between their feet, ``s`` the distance of ``x`` from the
    eye's): its left minus right side rises monotonically in ``s`` over ``[0, L]``, so Newton's
    method from ``w`` (the new view's own point) keeps a bracket of the root and bisects where a
    step would leave it."""
    H = dr.dot(eye - w, n)
    D = dr.dot(w - q, n)
    fe = eye - H * n
    a = (q + D * n) - fe
    L = dr.norm(a)
    u = a * dr.rcp(dr.maximum(L, 1e-30))
    s = dr.clip(dr.dot(w - fe, u), 0.0, L)
    lo, hi = dr.zeros(type(L), dr.width(L)), L
    h2, d2 = H * H, D * D
    for _ in range(steps):
        r1 = dr.rsqrt(dr.maximum(s * s + h2, 1e-30))
        t = L - s
        r2 = dr.rsqrt(dr.maximum(t * t + d2, 1e-30))
        f = eta_rel * s * r1 - t * r2
        fp = eta_rel * h2 * r1 * r1 * r1 + d2 * r2 * r2 * r2
        lo, hi = dr.select(f < 0.0, s, lo), dr.select(f < 0.0, hi, s)
        sn = s - f * dr.rcp(dr.maximum(fp, 1e-30))
        s = dr.select((sn >= lo) & (sn <= hi), sn, 0.5 * (lo + hi))
    return fe + s * u, (H > 0.0) & (D > 0.0)


#: the most a refracting parent's warped normal may turn towards its right and lower neighbours
#: (degrees per new pixel) for the T solve's start to take its tangent plane for the interface
#: (:func:`refracted_start`); elsewhere (a small ball, a rim) the paper's start, as if η = 1.
#: Measured (benchmarks/unseen_scenes.py, 320×180): without the gate one pixel of small-glass's
#: eight solved T lanes at 3 % sideways moved 4.5 px, its 2×2 specular gain −0.05 -> −0.12
REFRACT_FLAT_DEG = 0.5


def flat_parent(ctx: Context, parent, idx, n, active, max_deg: float = REFRACT_FLAT_DEG):
    """Where the warped ``parent``'s normal at the lanes' pixels ``idx`` (``n``) turns by less than
    ``max_deg`` towards the normals of the right and the lower neighbour (left, upper in the last
    column, row): one packet load each (:func:`specwarp.client.packets.gather`). A specular
    ``parent`` (``lanes`` set) holds its normal only where it is ``needed`` (its packets are
    uninitialised elsewhere, :class:`~specwarp.client.types.NewNode`): a neighbour where it is not
    needed is not flat (the root's normal is defined at every pixel)."""
    m, width, height = ctx.m, ctx.width, ctx.height
    right = dr.select(idx % width + 1 < width, idx + 1, idx - 1)
    down = dr.select(idx // width + 1 < height, idx + width, idx - width)
    cos_max = math.cos(math.radians(max_deg))
    flat = m.Bool(active)
    for j in (right, down):
        ok = active if parent.lanes is None else active & dr.gather(m.Bool, parent.needed, j, active)
        flat &= ok & (dr.dot(n, packed_at(m, parent, "normal", m.Array3f, j, ok)) >= cos_max)
    return flat


def refracted_start(eye, w, n, v, omega, zs, eta_rel=None, flat=None):
    """The T solve's specular start, to be projected into the old camera: on the lanes ``flat``
    (:func:`flat_parent`), the point of the tangent plane ``(w, n)`` where the old eye's ray
    refracts towards ``w + Z_s·ω`` (:func:`refraction_point`, ``eta_rel`` from
    :func:`refraction_eta`), exact on a planar interface; elsewhere, without ``eta_rel``, or where
    the old eye is not above the plane, ``w + Z_s·v`` (the paper's, as if η = 1). (A point at
    infinity projects the direction ``v``: on a plane the old ray of that direction refracts into
    ``ω``.) Measured on pool, 320×180, 3 % sideways: the T solve's mean iterations 1.39 -> 0.62; at
    1280×720 the blend's fetch runs in 30 % of the SIMD packets instead of all."""
    q = w + zs * v
    if eta_rel is None:
        return q
    x, ok = refraction_point(eye, w, n, w + zs * omega, eta_rel)
    return dr.select(ok & flat, x, q)


def refraction_eta(mats, mat, inside, active):
    """The relative IOR ``n1/n2`` of a refraction at material ``mat`` (as
    :func:`specwarp.client.decode.specular_direction`: ``η`` inside the medium, else ``1/η``; 1 for
    a thin dielectric, which transmits undeviated)."""
    eta = mats.eta_of(mat, active)
    return dr.select(mats.kind_of(mat, active) == KIND_THIN, 1.0, dr.select(inside, eta, dr.rcp(eta)))


def _direction_at(ctx: Context, old: OldNode, w, p, active):
    """``normalize(Ws(p) − w)`` (or the stored direction where ``Z_s = +inf``) at old-image
    location ``p``; ``ok`` only where the four taps are valid and continuous."""
    taps = Taps(ctx, old.key, p.x, p.y, TAU_SPECULAR, active, pk=old.pk)
    return _direction_from_taps(ctx, taps, old, w, active)


def _direction_from_taps(ctx: Context, taps: Taps, old: OldNode, w, active):
    q = taps.lerp_p(old.P)
    is_inf = dr.isinf(taps.z_best)  # = the key at the nearest valid tap
    d = dr.normalize(dr.select(is_inf, q, q - w))
    ok = active & taps.valid & (dr.squared_norm(d) > 0.0)
    return d, ok


def _direction_jacobian(ctx: Context, old: OldNode, w, p, active):
    """``d = normalize(Ws(p) − w)`` (as :func:`_direction_at`) and its analytic derivatives
    ``∂d/∂x``, ``∂d/∂y`` with respect to the old-image location ``p``, from one fetch: ``Ws`` is the
    (renormalised) bilinear interpolant of the taps, whose derivative is exact within a cell.
    Returns ``(d, dx, dy, ok)``."""
    taps = Taps(ctx, old.key, p.x, p.y, TAU_SPECULAR, active, pk=old.pk)
    return _direction_jacobian_from_taps(ctx, taps, old, w, active)


def _direction_jacobian_from_taps(ctx: Context, taps: Taps, old: OldNode, w, active):
    q, qx, qy = taps.lerp_grad_p(old.P)
    is_inf = dr.isinf(taps.z_best)
    u = dr.select(is_inf, q, q - w)
    inv = dr.rsqrt(dr.maximum(dr.squared_norm(u), 1e-30))
    d = u * inv
    dx = (qx - d * dr.dot(d, qx)) * inv
    dy = (qy - d * dr.dot(d, qy)) * inv
    ok = active & taps.valid & (dr.squared_norm(u) > 0.0)
    return d, dx, dy, ok


def _start_jacobian(ctx: Context, old: OldNode, w, omega, taps_d, taps_s, active, s_ok, wins, d0, ok0, jxb, jyb,
                    done_deg: float):
    """The Jacobian ``(jx0, jy0)`` of the chosen start, where ``solve_gn`` reads it: on the lanes
    whose start does not yet meet the solver's tolerance (``|d0 − ω| > 2·sin(done_deg/2)``: the
    lanes that iterate; elsewhere neither the loop nor ``px_tol`` reads it). The diffuse and the
    specular start's Jacobians are formed from their taps only there, as symbolic ``if``s (a
    packet of lanes that all start converged, or all start from the blend, skips them; the values
    where they are read are the same bits). Measured, pool 1280×720, 3 % sideways: R, the
    specular start wins on 92 % of the lanes and 25 % iterate: 23 % of the 8-lane packets form its
    Jacobian; T, the blend wins on 99.6 %: 1.6 % of the packets; the diffuse start won on
    0.03–0.7 % of the lanes (pool, chrome-sphere, coated-floor)."""
    chord = 2.0 * math.sin(math.radians(done_deg) / 2.0)
    iterates = ok0 & (dr.squared_norm(d0 - omega) > chord * chord)

    def jac_s(jx, jy):
        _, jx_, jy_, _ = _direction_jacobian_from_taps(ctx, taps_s, old, w, active & s_ok)
        return jx_, jy_

    def jac_d(jx, jy):
        _, jx_, jy_, _ = _direction_jacobian_from_taps(ctx, taps_d, old, w, active)
        return jx_, jy_

    def keep(jx, jy):
        return jx, jy

    jx0, jy0 = dr.if_stmt(args=(jxb, jyb), cond=iterates & wins[1], true_fn=jac_s, false_fn=keep,
                          label="initial guess: specular start's Jacobian")
    return dr.if_stmt(args=(jx0, jy0), cond=iterates & wins[0] & ~wins[1], true_fn=jac_d, false_fn=keep,
                      label="initial guess: diffuse start's Jacobian")


def _gd_delta(ctx: Context, old: OldNode, w, omega, p, act):
    """``(Δ(p), ok)``: the angular error at ``p`` (1e9 where the fetch is invalid)."""
    d, ok = _direction_at(ctx, old, w, p, act)
    return dr.select(ok, angle_deg(d, omega), 1e9), ok


@dr.syntax
def _gd_difference(ctx: Context, old: OldNode, w, omega, p, e, off, hh, act):
    """``(∂Δ, ok)`` along ``off`` by a forward difference, backward where the forward fetch is
    invalid (rarely needed: skipped by packets with no such lane, a symbolic ``if``)."""
    m = ctx.m
    ef, okf = _gd_delta(ctx, old, w, omega, p + off, act)
    back = act & ~okf
    eb = dr.zeros(m.Float, dr.width(p))  # Δ of the backward difference
    okb = dr.zeros(m.Bool, dr.width(p))  # its fetch is valid
    if dr.hint(back, label="GD backward difference"):
        eb, okb = _gd_delta(ctx, old, w, omega, p - off, back)
    return dr.select(okf, (ef - e) / hh, (e - eb) / hh), act & (okf | okb)


@dr.syntax
def solve_gd(ctx: Context, old: OldNode, w, omega, p0, e0, active, max_iter: int = 10, h: float = 0.75,
             tol_deg: float = 0.01):
    """The paper's solver: ``max_iter`` gradient steps on ``Δ(p) = ∠(ω, Ws(p) − w)`` with
    forward finite differences in image space (backward where the forward fetch is invalid). The
    step is the Polyak step ``s·Δ/|∇Δ|²`` scaled by ``s ∈ (0, 1]``; a step that does not decrease
    Δ, or lands on an invalid fetch, is rejected and ``s`` halves. The difference step follows the
    step length (``h ∈ [0.02, 0.75]`` px), since Δ is cone-shaped at its minimum and a wide
    difference across the apex points nowhere. Converged lanes stop (``Δ < tol_deg``).
    Returns ``(p, Δ, iterations)``."""
    m = ctx.m
    max_step = 0.25 * max(ctx.width, ctx.height)
    # ------------------------------------------------------------------ loop state
    p = m.Array2f(p0)                    # old-image location
    e = m.Float(e0)                      # Δ there (degrees)
    s = m.Float(1.0)                     # step scale in (0, 1]
    hh = m.Float(h)                      # finite-difference step (px)
    it = m.UInt32(0)                     # iterations done
    act = m.Bool(active) & (e0 > tol_deg) & (e0 < 1e8) & (max_iter > 0)  # lanes still iterating

    while dr.hint(act, max_iterations=max(int(max_iter), 1), label="specular GD"):
        gx, okx = _gd_difference(ctx, old, w, omega, p, e, m.Array2f(hh, 0.0), hh, act)
        gy, oky = _gd_difference(ctx, old, w, omega, p, e, m.Array2f(0.0, hh), hh, act)
        g = m.Array2f(gx, gy)
        g2 = dr.squared_norm(g)
        step = -(s * e / dr.maximum(g2, 1e-20)) * g
        sl = dr.norm(step)
        step = dr.select(sl > max_step, step * (max_step / dr.maximum(sl, 1e-20)), step)
        et, okt = _gd_delta(ctx, old, w, omega, p + step, act & okx & oky)
        acc = act & okx & oky & okt & (et < e)
        p = dr.select(acc, p + step, p)
        e = dr.select(acc, et, e)
        s = dr.select(acc, dr.minimum(s * 2.0, 1.0), s * 0.5)
        hh = dr.clip(dr.select(acc, 0.5 * dr.norm(step), 0.5 * hh), 0.02, h)
        it = dr.select(act, it + 1, it)
        act &= (it < max_iter) & (e > tol_deg) & (s > 1e-3) & okx & oky
    return p, e, it


def _gn_fetch(ctx: Context, old: OldNode, w, omega, p, act):
    """The residual ``normalize(Ws(p) − w) − ω``, its Jacobian columns and ``ok``, from one fetch."""
    d, dx, dy, ok = _direction_jacobian(ctx, old, w, p, act)
    return d - omega, dx, dy, ok


def _gn_step(m, jx, jy, r, mu, max_step: float):
    """The damped Gauss–Newton step ``−(JᵀJ + μ·diag(JᵀJ))⁻¹ Jᵀ r``, at most ``max_step`` long, 0 where
    it is not finite."""
    a11 = dr.dot(jx, jx)
    a12 = dr.dot(jx, jy)
    a22 = dr.dot(jy, jy)
    g1 = dr.dot(jx, r)
    g2 = dr.dot(jy, r)
    b11 = a11 * (1.0 + mu) + 1e-12
    b22 = a22 * (1.0 + mu) + 1e-12
    det = b11 * b22 - a12 * a12
    inv = dr.rcp(dr.select(dr.abs(det) > 1e-30, det, 1e-30))
    step = m.Array2f(-(b22 * g1 - a12 * g2) * inv, -(b11 * g2 - a12 * g1) * inv)
    sl = dr.norm(step)
    step = dr.select(sl > max_step, step * (max_step / dr.maximum(sl, 1e-20)), step)
    return dr.select(dr.isfinite(step.x) & dr.isfinite(step.y), step, 0.0)


def solve_gn(ctx: Context, old: OldNode, w, omega, p0, e0, active, max_iter: int = 10, tol_deg: float = 0.01,
             px_tol: float | None = None, start=None):
    """Beyond the paper: Gauss–Newton / Levenberg–Marquardt on the 3-vector residual
    ``r(p) = normalize(Ws(p) − w) − ω`` with the analytic 3×2 Jacobian ``J`` of the bilinear fetch
    (:func:`_direction_jacobian`: the residual and ``J`` from one fetch per iteration):
    ``δ = −(JᵀJ + μ·diag(JᵀJ))⁻¹ Jᵀ r``; a trial step that lowers ``|r|`` is accepted and shrinks
    μ, otherwise μ grows. Converged lanes stop (``Δ < tol_deg``). ``e0`` is unused (kept for the
    signature of :func:`solve_gd`). ``start``: ``(d0, jx0, jy0, ok0)`` already read at ``p0`` (else
    the solver fetches it). ``px_tol``: where the solver did not reach ``tol_deg``, Δ is reported as
    1e9 (rejected) unless the residual implies a location error below ``px_tol`` pixels.
    Returns ``(p, Δ, iterations)``."""
    tol_chord = 2.0 * math.sin(math.radians(tol_deg) / 2.0)
    if start is None:
        r0, jx0, jy0, ok0 = _gn_fetch(ctx, old, w, omega, p0, active)
    else:  # the initial guess already read the direction and its Jacobian at p0
        d0, jx0, jy0, ok0 = start
        r0, ok0 = d0 - omega, active & ok0
    p, err, jx, jy, it = _gn_loop(ctx, old, w, omega, p0, r0, jx0, jy0, ok0, active, max_iter, tol_chord)
    e = dr.select(err < 1e8, dr.rad2deg(2.0 * dr.safe_asin(dr.minimum(dr.sqrt(err) * 0.5, 1.0))), 1e9)
    if px_tol is not None:
        # the location error the residual left implies: |r| / σ_min(J) pixels (σ_min² the smaller
        # eigenvalue of JᵀJ). A lane that stalled (a solution beyond the rim of the old image of
        # the node) may be within ε in angle and yet pixels off: it is not accepted
        a11, a12, a22 = dr.dot(jx, jx), dr.dot(jx, jy), dr.dot(jy, jy)
        lam = 0.5 * (a11 + a22) - dr.sqrt(dr.maximum(0.25 * (a11 - a22) ** 2 + a12 * a12, 0.0))
        off = err > px_tol * px_tol * dr.maximum(lam, 1e-30)
        e = dr.select(off & (err > tol_chord * tol_chord), dr.maximum(e, 1e9), e)
    return p, e, it


@dr.syntax
def _gn_loop(ctx: Context, old: OldNode, w, omega, p0, r0, jx0, jy0, ok0, active, max_iter: int, tol_chord: float):
    """The Levenberg–Marquardt loop of :func:`solve_gn`: ``(p, |r|², jx, jy, iterations)``."""
    m = ctx.m
    max_step = 0.25 * max(ctx.width, ctx.height)
    # ------------------------------------------------------------------ loop state
    p = m.Array2f(p0)                    # old-image location
    r = r0                               # residual there
    jx = jx0                             # ∂r/∂x
    jy = jy0                             # ∂r/∂y
    err = dr.select(ok0, dr.squared_norm(r0), 1e9)  # |r|² (1e9: no valid fetch)
    mu = m.Float(1e-3)                   # Levenberg–Marquardt damping
    it = m.UInt32(0)                     # iterations done
    act = m.Bool(active) & ok0 & (err > tol_chord * tol_chord) & (max_iter > 0)  # lanes still iterating

    while dr.hint(act, max_iterations=max(int(max_iter), 1), label="specular GN"):
        step = _gn_step(m, jx, jy, r, mu, max_step)
        moving = act & (dr.squared_norm(step) > 1e-10)
        rt, jxt, jyt, okt = _gn_fetch(ctx, old, w, omega, p + step, moving)
        et = dr.squared_norm(rt)
        acc = moving & okt & (et < err)
        p = dr.select(acc, p + step, p)
        r = dr.select(acc, rt, r)
        jx = dr.select(acc, jxt, jx)
        jy = dr.select(acc, jyt, jy)
        err = dr.select(acc, et, err)
        mu = dr.select(acc, dr.maximum(mu * 0.2, 1e-7), mu * 8.0)
        it = dr.select(act, it + 1, it)
        act &= moving & (it < max_iter) & (err > tol_chord * tol_chord) & (mu < GN_MU_MAX)
    return p, err, jx, jy, it
