"""The client's public API: :class:`Warper` owns the per-size state (its :class:`Context`, options
and ``dr.freeze`` recordings) and composes the stages through :mod:`specwarp.client.pipeline`;
:class:`Prepared` is a decoded ray tree (reusable for many target cameras); :class:`WarpResult` is
what one warp returns. Paper §3.3–3.5; conventions docs/conventions.md §3–4.

>>> from specwarp.client import Warper                                   # doctest: +SKIP
>>> warper = Warper(tree.camera.width, tree.camera.height)               # doctest: +SKIP
>>> prepared = warper.prepare(tree)                                       # doctest: +SKIP
>>> result = warper.warp(prepared, new_camera, method="ours", solver="gn")  # doctest: +SKIP
>>> result.image.shape, result.timings["specular_flow.R"]                 # doctest: +SKIP
"""
from __future__ import annotations

import time

import drjit as dr
import numpy as np

from .. import backend as _backend
from ..camera import Camera
from ..errors import WarpError
from ..raytree import RayTree
from .batch import warp_many as _warp_many
from .context import Clock, Context
from .decode import composite_of, decode_tree, leaf_specular
from .holes import push_pull
from .kernels import CamParams, MaterialArrays, concat, host_array
from .options import (AGREE_MODE, AGREE_MODES, AGREE_PX, FALLBACK_DEG, LEAF_FLOWS, METHODS, SOLVERS, UNVERIFIED_SHARE,
                      WINDOW_DEG, WarpOptions)
from .pipeline import Stages, StageInputs, check_camera, run, stat_fractions
from .types import BatchResult, Prepared, WarpResult

__all__ = ["Warper", "Prepared", "WarpResult", "BatchResult", "warp", "METHODS", "SOLVERS", "LEAF_FLOWS"]


def _check_int(name: str, v, lo: int, hi: int | None = None, none_ok: bool = False):
    if v is None and none_ok:
        return None
    if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < lo or (hi is not None and v > hi):
        want = f"an integer in [{lo}, {hi}]" if hi is not None else "a non-negative integer"
        raise WarpError(f"{name}: expected {want}{' or None' if none_ok else ''}, got {v!r}")
    return int(v)


def _options(eps_deg, max_iter, fpi_iterations, leaf_flow, px_tol, fallback_deg, agree_px, agree_mode,
             unverified_share=UNVERIFIED_SHARE) -> WarpOptions:
    """The validated options (``WarpError`` naming the field)."""
    if not (np.isfinite(eps_deg) and 0 < eps_deg < 90):
        raise WarpError(f"eps_deg: expected a value in (0, 90), got {eps_deg!r}")
    if px_tol is not None and not (np.isfinite(px_tol) and px_tol > 0):
        raise WarpError(f"px_tol: expected a positive number of pixels or None, got {px_tol!r}")
    if leaf_flow not in LEAF_FLOWS:
        raise WarpError(f"leaf_flow: expected one of {', '.join(LEAF_FLOWS)}, got {leaf_flow!r}")
    if not (isinstance(fallback_deg, (int, float)) and fallback_deg >= 0):
        raise WarpError(f"fallback_deg: expected a non-negative number of degrees, got {fallback_deg!r}")
    if not (isinstance(agree_px, (int, float)) and np.isfinite(agree_px) and agree_px >= 0):
        raise WarpError(f"agree_px: expected a non-negative number of pixels, got {agree_px!r}")
    if agree_mode not in AGREE_MODES:
        raise WarpError(f"agree_mode: expected one of {', '.join(AGREE_MODES)}, got {agree_mode!r}")
    if not (isinstance(unverified_share, (int, float)) and 0.0 <= unverified_share <= 1.0):
        raise WarpError(f"unverified_share: expected a number in [0, 1], got {unverified_share!r}")
    return WarpOptions(eps_deg=float(eps_deg), max_iter=_check_int("max_iter", max_iter, 0, none_ok=True),
                       fpi_iterations=int(fpi_iterations), leaf_flow=leaf_flow,
                       px_tol=None if px_tol is None else float(px_tol), fallback_deg=float(fallback_deg),
                       agree_px=float(agree_px), agree_mode=agree_mode, unverified_share=float(unverified_share))


