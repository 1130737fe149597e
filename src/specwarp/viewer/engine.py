"""The engine of ``specwarp view``: the one thread that makes every Dr.Jit call of the process.

It prepares each new tree of a tab (the newest decoded one of its network side, or the one TREE.exr),
warps the newest tree to the tab's newest pose as soon as the pose arrives, renders the ground truth
on request, and hands the image to viser as the tab's background (a newer one replaces an unsent one).
"""
from __future__ import annotations

import logging
import math
import threading
import time

import numpy as np

from ..camera import Camera
from ..color import to_srgb8_fast
from . import poses as PO
from .tab import Tab, update_readout

log = logging.getLogger("specwarp.viewer")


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


class Engine:
    """``Engine(viewer).start()`` (returns the setup's exception, if any) runs until ``viewer._stop``;
    it reads the viewer's tabs, settings and wake-up event and adds to its counters."""

    def __init__(self, viewer):
        self.v = viewer
        self.thread = threading.Thread(target=self._main, name="specwarp-view-engine", daemon=True)
        self._ready = threading.Event()
        self.error: BaseException | None = None
        self._scene = None  # loaded on the first ground truth
        self._tree_prepared = None  # TREE.exr mode: the one tree, prepared

    def start(self) -> BaseException | None:
        self.thread.start()
        self._ready.wait()
        return self.error

    def join(self, timeout: float) -> None:
        if self.thread.is_alive():
            self.thread.join(timeout=timeout)

    def _setup(self) -> None:
        from .. import backend
        from ..client import Warper

        cfg, v = self.v.cfg, self.v
        if cfg.backend:
            backend.init(cfg.backend)
        frozen = cfg.frozen if cfg.frozen is not None else True
        # dr.freeze replays, also for a stream's new trees: 320x180 pool, 6 trees x 2 warps on the
        # loaded VM, median 86 ms frozen vs 128 ms instrumented, no re-recording
        self.warper = Warper(cfg.width, cfg.height, frozen=frozen)  # display size
        # the server's trees carry its guard band: a warper at their size (guard band on), and the
        # display-size one above for their displayed window (off)
        ts = v.tree_size
        self.warper_tree = Warper(*ts, frozen=frozen) if ts and ts != (cfg.width, cfg.height) else self.warper
        if v._tree is not None:
            self._tree_prepared = self.warper.prepare(v._tree)
            # compile the warp kernels now, not on the first browser pose
            self.warper.warp(self._tree_prepared, v._tree.camera, method=cfg.method, solver=cfg.solver)

    def _main(self) -> None:
        v = self.v
        try:
            self._setup()
        except BaseException as e:  # noqa: BLE001 - reported by start()
            self.error = e
            self._ready.set()
            return
        self._ready.set()
        while not v._stop.is_set():
            v._wake.wait(0.1)
            v._wake.clear()
            with v._lock:
                tabs = list(v.tabs.values())
            for tab in tabs:
                if tab.closed or v._stop.is_set():
                    continue
                try:
                    self.service(tab)
                except Exception as e:  # noqa: BLE001 - one tab's failure must not end the viewer
                    v.stats["errors"] += 1
                    log.exception("tab %d", tab.id)
                    tab.note = f"error: {type(e).__name__}: {e}"
                    update_readout(tab, v.now(), force=True)

    # ------------------------------------------------------------------ one tab
    def service(self, tab: Tab) -> None:
        """Take the tab's new tree, if any; show a new image when its pose, settings or tree changed."""
        self._take_tree(tab)
        pose = tab.pose
        fresh = (pose is not None and tab.prepared is not None
                 and (tab.pose_version != tab.shown_version or tab.settings_version != tab.shown_settings
                      or (tab.tree_version != tab.shown_tree and tab.view != "ground truth")))
        if not fresh:
            update_readout(tab, self.v.now())
            return
        version, settings, tree_v = tab.pose_version, tab.settings_version, tab.tree_version
        cam, size, t_in = pose
        img = self._image(tab, cam, version)
        if img is not None:
            self._show(tab, img, size, t_in, (version, settings, tree_v))

    def _take_tree(self, tab: Tab) -> None:
        """A new tree? (scene mode: the newest decoded one from the server)"""
        if tab.net is not None:
            rec = tab.net.trees.take()
            if rec is not None:
                tab.tree = rec.tree
                tab.prepared = self.warper_tree.prepare(rec.tree)
                tab.prepared_crop = None
                tab.tree_pose_t = rec.pose_t
                tab.tree_version += 1
                self.v.stats["trees_prepared"] += 1
        elif tab.prepared is None:
            tab.prepared = self._tree_prepared
            tab.tree_pose_t = None
            tab.tree_version += 1

    def _image(self, tab: Tab, cam: Camera, version: int):
        """The image the tab shows at ``cam``: the warp, the ground truth or the error map (or None)."""
        view = tab.view
        img = None
        if view != "ground truth":
            t = time.perf_counter()
            res = self.warp(tab, cam)
            if not res.first_call:  # the first warp compiles the kernels
                tab.warp_ms.append((time.perf_counter() - t) * 1e3)
                self.v._done_warp_ms.append(tab.warp_ms[-1])
            img = res.image
            spec = [x for p, x in res.converged.items() if p != "D"]
            tab.converged = 100.0 * float(np.mean(spec)) if spec and tab.method == "ours" else None
        if view != "warp":
            gt = self.ground_truth(tab, cam, version)
            if gt is None:
                tab.note = "ground truth: no scene known for this tree"
            elif view == "ground truth":
                img = gt
            else:
                img = self.error_image(gt, img)
        return img

    def _show(self, tab: Tab, img: np.ndarray, size, t_in: float, versions: tuple) -> None:
        """Send ``img`` as the tab's background (letterboxed to ``size``) and count it."""
        v = self.v
        out = to_srgb8_fast(img) if img.dtype != np.uint8 else img
        out = PO.letterbox(out, size)
        if tab.closed:
            return
        tab.client.scene.set_background_image(out, format="jpeg", jpeg_quality=v.cfg.jpeg_quality)
        t_sent = v.now()
        if versions[0] != tab.shown_version:  # a frame that answers a new browser pose (not a new tree)
            tab.pose_to_send_ms.append((t_sent - t_in) * 1e3)
            v._done_p2s_ms.append(tab.pose_to_send_ms[-1])
            if not tab.shown_t or t_in - tab.shown_t[-1] > 0.5:  # the first pose after a pause: no queue
                v._done_idle_p2s_ms.append(tab.pose_to_send_ms[-1])
        tab.shown_t.append(t_sent)
        tab.frames += 1
        v.stats["frames"] += 1
        tab.shown_version, tab.shown_settings, tab.shown_tree = versions
        # the motion this warp covered: from the tree's pose (sampled by the network side) to now
        tab.tree_age_ms = None if tab.tree_pose_t is None else (t_sent - tab.tree_pose_t) * 1e3
        update_readout(tab, v.now())

    def warp(self, tab: Tab, cam: Camera):
        """Warp the tab's tree to the displayed camera ``cam``: with the guard band, to the
        overscanned camera of ``cam`` (the tree's size) and crop ``cam``'s window; without it, the
        tree's displayed window as a tree of its own (what the server renders with no guard band)."""
        from .. import guardband as G

        kw = dict(method=tab.method, solver=tab.solver)
        if self.warper_tree is self.warper:
            return self.warper.warp(tab.prepared, cam, **kw)
        if not tab.guard:
            if tab.prepared_crop is None:
                tab.prepared_crop = self.warper.prepare(crop_tree(tab.tree, self.v.cfg.width, self.v.cfg.height))
            return self.warper.warp(tab.prepared_crop, cam, **kw)
        mx, my = G.margins(cam.width, cam.height, self.v.guard_band)
        res = self.warper_tree.warp(tab.prepared, G.overscan(cam, self.v.guard_band), **kw)
        res.image = G.crop(res.image, mx, my, cam.width, cam.height)
        return res

    def ground_truth(self, tab: Tab, cam: Camera, version: int):
        if tab.gt is not None and tab.gt[0] == version:
            return tab.gt[1]
        v = self.v
        if not v.scene_name or not v.gt_available():
            return None
        from ..server import load_scene, render_composite

        if self._scene is None:
            self._scene = load_scene(v.scene_name if v.server_proc is None else v.cfg.source)
        t = time.perf_counter()
        gt = np.asarray(render_composite(self._scene, cam, depth=v.cfg.depth), np.float32)
        tab.note = f"ground truth rendered in {(time.perf_counter() - t) * 1e3:.0f} ms"
        tab.gt = (version, gt)
        v.stats["ground_truths"] += 1
        return gt

    @staticmethod
    def error_image(gt: np.ndarray, img: np.ndarray) -> np.ndarray:
        from matplotlib import colormaps

        from ..metrics import flip_map

        err = flip_map(gt, img)
        return (colormaps["magma"](np.clip(err, 0, 1))[..., :3] * 255 + 0.5).astype(np.uint8)
