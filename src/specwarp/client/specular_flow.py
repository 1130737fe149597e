"""Stage 5 (paper §3.4, docs/conventions.md §4): the specular flow of one child node — the new
specular direction at the warped parent, the blended initial guess, the solve
(:mod:`specwarp.client.specular_solve`) on compacted lanes, the read of the child at ``p*`` and the
rigid-subtree share of the composite.
"""
from __future__ import annotations

from dataclasses import dataclass

import drjit as dr

from .decode import specular_direction
from .kernels import CamParams, MaterialArrays, angle_deg, lane_sums
from .options import AGREE_MODE, AGREE_PX, FALLBACK_DEG, LEAF_EDGE_PX
from .parallax import (node_unsure, parallax_deg, parallax_px, refracted_sub, rigidity, shrink_to_parent, unsure_at,
                       warped_normal_turn)
from .specular_solve import (GN_TOL_DEG, _direction_at, _direction_from_taps, _direction_jacobian, flat_parent,
                             _direction_jacobian_from_taps, _start_jacobian, refracted_start, refraction_eta, solve_gd, solve_gn)
from .taps import TAU_ACROSS, TAU_DIFFUSE, TAU_SPECULAR, Taps
from .types import Array2f, Array3f, Bool, NewNode, OldNode, UInt32
from .context import Context
from .packets import gather as packed_at, put as put_packed


