"""Remote rendering (paper §1, §3.1): a WebSocket server streaming ray trees rendered at each
client's newest pose, and a client warping the newest tree to its current pose at display rate.

* :mod:`.protocol` — message schema (version 1), frame envelope, validation.
* :mod:`.server` — :class:`StreamServer` / ``specwarp serve`` (settings: :mod:`.server_config`; one
  connection: :mod:`.session`; render workers: :mod:`.pool`, :mod:`.render`).
* :mod:`.client` — :func:`run_client` / ``specwarp client`` (settings: :mod:`.client_config`; network
  thread: :mod:`.netside`; ``--record`` / ``--window``: :mod:`.recorder`).
* :mod:`.netsim` — reproducible latency / jitter / loss (in process); :mod:`.proxy` — ``specwarp netem-proxy``.
* :mod:`.simulate` — the pipeline on a simulated clock (``specwarp simulate``); pose sources are
  :mod:`specwarp.poses`.

Protocol, CLI and measurements: ``docs/streaming.md``.
"""
from __future__ import annotations

from .netsim import NetworkConditions
from .protocol import VERSION, ProtocolError

__all__ = ["NetworkConditions", "ProtocolError", "VERSION"]
