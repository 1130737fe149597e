"""The streaming server: WebSocket clients send poses, receive ray trees rendered at their newest pose.

Per connection (a :class:`Session`): a receiver that validates every message (a bad one gets an
``error`` message and the connection keeps working; too many close it with 1008), a *render slot*
holding only the newest pose, a render loop paced at ``fps`` that hands the newest pose to the single
render thread, and a *send slot* holding only the newest encoded frame (a slow client is sent the
newest frame, never a backlog: a frame still unsent when the next is ready is superseded and
counted). Everything a connection holds is bounded: one pose, one frame in the slot, one in the
socket's write buffer (``write_limit``), ``capacity`` in a simulated-network delay line.

Security: binds to 127.0.0.1 by default; binding to any other address requires ``token`` (sent by
clients as ``Authorization: Bearer <token>`` or ``?token=``; compared in constant time; a missing or
wrong token is an HTTP 401 before any WebSocket traffic). Every connection has ``max_size``,
``max_queue``, ``write_limit``, open/ping/close timeouts and an idle timeout.
"""
from __future__ import annotations

import asyncio
import hmac
import itertools
import json
import logging
import socket
import time
import urllib.parse
import zlib
from collections import deque

from ..errors import SpecwarpError
from . import protocol as P
from .netsim import DelayLine
from .pool import LocalPool, WorkerLost
from .render import SceneRenderer
from .server_config import ServerConfig, ServerConfigError, check_port_free, tree_size  # noqa: F401 - public here
from .session import Session
from .tasks import cancel_all
from ..atomic import atomic_open
from ..memory import rss_bytes

log = logging.getLogger("specwarp.streaming.server")


