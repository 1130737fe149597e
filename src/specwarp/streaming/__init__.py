"""Remote rendering (paper §1, §3.1): a WebSocket server streaming ray trees rendered at each
client's newest pose, and a client warping the newest tree to its current pose at display rate.

* :mod:`.protocol` — message schema (version 1), frame envelope, validation.
* :mod:`.server` — :class:`StreamServer` / ``specwarp serve``.
* :mod:`.client` — :func:`run_client` / ``specwarp client``.
* :mod:`.netsim` — reproducible latency / jitter / loss (in process); :mod:`.proxy` — ``specwarp netem-proxy``.
* :mod:`.simulate` — the pipeline on a simulated clock (``specwarp simulate``).
* :mod:`.poses` — trajectories and generated head motion.

Protocol, CLI and measurements: ``docs/streaming.md``.
"""
from __future__ import annotations

from .netsim import NetworkConditions
from .protocol import VERSION, ProtocolError

__all__ = ["NetworkConditions", "ProtocolError", "VERSION"]
