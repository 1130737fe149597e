"""The streaming client: send the pose stream, receive ray trees, warp the newest to every display tick.

Three threads, each with one job:

* the **network thread** (asyncio): connects (reconnecting with capped exponential backoff and
  seeded jitter), sends ``hello`` then the pose at ``pose_rate``, receives frames, checks their
  envelope and CRC, and hands the newest one to the decoder (a newer frame replaces a waiting one);
* the **decoder thread**: ``specwarp.wire.decode`` off the display loop, into a newest-tree slot;
* the **display loop** (the calling thread, which owns every Dr.Jit call of the client): at each
  tick samples the pose source, ``Warper.prepare`` when a new tree has arrived, ``Warper.warp`` of
  the newest tree to the current pose, and records/shows the result. While disconnected it keeps
  warping the last good tree.

``--record DIR`` writes ``DIR/frames/NNNNNN.png`` (sRGB 8 bit of the displayed linear image),
``DIR/log.jsonl`` (one line per displayed frame, see :class:`DisplayRecord`) and ``DIR/summary.json``.
"""
from __future__ import annotations

import asyncio
import concurrent.futures
import gc
import json
import logging
import os
import queue
import random
import threading
import time
from dataclasses import asdict, dataclass, field

import numpy as np

from ..camera import Camera
from ..errors import SpecwarpError
from . import protocol as P
from .netsim import DelayLine, NetworkConditions
from ..color import to_srgb8  # the recorded PNGs' bytes (docs/conventions.md §3)
from ..poses.trajectory import pose_source
from ..memory import rss_bytes
from ..atomic import atomic_open, atomic_path

log = logging.getLogger("specwarp.streaming.client")

METHODS = ("ours", "naive", "diffuse", "none")


class ClientError(SpecwarpError, RuntimeError):
    """The client could not run (no server reachable in time, bad settings)."""


@dataclass
class ClientConfig:
    url: str
    trajectory: str = "head-wander"  # a trajectory file, a loop or a named motion (specwarp.poses.trajectory)
    display_fps: float = 60.0
    method: str = "ours"
    solver: str = "gn"
    record: str | None = None
    window: bool = False
    duration: float = 10.0  # s of display (after the first welcome)
    token: str | None = None
    network: NetworkConditions = field(default_factory=NetworkConditions)
    pose_rate: float | None = None  # Hz; default min(display_fps, 30): the server renders far slower
    magnitude: float = 5.0  # generated motions: degrees
    period: float = 4.0  # generated motions: seconds
    connect_timeout: float = 60.0  # s to wait for the first welcome
    open_timeout: float = 5.0
    ping_interval: float = 5.0
    ping_timeout: float = 10.0
    backoff_min: float = 0.1
    backoff_max: float = 2.0
    seed: int = 0

    def validate(self) -> None:
        if not self.url.startswith(("ws://", "wss://")):
            raise ClientError(f"url: expected ws://HOST:PORT or wss://HOST:PORT, got {self.url!r}")
        if self.method not in METHODS:
            raise ClientError(f"method: expected one of {', '.join(METHODS)}, got {self.method!r}")
        if not 0 < self.display_fps <= 1000:
            raise ClientError(f"display_fps: expected a value in (0, 1000], got {self.display_fps}")
        if not self.duration > 0:
            raise ClientError(f"duration: expected > 0 seconds, got {self.duration}")


class Slot:
    """A thread-safe slot holding only the newest value, with a version counter."""

    def __init__(self):
        self._lock = threading.Lock()
        self._value = None
        self.version = 0

    def put(self, value) -> bool:
        """Store ``value``; returns True when an unread value was replaced."""
        with self._lock:
            replaced = self._value is not None and self._unread
            self._value, self._unread = value, True
            self.version += 1
            return replaced

    def take(self):
        """The newest value if it was not read yet, else None."""
        with self._lock:
            if self._value is None or not self._unread:
                return None
            self._unread = False
            return self._value

    _unread = False


@dataclass
class Received:
    tree: object  # RayTree
    seq: int
    pose_seq: int
    pose_t: float
    arrived_t: float
    decode_ms: float
    render_ms: float


