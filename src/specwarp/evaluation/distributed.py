"""The evaluation's units of work, run here (serial) or as Ray tasks (``eval --workers N | --ray ADDRESS``).

A *job* is one case (scene, motion, magnitude: render the tree and the ground truth, warp with every
method, score) or one solver-convergence measurement. :func:`run_job` runs it in the calling process
and returns only what the results folder needs (JSON, images and masks as numpy arrays), so the
serial run and a Ray task produce the same thing; on Ray every task runs :func:`run_job` in a worker
process, which keeps its loaded scenes and warpers (compiled kernels) for the later tasks it gets.

Results are collected in submission order, so ``results.json`` lists the cases in the serial order
whatever order the workers finish in; every number but the timings is the serial run's.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable

_STATE: dict = {}  # per process: {(depth, spp): Renderer}, "warpers": {(w, h): Warper}


@dataclass(frozen=True)
class Job:
    kind: str  # "case" or "convergence"
    scene: str
    motion: str
    magnitude: float | None
    methods: tuple[str, ...] = ()
    repeats: int = 1
    flows_for: str | None = None
    environment: str = "ambient"  # XML scenes' environment light (roundtrip.Renderer)


def _renderer(depth: int, spp: int, environment: str = "ambient"):
    from ..roundtrip import Renderer

    key = (depth, spp, environment)
    if key not in _STATE:
        _STATE[key] = Renderer(depth=depth, spp=spp, environment=environment)
    return _STATE[key]


def slim_case(case: dict) -> dict:
    """What the results folder needs of a :func:`~specwarp.evaluation.runner.run_case` result."""
    res = case["results"]
    fr = next((v for v in res.values() if v.flows), None)
    return {
        "json": case["json"], "magnitude": case["magnitude"], "ref": case["ref"], "mask": case["mask"],
        "images": {k: v.image for k, v in res.items()},
        "metrics": {k: v.metrics for k, v in res.items()},
        "flows": None if fr is None else {"label": fr.label, "flows": fr.flows, "valid": fr.flow_valid},
    }


def convergence_of(case: dict) -> dict:
    """Solver convergence (Fig. 8) on a case's tree: ``{"node", "cv" (or None), "ref"}``."""
    from .runner import convergence_curves

    t = case["start"].tree
    node = "R" if t.nodes.get("R") is not None and t.nodes["R"].valid.any() else "T"
    cv = convergence_curves(case["warper"], case["prepared"], case["cameras"][-1], node=node)
    return {"node": node, "cv": cv, "ref": case["ref"]}


def run_job(job: Job, width: int, height: int, depth: int, spp: int, backend: str | None = None,
            threads: int | None = None) -> dict:
    """Run one job in this process (a Ray worker sets its backend and thread count first)."""
    from .runner import run_case

    if backend is not None or threads is not None:
        from ..cluster import init_worker

        init_worker(backend, threads)
    warpers = _STATE.setdefault("warpers", {})
    methods = list(job.methods) if job.kind == "case" else ["ours-gn"]
    case = run_case(_renderer(depth, spp, job.environment), warpers, job.scene, job.motion, job.magnitude, methods, width, height,
                    repeats=job.repeats, flows_for=job.flows_for)
    if job.kind == "convergence":
        return convergence_of(case)
    return slim_case(case)


class RayJobs:
    """Submit jobs as Ray tasks (one CPU each) on a local instance or a cluster; results in order."""

    def __init__(self, workers: int | None, address: str | None, *, threads: int = 1):
        from .. import backend
        from ..cluster import connect

        self.info = connect(workers, address, option="workers")
        self.threads = threads
        self.backend = backend.current()
        import ray

        self._task = ray.remote(run_job).options(num_cpus=1, max_retries=3)

    def run(self, jobs: list[Job], width: int, height: int, depth: int, spp: int,
            on_done: Callable[[Job], Any] | None = None) -> list[dict]:
        import ray

        refs = [self._task.remote(j, width, height, depth, spp, self.backend, self.threads) for j in jobs]
        index = {r: i for i, r in enumerate(refs)}
        pending = list(refs)
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            for r in done:
                ray.get(r)  # raises the task's error here (with its traceback)
                if on_done is not None:
                    on_done(jobs[index[r]])
        return ray.get(refs)

    def close(self) -> None:
        from ..cluster import shutdown

        if self.info.get("started"):
            shutdown()
