"""``specwarp view``: the warp in the browser, through viser (docs/viewer.md).

Processes and threads:

* a ``specwarp serve`` **subprocess** (scenes only; not for a TREE.exr): the real streaming server
  on a loopback port with a random token, rendering at ``--server-fps`` with its network emulation
  delaying both directions by ``--latency``. It runs in its own process so that its renders never
  hold up the warps (and Dr.Jit is entered by one thread per process);
* per browser tab, the streaming client's **network side** (:class:`specwarp.streaming.client.NetworkSide`:
  a WebSocket session to that server sending the tab's newest pose, decoding trees into a
  newest-tree slot);
* viser's **web server** thread(s): the page, the browser camera, the controls;
* one **engine** thread that owns every Dr.Jit call of this process: it prepares each new tree,
  warps the newest tree to each tab's newest pose as soon as the pose arrives, renders the ground
  truth on request, and hands the image to viser as the tab's background.

Bounded per tab: one pose (newest wins), one tree waiting in the network side's slot plus the one
in use, one background image in viser's send buffer (a newer one replaces an unsent one: viser's
message buffer keeps one message per redundancy key). Closing the tab stops its network side and
drops its state.
"""
from __future__ import annotations

import json
import logging
import math
import os
import secrets
import subprocess
import sys
import threading
import time
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from ..camera import Camera
from ..color import to_srgb8_fast  # noqa: F401 (the one 8-bit path; its old home was here)
from ..errors import SpecwarpError
from ..netaddr import is_loopback
from . import poses as PO

log = logging.getLogger("specwarp.viewer")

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


def crop_tree(tree, width: int, height: int):
    """The centred ``width``×``height`` window of a guard-band tree, as the tree the server renders
    without a guard band (same pose and focal length, pixel centres kept: nothing is resampled)."""
    from ..raytree import Node, RayTree

    H, W = tree.shape
    x0, y0 = (W - width) // 2, (H - height) // 2
    c = tree.camera
    cx, cy = c.principal_point
    fov = math.degrees(2.0 * math.atan(0.5 * height / c.focal_px))
    cam = Camera(width, height, fov, c.world_to_cam, c.near, c.far, (cx - x0, cy - y0))
    sl = (slice(y0, y0 + height), slice(x0, x0 + width))
    nodes = {p: Node(np.ascontiguousarray(n.rgb[sl]), np.ascontiguousarray(n.z[sl]), np.ascontiguousarray(n.valid[sl]))
             for p, n in tree.nodes.items()}
    material = {p: np.ascontiguousarray(m[sl]) for p, m in tree.material.items()}
    return RayTree(camera=cam, nodes=nodes, material=material, materials=tree.materials, meta=dict(tree.meta))


# --------------------------------------------------------------------------- the server subprocess
class ServerProcess:
    """``specwarp serve`` on a loopback port with a random token; ``welcome`` is its first welcome."""

    def __init__(self, cfg: ViewerConfig):
        self.cfg = cfg
        self.token = secrets.token_urlsafe(24)
        self.proc: subprocess.Popen | None = None
        self.url: str | None = None
        self.welcome: dict | None = None
        self._stderr_tail: deque[str] = deque(maxlen=20)

    def start(self) -> "ServerProcess":
        cfg = self.cfg
        cmd = [sys.executable, "-m", "specwarp", "serve", cfg.source, "--host", "127.0.0.1", "--port", "0",
               "--token", self.token, "--fps", f"{cfg.server_fps:g}", "--width", str(cfg.width),
               "--height", str(cfg.height), "--depth", str(cfg.depth), "--max-clients", str(cfg.max_clients),
               "--idle-timeout", "3600", "--quiet"]
        if cfg.latency > 0:
            cmd += ["--simulate-network", f"latency={cfg.latency * 1e3:g}ms"]
        if cfg.guard_band is not None:
            cmd += ["--guard-band", f"{cfg.guard_band:g}"]
        if cfg.backend:
            cmd += ["--backend", cfg.backend]
        env = dict(os.environ)
        src = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
        env["PYTHONPATH"] = src + os.pathsep + env.get("PYTHONPATH", "")
        self.proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, stdin=subprocess.DEVNULL,
                                     text=True, env=env)
        threading.Thread(target=self._drain_stderr, name="specwarp-view-serve-stderr", daemon=True).start()
        deadline = time.monotonic() + cfg.server_timeout
        line = ""
        while time.monotonic() < deadline:
            line = self.proc.stdout.readline()
            if not line:
                break
            try:
                msg = json.loads(line)
            except ValueError:
                continue
            if isinstance(msg, dict) and "listening" in msg:
                self.url = msg["listening"]
                break
        if self.url is None:
            self.stop()
            tail = " | ".join(self._stderr_tail) or "no output"
            raise ViewerError(f"source: the server for {cfg.source!r} did not start: {tail}")
        threading.Thread(target=self._drain_stdout, name="specwarp-view-serve-stdout", daemon=True).start()
        self.welcome = self._probe()
        return self

    def _probe(self) -> dict:
        """One hello/welcome exchange: the scene's default camera and scale."""
        from websockets.sync.client import connect

        from ..streaming import protocol as P

        with connect(self.url, additional_headers={"Authorization": f"Bearer {self.token}"}, open_timeout=30,
                     proxy=None, compression=None) as ws:
            ws.send(P.hello_message("specwarp-view"))
            w = json.loads(ws.recv(timeout=30))
            ws.send(json.dumps({"type": "bye"}))
        if w.get("type") != "welcome":
            raise ViewerError(f"source: the server refused the viewer: {w.get('message')}")
        return w

    def _drain_stderr(self) -> None:
        for ln in self.proc.stderr:
            self._stderr_tail.append(ln.strip())

    def _drain_stdout(self) -> None:
        for _ in self.proc.stdout:
            pass

    def stop(self) -> None:
        p = self.proc
        if p is not None and p.poll() is None:
            p.terminate()
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(5)


