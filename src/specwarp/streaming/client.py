"""The streaming client: send the pose stream, receive ray trees, warp the newest to every display tick.

Three threads, each with one job:

* the **network thread** (asyncio, :mod:`.netside`): connects (reconnecting with capped exponential
  backoff and seeded jitter), sends ``hello`` then the pose at ``pose_rate``, receives frames, checks
  their envelope and CRC, and hands the newest one to the decoder (a newer frame replaces a waiting one);
* the **decoder thread**: ``specwarp.wire.decode`` off the display loop, into a newest-tree slot;
* the **display loop** (:class:`DisplaySession`, on the calling thread, which owns every Dr.Jit call
  of the client): at each tick samples the pose source, ``Warper.prepare`` when a new tree has
  arrived, ``Warper.warp`` of the newest tree to the current pose, and records/shows the result.
  While disconnected it keeps warping the last good tree.

``--record DIR`` writes ``DIR/frames/NNNNNN.png`` (sRGB 8 bit of the displayed linear image),
``DIR/log.jsonl`` (one line per displayed frame, see :class:`DisplayRecord`) and ``DIR/summary.json``
(:mod:`.recorder`). Settings: :mod:`.client_config`.
"""
from __future__ import annotations

import asyncio
import gc
import json
import logging
import os
import threading
import time

import numpy as np

from ..camera import Camera
from ..errors import SpecwarpError
from ..memory import rss_bytes
from ..atomic import atomic_open
from ..color import to_srgb8  # the recorded PNGs' bytes (docs/conventions.md §3)
from ..poses.trajectory import pose_source
from . import protocol as P
from .client_config import ClientConfig, ClientError
from .netside import NetworkSide, Received
from .recorder import DisplayRecord, Recorder, Window

log = logging.getLogger("specwarp.streaming.client")


async def request_stats(url: str, *, name: str = "stats", open_timeout: float = 30.0,
                        recv_timeout: float | None = None) -> dict:
    """Ask a running ``specwarp serve`` for its counters: one short connection, the ``stats``
    message (protocol.py) of the server and this session."""
    from websockets.asyncio.client import connect

    async with connect(url, proxy=None, open_timeout=open_timeout) as ws:
        await ws.send(P.hello_message(name))
        await ws.recv()
        await ws.send(json.dumps({"type": "stats"}))
        while True:
            m = await asyncio.wait_for(ws.recv(), recv_timeout)
            if isinstance(m, str) and json.loads(m)["type"] == "stats":
                return json.loads(m)


def _median(v: list[float]) -> float | None:
    return float(np.median(v)) if v else None


def _pct(v: list[float], q: float) -> float | None:
    return float(np.percentile(v, q)) if v else None


def run_client(cfg: ClientConfig, *, progress=None, stop: threading.Event | None = None, notify=None) -> dict:
    """Run the client for ``cfg.duration`` seconds of display (or until ``stop`` is set); returns
    the summary (also written to ``record/summary.json``). ``notify(line)`` receives status lines
    (connecting, connection lost, reconnected). A server that does not answer within
    ``connect_timeout`` s, at the start or after a lost connection, is a :class:`ClientError`."""
    cfg.validate()
    s = DisplaySession(cfg, progress=progress, stop=stop, notify=notify or (lambda line: log.info("%s", line)))
    try:
        s.connect()
        s.warm_up()
        s.run()
        return s.finish()
    finally:
        s.close()


