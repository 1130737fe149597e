"""The frame pipeline, once: render → encode → decode → prepare → warp → score.

Every command and benchmark that judges a warp against ground truth goes through these stages
(``specwarp eval``, ``demo`` and ``bench`` in :mod:`specwarp.evaluation`, the applications'
comparison in :mod:`specwarp.apps.compare`, ``specwarp simulate``, ``benchmarks/*.py``); it sits
below all of them (it imports the server, the wire format, the client and :mod:`specwarp.metrics`,
and nothing above):

1. **render** (:func:`render`, :class:`Renderer` with a scene cache): the server's ray tree of a
   view and its ground-truth composite (``specwarp.server.render``);
2. **encode → decode** (:func:`transmit`): the tree through the wire format, as a client receives it;
3. **prepare** (``Warper.prepare``, one :func:`warper_for` per size and scene);
4. **warp** (:func:`warp`): one method label of :data:`METHODS` to the new camera (a guard-band tree
   to the displayed camera's window of it);
5. **score** (:func:`psnr_pair`, :func:`warp_and_score` with :func:`specwarp.metrics.all_metrics`):
   against the ground truth of the new view, over the whole image and the specular pixels.

Method labels (used in every table and in ``results.json``):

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
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from . import metrics as M
from .camera import Camera
from .errors import SpecwarpError


class RoundTripError(SpecwarpError, ValueError):
    """A stage of the frame pipeline produced something unusable (e.g. non-finite warped pixels)."""


METHODS: dict[str, tuple[str, str | None]] = {
    "none": ("none", None),
    "naive": ("naive", None),
    "diffuse": ("diffuse", None),
    "ours-gd": ("ours", "gd"),
    "ours-gn": ("ours", "gn"),
}
"""Method label -> (client ``method``, client ``solver``)."""
DEFAULT_METHODS = list(METHODS)


def jsonable(v: Any) -> Any:
    """Floats that JSON cannot carry (NaN, inf) become None; numpy scalars become Python numbers."""
    if isinstance(v, dict):
        return {str(k): jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [jsonable(x) for x in v]
    if isinstance(v, (np.floating, float)):
        f = float(v)
        return f if math.isfinite(f) else None
    if isinstance(v, np.integer):
        return int(v)
    if isinstance(v, np.bool_):
        return bool(v)
    if isinstance(v, np.ndarray):
        return jsonable(v.tolist())
    return v


# ---------------------------------------------------------------------------------------- 1. render
def render(scene, camera: Camera, *, depth: int = 1, spp: int = 1, gi: bool = False):
    """The server's render of ``camera``'s view: the ray tree and its ground-truth composite."""
    from .server import render as _render

    return _render(scene, camera, depth=depth, spp=spp, gi=gi)


class Renderer:
    """Stage 1 with a scene cache: ``scene(name)`` loads once, ``render(scene, camera)`` -> (the
    server's RenderResult: tree and ground-truth composite, seconds).

    ``environment``: how XML scenes' environment lights diffuse surfaces (``load_scene``):
    ``"ambient"`` (analytic, noise-free: clean references) or ``"sampled"`` (``max(spp, 16)``
    samples: at 16 the noise caps PSNR near 23 dB; raise ``spp``)."""

    def __init__(self, depth: int = 1, spp: int = 1, gi: bool = False, environment: str = "ambient"):
        self.depth, self.spp, self.gi, self.environment = depth, spp, gi, environment
        self._scenes: dict[str, Any] = {}

    def scene(self, name: str):
        if name not in self._scenes:
            from .server import load_scene

            self._scenes[name] = load_scene(name, environment=self.environment)
        return self._scenes[name]

    def render(self, scene, camera: Camera):
        t0 = time.perf_counter()
        r = render(scene, camera, depth=self.depth, spp=self.spp, gi=self.gi)
        sec = time.perf_counter() - t0
        return r, sec


def warper_for(cache: dict, width: int, height: int, scene: str | None = None):
    """The Warper of ``cache`` for that size and scene (made on first use)."""
    # one Warper per scene: its dr.freeze recordings are per tree shape (node paths, materials), and
    # one Warper shared by many scenes re-recorded beyond Dr.Jit's 16 cached recordings (measured in
    # a 7-scene run: "recorded 17 times" warnings, and warp ms that timed the re-recording)
    key = (width, height, scene)
    if key not in cache:
        from .client import Warper

        cache[key] = Warper(width, height)
    return cache[key]


# ---------------------------------------------------------------------------------------- 2. encode → decode
def transmit(tree, **encode_options):
    """The tree through the wire format: ``(decoded RayTree, frame bytes)``."""
    from .wire import decode, encode

    data = encode(tree, **encode_options)
    return decode(data), len(data)


# ---------------------------------------------------------------------------------------- 3-4. prepare, warp
def warp_kwargs(warper, **want) -> dict:
    """Keep only the keyword arguments ``Warper.warp`` accepts (optional hooks such as an iteration cap)."""
    try:
        params = inspect.signature(warper.warp).parameters
    except (TypeError, ValueError):  # pragma: no cover
        return want
    if any(p.kind == p.VAR_KEYWORD for p in params.values()):
        return want
    return {k: v for k, v in want.items() if k in params}


def warp(warper, prepared, camera: Camera, label: str, *, solver: str | None = None, **extra):
    """Stage 4: warp ``prepared`` to ``camera`` with ``label`` (a :data:`METHODS` label, or a
    client method ``ours``/``diffuse``/``naive``/``none`` with ``solver``); returns the WarpResult.
    A guard-band tree (a prepared tree that carries its own camera) is warped to the displayed
    camera's window of it (:func:`specwarp.guardband.warp`)."""
    method, label_solver = METHODS.get(label, (label, None))
    kw = {"method": method}
    if (label_solver or solver) is not None:
        kw["solver"] = label_solver or solver
    kw.update(extra)
    if hasattr(prepared, "camera"):
        from . import guardband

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
        return jsonable({
            **self.metrics,
            "timings_ms": self.timings_ms,
            "total_ms": self.timings_ms.get("total", sum(self.timings_ms.values())),
            "wall_ms": self.wall_ms,
            "converged": self.converged,
            "holes": self.holes,
            "iterations": self.iterations,
            **({"nodes": self.nodes} if self.nodes is not None else {}),
        })


def warp_and_score(warper, prepared, camera: Camera, label: str, ref: np.ndarray, mask: np.ndarray,
                   *, repeats: int = 2, want_flows: bool = False) -> MethodResult:
    """Stages 4-5: warp with ``label`` ``repeats`` times (the last call's timings are reported: warm
    kernels) and score it against ``ref`` (:func:`specwarp.metrics.all_metrics`, ``mask``: the specular pixels)."""
    extra = warp_kwargs(warper, return_flows=True, return_nodes=True) if want_flows else {}
    res = None
    wall = 0.0
    n = max(1, int(repeats))
    for i in range(n):
        t0 = time.perf_counter()
        res = warp(warper, prepared, camera, label, **(extra if i == n - 1 else {}))
        wall = (time.perf_counter() - t0) * 1e3
    img = np.asarray(res.image, dtype=np.float32)
    if not np.all(np.isfinite(img)):
        raise RoundTripError(f"{label}: the warp returned non-finite pixels ({int((~np.isfinite(img)).sum())})")
    flows = valid = None
    if want_flows and getattr(res, "flows", None):
        flows = {k: np.asarray(v, np.float32) for k, v in res.flows.items()}
        nodes = getattr(res, "nodes", None) or {}
        valid = {k: np.asarray(nodes[k][1], bool) for k in flows if k in nodes}
    return MethodResult(
        label, img, M.all_metrics(ref, img, mask), _timings(res), wall,
        _stats(res, "converged"), _stats(res, "holes"), _stats(res, "iterations"), flows, valid,
    )


# ---------------------------------------------------------------------------------------- 5. score
def psnr_pair(ref: np.ndarray, img: np.ndarray, mask: np.ndarray | None) -> tuple[float | None, float | None]:
    """``(PSNR over the whole image, PSNR over mask)`` (:func:`specwarp.metrics.psnr`; the second is
    ``None`` without mask pixels)."""
    return M.psnr(ref, img), (M.psnr(ref, img, mask) if mask is not None and mask.any() else None)
