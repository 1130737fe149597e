"""What the streaming client does with a displayed frame: ``--record`` (:class:`Recorder`), ``--window``
(:class:`Window`), and the log line of each (:class:`DisplayRecord`). Both take sRGB 8-bit images."""
from __future__ import annotations

import json
import os
import queue
import threading
from dataclasses import asdict, dataclass

import numpy as np

from ..atomic import atomic_path
from .client_config import ClientError


@dataclass
class DisplayRecord:
    """One displayed frame (a line of ``log.jsonl``). Times in seconds of the client clock."""

    i: int
    t_pose: float  # the pose time sampled for this tick
    t_shown: float  # when the warped image was ready
    latency_ms: float  # t_shown - t_pose: pose -> display latency
    warp_ms: float | None
    prepare_ms: float | None  # when a new tree was prepared at this tick
    tree_seq: int | None  # sequence number of the tree used
    tree_pose_t: float | None
    tree_age_ms: float | None  # t_pose - tree_pose_t: the motion the warp had to cover
    connected: bool
    camera: dict


class Recorder:
    """Writes displayed frames (PNG) and the log off the display loop; bounded queue (waits if full)."""

    def __init__(self, out: str):
        self.out = out
        os.makedirs(os.path.join(out, "frames"), exist_ok=True)
        self._log = open(os.path.join(out, "log.jsonl"), "w")
        self._q: queue.Queue = queue.Queue(maxsize=16)
        self._t = threading.Thread(target=self._run, name="specwarp-record", daemon=True)
        self._t.start()

    def put(self, rec: DisplayRecord, img8: np.ndarray | None) -> None:
        """Queue the log line and, when a frame was shown, its sRGB 8-bit image."""
        self._q.put((rec, img8))

    def _run(self) -> None:
        import imageio.v3 as iio

        while True:
            item = self._q.get()
            if item is None:
                break
            rec, img = item
            if img is not None:
                with atomic_path(os.path.join(self.out, "frames", f"{rec.i:06d}.png"), "frame") as tmp:
                    iio.imwrite(tmp, img)
            self._log.write(json.dumps(asdict(rec)) + "\n")

    def close(self) -> None:
        self._q.put(None)
        self._t.join()
        self._log.close()


class Window:
    """A Tk window showing the displayed frames, when a display exists."""

    def __init__(self, width: int, height: int):
        import tkinter as tk

        if not os.environ.get("DISPLAY") and not os.environ.get("WAYLAND_DISPLAY"):
            raise ClientError("no display ($DISPLAY is not set)")
        try:
            self.root = tk.Tk()
        except tk.TclError as e:
            raise ClientError(f"cannot open a window ({e})") from None
        self.root.title("specwarp client")
        self.tk = tk
        self.label = tk.Label(self.root)
        self.label.pack()
        self.closed = False
        self.root.protocol("WM_DELETE_WINDOW", self._close)

    def _close(self) -> None:
        self.closed = True

    def show(self, img8: np.ndarray) -> None:
        h, w, _ = img8.shape
        ppm = b"P6 %d %d 255\n" % (w, h) + img8.tobytes()
        self.photo = self.tk.PhotoImage(data=ppm, format="PPM")
        self.label.configure(image=self.photo)
        self.root.update()
