"""Machinery shared by the viewer's browser test and benchmarks/viewer_browser.py: start
``specwarp view`` as a subprocess, open its page in Debian's headless Chromium through playwright
(WebGL through SwiftShader), record JavaScript errors, background-image arrivals and pointer events."""
from __future__ import annotations

import contextlib
import json
import os
import shutil
import subprocess
import sys
import tempfile
import threading
import time

from specwarp.viewer.serverproc import terminate

SRC = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "src")
CHROMIUM_FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                  "--disable-background-networking", "--disable-component-update", "--disable-sync",
                  "--use-angle=swiftshader", "--enable-unsafe-swiftshader"]

# Installed before any page script: pointer-event times, and for every background image (a blob:
# <img> that three.js' TextureLoader decodes) the time of the first animation frame after its
# texture was installed, i.e. when the browser drew it. performance.now() milliseconds.
INIT_SCRIPT = """
window.__sw = {moves: [], shown: [], errors: []};
window.addEventListener('pointermove', () => window.__sw.moves.push(performance.now()), true);
window.addEventListener('error', (e) => window.__sw.errors.push(String(e.message)), true);
(() => {
  const add = HTMLImageElement.prototype.addEventListener;
  HTMLImageElement.prototype.addEventListener = function (type, fn, opts) {
    if (type === 'load' && typeof fn === 'function') {
      const inner = fn;
      fn = function () {
        const r = inner.apply(this, arguments);
        if (String(this.src).startsWith('blob:')) {
          requestAnimationFrame(() => window.__sw.shown.push(performance.now()));
        }
        return r;
      };
    }
    return add.call(this, type, fn, opts);
  };
})();
"""


def chromium_path() -> str | None:
    for p in (os.environ.get("SPECWARP_CHROMIUM"), shutil.which("chromium"), "/usr/bin/chromium"):
        if p and os.path.isfile(p) and os.access(p, os.X_OK):
            return p
    return None


def skip_reason() -> str | None:
    """Why the browser test cannot run here (None: it can)."""
    if chromium_path() is None:
        return "Chromium is absent (Debian package `chromium`; scripts/test.sh installs it)"
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        return "playwright's Python package is absent (pip install -e '.[test]')"
    try:
        import viser  # noqa: F401
    except ImportError:
        return "viser is absent (pip install -e '.[viewer]')"
    return None


def free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextlib.contextmanager
def viewer_process(*args: str, timeout: float = 240.0):
    """Run ``specwarp view ARGS --no-browser --json``; yields (process, url, stderr lines)."""
    env = dict(os.environ)
    env["PYTHONPATH"] = SRC + os.pathsep + env.get("PYTHONPATH", "")
    env.setdefault("PYTHONUNBUFFERED", "1")
    proc = subprocess.Popen([sys.executable, "-m", "specwarp", "view", *args, "--no-browser", "--json"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, stdin=subprocess.DEVNULL, text=True, env=env)
    err: list[str] = []
    threading.Thread(target=lambda: err.extend(proc.stderr), daemon=True).start()
    try:
        url = None
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline and url is None:
            line = proc.stdout.readline()
            if not line:
                break
            with contextlib.suppress(ValueError):
                msg = json.loads(line)
                if isinstance(msg, dict) and "url" in msg:
                    url = msg["url"]
        if url is None:
            raise RuntimeError(f"specwarp view did not print its URL: {''.join(err)[-2000:]}")
        yield proc, url, err
    finally:
        terminate(proc, 30, 10)


@contextlib.contextmanager
def browser_page(url: str, width: int, height: int):
    """A page of a fresh headless Chromium at ``url``; yields (page, js_errors list)."""
    from playwright.sync_api import sync_playwright

    with tempfile.TemporaryDirectory(prefix="specwarp-chromium-") as profile, sync_playwright() as pw:
        ctx = pw.chromium.launch_persistent_context(
            profile, executable_path=chromium_path(), headless=True, args=CHROMIUM_FLAGS,
            viewport={"width": width, "height": height}, device_scale_factor=1)
        try:
            page = ctx.pages[0] if ctx.pages else ctx.new_page()
            errors: list[str] = []
            page.on("pageerror", lambda e: errors.append(f"pageerror: {e}"))
            page.on("console", lambda m: errors.append(f"console.{m.type}: {m.text}") if m.type == "error" else None)
            page.add_init_script(INIT_SCRIPT)
            page.goto(url, wait_until="load", timeout=120_000)
            yield page, errors
        finally:
            ctx.close()


def shown_count(page) -> int:
    return int(page.evaluate("window.__sw.shown.length"))


def wait_frames(page, n: int, timeout: float = 120.0) -> int:
    """Wait until at least ``n`` background images were drawn; returns the count."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        c = shown_count(page)
        if c >= n:
            return c
        page.wait_for_timeout(100)
    raise TimeoutError(f"no background image drawn within {timeout:.0f} s ({shown_count(page)} < {n})")


def wait_quiet(page, quiet_s: float = 1.0, timeout: float = 60.0) -> int:
    """Wait until no new background image was drawn for ``quiet_s``; returns the count."""
    deadline = time.monotonic() + timeout
    last, since = shown_count(page), time.monotonic()
    while time.monotonic() < deadline:
        page.wait_for_timeout(100)
        c = shown_count(page)
        if c != last:
            last, since = c, time.monotonic()
        elif time.monotonic() - since >= quiet_s:
            return c
    return last


def screenshot(page):
    """The page as an (H, W, 3) uint8 array."""
    import io

    import imageio.v3 as iio

    return iio.imread(io.BytesIO(page.screenshot(type="png")))[..., :3]


def drag(page, dx: float, dy: float = 0.0, steps: int = 8, button: str = "left") -> None:
    vp = page.viewport_size
    x, y = vp["width"] * 0.3, vp["height"] * 0.5
    page.mouse.move(x, y)
    page.mouse.down(button=button)
    page.mouse.move(x + dx, y + dy, steps=steps)
    page.mouse.up(button=button)


def hide_notifications(page) -> None:
    """Hide viser's toasts (e.g. "Software WebGL rendering detected", shown under SwiftShader)."""
    page.add_style_tag(content=".mantine-Notifications-root { display: none !important; }")
