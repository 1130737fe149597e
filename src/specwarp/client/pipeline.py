"""The warp's schedule, once for the single (:meth:`Warper.warp <specwarp.client.Warper.warp>`) and
the batched warp (:mod:`specwarp.client.batch`): the stages of one warp as three kinds of pure
functions of Dr.Jit arrays (no host reads, no data-dependent Python branches), each recordable by
``dr.freeze``:

* **root** — the diffuse flow (stage 4) and the root read through it;
* **child** — one per child node in pre-order: the specular flow (stage 5, ``ours``) on compacted
  lanes, or the root's diffuse flow (``diffuse``);
* **finish** — hole filling (stage 6), the composite (stage 7), the rigid-subtree rule, the named
  statistics.

They are split so that no ``dr.compress`` shares a recording with a ``scatter_reduce``.
:class:`Stages` holds them; a subclass can replace one (the error budget's oracles,
``benchmarks/error_budget.py``).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import drjit as dr
import numpy as np

from ..camera import Camera
from ..errors import WarpError
from ..raytree import parent_of, preorder
from .composite import fill_and_composite, formed, keep_naive_where_rigid
from .context import Context
from .decode import composite_of, full_node
from .diffuse_flow import diffuse_flow, warp_diffuse_child, warp_root
from .holes import push_pull
from .kernels import CamParams, MaterialArrays, finite3, lane_sums, sum1
from .options import WarpOptions
from .packets import gather as packed_at, pack, unpack
from .specular_flow import specular_flow
from .taps import TAU_DIFFUSE, Taps
from .types import Bool, Float, NewNode, OldNode


@dataclass
class StageInputs:
    """What the stages of one warp read (a ``dr.freeze`` input: Dr.Jit arrays and containers of them).

    Attributes:
        cam_new, cam_old: the target and the tree's camera, as data.
        nodes: {path: OldNode} of the prepared tree, in pre-order.
        mats: the material table's arrays (``MaterialArrays.as_dict()``; :meth:`materials` rebuilds it).
        old_composite_k: (4N) the composite at the old view with the root's key interleaved
            (``Prepared.old_composite_k``: ``naive``, ``none`` and the rigid rule read it).
        leaf_specular: {leaf path: Bool}, see ``Prepared.leaf_specular``.
        entries: the material table's entries (``Prepared.entries``), or None: with them the
            table is read by select chains (``kernels.take_chain``), not vector gathers; a
            recording's key holds their count (a list's length).
        kinds: the material kinds in the table (``MaterialArrays.table_kinds``), or None: the
            Fresnel weights then leave out the absent kinds' formulas (in a recording's key).
    """

    cam_new: CamParams
    cam_old: CamParams
    nodes: dict[str, OldNode]
    mats: dict
    old_composite_k: Float
    leaf_specular: dict[str, Bool] = field(default_factory=dict)
    entries: dict | None = None
    kinds: tuple | None = None

    def materials(self, ctx: Context) -> MaterialArrays:
        return MaterialArrays(ctx.m, arrays=self.mats, entries=self.entries, kinds=self.kinds)


def sibling_first(p: str, paths) -> str | None:
    """For a T node whose R sibling is in the tree: that R node (warped first, it compacts the
    lanes of both); else None."""
    if p is None or not p.endswith("T"):
        return None
    r = p[:-1] + "R"
    return r if r in paths else None


class Stages:
    """The per-warp stage functions the schedule calls (see the module doc)."""

    def root(self, ctx: Context, opts: WarpOptions, inp: StageInputs, method: str) -> NewNode:
        """Diffuse flow of the root and the root read through it (``naive``: only the flow)."""
        m = ctx.m
        root_old = inp.nodes["D"]
        loc, valid = diffuse_flow(ctx, inp.cam_new, root_old, opts.fpi_iterations)
        ctx.mark("diffuse_flow", loc, valid)
        if method == "naive":
            return NewNode(valid=valid, needed=m.Bool(valid) | True, loc=loc, P=None, inf=None, dir_in=None, rgb=None)
        # (packed: five full-size outputs instead of eighteen, see :mod:`specwarp.client.packets`;
        # the flow stays as the fixed point wrote it)
        rootw = warp_root(ctx, inp.cam_new, root_old, loc, valid, inp.materials(ctx))
        rootw = pack(m, ctx.n, rootw, dense=ROOT_PACKETS if rootw.naive is not None and rootw.material is not None else None)
        ctx.mark("warp_nodes.D", rootw.valid, *_outputs(rootw))
        return rootw

    def child(self, ctx: Context, opts: WarpOptions, inp: StageInputs, p: str, parent: NewNode, rootw: NewNode,
              method: str, solver: str, sibling: NewNode | None = None, parent_delta: bool = False) -> NewNode:
        """One child node: the specular flow (``ours``) or the root's diffuse flow (``diffuse``).
        ``sibling``: the warped R sibling of a T node (its compaction is shared, see
        :func:`~specwarp.client.specular_flow.specular_flow`). A child of the root that is a leaf
        with leaf materials (``spec_leaf``, ``ours``): where the leaf, read through the parent's
        flow, hit a refractive surface, its radiance is view-dependent and its Z is not the depth
        of what it shows; there it is read through the parent's flow (``leaf_flow = "parent"``;
        those lanes skip the solve) or where the specular flow did not converge (``"fallback"``)."""
        m, n = ctx.m, ctx.n
        mats = inp.materials(ctx)
        old = inp.nodes[p]
        parent, rootw, sibling = (unpack(m, n, x) for x in (parent, rootw, sibling))
        if method != "ours":  # (reads the old node field by field: a leaf's fields formed again)
            old = full_node(ctx, mats, inp.nodes, p)
            nw = pack(m, n, warp_diffuse_child(ctx, mats, p[-1], parent, old, rootw.loc))
            ctx.mark(f"warp_nodes.{p}", nw.valid, *_outputs(nw))
            return nw
        spec_leaf = inp.leaf_specular.get(p)
        leaf = (spec_leaf, opts.leaf_flow) if spec_leaf is not None and opts.leaf_flow != "specular" else None
        share = "T" if p[-1] == "R" and sibling_first(p[:-1] + "T", inp.nodes) == p else None
        nw = specular_flow(ctx, mats, inp.cam_old, p[-1], parent, old, solver, opts.eps_deg, opts.iterations(solver, p),
                           px_tol=opts.px_tol, leaf=leaf, share=share, sibling=sibling, parent_delta=parent_delta,
                           cam_new=inp.cam_new, fallback_deg=opts.fallback_deg, agree_px=opts.agree_px,
                           agree_mode=opts.agree_mode)
        if nw.stats is not None:  # (no dr.compress in this stage: the R sibling's statistics join T's kernel)
            nw.stats.update({"sibling." + k: v for k, v in _lane_stats(m, method, sibling, sibling.lanes).items()})
        ctx.mark(f"specular_flow.{p}", nw.valid, nw.converged, *_outputs(nw), *(nw.stats or {}).values())
        return nw

    def finish(self, ctx: Context, opts: WarpOptions, inp: StageInputs, nodes_new: dict, filled: dict | None,
               method: str, paths, flat: bool = False) -> dict:
        """Hole filling (push–pull) per node, the Fresnel composite, the named statistics
        ({name: Float (1)}, :func:`node_stats`); with ``flat``, also the image as one interleaved
        Float array (the layout of the host copy: the finest fill, the NaN guard and the interleave
        as one kernel) instead of the image. Returns ``{"image" or "flat", "stats"}``."""
        m = ctx.m
        stats: dict = {}
        nodes_new = {p: unpack(m, ctx.n, nw) for p, nw in nodes_new.items()}
        if method == "none":
            img = composite_of(m, inp.old_composite_k, ctx.n)
        elif method == "naive":
            img, stats["D.valid"] = _naive_image(ctx, inp, nodes_new["D"], filled)
        else:
            img = _composite(ctx, opts, inp, nodes_new, filled, method, paths, stats)
        img = finite3(m, img)
        # (with ``flat`` the image only interleaved: three full-size outputs less; the warper's
        # ``image_dr`` is a lazy view of it)
        out = {"flat": dr.ravel(img)} if flat else {"image": img}
        out["stats"] = stats
        ctx.mark("composite" if method == "none" else "hole_fill.D", *[v for k, v in out.items() if k != "stats"],
                 *stats.values())
        return out


#: the root's packets (the solves' parent reads: the first two and a half; the composite: all
#: four): fifteen values and the material in four 16-byte packets, one full-size output less than
#: each vector starting a packet (720p pool, one thread, in-process A/B: the root read 16.0 -> 15.0 ms)
ROOT_PACKETS = ["P.x", "P.y", "P.z", "material+inf", "dir_in.x", "dir_in.y", "dir_in.z", "normal.x",
                "normal.y", "normal.z", "rgb.x", "rgb.y", "rgb.z", "naive.x", "naive.y", "naive.z"]


def _outputs(nw: NewNode) -> list:
    """What a stage evaluates of the node it returns: its packets and its full-size masks."""
    masks = (nw.rgb, nw.P, nw.inf, nw.inside, nw.unsure, nw.material, nw.normal)  # (unpacked: as they are)
    return [*(nw.packets or {}).values(), *(a for a in masks if a is not None)]


def _naive_image(ctx: Context, inp: StageInputs, rootw: NewNode, filled: dict | None):
    """The old composite read through the root's diffuse flow, hole-filled (``naive``), and the
    number of its valid pixels (summed in push–pull's first pull level)."""
    taps = Taps(ctx, inp.nodes["D"].key, rootw.loc.x, rootw.loc.y, TAU_DIFFUSE, rootw.valid, pk=inp.old_composite_k)
    ok = rootw.valid & taps.valid
    img = dr.select(ok, taps.lerp_p(None), 0.0)
    ctx.mark("gather", img, ok)
    count = []
    img = push_pull(ctx, img, ok, count)  # finest level fused below
    if filled is not None:
        filled["D"] = img
    return img, count[0]


def _composite(ctx: Context, opts: WarpOptions, inp: StageInputs, nodes_new: dict, filled: dict | None, method: str,
               paths, stats: dict):
    """Stages 6 + 7 of ``ours``/``diffuse`` and the rigid rule; fills ``stats`` (scheduled just
    before the composite, so that they run in its kernel)."""
    m = ctx.m
    rootw = nodes_new["D"]
    img, fl = fill_and_composite(ctx, inp.materials(ctx), paths, nodes_new, unverified_share=opts.unverified_share,
                                 before_composite=lambda: stats.update(node_stats(m, method, paths, nodes_new, False)))
    if filled is not None:
        filled.update({p: formed(f) for p, f in fl.items()})
        filled["D"] = rootw.rgb
    if method == "ours":
        img = keep_naive_where_rigid(ctx, paths, nodes_new, inp.nodes["D"], inp.old_composite_k, img, opts.agree_mode)
    count = []  # (``D.valid``: summed in the image's first pull level, not over every pixel)
    img = push_pull(ctx, img, rootw.valid, count)  # its finest level stays lazy: fused below
    stats["D.valid"] = count[0]
    return img


def _lane_stats(m, method: str, nw, lanes) -> dict:
    """:func:`~specwarp.client.kernels.lane_sums` of a warped child from its outputs at its lanes."""
    need = dr.gather(m.Bool, nw.needed, lanes)
    got = need & dr.gather(m.Bool, nw.found(), lanes)
    return lane_sums(m, need, got, packed_at(m, nw, "iters", m.Float, lanes) if method == "ours" else None)


def node_stats(m, method: str, paths, nodes_new, with_root: bool = True) -> dict:
    """The named statistics of one warp of ``ours``/``diffuse`` ({name: 1-entry Float}): ``D.valid``
    (pixels with a root; not with ``with_root=False``: the warp sums it in the image's push–pull,
    ``holes.push_pull(count=…)``), and per child ``need`` (pixels where it is needed), ``got`` (of those,
    where it was found) and, for ``ours``, ``it_sum`` (solver iterations summed there).

    A child solved on compacted lanes (``NewNode.lanes``: every pixel where it is needed is one
    lane) is summed over its lanes: the same integer sums (exact in float32 below 2^24), with a
    quarter of the atomic adds at 720p (pool; each sum over all pixels cost 0.5 ms there). A T
    node that reused its R sibling's lanes summed both in its own stage (``NewNode.stats``: no
    216966-lane kernel of their own at 720p)."""
    out = {"D.valid": sum1(m, 1.0, nodes_new["D"].valid)} if with_root else {}
    for p in paths[1:]:
        nw = nodes_new[p]
        t = nodes_new.get(p[:-1] + "T") if p.endswith("R") else None
        if nw.stats is not None:
            st = nw.stats
        elif t is not None and t.stats is not None and "sibling.need" in t.stats:
            st = {k[len("sibling."):]: v for k, v in t.stats.items() if k.startswith("sibling.")}
        elif nw.lanes is not None:
            st = _lane_stats(m, method, nw, nw.lanes)
        else:
            st = lane_sums(m, nw.needed, nw.found() & nw.needed, nw.iters if method == "ours" else None)
        out.update({f"{p}.{k}": v for k, v in st.items() if k in ("need", "got", "it_sum")})
    return out


def stat_fractions(method: str, paths, cols: dict, n_pixels: int):
    """``(converged, holes, iterations)``, each {path: NumPy array over samples}, from the named
    statistics ``cols`` ({name: NumPy array over samples}, :func:`node_stats`)."""
    converged, holes, iterations = {}, {}, {}
    if method == "none":
        return converged, holes, iterations
    converged["D"] = cols["D.valid"] / n_pixels
    holes["D"] = 1.0 - converged["D"]
    for p in paths[1:] if method in ("ours", "diffuse") else []:
        need, got = cols[f"{p}.need"], cols[f"{p}.got"]
        converged[p] = np.where(need > 0, got / np.maximum(need, 1.0), 1.0)
        holes[p] = 1.0 - converged[p]
        if method == "ours":
            iterations[p] = cols[f"{p}.it_sum"] / np.maximum(need, 1.0)
    return converged, holes, iterations


def tree_shape(opts: WarpOptions, inp: StageInputs) -> tuple:
    """What a recording depends on besides the method, the solver and the options (all in its key):
    the paths, which have materials, the leaves read through the parent's flow, the leaf rule, the
    number of material entries (None: the table is gathered), the material kinds."""
    paths = preorder(inp.nodes)
    n_entries = None if inp.entries is None else len(inp.entries["kind"])
    return tuple(paths) + tuple(p for p in paths if inp.nodes[p].material is not None) \
        + tuple("leaf:" + p for p in inp.leaf_specular) + (opts.leaf_flow, n_entries, inp.kinds)


def warp_nodes(ctx: Context, opts: WarpOptions, stages: Stages, inp: StageInputs, method: str, solver: str,
               call: Callable, parent_delta: bool = False) -> dict:
    """The root and every child of one warp ({path: NewNode}); ``call(name, fn, *args)`` runs (or
    replays) each stage function."""
    paths = preorder(inp.nodes)
    nodes_new = {"D": call("root", lambda i: stages.root(ctx, opts, i, method), inp)}
    for p in paths[1:] if method in ("ours", "diffuse") else []:
        sib = nodes_new.get(sibling_first(p, paths))
        nodes_new[p] = call(f"child.{p}", lambda i, par, root, sb, _p=p: stages.child(
            ctx, opts, i, _p, par, root, method, solver, sb, parent_delta), inp, nodes_new[parent_of(p)], nodes_new["D"], sib)
    return nodes_new


def run(ctx: Context, opts: WarpOptions, stages: Stages, inp: StageInputs, method: str, solver: str,
        frozen: bool = False, parent_delta: bool = False):
    """One warp: ``(finish outputs, {path: NewNode}, {path: hole-filled radiance} or None)``.
    ``frozen``: each stage a ``dr.freeze`` recording (``ctx`` then has no clock: the outputs of a
    stage are evaluated at the same points as on the instrumented path, without synchronisation;
    leaving them lazy inside a recording fused the fixed-point loop with the root's fetch and
    re-ran lazy multi-channel inputs once per channel)."""
    paths = preorder(inp.nodes)
    shape = tree_shape(opts, inp)

    def call(name, fn, *args):
        if frozen:
            return ctx.frozen((name, method, solver, shape, opts), fn)(*args)
        return fn(*args)

    if method == "none":
        fin = call("finish", lambda i: stages.finish(ctx, opts, i, {}, {}, method, paths, flat=True), inp)
        return fin, {}, {}
    nodes_new = warp_nodes(ctx, opts, stages, inp, method, solver, call, parent_delta)
    # the hole-filled nodes are kept only for ``return_nodes`` (never frozen): left in a dict that
    # outlives a recording, their lazy finest level was evaluated as one more full-size kernel
    filled = None if frozen else {}
    fin = call("finish", lambda i, nn: stages.finish(ctx, opts, i, nn, filled, method, paths, flat=True), inp, nodes_new)
    # (the nodes' fields as lazy reads of their packets: evaluated only if read)
    return fin, {p: unpack(ctx.m, ctx.n, nw) for p, nw in nodes_new.items()}, filled


def check_camera(camera, width: int, height: int, field_name: str = "camera") -> None:
    """``WarpError`` unless ``camera`` is a :class:`~specwarp.Camera` of this size with a finite
    rigid view matrix and a finite positive focal length."""
    if not isinstance(camera, Camera):
        raise WarpError(f"{field_name}: expected a specwarp.Camera, got {type(camera).__name__}")
    m = np.asarray(camera.world_to_cam, dtype=np.float64)
    if m.shape != (4, 4) or not np.all(np.isfinite(m)):
        raise WarpError(f"{field_name}: expected a finite 4x4 view matrix")
    r = m[:3, :3]
    if abs(np.linalg.det(r) - 1.0) > 1e-3 or not np.allclose(r @ r.T, np.eye(3), atol=1e-3):
        raise WarpError(f"{field_name}: expected a rigid view matrix (rotation with det +1), got det {np.linalg.det(r):.4g}")
    if not (np.isfinite(camera.focal_px) and camera.focal_px > 0):
        raise WarpError(f"{field_name}: expected a finite positive focal length, got {camera.focal_px}")
    if (camera.width, camera.height) != (width, height):
        raise WarpError(
            f"{field_name}: expected size {width}x{height} (the warper's and tree's), got {camera.width}x{camera.height}"
        )
