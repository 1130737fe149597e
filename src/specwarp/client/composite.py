"""Stage 7 (paper §3.5, docs/conventions.md §3): the composite ``I = D + w_R·R + w_T·T``
(recursively) with Fresnel weights at the new view, the hole filling of every node's subtree
radiance (bottom-up) and the rigid-subtree rule (keep the naive warp's value where the subtree
moves with the surface).
"""
from __future__ import annotations

import drjit as dr

from ..raytree import child_path, node_depth
from .holes import push_pull_many
from .kernels import KIND_DIFFUSE, MaterialArrays
from .options import AGREE_MODE
from .packets import reader, reread
from .taps import TAU_DIFFUSE, Taps
from .types import NewNode, OldNode
from .context import Context


def _radiance(ctx: Context, mats: MaterialArrays, p: str, nodes: dict, filled: dict, out: dict | None = None):
    kids = {cp: _radiance(ctx, mats, cp, nodes, filled, out) for cp in (child_path(p, e) for e in "RT") if cp in nodes}
    rad = local_radiance(ctx, mats, p, nodes, kids, base=formed(filled[p]))
    if out is not None:
        out[p] = rad
    return rad


def node_radiance(ctx: Context, mats: MaterialArrays, paths: list[str], nodes: dict, filled: dict,
                  out: dict | None = None):
    """Stage 7: ``I(node) = rgb(node) + Σ_c w_c·I(c)`` from the leaves up (docs/conventions.md §3), with Fresnel
    weights of the node's material at ``cos θ = −dir_in·n`` (negative when the ray travels inside
    the medium). ``filled``: hole-filled rgb per path. Returns the root radiance (Array3f);
    ``out``: also receives every node's subtree radiance ({path: Array3f}).

    (A module-level recursion, not a recursive closure: a closure that refers to itself is a
    reference cycle that would keep every array of the frame alive until the next GC pass.)"""
    return _radiance(ctx, mats, "D", nodes, filled, out)


def local_radiance(ctx: Context, mats: MaterialArrays, p: str, nodes: dict, filled_children: dict, base=None,
                   branch: bool = True):
    """``I(p) = base + Σ_c w_c·F(c)`` at one node, from its children's *hole-filled subtree
    radiance* ``F(c)`` (``filled_children``); ``base`` defaults to the node's own ``rgb``. Used
    bottom-up by :func:`fill_and_composite` and recursively by :func:`node_radiance`. ``branch``:
    as ``MaterialArrays.weights``'."""
    m = ctx.m
    node = nodes[p]
    c = node.rgb if base is None else base
    kids = [(e, child_path(p, e)) for e in "RT" if child_path(p, e) in filled_children]
    if not kids or node.material is None:
        return c
    # a symbolic ``if``: SIMD packets of diffuse surfaces only (no child needed anywhere in them)
    # skip the Fresnel weights and the children's reads (in a frozen warp, also their last push)
    return _add_children(mats, node, nodes, kids, filled_children, m.Array3f(c), branch)


def fresnel_weights(mats: MaterialArrays, node: NewNode, branch: bool = True):
    """The composite weights ``(w_R, w_T)`` of ``node``'s material at the new view, at
    ``cos θ = −dir_in·n`` (negative when the ray travels inside the medium)."""
    cos_i = dr.abs(dr.dot(node.dir_in, node.normal))
    cos_i = dr.select(node.inside, -cos_i, cos_i)
    return mats.weights(node.material, cos_i, node.valid, branch)


@dr.syntax
def _add_children(mats: MaterialArrays, node: NewNode, nodes: dict, kids, filled_children: dict, c, branch=True):
    """``c + Σ_c w_c·F(c)`` on the node's non-diffuse pixels (a symbolic ``if``), ``c`` elsewhere."""
    if dr.hint(node.valid & (mats.kind_of(node.material, node.valid) != KIND_DIFFUSE), label="composite children"):
        # (the geometry read from its packets here: SIMD packets of diffuse surfaces load none of it)
        w_r, w_t = fresnel_weights(mats, reread(mats.m, dr.width(node.valid), node, ("dir_in", "normal")), branch)
        for e, cp in kids:
            # (``NewNode.weight``: given weights, the error budget's Fresnel oracle)
            wgt = nodes[cp].weight if nodes[cp].weight is not None else (w_r if e == "R" else w_t)
            c = c + dr.select(nodes[cp].needed, wgt * formed(filled_children[cp]), 0.0)
    return c


