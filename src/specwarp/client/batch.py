"""Batched warps of one prepared ray tree to S cameras (``Warper.warp_many``): the exposures of the
applications (depth of field, motion blur, stereo and multi-view rigs; :mod:`specwarp.apps.views`).

S separate ``Warper.warp(tree, camera)`` calls decode the tree S times; ``warp_many`` decodes it
once (``Warper.prepare``) and runs the S warps as one batch:

* **One batch, one read-back**: the stages of every sample are launched without per-stage
  synchronisation or host reads; the mean (or the S images) and the statistics of all samples
  come back in one copy at the end.
* **No per-sample tracing** with ``Warper(frozen=True)``: each per-sample stage (root, each child,
  finish) is recorded once by ``dr.freeze`` and replayed for every other sample and every later
  batch (split like the single warp, :mod:`specwarp.client.pipeline`, so that no recording holds both a ``dr.compress`` and a
  ``scatter_reduce``; the recordings are the batch's own, keyed like the warp's).
* ``fill="each"`` (default): every sample is hole-filled and composited exactly as
  ``Warper.warp``, so the mean equals the mean of S single warps (to float32 summation order).
* ``fill="once"`` (opt-in, faster): the hole filling of an exposure is shared by its samples. Each
  sample only adds what it found at every new pixel to running sums: the root's colour where the
  root is valid (and a count), and, per child ``c`` of the root, its Fresnel-weighted subtree
  radiance ``w_c·I_c`` where that subtree is complete (the child and every needed descendant
  converged), the weight ``w̄_c`` (mean of the RGB weight) of those samples and of all that needed
  it. After the last sample, the children's mean radiance is push–pulled once (one lockstep
  pyramid; :func:`~specwarp.client.holes.push_pull_many` with fractional weights, the weight of a pixel being the share of the samples that
  needed the child and found it), scaled by the mean weight, added to the mean root colour, and
  the result push–pulled once with the share of the S samples that found the root as weight. Where
  every sample is complete this is exactly the mean of the single warps; elsewhere it is not: the
  samples that miss a pixel near an occlusion edge are unlike those that find it, and their
  neighbourhood in the mean image is not theirs. Measured: about half the per-sample finishing
  work, 0.2–0.8 dB lower PSNR (docs/apps.md, "Batching").

Tried and dropped (measured in docs/apps.md): seeding the samples from a reference sample's flows
(the specular solve from its ``p*`` instead of the blended initial guess, the diffuse fixed-point
iterations from its backward flow instead of the splat; commit e19eed7): more solver iterations
(the blended guess is nearly exact on planar reflectors), lower quality at occlusion edges, no
faster; the children's holes filled once with the root's per sample (commit 787ed12): the quality
of ``"each"``, but its accumulation cost as much as the per-sample filling it saved.

``naive`` accumulates the old composite read through each sample's diffuse flow; ``none`` is the
old composite.
"""
from __future__ import annotations

import time
from dataclasses import replace

import drjit as dr
import numpy as np

from ..errors import WarpError
from ..raytree import child_path, node_depth, preorder
from .composite import fresnel_weights, local_radiance, naive_read, rigid_share, unverified_subtree
from .context import Context
from .holes import push_pull_many
from .kernels import CamParams, MaterialArrays, concat, finite3, sum1
from .options import FILLS, METHODS, SOLVERS, WarpOptions
from .packets import unpack
from .pipeline import Stages, StageInputs, check_camera, node_stats, stat_fractions, tree_shape, warp_nodes
from .taps import TAU_DIFFUSE, Taps
from .types import BatchResult, Prepared


