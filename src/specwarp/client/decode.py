"""The decode (paper §3.3, docs/conventions.md §4): stage 1, root positions
``Wd = eye + Z·dir(pixel)``; stage 3, specular positions ``Ws = W_parent + Z_s·reflect/refract(v, n, η)``;
a whole tree's decode (:func:`decode_tree`: positions, normals, specular positions, the old
composite, the interleaved copies the fetches read). Stage 2, the normals, is
:mod:`specwarp.client.normals`; the block-layout kernels on the uploaded planes (a node's colour,
the root's ray directions) are :mod:`specwarp.client.upload`.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import drjit as dr

from ..raytree import child_path, parent_of
from .composite import node_radiance
from .context import Context
from .kernels import (KIND_DIELECTRIC, KIND_DIFFUSE, KIND_THIN, CamParams, MaterialArrays, interleave,
                      pixel_grid, reflect, refract, total)
from .normals import BLOCK, reconstruct_normals
from .normals_fit import fit_normals
from .upload import block_ray_dirs, upload_rgb
from .types import Array3f, Bool, Float, NewNode, OldNode, UInt32


def decode_positions(ctx: Context, cam, z, valid):
    """Root positions (paper §3.3, "Diffuse position"): ``Wd = eye + Z·dir(pixel centre)``.

    Args:
        z: (N) Float ray length from the eye, +inf = environment. valid: (N) Bool.
    Returns:
        ``(P, dir, inf, valid)``: Array3f position (or unit direction where ``inf``), Array3f unit
        ray direction, Bool, and ``valid & (z > 0)`` (non-positive and NaN depths are invalid). The
        directions in the block layout where the width is a multiple of 8
        (:func:`~specwarp.client.upload.block_ray_dirs`, the same bits).
    """
    m, width, height = ctx.m, ctx.width, ctx.height
    if width % BLOCK == 0:
        d, valid = block_ray_dirs(m, cam, width, height, z, valid)
    else:
        _, x, y = pixel_grid(m, width, height)
        d, valid = cam.ray_dir(x, y), valid & (z > 0.0)
    inf = valid & dr.isinf(z)
    zz = dr.select(valid & ~inf, z, 0.0)
    P = dr.select(inf, d, cam.eye + zz * d)
    return P, d, inf, valid


def specular_direction(ctx: Context, mats: MaterialArrays, event: str, v, n, mat, inside, active=True):
    """The child ray of ``event`` at a hit: reflect, or refract with ``η`` from the material table
    on the correct side (``inside``: the ray travels in the medium, relative IOR ``η``; else ``1/η``);
    a thin dielectric transmits undeviated. Returns ``(direction, ok, child_inside)``."""
    m = ctx.m
    if event == "R":
        return reflect(v, n), m.Bool(active), inside
    kind = mats.kind_of(mat, active)
    eta = dr.select(active, mats.eta_of(mat, active), 1.0)
    eta_rel = dr.select(inside, eta, dr.rcp(eta))
    t, ok = refract(v, n, eta_rel)
    thin = kind == KIND_THIN
    t = dr.select(thin, v, t)
    ok = active & (ok | thin)
    child_inside = dr.select(kind == KIND_DIELECTRIC, ~inside, inside)
    return t, ok, child_inside


def specular_positions(ctx: Context, mats: MaterialArrays, event: str, parent: OldNode, z, valid):
    """Stage 3 (paper Eq. 1): ``Ws = W_parent + Z_s·ŝ`` with ``ŝ`` the reflected or refracted
    parent ray. Returns ``(P, dir, inf, inside, ok)``; ``P`` is the direction where ``Z_s = +inf``."""
    d, ok, inside = specular_direction(ctx, mats, event, parent.dir_in, parent.normal, parent.material, parent.inside, parent.valid)
    ok &= valid & parent.valid & ~parent.inf
    inf = ok & dr.isinf(z)
    zz = dr.select(ok & ~inf, z, 0.0)
    P = dr.select(inf, d, parent.P + zz * d)
    return P, d, inf, inside, ok


# =================================================================================== the whole tree
@dataclass
class Decoded:
    """What :func:`decode_tree` returns.

    Attributes:
        nodes: {path: OldNode} in pre-order.
        comp_k: (4N) Float, the old composite and the root's key interleaved (the naive warp's read;
            the composite itself is no array of its own: :func:`composite_of`).
        leaf_refr: {leaf path: Bool}: where a child of the root that is a leaf hit a refractive
            surface (``leaf_flow`` not ``specular``). leaf_mat: {leaf path: UInt32} its materials.
        counts: (len(leaf_refr)) Float: the pixel counts of ``leaf_refr``, in its order (one
            buffer: one host read, no kernel that gathers them).
    """

    nodes: dict[str, OldNode]
    comp_k: Float
    leaf_refr: dict[str, Bool] = field(default_factory=dict)
    leaf_mat: dict[str, UInt32] = field(default_factory=dict)
    counts: Float | None = None


def _root_node(ctx: Context, cam: CamParams, up) -> OldNode:
    """Stage 1 on the uploaded root ``(rgb, z, valid, material)`` (``rgb``: 3·N Float, interleaved);
    non-positive and NaN depths are invalid. ``z`` stays the upload (read only where ``valid``: no
    copy), the key is written by the colour's kernel (the depths as packets)."""
    m = ctx.m
    rgb, z, valid, mat = up
    P, d, inf, valid = decode_positions(ctx, cam, z, valid)
    ctx.mark("decode_positions", d, valid)  # (kernels of at most MAX_OUTPUTS outputs)
    ctx.mark("decode_positions", P, inf)
    if ctx.n % BLOCK == 0:
        rgb, key = _colour(ctx, rgb, valid, z, key=True)
    else:
        rgb, key = _colour(ctx, rgb, valid), dr.select(valid, z, -1.0)
        ctx.mark("decode_positions", key)
    return OldNode(valid=valid, key=key, z=z, inf=inf, P=P, dir_in=d, rgb=rgb, material=mat,
                   inside=dr.zeros(m.Bool, ctx.n))


