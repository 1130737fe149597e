"""The settings of ``specwarp view`` (:class:`ViewerConfig`) and its error (:class:`ViewerError`)."""
from __future__ import annotations

import math
import os
from dataclasses import dataclass

from ..errors import SpecwarpError
from ..netaddr import is_loopback

METHODS = ("ours", "naive", "diffuse", "none")
SOLVERS = ("gn", "gd")
VIEWS = ("warp", "ground truth", "error map")


class ViewerError(SpecwarpError, ValueError):
    """The viewer cannot start with these settings; the message names the option."""


@dataclass
class ViewerConfig:
    source: str  # built-in scene name, Mitsuba XML file, or a ray tree (.exr)
    host: str = "127.0.0.1"
    port: int = 8080
    width: int = 640
    height: int = 360
    latency: float = 0.1  # s, one way, each direction (as `simulate --latency`)
    server_fps: float = 5.0
    token: str | None = None
    depth: int = 1
    method: str = "ours"
    solver: str = "gn"
    jpeg_quality: int = 90
    max_clients: int = 8
    open_browser: bool = True
    backend: str | None = None
    guard_band: float | None = None  # overscan of the server's trees; None: the server's default
    frozen: bool | None = None  # None: dr.freeze replays (Warper's default)
    server_timeout: float = 180.0  # s to wait for the server's warm-up render

    @property
    def tree_mode(self) -> bool:
        return self.source.lower().endswith(".exr")

    def validate(self) -> None:
        if not is_loopback(self.host) and not self.token:
            raise ViewerError(f"host: binding to {self.host!r} (beyond loopback) requires --token; "
                              "use the default 127.0.0.1 for local use")
        if self.token is not None and len(self.token) < 8:
            raise ViewerError("token: expected at least 8 characters")
        if isinstance(self.port, bool) or not 0 <= int(self.port) <= 65535:
            raise ViewerError(f"port: expected 0..65535, got {self.port}")
        for name in ("width", "height"):
            v = getattr(self, name)
            if isinstance(v, bool) or not 16 <= int(v) <= 4096:
                raise ViewerError(f"{name}: expected an integer in [16, 4096], got {v}")
        if not (math.isfinite(self.latency) and 0 <= self.latency <= 10):
            raise ViewerError(f"latency: expected 0..10 s, got {self.latency}")
        if not (math.isfinite(self.server_fps) and 0 < self.server_fps <= 120):
            raise ViewerError(f"server-fps: expected a value in (0, 120], got {self.server_fps}")
        if not 1 <= self.depth <= 4:
            raise ViewerError(f"depth: expected 1..4, got {self.depth}")
        if self.method not in METHODS:
            raise ViewerError(f"method: expected one of {', '.join(METHODS)}, got {self.method!r}")
        if self.solver not in SOLVERS:
            raise ViewerError(f"solver: expected one of {', '.join(SOLVERS)}, got {self.solver!r}")
        if not 1 <= self.max_clients <= 64:
            raise ViewerError(f"max-clients: expected 1..64, got {self.max_clients}")
        if self.guard_band is not None:
            from ..guardband import check_fraction

            check_fraction(self.guard_band, "guard-band")
        if self.tree_mode and not os.path.isfile(self.source):
            raise ViewerError(f"source: no such ray-tree file: {self.source}")
