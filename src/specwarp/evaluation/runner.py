"""Scenes × motions × methods: the cases behind ``specwarp eval`` (and the tables of its results).

For one *case* (a scene, a motion and its magnitude) :func:`run_case` runs the frame pipeline of
:mod:`specwarp.roundtrip`: the ray tree at the start pose and the ground truth at the end pose, the
tree warped with every requested method label (:data:`specwarp.roundtrip.METHODS`) and scored with
:func:`~specwarp.metrics.all_metrics` over the whole image and over the specular pixels (the
ground-truth tree's root has an R or T child), plus the 2×2 box-filtered PSNR and per-node PSNR.
"""
from __future__ import annotations

import dataclasses
import inspect
import platform
import time
from typing import Callable

import numpy as np

from .. import metrics as M
from ..camera import Camera
from ..errors import SpecwarpError
from ..poses import motions as MO
from ..roundtrip import (DEFAULT_METHODS, METHODS, MethodResult, Renderer, jsonable, warp, warp_and_score,  # noqa: F401
                         warp_kwargs)
from ..roundtrip import warper_for as _warper


class EvalError(SpecwarpError, ValueError):
    """Bad evaluation settings (unknown method, scene, motion...)."""


def parse_methods(spec: str | list[str] | None) -> list[str]:
    """``"none,naive,ours"`` -> labels; ``ours`` expands to ``ours-gd, ours-gn``."""
    if spec is None:
        return list(DEFAULT_METHODS)
    items = spec.split(",") if isinstance(spec, str) else list(spec)
    out: list[str] = []
    for it in (s.strip() for s in items):
        if not it:
            continue
        if it == "ours":
            cand = ["ours-gd", "ours-gn"]
        elif it in ("gd", "gn"):
            cand = [f"ours-{it}"]
        elif it in METHODS:
            cand = [it]
        else:
            raise EvalError(f"methods: expected some of {', '.join(METHODS)} (or ours), got {it!r}")
        out += [c for c in cand if c not in out]
    if not out:
        raise EvalError("methods: expected at least one method")
    return out


def machine() -> dict:
    """The machine the numbers come from (backend facts plus CPU)."""
    from .. import backend

    info = dict(backend.describe())
    import os

    info["cpu_count"] = os.cpu_count()
    try:
        info["load_average_1m"] = round(os.getloadavg()[0], 2)  # a shared machine: how busy it was
    except OSError:  # pragma: no cover
        pass
    info["platform"] = platform.platform()
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    info["cpu"] = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    return info




# ---------------------------------------------------------------------------------------- convergence
def _iteration_cap(warper):
    """How to cap the client's solver iterations: ``("kwarg", name)`` of ``Warper.warp``,
    ``("options", "max_iter")`` (the Warper's ``WarpOptions``, replaced per k), ``("attr",
    "max_iter")`` (a settable attribute), or None."""
    try:
        params = inspect.signature(warper.warp).parameters
    except (TypeError, ValueError):  # pragma: no cover
        params = {}
    for name in ("max_iterations", "max_iter", "iterations"):
        if name in params:
            return ("kwarg", name)
    if dataclasses.is_dataclass(getattr(warper, "options", None)) and hasattr(warper.options, "max_iter"):
        return ("options", "max_iter")
    if hasattr(warper, "max_iter") and (warper.max_iter is None or isinstance(warper.max_iter, int)):
        return ("attr", "max_iter")  # (None: the solver's default cap)
    return None