def _colour(ctx: Context, flat, valid, z=None, planes: bool = True, key: bool = False):
    """A node's colour from its interleaved upload, 0 where not ``valid`` (evaluated first): one
    kernel of packet loads and stores (:func:`upload_rgb`) instead of an upload of the channels and
    a second pass that masks them (720p, three nodes: 1.3 ms less)."""
    ctx.mark("upload", valid)
    rgb = upload_rgb(ctx.m, flat, ctx.n, valid, z, planes, key)
    ctx.mark("upload", *(rgb if isinstance(rgb, tuple) else (rgb,)))
    return rgb


def _child_node(ctx: Context, mats: MaterialArrays, event: str, parent: OldNode, up, leaf: bool = False) -> OldNode:
    """Stage 3 on an uploaded child ``(rgb, z, valid, material)`` of the decoded ``parent``.
    ``leaf`` (and N a multiple of 8): its position, colour and key only inside its packets ``pk``
    and ``ck``, and no direction or ``inside`` (no consumer of the prepared tree reads them field by
    field; :func:`full_node` forms them again where one does); its masks and ``pk`` are lazy,
    evaluated with its sibling's (:func:`_leaves`), and ``ck`` is not formed yet."""
    rgb, z, valid, mat = up
    valid = valid & (z > 0.0) & ~dr.isnan(z)
    P, d, inf, inside, ok = specular_positions(ctx, mats, event, parent, z, valid)
    valid = ok  # (``ok`` includes ``valid``; the same variable as ``inf``'s and ``P``'s, evaluated once)
    if leaf and ctx.n % BLOCK == 0:
        # the direction, the masks and (P, key) interleaved (no P, dir_in, rgb, key or inside
        # planes: 41 bytes per pixel less)
        pk = interleave(ctx.m, [P.x, P.y, P.z, dr.select(valid, z, -1.0)])
        return OldNode(valid=valid, key=None, z=z, inf=inf, P=None, dir_in=None, rgb=None, material=mat, pk=pk)
    ctx.mark("specular_positions", d, valid)  # (the colour's upload reads the mask)
    if ctx.n % BLOCK == 0:
        rgb, ck = _colour(ctx, rgb, valid, z)
    else:
        rgb, ck = _colour(ctx, rgb, valid), None
    return OldNode(valid=valid, key=dr.select(valid, z, -1.0), z=z, inf=inf, P=P, dir_in=d,
                   rgb=rgb, material=mat, inside=inside, ck=ck)


