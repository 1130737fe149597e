"""The settings of ``specwarp serve`` (:class:`ServerConfig`), its error, and the size of the trees it sends."""
from __future__ import annotations

import socket
from dataclasses import dataclass, field

from ..errors import SpecwarpError
from ..guardband import DEFAULT_GUARD_BAND, MAX_GUARD_BAND, margins
from ..netaddr import is_loopback
from .netsim import NetworkConditions


class ServerConfigError(SpecwarpError, ValueError):
    """The server cannot start with these settings (e.g. a public bind without a token)."""


def tree_size(width: int, height: int, guard_band: float) -> tuple[int, int]:
    """The size of the frames a stream sends: the displayed size plus the guard band on each side."""
    mx, my = margins(width, height, guard_band)
    return width + 2 * mx, height + 2 * my


def check_port_free(host: str, port: int, field: str = "port") -> None:
    """Refuse, before any work, a TCP port another process listens on (``ServerConfigError``)."""
    if not port:
        return
    try:
        infos = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)
    except socket.gaierror as e:
        raise ServerConfigError(f"host: cannot resolve {host!r} ({e.strerror})") from None
    fam, typ, proto, _, addr = infos[0]
    with socket.socket(fam, typ, proto) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # as asyncio's server does
        try:
            s.bind(addr)
        except OSError as e:
            raise ServerConfigError(f"{field}: cannot listen on {host}:{port} ({e.strerror}); another server "
                                    "may be using it: pick another port, or 0 for any free one") from None


@dataclass
class ServerConfig:
    scene: str = "showcase"
    host: str = "127.0.0.1"
    port: int = 8765
    fps: float = 10.0
    width: int = 640
    height: int = 360
    depth: int = 1
    spp: int = 1
    token: str | None = None
    max_clients: int = 32
    open_timeout: float = 5.0  # s: WebSocket handshake, and hello after it
    ping_interval: float = 5.0
    ping_timeout: float = 10.0
    close_timeout: float = 2.0
    idle_timeout: float = 30.0  # s without any client message -> close 1000 "idle"
    max_errors: int = 20  # malformed messages tolerated per connection before closing 1008
    network: NetworkConditions = field(default_factory=NetworkConditions)
    inject_corrupt: int = 0  # fault injection: corrupt the payload of every Nth frame (0 = never)
    compress: str | None = "zstd"
    guard_band: float = DEFAULT_GUARD_BAND  # overscan margin of the trees (fraction per side; 0 = off)
    workers: int | None = None  # Ray render actors (None with ray=None: in-process, no Ray)
    ray: str | None = None  # an existing Ray cluster ("auto" or HOST:PORT); None: a local instance
    worker_threads: int = 1  # Dr.Jit threads per Ray render actor
    ship_scene: bool = False  # upload the scene file's folder to the Ray workers (runtime_env working_dir)

    @property
    def distributed(self) -> bool:
        return self.workers is not None or self.ray is not None

    def validate(self) -> None:
        if not is_loopback(self.host) and not self.token:
            raise ServerConfigError(
                f"host: binding to {self.host!r} (beyond loopback) requires --token; "
                "use the default 127.0.0.1 for local use"
            )
        if self.token is not None and len(self.token) < 8:
            raise ServerConfigError("token: expected at least 8 characters")
        if not 0 < self.fps <= 240:
            raise ServerConfigError(f"fps: expected a value in (0, 240], got {self.fps}")
        if not 0 <= self.port <= 65535:
            raise ServerConfigError(f"port: expected 0..65535, got {self.port}")
        if not 1 <= self.depth <= 4:
            raise ServerConfigError(f"depth: expected 1..4, got {self.depth}")
        if not (isinstance(self.guard_band, (int, float)) and 0.0 <= self.guard_band <= MAX_GUARD_BAND):
            raise ServerConfigError(f"guard_band: expected a number in [0, {MAX_GUARD_BAND}] (0 = off), got {self.guard_band!r}")
        if self.max_clients < 1:
            raise ServerConfigError(f"max_clients: expected >= 1, got {self.max_clients}")
        if self.workers is not None and not 1 <= self.workers <= 1024:
            raise ServerConfigError(f"workers: expected an integer in [1, 1024], got {self.workers}")
        if self.ray is not None and not str(self.ray).strip():
            raise ServerConfigError("ray: expected 'auto' or a cluster address HOST:PORT, got an empty string")
        if self.ship_scene and not self.distributed:
            raise ServerConfigError("ship-scene: only with --workers or --ray (it ships the scene to Ray workers)")
        if not 1 <= self.worker_threads <= 256:
            raise ServerConfigError(f"worker_threads: expected an integer in [1, 256], got {self.worker_threads}")
