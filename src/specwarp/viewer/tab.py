"""One browser tab of ``specwarp view``: its state (:class:`Tab`) and its readout line."""
from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

import numpy as np


@dataclass
class Tab:
    """One browser tab's state (everything here is dropped when the tab closes)."""

    id: int
    client: object  # viser ClientHandle
    method: str
    solver: str
    view: str = "warp"
    # the newest browser pose: (warp camera, padded size, time it arrived) and its version
    pose: tuple | None = None
    pose_version: int = 0
    shown_version: int = -1
    settings_version: int = 0
    shown_settings: int = -1
    net: object = None  # NetworkSide
    prepared: object = None  # Prepared tree in use
    tree: object = None  # the RayTree in use (scene mode), for the guard band's off switch
    prepared_crop: object = None  # its displayed window without the guard band (prepared on request)
    guard: bool = True
    tree_pose_t: float | None = None  # its pose time (viewer clock)
    tree_version: int = 0
    shown_tree: int = -1
    gt: tuple | None = None  # (pose_version, linear image) of the last ground truth
    gui: dict = field(default_factory=dict)
    warp_ms: deque = field(default_factory=lambda: deque(maxlen=30))
    pose_to_send_ms: deque = field(default_factory=lambda: deque(maxlen=30))
    shown_t: deque = field(default_factory=lambda: deque(maxlen=60))
    converged: float | None = None
    tree_age_ms: float | None = None
    frames: int = 0
    readout_t: float = 0.0
    note: str = ""
    closed: bool = False


def update_readout(tab: Tab, now: float, force: bool = False) -> None:
    """Refresh the tab's readout (at most every 0.25 s unless ``force``); ``now`` on the viewer clock."""
    if not force and now - tab.readout_t < 0.25:
        return
    tab.readout_t = now
    f = lambda v, nd=1: "–" if v is None else f"{v:.{nd}f}"  # noqa: E731
    shown = list(tab.shown_t)
    fps = (len(shown) - 1) / (shown[-1] - shown[0]) if len(shown) >= 2 and shown[-1] > shown[0] else None
    if shown and now - shown[-1] > 1.0:
        fps = 0.0
    warp = float(np.median(tab.warp_ms)) if tab.warp_ms else None
    p2s = float(np.median(tab.pose_to_send_ms)) if tab.pose_to_send_ms else None
    age = tab.tree_age_ms
    if tab.net is not None and tab.tree_pose_t is None:
        age_s = "waiting for the first ray tree"
    elif tab.tree_pose_t is None:
        age_s = "one tree (no server)"
    else:
        age_s = f"{f(age, 0)} ms"
    lines = [
        f"warp **{f(warp)} ms** · pose→sent {f(p2s)} ms",
        f"tree age **{age_s}**",
        f"display **{f(fps)} fps** · frames {tab.frames}",
        f"specular converged **{f(tab.converged)} %**",
    ]
    if tab.note:
        lines.append(tab.note)
    text = "  \n".join(lines)
    g = tab.gui.get("readout")
    if g is not None and getattr(g, "content", None) != text:
        g.content = text