def initial_guess(ctx: Context, cam_old: CamParams, old: OldNode, event: str, w, n, v, omega, p_d, active,
                  jacobian: bool = False, done_deg: float | None = None, out: dict | None = None, refr=None):
    """The blended initial guess of docs/conventions.md §4: the diffuse guess ``p_d`` and a specular guess
    (reflection: mirror ``w + Z_s·ω`` about the tangent plane (w, n) and project it into the old
    camera; refraction: :func:`~specwarp.client.specular_solve.refracted_start` with ``refr``, its
    ``(eta_rel, flat)``), blended with
    ``λ = 1 − Δd/(Δd + Δs)``. Returns the best of {blend, p_d, p_s}: ``(p0, Δ0, d0, ok0)`` with the
    direction ``d0`` found there; with ``jacobian`` (and ``done_deg``), also ``(jx0, jy0)``: the
    analytic derivatives of the direction there (:func:`_direction_jacobian`), read from the same
    fetches, where the solver reads them (:func:`~specwarp.client.specular_solve._start_jacobian`)."""
    m = ctx.m
    taps = Taps(ctx, old.key, p_d.x, p_d.y, TAU_SPECULAR, active, pk=old.pk)
    zs = taps.z_best  # = nearest(Float, key), already fetched
    has_z = active & taps.valid
    if out is not None:  # the child's ray length at the parent's flow (0: none there)
        out["zs"] = dr.select(has_z, zs, 0.0)
    zs_inf = has_z & dr.isinf(zs)
    zs = dr.select(has_z & ~zs_inf, zs, 0.0)
    if event == "R":
        q = w + zs * omega
        q = q - 2.0 * dr.dot(q - w, n) * n
        dq = omega - 2.0 * dr.dot(omega, n) * n
    else:
        q, dq = refracted_start(cam_old.eye, w, n, v, omega, zs, *(refr or (None, None))), v
    xs, ys, _, front = cam_old.project(q)
    xd, yd, front_d = cam_old.project_dir(dq)
    p_s = m.Array2f(dr.select(zs_inf, xd, xs), dr.select(zs_inf, yd, ys))
    s_ok = has_z & dr.select(zs_inf, front_d, front)
    p_s = dr.select(s_ok, p_s, p_d)

    big = 180.0  # (Δ where a start has no valid fetch)
    if jacobian:  # (the blend: its direction, Jacobian, ok and Δ, formed in its branch below)
        def fetch(q, a):
            d_, jx_, jy_, ok_ = _direction_jacobian(ctx, old, w, q, a)
            return d_, jx_, jy_, ok_, dr.select(ok_, angle_deg(d_, omega), big)
    else:
        def fetch(q, a):
            d_, ok_ = _direction_at(ctx, old, w, q, a)
            return d_, None, None, ok_, dr.select(ok_, angle_deg(d_, omega), big)
    # the diffuse guess reads the same taps as Z_s, the specular guess its own; their Jacobians are
    # formed from those taps only where the solver needs them (below)
    d_d, ok_d = _direction_from_taps(ctx, taps, old, w, active)
    taps_s = Taps(ctx, old.key, p_s.x, p_s.y, TAU_SPECULAR, active & s_ok, pk=old.pk)
    if jacobian:  # (the direction as the Gauss–Newton loop forms it)
        d_s, _, _, ok_s = _direction_jacobian_from_taps(ctx, taps_s, old, w, active & s_ok)
    else:
        d_s, ok_s = _direction_from_taps(ctx, taps_s, old, w, active & s_ok)
    e_d = dr.select(ok_d, angle_deg(d_d, omega), big)
    e_s = dr.select(ok_s, angle_deg(d_s, omega), big)
    if out is not None:  # Δ of the parent flow's candidate (``p_d``), for the tests and eval (1e9: none)
        out["e_d"] = dr.select(ok_d, e_d, 1e9)
    lam = 1.0 - e_d / dr.maximum(e_d + e_s, 1e-12)
    p_b = lam * p_d + (1.0 - lam) * p_s
    if done_deg is not None:
        # a lane whose diffuse or specular guess already meets the solver's tolerance (a planar
        # mirror: the specular guess is exact) skips the blend's fetch, as a symbolic ``if``
        need = active & (dr.minimum(e_d, e_s) >= done_deg)

        def skip(q, a):
            z3 = m.Array3f(0.0)
            return z3, z3, z3, m.Bool(False) & a, m.Float(big)

        d_b, jxb, jyb, ok_b, e_b = dr.if_stmt(args=(p_b, need), cond=need, true_fn=fetch, false_fn=skip,
                                              label="initial guess blend")
    else:
        d_b, jxb, jyb, ok_b, e_b = fetch(p_b, active)
    p0, e0, d0, ok0 = p_b, e_b, d_b, ok_b
    wins = []
    for pc, ec, dc, okc in ((p_d, e_d, d_d, ok_d), (p_s, e_s, d_s, ok_s)):
        better = ec < e0
        p0, e0, d0, ok0 = dr.select(better, pc, p0), dr.select(better, ec, e0), dr.select(better, dc, d0), dr.select(better, okc, ok0)
        wins.append(better)
    if not jacobian:
        return p0, e0, d0, ok0
    return p0, e0, d0, ok0, *_start_jacobian(ctx, old, w, omega, taps, taps_s, active, s_ok, wins, d0, ok0,
                                             jxb, jyb, done_deg)


@dataclass
class Lanes:
    """The compacted lanes of one child's solve and the parent's warped geometry gathered there."""

    idx: UInt32  #: (L), the full-size pixel of each lane
    needed: Bool  #: (N), the child is needed at the pixel
    act: Bool  #: (L), the child is needed on the lane
    w: Array3f  #: (L), the parent's warped hit
    n: Array3f  #: (L), its normal
    v: Array3f  #: (L), its incoming ray
    mat: UInt32  #: (L), its material
    inside: Bool  #: (L), the parent's ray travels inside a medium
    p_d: Array2f  #: (L), the parent's flow (the diffuse guess)
    sibling_needed: Bool | None = None  #: (N), the sibling's ``needed`` (``share``)