def convergence_curves(warper, prepared, camera: Camera, solvers=("gd", "gn"), node: str = "R",
                       kmax: int = 10, n_marked: int = 4, max_pixels: int = 4000, seed: int = 0) -> dict | None:
    """Δ (degrees) after k = 0..kmax iterations of each solver at the specular pixels of ``node``.

    The client's solver runs with an iteration cap k (``Warper.max_iter``; the warp is re-run for each
    k, so each curve is exactly what the solver reaches after k steps, including its early stop at
    convergence); its final Δ per new pixel (``WarpResult.delta[node]``) is read at a fixed set of
    pixels: ``n_marked`` marked pixels spread over the node's region from its centre outwards (as the
    paper's Fig. 8) followed by up to ``max_pixels`` random ones. Returns ``None`` when the client
    exposes no iteration cap or no Δ.

    Returns:
        ``{"node", "pixels": [(x, y)...] (marked), "curves": {solver: (kmax+1, N) array}}``.
    """
    cap = _iteration_cap(warper)
    if cap is None:
        return None
    sel = None
    curves: dict[str, np.ndarray] = {}
    extra = warp_kwargs(warper, return_flows=True, return_delta=True)
    saved = warper.options if cap[0] == "options" else getattr(warper, "max_iter", None)
    try:
        for solver in solvers:
            rows = []
            for k in range(kmax + 1):
                kw = dict(extra)
                if cap[0] == "kwarg":
                    kw[cap[1]] = k
                elif cap[0] == "options":
                    warper.options = dataclasses.replace(saved, max_iter=k)
                else:
                    warper.max_iter = k
                res = warper.warp(prepared, camera, method="ours", solver=solver, **kw)
                delta = (getattr(res, "delta", None) or {}).get(node)
                if delta is None:
                    return None
                d = np.asarray(delta, dtype=np.float64)
                d = np.where(d >= 1e8, np.nan, d)  # "not solved" sentinels
                if sel is None:
                    ys, xs = np.nonzero(np.isfinite(d))
                    if len(xs) == 0:
                        return None
                    rng = np.random.default_rng(seed)
                    r = np.hypot(xs - xs.mean(), ys - ys.mean())
                    order = np.argsort(r)
                    marked = [order[int(q * (len(order) - 1))] for q in np.linspace(0.0, 0.9, n_marked)]
                    rest = rng.choice(len(xs), size=min(max_pixels, len(xs)), replace=False)
                    idx = np.concatenate([np.asarray(marked, int), rest])
                    sel = (ys[idx], xs[idx])
                rows.append(d[sel])
            curves[solver] = np.array(rows)
    finally:
        if cap[0] == "options":
            warper.options = saved
        elif cap[0] == "attr":
            warper.max_iter = saved
    return {"node": node, "pixels": [(int(x) + 0.5, int(y) + 0.5) for y, x in zip(*sel)][:n_marked], "curves": curves}


def summarise_curves(curves: dict[str, np.ndarray], eps: float = 1.0) -> dict:
    """Per solver and iteration: median, 90th percentile of Δ and the fraction below ε (JSON-ready)."""
    out = {}
    for s, c in curves.items():
        with np.errstate(all="ignore"):
            out[s] = {
                "k": list(range(c.shape[0])),
                "median_deg": [float(np.nanmedian(r)) if np.isfinite(r).any() else None for r in c],
                "p90_deg": [float(np.nanpercentile(r, 90)) if np.isfinite(r).any() else None for r in c],
                "fraction_below_eps": [float(np.mean(np.nan_to_num(r, nan=np.inf) < eps)) for r in c],
                "pixels": int(c.shape[1]),
            }
    return jsonable(out)


# ---------------------------------------------------------------------------------------- cases
def box2_metrics(ref: np.ndarray, img: np.ndarray, mask: np.ndarray) -> dict:
    """``psnr_box2`` and ``psnr_spec_box2``: :func:`specwarp.metrics.psnr_box2` (the 2×2 box filter
    of the linear images, then the display PSNR; a block is specular where any of its pixels is)."""
    return {"psnr_box2": M.psnr_box2(ref, img), "psnr_spec_box2": M.psnr_box2(ref, img, mask)}


NODE_METHODS = ("diffuse", "ours-gd", "ours-gn")
"""Methods that warp every node (per-node PSNR against the renderer's tree of the new view)."""


