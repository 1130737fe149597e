"""Each application against the renderer's ground truth and against the same application done by
the ``naive`` warp (the composite warped with the diffuse flow, as depth-based timewarp does).

A *case* is a rig (eye offsets along the camera's +X axis, an optional convergence) and an
:class:`~specwarp.apps.rig.Exposure`. For each method the case's S·eyes sample warps come from one
``Warper.prepare`` of the tree; the ground truth renders the very same sample cameras
(:func:`~specwarp.apps.groundtruth.render_exposure`), so the comparison measures the warp alone;
rendering and scoring are the stages of the frame pipeline (:mod:`specwarp.roundtrip`).
Metrics are computed on the eyes' images side by side (and their specular masks side by side):
PSNR over the whole image and over the specular pixels (union over the sample cameras of the
ground-truth root-has-R-or-T masks).

Rig sizes are fractions of the tree's median root depth ``d`` (:func:`~specwarp.apps.views.scene_depth`):
stereo ipd 0.03·d, multi-view 5 views over 0.06·d, lens radius 0.03·d focused at d, and motion
blur along the evaluation's ``sideways-turn`` motion of 3 % of d (with its 2° turn).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..camera import Camera
from ..raytree import RayTree
from .groundtruth import GroundTruth, compare, render_exposure
from .rig import Exposure, eye_offsets, multiview_offsets
from .views import Exposed, PreparedTree, eye_exposures, prepare, scene_depth

IPD_FRACTION = 0.03
BASELINE_FRACTION = 0.06
APERTURE_FRACTION = 0.03
MOTION_FRACTION = 0.03


@dataclass
class Case:
    """One application setting: eye offsets, exposure, convergence."""

    name: str
    offsets: list[float]
    exposure: Exposure
    convergence: float | None = None

    @property
    def warps(self) -> int:
        return len(self.offsets) * self.exposure.samples


@dataclass
class CaseResult:
    case: Case
    gt: list[GroundTruth]
    images: dict[str, list[np.ndarray]]
    metrics: dict[str, dict[str, float | None]]
    seconds: dict[str, float] = field(default_factory=dict)

    @property
    def reference(self) -> np.ndarray:
        return np.concatenate([g.image for g in self.gt], axis=1)

    @property
    def specular(self) -> np.ndarray:
        return np.concatenate([g.specular for g in self.gt], axis=1)

    def side_by_side(self, method: str) -> np.ndarray:
        return np.concatenate(self.images[method], axis=1)


def end_camera(tree: RayTree, fraction: float = MOTION_FRACTION) -> Camera:
    """The end of the standard motion: ``sideways-turn`` by ``fraction`` of the median depth."""
    from ..poses.motions import make

    return make("sideways-turn", tree.camera, fraction, scale=scene_depth(tree))[-1]


def standard_cases(tree: RayTree, samples: int = 16, names=None) -> list[Case]:
    """The cases of the comparison table (see module doc), ``samples`` lens/time samples per eye."""
    d = scene_depth(tree)
    lens = dict(aperture=APERTURE_FRACTION * d, focus_distance=d)
    end = end_camera(tree)
    stereo = list(eye_offsets(IPD_FRACTION * d))
    cases = [
        Case("stereo", stereo, Exposure()),
        Case("multiview", multiview_offsets(5, BASELINE_FRACTION * d), Exposure()),
        Case("dof", [0.0], Exposure(samples=samples, **lens)),
        Case("motion-blur", [0.0], Exposure(samples=samples, end_camera=end)),
        Case("stereo+dof", stereo, Exposure(samples=samples, **lens)),
        Case("stereo+dof+motion", stereo, Exposure(samples=samples, end_camera=end, **lens)),
    ]
    if names is not None:
        cases = [c for c in cases if c.name in names]
    return cases


def run_case(scene, tree: RayTree, warper, case: Case, methods=("ours", "naive"), *, solver: str = "gn",
             prepared: PreparedTree | None = None, on_sample=None, batch: bool = True, batch_options: dict | None = None,
             gt: list[GroundTruth] | None = None) -> CaseResult:
    """Warp ``case`` with every method (one ``prepare`` for all; pass ``prepared`` to share it
    between cases) and compare with ground truth (``gt``: that of an earlier ``CaseResult`` of the
    same case, not rendered again). ``batch``, ``batch_options``: as
    :func:`~specwarp.apps.views.eye_exposures`."""
    import time

    if gt is None:
        gt = [render_exposure(scene, case.exposure.cameras(tree.camera, eye_offset=o, convergence=case.convergence),
                              depth=tree.depth, on_sample=on_sample) for o in case.offsets]
    prep = prepared if prepared is not None else prepare(warper, tree)
    images, metrics, seconds = {}, {}, {}
    ref = np.concatenate([g.image for g in gt], axis=1)
    spec = np.concatenate([g.specular for g in gt], axis=1)
    for m in methods:
        t0 = time.perf_counter()
        ex: list[Exposed] = eye_exposures(warper, prep, case.offsets, exposure=case.exposure, convergence=case.convergence,
                                          method=m, solver=solver, on_sample=on_sample, batch=batch,
                                          batch_options=batch_options)
        seconds[m] = time.perf_counter() - t0
        images[m] = [e.image for e in ex]
        metrics[m] = compare(ref, np.concatenate(images[m], axis=1), spec)
    return CaseResult(case, gt, images, metrics, seconds)
