"""The warp's options: the methods and solvers, the leaf rule, and the fidelity rules' defaults
(documented here, set per warper through :class:`WarpOptions`, never by mutating a module).
"""
from __future__ import annotations

from dataclasses import dataclass

from .specular_solve import GN_MAX_ITER, GN_MAX_ITER_REFRACTED

METHODS = ("ours", "diffuse", "naive", "none")
SOLVERS = ("gn", "gd")
#: how ``ours`` warps a leaf pixel whose hit surface is itself specular (its subtree collapsed into
#: the leaf: view-dependent radiance whose Z is not the depth of what it shows), see ``Warper``
LEAF_FLOWS = ("parent", "fallback", "specular")
#: a refractive-hit T leaf whose exit ray is within this angle of the primary ray looks through a
#: window (parallel faces) and keeps its specular flow. A slab's exit ray is the primary ray (up to
#: the estimated normals), while a lens's (a ball, a torus tube) is only near its axis, where it
#: focuses all the same. Measured (320×180, specular PSNR gain over naive, 5° -> 1°): glass-torus
#: head −0.36 -> −0.02, 3% sideways −0.22 -> −0.02, 10% +0.03 -> −0.00; glass-slab 10% +0.36 ->
#: +0.35, head +0.37 -> +0.37; glass-panes 10% +1.95 -> +2.00, head +1.10 -> +1.10; showcase 10%
#: +0.63 -> +0.66; room-xml head −0.28 -> −0.26; 0° (no window): glass-slab +0.02 at 10%
WINDOW_DEG = 1.0
#: a specular leaf's colour at its solved ``p*``, where the taps straddle a depth edge of the leaf's
#: own image (the rim of a reflected object, the far floor in a convex mirror), is blended towards
#: the read across the edge (``taps.TAU_ACROSS``) where the parallax the motion can cause between the surface
#: point and the leaf's virtual image (``parallax.parallax_px``) is below this many pixels (blended
#: out up to twice that; ``specular_flow._across_edges``): there the edge keeps its place on the
#: surface, and the nearest side's value is a guess the blend beats. Measured (320×180, gain over
#: naive on the specular pixels, 2×2-filtered, benchmarks/unseen_scenes.py, before -> after): the two
#: spheres under a sky, 5 % forward, −0.12 -> −0.00 (unfiltered −0.01 -> +0.07), its 10 % sideways
#: +0.94 -> +0.94 (the edge read is right there: with the blend everywhere +0.89); docs/client.md.
LEAF_EDGE_PX = 2.0
#: ``Warper.warp_many``'s hole filling of a batch (see :mod:`specwarp.client.batch`)
FILLS = ("each", "once")
#: a leaf's lane that did not reach Δ < ε still takes its best candidate (the smallest Δ the
#: initial guesses and the solver met, ≤ the parent flow's; read on the node's own old pixels)
#: where that Δ is below this (degrees), instead of a hole that push–pull fills from its
#: neighbours (gold torus mesh, 2×2-filtered specular PSNR: pure 3° turn 24.2 -> 26.4 dB,
#: 10% sideways 22.5 -> 24.1; docs/evaluation.md, "Error budget"). The default takes any;
#: ``eps`` or less: the paper's holes. Tried and dropped: the parent flow's candidate ``p_d``
#: instead of the best (+0.1 dB at 3% + 2°, but pool −1.1 and glass ball at depth 2 −0.5 dB at
#: 10% sideways); ``p_d`` where its Δ is within ε of the best's (±0.05 dB); a 3° or 10° bound
#: (worse on the torus); internal nodes too (their children are then solved from a wrong
#: candidate's geometry: glass ball at depth 2, 10% sideways, 18.9 instead of 19.2 dB).
#: ``Warper(fallback_deg=...)`` sets it per warper.
FALLBACK_DEG = 1e8
#: a pixel takes the old composite read through the diffuse flow (the naive warp's value, with
#: the old view's own weights) where its subtree moves rigidly with the surface, instead of
#: recomposing the nodes; blended out linearly up to twice the tolerance (see
#: :func:`specwarp.client.composite.keep_naive_where_rigid`). ``AGREE_MODE = "parallax"`` (default): where the parallax that
#: the eye's translation can cause between the surface point and each needed node's virtual image
#: (on the old eye's ray through the point, at most ``Z_s`` behind it: the distance between their
#: projections into the new camera, ``parallax.parallax_px``; ``f·|t|·(1/d − 1/(d + Z_s))`` for a
#: sideways move, less for one along the ray) is below ``AGREE_PX`` pixels (0 under a pure
#: rotation, at any depth, whatever the solver found). (The lateral bound ``f·|t|·(1/d − 1/(d +
#: Z_s))`` for every motion, before 2026-12-17 21:00 UTC, made ours worse than naive under a 5 %
#: forward move on every scene of ``benchmarks/unseen_scenes.py``: down to −0.56 dB, now ≥ −0.10.) ``"distance"``: where each node's solve stayed within
#: ``AGREE_PX`` of its parent's flow. 0: off. Measured (320×180, 2×2-filtered specular PSNR,
#: naive / distance 0.5 px / parallax 0.25 px): pure 3° turn chrome-sphere 27.11 / 27.06 / 27.11,
#: two spheres 30.36 / 30.32 / 30.36, curved-mirrors at depth 2 22.07 / 21.61 / 22.07, gold-torus
#: at depth 2 24.56 / 24.25 / 24.56; at 3 % + 2° chrome-sphere 23.96 / 27.89 / 28.09, curved-
#: mirrors d2 19.13 / 21.00 / 21.23, gold-torus d2 23.17 / 23.45 / 23.34, two spheres 28.56 /
#: 28.38 / 28.31; at 10 % within ±0.06 dB. (Distance rule: 0.25 px left the two spheres −0.17 dB
#: under the pure turn; gating it by the Δ at the parent's flow, −0.15 dB there too.)
AGREE_PX = 0.25
AGREE_MODE = "parallax"
#: part of the parallax rule: a refracted internal node (a T node with children) blends its
#: subtree radiance towards its old subtree read through the parent's flow, with the share
#: ``min(turn / (UNSURE_TURN·max(ε, φ)), 1)`` (φ: ``parallax.parallax_deg``, ``|t|/d`` for a
#: sideways move): ``turn`` the larger of its parent's warped
#: normal turn per new pixel and half its own estimated normal's turn at ``p*`` per old pixel
#: (degrees; ``parallax.unsure_at``, ``composite.unverified_subtree``; measured:
#: docs/client.md, "Never worse than naive")
UNSURE_TURN = 3.0
AGREE_MODES = ("parallax", "distance")
#: part of the parallax rule: a node whose parent is itself a specular node (RR, RT, TR, TT, ...)
#: moves off its parent's flow ``p_d`` (the node moving with its parent) only as far as the solve's
#: move is significant against the error the reconstructed normals put on its new direction ``ω``
#: (``parallax.shrink_to_parent``): the parent's normal error is modelled as ``NORMAL_ERR·turn²``
#: degrees, ``turn`` the parent's warped normal turn per new pixel (degrees): a 7×7 blur's error
#: grows with the square of the field's turn across its window, and such a parent's normals are
#: reconstructed from positions placed along estimated normals (measured 7× to 100× further off
#: than the root's on the same bodies, docs/evaluation.md). Measured: docs/client.md, "Never worse
#: than naive"; the same rule on the root's children (0.02) is in docs/evaluation.md (not kept)
NORMAL_ERR = 0.14
#: the share of its own value that a pixel of a node keeps in the hole filling where the node was
#: read at an *unverified* candidate (Δ ≥ ε: a leaf's best candidate, :data:`FALLBACK_DEG`, or an
#: internal node's whose hit there spawns no child); the rest is push–pull's estimate from the
#: node's neighbours (``composite.fill_weight``). The two are independent estimates of a value
#: neither finds (the candidate: a sharp read of a nearby part of the old reflection, or of the same
#: part seen through normals whose error does not cancel; the fill: a smooth blend of the converged
#: neighbours), so their blend is closer than either. 1: the candidate alone. The best share falls
#: as the image grows (the fill's neighbours lie closer in the scene): ours' specular PSNR at
#: shares 0.3 / 0.4 / 0.5, chrome sphere 3 % + 2° at 48×32 20.46 / 20.60 / 20.68 dB (the stale frame
#: 20.48); gain over naive, gold torus mesh at 10 %, 160×90 +0.69 / +0.72 /
#: +0.72, 320×180 +1.79 / +1.73 / +1.65, 640×360 +1.91 / – / +1.77: 0.4 is within 0.1 dB of the
#: best at each size where all three were measured. Measured (320×180, specular gain over naive unfiltered / 2×2, share
#: 1 -> 0.4, with the internal nodes' rule of ``specular_flow._candidates``): gold-torus 10 % +0.86
#: / +1.35 -> +1.73 / +1.94; silver-torus (benchmarks/unseen_scenes.py) 10 % +0.72 / +0.99 -> +1.62
#: / +1.67, depth 2 3 % +0.39 / −0.26 -> +0.59 / +0.44; docs/evaluation.md. Tried: a share falling
#: with Δ (0.45·ε/Δ within [0.1, 0.6]): +0.05–0.15 dB on the torus rows, −0.02 on the small glass
#: balls, at the cost of each node's Δ in the fill (one more field per lane): not kept.
UNVERIFIED_SHARE = 0.4