class Warper:
    """The specwarp client for one image size and backend (paper §3.3–3.5).

    Args:
        width, height: image size; trees and target cameras must have it.
        backend: ``"llvm"``, ``"cuda"`` or None (the default choice of :mod:`specwarp.backend`).
        eps_deg: the solver's acceptance threshold ε (paper: 1°).
        max_iter: the solver's iteration cap; None (default): the paper's 10 gradient steps for
            ``gd``, ``specular_solve.GN_MAX_ITER`` (6) for ``gn`` (``GN_MAX_ITER_REFRACTED``, 10, on the
            children of a refracted node).
        fpi_iterations: fixed-point iterations of the diffuse flow.
        frozen: record each (method, solver) once with ``dr.freeze`` and replay it (no per-frame
            Python tracing; only total timings). The default, so every warp of the package
            (streaming client, apps, eval, demo, bench) replays; ``frozen=False`` is the
            instrumented path (every stage synchronised and timed: per-stage tables only). Warps
            with ``return_nodes``/``return_flows`` run the instrumented path.
        leaf_flow: what ``ours`` does at a new pixel where a child of the root is a leaf whose ray,
            read through the root's diffuse flow, hit a refractive surface (dielectric or thin
            dielectric: the back face of a glass ball; its collapsed subtree is a lens whose image
            lies near the entry surface, and its radiance is view-dependent, so its own Z does not
            reproject it). Needs leaf materials in the tree; every other leaf pixel (diffuse, mirror
            or coat hits, deeper leaves, a T leaf whose exit ray is parallel to the primary ray
            within ``WINDOW_DEG``: a slab, trees without leaf materials) keeps the specular flow.
            ``parent`` (default): read the leaf through the root's diffuse flow (as ``diffuse``
            does); the specular solve skips those lanes. ``fallback``: the specular flow where it
            converges, the diffuse flow elsewhere. ``specular``: the specular flow (the behaviour
            before leaf materials). Measured in docs/client.md ("Leaves whose hit is specular").
        px_tol: ``gn`` only: also reject a specular pixel where the solver stopped short of its
            tolerance and its residual implies a location error above ``px_tol`` pixels
            (``|r|/σ_min(J)``). None (default): the paper's ε alone. 0.5 makes a planar mirror's
            flow match the closed form within 0.5 px on every accepted pixel (98.8% without), at
            0.0–0.75 dB of specular PSNR (docs/client.md: the lanes it rejects are holes to fill).
        fallback_deg: a leaf lane that did not converge still takes its best candidate where its Δ
            is below this (degrees; ``options.FALLBACK_DEG``, the default, takes any; ``eps_deg``
            or less: the paper's holes).
        agree_px, agree_mode: the rigid-subtree rule (``options.AGREE_PX``): keep the naive warp's
            value where the parallax between the surface and each needed node's virtual image
            (``"parallax"``) or each node's distance from its parent's flow (``"distance"``) is
            below ``agree_px`` pixels; 0: off.
        unverified_share: the share of its own value a node keeps in the hole filling where it was
            read at a candidate with Δ ≥ ε (``options.UNVERIFIED_SHARE``; 1: the candidate alone).
        stages: the stage functions (:class:`~specwarp.client.pipeline.Stages`, the default); a
            subclass replaces one (the error budget's oracles).
    """

    def __init__(self, width: int, height: int, backend: str | None = None, *, eps_deg: float = 1.0,
                 max_iter: int | None = None, fpi_iterations: int = 4, frozen: bool = True, leaf_flow: str = "parent",
                 px_tol: float | None = None, fallback_deg: float = FALLBACK_DEG, agree_px: float = AGREE_PX,
                 agree_mode: str = AGREE_MODE, unverified_share: float = UNVERIFIED_SHARE, stages: Stages | None = None):
        self.width = _check_int("width", width, 1, 16384)
        self.height = _check_int("height", height, 1, 16384)
        self.options = _options(eps_deg, max_iter, fpi_iterations, leaf_flow, px_tol, fallback_deg, agree_px, agree_mode,
                                unverified_share)
        self.backend = _backend.init(backend) if backend is not None else _backend.current()
        self.m = _backend.dr_module(self.backend)
        self.ctx = Context(m=self.m, width=self.width, height=self.height)
        self.stages = stages if stages is not None else Stages()
        self.frozen = bool(frozen)
        self._calls = 0
        self.first_call_ms: float | None = None

    # (read-only views of the options, as attributes of earlier versions)
    eps_deg = property(lambda self: self.options.eps_deg)
    max_iter = property(lambda self: self.options.max_iter)
    fpi_iterations = property(lambda self: self.options.fpi_iterations)
    leaf_flow = property(lambda self: self.options.leaf_flow)
    px_tol = property(lambda self: self.options.px_tol)

    def iterations(self, solver: str, path: str = "") -> int:
        """The iteration cap of ``solver`` on the node ``path``: ``max_iter``, or its default (``gd``
        10, ``gn`` ``specular_solve.GN_MAX_ITER``, ``GN_MAX_ITER_REFRACTED`` below a refracted node)."""
        return self.options.iterations(solver, path)

    # ------------------------------------------------------------------ upload + decode
    def prepare(self, tree: RayTree, normals: dict | None = None) -> Prepared:
        """Upload ``tree`` and decode it (paper §3.3): root positions, normals of every internal
        node, specular positions of every child, and the old-view composite
        (:func:`~specwarp.client.decode.decode_tree`).

        ``normals``: optional {path: (H, W, 3) unit normals} of internal nodes given with the tree
        (the renderer's exact normals: the error budget's oracle, ``benchmarks/error_budget.py``);
        those pixels use them instead of the reconstruction. Default: ``tree.normals`` (sent on
        the wire with ``wire.encode(normals=...)``), if any.

        By default (``Warper(frozen=True)``) the device part is one ``dr.freeze`` recording per tree
        shape, replayed for later trees; ``timings`` then has ``upload``, ``decode`` and
        ``leaf_specular``. With ``Warper(frozen=False)`` each decode stage is synchronised and timed."""
        m, W, H = self.m, self.width, self.height
        self._check_tree(tree)
        if normals is None:
            normals = getattr(tree, "normals", None) or None
        clock = Clock()
        ctx = self.ctx.timed(clock)
        cam = CamParams.upload(m, tree.camera)
        mats = MaterialArrays(m, tree.materials)
        paths = tree.paths
        # the host copies (the wire's planes as Dr.Jit arrays); the rest runs on the device
        # (mapped without a copy where aligned: ``kernels.host_array``)
        host = {p: (host_array(m.Float, tree.nodes[p].rgb, np.float32), host_array(m.Float, tree.nodes[p].z, np.float32),
                    host_array(m.Bool, tree.nodes[p].valid, bool),
                    host_array(m.UInt32, tree.material[p], np.uint32) if p in tree.material else None)
                for p in paths}
        internal = [p for p in paths if tree.children(p) and p in tree.material]
        nup = None
        if normals is not None:
            nup = {p: m.Array3f(*(host_array(m.Float, np.asarray(normals[p])[..., c], np.float32) for c in range(3)))
                   for p in internal if p in normals}
        leaf_flow = self.options.leaf_flow
        entries = MaterialArrays.table_entries(m, tree.materials)
        kinds = MaterialArrays.table_kinds(tree.materials)  # (the old composite's weights: see there)

        def decode(host, cam, mats_d, entries, nup, ctx=ctx):  # (every array an argument: a recording's inputs)
            # non-finite colours become 0 on the device, in the kernel that splits the interleaved
            # upload into channels and masks them by the node's validity (``decode.upload_rgb``;
            # NumPy's nan_to_num took 8.5 ms per node)
            # (the table's reads: select chains among its entries, ``kernels.take_chain``)
            mats_k = MaterialArrays(m, arrays=mats_d, entries=entries, kinds=kinds)
            return decode_tree(ctx, host, cam, mats_k, paths, internal, leaf_flow, normals=nup)

        if self.frozen:
            # one ``dr.freeze`` recording per tree shape (which nodes, which carry materials or
            # given normals, the material kinds): no Python tracing per tree
            shape = (tuple(paths), tuple(internal), tuple(p for p in paths if p in tree.material),
                     None if nup is None else tuple(nup), leaf_flow, kinds)
            clock.mark("upload", *[a for t in host.values() for a in t if a is not None])
            dec = self.ctx.frozen(("decode", shape), lambda h, c, md, e, n: decode(h, c, md, e, n, self.ctx))(
                host, cam, mats.as_dict(), entries, nup)
            clock.mark("decode", dec.comp_k)
        else:
            dec = decode(host, cam, mats.as_dict(), entries, nup)
        # one host read per tree: a leaf without refractive pixels warps as any other node
        leaf_spec = leaf_specular(ctx, mats, dec, WINDOW_DEG)
        return Prepared(camera=tree.camera, paths=paths, nodes=dec.nodes, materials=tree.materials, mats=mats, cam=cam,
                        old_composite=composite_of(m, dec.comp_k, W * H), old_composite_k=dec.comp_k, timings=clock.ms, cpu_timings=clock.cpu_ms,
                        width=W, height=H, owner=id(self), leaf_specular=leaf_spec, entries=entries,
                        kinds=kinds)

    def _check_tree(self, tree) -> None:
        W, H = self.width, self.height
        if not isinstance(tree, RayTree):
            raise WarpError(f"tree: expected a RayTree, got {type(tree).__name__}")
        if tree.camera.shape != (H, W):
            raise WarpError(f"tree: expected size {W}x{H} (the warper's), got {tree.camera.width}x{tree.camera.height}")
        check_camera(tree.camera, W, H, "tree camera")
        from ..memory import check as check_memory

        check_memory("warp", W, H, nodes=len(tree.paths), field="tree")  # MemoryLimitError, not the OOM killer
        if not tree.nodes["D"].valid.any():
            raise WarpError("tree: node D has no valid pixels; nothing to warp")

    # ------------------------------------------------------------------ warp
    def warp(self, tree_or_prepared, camera: Camera, method: str = "ours", solver: str = "gn",
             return_nodes: bool = False, return_flows: bool = False) -> WarpResult:
        """Warp a ray tree (or a :class:`Prepared` one) to ``camera`` (paper §3.4–3.5).

        Args:
            tree_or_prepared: a :class:`~specwarp.raytree.RayTree` or the result of :meth:`prepare`.
            camera: the new camera (same size as the tree).
            method: ``ours`` (per-node diffuse/specular flows), ``diffuse`` (every node with the
                diffuse flow), ``naive`` (the old composite warped with the diffuse flow) or ``none``.
            solver: ``gn`` (Gauss–Newton/LM) or ``gd`` (the paper's gradient descent).
            return_nodes, return_flows: also return warped nodes / flows and Δ (host copies).
        Raises:
            WarpError: inconsistent sizes, a non-rigid or non-finite camera, a tree without valid pixels.

        By default (``Warper(frozen=True)``) the kernels of a (method, solver) are recorded once with
        ``dr.freeze`` and replayed (no Python tracing per frame); ``timings`` then has only
        ``warp`` and ``download``. With ``Warper(frozen=False)`` every stage is synchronised and timed.
        """
        m = self.m
        if method not in METHODS:
            raise WarpError(f"method: expected one of {', '.join(METHODS)}, got {method!r}")
        if solver not in SOLVERS:
            raise WarpError(f"solver: expected one of {', '.join(SOLVERS)}, got {solver!r}")
        W, H = self.width, self.height
        check_camera(camera, W, H)
        t_start = time.perf_counter()
        timings: dict[str, float] = {}
        if isinstance(tree_or_prepared, Prepared):
            prep = tree_or_prepared
            if (prep.width, prep.height) != (W, H):
                raise WarpError(f"tree: expected a tree prepared at {W}x{H}, got {prep.width}x{prep.height}")
        else:
            prep = self.prepare(tree_or_prepared)
            timings.update({f"decode.{k}": v for k, v in prep.timings.items()})
        clock = Clock()
        inp = StageInputs(cam_new=CamParams.upload(m, camera), cam_old=prep.cam, nodes=prep.nodes,
                          mats=prep.mats.as_dict(), leaf_specular=prep.leaf_specular,
                          old_composite_k=prep.old_composite_k, entries=prep.entries,
                          kinds=prep.kinds)
        frozen = self.frozen and not (return_nodes or return_flows)
        out, nodes_new, filled = run(self.ctx.timed(None if frozen else clock), self.options, self.stages, inp, method,
                                     solver, frozen=frozen, parent_delta=bool(return_flows))
        if frozen:
            clock.mark("warp", out["flat"], *out["stats"].values())
        elif method == "none":
            clock.mark("composite", out["flat"])
        image_dr = dr.unravel(m.Array3f, out["flat"])  # (a lazy view: evaluated where it is read)
        # ---- one host copy of the image and of the statistics
        image = np.asarray(out["flat"].numpy(), dtype=np.float32).reshape(H, W, 3)
        names = list(out["stats"])
        st = np.asarray(concat(m, list(out["stats"].values())).numpy(), dtype=np.float64) if names else []
        clock.mark("download")
        converged, holes, iterations = ({p: float(v[0]) for p, v in d.items()} for d in stat_fractions(
            method, prep.paths, {k: np.array([st[j]]) for j, k in enumerate(names)}, W * H))
        host = self._host_outputs(method, image_dr, nodes_new, filled, return_nodes, return_flows)
        timings.update(clock.ms)
        timings["total"] = sum(clock.ms.values())
        cpu = dict(clock.cpu_ms)
        cpu["total"] = sum(clock.cpu_ms.values())
        self._calls += 1
        first = self._calls == 1
        if first:
            self.first_call_ms = (time.perf_counter() - t_start) * 1e3
        return WarpResult(image=image, image_dr=image_dr, timings=timings, cpu_timings=cpu, converged=converged,
                          holes=holes, iterations=iterations, **host, method=method, solver=solver, first_call=first)

    def warp_many(self, prepared: Prepared, cameras, method: str = "ours", solver: str = "gn", mean: bool = True,
                  **kw) -> BatchResult:
        """Warp one prepared tree to S cameras as one batch: the mean image (``mean=True``) or the
        S images, with per-sample statistics: one batch (one read-back; ``dr.freeze`` replays of
        the per-sample stages when ``frozen``), ``fill="each"`` (default: every sample as
        :meth:`warp`) or ``"once"`` (hole filling shared by the samples; faster, less exact). See
        :mod:`specwarp.client.batch`. Returns a :class:`~specwarp.client.types.BatchResult`.

        Raises:
            WarpError: an empty camera list, a camera of another size, a tree not prepared here.
        """
        return _warp_many(self.ctx, self.options, self.stages, prepared, cameras, method=method, solver=solver,
                               mean=mean, frozen=self.frozen, **kw)

    # ------------------------------------------------------------------ host copies (edges only)
    def _host_outputs(self, method, img, nodes_new, filled, return_nodes: bool, return_flows: bool) -> dict:
        """``WarpResult``'s ``nodes``, ``node_data``, ``flows``, ``delta``, ``delta_parent``."""
        out = {"nodes": {}, "node_data": {}, "flows": {}, "delta": {}, "delta_parent": {}}
        if return_nodes:
            for p, nw in nodes_new.items():
                rgb = filled[p] if p != "D" else (img if method == "naive" else push_pull(self.ctx, nw.rgb, nw.valid))
                out["nodes"][p] = (self._host3(rgb), self._host1(nw.found()).astype(bool))
                if method in ("ours", "diffuse"):  # what a warped ray tree file holds (``warp --tree-out``)
                    out["node_data"][p] = self._node_data(nw, out["nodes"][p][1][..., None])
        if return_flows:
            for p, nw in nodes_new.items():
                fl = np.stack([self._host1(nw.loc.x), self._host1(nw.loc.y)], axis=-1).astype(np.float32)
                fl[~self._host1(nw.found()).astype(bool)] = np.nan
                out["flows"][p] = fl
                if p != "D" and nw.delta is not None:
                    out["delta"][p] = self._host_delta(nw.delta, nw.needed)
                    if nw.delta_parent is not None:
                        out["delta_parent"][p] = self._host_delta(nw.delta_parent, nw.needed)
        return out

    def _node_data(self, nw, v) -> dict:
        data = {
            "rgb": np.where(v, self._host3(nw.rgb), 0.0).astype(np.float32),
            # (a leaf solved on the compacted lanes has no warped hit: P None)
            "P": None if nw.P is None else np.where(v, self._host3(nw.P), 0.0).astype(np.float32),
            "inf": None if nw.inf is None else self._host1(nw.inf).astype(bool) & v[..., 0],
        }
        if nw.material is not None:
            data["material"] = np.where(v[..., 0], self._host1(nw.material), 0).astype(np.int32)
        return data

    def _host_delta(self, d, needed) -> np.ndarray:
        dl = self._host1(d).astype(np.float32)
        dl[(dl >= 1e8) | ~self._host1(needed).astype(bool)] = np.nan  # undefined where not needed
        return dl

    # ------------------------------------------------------------------ host copies (edges only)
    def _host1(self, a) -> np.ndarray:
        return np.asarray(a.numpy()).reshape(self.height, self.width)

    def _host3(self, a) -> np.ndarray:
        return np.asarray(dr.ravel(a).numpy(), dtype=np.float32).reshape(self.height, self.width, 3)


_WARPERS: dict = {}


def warp(tree, camera: Camera, **kw) -> WarpResult:
    """Module-level convenience: ``Warper(tree size).warp(tree, camera, **kw)`` (warpers are cached
    per size and backend)."""
    if isinstance(tree, Prepared):
        w, h = tree.width, tree.height
    elif isinstance(tree, RayTree):
        w, h = tree.camera.width, tree.camera.height
    else:
        raise WarpError(f"tree: expected a RayTree, got {type(tree).__name__}")
    backend = kw.pop("backend", None)
    key = (w, h, backend or _backend.current())
    if key not in _WARPERS:
        _WARPERS[key] = Warper(w, h, backend)
    return _WARPERS[key].warp(tree, camera, **kw)
