"""``specwarp view``: the warp in the browser, through viser (docs/viewer.md).

Processes and threads:

* a ``specwarp serve`` **subprocess** (:mod:`.serverproc`; scenes only, not for a TREE.exr): the
  real streaming server on a loopback port with a random token, rendering at ``--server-fps`` with
  its network emulation delaying both directions by ``--latency``. It runs in its own process so
  that its renders never hold up the warps (and Dr.Jit is entered by one thread per process);
* per browser tab (:mod:`.tab`), the streaming client's **network side**
  (:class:`specwarp.streaming.netside.NetworkSide`: a WebSocket session to that server sending the
  tab's newest pose, decoding trees into a newest-tree slot);
* viser's **web server** thread(s) (:mod:`.web`): the page, the browser camera, the controls;
* one **engine** thread (:mod:`.engine`) that owns every Dr.Jit call of this process: it prepares
  each new tree, warps the newest tree to each tab's newest pose as soon as the pose arrives,
  renders the ground truth on request, and hands the image to viser as the tab's background.

Bounded per tab: one pose (newest wins), one tree waiting in the network side's slot plus the one
in use, one background image in viser's send buffer (a newer one replaces an unsent one: viser's
message buffer keeps one message per redundancy key). Closing the tab stops its network side and
drops its state. This module: :class:`Viewer` (start, stop, the tabs coming and going) and
:func:`run_viewer`; settings in :mod:`.config`.
"""
from __future__ import annotations

import logging
import os
import threading
import time
from collections import deque

import numpy as np

from ..camera import Camera
from ..errors import SpecwarpError
from . import poses as PO
from .config import VIEWS, ViewerConfig, ViewerError  # noqa: F401 - the viewer's public names
from ..color import to_srgb8_fast  # noqa: F401 (the one 8-bit path; its old home was here)
from .engine import Engine, crop_tree  # noqa: F401
from .serverproc import ServerProcess
from .tab import Tab
from .web import build_panel, start_web, stop_web

log = logging.getLogger("specwarp.viewer")