@dataclass(frozen=True)
class WarpOptions:
    """The options of one :class:`~specwarp.client.Warper` (validated there; see its docstring).

    Attributes:
        eps_deg: the solver's acceptance threshold ε in degrees (paper: 1°).
        max_iter: the solver's iteration cap; None: 10 for ``gd`` (the paper), ``GN_MAX_ITER`` for ``gn``.
        fpi_iterations: fixed-point iterations of the diffuse flow.
        leaf_flow: one of :data:`LEAF_FLOWS`. px_tol: ``gn``'s location tolerance in pixels, or None.
        fallback_deg: :data:`FALLBACK_DEG`. agree_px, agree_mode: :data:`AGREE_PX` (0: the rigid
            rule off), :data:`AGREE_MODE`. unverified_share: :data:`UNVERIFIED_SHARE`.
    """

    eps_deg: float = 1.0
    max_iter: int | None = None
    fpi_iterations: int = 4
    leaf_flow: str = "parent"
    px_tol: float | None = None
    fallback_deg: float = FALLBACK_DEG
    agree_px: float = AGREE_PX
    agree_mode: str = AGREE_MODE
    unverified_share: float = UNVERIFIED_SHARE

    def iterations(self, solver: str, path: str = "") -> int:
        """The iteration cap of ``solver`` on the node ``path``: ``max_iter``, or its default (``gd``
        10, ``gn`` ``GN_MAX_ITER``, ``GN_MAX_ITER_REFRACTED`` below a refracted node)."""
        if self.max_iter is not None:
            return self.max_iter
        if solver != "gn":
            return 10
        return GN_MAX_ITER_REFRACTED if path[-2:-1] == "T" else GN_MAX_ITER
