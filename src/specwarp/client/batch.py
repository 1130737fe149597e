"""Batched warps of one prepared ray tree to S cameras (``Warper.warp_many``): the exposures of the
applications (depth of field, motion blur, stereo and multi-view rigs; :mod:`specwarp.apps.views`).

S separate ``Warper.warp`` calls share only the decode (``Warper.prepare``). ``warp_many`` also shares
work *between the samples*:

* **Hole filling once per exposure** (``mean=True``, ``fill="once"``). A single warp fills the holes
  of every child node and of the root by push–pull and composites per sample. Here each sample only
  adds, at every new pixel, what it found there to running sums: the root's colour where the root
  is valid (and a count), and for each child ``c`` of the root its Fresnel-weighted subtree radiance
  ``w_c·I_c`` where that subtree is complete (the child and every needed descendant converged), the
  weight of those complete samples, and the weight of every sample that needs ``c``. After the last
  sample, the mean child radiance ``Σ w_c I_c / Σ_complete w̄_c`` is push–pulled over the pixels with
  a complete sample (one lockstep pyramid for all children), scaled by the mean weight of the
  samples that need it, added to the mean root colour, and the result push–pulled once over the
  pixels where some sample found the root. Where every sample is complete this is exactly the mean
  of the single warps' composites; elsewhere a pixel averages the samples that found it (a single
  warp would average hole-filled guesses in).
* **Seeding from a reference sample** (``seed``). The sample camera nearest to the mean eye is
  warped in full first. ``"specular"``: every other sample's specular solve starts, per child node,
  from the reference's converged ``p*`` at the same new pixel when its angular error there is below
  ``seed_deg`` (skipping the three-fetch blended initial guess; ``specular_flow(p_init=...)``), the
  blended guess elsewhere. ``"all"``: also the root's fixed-point iterations start from the
  reference's backward flow (one iteration from its nearest pixel) instead of the depth-tested splat
  and 3×3 hole closing; pixels where the reference has no flow, or the iteration does not converge,
  are holes of that sample. ``"none"``: every sample as a single warp.

The sums stay in Dr.Jit arrays; the statistics of all samples are read back once. ``naive`` accumulates
the gathered old composite (one push–pull at the end); ``none`` is the old composite. Measured in
docs/apps.md ("Batching").
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from ..errors import WarpError
from ..raytree import child_path, node_depth, parent_of, preorder
from . import stages as S
from .kernels import CamParams, MaterialArrays, Taps, sum1

SEEDS = ("none", "specular", "all")
FILLS = ("once", "each")
#: a reference p* seeds a sample's solve where its angular error there is below this (degrees)
SEED_DEG = 2.0


def _dr():
    import drjit as dr

    return dr


@dataclass
class BatchResult:
    """The result of :meth:`Warper.warp_many <specwarp.client.Warper.warp_many>`.

    Attributes:
        image: (H, W, 3) float32 NumPy, the mean of the S warps (``mean=True``; holes filled, never
            NaN), else None. image_dr: the same as a Dr.Jit Array3f.
        images: ``mean=False``: the S warped images (each hole-filled as ``Warper.warp``), NumPy
            and Dr.Jit (``images_dr``); empty with ``mean=True``.
        converged: {path: [fraction per sample]} (as ``WarpResult.converged``).
        holes: {path: [fraction per sample]}. iterations: {path: [mean solver iterations per sample]}.
        coverage: fraction of the pixels found by at least one sample (root), ``mean=True`` only.
        sample_ms: wall milliseconds of each sample (synchronised); reference: the index of the
            sample warped first (the seed of the others). timings: {stage: ms} of the whole batch
            (``samples``, ``fill``, ``download``, ``total``).
        method, solver, seed, fill: what ran.
    """

    image: np.ndarray | None
    image_dr: object
    images: list = field(default_factory=list)
    images_dr: list = field(default_factory=list)
    converged: dict = field(default_factory=dict)
    holes: dict = field(default_factory=dict)
    iterations: dict = field(default_factory=dict)
    coverage: float = 1.0
    sample_ms: list = field(default_factory=list)
    reference: int = 0
    timings: dict = field(default_factory=dict)
    method: str = "ours"
    solver: str = "gn"
    seed: str = "specular"
    fill: str = "once"

    def mean_converged(self) -> dict:
        """{path: mean converged fraction over the samples}."""
        return {k: float(np.mean(v)) for k, v in self.converged.items()}


def reference_index(cameras) -> int:
    """The sample whose eye is nearest to the mean eye (the first of equals)."""
    eyes = np.array([c.eye for c in cameras], dtype=np.float64)
    return int(np.argmin(np.linalg.norm(eyes - eyes.mean(axis=0), axis=1)))


def check_args(warper, prepared, cameras, method: str, solver: str, seed: str, fill: str):
    from .warper import METHODS, SOLVERS, Prepared, _check_camera

    if not isinstance(prepared, Prepared):
        raise WarpError(f"prepared: expected the result of Warper.prepare(tree), got {type(prepared).__name__}")
    if (prepared.width, prepared.height) != (warper.width, warper.height):
        raise WarpError(f"prepared: expected a tree prepared at {warper.width}x{warper.height}, got {prepared.width}x{prepared.height}")
    if method not in METHODS:
        raise WarpError(f"method: expected one of {', '.join(METHODS)}, got {method!r}")
    if solver not in SOLVERS:
        raise WarpError(f"solver: expected one of {', '.join(SOLVERS)}, got {solver!r}")
    if seed not in SEEDS:
        raise WarpError(f"seed: expected one of {', '.join(SEEDS)}, got {seed!r}")
    if fill not in FILLS:
        raise WarpError(f"fill: expected one of {', '.join(FILLS)}, got {fill!r}")
    try:
        cameras = list(cameras)
    except TypeError:
        raise WarpError(f"cameras: expected a sequence of specwarp.Camera, got {type(cameras).__name__}") from None
    if not cameras:
        raise WarpError("cameras: expected at least one camera, got none")
    for i, c in enumerate(cameras):
        _check_camera(c, warper.width, warper.height, f"cameras[{i}]")
    return cameras


def warp_many(warper, prepared, cameras, method: str = "ours", solver: str = "gn", mean: bool = True, *,
              seed: str = "specular", fill: str = "once", seed_deg: float = SEED_DEG, on_sample=None) -> BatchResult:
    """Warp ``prepared`` to every camera of ``cameras`` (see the module doc).

    Args:
        warper: the :class:`~specwarp.client.Warper` that prepared the tree.
        prepared: ``warper.prepare(tree)``.
        cameras: S >= 1 cameras of the warper's size.
        method, solver: as ``Warper.warp``.
        mean: return the mean image (hole filling once, ``fill``), else the S images.
        seed: ``"none"``, ``"specular"`` (default) or ``"all"`` (see the module doc).
        fill: ``"once"`` (default; ``mean=True`` only) or ``"each"`` (every sample hole-filled and
            composited as ``Warper.warp``, then averaged).
        seed_deg: the largest angular error (degrees) at which a reference ``p*`` seeds a solve.
        on_sample: optional callable run after each sample (progress bars).
    Raises:
        WarpError: an empty camera list, a camera of another size or not rigid, a bad option.
    """
    dr, m = _dr(), warper.m
    cameras = check_args(warper, prepared, cameras, method, solver, seed, fill)
    if not (np.isfinite(seed_deg) and 0.0 < seed_deg <= 180.0):
        raise WarpError(f"seed_deg: expected a value in (0, 180], got {seed_deg!r}")
    W, H, N = warper.width, warper.height, warper.width * warper.height
    n_s = len(cameras)
    t_start = time.perf_counter()
    timings: dict[str, float] = {}
    paths = preorder(prepared.nodes)
    children = [p for p in paths[1:]] if method in ("ours", "diffuse") else []
    ref = reference_index(cameras)
    order = [ref] + [i for i in range(n_s) if i != ref]
    per_fill = fill == "each" or not mean
    inp0 = {"cam_old": prepared.cam, "nodes": prepared.nodes, "mats": prepared.mats.as_dict(),
            "old_composite": prepared.old_composite, "leaf_specular": prepared.leaf_specular}
    def noop(name, *arrays):  # the stages' marks: evaluate (as the instrumented warp), no sync, no timing
        if arrays:
            dr.eval(*arrays)

    mats = MaterialArrays(m, arrays=inp0["mats"])
    acc = None
    images_dr = [None] * n_s
    stats = [None] * n_s
    sample_ms = [0.0] * n_s
    seeds: dict = {}
    dr.sync_thread()
    for k, i in enumerate(order):
        ts = time.perf_counter()
        inp = dict(inp0, cam_new=CamParams.upload(m, cameras[i]))
        if method == "none":
            images_dr[i] = m.Array3f(prepared.old_composite)
            stats[i] = dr.zeros(m.Float, 1)
            sample_ms[i] = (time.perf_counter() - ts) * 1e3
            if on_sample is not None:
                on_sample()
            continue
        seeded = k > 0 and seed != "none"
        if seeded and seed == "all":
            rootw = _seeded_root(warper, inp, method, seeds["D"])
        else:
            rootw = warper._stage_root(inp, method, noop)
        nodes_new = {"D": rootw}
        for p in children:
            sd = seeds.get(p) if (seeded and method == "ours") else None
            nodes_new[p] = warper._stage_child(inp, p, nodes_new[parent_of(p)], rootw, method, solver,
                                               noop, seed=sd)
        if k == 0 and seed != "none":  # the reference: its flows seed the others
            seeds["D"] = (rootw.loc, rootw.valid)
            for p in children:
                if method == "ours":
                    nw = nodes_new[p]
                    seeds[p] = (nw.loc, nw.valid & nw.needed, float(seed_deg))
            dr.eval(*[a for v in seeds.values() for a in v[:2]])
        stats[i] = _stats(warper, method, paths, nodes_new)
        if per_fill:
            fin = warper._stage_finish(inp, nodes_new, {}, method, paths, noop)
            img = fin["image"]
            if mean:
                acc = img if acc is None else acc + img
                dr.eval(acc, stats[i])
            else:
                images_dr[i] = img
                dr.eval(img, stats[i])
        else:
            acc = _accumulate(warper, mats, inp, method, paths, nodes_new, acc)
            dr.eval(acc, stats[i])
        dr.sync_thread()
        sample_ms[i] = (time.perf_counter() - ts) * 1e3
        if on_sample is not None:
            on_sample()
    timings["samples"] = sum(sample_ms)
    t = time.perf_counter()
    coverage = 1.0
    image = image_dr = None
    images, out_dr = [], []
    if mean:
        inv = dr.opaque(m.Float, 1.0 / n_s)  # S as data: one kernel for every S
        if method == "none":
            image_dr = m.Array3f(prepared.old_composite)
        elif per_fill:
            image_dr = acc * inv
        else:
            image_dr, cov = _finish_mean(warper, method, acc, inv)
            coverage = cov
        image_dr = m.Array3f(*(dr.select(dr.isfinite(image_dr[c]), image_dr[c], 0.0) for c in range(3)))
        dr.eval(image_dr)
        dr.sync_thread()
        timings["fill"] = (time.perf_counter() - t) * 1e3
        t = time.perf_counter()
        image = np.asarray(dr.ravel(image_dr).numpy(), dtype=np.float32).reshape(H, W, 3)
        if not isinstance(coverage, float):
            coverage = float(coverage.numpy()[0]) / N
    else:
        for img in images_dr:
            img = m.Array3f(*(dr.select(dr.isfinite(img[c]), img[c], 0.0) for c in range(3)))
            out_dr.append(img)
            images.append(np.asarray(dr.ravel(img).numpy(), dtype=np.float32).reshape(H, W, 3))
    st = np.asarray(dr.ravel(_stack(m, stats)).numpy(), dtype=np.float64).reshape(n_s, -1)
    timings["download"] = (time.perf_counter() - t) * 1e3
    converged, holes, iterations = _unpack(warper, method, prepared, st)
    timings["total"] = (time.perf_counter() - t_start) * 1e3
    return BatchResult(image=image, image_dr=image_dr, images=images, images_dr=out_dr, converged=converged, holes=holes,
                       iterations=iterations, coverage=coverage, sample_ms=sample_ms, reference=ref, timings=timings,
                       method=method, solver=solver, seed=seed, fill="each" if per_fill else "once")


# --------------------------------------------------------------------------- seeded root
def _seeded_root(warper, inp, method, seed) -> S.NewNode:
    """The root's diffuse flow from the reference's backward flow ``seed = (loc, valid)``: the
    fixed-point iterations start one iteration from the reference's nearest source pixel (no splat,
    no hole closing); then the root read through it (``naive``: only the flow)."""
    dr, m, W, H = _dr(), warper.m, warper.width, warper.height
    root_old = inp["nodes"]["D"]
    target, _, ok = S.forward_project(m, inp["cam_new"], root_old)
    fwd_key = dr.select(ok, dr.select(root_old.inf, dr.inf, root_old.z), -1.0)
    loc, valid = seed
    xi = m.Int32(dr.floor(loc.x))
    yi = m.Int32(dr.floor(loc.y))
    inb = valid & (xi >= 0) & (xi < W) & (yi >= 0) & (yi < H)
    src = m.UInt32(dr.clip(yi, 0, H - 1) * W + dr.clip(xi, 0, W - 1))
    buf = dr.select(inb, m.UInt64(src), m.UInt64(S.U64_MAX))
    dr.eval(target, fwd_key, buf)
    loc, valid = S.fixed_point(m, W, H, buf, target, fwd_key, warper.fpi_iterations)
    dr.eval(loc, valid)
    if method == "naive":
        return S.NewNode(valid=valid, needed=m.Bool(valid) | True, loc=loc, P=None, inf=None, dir_in=None, rgb=None)
    rootw = S.warp_root(m, W, H, inp["cam_new"], root_old, loc, valid)
    dr.eval(rootw.rgb, rootw.P, rootw.dir_in, rootw.valid,
            *[a for a in (rootw.inf, rootw.normal, rootw.material, rootw.inside) if a is not None])
    return rootw


# --------------------------------------------------------------------------- statistics
def _stats(warper, method, paths, nodes_new):
    """The statistics of one sample as one Float array (the order of ``Warper._stat_names``)."""
    m = warper.m
    if method == "naive":
        return sum1(m, 1.0, nodes_new["D"].valid)  # the gather's own validity is applied at the end
    out = [sum1(m, 1.0, nodes_new["D"].valid)]
    for p in paths[1:]:
        nw = nodes_new[p]
        out += [sum1(m, 1.0, nw.needed), sum1(m, 1.0, nw.valid & nw.needed)]
        if method == "ours":
            out += [sum1(m, nw.extra["it"], nw.needed), sum1(m, 1.0, nw.needed)]
    return _stack(m, out)


def _stack(m, arrays):
    dr = _dr()
    n = sum(dr.width(a) for a in arrays)
    out = dr.zeros(m.Float, n)
    o = 0
    for a in arrays:
        dr.scatter(out, a, dr.arange(m.UInt32, dr.width(a)) + o)
        o += dr.width(a)
    return out


def _unpack(warper, method, prepared, st):
    N = warper.width * warper.height
    names = warper._stat_names(method, prepared)
    converged, holes, iterations = {}, {}, {}
    if method == "none":
        return converged, holes, iterations
    cols = {n: st[:, j] for j, n in enumerate(names)}
    converged["D"] = (cols["D.valid"] / N).tolist()
    holes["D"] = [1.0 - c for c in converged["D"]]
    for p in prepared.paths[1:] if method in ("ours", "diffuse") else []:
        need, got = cols[f"{p}.need"], cols[f"{p}.got"]
        c = np.where(need > 0, got / np.maximum(need, 1.0), 1.0)
        converged[p] = c.tolist()
        holes[p] = (1.0 - c).tolist()
        if method == "ours":
            iterations[p] = (cols[f"{p}.it_sum"] / np.maximum(cols[f"{p}.solved"], 1.0)).tolist()
    return converged, holes, iterations


# --------------------------------------------------------------------------- shared hole filling
def _subtree(m, mats, p, nodes_new):
    """``(I, ok)``: node ``p``'s subtree radiance at the new pixels without hole filling, and where it
    is complete (``p`` found, and every needed descendant complete)."""
    dr = _dr()
    nd = nodes_new[p]
    kids = [cp for cp in (child_path(p, e) for e in "RT") if cp in nodes_new]
    ok = m.Bool(nd.valid)
    sub = {}
    for cp in kids:
        i_c, ok_c = _subtree(m, mats, cp, nodes_new)
        sub[cp] = i_c
        ok &= ok_c | ~nodes_new[cp].needed
    base = dr.select(nd.valid, nd.rgb, 0.0)
    return (S.local_radiance(m, mats, p, nodes_new, sub, base=base) if kids else base), ok


def _root_weights(m, mats, rootw):
    """Fresnel weights ``{"R": w_R, "T": w_T}`` of the root's material at the new view (as
    :func:`~specwarp.client.stages.local_radiance`)."""
    dr = _dr()
    cos_i = dr.abs(dr.dot(rootw.dir_in, rootw.normal))
    cos_i = dr.select(rootw.inside, -cos_i, cos_i)
    w_r, w_t = mats.weights(rootw.material, cos_i, rootw.valid)
    return {"R": w_r, "T": w_t}


def _accumulate(warper, mats, inp, method, paths, nodes_new, acc):
    """Add one sample to the running sums (see the module doc). ``acc``: None for the first."""
    dr, m, W, H = _dr(), warper.m, warper.width, warper.height
    rootw = nodes_new["D"]
    if method == "naive":
        taps = Taps(m, W, H, inp["nodes"]["D"].key, rootw.loc.x, rootw.loc.y, S.TAU_DIFFUSE, rootw.valid)
        ok = rootw.valid & taps.valid
        add = {"D": (dr.select(ok, taps.lerp(m.Array3f, inp["old_composite"]), 0.0), dr.select(ok, 1.0, 0.0))}
    else:
        add = {"D": (dr.select(rootw.valid, rootw.rgb, 0.0), dr.select(rootw.valid, 1.0, 0.0))}
        kids = [p for p in paths if node_depth(p) == 1]
        wts = _root_weights(m, mats, rootw) if kids and rootw.material is not None else {}
        for p in kids:
            if p[-1] not in wts:
                continue
            nw = nodes_new[p]
            i_c, ok_c = _subtree(m, mats, p, nodes_new)
            w = wts[p[-1]]
            wbar = (w[0] + w[1] + w[2]) * (1.0 / 3.0)
            need = nw.needed & rootw.valid
            full = need & ok_c
            add[p] = (dr.select(full, w * i_c, 0.0), dr.select(full, wbar, 0.0), dr.select(need, wbar, 0.0))
    if acc is None:
        return {k: tuple(type(a)(a) for a in v) for k, v in add.items()}
    return {k: tuple(a + b for a, b in zip(acc[k], add[k])) for k in add}


def push_pull_weighted(m, width: int, height: int, items):
    """Push–pull (Gortler et al. 1996, as :func:`~specwarp.client.stages.push_pull_many`) of images
    ``[(rgb, weight), …]`` with a fractional weight in [0, 1] at the finest level: a pixel keeps
    ``a·rgb + (1 − a)·(the coarser levels' estimate)``, so a pixel that some of the S samples found
    (``a`` = their share) takes the rest from its neighbourhood, as a single warp fills the samples
    that missed it. ``a = 1``: kept as it is; ``a = 0``: a hole. Returns [Array3f (N)]."""
    dr = _dr()
    lv0 = [(c, dr.clip(a, 0.0, 1.0)) for c, a in items]
    dr.eval(lv0)
    levels = [(width, height, lv0)]
    while levels[-1][0] > 1 or levels[-1][1] > 1:
        w0, h0, prev = levels[-1]
        w1, h1 = (w0 + 1) // 2, (h0 + 1) // 2
        i = dr.arange(m.UInt32, w1 * h1)
        y = i // w1
        x = i - y * w1
        js = []
        for dy in (0, 1):
            for dx in (0, 1):
                xx, yy = 2 * x + dx, 2 * y + dy
                js.append((yy * w0 + xx, (xx < w0) & (yy < h0)))
        nxt = []
        for c0, a0 in prev:
            cs = dr.zeros(m.Array3f, w1 * h1)
            ws = dr.zeros(m.Float, w1 * h1)
            for j, inb in js:
                a = dr.gather(m.Float, a0, j, inb)
                cs += a * dr.gather(m.Array3f, c0, j, inb & (a > 0.0))
                ws += a
            nxt.append((dr.select(ws > 0.0, cs / dr.maximum(ws, 1e-20), 0.0), dr.minimum(ws, 1.0)))
        dr.eval(nxt)
        levels.append((w1, h1, nxt))
    ups = [c for c, _ in levels[-1][2]]
    for lv in range(len(levels) - 2, -1, -1):
        w0, h0, cur = levels[lv]
        w1, h1 = levels[lv + 1][0], levels[lv + 1][1]
        i = dr.arange(m.UInt32, w0 * h0)
        y = i // w0
        x = i - y * w0
        cx = dr.clip((m.Float(x) + 0.5) * 0.5 - 0.5, 0.0, w1 - 1.0)
        cy = dr.clip((m.Float(y) + 0.5) * 0.5 - 0.5, 0.0, h1 - 1.0)
        x0, y0 = m.UInt32(dr.floor(cx)), m.UInt32(dr.floor(cy))
        fx, fy = cx - m.Float(x0), cy - m.Float(y0)
        x1 = dr.minimum(x0 + 1, w1 - 1)
        y1 = dr.minimum(y0 + 1, h1 - 1)
        new_ups = []
        for (c0, a0), c_up in zip(cur, ups):
            need = a0 < 1.0
            up = ((1 - fx) * (1 - fy)) * dr.gather(m.Array3f, c_up, y0 * w1 + x0, need) \
                + (fx * (1 - fy)) * dr.gather(m.Array3f, c_up, y0 * w1 + x1, need) \
                + ((1 - fx) * fy) * dr.gather(m.Array3f, c_up, y1 * w1 + x0, need) \
                + (fx * fy) * dr.gather(m.Array3f, c_up, y1 * w1 + x1, need)
            new_ups.append(dr.select(need, a0 * c0 + (1.0 - a0) * up, c0))
        dr.eval(new_ups)
        ups = new_ups
    return ups


def _finish_mean(warper, method, acc, inv):
    """The mean image from the running sums: each child's mean radiance over its complete samples,
    push–pulled with their share of the samples that need it as weight, times the children's
    summed weights, plus the root's colours, over the samples that found the root; then one
    weighted push–pull of that (weight: the share of the S samples that found the root). Returns
    ``(Array3f, number of pixels some sample found (Float, 1 entry))``."""
    dr, m, W, H = _dr(), warper.m, warper.width, warper.height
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
        filled = push_pull_weighted(m, W, H, items)
        for p, f in zip(kids, filled):
            img = img + acc[p][2] * f
    img = dr.select(found, img * rn, 0.0)
    img = push_pull_weighted(m, W, H, [(img, n_d * inv)])[0]
    return img, sum1(m, 1.0, found)


__all__ = ["BatchResult", "warp_many", "reference_index", "SEEDS", "FILLS", "SEED_DEG"]