def _normals(ctx: Context, nd: OldNode, used, given=None, root: bool = False, fit=None):
    """Stage 2 of an internal node where it is read (``used``: the non-diffuse pixels, for their
    specular children and Fresnel weights; the bilinear taps around them are exact too); ``given``
    (Array3f): the renderer's normals, used where they are non-zero. ``root``: the root's
    positions are the camera's rays at the decoded depth, and its normals take central
    differences (``normals.reconstruct_normals``); a child's positions are placed along
    directions formed from its parent's estimated normals, and it keeps the paper's one-sided
    differences, which measured better there (docs/evaluation.md, "Reconstructed normals").
    ``fit`` (Bool): the pixels whose normals place a refracted internal child; there the estimate is
    refined by a local quadric fit to the positions (:func:`~specwarp.client.normals_fit.fit_normals`)."""
    rec = reconstruct_normals(ctx, nd, used=used, central=root, linear=False)
    if fit is not None:
        dr.eval(rec)
        rec = fit_normals(ctx, nd.P, nd.valid & ~nd.inf, nd.material, rec, fit)
    return rec if given is None else _with_given(nd, rec, given)


def _with_given(nd: OldNode, rec, given):
    n_ok = dr.squared_norm(given) > 0.5
    n_up = dr.normalize(given)
    n_up = dr.select(dr.dot(n_up, nd.dir_in) > 0.0, -n_up, n_up)
    return dr.select(n_ok, n_up, rec)


#: the most full-size arrays one decode kernel writes (an Array3f is 3; :func:`_leaves` 6): on the
#: 2-core AMD EPYC (Zen 3) a kernel writing more ran 5–15× slower, its streaming stores no longer
#: combining (one multiply into k Float images at 720p: 4 → 0.8 ms, 5 → 1.2, 6 → 1.6, 7 → 19 ms)
MAX_OUTPUTS = 4


def _mark_node(ctx: Context, nd: OldNode, used=None) -> None:
    """Evaluate a decoded node's fields as kernels of at most :data:`MAX_OUTPUTS` outputs: the
    direction first, then what reads it."""
    if nd.pk is not None:  # (a leaf of :func:`_child_node`: evaluated already)
        return
    ctx.mark("specular_positions", nd.dir_in, nd.valid)
    ctx.mark("specular_positions", nd.P, nd.inf)
    ctx.mark("specular_positions", *(a for a in (nd.key, nd.z, nd.inside, nd.material, used) if a is not None))
    ctx.mark("specular_positions", nd.rgb)  # (evaluated already: :func:`_colour`)


def decode_tree(ctx: Context, up: dict, cam: CamParams, mats: MaterialArrays, paths: list[str], internal: list[str],
                leaf_flow: str = "parent", normals: dict | None = None) -> Decoded:
    """Stages 1–3 of an uploaded tree (``up``: {path: (rgb (3N) Float: the interleaved colours,
    z Float, valid Bool, material UInt32 or None)}): each node's colour (:func:`upload_rgb`), root
    positions, normals of the ``internal`` nodes (``normals``: given ones, {path: Array3f}), specular
    positions, the leaves' refractive masks and pixel counts, the interleaved copies the fetches
    read, and the old composite. Everything after the normals is per pixel, evaluated as kernels of
    few outputs (:data:`MAX_OUTPUTS`, :func:`_mark_node`, :func:`_leaves`)."""
    m = ctx.m
    nodes: dict[str, OldNode] = {"D": _root_node(ctx, cam, up["D"])}
    leaf_refr, leaf_mat = {}, {}
    for p in paths:
        if p != "D":
            nodes[p] = _child_node(ctx, mats, p[-1], nodes[parent_of(p)], up[p], leaf=p not in internal)
        nd = nodes[p]
        if p in internal:
            used = nd.valid & (mats.kind_of(nd.material, nd.valid) != KIND_DIFFUSE)
            if p != "D":
                _mark_node(ctx, nd, used)
            fit = None
            if child_path(p, "T") in internal:
                # a refracted internal child: its positions and then its normals are formed from
                # these normals' change from pixel to pixel (``normals_fit``)
                fit = used & (mats.kind_of(nd.material, nd.valid) == KIND_DIELECTRIC)
            nd.normal = _normals(ctx, nd, used, (normals or {}).get(p), root=p == "D", fit=fit)
            ctx.mark("normals", nd.normal)
        elif nd.material is not None:
            # a leaf: its material spawns nothing in this tree, but says where its hit is specular
            if p in ("R", "T") and leaf_flow != "specular":  # a child of the root (see ``Warper``'s leaf_flow)
                kind = mats.kind_of(nd.material, nd.valid)
                leaf_refr[p] = nd.valid & ~nd.inf & ((kind == KIND_DIELECTRIC) | (kind == KIND_THIN))
                leaf_mat[p] = nd.material
            nd.material = None
    _leaves(ctx, nodes, up)
    for nd in nodes.values():
        _mark_node(ctx, nd)
    # (a reduction is a side effect, run by the next evaluation whatever it is: here the masks')
    counts = None
    if leaf_refr:
        counts = dr.zeros(m.Float, len(leaf_refr))
        for i, r in enumerate(leaf_refr.values()):
            dr.scatter_reduce(dr.ReduceOp.Add, counts, m.Float(1.0), m.UInt32(i), r)
    ctx.mark("specular_positions", *leaf_refr.values(), counts)
    comp_k = _interleave(ctx, mats, paths, nodes)
    return Decoded(nodes=nodes, comp_k=comp_k, leaf_refr=leaf_refr, leaf_mat=leaf_mat, counts=counts)