def formed(f):
    """A hole-filled radiance of :func:`fill_and_composite`'s ``filled``: formed here if it is a
    function (the finest push–pull level of ``holes.push_pull_many(lazy=True)``, formed inside
    the reader's symbolic ``if``), else as it is."""
    return f() if callable(f) else f


def rigid_share(ctx: Context, paths, nodes: dict, agree_mode: str = AGREE_MODE, reread: bool = False):
    """The share ``a`` in [0, 1] of the naive warp's value at each new pixel (see
    :func:`keep_naive_where_rigid`): the smallest ``NewNode.rigid`` of the needed child nodes
    (:func:`specwarp.client.specular_flow.specular_flow`, ``agree_mode`` as there:
    ``clip(2 − parallax/agree_px, 0, 1)``), or the largest ``NewNode.hole_naive`` of a needed node
    that was not found, if larger; 0 where the root was not found or no child is needed.
    None where the rule is off (``agree_px`` 0: no ``rigid``) or the tree has no children.
    ``reread``: the share formed in a symbolic ``if`` on the pixels where a child is needed, its
    children's ``rigid`` and ``hole_naive`` read from their packets there (the same values:
    SIMD packets where no child is needed load none of them)."""
    m = ctx.m
    kids = [p for p in paths if p != "D"]
    if not kids or any(nodes[p].rigid is None for p in kids):
        return None
    anyk = dr.zeros(m.Bool, ctx.n)
    for p in kids:
        anyk |= nodes[p].needed
    where = nodes["D"].valid & anyk
    if reread:
        return _rigid_where(m, ctx.n, kids, nodes, agree_mode, where)
    return dr.select(where, _share(m, kids, nodes, agree_mode), 0.0)


def _share(m, kids, nodes: dict, agree_mode: str):
    """:func:`rigid_share` before its mask: ``max(min rigid, max hole_naive)`` over the needed ``kids``."""
    a = m.Float(1.0)
    hole = m.Float(0.0)
    for p in kids:
        nw = nodes[p]
        # (each node against its parent: the product over a path is its rigidity against the root)
        r = nw.rigid if agree_mode == "parallax" else dr.select(nw.valid, nw.rigid, 0.0)
        a = dr.minimum(a, dr.select(nw.needed, r, 1.0))
        if nw.hole_naive is not None:  # a needed node not found (specular_flow._hole_naive)
            hole = dr.maximum(hole, dr.select(nw.needed, nw.hole_naive, 0.0))
    return dr.maximum(a, hole)


@dr.syntax
def _rigid_where(m, n: int, kids, nodes: dict, agree_mode: str, cond):
    """:func:`_share` where ``cond`` (a symbolic ``if``; the children's ``rigid`` and ``hole_naive``
    read from their packets inside it), 0 elsewhere."""
    share = m.Float(0.0)
    if dr.hint(cond, label="rigid share"):
        share = _share(m, kids, {p: reread(m, n, nodes[p], ("rigid", "hole_naive")) for p in kids}, agree_mode)
    return share


def naive_read(ctx: Context, rootw: NewNode, old_root: OldNode, old_composite_k, active):
    """The naive warp's value at the new pixels (the old composite read through the root's flow):
    the root read's own (``NewNode.naive`` of ``diffuse_flow.warp_root``), else one more fetch
    (of ``old_composite_k``: the composite and the root's key, one packet per tap)."""
    if rootw.naive is not None:
        return rootw.naive
    taps = Taps(ctx, old_root.key, rootw.loc.x, rootw.loc.y, TAU_DIFFUSE, active, pk=old_composite_k)
    return dr.select(active & taps.valid, taps.lerp_p(None), 0.0)


