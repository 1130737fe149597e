"""The ``specwarp serve`` subprocess behind ``specwarp view`` (scenes only; not for a TREE.exr).

It runs the real streaming server on a loopback port with a random token, rendering at
``--server-fps`` with its network emulation delaying both directions by ``--latency``, in its own
process so that its renders never hold up the warps (and Dr.Jit is entered by one thread per process).
"""
from __future__ import annotations

import json
import os
import secrets
import subprocess
import sys
import threading
import time
from collections import deque

from .config import ViewerConfig, ViewerError


def terminate(p: subprocess.Popen, wait_s: float = 10.0, kill_wait_s: float = 5.0) -> None:
    """SIGTERM ``p`` if it still runs; SIGKILL it if it has not exited ``wait_s`` seconds later."""
    if p.poll() is None:
        p.terminate()
        try:
            p.wait(wait_s)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait(kill_wait_s)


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
        env["SPECWARP_PARENT_PID"] = str(os.getpid())  # it stops by itself if this process is killed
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
        if self.proc is not None:
            terminate(self.proc)