def compact_lanes(m, n_pix: int, mats: MaterialArrays, event: str, parent: NewNode, share: str | None = None,
                  sibling: NewNode | None = None) -> Lanes:
    """The lanes where ``parent`` is valid, finite and its material has the ``event`` child, compacted
    with ``dr.compress``; with ``share`` (the sibling's event), the lanes where either is needed;
    with ``sibling``, the sibling's own compaction reused."""
    if sibling is not None:
        needed, idx, sib_needed = sibling.sibling_needed, sibling.lanes, None
    else:
        base = parent.valid & ~parent.inf
        needed = base & mats.has_child(parent.material, event, parent.valid)
        sel, sib_needed = needed, None
        if share is not None:
            sib_needed = base & mats.has_child(parent.material, share, parent.valid)
            sel = needed | sib_needed
            dr.eval(needed, sib_needed, sel)
        else:
            dr.eval(needed)  # once: the compaction below and the outputs read it
        # the last two pixels always join (masked off unless needed), so the lane count is never 0
        # and no Python branch depends on data (the warp can be frozen); never 1 either: a
        # ``dr.freeze`` recording made with one lane treats the lane arrays as scalars, and its
        # replays broadcast them (a tree whose child was needed nowhere, then one where it was)
        idx = dr.compress(sel | (dr.arange(m.UInt32, n_pix) >= n_pix - 2))

    def at(name, tp):  # (one packet load where the parent is packed)
        return packed_at(m, parent, name, tp, idx)

    return Lanes(idx=idx, needed=needed, act=dr.gather(m.Bool, needed, idx), w=at("P", m.Array3f),
                 n=at("normal", m.Array3f), v=at("dir_in", m.Array3f), mat=at("material", m.UInt32),
                 inside=at("inside", m.Bool), p_d=at("loc", m.Array2f), sibling_needed=sib_needed)


def _solve(ctx: Context, cam_old, old, event, ln: Lanes, omega, act, solver, max_iter, px_tol, ig_out, refr=None):
    """The initial guess and the solver on the active lanes: ``(p, Δ, iterations)``."""
    if solver == "gd":
        p0, e0, d0, ok0 = initial_guess(ctx, cam_old, old, event, ln.w, ln.n, ln.v, omega, ln.p_d, act,
                                        out=ig_out, refr=refr)
        dr.eval(p0, e0, omega, ln.w, act)
        return solve_gd(ctx, old, ln.w, omega, p0, e0, act, max_iter)
    if solver == "gn":
        # the best of the three starts; the solver's first fetch re-reads it with its Jacobian
        # (measured: a lighter start — the blend alone, one fetch less — cost 0.4 dB on glass-slab)
        p0, e0, d0, ok0, jx0, jy0 = initial_guess(ctx, cam_old, old, event, ln.w, ln.n, ln.v, omega,
                                                  ln.p_d, act, jacobian=True, done_deg=GN_TOL_DEG, out=ig_out,
                                                  refr=refr)
        return solve_gn(ctx, old, ln.w, omega, p0, e0, act, max_iter, GN_TOL_DEG, px_tol=px_tol,
                        start=(d0, jx0, jy0, ok0))
    raise ValueError(solver)  # validated at the boundary


def _hole_naive(cam_old, cam_new, ln: Lanes, conv, eps_deg: float):
    """The share of the naive warp's value where the node is needed but its solve did not reach
    Δ < ε (unverified: a best candidate with a larger Δ, or a hole that push–pull would fill from
    its neighbours, across silhouettes): 1 where the most parallax the naive value can have against
    any virtual image behind the parent's hit (:func:`~specwarp.client.parallax.parallax_deg`; ``|t|/d`` for a sideways move)
    is below ``eps_deg``, blended out linearly up to twice that; None without a new camera. Part of
    the parallax rule (``agree_mode="parallax"``, ``agree_px > 0``; measured: docs/client.md).
    (Formed in a symbolic ``if``: most SIMD packets have no such lane.)"""
    if cam_new is None:
        return None
    miss = ln.act & ~conv

    def share(w):
        return dr.clip(2.0 - parallax_deg(cam_old, cam_new, w) * (1.0 / eps_deg), 0.0, 1.0)

    return dr.if_stmt(args=(ln.w,), cond=miss, true_fn=share, false_fn=lambda w: dr.zeros(type(w.x), dr.width(w)),
                      label="hole naive")