def keep_naive_where_rigid(ctx: Context, paths, nodes: dict, old_root: OldNode, old_composite_k, img,
                           agree_mode: str = AGREE_MODE):
    """Where the subtree moves rigidly with the root, keep the naive warp's value (never worse
    than naive by construction under a pure rotation, where the diffuse flow is exact for every
    node: recomposing the nodes would only add their separate resampling and Fresnel weights
    recomputed from interpolated normals): ``a·naive + (1 − a)·img`` with ``a`` of
    :func:`rigid_share`, ``naive`` of :func:`naive_read` (a symbolic ``if`` on ``a > 0``)."""
    a = rigid_share(ctx, paths, nodes, agree_mode, reread=True)
    if a is None:
        return img
    return _blend_naive(ctx, nodes["D"], old_root, old_composite_k, ctx.m.Array3f(img), a)


@dr.syntax
def _blend_naive(ctx: Context, rootw: NewNode, old_root: OldNode, old_composite_k, img, a):
    """``a·naive + (1 − a)·img`` where ``a > 0`` (a symbolic ``if``: packets with no rigid pixel skip
    the naive read), ``img`` elsewhere."""
    use = a > 0.0
    if dr.hint(use, label="keep naive where rigid"):
        # (the naive value read from the root's packets here, see ``reread``)
        img = a * naive_read(ctx, reread(ctx.m, ctx.n, rootw, ("naive",)), old_root, old_composite_k, use) \
            + (1.0 - a) * img
    return img


def unverified_subtree(p: str, nodes: dict, rad):
    """An internal node's subtree radiance ``rad``, replaced where the node was found but a needed
    child of it was not (its warped geometry is then unverified: the children's holes, filled by
    push–pull across the node's silhouette, and Fresnel weights from its estimated normal cost more
    than naive shows) by its old subtree radiance read through the parent's flow (``NewNode.sub``,
    :func:`specwarp.client.specular_flow.specular_flow`): the old view's own recomposition of that
    subtree, from the same node of the same object. Measured on docs/evaluation_results.md's rows
    at depth 2 (320×180, specular PSNR gain over naive, before -> after): glass-sphere head −0.16 ->
    +0.25, glass-torus 3% sideways −0.54 -> −0.49, head −1.18 -> −1.07, 10% +0.15 -> +0.48;
    room-xml 3% −0.92 -> −0.74, head −1.11 -> −0.91, 10% +0.46 -> +0.64; glass-panes 10% +5.42 ->
    +5.55; every other row tried within 0.01 dB (160×90 glass ball at 10%: +0.77 -> +1.92).

    Returns ``(radiance, use)``: ``use`` where it is ``NewNode.sub`` alone (None: nowhere): the
    node was found and a needed child of it was not, or its normals' share ``NewNode.unsure``
    (:func:`specwarp.client.parallax.unsure_at`: ``rad`` blended towards ``sub`` by it) is 1.
    Also the batched warp's rule (:mod:`specwarp.client.batch`)."""
    node = nodes[p]
    if node.sub is None:
        return rad, None
    miss = None
    for e in "RT":
        cp = child_path(p, e)
        if cp in nodes:
            m_ = nodes[cp].needed & ~nodes[cp].valid
            miss = m_ if miss is None else (miss | m_)
    if miss is None:
        return rad, None
    if node.unsure is not None:  # its normals turn fast: the old subtree's share
        rad = dr.select(node.valid, rad + node.unsure * (node.sub - rad), rad)
        miss = miss | (node.unsure >= 1.0)
    use = node.valid & miss
    hole = unread_refracted(node)
    if hole is not None:
        use = use | hole
    return dr.select(use, node.sub, rad), use


