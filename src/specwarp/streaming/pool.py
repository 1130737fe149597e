"""Render pools behind ``specwarp serve``: one in-process render thread, or N Ray render actors.

The server asks a pool for a free worker (:class:`Dispatcher`: first come, first served, so every
client waiting gets the next free worker in turn), reads the client's *newest* pose only then (a pose
superseded while it waited is never rendered), and renders it on that worker; a client has at most
one render in flight. :class:`LocalPool` is today's single render thread; :class:`RayPool` keeps N
Ray actors (:class:`RenderActor`), each of which loads the scene once, renders a warm-up frame and
keeps its compiled kernels for every later render.

Faults: an actor that dies (its process killed, its node lost) fails its in-flight render with
:class:`WorkerLost`; Ray restarts it (``max_restarts``), the pool waits for the restarted actor's
warm-up and gives it back to the dispatcher (``restarts`` counted per worker). The server re-queues
the client (its newest pose: the same one, or a newer one that superseded it), so the client sees
neither an error nor a gap in its frame ids.
"""
from __future__ import annotations

import asyncio
import logging
import os
import time
from collections import deque
from dataclasses import dataclass, field

from .tasks import cancel_all

log = logging.getLogger("specwarp.streaming.pool")

MAX_RESTARTS = 16  # per actor (Ray's max_restarts)
READY_TIMEOUT_S = 600.0  # a fresh actor: Python + Mitsuba import, scene load, warm-up render


class WorkerLost(Exception):
    """The worker died during the render (it is being restarted); render the client's newest pose again."""


@dataclass
class Worker:
    index: int
    pid: int | None = None
    node: str | None = None
    host: str | None = None
    renders: int = 0
    restarts: int = 0
    alive: bool = True
    scene_path: str | None = None
    handle: object = field(default=None, repr=False)

    def describe(self) -> dict:
        return {"index": self.index, "pid": self.pid, "node": self.node, "host": self.host, "renders": self.renders,
                "restarts": self.restarts, "alive": self.alive, "scene_path": self.scene_path}


class Dispatcher:
    """Free workers and the clients waiting for one, both first in, first out."""

    def __init__(self):
        self.idle: deque[Worker] = deque()
        self.waiters: deque[asyncio.Future] = deque()

    async def acquire(self) -> Worker:
        if self.idle and not self.waiters:
            return self.idle.popleft()
        fut = asyncio.get_running_loop().create_future()
        self.waiters.append(fut)
        try:
            return await fut
        except asyncio.CancelledError:
            if fut.done() and not fut.cancelled():  # granted just as we were cancelled: pass it on
                self.release(fut.result())
            else:
                try:
                    self.waiters.remove(fut)
                except ValueError:
                    pass
            raise

    def release(self, w: Worker) -> None:
        if not w.alive:
            return
        while self.waiters:
            f = self.waiters.popleft()
            if not f.done():
                f.set_result(w)
                return
        self.idle.append(w)


class LocalPool:
    """The in-process pool: one render thread (:class:`~specwarp.streaming.render.RenderWorker`)."""

    kind = "in-process"

    def __init__(self, factory):
        self._factory = factory
        self.worker = None
        self.workers = [Worker(0, pid=os.getpid(), host=os.uname().nodename)]
        self.dispatcher = Dispatcher()

    async def start(self):
        from .render import RenderWorker

        loop = asyncio.get_running_loop()
        self.worker = await loop.run_in_executor(None, RenderWorker, self._factory)
        self.info = self.worker.renderer.info
        fut = self.worker.submit(lambda r, cam: r.render_encode(cam), self.info.camera)
        payload, _, ms = await asyncio.wrap_future(fut)  # warm-up (JIT compilation)
        log.info("warm-up render %.0f ms, %d bytes", ms, len(payload))
        self.frame_bytes = len(payload)
        self.dispatcher.release(self.workers[0])
        return self

    async def render(self, w: Worker, camera):
        """-> (payload, camera rendered, ms); raises what the renderer raises."""
        out = await asyncio.wrap_future(self.worker.submit(lambda r, cam: r.render_encode(cam), camera))
        w.renders += 1
        return out

    def stats(self) -> dict:
        return {"workers": 1, "worker_restarts": 0, "renders_per_worker": [self.workers[0].renders],
                "worker_backend": self.kind, "worker_info": [self.workers[0].describe()]}

    async def stop(self) -> None:
        if self.worker is not None:
            await asyncio.get_running_loop().run_in_executor(None, self.worker.shutdown)


