"""The streaming client's network thread: connect, send poses, receive and decode frames.

:class:`NetworkSide` runs an asyncio loop on its own thread. It connects (reconnecting with capped
exponential backoff and seeded jitter), and per connection (:class:`Link`) sends ``hello``, then the
pose at ``pose_rate``, receives frames, checks their envelope and CRC and hands the newest one to the
decoder thread (a newer frame replaces a waiting one), which runs ``specwarp.wire.decode`` into the
newest-tree :class:`Slot` read by the display loop (``specwarp.streaming.client``) or the viewer.
"""
from __future__ import annotations

import asyncio
import concurrent.futures
import json
import logging
import random
import threading
import time
from dataclasses import dataclass

from . import protocol as P
from .client_config import ClientConfig, ClientError
from .netsim import DelayLine
from .tasks import Newest, cancel_all

log = logging.getLogger("specwarp.streaming.client")

_GIVE_UP = object()  # a connection attempt after which the client stops trying (``fatal`` is set)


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


def _connect_error(e: BaseException) -> str:
    """Why a connection attempt failed, in words."""
    if isinstance(e, ConnectionRefusedError):
        return "connection refused: nothing listens on that port"
    return (e.strerror if isinstance(e, OSError) and e.strerror else str(e)) or type(e).__name__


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

    @property
    def stopping(self) -> bool:
        return self._stop.is_set()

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
        delay = self.cfg.backoff_min
        ever = False
        while not self._stop.is_set():
            ws = await self._open(connect, headers, delay)
            if ws is _GIVE_UP:
                return
            if ws is None:
                delay = await self._backoff(delay)
                continue
            self.c["connects"] += 1
            if ever:
                self.c["reconnects"] += 1
            end = await self._serve(ws, stopper)
            if end == "fatal":
                break
            ever = ever or self.welcome is not None
            if end == "ended":
                delay = self.cfg.backoff_min
            if not self._stop.is_set():
                delay = await self._backoff(delay)

    def _give_up(self, reason: str) -> None:
        self.fatal = reason
        self.welcome_event.set()

    async def _open(self, connect, headers, delay: float):
        """One connection attempt: the socket, None (try again after ``delay``) or ``_GIVE_UP``."""
        from websockets.exceptions import ConnectionClosed, InvalidHandshake, InvalidStatus, InvalidURI

        cfg = self.cfg
        try:
            return await connect(
                cfg.url, additional_headers=headers, proxy=None, compression=None,
                open_timeout=cfg.open_timeout, ping_interval=cfg.ping_interval,
                ping_timeout=cfg.ping_timeout, close_timeout=2.0,
                max_size=P.MAX_HEADER, max_queue=4, write_limit=64 * 1024,
            )
        except InvalidURI as e:
            self._give_up(f"url: {e}")
            return _GIVE_UP
        except InvalidStatus as e:
            code = e.response.status_code
            if code in (401, 403):
                self._give_up(f"token: the server refused the connection (HTTP {code}); pass the server's --token")
                return _GIVE_UP
            self.c["connect_failures"] += 1
            self.last_error = ("the server is full (HTTP 503: its --max-clients connections are in use)"
                               if code == 503 else f"the server answered HTTP {code}")
            log.info("connect refused (HTTP %s); retrying in %.2f s", code, delay)
        except (OSError, asyncio.TimeoutError, InvalidHandshake, ConnectionClosed) as e:
            self.c["connect_failures"] += 1
            self.last_error = _connect_error(e)
            log.info("connect failed (%s); retrying in %.2f s", e, delay)
        return None

    async def _serve(self, ws, stopper) -> str:
        """Run one connection to its end: "ended" (closed or stopped), "lost" or "fatal" (give up)."""
        from websockets.exceptions import ConnectionClosed

        try:
            await Link(self, ws).run(stopper)
            return "ended"
        except ClientError as e:  # the server refused us (e.g. protocol version): give up
            self._give_up(str(e))
            self.connected = False
            await ws.close()
            return "fatal"
        except (ConnectionClosed, OSError, asyncio.TimeoutError, P.ProtocolError) as e:
            log.info("connection lost: %s", e)
            self.last_error = f"connection lost ({e or type(e).__name__})"
            return "lost"
        finally:
            if self.connected:
                self.lost_at = time.monotonic()
            self.connected = False
            await ws.close()

    async def _backoff(self, delay: float) -> float:
        """Sleep ``delay`` with +-20 % seeded jitter; the next delay (doubled, capped)."""
        await self._sleep(delay * (0.8 + 0.4 * self._rng.random()))
        return min(self.cfg.backoff_max, delay * 2)

    async def _wait_stop(self) -> None:
        while not self._stop.is_set():
            await asyncio.sleep(0.05)

    async def _sleep(self, s: float) -> None:
        end = time.monotonic() + s
        while not self._stop.is_set() and time.monotonic() < end:
            await asyncio.sleep(min(0.05, end - time.monotonic()))

    def decode(self, fr: P.Frame, arrived: float) -> Received:
        """Decode a checked frame (on the decoder thread)."""
        from ..wire import decode

        w = self.welcome
        t = time.perf_counter()
        tw, th = w.get("tree_size") or (w["width"], w["height"])  # frames carry the guard band
        tree = decode(fr.payload, max_pixels=int(tw) * int(th))
        return Received(tree, fr.seq, fr.pose_seq, fr.pose_t, arrived, (time.perf_counter() - t) * 1e3, fr.render_ms)