def _put(m, n_pix: int, ln: Lanes, val):
    """A lane mask (Bool) scattered back to a full-size image that starts from zeros and gets the
    needed lanes. (Every other field travels in packets, ``packets.put``: written on *all*
    compacted lanes, so defined wherever the node is needed, and uninitialised elsewhere.)"""
    out = dr.zeros(m.Bool, n_pix)
    dr.scatter(out, val, ln.idx, ln.act)
    return out


def _warped_geometry(ctx: Context, ln: Lanes, old: OldNode, taps: Taps, omega, cand, child_inside,
                     unsure=None, sub_mats=None) -> dict:
    """An internal node's warped geometry at ``p*`` on the lanes (its children need it); with
    ``old.sub``, also ``sub``: the node's subtree radiance as the old view saw it, read through the
    parent's flow (as a leaf whose hit is refractive, see ``Warper``'s leaf_flow), else at ``p*``,
    which the composite takes where a needed child of this node was not found
    (:func:`specwarp.client.composite.fill_and_composite`); with ``unsure`` (``(at, the parent's
    turn)`` per lane: :mod:`specwarp.client.parallax`'s ``unsure_at``, ``warped_normal_turn``),
    also ``unsure``: the share of ``sub`` in the node's subtree radiance, ``min(turn / at, 1)`` with
    ``turn`` the larger of the parent's normal turn and half the node's own across the taps at
    ``p*`` (``parallax.normal_turn``); with ``sub_mats`` (the material arrays: a reflected node),
    ``unsure`` 0 and ``sub`` also where it was not found (``parallax.node_unsure``, ``refracted_sub``)."""
    m, n_pix = ctx.m, ctx.n
    # (the four taps' normals, read once: the interpolated normal and, for ``unsure``, its turn)
    tn = taps.values(m.Array3f, old.normal)
    nn = taps.lerp_values(m.Array3f, tn)
    nn = dr.select(dr.squared_norm(nn) > 1e-12, dr.normalize(nn), -omega)
    nn = dr.select(dr.dot(nn, omega) > 0.0, -nn, nn)
    out = dict(P=taps.lerp_p(old.P), inf=taps.nearest_inf() & cand, dir_in=omega,
               material=dr.select(cand, taps.nearest(m.UInt32, old.material), 0), normal=nn,
               inside=child_inside & cand)
    if unsure is not None or sub_mats is not None:
        out["unsure"] = node_unsure(m, unsure, taps, tn, cand)
    if old.sub is not None:
        if unsure is None and sub_mats is None:
            nt = Taps(ctx, old.key, ln.p_d.x, ln.p_d.y, TAU_DIFFUSE, cand, pk=old.pk)
            out["sub"] = dr.select(cand & nt.valid, nt.lerp(m.Array3f, old.sub), taps.lerp(m.Array3f, old.sub))
        else:  # also where it was not found (−1 where the parent's flow has no tap)
            out["sub"] = refracted_sub(ctx, old, ln, taps, cand, sub_mats)
    return out


def _leaf_read(ctx: Context, old: OldNode, ln: Lanes, spec_leaf):
    """A leaf read through the parent's flow on the compacted lanes: ``(rgb, use)``, ``use`` where
    the nearest tap's ``spec_leaf`` is set (its hit is refractive)."""
    lt = Taps(ctx, old.key, ln.p_d.x, ln.p_d.y, TAU_DIFFUSE, ln.act, pk=old.ck)
    ok_l = ln.act & lt.valid
    return dr.select(ok_l, lt.lerp_p(old.rgb), 0.0), ok_l & lt.nearest(ctx.m.Bool, spec_leaf)


def _colour_at(m, taps: Taps, old: OldNode, leaf_ck: bool):
    """The node's colour at the taps: from the packets the taps loaded (``leaf_ck``: a leaf's taps
    load ``old.ck``, its colour with the key), else one ``old.ck`` packet per tap (an internal
    node's taps load ``old.pk``, its position with the key, for its warped geometry), else three
    gathers per tap (bit-identical: the same weights, the same sums)."""
    if leaf_ck:
        return taps.lerp_p(old.rgb)
    if old.ck is None:
        return taps.lerp(m.Array3f, old.rgb)
    c = taps.lerp_packets(old.ck, 1)[0]
    return m.Array3f(c.x, c.y, c.z)