def check_args(ctx: Context, prepared, cameras, method: str, solver: str, fill: str) -> list:
    """Validate ``warp_many``'s arguments (``WarpError`` naming the field); returns the cameras."""
    if not isinstance(prepared, Prepared):
        raise WarpError(f"prepared: expected the result of Warper.prepare(tree), got {type(prepared).__name__}")
    if (prepared.width, prepared.height) != (ctx.width, ctx.height):
        raise WarpError(f"prepared: expected a tree prepared at {ctx.width}x{ctx.height}, got {prepared.width}x{prepared.height}")
    if method not in METHODS:
        raise WarpError(f"method: expected one of {', '.join(METHODS)}, got {method!r}")
    if solver not in SOLVERS:
        raise WarpError(f"solver: expected one of {', '.join(SOLVERS)}, got {solver!r}")
    if fill not in FILLS:
        raise WarpError(f"fill: expected one of {', '.join(FILLS)}, got {fill!r}")
    if isinstance(cameras, (str, bytes)) or not hasattr(cameras, "__iter__"):
        raise WarpError(f"cameras: expected a sequence of specwarp.Camera, got {type(cameras).__name__}")
    cameras = list(cameras)
    if not cameras:
        raise WarpError("cameras: expected at least one camera, got none")
    for i, c in enumerate(cameras):
        check_camera(c, ctx.width, ctx.height, f"cameras[{i}]")
    return cameras


def warp_many(ctx: Context, opts: WarpOptions, stages: Stages, prepared: Prepared, cameras, method: str = "ours",
              solver: str = "gn", mean: bool = True, *, fill: str = "each", frozen: bool = False,
              on_sample=None) -> BatchResult:
    """Warp ``prepared`` to every camera of ``cameras`` (see the module doc).

    Args:
        ctx, opts, stages: the warper's context (its recordings), options and stage functions.
        prepared: ``Warper.prepare(tree)``.
        cameras: S >= 1 cameras of the warper's size.
        method, solver: as ``Warper.warp``.
        mean: return the mean image, else the S images (each as ``Warper.warp``; ``fill`` unused).
        fill: ``"each"`` (default) or ``"once"`` (see the module doc).
        frozen: replay each per-sample stage from a ``dr.freeze`` recording.
        on_sample: optional callable run after each sample (progress bars).
    Raises:
        WarpError: an empty camera list, a camera of another size or not rigid, a bad option.
    """
    cameras = check_args(ctx, prepared, cameras, method, solver, fill)
    ctx = ctx.timed(None)  # the stages' marks evaluate each stage's outputs (no sync, no timing)
    t_start = time.perf_counter()
    per_sample = fill == "each" or not mean
    acc, images_dr, stats, sample_ms = _samples(ctx, opts, stages, prepared, cameras, method, solver, mean,
                                               per_sample, fill, frozen, on_sample)
    timings = {"samples": sum(sample_ms)}
    res = _download(ctx, prepared, method, mean, per_sample, acc, images_dr, stats, len(cameras), timings)
    timings["total"] = (time.perf_counter() - t_start) * 1e3
    return BatchResult(**res, sample_ms=sample_ms, timings=timings, method=method, solver=solver,
                       fill="each" if per_sample else fill, frozen=frozen)


def _samples(ctx, opts, stages, prepared, cameras, method, solver, mean, per_sample, fill, frozen, on_sample):
    """Run the S samples: ``(acc, images_dr, stats, sample_ms)`` (the running mean or sums, the
    S images for ``mean=False``, the named statistics of each sample, its milliseconds)."""
    m = ctx.m
    paths = preorder(prepared.nodes)
    inp0 = StageInputs(cam_new=prepared.cam, cam_old=prepared.cam, nodes=prepared.nodes, mats=prepared.mats.as_dict(),
                       old_composite_k=prepared.old_composite_k, leaf_specular=prepared.leaf_specular,
                       entries=prepared.entries, kinds=prepared.kinds)
    shape = tree_shape(opts, inp0)

    def call(key, fn, *args):
        if frozen:
            return ctx.frozen(("batch", key, method, solver, shape, opts), fn)(*args)
        return fn(*args)

    def finish(i, nn):  # per-sample hole filling, composite and statistics, as a single warp
        fin = stages.finish(ctx, opts, i, nn, None, method, paths)
        return fin["image"], fin["stats"]

    def accumulate(i, nn, a):
        nn = {p: unpack(m, ctx.n, nw) for p, nw in nn.items()}
        return _accumulate(ctx, opts, i.materials(ctx), i, method, paths, nn, a), _stats(ctx, method, paths, nn)

    acc, n_s = None, len(cameras)
    images_dr, stats, sample_ms = [None] * n_s, [None] * n_s, [0.0] * n_s
    dr.sync_thread()
    for i, cam in enumerate(cameras):
        ts = time.perf_counter()
        if method == "none":
            images_dr[i], stats[i] = m.Array3f(prepared.old_composite), {}
        else:
            inp = replace(inp0, cam_new=CamParams.upload(m, cam))
            nodes_new = warp_nodes(ctx, opts, stages, inp, method, solver, call)
            if per_sample:
                img, stats[i] = call("finish", finish, inp, nodes_new)
                if mean:
                    acc = img if acc is None else acc + img
                else:
                    images_dr[i] = img
                dr.eval(acc if mean else img, stats[i])
            else:
                acc, stats[i] = call(("acc", fill, acc is None), accumulate, inp, nodes_new, acc)
                dr.eval(acc, stats[i])
        dr.sync_thread()
        sample_ms[i] = (time.perf_counter() - ts) * 1e3
        if on_sample is not None:
            on_sample()
    return acc, images_dr, stats, sample_ms