# --------------------------------------------------------------------------- per tab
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
        self._engine = threading.Thread(target=self._engine_main, name="specwarp-view-engine", daemon=True)
        self._engine_ready = threading.Event()
        self._engine_error: BaseException | None = None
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
        self._engine.start()
        self._engine_ready.wait()
        if self._engine_error is not None:
            self.stop()
            raise self._engine_error
        self._start_web()
        return self

    def _start_web(self) -> None:
        import viser

        cfg = self.cfg
        gated = cfg.token is not None
        host = "127.0.0.1" if gated else cfg.host
        port = 0 if gated else cfg.port
        import contextlib
        import io

        with contextlib.redirect_stdout(io.StringIO()):  # viser prints its own (internal) URL in a box
            self.viser = server = viser.ViserServer(host=host, port=port, label="specwarp view", verbose=False)
        bound = server.get_port()
        if not gated and cfg.port not in (0, bound):  # viser moves on to the next port when one is taken
            server.stop()
            raise ViewerError(f"port: {cfg.port} is in use (pass another --port, or 0 for any free port)")
        server.gui.configure_theme(control_layout="floating", control_width="medium", dark_mode=True,
                                   show_logo=False, show_share_button=False)
        server.scene.set_up_direction("+y")
        cam = self.default_camera
        ic = server.initial_camera
        ic.fov = math.radians(cam.fov_y_deg)
        ic.near, ic.far = cam.near, cam.far
        ic.position = tuple(cam.eye)
        ic.look_at = tuple(PO.orbit_target(cam, self._orbit_distance()))
        ic.up = (0.0, 1.0, 0.0)
        server.on_client_connect(self._on_connect)
        server.on_client_disconnect(self._on_disconnect)
        if gated:
            from .gate import TokenGate

            self.gate = TokenGate(cfg.host, cfg.port, bound, cfg.token, max_connections=8 * cfg.max_clients).start()
            shown_host = cfg.host if cfg.host not in ("0.0.0.0", "::") else "127.0.0.1"
            self.url = f"http://{shown_host}:{self.gate.port}/?token={cfg.token}"
        else:
            self.url = f"http://{cfg.host}:{bound}/"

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
            import contextlib
            import io

            try:
                with contextlib.redirect_stdout(io.StringIO()):  # "(viser) Server stopped"
                    self.viser.stop()
            except Exception:  # noqa: BLE001
                pass
        if self.gate is not None:
            self.gate.stop()
        if self._engine.is_alive():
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
            from ..streaming.client import ClientConfig, NetworkSide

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
        gui = tab.client.gui
        tree_only = self.server_proc is None
        src = os.path.basename(self.cfg.source) if tree_only else self.scene_name
        gui.add_markdown(f"**specwarp** · `{src}` · {self.cfg.width}×{self.cfg.height}"
                         + (" · one ray tree" if tree_only else
                            f" · server {self.cfg.server_fps:g} fps, {1e3 * self.cfg.latency:g} ms each way"))
        g = tab.gui
        g["method"] = gui.add_dropdown("method", METHODS, initial_value=tab.method,
                                       hint="ours: per-node flows; naive: depth warp of the image; none: the tree as it is")
        g["solver"] = gui.add_dropdown("solver", SOLVERS, initial_value=tab.solver,
                                       hint="specular solver: gn (Gauss-Newton) or gd (the paper's gradient descent)")
        views = VIEWS if self.scene_name and self._gt_available() else VIEWS[:1]
        if self.guard_band > 0:
            g["guard"] = gui.add_checkbox("guard band", initial_value=True,
                                          hint=f"the server renders {100 * self.guard_band:g} % more on each side; "
                                               "off: warp only the displayed window of each tree")
        g["view"] = gui.add_dropdown("show", views, initial_value="warp",
                                     hint="ground truth: the renderer's image of this pose (rendered on request); "
                                          "error map: FLIP of the warp against it")
        g["readout"] = gui.add_markdown("waiting for the first ray tree …")

        def changed(_e, tab=tab) -> None:
            tab.method = g["method"].value
            tab.solver = g["solver"].value
            tab.view = g["view"].value
            tab.guard = bool(g["guard"].value) if "guard" in g else True
            tab.settings_version += 1
            self._wake.set()

        for k in ("method", "solver", "view", "guard"):
            if k in g:
                g[k].on_update(changed)

    def _gt_available(self) -> bool:
        if self.server_proc is not None:
            return True
        from ..server.scenes import BUILTINS

        return self.scene_name in BUILTINS

    # ------------------------------------------------------------------ engine (the one Dr.Jit thread)
    def _engine_main(self) -> None:
        try:
            from .. import backend
            from ..client import Warper

            if self.cfg.backend:
                backend.init(self.cfg.backend)
            frozen = self.cfg.frozen if self.cfg.frozen is not None else True
            # dr.freeze replays, also for a stream's new trees: 320x180 pool, 6 trees x 2 warps on the
            # loaded VM, median 86 ms frozen vs 128 ms instrumented, no re-recording
            self.warper = Warper(self.cfg.width, self.cfg.height, frozen=frozen)  # display size
            # the server's trees carry its guard band: a warper at their size (guard band on), and the
            # display-size one above for their displayed window (off)
            ts = self.tree_size
            self.warper_tree = Warper(*ts, frozen=frozen) if ts and ts != (self.cfg.width, self.cfg.height) else self.warper
            self._scene = None
            if self._tree is not None:
                self._tree_prepared = self.warper.prepare(self._tree)
                # compile the warp kernels now, not on the first browser pose
                self.warper.warp(self._tree_prepared, self._tree.camera, method=self.cfg.method, solver=self.cfg.solver)
        except BaseException as e:  # noqa: BLE001 - reported by start()
            self._engine_error = e
            self._engine_ready.set()
            return
        self._engine_ready.set()
        while not self._stop.is_set():
            self._wake.wait(0.1)
            self._wake.clear()
            with self._lock:
                tabs = list(self.tabs.values())
            for tab in tabs:
                if tab.closed or self._stop.is_set():
                    continue
                try:
                    self._service(tab)
                except Exception as e:  # noqa: BLE001 - one tab's failure must not end the viewer
                    self.stats["errors"] += 1
                    log.exception("tab %d", tab.id)
                    tab.note = f"error: {type(e).__name__}: {e}"
                    self._readout(tab, force=True)

    def _service(self, tab: Tab) -> None:
        # a new tree? (scene mode: the newest decoded one from the server)
        if tab.net is not None:
            rec = tab.net.trees.take()
            if rec is not None:
                tab.tree = rec.tree
                tab.prepared = self.warper_tree.prepare(rec.tree)
                tab.prepared_crop = None
                tab.tree_pose_t = rec.pose_t
                tab.tree_version += 1
                self.stats["trees_prepared"] += 1
        elif tab.prepared is None:
            tab.prepared = self._tree_prepared
            tab.tree_pose_t = None
            tab.tree_version += 1
        pose = tab.pose
        if pose is None or tab.prepared is None:
            self._readout(tab)
            return
        fresh = (tab.pose_version != tab.shown_version or tab.settings_version != tab.shown_settings
                 or (tab.tree_version != tab.shown_tree and tab.view != "ground truth"))
        if not fresh:
            self._readout(tab)
            return
        version, settings, tree_v = tab.pose_version, tab.settings_version, tab.tree_version
        cam, size, t_in = pose
        view = tab.view
        img, res = None, None
        if view != "ground truth":
            t = time.perf_counter()
            res = self._warp(tab, cam)
            if not res.first_call:  # the first warp compiles the kernels
                tab.warp_ms.append((time.perf_counter() - t) * 1e3)
                self._done_warp_ms.append(tab.warp_ms[-1])
            img = res.image
            spec = [v for p, v in res.converged.items() if p != "D"]
            tab.converged = 100.0 * float(np.mean(spec)) if spec and tab.method == "ours" else None
        if view != "warp":
            gt = self._ground_truth(tab, cam, version)
            if gt is None:
                tab.note = "ground truth: no scene known for this tree"
            elif view == "ground truth":
                img = gt
            else:
                img = self._error_image(gt, img)
        if img is None:
            return
        out = to_srgb8_fast(img) if img.dtype != np.uint8 else img
        out = PO.letterbox(out, size)
        if tab.closed:
            return
        tab.client.scene.set_background_image(out, format="jpeg", jpeg_quality=self.cfg.jpeg_quality)
        t_sent = self.now()
        if version != tab.shown_version:  # a frame that answers a new browser pose (not a new tree)
            tab.pose_to_send_ms.append((t_sent - t_in) * 1e3)
            self._done_p2s_ms.append(tab.pose_to_send_ms[-1])
            if not tab.shown_t or t_in - tab.shown_t[-1] > 0.5:  # the first pose after a pause: no queue
                self._done_idle_p2s_ms.append(tab.pose_to_send_ms[-1])
        tab.shown_t.append(t_sent)
        tab.frames += 1
        self.stats["frames"] += 1
        tab.shown_version, tab.shown_settings, tab.shown_tree = version, settings, tree_v
        # the motion this warp covered: from the tree's pose (sampled by the network side) to now
        tab.tree_age_ms = None if tab.tree_pose_t is None else (t_sent - tab.tree_pose_t) * 1e3
        self._readout(tab)

    def _warp(self, tab: Tab, cam: Camera):
        """Warp the tab's tree to the displayed camera ``cam``: with the guard band, to the
        overscanned camera of ``cam`` (the tree's size) and crop ``cam``'s window; without it, the
        tree's displayed window as a tree of its own (what the server renders with no guard band)."""
        from .. import guardband as G

        kw = dict(method=tab.method, solver=tab.solver)
        if self.warper_tree is self.warper:
            return self.warper.warp(tab.prepared, cam, **kw)
        if not tab.guard:
            if tab.prepared_crop is None:
                tab.prepared_crop = self.warper.prepare(crop_tree(tab.tree, self.cfg.width, self.cfg.height))
            return self.warper.warp(tab.prepared_crop, cam, **kw)
        mx, my = G.margins(cam.width, cam.height, self.guard_band)
        res = self.warper_tree.warp(tab.prepared, G.overscan(cam, self.guard_band), **kw)
        res.image = G.crop(res.image, mx, my, cam.width, cam.height)
        return res

    def _ground_truth(self, tab: Tab, cam: Camera, version: int):
        if tab.gt is not None and tab.gt[0] == version:
            return tab.gt[1]
        if not self.scene_name or not self._gt_available():
            return None
        from ..server import load_scene, render_composite

        if self._scene is None:
            self._scene = load_scene(self.scene_name if self.server_proc is None else self.cfg.source)
        t = time.perf_counter()
        gt = np.asarray(render_composite(self._scene, cam, depth=self.cfg.depth), np.float32)
        tab.note = f"ground truth rendered in {(time.perf_counter() - t) * 1e3:.0f} ms"
        tab.gt = (version, gt)
        self.stats["ground_truths"] += 1
        return gt

    @staticmethod
    def _error_image(gt: np.ndarray, img: np.ndarray) -> np.ndarray:
        from matplotlib import colormaps

        from ..metrics import flip_map

        err = flip_map(gt, img)
        return (colormaps["magma"](np.clip(err, 0, 1))[..., :3] * 255 + 0.5).astype(np.uint8)

    def _readout(self, tab: Tab, force: bool = False) -> None:
        now = self.now()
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
