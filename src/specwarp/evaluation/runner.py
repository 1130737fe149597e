"""Render → warp → measure: the engine behind ``specwarp eval`` and ``specwarp demo``.

For one *case* (a scene, a motion and its magnitude) it renders the ray tree at the start pose and
the ground truth at the end pose with the server (``specwarp.server.render``), warps the tree with
every requested *method* of the client (``specwarp.client.Warper``) and scores each result with
:func:`~specwarp.metrics.all_metrics` against the ground truth, over the whole image and
over the specular pixels (the ground-truth tree's root has an R or T child).

Methods (labels used in every table and in ``results.json``):

==========  ==============================================================================
``none``    the stale frame (the start composite shown unchanged)
``naive``   the composite warped with the diffuse flow (what depth-based timewarp does)
``diffuse`` every node warped with the diffuse flow, then composited with new Fresnel weights
``ours-gd`` our specular flows, the paper's gradient-descent solver (10 steps, ε = 1°)
``ours-gn`` our specular flows, the Gauss–Newton / Levenberg–Marquardt solver
==========  ==============================================================================
"""
from __future__ import annotations

import inspect
import math
import platform
import time
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from ..camera import Camera
from ..errors import SpecwarpError
from .. import metrics as M
from ..poses import motions as MO

METHODS: dict[str, tuple[str, str | None]] = {
    "none": ("none", None),
    "naive": ("naive", None),
    "diffuse": ("diffuse", None),
    "ours-gd": ("ours", "gd"),
    "ours-gn": ("ours", "gn"),
}
"""Method label -> (client ``method``, client ``solver``)."""
DEFAULT_METHODS = list(METHODS)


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