def _leaves(ctx: Context, nodes: dict, up: dict) -> None:
    """The masks and ``pk`` of a parent's leaves (:func:`_child_node`) in one kernel (its fields read
    once; 6 outputs), then each one's colour packets ``ck``."""
    leaves = [p for p, nd in nodes.items() if nd.pk is not None and nd.ck is None and p != "D"]
    for par in dict.fromkeys(parent_of(p) for p in leaves):
        sib = [p for p in leaves if parent_of(p) == par]
        ctx.mark("specular_positions", *(a for p in sib for a in (nodes[p].valid, nodes[p].inf, nodes[p].pk)))
        for p in sib:
            nodes[p].ck = _colour(ctx, up[p][0], nodes[p].valid, nodes[p].z, planes=False)


def _interleave(ctx: Context, mats: MaterialArrays, paths, nodes):
    """The old composite, and the interleaved copies for the fetches: a child's P with its key, the
    root's old composite with its key (its colour read carries the naive warp's value; its own
    colour is that minus ``spec_old``, read on non-diffuse pixels only) and its P with its normal
    (one cache line per tap instead of several). Returns ``comp_k``: the old composite is written
    only there, by the kernel that forms it (the readers take it from its packets)."""
    m = ctx.m
    kids = paths[1:]
    for g in range(0, len(kids), 2):
        # (an interleave is a scatter, run by the next evaluation whatever it evaluates: each is
        # formed just before its own evaluation; two per kernel: depth 2's six in one kernel, six
        # packet outputs, took 35 ms at 720p against ~3 per two)
        for p in kids[g:g + 2]:
            if nodes[p].pk is None:
                nodes[p].pk = interleave(m, [nodes[p].P.x, nodes[p].P.y, nodes[p].P.z, nodes[p].key])
        ctx.mark("specular_positions", *(nodes[p].pk for p in kids[g:g + 2]))
        # (the colour with the key: the warp's reads of a child's colour, a 16-byte packet per tap
        # instead of three scalar gathers; a kernel of its own, as the pk pairs)
        for p in kids[g:g + 2]:
            nd = nodes[p]
            if nd.ck is None:
                nd.ck = interleave(m, [nd.rgb.x, nd.rgb.y, nd.rgb.z, nd.key])
        ctx.mark("specular_positions", *(nodes[p].ck for p in kids[g:g + 2]))
    root = nodes["D"]
    old = {p: as_view(ctx, nodes, mats, p) for p in paths}
    subs: dict = {}
    comp = node_radiance(ctx, mats, paths, old, {p: old[p].rgb for p in paths}, out=subs)
    # the internal children's subtree radiance (``OldNode.sub``), deepest first: comp reads them
    for p in reversed(paths[1:]):
        if nodes[p].material is not None:
            nodes[p].sub = subs[p]
            ctx.mark("specular_positions", nodes[p].sub)
    comp_k = interleave(m, [comp.x, comp.y, comp.z, root.key])
    root.pk, so = comp_k, comp - root.rgb
    if root.normal is None:
        root.spec_old = so
        ctx.mark("specular_positions", comp_k, so)
    else:  # (spec_old in the free slots: the root read's taps load 3 packets; formed in that kernel)
        # three packet arrays (one 16-byte store each per lane; 12 channels as one array were 12
        # strided stores, 16 with a packet of zeros 64 bytes per pixel), formed by the composite's
        # kernel from its values (the same bits as read back from comp_k): the geometry and
        # colours are read once for all four packets
        zero = m.Float(0.0) * root.key
        root.pn = tuple(interleave(m, c) for c in ([root.P.x, root.P.y, root.P.z, so.x],
                                                   [root.normal.x, root.normal.y, root.normal.z, so.y],
                                                   [so.z, zero, zero, zero]))
        ctx.mark("specular_positions", comp_k, *root.pn)
    ctx.mark("specular_positions", *(nd.normal for nd in nodes.values() if nd.normal is not None))
    return comp_k


