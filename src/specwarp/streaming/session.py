"""One streaming-server connection's state (:class:`Session`): the newest pose, the newest frame."""
from __future__ import annotations

import asyncio
import time

from . import protocol as P
from .netsim import DelayLine
from .tasks import Newest


class Session:
    """One client connection's state; every buffer here holds at most one item."""

    def __init__(self, sid: int, ws):
        self.id = sid
        self.ws = ws
        self.pose: P.Pose | None = None  # the newest pose (the render queue of length one)
        self.pose_event = asyncio.Event()
        self.frame: Newest[bytes] = Newest()  # the newest encoded frame not yet sent
        self.next_seq = 0
        self.errors = 0
        self.c = dict(poses=0, poses_replaced=0, bad_messages=0, frames_rendered=0, frames_sent=0,
                      frames_superseded=0, frames_dropped_network=0, frames_corrupted=0, bytes_sent=0)
        self.connected_at = time.monotonic()
        self.up: DelayLine | None = None  # simulated uplink, if any

    def put_pose(self, pose: P.Pose) -> None:
        if self.pose is not None and self.pose_event.is_set():
            self.c["poses_replaced"] += 1
        if self.pose is None or pose.seq >= self.pose.seq:  # ignore stale (out-of-order) poses
            self.pose = pose
            self.pose_event.set()

    def put_frame(self, msg: bytes) -> None:
        if self.frame.put(msg):
            self.c["frames_superseded"] += 1