class RenderActor:
    """A Ray actor (created through :func:`_actor_class`): the scene loaded once, kernels kept warm."""

    def __init__(self, scene, width, height, depth, spp, compress, guard_band, backend, threads):
        self.error = None
        self.scene_path = os.path.abspath(scene) if os.path.isfile(scene) else scene  # what it loaded
        try:
            from ..cluster import init_worker

            init_worker(backend, threads)
            from .render import SceneRenderer

            self.r = SceneRenderer(scene, width, height, depth, spp, compress, guard_band=guard_band)
            payload, _, self.warm_ms = self.r.render_encode(self.r.info.camera)  # JIT compilation
            self.frame_bytes = len(payload)
        except Exception as e:  # reported by ready(): a bad scene is the operator's error, not a crash
            self.error = str(e) or type(e).__name__

    def ready(self) -> dict:
        import socket

        import ray

        d = {"pid": os.getpid(), "node": ray.get_runtime_context().get_node_id(), "host": socket.gethostname(),
             "scene_path": self.scene_path}
        if self.error is not None:
            return {**d, "error": self.error}
        import drjit as dr

        i = self.r.info
        return {**d, "name": i.name, "camera": i.camera, "scale": i.scale, "warm_ms": self.warm_ms,
                "frame_bytes": self.frame_bytes, "threads": dr.thread_count()}

    def render(self, camera):
        """-> ("ok", payload, camera rendered, ms) or ("error", message) for a pose the renderer refuses."""
        from ..errors import SpecwarpError

        try:
            payload, cam, ms = self.r.render_encode(camera)
        except SpecwarpError as e:
            return ("error", str(e))
        return ("ok", payload, cam, ms)


_ACTOR = None


def _actor_class():
    global _ACTOR
    if _ACTOR is None:
        import ray

        _ACTOR = ray.remote(RenderActor)
    return _ACTOR