def as_view(ctx: Context, nodes: dict, mats: MaterialArrays, p: str) -> NewNode:
    """An old node seen from its own (old) view, for the old-view composite (a leaf's colour read
    from its packets ``ck``, its position and direction left out: the composite reads neither)."""
    nd = nodes[p]
    if nd.rgb is None:
        nd = replace(nd, rgb=_packet3(ctx.m, nd.ck, ctx.n))
    par = nodes.get(parent_of(p))
    needed = ctx.m.Bool(nd.valid) | True if par is None else par.valid & mats.has_child(par.material, p[-1], par.valid)
    return NewNode(valid=nd.valid, needed=needed, loc=None, P=nd.P, inf=nd.inf, dir_in=nd.dir_in, rgb=nd.rgb,
                   material=nd.material, normal=nd.normal, inside=nd.inside)


def _packet3(m, buf, n: int):
    """The first three slots of the ``(a, b, c, key)`` packets ``buf`` (4n Float) as a lazy
    Array3f: one 16-byte load per pixel, the same bits."""
    v = dr.gather(m.Array4f, buf, dr.arange(m.UInt32, n))
    return m.Array3f(v.x, v.y, v.z)


def composite_of(m, comp_k, n: int):
    """The old composite (Array3f, lazy: one 16-byte load per pixel where it is evaluated) from
    ``comp_k`` (``Prepared.old_composite_k``), the same bits as the kernel that formed it."""
    return _packet3(m, comp_k, n)


def full_node(ctx: Context, mats: MaterialArrays, nodes: dict, p: str) -> OldNode:
    """Node ``p`` of a decoded tree with every field: a leaf child keeps its ``P``, ``rgb`` and
    ``key`` only in its packets ``pk`` and ``ck`` and no ``dir_in`` or ``inside``
    (:func:`_child_node`); here they are lazy reads of the packets and the direction and side formed
    again from the parent's fields, as the decode formed them (the same bits). Other nodes are
    returned as they are."""
    nd = nodes[p]
    if nd.P is not None or nd.pk is None:
        return nd
    m, n = ctx.m, ctx.n
    par = nodes[parent_of(p)]
    d, _, inside = specular_direction(ctx, mats, p[-1], par.dir_in, par.normal, par.material, par.inside, par.valid)
    key = dr.gather(m.Float, nd.ck, dr.arange(m.UInt32, n) * 4 + 3)
    return replace(nd, P=_packet3(m, nd.pk, n), rgb=_packet3(m, nd.ck, n), dir_in=d, key=key,
                   inside=inside)


def leaf_specular(ctx: Context, mats: MaterialArrays, dec: Decoded, window_deg: float) -> dict:
    """{leaf path: Bool}: the leaves' refractive pixels (``Decoded.leaf_refr``) that the warp reads
    through the parent's flow, after one host read of their counts: a leaf without any is left out
    (the warp then skips that read), and a T leaf's pixels whose exit ray (refracted at the far
    side, normals reconstructed from the leaf's positions) is within ``window_deg`` of the primary
    ray look through a window (parallel faces: a slab, which does not focus; its image lies beyond)
    and keep the specular flow; otherwise (a ball: a lens imaging the room near its front, or total
    internal reflection) the root's diffuse flow."""
    m = ctx.m
    if not dec.leaf_refr:
        return {}
    nodes = dec.nodes
    n_refr = dict(zip(dec.leaf_refr, dec.counts.numpy().tolist()))
    out = {}
    for p, refr in dec.leaf_refr.items():
        if p == "T" and n_refr[p] > 0.0:
            nd = replace(full_node(ctx, mats, nodes, p), valid=refr, material=dec.leaf_mat[p])
            nrm = reconstruct_normals(ctx, nd, used=refr, central=False, linear=False)  # (a child: as _normals)
            e, ok, _ = specular_direction(ctx, mats, "T", nd.dir_in, nrm, nd.material, nd.inside, refr)
            window = ok & nd.inside & (dr.dot(e, nodes["D"].dir_in) > math.cos(math.radians(window_deg)))
            refr = refr & ~window
            n_refr[p] = total(m, dr.select(refr, 1.0, 0.0))
        if n_refr[p] > 0.0:
            out[p] = refr
    ctx.mark("leaf_specular", *out.values())
    return out