def _across_read(ctx: Context, old: OldNode, p, use, leaf_ck: bool):
    """The read at ``p`` across every finite depth (:data:`TAU_ACROSS`): a leaf's colour, else ``old.sub``."""
    t_all = Taps(ctx, old.key, p.x, p.y, TAU_ACROSS, use, pk=old.ck if leaf_ck else old.pk)
    return _colour_at(ctx.m, t_all, old, leaf_ck) if old.material is None else t_all.lerp(ctx.m.Array3f, old.sub)


@dr.syntax
def _across_edges(ctx: Context, old: OldNode, p, taps: Taps, leaf_ck: bool, cand, rgb, par):
    """A leaf's colour at ``p*`` where its taps straddle a depth edge of its own image, blended towards
    the read across it (:func:`_across_read`) by ``clip(2 − par/LEAF_EDGE_PX, 0, 1)``, ``par`` the
    parallax of :func:`~specwarp.client.parallax.parallax_px` (:data:`~.options.LEAF_EDGE_PX`); so is
    an internal node where its hit spawns no child (``cand``: those lanes), across its old subtree."""
    share = dr.clip(2.0 - par * (1.0 / LEAF_EDGE_PX), 0.0, 1.0)
    use = cand & ~taps.cont & (share > 0.0)
    if dr.hint(use, label="leaf across edges"):  # (a symbolic ``if``: most packets have no edge)
        rgb = rgb + share * (_across_read(ctx, old, p, use, leaf_ck) - rgb)
    return rgb


def _with_leaf_read(mode: str, use_par, rgb_l, p_d, cand, conv, rgb, p, delta, it_f, rigid):
    """The solve's outputs with the leaf read through the parent's flow where ``use_par`` (``mode
    "fallback"``: only where the solve did not converge): ``(valid, conv, rgb, loc, Δ, iterations,
    rigid)``."""
    if mode != "parent":
        use_par = use_par & ~conv
        cand = cand & ~use_par
    if rigid is not None:
        rigid = dr.select(use_par, 1.0, rigid)  # read through the parent's flow itself
    return (cand | use_par, conv | use_par, dr.select(use_par, rgb_l, rgb), dr.select(use_par, p_d, p),
            dr.select(use_par, 1e9, delta), dr.select(use_par, 0.0, it_f), rigid)


def _candidates(ctx: Context, mats: MaterialArrays, old: OldNode, p, e, act, eps_deg: float, fallback_deg: float):
    """Where the solve's ``p*`` is read: ``(conv, cand, taps, leaf_ck)``: ``conv`` Δ < ε, ``cand``
    the lanes read (``conv``, or the best candidate, see below), the taps at ``p*``, and whether they
    loaded the leaf's colour packets (:func:`_colour_at`); both masks on the node's own pixels."""
    m = ctx.m
    conv = act & (e < eps_deg)
    # the best candidate of a lane that did not converge (the solver keeps the smallest Δ it met:
    # ≤ the initial guesses', among them the parent's flow ``p_d``); used where its Δ is below
    # fallback_deg instead of leaving a hole (see FALLBACK_DEG). A leaf, or an internal node whose
    # hit there spawns no child (below): elsewhere an internal node's children are solved from its
    # warped geometry, which a wrong candidate would carry on
    best = act & (e < fallback_deg) if fallback_deg > eps_deg else conv
    cand = best if old.material is None else conv
    # (nothing is evaluated here: the read at p* runs in the solve's kernel, which holds Z_s at the
    # parent's flow, p*, Δ and the iterations in registers; measured, see docs/client.md "Speed")
    leaf_ck = old.material is None and old.ck is not None  # (see _colour_at)
    taps = Taps(ctx, old.key, p.x, p.y, TAU_SPECULAR, best, pk=old.ck if leaf_ck else old.pk)
    if old.material is not None and best is not conv:
        # an internal node's candidate on a surface that spawns no child (a diffuse wall seen in a
        # mirror at depth 2) is read as the leaf's would be at depth 1: nothing is solved from it.
        # (Measured with UNVERIFIED_SHARE 0.5, without -> with: silver-torus depth 2, 3 % sideways,
        # 2×2 specular gain −0.19 -> +0.39; gold-torus depth 2, 10 %, +1.54 / +1.36 -> +1.63 /
        # +1.81, unfiltered / 2×2)
        cand = conv | (best & ~mats.has_child(taps.nearest(m.UInt32, old.material), "R", best))
    # p* must lie on the node's own old image: a solution in the continuation of a surface beyond
    # its rim (where the fetch repeats the rim's values) is not one (measured: planar mirror within
    # 0.5 px on 98.8% of the accepted pixels instead of 98.4%; the PSNR table within 0.01 dB)
    on_node = taps.valid & taps.inside()
    return conv & on_node, cand & on_node, taps, leaf_ck