@dataclass
class DisplayRecord:
    """One displayed frame (a line of ``log.jsonl``). Times in seconds of the client clock."""

    i: int
    t_pose: float  # the pose time sampled for this tick
    t_shown: float  # when the warped image was ready
    latency_ms: float  # t_shown - t_pose: pose -> display latency
    warp_ms: float | None
    prepare_ms: float | None  # when a new tree was prepared at this tick
    tree_seq: int | None  # sequence number of the tree used
    tree_pose_t: float | None
    tree_age_ms: float | None  # t_pose - tree_pose_t: the motion the warp had to cover
    connected: bool
    camera: dict


class NetworkSide:
    """The network thread (see the module doc). Counters in ``self.c``."""

    def __init__(self, cfg: ClientConfig, t0: float):
        self.cfg = cfg
        self.t0 = t0
        self.welcome: dict | None = None
        self.welcome_event = threading.Event()
        self.trees = Slot()
        self.source = None  # pose source, set by the display side after the welcome
        self.connected = False
        self.c = dict(connects=0, reconnects=0, connect_failures=0, frames_received=0, frames_corrupt=0,
                      frames_bad=0, frames_replaced_before_decode=0, frames_decoded=0, decode_errors=0,
                      server_errors=0, poses_sent=0, bytes_received=0, frames_dropped_network=0,
                      frames_out_of_order=0, frames_duplicate=0)
        self.server_errors: list[str] = []
        self.fatal: str | None = None  # a reason to give up (bad URL, refused token)
        self.last_error: str | None = None  # why the newest connection attempt failed / ended
        self.lost_at: float | None = None  # monotonic time the live connection was lost (None: connected)
        self._stop = threading.Event()
        self._loop: asyncio.AbstractEventLoop | None = None
        self._decoder = concurrent.futures.ThreadPoolExecutor(max_workers=1, thread_name_prefix="specwarp-decode")
        self._thread = threading.Thread(target=self._main, name="specwarp-net", daemon=True)
        self._rng = random.Random(cfg.seed)

    def now(self) -> float:
        return time.monotonic() - self.t0

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        loop = self._loop
        if loop is not None:
            try:
                loop.call_soon_threadsafe(lambda: None)  # wake it up
            except RuntimeError:  # already finished and closed (e.g. it gave up)
                pass
        self._thread.join(timeout=10)
        self._decoder.shutdown(wait=True, cancel_futures=True)

    def _main(self) -> None:
        self._loop = asyncio.new_event_loop()
        try:
            self._loop.run_until_complete(self._run())
        finally:
            self._loop.close()

    async def _run(self) -> None:
        from websockets.asyncio.client import connect

        cfg = self.cfg
        headers = {"Authorization": f"Bearer {cfg.token}"} if cfg.token else None
        stopper = asyncio.ensure_future(self._wait_stop())
        try:
            await self._connect_loop(connect, headers, stopper)
        finally:
            stopper.cancel()
            await asyncio.gather(stopper, return_exceptions=True)

    async def _connect_loop(self, connect, headers, stopper) -> None:
        from websockets.exceptions import ConnectionClosed, InvalidHandshake, InvalidStatus, InvalidURI

        cfg = self.cfg
        delay = cfg.backoff_min
        ever = False
        while not self._stop.is_set():
            try:
                ws = await connect(
                    cfg.url, additional_headers=headers, proxy=None, compression=None,
                    open_timeout=cfg.open_timeout, ping_interval=cfg.ping_interval,
                    ping_timeout=cfg.ping_timeout, close_timeout=2.0,
                    max_size=P.MAX_HEADER, max_queue=4, write_limit=64 * 1024,
                )
            except InvalidURI as e:
                self.fatal = f"url: {e}"
                self.welcome_event.set()
                return
            except InvalidStatus as e:
                code = e.response.status_code
                if code in (401, 403):
                    self.fatal = f"token: the server refused the connection (HTTP {code}); pass the server's --token"
                    self.welcome_event.set()
                    return
                self.c["connect_failures"] += 1
                self.last_error = ("the server is full (HTTP 503: its --max-clients connections are in use)"
                                   if code == 503 else f"the server answered HTTP {code}")
                log.info("connect refused (HTTP %s); retrying in %.2f s", code, delay)
                await self._sleep(delay * (0.8 + 0.4 * self._rng.random()))
                delay = min(cfg.backoff_max, delay * 2)
                continue
            except (OSError, asyncio.TimeoutError, InvalidHandshake, ConnectionClosed) as e:
                self.c["connect_failures"] += 1
                self.last_error = ("connection refused: nothing listens on that port" if isinstance(e, ConnectionRefusedError)
                                   else (e.strerror if isinstance(e, OSError) and e.strerror else str(e)) or type(e).__name__)
                log.info("connect failed (%s); retrying in %.2f s", e, delay)
                await self._sleep(delay * (0.8 + 0.4 * self._rng.random()))
                delay = min(cfg.backoff_max, delay * 2)
                continue
            self.c["connects"] += 1
            if ever:
                self.c["reconnects"] += 1
            try:
                await self._session(ws, stopper)
                ever = ever or self.welcome is not None
                delay = cfg.backoff_min
            except ClientError as e:  # the server refused us (e.g. protocol version): give up
                self.fatal = str(e)
                self.welcome_event.set()
                self.connected = False
                await ws.close()
                break
            except (ConnectionClosed, OSError, asyncio.TimeoutError, P.ProtocolError) as e:
                log.info("connection lost: %s", e)
                self.last_error = f"connection lost ({e or type(e).__name__})"
                ever = ever or self.welcome is not None
            finally:
                if self.connected:
                    self.lost_at = time.monotonic()
                self.connected = False
                await ws.close()
            if not self._stop.is_set():
                await self._sleep(delay * (0.8 + 0.4 * self._rng.random()))
                delay = min(cfg.backoff_max, delay * 2)

    async def _wait_stop(self) -> None:
        while not self._stop.is_set():
            await asyncio.sleep(0.05)

    async def _sleep(self, s: float) -> None:
        end = time.monotonic() + s
        while not self._stop.is_set() and time.monotonic() < end:
            await asyncio.sleep(min(0.05, end - time.monotonic()))

    async def _session(self, ws, stopper) -> None:
        cfg = self.cfg
        await ws.send(P.hello_message("specwarp-client"))
        w = P.parse_server_text(await asyncio.wait_for(ws.recv(), cfg.open_timeout))
        if w["type"] == "error":
            raise ClientError(f"server refused: {w.get('message')}")
        if w["type"] != "welcome":
            raise P.ProtocolError("expected welcome")
        # frames may now be as large as the server says (bounded by its frame-size bound)
        ws.protocol.max_message_size = int(min(w["max_frame_bytes"], 512 << 20))
        if self.welcome is None:
            self.welcome = w
            self.welcome_event.set()
        self.connected = True
        self.lost_at = None
        while self.source is None and not self._stop.is_set():
            await asyncio.sleep(0.01)

        async def send_pose(msg: str) -> None:
            await ws.send(msg)
            self.c["poses_sent"] += 1

        up = DelayLine(cfg.network, send_pose, stream=1000 + self.c["connects"], capacity=64).start() if cfg.network.active else None
        newest: list = [None]
        wake = asyncio.Event()

        async def arrive(msg: bytes) -> None:
            if newest[0] is not None:
                self.c["frames_replaced_before_decode"] += 1
            newest[0] = (msg, self.now())
            wake.set()

        down = DelayLine(cfg.network, arrive, stream=2000 + self.c["connects"], capacity=8).start() if cfg.network.active else None

        async def poses() -> None:
            period = 1.0 / (cfg.pose_rate or min(cfg.display_fps, 30.0))
            seq = 0
            nxt = time.monotonic()
            while True:
                t = self.now()
                msg = P.pose_message(seq, t, self.source(t))
                seq += 1
                if up is not None:
                    up.put(msg)
                else:
                    await send_pose(msg)
                nxt += period
                await asyncio.sleep(max(0.0, nxt - time.monotonic()))

        async def decoder() -> None:
            loop = asyncio.get_running_loop()
            while True:
                await wake.wait()
                wake.clear()
                item, newest[0] = newest[0], None
                if item is None:
                    continue
                msg, arrived = item
                try:
                    fr = P.unpack_frame(msg)
                except P.ProtocolError as e:
                    self.c["frames_corrupt" if e.code == "corrupt-frame" else "frames_bad"] += 1
                    log.info("frame rejected: %s", e)
                    continue
                try:
                    rec = await loop.run_in_executor(self._decoder, self._decode, fr, arrived)
                except Exception as e:  # hostile payload: any failure is a rejected frame, never fatal
                    self.c["decode_errors"] += 1
                    log.info("frame %d: decode failed: %s: %s", fr.seq, type(e).__name__, e)
                    continue
                self.c["frames_decoded"] += 1
                self.trees.put(rec)

        tasks = [asyncio.ensure_future(poses()), asyncio.ensure_future(decoder())]
        last_seq = -1  # frame ids of this connection must increase (a new connection starts again at 0)
        try:
            while not self._stop.is_set():
                recv = asyncio.ensure_future(ws.recv())
                done, _ = await asyncio.wait({recv, stopper}, return_when=asyncio.FIRST_COMPLETED)
                if recv not in done:
                    recv.cancel()
                    try:
                        await ws.send(json.dumps({"type": "bye"}))
                    except Exception:
                        pass
                    return
                msg = recv.result()
                if isinstance(msg, (bytes, bytearray)):
                    self.c["frames_received"] += 1
                    self.c["bytes_received"] += len(msg)
                    seq = P.peek_seq(msg)
                    if seq is not None:
                        if seq == last_seq:
                            self.c["frames_duplicate"] += 1
                        elif seq < last_seq:
                            self.c["frames_out_of_order"] += 1
                        last_seq = max(last_seq, seq)
                    if down is not None:
                        before = down.stats.dropped_random + down.stats.dropped_overflow
                        down.put(bytes(msg))
                        self.c["frames_dropped_network"] += down.stats.dropped_random + down.stats.dropped_overflow - before
                    else:
                        await arrive(msg)
                else:
                    try:
                        m = P.parse_server_text(msg)
                    except P.ProtocolError as e:
                        self.c["frames_bad"] += 1
                        log.info("bad server message: %s", e)
                        continue
                    if m["type"] == "error":
                        self.c["server_errors"] += 1
                        if len(self.server_errors) < 20:
                            self.server_errors.append(str(m.get("message")))
        finally:
            for t in tasks:
                t.cancel()
            await asyncio.gather(*tasks, return_exceptions=True)
            for line in (up, down):
                if line is not None:
                    await line.close()

    def _decode(self, fr: P.Frame, arrived: float) -> Received:
        from ..wire import decode

        w = self.welcome
        t = time.perf_counter()
        tw, th = w.get("tree_size") or (w["width"], w["height"])  # frames carry the guard band
        tree = decode(fr.payload, max_pixels=int(tw) * int(th))
        return Received(tree, fr.seq, fr.pose_seq, fr.pose_t, arrived, (time.perf_counter() - t) * 1e3, fr.render_ms)