def unread_refracted(node: NewNode):
    """Where a refracted internal node (one with ``NewNode.unsure``: the refracted-node rule,
    :func:`specwarp.client.parallax.unsure_at`) is needed but was not found and its old subtree
    radiance was read through the parent's flow (``NewNode.sub`` ≥ 0,
    :func:`specwarp.client.parallax.refracted_sub`); so is a reflected internal node (``unsure``
    0), where the old hit at the parent's flow spawns a child; None for other nodes. There the old view's
    recomposition of that subtree stands in for the hole and counts in the fill as a value read
    at an unverified candidate does (:func:`fill_weight`): two estimates of a value the solve did
    not find, instead of push–pull's smear of the neighbours alone. (A ball refracts a minified,
    inverted room that it images close to itself, which the parent's flow carries almost rightly;
    at 10 % sideways the T solve of the three small glass balls of ``benchmarks/unseen_scenes.py``
    finds 68 % of their T lanes; their gain over naive at depth 2 +0.13 / −0.22 -> +0.36 / +0.13 dB,
    unfiltered / 2×2; docs/client.md.)"""
    if node.unsure is None or node.sub is None:
        return None
    return node.needed & ~node.valid & (node.sub.x >= 0.0)


def fill_weight(node: NewNode, share: float):
    """The weight of a node's pixels in its hole filling: 1 where it was found (Δ < ε), ``share``
    where it was read at an unverified candidate (``valid`` but not ``converged``: the rest of its
    value is push–pull's estimate from its neighbours, ``options.UNVERIFIED_SHARE``) and, at most
    1, where :func:`unread_refracted` holds; 0 at a hole; ``valid`` itself where every pixel counts
    fully."""
    hole = unread_refracted(node)
    if share >= 1.0 or node.converged is None:
        if hole is None:
            return node.valid
        w = dr.select(node.valid, 1.0, 0.0)
    else:
        w = dr.select(node.converged, 1.0, dr.select(node.valid, share, 0.0))
    return w if hole is None else dr.select(hole, min(share, 1.0), w)


def fill_and_composite(ctx: Context, mats: MaterialArrays, paths: list[str], nodes: dict, mark=None,
                       before_composite=None, unverified_share: float = 1.0):
    """Stages 6 + 7 bottom-up: for the deepest level first, every node's subtree radiance
    ``I(p) = rgb(p) + Σ_c w_c·F(c)`` is formed where the node was found, then hole-filled by
    push–pull over the node's valid pixels, ``F(p)`` (all nodes of a level in one lockstep pyramid).
    Filling the subtree radiance, not just the node's own colour, keeps the contribution of an
    internal node's children where the node itself did not converge (a glass face whose own colour
    is 0). A pixel read at an unverified candidate keeps ``unverified_share`` of its value and takes
    the rest from the fill (:func:`fill_weight`). Returns ``(composite at valid root pixels, {path:
    F(path)})`` (each ``F`` a function that forms it, see :func:`formed`); the root's holes are
    left to the caller. ``before_composite``: called just before
    the composite is evaluated."""
    filled: dict = {}
    depth = max((node_depth(p) for p in paths), default=0)
    for lv in range(depth, 0, -1):
        level = [p for p in paths if node_depth(p) == lv]
        rad = [unverified_subtree(p, nodes, local_radiance(ctx, mats, p, nodes, filled, branch=False))[0]
               for p in level]
        # (a leaf's radiance is its colour: pulled straight from its packet, not written out first)
        # (lazy: each finest level is formed where its parent's composite reads it, inside that
        # symbolic ``if`` on the parent's non-diffuse pixels: SIMD packets of diffuse surfaces
        # load none of it)
        outs = push_pull_many(ctx, [(r, fill_weight(nodes[p], unverified_share), reader(ctx.m, nodes[p], "rgb", r))
                                    for r, p in zip(rad, level)], lazy=True)
        filled.update(zip(level, outs))
        if mark is not None:
            # the coarse levels are evaluated; the finest stays lazy, fused into its reader (the
            # composite's branch on non-diffuse pixels, or the next level's pyramid), so it is
            # formed only where a parent needs it (measured at 720p, pool: a 2.4 ms full-size
            # R+T kernel less, with 2 threads)
            mark("hole_fill." + "+".join(level))
    img = local_radiance(ctx, mats, "D", nodes, filled, branch=False)  # (see MaterialArrays.weights)
    if before_composite is not None:
        # (full-size reductions scheduled here run in the composite's kernel, not in one of
        # their own: measured at 720p, 2 threads, R+T fill −1.1 ms, composite +0.7 ms)
        before_composite()
    if mark is not None:
        mark("composite", img)
    return img, filled