def node_scores(warper, prepared, camera: Camera, label: str, gt_tree) -> dict:
    """{node: {"psnr", "coverage", "pixels"}} of one more (untimed) warp with ``return_nodes``:
    each node's own warped colour against the renderer's tree of the new view, over the pixels
    valid in both (:func:`specwarp.client.treeout.node_metrics`)."""
    from ..client.treeout import node_metrics

    res = warp(warper, prepared, camera, label, **warp_kwargs(warper, return_nodes=True))
    data = getattr(res, "node_data", None) or {}
    if not data:
        return {}
    return node_metrics(gt_tree, {p: d["rgb"] for p, d in data.items()}, {p: res.nodes[p][1] for p in data})


def run_case(renderer: Renderer, warpers: dict, scene_name: str, motion: str, magnitude: float | None,
             methods: list[str], width: int, height: int, *, repeats: int = 2,
             flows_for: str | None = "ours-gn", on_step: Callable[[str], None] | None = None) -> dict:
    """One case end to end; returns a dict with the images (numpy) and JSON-ready results."""
    step = on_step or (lambda s: None)
    scene = renderer.scene(scene_name)
    mag = MO.MOTIONS[motion].default if magnitude is None else float(magnitude)
    cams = MO.make(motion, scene, mag, width=width, height=height)
    step("render start")
    start, t_tree = renderer.render(scene, cams[0])
    step("render ground truth")
    gt, t_gt = renderer.render(scene, cams[-1])
    ref = np.asarray(gt.composite, np.float32)
    mask = gt.tree.root_specular_mask()
    warper = _warper(warpers, width, height, scene_name)
    t0 = time.perf_counter()
    prepared = warper.prepare(start.tree)
    t_prep = (time.perf_counter() - t0) * 1e3
    results: dict[str, MethodResult] = {}
    for label in methods:
        step(label)
        results[label] = warp_and_score(warper, prepared, cams[-1], label, ref, mask, repeats=repeats,
                                        want_flows=(label == flows_for))
        results[label].metrics.update(box2_metrics(ref, results[label].image, mask))
        if label in NODE_METHODS:
            results[label].nodes = node_scores(warper, prepared, cams[-1], label, gt.tree)
    return {
        "scene": scene_name, "motion": motion, "magnitude": mag, "unit": MO.MOTIONS[motion].unit,
        "cameras": cams, "start": start, "gt": gt, "ref": ref, "mask": mask, "prepared": prepared,
        "warper": warper, "results": results,
        "json": jsonable({
            "id": f"{scene_name}/{motion}",
            "scene": scene_name, "motion": motion, "magnitude": mag, "unit": MO.MOTIONS[motion].unit,
            "start_camera": cams[0].to_dict(), "end_camera": cams[-1].to_dict(),
            "render_s": {"tree": t_tree, "ground_truth": t_gt}, "prepare_ms": t_prep,
            "spec_fraction": float(mask.mean()),
            "methods": {k: v.to_json() for k, v in results.items()},
        }),
    }


def summary(cases: list[dict], methods: list[str]) -> dict:
    """Mean of each metric over the cases, per method (``*_spec`` over the cases that have specular pixels)."""
    out = {}
    for m in methods:
        rows = [c["methods"][m] for c in cases if m in c["methods"]]
        d = {}
        for k in ("psnr", "ssim", "flip", "psnr_spec", "ssim_spec", "flip_spec", "total_ms"):
            vals = [r[k] for r in rows if r.get(k) is not None]
            d[k] = float(np.mean(vals)) if vals else None
        d["cases"] = len(rows)
        out[m] = d
    return out


def per_scene(cases: list[dict], methods: list[str]) -> dict:
    """{scene: {method: {"psnr", "psnr_spec", "flip_spec"} mean over that scene's motions}}."""
    out: dict = {}
    for scene in dict.fromkeys(c["scene"] for c in cases):
        sc = [c for c in cases if c["scene"] == scene]
        out[scene] = {}
        for m in methods:
            rows = [c["methods"][m] for c in sc if m in c["methods"]]
            out[scene][m] = {k: (float(np.mean([r[k] for r in rows if r.get(k) is not None]))
                                 if any(r.get(k) is not None for r in rows) else None)
                             for k in ("psnr", "psnr_spec", "flip_spec")}
    return out