# --------------------------------------------------------------------------- display side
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


class Recorder:
    """Writes displayed frames (PNG) and the log off the display loop; bounded queue (waits if full)."""

    def __init__(self, out: str):
        self.out = out
        os.makedirs(os.path.join(out, "frames"), exist_ok=True)
        self._log = open(os.path.join(out, "log.jsonl"), "w")
        self._q: queue.Queue = queue.Queue(maxsize=16)
        self._t = threading.Thread(target=self._run, name="specwarp-record", daemon=True)
        self._t.start()

    def put(self, rec: DisplayRecord, img: np.ndarray | None) -> None:
        self._q.put((rec, None if img is None else to_srgb8(img)))

    def _run(self) -> None:
        import imageio.v3 as iio

        while True:
            item = self._q.get()
            if item is None:
                break
            rec, img = item
            if img is not None:
                with atomic_path(os.path.join(self.out, "frames", f"{rec.i:06d}.png"), "frame") as tmp:
                    iio.imwrite(tmp, img)
            self._log.write(json.dumps(asdict(rec)) + "\n")

    def close(self) -> None:
        self._q.put(None)
        self._t.join()
        self._log.close()


class Window:
    """A Tk window showing the displayed frames, when a display exists."""

    def __init__(self, width: int, height: int):
        import tkinter as tk

        if not os.environ.get("DISPLAY") and not os.environ.get("WAYLAND_DISPLAY"):
            raise ClientError("no display ($DISPLAY is not set)")
        try:
            self.root = tk.Tk()
        except tk.TclError as e:
            raise ClientError(f"cannot open a window ({e})") from None
        self.root.title("specwarp client")
        self.tk = tk
        self.label = tk.Label(self.root)
        self.label.pack()
        self.closed = False
        self.root.protocol("WM_DELETE_WINDOW", self._close)

    def _close(self) -> None:
        self.closed = True

    def show(self, img8: np.ndarray) -> None:
        h, w, _ = img8.shape
        ppm = b"P6 %d %d 255\n" % (w, h) + img8.tobytes()
        self.photo = self.tk.PhotoImage(data=ppm, format="PPM")
        self.label.configure(image=self.photo)
        self.root.update()


