"""The geometric measures behind the client's "never worse than naive" rules (docs/client.md):
how much parallax the naive value can have against a node's virtual image, and how fast the
estimated normals that place a refracted node turn (its confidence), and a refracted node's old
subtree read through the parent's flow where it was not found. Functions of the compacted
lanes of one child's solve (``specular_flow.Lanes``: ``w``, the parent's warped hit; ``n``, its
normal; ``idx``, ``act``, ``mat``) and of the cameras as data.
"""
from __future__ import annotations

import drjit as dr

from .context import Context
from .kernels import angle_deg
from .options import NORMAL_ERR, UNSURE_TURN
from .packets import gather as packed_at
from .taps import TAU_DIFFUSE, Taps
from .types import NewNode


def parallax_px(cam_old, cam_new, w, zs):
    """The largest parallax (new-image pixels) between the surface point ``w`` and a virtual image
    on the old eye's ray through it, at most ``zs`` behind it (``+inf``, or 0 where unknown: at
    infinity, the worst case): the distance between their projections into the new camera (they
    coincide in the old one). 0 for a pure rotation; a large value where either is behind the new
    camera."""
    u = dr.normalize(w - cam_old.eye)
    x0, y0, _, f0 = cam_new.project(w)
    inf = dr.isinf(zs) | ~(zs > 0.0)
    xp, yp, _, fp = cam_new.project(w + dr.select(inf, 0.0, zs) * u)
    xd, yd, fd = cam_new.project_dir(u)
    xv, yv, fv = dr.select(inf, xd, xp), dr.select(inf, yd, yp), dr.select(inf, fd, fp)
    return dr.select(f0 & fv, dr.sqrt(dr.square(x0 - xv) + dr.square(y0 - yv)), 1e9)


def rigidity(cam_old, cam_new, ln, zs_d, p, cand, agree_px: float, agree_mode: str):
    """How rigidly a child node moves with its parent on each lane of its solve (``ln``, the
    ``specular_flow.Lanes``; ``zs_d`` its ray length at the parent's flow; ``p``, ``cand`` the
    solve's ``p*`` and the lanes read there), in [0, 1] (see
    :func:`specwarp.client.composite.keep_naive_where_rigid`); None where the rule is off."""
    if agree_px <= 0:
        return None
    if agree_mode == "parallax" and cam_new is not None:
        # the parallax between the surface point and the node's virtual image (on the old eye's
        # ray through it, at most Z_s behind it) in the new image, in pixels (f·|t|·(1/d −
        # 1/(d + Z_s)) for a sideways move; much less for a move along the ray, as forward); 0
        # for a pure rotation, whatever the solver found
        par = parallax_px(cam_old, cam_new, ln.w, zs_d)
        # (on every needed lane: one the solve skipped, as total internal reflection, too)
        return dr.select(ln.act, dr.clip(2.0 - par * (1.0 / agree_px), 0.0, 1.0), 0.0)
    # the solve stayed within agree_px of the parent's flow
    return dr.select(cand, dr.clip(2.0 - dr.norm(p - ln.p_d) * (1.0 / agree_px), 0.0, 1.0), 0.0)


def parallax_deg(cam_old, cam_new, w):
    """The largest parallax (degrees, seen from the new eye) between the surface point ``w`` and a
    virtual image anywhere behind it on the old eye's ray through it (at infinity): the angle
    between the old ray's direction and ``w`` seen from the new eye; ``|t|/d`` for a sideways move,
    0 for a pure rotation."""
    u = dr.normalize(w - cam_old.eye)
    return angle_deg(dr.normalize(w - cam_new.eye), u)


def normal_turn(taps: Taps, tn):
    """The largest angle (degrees) between the estimated normals ``tn`` of two horizontally or
    vertically adjacent taps of ``taps`` that both take part in the fetch: how fast the normal
    field turns per pixel there (0 where fewer than two adjacent taps do)."""
    turn = taps.m.Float(0.0)
    for a, b in ((0, 1), (2, 3), (0, 2), (1, 3)):
        both = taps.ok[a] & taps.ok[b] & (taps.w[a] > 0.0) & (taps.w[b] > 0.0)
        turn = dr.maximum(turn, dr.select(both, angle_deg(tn[a], tn[b]), 0.0))
    return turn