class DisplaySession:
    """The display side of one :func:`run_client`: ``connect`` (the welcome: pose source, warper,
    recorder, window), ``warm_up`` (the first tree, warped once), ``run`` (one ``tick`` per display
    period: sample the pose, prepare a new tree, warp, show/record) and ``finish`` (the summary)."""

    def __init__(self, cfg: ClientConfig, *, progress, stop: threading.Event | None, notify):
        self.cfg, self.progress, self.stop, self.notify = cfg, progress, stop, notify
        self.t0 = time.monotonic()
        self.net = NetworkSide(cfg, self.t0)
        self.rec: Recorder | None = None
        self.win: Window | None = None
        self.prepared = None  # the prepared tree in use
        self.cur: Received | None = None  # and its frame
        self.i = 0  # display ticks
        self.missed = 0
        self.lat, self.warp_ms, self.ages, self.prep_ms, self.gc_ms = [], [], [], [], []
        self.warp_errors = 0
        self.warmup_ms = None
        self.lost_seen = None

    def clock(self) -> float:
        return time.monotonic() - self.t0

    # ------------------------------------------------------------------ connect
    def connect(self) -> None:
        from ..client import Warper

        cfg, net = self.cfg, self.net
        self.notify(f"connecting to {cfg.url} (retrying, up to {cfg.connect_timeout:g} s)")
        net.start()
        if not net.welcome_event.wait(cfg.connect_timeout):
            raise ClientError(f"url: no server answered at {cfg.url} within {cfg.connect_timeout:g} s "
                              f"({net.c['connect_failures']} attempts; last: {net.last_error or 'no answer'})")
        if net.fatal:
            raise ClientError(net.fatal)
        w = net.welcome
        self.width, self.height = int(w["width"]), int(w["height"])
        base = Camera.from_dict(w["camera"], source="welcome.camera")
        self.source = pose_source(cfg.trajectory, base, float(w.get("scale", 1.0)), cfg.magnitude, cfg.period)
        # the trees arrive with the server's guard band (welcome.tree_size): the warper works at their
        # size and ``guardband.warp`` crops the displayed camera's window
        tw, th = (int(v) for v in (w.get("tree_size") or (self.width, self.height)))
        self.warper = Warper(tw, th)
        if cfg.record:
            self.rec = Recorder(cfg.record)
        if cfg.window:
            try:
                self.win = Window(self.width, self.height)
            except ClientError as e:
                print(f"specwarp client: --window: {e}; continuing without a window"
                      + (" (frames are recorded)" if cfg.record else ""))
        net.source = self.source  # the pose stream starts (client clock t = time since t0)

    def warm_up(self) -> None:
        """Wait for the first tree and warp it once (JIT compilation of the warp kernels, seconds at
        640x360 on a CPU) before the display clock starts; not logged."""
        from .. import guardband

        cfg, net = self.cfg, self.net
        deadline = time.monotonic() + cfg.connect_timeout
        while self.cur is None and time.monotonic() < deadline and not net.fatal:
            new = net.trees.take()
            if new is None:
                time.sleep(0.01)
                continue
            tw = time.perf_counter()
            self.prepared = self.warper.prepare(new.tree)
            guardband.warp(self.warper, self.prepared, self.source(self.clock()), method=cfg.method, solver=cfg.solver)
            self.warmup_ms = (time.perf_counter() - tw) * 1e3
            self.cur = new
        if self.cur is None:
            raise ClientError(f"url: no frame from {cfg.url} within {cfg.connect_timeout:g} s")

    # ------------------------------------------------------------------ the display loop
    def run(self) -> None:
        cfg = self.cfg
        # everything alive now (modules, scene-independent state) is long-lived: move it out of the
        # collector's sight, so the per-tree gc.collect() below scans only new objects (~0 ms, vs
        # 150-300 ms for a full collection on this machine)
        gc.collect()
        gc.freeze()
        self.rss0 = rss_bytes()
        start = time.monotonic()
        period = 1.0 / cfg.display_fps
        while True:
            tick = start + self.i * period
            now = time.monotonic()
            self.watch_link(now)
            if now - start >= cfg.duration or (self.stop is not None and self.stop.is_set()):
                break
            if now < tick:
                time.sleep(tick - now)
            elif now - tick > period:  # we are late by more than one tick: skip the missed ones
                skip = int((now - tick) / period)
                self.missed += skip
                self.i += skip
                continue
            if not self.tick():
                break
            self.i += 1

    def watch_link(self, now: float) -> None:
        """Status lines when the connection is lost / back; a :class:`ClientError` when it stays lost."""
        cfg, net = self.cfg, self.net
        lost = net.lost_at
        if lost is not None and lost != self.lost_seen:
            self.lost_seen = lost
            self.notify(f"lost the connection to {cfg.url} ({net.last_error}); reconnecting (up to "
                        f"{cfg.connect_timeout:g} s), showing the last frame")
        elif lost is None and self.lost_seen is not None:
            self.lost_seen = None
            self.notify(f"reconnected to {cfg.url}")
        if lost is not None and now - lost > cfg.connect_timeout:
            raise ClientError(f"url: the server at {cfg.url} went away {now - lost:.0f} s ago and did not come "
                              f"back within {cfg.connect_timeout:g} s ({net.last_error})")

    def tick(self) -> bool:
        """One displayed frame at the pose of now; False when the window was closed."""
        t_pose = self.clock()
        cam = self.source(t_pose)
        p_ms = self.receive()
        img, wm = self.warp(cam)
        t_shown = self.clock()
        cur = self.cur
        r = DisplayRecord(
            i=self.i, t_pose=t_pose, t_shown=t_shown, latency_ms=(t_shown - t_pose) * 1e3, warp_ms=wm,
            prepare_ms=p_ms, tree_seq=None if cur is None else cur.seq,
            tree_pose_t=None if cur is None else cur.pose_t,
            tree_age_ms=None if cur is None else (t_pose - cur.pose_t) * 1e3,
            connected=self.net.connected, camera=cam.to_dict(),
        )
        if img is not None:
            self.lat.append(r.latency_ms)
            self.warp_ms.append(wm)
            self.ages.append(r.tree_age_ms)
        if not self.display(r, img):
            return False
        if self.progress is not None:
            self.progress(t_shown)
        return True

    def receive(self) -> float | None:
        """Prepare the newest tree if one arrived since the last tick; its prepare time (ms)."""
        new = self.net.trees.take()
        if new is None:
            return None
        try:
            tp = time.perf_counter()
            self.prepared = None  # release the old tree's device arrays first
            self.prepared = self.warper.prepare(new.tree)
            p_ms = (time.perf_counter() - tp) * 1e3
            self.prep_ms.append(p_ms)
            self.cur = new
            # the warper's results hold Dr.Jit arrays in reference cycles: without a collection
            # per tree the client's memory grows ~17 MB per tree at 320x180 (measured)
            tg = time.perf_counter()
            gc.collect()
            self.gc_ms.append((time.perf_counter() - tg) * 1e3)
            return p_ms
        except SpecwarpError as e:
            self.warp_errors += 1
            log.info("prepare failed: %s", e)
            return None

    def warp(self, cam: Camera):
        """The newest tree warped to ``cam``: (linear image, ms), or (None, None)."""
        from .. import guardband

        if self.prepared is None:
            return None, None
        try:
            tw = time.perf_counter()
            res = guardband.warp(self.warper, self.prepared, cam, method=self.cfg.method, solver=self.cfg.solver)
            return res.image, (time.perf_counter() - tw) * 1e3
        except SpecwarpError as e:
            self.warp_errors += 1
            log.info("warp failed: %s", e)
            return None, None

    def display(self, r: DisplayRecord, img) -> bool:
        """Record and show the frame; False when the window was closed."""
        img8 = to_srgb8(img) if img is not None and (self.rec is not None or self.win is not None) else None
        if self.rec is not None:
            self.rec.put(r, img8)
        if self.win is not None and img8 is not None:
            self.win.show(img8)
            if self.win.closed:
                return False
        return True

    # ------------------------------------------------------------------ the end
    def finish(self) -> dict:
        cfg, net, lat, ages = self.cfg, self.net, self.lat, self.ages
        summary = {
            "url": cfg.url, "method": cfg.method, "display_fps": cfg.display_fps, "duration_s": cfg.duration,
            "width": self.width, "height": self.height, "ticks": self.i, "ticks_missed": self.missed,
            "frames_displayed": len(lat), "trees_used": len(self.prep_ms), "warp_errors": self.warp_errors,
            "warmup_ms": self.warmup_ms,
            "latency_ms_median": _median(lat), "latency_ms_p95": _pct(lat, 95),
            "warp_ms_median": _median(self.warp_ms), "prepare_ms_median": _median(self.prep_ms),
            "gc_ms_median": _median(self.gc_ms),
            "tree_age_ms_median": _median(ages), "tree_age_ms_p95": _pct(ages, 95),
            "network": cfg.network.describe() if cfg.network.active else None,
            **net.c, "server_error_messages": net.server_errors,
            "rss_start_bytes": self.rss0, "rss_end_bytes": rss_bytes(),
        }
        if self.rec is not None:
            self.rec.close()
            self.rec = None
            with atomic_open(os.path.join(cfg.record, "summary.json"), "w") as f:
                json.dump(summary, f, indent=2)
        return summary

    def close(self) -> None:
        self.net.stop()
        if self.rec is not None:
            self.rec.close()
