"""Helpers of the streaming tests: subprocess servers/clients on 127.0.0.1 with bounded time."""
from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time

from conftest import subprocess_env

W, H = 160, 90
SCENE = "pool"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Proc:
    """A ``python -m specwarp ...`` subprocess whose first stdout line is a JSON ``listening`` record."""

    def __init__(self, *args: str, wait_for: str | None = "listening", timeout: float = 90.0, log=None):
        self.args = args
        self.log = log
        self.p = subprocess.Popen([sys.executable, "-m", "specwarp", *args], stdout=subprocess.PIPE,
                                  stderr=log or subprocess.DEVNULL, text=True, env=subprocess_env())
        self.info = None
        if wait_for:
            deadline = time.monotonic() + timeout
            while time.monotonic() < deadline:
                line = self.p.stdout.readline()
                if not line:
                    if self.p.poll() is not None:
                        raise RuntimeError(f"{args[0]} exited with {self.p.returncode} before listening")
                    continue
                if wait_for in line:
                    self.info = json.loads(line)
                    break
            else:
                self.kill()
                raise TimeoutError(f"{args[0]} did not start within {timeout} s")

    @property
    def url(self) -> str:
        return self.info["listening"]

    def stop(self, timeout: float = 20.0) -> str:
        """SIGTERM, wait (bounded), return the rest of stdout."""
        if self.p.poll() is None:
            self.p.send_signal(signal.SIGTERM)
        try:
            out, _ = self.p.communicate(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.p.kill()
            out, _ = self.p.communicate(timeout=5)
        return out or ""

    def kill(self) -> None:
        if self.p.poll() is None:
            self.p.kill()
        self.p.communicate(timeout=10)


def serve(*extra: str, port: int = 0, stats: str | None = None, log=None) -> Proc:
    args = ["serve", SCENE, "--port", str(port), "--width", str(W), "--height", str(H), "--fps", "10",
            "--duration", "240", "--quiet", *extra]
    if stats:
        args += ["--stats", stats]
    return Proc(*args, log=log)


def run_client(url: str, *extra: str, duration: float = 3.0, timeout: float = 120.0, stdout: list | None = None) -> dict:
    env = subprocess_env()
    env.pop("DISPLAY", None)  # headless, whatever the machine
    env.pop("WAYLAND_DISPLAY", None)
    r = subprocess.run([sys.executable, "-m", "specwarp", "client", url, "--duration", str(duration), "--json", *extra],
                       capture_output=True, text=True, timeout=timeout, env=env)
    assert r.returncode == 0, r.stderr[-3000:]
    if stdout is not None:
        stdout.append(r.stdout)
    return json.loads(r.stdout.strip().splitlines()[-1])


def read_log(path) -> list[dict]:
    with open(os.path.join(path, "log.jsonl")) as f:
        return [json.loads(line) for line in f]