class Link:
    """One connection of a :class:`NetworkSide`: hello/welcome, then the pose sender, the frame
    decoder and the receive loop, until the connection ends or the side stops."""

    def __init__(self, side: NetworkSide, ws):
        self.side, self.ws, self.cfg, self.c = side, ws, side.cfg, side.c
        self.newest: Newest[tuple] = Newest()  # (frame message, arrival time) waiting for the decoder
        self.last_seq = -1  # frame ids of this connection must increase (a new connection starts again at 0)
        self.up: DelayLine | None = None  # simulated network, if any: poses
        self.down: DelayLine | None = None  # and frames

    async def run(self, stopper) -> None:
        side = self.side
        await self.handshake()
        while side.source is None and not side.stopping:
            await asyncio.sleep(0.01)
        net = self.cfg.network
        if net.active:
            self.up = DelayLine(net, self.send_pose, stream=1000 + self.c["connects"], capacity=64).start()
            self.down = DelayLine(net, self.arrive, stream=2000 + self.c["connects"], capacity=8).start()
        tasks = [asyncio.ensure_future(self.send_poses()), asyncio.ensure_future(self.decode_frames())]
        try:
            await self.receive(stopper)
        finally:
            await cancel_all(tasks)
            for line in (self.up, self.down):
                if line is not None:
                    await line.close()

    async def handshake(self) -> None:
        side, ws = self.side, self.ws
        await ws.send(P.hello_message("specwarp-client"))
        w = P.parse_server_text(await asyncio.wait_for(ws.recv(), self.cfg.open_timeout))
        if w["type"] == "error":
            raise ClientError(f"server refused: {w.get('message')}")
        if w["type"] != "welcome":
            raise P.ProtocolError("expected welcome")
        # frames may now be as large as the server says (bounded by its frame-size bound)
        ws.protocol.max_message_size = int(min(w["max_frame_bytes"], 512 << 20))
        if side.welcome is None:
            side.welcome = w
            side.welcome_event.set()
        side.connected = True
        side.lost_at = None

    # ------------------------------------------------------------------ poses out
    async def send_pose(self, msg: str) -> None:
        await self.ws.send(msg)
        self.c["poses_sent"] += 1

    async def send_poses(self) -> None:
        cfg, side = self.cfg, self.side
        period = 1.0 / (cfg.pose_rate or min(cfg.display_fps, 30.0))
        seq = 0
        nxt = time.monotonic()
        while True:
            t = side.now()
            msg = P.pose_message(seq, t, side.source(t))
            seq += 1
            if self.up is not None:
                self.up.put(msg)
            else:
                await self.send_pose(msg)
            nxt += period
            await asyncio.sleep(max(0.0, nxt - time.monotonic()))

    # ------------------------------------------------------------------ frames in
    async def receive(self, stopper) -> None:
        ws = self.ws
        while not self.side.stopping:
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
                await self.on_frame(msg)
            else:
                self.on_text(msg)

    async def on_frame(self, msg: bytes) -> None:
        self.c["frames_received"] += 1
        self.c["bytes_received"] += len(msg)
        seq = P.peek_seq(msg)
        if seq is not None:
            if seq == self.last_seq:
                self.c["frames_duplicate"] += 1
            elif seq < self.last_seq:
                self.c["frames_out_of_order"] += 1
            self.last_seq = max(self.last_seq, seq)
        down = self.down
        if down is not None:
            before = down.stats.dropped_random + down.stats.dropped_overflow
            down.put(bytes(msg))
            self.c["frames_dropped_network"] += down.stats.dropped_random + down.stats.dropped_overflow - before
        else:
            await self.arrive(msg)

    def on_text(self, msg: str) -> None:
        try:
            m = P.parse_server_text(msg)
        except P.ProtocolError as e:
            self.c["frames_bad"] += 1
            log.info("bad server message: %s", e)
            return
        if m["type"] == "error":
            self.c["server_errors"] += 1
            if len(self.side.server_errors) < 20:
                self.side.server_errors.append(str(m.get("message")))

    async def arrive(self, msg: bytes) -> None:
        if self.newest.put((msg, self.side.now())):
            self.c["frames_replaced_before_decode"] += 1

    async def decode_frames(self) -> None:
        loop = asyncio.get_running_loop()
        side = self.side
        while True:
            msg, arrived = await self.newest.take()
            try:
                fr = P.unpack_frame(msg)
            except P.ProtocolError as e:
                self.c["frames_corrupt" if e.code == "corrupt-frame" else "frames_bad"] += 1
                log.info("frame rejected: %s", e)
                continue
            try:
                rec = await loop.run_in_executor(side._decoder, side.decode, fr, arrived)
            except Exception as e:  # hostile payload: any failure is a rejected frame, never fatal
                self.c["decode_errors"] += 1
                log.info("frame %d: decode failed: %s: %s", fr.seq, type(e).__name__, e)
                continue
            self.c["frames_decoded"] += 1
            side.trees.put(rec)