def specular_flow(ctx: Context, mats: MaterialArrays, cam_old: CamParams, event: str, parent: NewNode,
                  old: OldNode, solver: str = "gn", eps_deg: float = 1.0, max_iter: int = 10,
                  px_tol: float | None = None, leaf=None, share: str | None = None, sibling: NewNode | None = None,
                  parent_delta: bool = False, cam_new: CamParams | None = None, fallback_deg: float = FALLBACK_DEG,
                  agree_px: float = AGREE_PX, agree_mode: str = AGREE_MODE) -> NewNode:
    """Stage 5: warp child node ``old`` (event ``R``/``T``) of the warped ``parent`` (paper §3.4).

    At every new pixel where the parent is valid and its material has this child, compute the new
    specular direction ``ω`` from the warped position ``w``, normal ``n`` and incoming ray ``v``, then
    search the old image for ``p* = argmin ∠(ω, Ws(p) − w)``. Only those lanes run (compacted with
    ``dr.compress`` and gathered, :func:`compact_lanes`); ``Δ(p*) > eps_deg`` marks the pixel undefined.

    ``leaf = (spec_leaf, mode)``: a leaf child of the root with leaf materials (``Warper``'s
    ``leaf_flow``): on the same compacted lanes the leaf is first read through the parent's flow,
    and where its nearest tap's ``spec_leaf`` (Bool image) is set, that read is the result —
    ``mode "parent"``: those lanes skip the solve; ``"fallback"``: only where the solve did not
    converge. ``px_tol`` (``gn``): see :func:`solve_gn`. ``parent_delta``: also return, in
    ``NewNode.delta_parent``, the Δ of the parent flow's candidate ``p_d`` (1e9 where undefined).
    ``fallback_deg``, ``agree_px``, ``agree_mode``: see :data:`FALLBACK_DEG`, :data:`AGREE_PX` (and,
    with the parallax rule, :func:`_hole_naive`).

    Siblings (the R and T children of one parent) share one compaction: ``share`` (the sibling's
    event) compacts the lanes where either is needed and keeps them, with the sibling's ``needed``,
    in ``NewNode.lanes``/``sibling_needed``; the sibling passes this node as ``sibling`` and reuses
    both (one full-size mask kernel and one ``dr.compress`` less)."""
    m, N = ctx.m, ctx.n
    ln = compact_lanes(m, N, mats, event, parent, share, sibling)
    omega, ok, child_inside = specular_direction(ctx, mats, event, ln.v, ln.n, ln.mat, ln.inside, ln.act)
    act, use_par = ln.act, None
    if leaf is not None:
        rgb_l, use_par = _leaf_read(ctx, old, ln, leaf[0])
        if leaf[1] == "parent":
            act = act & ~use_par  # (not ``&=``: that would change ``ln.act`` in place)
    act = act & ok
    ig_out = {}  # receives the Δ of the parent flow's candidate and the child's Z_s there
    refr = None if event != "T" else (refraction_eta(mats, ln.mat, ln.inside, act),
                                      flat_parent(ctx, parent, ln.idx, ln.n, act))
    p, e, it = _solve(ctx, cam_old, old, event, ln, omega, act, solver, max_iter, px_tol, ig_out, refr)
    turn = None  # (the parallax rule: a move within the normals' error stays at a specular parent's flow)
    if cam_new is not None and agree_px > 0 and agree_mode == "parallax" and parent.lanes is not None:
        p, e, turn = shrink_to_parent(ctx, parent, ln, p, e, ig_out["e_d"], act, event, refr)
    conv, cand, taps, leaf_ck = _candidates(ctx, mats, old, p, e, act, eps_deg, fallback_deg)
    rgb = dr.select(cand, _colour_at(m, taps, old, leaf_ck), 0.0)
    if cam_new is not None and (old.material is None or old.sub is not None):
        edge = cand if old.material is None else cand & ~mats.has_child(taps.nearest(m.UInt32, old.material), "R", cand)
        rgb = _across_edges(ctx, old, p, taps, leaf_ck, edge, rgb, parallax_px(cam_old, cam_new, ln.w, ig_out["zs"]))
    delta = dr.select(act, e, 1e9)
    it_f = m.Float(dr.select(act, it, 0))
    valid, loc = cand, p
    rigid = rigidity(cam_old, cam_new, ln, ig_out["zs"], p, cand, agree_px, agree_mode)
    if use_par is not None:
        valid, conv, rgb, loc, delta, it_f, rigid = _with_leaf_read(leaf[1], use_par, rgb_l, ln.p_d, cand, conv, rgb,
                                                                    p, delta, it_f, rigid)
    hole_naive = None if rigid is None or agree_mode != "parallax" else _hole_naive(cam_old, cam_new, ln, conv, eps_deg)
    # ``valid``: the node was read here (converged, or its best candidate, see FALLBACK_DEG);
    # ``converged``: Δ < ε (the statistics, the flows)
    res = NewNode(valid=_put(m, N, ln, valid), needed=ln.needed, loc=None, P=None, inf=None, dir_in=None, rgb=None,
                  converged=_put(m, N, ln, conv))
    fields = dict(rgb=rgb, iters=it_f, loc=loc, rigid=rigid, hole_naive=hole_naive)
    if parent_delta:  # (Δ only for the flows: a leaf's two packets have no slot left)
        fields.update(delta=delta, delta_parent=dr.select(act, ig_out["e_d"], 1e9))
    res.lanes = ln.idx  # (the statistics sum over the lanes; in this kernel where it holds no dr.compress)
    res.stats = lane_sums(m, ln.act, ln.act & conv, it_f) if sibling is not None else None
    if share is not None and sibling is None:
        res.sibling_needed = ln.sibling_needed
    if old.material is not None:  # an internal node: its children need its warped geometry
        unsure = sub_mats = None  # (with a new camera: the old subtree also where it was not found)
        if hole_naive is not None and event == "T":
            unsure = (unsure_at(cam_old, cam_new, ln, eps_deg), warped_normal_turn(ctx, parent, ln) if turn is None else turn)
        elif hole_naive is not None:  # (a reflected node: ``parallax.node_unsure``)
            sub_mats = mats
        fields.update(_warped_geometry(ctx, ln, old, taps, omega, cand, child_inside, unsure, sub_mats))
    return _result(m, N, ln, res, fields)


def _result(m, n_pix: int, ln: Lanes, res: NewNode, fields: dict) -> NewNode:
    """``res`` with the lane values ``fields`` scattered back to the full-size pixels: the masks
    (Bool) as Bool images, the rest in packets (:func:`specwarp.client.packets.put`)."""
    fields = {k: v for k, v in fields.items() if v is not None}
    for k in [k for k, v in fields.items() if isinstance(v, m.Bool)]:
        setattr(res, k, _put(m, n_pix, ln, fields.pop(k)))
    return put_packed(m, n_pix, ln.idx, fields, res)