class RayPool:
    """N :class:`RenderActor` s on a local Ray instance (``address=None``) or an existing cluster."""

    kind = "ray"

    def __init__(self, cfg, workers: int | None = None, address: str | None = None, threads: int = 1,
                 max_restarts: int = MAX_RESTARTS):
        self.cfg = cfg
        self.n = workers
        self.address = address
        self.threads = threads
        self.max_restarts = max_restarts
        self.workers: list[Worker] = []
        self.dispatcher = Dispatcher()
        self.restarts = 0
        self.failures = 0
        self._recovering: set[asyncio.Task] = set()
        self.cluster: dict = {}

    async def start(self):
        from .. import backend
        from ..cluster import connect
        from .server_config import ServerConfigError

        cfg = self.cfg
        scene, runtime_env = cfg.scene, None
        if cfg.ship_scene:  # the scene's folder travels with the job; the actors open it from there
            path = os.path.abspath(cfg.scene)
            if not os.path.isfile(path):
                raise ServerConfigError(f"ship-scene: expected the scene to be a Mitsuba XML file, got {cfg.scene!r}")
            scene, runtime_env = os.path.basename(path), {"working_dir": os.path.dirname(path)}
        # blocking: nothing is served yet
        self.cluster = connect(self.n, self.address, option="workers", runtime_env=runtime_env)
        n = self.n or max(1, int(self.cluster["cpus"]))
        if n > self.cluster["cpus"]:  # each actor reserves one Ray CPU: the rest would wait forever
            raise ServerConfigError(f"workers: {n} render actors need {n} Ray CPUs; the cluster has "
                                    f"{self.cluster['cpus']:g} (add nodes, or ask for fewer)")
        A = _actor_class().options(num_cpus=1, max_restarts=self.max_restarts, max_task_retries=0,
                                   max_concurrency=1)
        be = backend.current()
        actors = [A.remote(scene, cfg.width, cfg.height, cfg.depth, cfg.spp, cfg.compress, cfg.guard_band, be,
                           self.threads)
                  for _ in range(n)]
        self.workers = [Worker(i, handle=a) for i, a in enumerate(actors)]
        try:
            infos = await asyncio.wait_for(asyncio.gather(*(a.ready.remote() for a in actors)), READY_TIMEOUT_S)
        except asyncio.TimeoutError:
            raise ServerConfigError(f"workers: the render actors were not ready within {READY_TIMEOUT_S:g} s") from None
        except Exception as e:  # an actor process that died while starting
            first = (str(e).splitlines() or [""])[0]
            raise ServerConfigError(f"workers: a render actor did not start ({type(e).__name__}: {first})") from None
        for w, d in zip(self.workers, infos):
            if "error" in d:
                raise ServerConfigError(f"scene: worker {w.index} on {d['host']} cannot load {cfg.scene!r}: {d['error']}")
            w.pid, w.node, w.host, w.scene_path = d["pid"], d["node"], d["host"], d["scene_path"]
        from .render import SceneInfo

        d = infos[0]
        self.info = SceneInfo(d["name"], d["camera"], d["scale"])
        self.frame_bytes = int(d["frame_bytes"])
        log.info("%d render actors on %d node(s), warm-up %.0f ms", n, len({w.node for w in self.workers}),
                 max(x["warm_ms"] for x in infos))
        for w in self.workers:
            self.dispatcher.release(w)
        return self

    async def render(self, w: Worker, camera):
        """-> (payload, camera rendered, ms); :class:`WorkerLost` if the actor died meanwhile."""
        import ray
        from ..errors import SpecwarpError

        try:
            out = await w.handle.render.remote(camera)
        except (ray.exceptions.RayActorError, ray.exceptions.WorkerCrashedError,
                ray.exceptions.NodeDiedError, ray.exceptions.ObjectLostError) as e:
            self.failures += 1
            log.warning("render worker %d (pid %s) lost: %s; waiting for its restart", w.index, w.pid,
                        type(e).__name__)
            t = asyncio.ensure_future(self._recover(w))
            self._recovering.add(t)
            t.add_done_callback(self._recovering.discard)
            raise WorkerLost(str(e).splitlines()[0] if str(e) else type(e).__name__) from None
        if out[0] == "error":
            raise SpecwarpError(out[1])
        w.renders += 1
        return out[1], out[2], out[3]

    async def _recover(self, w: Worker) -> None:
        """Wait until Ray has restarted ``w``'s actor (and it has warmed up), then hand it out again."""
        deadline = time.monotonic() + READY_TIMEOUT_S
        old = w.pid
        while time.monotonic() < deadline:
            try:
                d = await w.handle.ready.remote()
            except asyncio.CancelledError:
                raise
            except Exception:  # RayActorError: unavailable while Ray restarts it
                await asyncio.sleep(0.2)
                continue
            if "error" in d:
                break
            w.pid, w.node, w.host = d["pid"], d["node"], d["host"]
            w.restarts += 1
            self.restarts += 1
            log.warning("render worker %d restarted (pid %s -> %s)", w.index, old, w.pid)
            self.dispatcher.release(w)
            return
        w.alive = False
        log.error("render worker %d (pid %s) did not come back; %d of %d workers left", w.index, old,
                  sum(x.alive for x in self.workers), len(self.workers))

    def stats(self) -> dict:
        return {"workers": len(self.workers), "worker_restarts": self.restarts,
                "renders_per_worker": [w.renders for w in self.workers], "worker_failures": self.failures,
                "worker_backend": self.kind, "cluster": self.cluster,
                "worker_info": [w.describe() for w in self.workers]}

    async def stop(self) -> None:
        await cancel_all(self._recovering)
        import sys

        ray = sys.modules.get("ray")
        if ray is None:  # Ray was never imported (e.g. it is not installed): nothing to stop
            return

        for w in self.workers:
            try:
                ray.kill(w.handle, no_restart=True)
            except Exception:  # already gone
                pass
        from ..cluster import shutdown

        shutdown()
