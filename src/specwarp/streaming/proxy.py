"""``specwarp netem-proxy``: a loopback WebSocket relay that adds latency, jitter and loss.

For every client connection to ``--listen`` it opens one to ``--to`` and relays messages both ways,
each direction through its own :class:`~specwarp.streaming.netsim.DelayLine` (seeded per
connection). Loss applies to pose messages (client -> server) and frames (binary, server -> client);
control messages (hello, welcome, error, stats) are never dropped, as a lossy link under TCP would
only delay them. The ``Authorization`` header is passed through. Listens on loopback only.
"""
from __future__ import annotations

import asyncio
import itertools
import logging

from .netsim import DelayLine, NetworkConditions
from ..netaddr import is_loopback
from .server_config import ServerConfigError
from .tasks import cancel_all

log = logging.getLogger("specwarp.streaming.proxy")


def _droppable(msg) -> bool:
    if isinstance(msg, (bytes, bytearray)):
        return True
    return '"type": "pose"' in msg[:40] or '"type":"pose"' in msg[:40]


class Relay:
    def __init__(self, listen_host: str, listen_port: int, target: str, cond: NetworkConditions,
                 max_size: int = 256 << 20):
        if not is_loopback(listen_host):
            raise ServerConfigError(f"listen: the proxy binds to loopback only, got {listen_host!r}")
        self.host, self.port, self.target, self.cond, self.max_size = listen_host, listen_port, target, cond, max_size
        self._ids = itertools.count()
        self.c = dict(connections=0, up_messages=0, down_messages=0, up_dropped=0, down_dropped=0)

    async def start(self) -> "Relay":
        from websockets.asyncio.server import serve

        self._srv = await serve(self._handler, self.host, self.port, compression=None, max_size=self.max_size,
                                max_queue=8, write_limit=(256 * 1024, 64 * 1024), open_timeout=5,
                                ping_interval=5, ping_timeout=10, close_timeout=2)
        self.port = self._srv.sockets[0].getsockname()[1]
        return self

    async def stop(self) -> None:
        self._srv.close()
        await self._srv.wait_closed()

    async def _handler(self, down_ws) -> None:
        from websockets.asyncio.client import connect
        from websockets.exceptions import ConnectionClosed

        n = next(self._ids)
        self.c["connections"] += 1
        headers = {}
        auth = down_ws.request.headers.get("Authorization")
        if auth:
            headers["Authorization"] = auth
        path = down_ws.request.path
        try:
            up_ws = await connect(self.target.rstrip("/") + (path if path != "/" else ""), additional_headers=headers or None,
                                  proxy=None, compression=None, max_size=self.max_size, max_queue=8,
                                  open_timeout=5, ping_interval=5, ping_timeout=10, close_timeout=2)
        except Exception as e:
            log.info("relay %d: cannot reach %s: %s", n, self.target, e)
            await down_ws.close(1011, "upstream unreachable")
            return

        async def to_server(m):
            self.c["up_messages"] += 1
            await up_ws.send(m)

        async def to_client(m):
            self.c["down_messages"] += 1
            await down_ws.send(m)

        up = DelayLine(self.cond, to_server, stream=2 * n, capacity=64, droppable=_droppable).start()
        down = DelayLine(self.cond, to_client, stream=2 * n + 1, capacity=8, droppable=_droppable).start()

        async def pump(src, line):
            async for m in src:
                line.put(m)

        tasks = [asyncio.ensure_future(pump(down_ws, up)), asyncio.ensure_future(pump(up_ws, down))]
        try:
            await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
        except ConnectionClosed:
            pass
        finally:
            await cancel_all(tasks)
            self.c["up_dropped"] += up.stats.dropped_random + up.stats.dropped_overflow
            self.c["down_dropped"] += down.stats.dropped_random + down.stats.dropped_overflow
            await up.close()
            await down.close()
            await up_ws.close()
            await down_ws.close()