def warped_normal_turn(ctx: Context, node: NewNode, ln):
    """The largest angle (degrees) between the warped normal of ``node`` (the parent of the lanes
    ``ln``) at each lane's new pixel and at its four neighbours on the same surface (valid, finite,
    same material): how fast the parent's normal field turns per new pixel there."""
    m, width, height = ctx.m, ctx.width, ctx.height
    x, y = m.Int32(ln.idx % width), m.Int32(ln.idx // width)
    turn = m.Float(0.0)
    for dx, dy in ((1, 0), (-1, 0), (0, 1), (0, -1)):
        xx, yy = x + dx, y + dy
        inb = ln.act & (xx >= 0) & (xx < width) & (yy >= 0) & (yy < height)
        j = m.UInt32(dr.clip(yy, 0, height - 1) * width + dr.clip(xx, 0, width - 1))
        ok = inb & dr.gather(m.Bool, node.valid, j, inb)
        ok &= ~packed_at(m, node, "inf", m.Bool, j, ok) & (packed_at(m, node, "material", m.UInt32, j, ok) == ln.mat)
        turn = dr.maximum(turn, dr.select(ok, angle_deg(ln.n, packed_at(m, node, "normal", m.Array3f, j, ok)), 0.0))
    return turn


def unsure_at(cam_old, cam_new, ln, eps_deg: float):
    """The normal turn per pixel (degrees) at which a refracted internal node takes its old subtree
    alone (``NewNode.unsure`` = 1; a share in proportion below), per lane: ``UNSURE_TURN`` times
    the larger of ε and :func:`parallax_deg` (``|t|/d`` for a sideways move), the most parallax
    the naive value can have against any virtual image behind the parent's hit (as
    ``specular_flow._hole_naive``). The normals are a 7×7 blur (σ 1.5 px)
    of cross products of depth differences: where the normal field turns fast (a small curved body,
    a rim, where the window is truncated) the blur's error grows with that turn; the parent's
    normal places the node (its refracted ray) and the node's own normal refracts its children
    once more; the naive value's error grows with the translation instead. None without a new
    camera."""
    if cam_new is None:
        return None
    return UNSURE_TURN * dr.maximum(parallax_deg(cam_old, cam_new, ln.w), eps_deg)


def node_unsure(m, unsure, taps: Taps, tn, cand):
    """An internal node's ``NewNode.unsure`` on the lanes of its solve. A refracted node (``unsure``
    = ``(at, the parent's turn)``: :func:`unsure_at`, :func:`warped_normal_turn`): ``min(turn / at,
    1)``, ``turn`` the larger of the parent's normal turn per new pixel and half the node's own
    across the taps at ``p*`` (:func:`normal_turn` of their normals ``tn``). A reflected node
    (``unsure`` None): 0, its ``sub`` also where it was not found and the old hit at the parent's
    flow spawns a child (:func:`refracted_sub`; ``composite.unread_refracted``)."""
    if unsure is None:
        return dr.zeros(m.Float, dr.width(cand))
    at, par_turn = unsure
    turn = dr.maximum(par_turn, 0.5 * normal_turn(taps, tn))
    return dr.select(cand, dr.minimum(turn / at, 1.0), 0.0)


def refracted_sub(ctx: Context, old, ln, taps: Taps, cand, mats=None):
    """A refracted internal node's ``NewNode.sub`` on the lanes ``ln`` of its solve: its old subtree
    radiance read through the parent's flow, on every needed lane (not only where it was found:
    :func:`specwarp.client.composite.unread_refracted`), at ``p*`` where it was found and the
    parent's flow has no tap, and −1 (no radiance is negative) where neither. With ``mats`` (a
    reflected node), the read through the parent's flow only where its nearest tap's hit spawns a
    child (there the old subtree is the old view's recomposition; elsewhere the node is a leaf, and
    an unfound lane keeps the depth-1 leaf's hole)."""
    m = ctx.m
    nt = Taps(ctx, old.key, ln.p_d.x, ln.p_d.y, TAU_DIFFUSE, ln.act, pk=old.pk)
    at_pd = nt.lerp(m.Array3f, old.sub)
    hole = dr.select(cand, taps.lerp(m.Array3f, old.sub), -1.0)
    if mats is None:
        return dr.select(nt.valid, at_pd, hole)
    spawns = mats.has_child(nt.nearest(m.UInt32, old.material), "R", nt.valid & ~cand)
    return dr.select(cand, dr.select(nt.valid, at_pd, hole), dr.select(spawns, at_pd, -1.0))


def shrink_to_parent(ctx: Context, parent: NewNode, ln, p, e, e_d, act, event: str, refr=None):
    """The solve's ``(p*, Δ)`` of a node whose ``parent`` is a specular node, shrunk towards the
    parent's flow ``ln.p_d`` (Δ there: ``e_d``) where the move is not significant against the error
    the reconstructed normals put on ``ω``: ``σ = g·NORMAL_ERR·turn²`` degrees (``turn``:
    :func:`warped_normal_turn`; ``g`` = dω/dn: 2 for a reflection, ``|1 − η₁/η₂|`` for a refraction,
    ``refr[0]``; :data:`~specwarp.client.options.NORMAL_ERR`); the solve's share
    ``s = clip(Δ(p_d)/σ − 1, 0, 1)``: ``p_d`` where ``Δ(p_d) ≤ σ`` (there ``p_d`` agrees with ``ω``
    as well as its error allows, and a move with the parent is immune to the normals' error),
    ``p*`` beyond ``2σ``; Δ along the segment as a cone's, ``(1 − s)·Δ(p_d) + s·Δ(p*)`` (the read
    location's: kept at a ``p_d`` with Δ ≥ ε, the lane counts as unverified). Returns ``(p, Δ, turn)``."""
    turn = warped_normal_turn(ctx, parent, ln)
    sig = (NORMAL_ERR * turn * turn) * (2.0 if event == "R" else dr.abs(1.0 - refr[0]))
    s = dr.select(act & (e_d < 1e8) & (sig > 0.0), dr.clip(e_d / dr.maximum(sig, 1e-12) - 1.0, 0.0, 1.0), 1.0)
    return ln.p_d + s * (p - ln.p_d), dr.select(s < 1.0, (1.0 - s) * e_d + s * e, e), turn