def _jsonable(v: Any) -> Any:
    """Floats that JSON cannot carry (NaN, inf) become None; numpy scalars become Python numbers."""
    if isinstance(v, dict):
        return {str(k): _jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    if isinstance(v, (np.floating, float)):
        f = float(v)
        return f if math.isfinite(f) else None
    if isinstance(v, np.integer):
        return int(v)
    if isinstance(v, np.bool_):
        return bool(v)
    if isinstance(v, np.ndarray):
        return _jsonable(v.tolist())
    return v


jsonable = _jsonable


# ---------------------------------------------------------------------------------------- warping
def warp_kwargs(warper, **want) -> dict:
    """Keep only the keyword arguments ``Warper.warp`` accepts (optional hooks such as an iteration cap)."""
    try:
        params = inspect.signature(warper.warp).parameters
    except (TypeError, ValueError):  # pragma: no cover
        return want
    if any(p.kind == p.VAR_KEYWORD for p in params.values()):
        return want
    return {k: v for k, v in want.items() if k in params}


def do_warp(warper, prepared, camera: Camera, label: str, **extra):
    """Warp ``prepared`` to ``camera`` with method ``label`` (see :data:`METHODS`); returns the WarpResult."""
    method, solver = METHODS[label]
    kw = {"method": method}
    if solver is not None:
        kw["solver"] = solver
    kw.update(extra)
    if hasattr(prepared, "camera"):  # a guard-band tree is warped to the displayed camera's window of it
        from .. import guardband

        return guardband.warp(warper, prepared, camera, **kw)
    return warper.warp(prepared, camera, **kw)


def _timings(res) -> dict[str, float]:
    t = getattr(res, "timings", None) or {}
    return {str(k): float(v) for k, v in t.items()}


def _stats(res, name: str) -> dict:
    v = getattr(res, name, None) or {}
    return {str(k): float(x) for k, x in v.items()}


@dataclass
class MethodResult:
    label: str
    image: np.ndarray
    metrics: dict
    timings_ms: dict[str, float]
    wall_ms: float
    converged: dict[str, float] = field(default_factory=dict)
    holes: dict[str, float] = field(default_factory=dict)
    iterations: dict[str, float] = field(default_factory=dict)
    flows: dict[str, np.ndarray] | None = None
    flow_valid: dict[str, np.ndarray] | None = None
    nodes: dict | None = None

    def to_json(self) -> dict:
        return _jsonable({
            **self.metrics,
            "timings_ms": self.timings_ms,
            "total_ms": sum(v for k, v in self.timings_ms.items() if k != "total") if "total" not in self.timings_ms else self.timings_ms["total"],
            "wall_ms": self.wall_ms,
            "converged": self.converged,
            "holes": self.holes,
            "iterations": self.iterations,
            **({"nodes": self.nodes} if self.nodes is not None else {}),
        })


def warp_and_score(warper, prepared, camera: Camera, label: str, ref: np.ndarray, mask: np.ndarray,
                   *, repeats: int = 2, want_flows: bool = False) -> MethodResult:
    """Warp with ``label`` ``repeats`` times (the last call's timings are reported: warm kernels) and score it."""
    extra = warp_kwargs(warper, return_flows=True, return_nodes=True) if want_flows else {}
    res = None
    wall = 0.0
    n = max(1, int(repeats))
    for i in range(n):
        t0 = time.perf_counter()
        res = do_warp(warper, prepared, camera, label, **(extra if i == n - 1 else {}))
        wall = (time.perf_counter() - t0) * 1e3
    img = np.asarray(res.image, dtype=np.float32)
    if not np.all(np.isfinite(img)):
        raise EvalError(f"{label}: the warp returned non-finite pixels ({int((~np.isfinite(img)).sum())})")
    flows = valid = None
    if want_flows and getattr(res, "flows", None):
        flows = {k: np.asarray(v, np.float32) for k, v in res.flows.items()}
        nodes = getattr(res, "nodes", None) or {}
        valid = {k: np.asarray(nodes[k][1], bool) for k in flows if k in nodes}
    return MethodResult(
        label, img, M.all_metrics(ref, img, mask), _timings(res), wall,
        _stats(res, "converged"), _stats(res, "holes"), _stats(res, "iterations"), flows, valid,
    )


# ---------------------------------------------------------------------------------------- convergence
def _iteration_cap(warper):
    """How to cap the client's solver iterations: ``("kwarg", name)`` of ``Warper.warp``,
    ``("attr", "max_iter")`` (the Warper's setting), or None."""
    try:
        params = inspect.signature(warper.warp).parameters
    except (TypeError, ValueError):  # pragma: no cover
        params = {}
    for name in ("max_iterations", "max_iter", "iterations"):
        if name in params:
            return ("kwarg", name)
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
    saved = getattr(warper, "max_iter", None)
    try:
        for solver in solvers:
            rows = []
            for k in range(kmax + 1):
                kw = dict(extra)
                if cap[0] == "kwarg":
                    kw[cap[1]] = k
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
        if cap[0] == "attr":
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
    return _jsonable(out)


# ---------------------------------------------------------------------------------------- cases
class Renderer:
    """Caches loaded scenes; ``render(scene, camera)`` -> (tree, composite, seconds).

    ``environment``: how XML scenes' environment lights diffuse surfaces (``load_scene``):
    ``"ambient"`` (analytic, noise-free: clean references) or ``"sampled"`` (``max(spp, 16)``
    samples: at 16 the noise caps PSNR near 23 dB; raise ``spp``)."""

    def __init__(self, depth: int = 1, spp: int = 1, gi: bool = False, environment: str = "ambient"):
        self.depth, self.spp, self.gi, self.environment = depth, spp, gi, environment
        self._scenes: dict[str, Any] = {}

    def scene(self, name: str):
        if name not in self._scenes:
            from ..server import load_scene

            self._scenes[name] = load_scene(name, environment=self.environment)
        return self._scenes[name]

    def render(self, scene, camera: Camera):
        from ..server import render

        t0 = time.perf_counter()
        r = render(scene, camera, depth=self.depth, spp=self.spp, gi=self.gi)
        sec = time.perf_counter() - t0
        return r, sec


def _warper(cache: dict, width: int, height: int, scene: str | None = None):
    # one Warper per scene: its dr.freeze recordings are per tree shape (node paths, materials), and
    # one Warper shared by many scenes re-recorded beyond Dr.Jit's 16 cached recordings (measured in
    # a 7-scene run: "recorded 17 times" warnings, and warp ms that timed the re-recording)
    key = (width, height, scene)
    if key not in cache:
        from ..client import Warper

        cache[key] = Warper(width, height)
    return cache[key]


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

    res = do_warp(warper, prepared, camera, label, **warp_kwargs(warper, return_nodes=True))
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
        "json": _jsonable({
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