def per_scene_table(ps: dict, methods: list[str], key: str = "psnr_spec") -> str:
    """Scenes × methods of the mean ``key`` over each scene's motions."""
    f = lambda v: "–" if v is None else f"{v:.2f}"  # noqa: E731
    s = "| scene | " + " | ".join(methods) + " |\n|---|" + "---:|" * len(methods) + "\n"
    for scene, d in ps.items():
        s += f"| {scene} | " + " | ".join(f(d[m][key]) for m in methods) + " |\n"
    return s


# ---------------------------------------------------------------------------------------- tables
def markdown_table(cases: list[dict], methods: list[str]) -> str:
    """One row per case and method: PSNR / SSIM / ꟻLIP whole and specular, and the warp time."""
    hdr = ("| scene | motion | method | PSNR dB | PSNR spec dB | SSIM | SSIM spec | ꟻLIP | ꟻLIP spec | warp ms |\n"
           "|---|---|---|---:|---:|---:|---:|---:|---:|---:|\n")
    lines = []
    f = lambda v, nd=2: "–" if v is None else f"{v:.{nd}f}"  # noqa: E731
    for c in cases:
        for m in methods:
            r = c["methods"].get(m)
            if r is None:
                continue
            lines.append(
                f"| {c['scene']} | {c['motion']} {c['magnitude']:g} | {m} | {f(r['psnr'])} | {f(r['psnr_spec'])} | "
                f"{f(r['ssim'], 4)} | {f(r['ssim_spec'], 4)} | {f(r['flip'], 4)} | {f(r['flip_spec'], 4)} | {f(r['total_ms'], 1)} |"
            )
    return hdr + "\n".join(lines) + "\n"


def summary_table(summ: dict) -> str:
    f = lambda v, nd=2: "–" if v is None else f"{v:.{nd}f}"  # noqa: E731
    s = ("| method | PSNR dB | PSNR spec dB | SSIM | SSIM spec | ꟻLIP | ꟻLIP spec | warp ms | cases |\n"
         "|---|---:|---:|---:|---:|---:|---:|---:|---:|\n")
    for m, d in summ.items():
        s += (f"| {m} | {f(d['psnr'])} | {f(d['psnr_spec'])} | {f(d['ssim'], 4)} | {f(d['ssim_spec'], 4)} | "
              f"{f(d['flip'], 4)} | {f(d['flip_spec'], 4)} | {f(d['total_ms'], 1)} | {d['cases']} |\n")
    return s


def node_table(cases: list[dict], methods: list[str]) -> str:
    """One row per case and node: the per-node PSNR (dB) and coverage (% of the renderer's valid
    pixels where the warp found the node) of every node-warping method."""
    ms = [m for m in methods if m in NODE_METHODS]
    if not ms or not any("nodes" in c["methods"].get(m, {}) for c in cases for m in ms):
        return ""
    f = lambda v: "–" if v is None else f"{v:.2f}"  # noqa: E731
    g = lambda v: "–" if v is None else f"{100 * v:.0f}"  # noqa: E731
    s = ("| scene | motion | node | pixels | " + " | ".join(f"{m} PSNR | {m} found %" for m in ms) + " |\n"
         "|---|---|---|---:|" + "---:|---:|" * len(ms) + "\n")
    for c in cases:
        first = next((c["methods"][m]["nodes"] for m in ms if "nodes" in c["methods"].get(m, {})), {})
        for p, d in first.items():
            if not d.get("pixels"):
                continue
            cells = []
            for m in ms:
                nd = c["methods"].get(m, {}).get("nodes", {}).get(p, {})
                cells.append(f"{f(nd.get('psnr'))} | {g(nd.get('coverage'))}")
            s += f"| {c['scene']} | {c['motion']} {c['magnitude']:g} | {p} | {d['pixels']} | " + " | ".join(cells) + " |\n"
    return s