def _download(ctx, prepared, method, mean, per_sample, acc, images_dr, stats, n_s, timings) -> dict:
    """The mean (or the S images) and the statistics, in one host copy each: BatchResult's fields."""
    m, W, H, N = ctx.m, ctx.width, ctx.height, ctx.n
    t = time.perf_counter()
    coverage = image = image_dr = None
    images, out_dr = [], []
    inv = dr.opaque(m.Float, 1.0 / n_s)  # S as data: one kernel for every S
    if mean:
        if method == "none":
            image_dr = m.Array3f(prepared.old_composite)
        elif per_sample:
            image_dr = acc * inv
        else:
            image_dr, coverage = _finish_mean(ctx, acc, inv)
        image_dr = finite3(m, image_dr)
        dr.eval(image_dr)
        dr.sync_thread()
        timings["fill"] = (time.perf_counter() - t) * 1e3
        t = time.perf_counter()
        image = np.asarray(dr.ravel(image_dr).numpy(), dtype=np.float32).reshape(H, W, 3)
    else:
        for img in images_dr:
            img = finite3(m, img)
            out_dr.append(img)
            images.append(np.asarray(dr.ravel(img).numpy(), dtype=np.float32).reshape(H, W, 3))
    names = list(stats[0])
    cols = {}
    if names:
        st = np.asarray(concat(m, [s[k] for s in stats for k in names]).numpy(), dtype=np.float64).reshape(n_s, -1)
        cols = {k: st[:, j] for j, k in enumerate(names)}
    timings["download"] = (time.perf_counter() - t) * 1e3
    converged, holes, iterations = ({p: v.tolist() for p, v in d.items()} for d in stat_fractions(
        method, prepared.paths, cols, N))
    if coverage is not None:
        coverage = float(coverage.numpy()[0]) / N
    elif "D" in converged:
        coverage = float(np.max(converged["D"]))  # a lower bound: per-sample paths count no union
    else:
        coverage = 1.0
    return dict(image=image, image_dr=image_dr, images=images, images_dr=out_dr, converged=converged, holes=holes,
                iterations=iterations, coverage=coverage)


# --------------------------------------------------------------------------- statistics
def _stats(ctx: Context, method, paths, nodes_new) -> dict:
    """The named statistics of one sample (as a single warp's, :func:`~specwarp.client.pipeline.node_stats`)."""
    if method == "naive":  # (fill="once": the root's flow; a single warp also counts the gather's validity)
        return {"D.valid": sum1(ctx.m, 1.0, nodes_new["D"].valid)}
    return node_stats(ctx.m, method, paths, nodes_new)


# --------------------------------------------------------------------------- shared hole filling
def _subtree(ctx: Context, mats, p, nodes_new):
    """``(I, ok)``: node ``p``'s subtree radiance at the new pixels without hole filling, and where it
    is complete (``p`` found, and every needed descendant complete)."""
    nd = nodes_new[p]
    kids = [cp for cp in (child_path(p, e) for e in "RT") if cp in nodes_new]
    ok = ctx.m.Bool(nd.valid)
    sub = {}
    for cp in kids:
        i_c, ok_c = _subtree(ctx, mats, cp, nodes_new)
        sub[cp] = i_c
        ok &= ok_c | ~nodes_new[cp].needed
    base = dr.select(nd.valid, nd.rgb, 0.0)
    if not kids:
        return base, ok
    rad = local_radiance(ctx, mats, p, nodes_new, sub, base=base)
    # as a single warp (composite.unverified_subtree): where a needed child was not found or the
    # node's normal is unsure, its old subtree read through the parent's flow, complete there
    rad, use = unverified_subtree(p, nodes_new, rad)
    return rad, (ok if use is None else ok | use)