class Viewer:
    """``Viewer(cfg).start()`` then ``wait()``; ``stop()`` ends everything it started."""

    def __init__(self, cfg: ViewerConfig):
        cfg.validate()
        self.cfg = cfg
        self.t0 = time.monotonic()
        self.tabs: dict[int, Tab] = {}
        self._lock = threading.Lock()
        self._wake = threading.Event()
        self._stop = threading.Event()
        self.server_proc: ServerProcess | None = None
        self.gate = None
        self.viser = None
        self.url: str | None = None
        self.default_camera: Camera | None = None
        self.scene_name: str | None = None
        self.scale = 1.0
        self.guard_band = 0.0  # of the trees received (scene mode: the server's)
        self.tree_size: tuple[int, int] | None = None
        self._tree = None  # TREE.exr mode: the one RayTree
        self._engine = Engine(self)
        self._done_warp_ms: deque = deque(maxlen=10000)  # every tab's, for the final stats
        self._done_p2s_ms: deque = deque(maxlen=10000)
        self._done_idle_p2s_ms: deque = deque(maxlen=10000)
        self.stats = dict(tabs_opened=0, tabs_closed=0, frames=0, trees_prepared=0, ground_truths=0, errors=0)

    def now(self) -> float:
        return time.monotonic() - self.t0

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> "Viewer":
        cfg = self.cfg
        if cfg.tree_mode:
            from ..raytree import RayTree

            self._tree = RayTree.load(cfg.source)
            h, w = self._tree.shape
            cfg.width, cfg.height = w, h  # everything comes from the one tree, at its size
            self.default_camera = self._tree.camera
            self.scene_name = self._tree.meta.get("scene")
            d = self._tree.nodes["D"]
            z = d.z[d.valid & np.isfinite(d.z)]
            self.scale = float(np.median(z)) if z.size else 5.0
        else:
            self.server_proc = ServerProcess(cfg).start()
            w = self.server_proc.welcome
            self.default_camera = Camera.from_dict(w["camera"], source="welcome.camera")
            self.scene_name = str(w.get("scene") or cfg.source)
            self.scale = float(w.get("scale") or 5.0)
            self.guard_band = float(w.get("guard_band") or 0.0)
            self.tree_size = tuple(int(v) for v in (w.get("tree_size") or (cfg.width, cfg.height)))
        error = self._engine.start()
        if error is not None:
            self.stop()
            raise error
        self._start_web()
        return self

    def _start_web(self) -> None:
        self.viser, self.gate, self.url = start_web(self.cfg, self.default_camera, self._orbit_distance(),
                                                    self._on_connect, self._on_disconnect)

    def _orbit_distance(self) -> float:
        """How far in front of the initial camera the browser orbits: the scene's typical
        camera-to-subject distance (a tree: its median root depth)."""
        return float(max(0.5, self.scale))

    def wait(self, duration: float | None = None) -> None:
        self._stop.wait(duration)

    def stop(self) -> None:
        self._stop.set()
        self._wake.set()
        with self._lock:
            tabs = list(self.tabs.values())
            self.tabs.clear()
        for t in tabs:
            self._close_tab(t)
        if self.viser is not None:
            stop_web(self.viser)
        if self.gate is not None:
            self.gate.stop()
        self._engine.join(timeout=30)
        if self.server_proc is not None:
            self.server_proc.stop()

    # ------------------------------------------------------------------ tabs
    def _on_connect(self, client) -> None:
        cfg = self.cfg
        with self._lock:
            full = len(self.tabs) >= cfg.max_clients
        if full:
            client.gui.add_markdown(f"**The viewer is full** ({cfg.max_clients} tabs); close another tab and reload.")
            return
        tab = Tab(id=client.client_id, client=client, method=cfg.method, solver=cfg.solver)
        self._build_gui(tab)
        if self.server_proc is not None:
            from ..streaming.client_config import ClientConfig
            from ..streaming.netside import NetworkSide

            ncfg = ClientConfig(url=self.server_proc.url, token=self.server_proc.token, display_fps=60.0,
                                pose_rate=max(2.0 * cfg.server_fps, 10.0), connect_timeout=30.0)
            net = NetworkSide(ncfg, self.t0)
            default = self.default_camera

            def source(_t, tab=tab, default=default):
                p = tab.pose
                return p[0] if p is not None else default

            net.source = source
            tab.net = net
            net.start()

        @client.camera.on_update
        def _(camera, tab=tab) -> None:
            self._on_camera(tab, camera)

        with self._lock:
            self.tabs[tab.id] = tab
        self.stats["tabs_opened"] += 1
        try:  # the camera of the first message (viser registers a client on its first camera message)
            self._on_camera(tab, client.camera)
        except AssertionError:
            pass

    def _on_disconnect(self, client) -> None:
        with self._lock:
            tab = self.tabs.pop(client.client_id, None)
        if tab is not None:
            self.stats["tabs_closed"] += 1
            threading.Thread(target=self._close_tab, args=(tab,), name="specwarp-view-close", daemon=True).start()

    def _close_tab(self, tab: Tab) -> None:
        tab.closed = True
        net, tab.net = tab.net, None
        tab.prepared = None
        tab.gt = None
        if net is not None:
            net.stop()
        self._wake.set()

    def _on_camera(self, tab: Tab, camera) -> None:
        t_in = self.now()
        cfg = self.cfg
        try:
            cam, size = PO.warp_camera(camera.wxyz, camera.position, camera.fov, camera.aspect, cfg.width, cfg.height,
                                       near=self.default_camera.near, far=self.default_camera.far)
        except (ValueError, SpecwarpError, ZeroDivisionError) as e:
            log.info("tab %d: camera ignored: %s", tab.id, e)
            return
        with self._lock:  # viser runs camera callbacks on a thread pool: one update at a time
            tab.pose = (cam, size, t_in)
            tab.pose_version += 1
        self._wake.set()

    def _build_gui(self, tab: Tab) -> None:
        cfg = self.cfg
        tree_only = self.server_proc is None
        src = os.path.basename(cfg.source) if tree_only else self.scene_name
        title = (f"**specwarp** · `{src}` · {cfg.width}×{cfg.height}"
                 + (" · one ray tree" if tree_only else
                    f" · server {cfg.server_fps:g} fps, {1e3 * cfg.latency:g} ms each way"))
        views = VIEWS if self.scene_name and self.gt_available() else VIEWS[:1]
        build_panel(tab, cfg, title=title, views=views, guard_band=self.guard_band, on_change=self._wake.set)

    def gt_available(self) -> bool:
        if self.server_proc is not None:
            return True
        from ..server.scenes import BUILTINS

        return self.scene_name in BUILTINS


def run_viewer(cfg: ViewerConfig, *, duration: float | None = None, ready=None) -> dict:
    """Start the viewer, call ``ready(viewer)``, run until ``duration`` / SIGINT / SIGTERM; stats."""
    import signal
    import warnings

    # an image queued for a tab that closed a moment ago is dropped; viser warns about it
    warnings.filterwarnings("ignore", message="Queued a .* on a closed connection")

    v = Viewer(cfg)
    stop = threading.Event()
    old = {}
    for sig in (signal.SIGINT, signal.SIGTERM):
        try:
            old[sig] = signal.signal(sig, lambda *_: stop.set())
        except ValueError:  # not the main thread
            pass
    try:
        v.start()
        if ready is not None:
            ready(v)
        stop.wait(duration)
    finally:
        v.stop()
        for sig, h in old.items():
            signal.signal(sig, h)
    st = dict(v.stats)
    for k, xs in (("warp_ms_median", v._done_warp_ms), ("pose_to_sent_ms_median", v._done_p2s_ms),
                  ("idle_pose_to_sent_ms_median", v._done_idle_p2s_ms)):
        st[k] = float(np.median(xs)) if xs else None
    return st