def _median(v: list[float]) -> float | None:
    return float(np.median(v)) if v else None


def _pct(v: list[float], q: float) -> float | None:
    return float(np.percentile(v, q)) if v else None


def run_client(cfg: ClientConfig, *, progress=None, stop: threading.Event | None = None, notify=None) -> dict:
    """Run the client for ``cfg.duration`` seconds of display (or until ``stop`` is set); returns
    the summary (also written to ``record/summary.json``). ``notify(line)`` receives status lines
    (connecting, connection lost, reconnected). A server that does not answer within
    ``connect_timeout`` s, at the start or after a lost connection, is a :class:`ClientError`."""
    from .. import guardband
    from ..client import Warper

    cfg.validate()
    notify = notify or (lambda line: log.info("%s", line))
    t0 = time.monotonic()
    net = NetworkSide(cfg, t0)
    notify(f"connecting to {cfg.url} (retrying, up to {cfg.connect_timeout:g} s)")
    net.start()
    rec = None
    win = None
    try:
        if not net.welcome_event.wait(cfg.connect_timeout):
            raise ClientError(f"url: no server answered at {cfg.url} within {cfg.connect_timeout:g} s "
                              f"({net.c['connect_failures']} attempts; last: {net.last_error or 'no answer'})")
        if net.fatal:
            raise ClientError(net.fatal)
        w = net.welcome
        width, height = int(w["width"]), int(w["height"])
        base = Camera.from_dict(w["camera"], source="welcome.camera")
        source = pose_source(cfg.trajectory, base, float(w.get("scale", 1.0)), cfg.magnitude, cfg.period)
        # the trees arrive with the server's guard band (welcome.tree_size): the warper works at their
        # size and ``guardband.warp`` crops the displayed camera's window
        tw, th = (int(v) for v in (w.get("tree_size") or (width, height)))
        warper = Warper(tw, th)
        if cfg.record:
            rec = Recorder(cfg.record)
        if cfg.window:
            try:
                win = Window(width, height)
            except ClientError as e:
                print(f"specwarp client: --window: {e}; continuing without a window"
                      + (" (frames are recorded)" if cfg.record else ""))
        net.source = source  # the pose stream starts (client clock t = time since t0)
        # warm-up: wait for the first tree and warp it once (JIT compilation of the warp kernels,
        # seconds at 640x360 on a CPU) before the display clock starts; not logged
        prepared = None
        cur: Received | None = None
        deadline = time.monotonic() + cfg.connect_timeout
        while cur is None and time.monotonic() < deadline and not net.fatal:
            new = net.trees.take()
            if new is None:
                time.sleep(0.01)
                continue
            tw = time.perf_counter()
            prepared = warper.prepare(new.tree)
            guardband.warp(warper, prepared, source(time.monotonic() - t0), method=cfg.method, solver=cfg.solver)
            warmup_ms = (time.perf_counter() - tw) * 1e3
            cur = new
        if cur is None:
            raise ClientError(f"url: no frame from {cfg.url} within {cfg.connect_timeout:g} s")
        # everything alive now (modules, scene-independent state) is long-lived: move it out of the
        # collector's sight, so the per-tree gc.collect() below scans only new objects (~0 ms, vs
        # 150-300 ms for a full collection on this machine)
        gc.collect()
        gc.freeze()
        rss0 = rss_bytes()
        start = time.monotonic()
        period = 1.0 / cfg.display_fps
        i = 0
        missed = 0
        lat, warp_ms, ages, prep_ms, gc_ms = [], [], [], [], []
        warp_errors = 0
        lost_seen = None
        while True:
            tick = start + i * period
            now = time.monotonic()
            lost = net.lost_at
            if lost is not None and lost != lost_seen:
                lost_seen = lost
                notify(f"lost the connection to {cfg.url} ({net.last_error}); reconnecting (up to "
                       f"{cfg.connect_timeout:g} s), showing the last frame")
            elif lost is None and lost_seen is not None:
                lost_seen = None
                notify(f"reconnected to {cfg.url}")
            if lost is not None and now - lost > cfg.connect_timeout:
                raise ClientError(f"url: the server at {cfg.url} went away {now - lost:.0f} s ago and did not come "
                                  f"back within {cfg.connect_timeout:g} s ({net.last_error})")
            if now - start >= cfg.duration or (stop is not None and stop.is_set()):
                break
            if now < tick:
                time.sleep(tick - now)
            elif now - tick > period:  # we are late by more than one tick: skip the missed ones
                skip = int((now - tick) / period)
                missed += skip
                i += skip
                continue
            t_pose = time.monotonic() - t0
            cam = source(t_pose)
            new = net.trees.take()
            p_ms = None
            if new is not None:
                try:
                    tp = time.perf_counter()
                    prepared = None  # release the old tree's device arrays first
                    prepared = warper.prepare(new.tree)
                    p_ms = (time.perf_counter() - tp) * 1e3
                    prep_ms.append(p_ms)
                    cur = new
                    # the warper's results hold Dr.Jit arrays in reference cycles: without a collection
                    # per tree the client's memory grows ~17 MB per tree at 320x180 (measured)
                    tg = time.perf_counter()
                    gc.collect()
                    gc_ms.append((time.perf_counter() - tg) * 1e3)
                except SpecwarpError as e:
                    warp_errors += 1
                    log.info("prepare failed: %s", e)
            img = None
            wm = None
            if prepared is not None:
                try:
                    tw = time.perf_counter()
                    res = guardband.warp(warper, prepared, cam, method=cfg.method, solver=cfg.solver)
                    img = res.image
                    wm = (time.perf_counter() - tw) * 1e3
                except SpecwarpError as e:
                    warp_errors += 1
                    log.info("warp failed: %s", e)
            t_shown = time.monotonic() - t0
            r = DisplayRecord(
                i=i, t_pose=t_pose, t_shown=t_shown, latency_ms=(t_shown - t_pose) * 1e3, warp_ms=wm,
                prepare_ms=p_ms, tree_seq=None if cur is None else cur.seq,
                tree_pose_t=None if cur is None else cur.pose_t,
                tree_age_ms=None if cur is None else (t_pose - cur.pose_t) * 1e3,
                connected=net.connected, camera=cam.to_dict(),
            )
            if img is not None:
                lat.append(r.latency_ms)
                warp_ms.append(wm)
                ages.append(r.tree_age_ms)
            if rec is not None:
                rec.put(r, img)
            if win is not None and img is not None:
                win.show(to_srgb8(img))
                if win.closed:
                    break
            if progress is not None:
                progress(t_shown)
            i += 1
        shown = len(lat)
        summary = {
            "url": cfg.url, "method": cfg.method, "display_fps": cfg.display_fps, "duration_s": cfg.duration,
            "width": width, "height": height, "ticks": i, "ticks_missed": missed, "frames_displayed": shown,
            "trees_used": len(prep_ms), "warp_errors": warp_errors, "warmup_ms": warmup_ms,
            "latency_ms_median": _median(lat), "latency_ms_p95": _pct(lat, 95),
            "warp_ms_median": _median(warp_ms), "prepare_ms_median": _median(prep_ms), "gc_ms_median": _median(gc_ms),
            "tree_age_ms_median": _median(ages), "tree_age_ms_p95": _pct(ages, 95),
            "network": cfg.network.describe() if cfg.network.active else None,
            **net.c, "server_error_messages": net.server_errors,
            "rss_start_bytes": rss0, "rss_end_bytes": rss_bytes(),
        }
        if rec is not None:
            rec.close()
            rec = None
            with atomic_open(os.path.join(cfg.record, "summary.json"), "w") as f:
                json.dump(summary, f, indent=2)
        return summary
    finally:
        net.stop()
        if rec is not None:
            rec.close()