def _root_weights(mats, rootw):
    """Fresnel weights ``{"R": w_R, "T": w_T}`` of the root's material at the new view (as
    :func:`~specwarp.client.composite.fresnel_weights`)."""
    w_r, w_t = fresnel_weights(mats, rootw)
    return {"R": w_r, "T": w_t}


def _accumulate(ctx: Context, opts: WarpOptions, mats: MaterialArrays, inp: StageInputs, method, paths, nodes_new, acc):
    """Add one sample to the running sums of ``fill="once"`` (see the module doc). ``acc``: None
    for the first sample."""
    m = ctx.m
    rootw = nodes_new["D"]
    if method == "naive":
        taps = Taps(ctx, inp.nodes["D"].key, rootw.loc.x, rootw.loc.y, TAU_DIFFUSE, rootw.valid, pk=inp.old_composite_k)
        ok = rootw.valid & taps.valid
        add = {"D": (dr.select(ok, taps.lerp_p(None), 0.0), dr.select(ok, 1.0, 0.0))}
    else:
        base = rootw.rgb
        # ``ours``: the naive warp's share where the subtree moves rigidly with the root (as a single
        # warp: ``composite.keep_naive_where_rigid``); the children's sums are weighted by the rest
        a = rigid_share(ctx, paths, nodes_new, opts.agree_mode) if method == "ours" else None
        if a is not None:
            base = dr.select(a > 0.0, a * naive_read(ctx, rootw, inp.nodes["D"], inp.old_composite_k, a > 0.0)
                             + (1.0 - a) * base, base)
        add = {"D": (dr.select(rootw.valid, base, 0.0), dr.select(rootw.valid, 1.0, 0.0))}
        kids = [p for p in paths if node_depth(p) == 1]
        wts = _root_weights(mats, rootw) if kids and rootw.material is not None else {}
        for p in kids:
            if p[-1] not in wts:
                continue
            nw = nodes_new[p]
            i_c, ok_c = _subtree(ctx, mats, p, nodes_new)
            w = wts[p[-1]]
            if a is not None:
                w = (1.0 - a) * w
            wbar = (w[0] + w[1] + w[2]) * (1.0 / 3.0)
            need = nw.needed & rootw.valid
            full = need & ok_c
            add[p] = (dr.select(full, w * i_c, 0.0), dr.select(full, wbar, 0.0), dr.select(need, wbar, 0.0))
    if acc is None:
        return {k: tuple(type(a)(a) for a in v) for k, v in add.items()}
    return {k: tuple(a + b for a, b in zip(acc[k], add[k])) for k in add}


def _finish_mean(ctx: Context, acc, inv):
    """The mean image from the running sums: each child's mean radiance over its complete samples,
    push–pulled with their share of the samples that need it as weight, times the children's
    summed weights, plus the root's colours, over the samples that found the root; then one
    weighted push–pull of that (weight: the share of the S samples that found the root). Returns
    ``(Array3f, number of pixels some sample found (Float, 1 entry))``."""
    m = ctx.m
    s_d, n_d = acc["D"]
    found = n_d > 0.0
    rn = dr.rcp(dr.maximum(n_d, 1e-20))
    img = s_d
    kids = [p for p in acc if p != "D"]
    if kids:
        items = []
        for p in kids:
            s_c, w_ok, w_all = acc[p]
            items.append((s_c * dr.rcp(dr.maximum(w_ok, 1e-20)), dr.select(w_all > 0.0, w_ok / dr.maximum(w_all, 1e-20), 0.0)))
        filled = push_pull_many(ctx, items)
        for p, f in zip(kids, filled):
            img = img + acc[p][2] * f
    img = dr.select(found, img * rn, 0.0)
    img = push_pull_many(ctx, [(img, n_d * inv)], branch=True)[0]
    return img, sum1(m, 1.0, found)


__all__ = ["BatchResult", "warp_many", "FILLS"]
