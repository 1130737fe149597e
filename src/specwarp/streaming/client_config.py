"""The streaming client's settings (:class:`ClientConfig`) and its error (:class:`ClientError`)."""
from __future__ import annotations

from dataclasses import dataclass, field

from ..errors import SpecwarpError
from .netsim import NetworkConditions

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