class StreamServer:
    """``async with StreamServer(cfg) as s: await s.serve_forever()``; or ``await s.start()``/``stop()``."""

    def __init__(self, cfg: ServerConfig, renderer_factory=None):
        cfg.validate()
        self.cfg = cfg
        self._factory = renderer_factory or (lambda: SceneRenderer(cfg.scene, cfg.width, cfg.height, cfg.depth, cfg.spp, cfg.compress,
                                                                   guard_band=cfg.guard_band))
        if cfg.distributed:  # only now is Ray imported (specwarp.cluster)
            from .pool import RayPool

            self.pool = RayPool(cfg, cfg.workers, cfg.ray, threads=cfg.worker_threads)
        else:
            self.pool = LocalPool(self._factory)
        self.sessions: dict[int, Session] = {}
        self._ids = itertools.count(1)
        self._server = None
        self.started = time.monotonic()
        self.render_ms: deque[float] = deque(maxlen=1000)
        self.c = dict(connections=0, rejected_auth=0, rejected_full=0, rejected_version=0,
                      closed_errors=0, closed_idle=0, renders=0, render_errors=0, frames_sent=0, frames_superseded=0,
                      frames_dropped_network=0, frames_corrupted=0, bad_messages=0, bytes_sent=0,
                      peak_clients=0, renders_requeued=0)
        self.rss_start = 0
        tw, th = tree_size(cfg.width, cfg.height, cfg.guard_band)
        self.max_frame_bytes = P.frame_bound_bytes(tw, th, cfg.depth)

    # ------------------------------------------------------------------ lifecycle
    async def start(self) -> "StreamServer":
        from websockets.asyncio.server import serve

        check_port_free(self.cfg.host, self.cfg.port)  # before the seconds of scene load and warm-up
        # the pool loads the scene and renders a warm-up frame (JIT compilation) on every worker
        # before any client is accepted
        await self.pool.start()
        self.info = self.pool.info
        # per-connection buffering beyond the newest-frame slot: about two frames in the kernel's
        # send buffer and one in the transport's (write_limit), so a stalled client holds O(frame)
        self.frame_bytes = self.pool.frame_bytes
        self.sndbuf = max(32 * 1024, self.frame_bytes)  # the kernel doubles it
        self.rss_start = rss_bytes()
        cfg = self.cfg
        try:
            self._server = await self._serve(serve)
        except OSError as e:  # taken meanwhile, or not an address of this host
            raise ServerConfigError(f"port: cannot listen on {cfg.host}:{cfg.port} ({e.strerror or e})") from None
        self.port = self._server.sockets[0].getsockname()[1]
        return self

    async def _serve(self, serve):
        cfg = self.cfg
        return await serve(
            self._handler, cfg.host, cfg.port,
            process_request=self._process_request,
            compression=None,  # payloads are zstd-compressed already
            open_timeout=cfg.open_timeout, ping_interval=cfg.ping_interval,
            ping_timeout=cfg.ping_timeout, close_timeout=cfg.close_timeout,
            max_size=P.MAX_CLIENT_MESSAGE, max_queue=32,
            write_limit=(max(64 * 1024, self.frame_bytes), 16 * 1024),
        )

    async def stop(self) -> None:
        if self._server is not None:
            self._server.close()
            await self._server.wait_closed()
        await self.pool.stop()

    async def __aenter__(self):
        return await self.start()

    async def __aexit__(self, *exc):
        await self.stop()

    async def serve_forever(self) -> None:
        await self._server.serve_forever()

    # ------------------------------------------------------------------ handshake / auth
    def _process_request(self, connection, request):
        import http

        if self.cfg.token:
            given = ""
            auth = request.headers.get("Authorization", "")
            if auth.startswith("Bearer "):
                given = auth[7:].strip()
            else:
                q = urllib.parse.parse_qs(urllib.parse.urlsplit(request.path).query)
                given = (q.get("token") or [""])[0]
            if not hmac.compare_digest(given.encode(), self.cfg.token.encode()):
                self.c["rejected_auth"] += 1
                return connection.respond(http.HTTPStatus.UNAUTHORIZED, "missing or wrong token\n")
        if len(self.sessions) >= self.cfg.max_clients:
            self.c["rejected_full"] += 1
            return connection.respond(http.HTTPStatus.SERVICE_UNAVAILABLE, "server full\n")
        return None

    # ------------------------------------------------------------------ per connection
    async def _handler(self, ws) -> None:
        from websockets.exceptions import ConnectionClosed

        cfg = self.cfg
        s = Session(next(self._ids), ws)
        self._set_sndbuf(ws)
        try:
            if not await self._hello(ws):
                return
            self.sessions[s.id] = s
            self.c["connections"] += 1
            self.c["peak_clients"] = max(self.c["peak_clients"], len(self.sessions))
            await ws.send(self._welcome(s))
            if cfg.network.active:  # simulated network on the uplink (pose) direction
                async def arrive(p: P.Pose) -> None:
                    s.put_pose(p)
                s.up = DelayLine(cfg.network, arrive, stream=2 * s.id, capacity=64).start()
            tasks = [asyncio.ensure_future(self._render_loop(s)), asyncio.ensure_future(self._send_loop(s))]
            try:
                await self._receive_loop(s)
            finally:
                await cancel_all(tasks)
        except ConnectionClosed:
            pass
        finally:
            if self.sessions.pop(s.id, None) is not None:
                self.c["frames_superseded"] += s.c["frames_superseded"]

    def _set_sndbuf(self, ws) -> None:
        sock = ws.transport.get_extra_info("socket") if ws.transport is not None else None
        if sock is not None:
            try:
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, self.sndbuf)
            except OSError:
                pass

    async def _hello(self, ws) -> bool:
        """The first message must be a hello of this protocol version; False: refused (and closed)."""
        try:
            first = await asyncio.wait_for(ws.recv(), self.cfg.open_timeout)
            hello = P.parse_client_message(first)
            if not isinstance(hello, P.Hello):
                raise P.ProtocolError("message: expected hello first", "bad-message")
        except asyncio.TimeoutError:
            await ws.close(1008, "no hello")
            return False
        except P.ProtocolError as e:
            self.c["bad_messages"] += 1
            await ws.send(P.error_message(e.code, str(e)))
            await ws.close(1002, "expected hello")
            return False
        if hello.version != P.VERSION:
            self.c["rejected_version"] += 1
            await ws.send(P.error_message("version", f"hello.version: expected {P.VERSION}, got {hello.version}"))
            await ws.close(1002, "protocol version")
            return False
        return True

    def _welcome(self, s: Session) -> str:
        cfg = self.cfg
        return json.dumps({
            "type": "welcome", "version": P.VERSION, "session": s.id, "scene": self.info.name,
            "width": cfg.width, "height": cfg.height, "depth": cfg.depth, "fps": cfg.fps,
            "max_frame_bytes": self.max_frame_bytes, "camera": self.info.camera.to_dict(),
            "guard_band": cfg.guard_band, "tree_size": list(tree_size(cfg.width, cfg.height, cfg.guard_band)),
            "scale": self.info.scale,
        })

    async def _receive_loop(self, s: Session) -> None:
        cfg = self.cfg
        while True:
            try:
                msg = await asyncio.wait_for(s.ws.recv(), cfg.idle_timeout)
            except asyncio.TimeoutError:
                self.c["closed_idle"] += 1
                await s.ws.close(1000, "idle")
                return
            try:
                m = P.parse_client_message(msg)
            except P.ProtocolError as e:
                s.errors += 1
                s.c["bad_messages"] += 1
                self.c["bad_messages"] += 1
                if s.errors > cfg.max_errors:
                    self.c["closed_errors"] += 1
                    await s.ws.send(P.error_message("too-many-errors", f"more than {cfg.max_errors} malformed messages"))
                    await s.ws.close(1008, "too many malformed messages")
                    return
                await s.ws.send(P.error_message(e.code, str(e)))
                continue
            if isinstance(m, P.Pose):
                s.c["poses"] += 1
                if s.up is not None:
                    s.up.put(m)
                else:
                    s.put_pose(m)
            elif isinstance(m, P.StatsRequest):
                await s.ws.send(json.dumps({"type": "stats", **self.stats(), "session": {"id": s.id, **s.c}}))
            elif isinstance(m, P.Bye):
                await s.ws.close(1000, "bye")
                return
            elif isinstance(m, P.Hello):
                await s.ws.send(P.error_message("bad-message", "hello: already received"))

    async def _render_loop(self, s: Session) -> None:
        cfg = self.cfg
        period = 1.0 / cfg.fps
        next_t = time.monotonic()
        pool = self.pool
        requeued = False
        try:
            while True:
                await s.pose_event.wait()
                if not requeued:  # a render lost with its worker is redone at once (no pacing)
                    now = time.monotonic()
                    if now < next_t:
                        await asyncio.sleep(next_t - now)
                    next_t = max(next_t + period, time.monotonic())
                requeued = False
                # wait for a free worker (first come, first served), and only then read the newest
                # pose: poses superseded while waiting are never rendered
                w = await pool.dispatcher.acquire()
                s.pose_event.clear()
                pose = s.pose
                try:
                    payload, cam, ms = await pool.render(w, pose.camera)
                except WorkerLost:  # the worker died mid-render: re-queue this client (newest pose)
                    self.c["renders_requeued"] += 1
                    requeued = True
                    s.pose_event.set()
                    continue
                except SpecwarpError as e:  # a pose the renderer refuses: tell the client, go on
                    pool.dispatcher.release(w)
                    self.c["render_errors"] += 1
                    await s.ws.send(P.error_message("bad-pose", f"render: {e}"))
                    continue
                except Exception as e:  # a renderer bug must not end the session silently
                    pool.dispatcher.release(w)
                    self.c["render_errors"] += 1
                    log.exception("render failed for session %d", s.id)
                    await s.ws.send(P.error_message("render-failed", f"render failed: {type(e).__name__}"))
                    continue
                except BaseException:  # cancelled (the client left): the worker goes back
                    pool.dispatcher.release(w)
                    raise
                pool.dispatcher.release(w)
                self.c["renders"] += 1
                s.c["frames_rendered"] += 1
                self.render_ms.append(ms)
                seq = s.next_seq
                s.next_seq += 1
                crc = zlib.crc32(payload)
                if cfg.inject_corrupt and (seq + 1) % cfg.inject_corrupt == 0:
                    payload = _corrupt(payload, seq)  # corrupted "in transit": the CRC is the original's
                    s.c["frames_corrupted"] += 1
                    self.c["frames_corrupted"] += 1
                s.put_frame(P.pack_frame(seq=seq, pose_seq=pose.seq, pose_t=pose.t, camera=cam, render_ms=ms,
                                         server_t=time.time(), payload=payload, crc=crc))
        finally:
            if s.up is not None:
                await s.up.close()

    async def _send_loop(self, s: Session) -> None:
        cfg = self.cfg

        async def send(msg: bytes) -> None:
            await s.ws.send(msg)
            s.c["frames_sent"] += 1
            s.c["bytes_sent"] += len(msg)
            self.c["frames_sent"] += 1
            self.c["bytes_sent"] += len(msg)

        line = DelayLine(cfg.network, send, stream=2 * s.id + 1, capacity=8).start() if cfg.network.active else None
        try:
            while True:
                msg = await s.frame.take()
                if line is not None:
                    before = line.stats.dropped_random + line.stats.dropped_overflow
                    line.put(msg)
                    d = line.stats.dropped_random + line.stats.dropped_overflow - before
                    s.c["frames_dropped_network"] += d
                    self.c["frames_dropped_network"] += d
                else:
                    await send(msg)
        finally:
            if line is not None:
                await line.close()

    # ------------------------------------------------------------------ stats
    def stats(self) -> dict:
        ms = sorted(self.render_ms)
        return {
            "uptime_s": time.monotonic() - self.started,
            "clients": len(self.sessions),
            **self.c,
            "frames_superseded": self.c["frames_superseded"] + sum(x.c["frames_superseded"] for x in self.sessions.values()),
            "render_ms_median": ms[len(ms) // 2] if ms else None,
            **self.pool.stats(),
            "rss_bytes": rss_bytes(),
            "rss_start_bytes": self.rss_start,
            "network": self.cfg.network.describe() if self.cfg.network.active else None,
            "sessions": [{"id": x.id, "age_s": time.monotonic() - x.connected_at, **x.c}
                         for x in list(self.sessions.values())[: self.cfg.max_clients]],
        }


def _corrupt(payload: bytes, seq: int) -> bytes:
    """Fault injection: flip bytes in the payload (deterministic in ``seq``)."""
    b = bytearray(payload)
    if not b:
        return bytes(b)
    for k in range(16):
        i = (len(b) // 3 + k * 7919 + seq * 104729) % len(b)
        b[i] ^= 0xA5
    return bytes(b)


async def run_server(cfg: ServerConfig, *, ready=None, stop: asyncio.Event | None = None,
                     stats_path: str | None = None, duration: float | None = None) -> dict:
    """Run until ``stop`` is set / ``duration`` passes / cancelled; returns the final stats."""
    srv = StreamServer(cfg)
    try:
        await srv.start()
    except BaseException:
        await srv.pool.stop()  # e.g. a Ray worker that cannot load the scene: leave Ray cleanly
        raise
    try:
        if ready is not None:
            ready(srv)
        stop = stop or asyncio.Event()
        try:
            await asyncio.wait_for(stop.wait(), duration)
        except asyncio.TimeoutError:
            pass
    finally:
        st = srv.stats()
        await srv.stop()
        if stats_path:
            with atomic_open(stats_path, "w", "stats") as f:
                json.dump(st, f, indent=2)
    return st
