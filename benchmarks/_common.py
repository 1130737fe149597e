"""What the benchmark scripts share: the source path, output files, the machine's CPU, a ray tree to
time, Dr.Jit kernel work, another git revision's client imported into this process, and the
streaming benchmarks' server process and protocol client.

The scripts run as ``python benchmarks/NAME.py``, so this folder is on ``sys.path`` and
``import _common`` finds this module; importing it puts ``src/`` first on ``sys.path``.
"""
from __future__ import annotations

import asyncio
import atexit
import importlib.util
import json
import os
import platform
import shutil
import signal
import subprocess
import sys
import tarfile
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))
SRC = os.path.join(os.path.dirname(HERE), "src")
if SRC not in sys.path:
    sys.path.insert(0, SRC)


# ---- output and machine -------------------------------------------------------------------------

def write_json(path: str | None, obj, indent: int = 1) -> None:
    """Write ``obj`` as JSON to ``path`` (nothing when ``path`` is empty: the option was not given)."""
    if path:
        with open(path, "w") as f:
            json.dump(obj, f, indent=indent)


def write_text(path: str | None, text: str) -> None:
    """Write ``text`` and a final newline to ``path`` (nothing when ``path`` is empty)."""
    if path:
        with open(path, "w") as f:
            f.write(text + "\n")


def cpu_name() -> str:
    """The CPU's model name from /proc/cpuinfo (``platform.processor()`` where there is none)."""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor()


# ---- a ray tree to time, Dr.Jit kernel work ----------------------------------------------------

def print_kernels(kernels: list, min_ms: float = 0.0) -> None:
    """The table of a kernel profile (``{min_ms, median_ms, size, ops, inputs, outputs}`` per
    kernel; those with a median below ``min_ms`` left out)."""
    print("   min ms  median      lanes    ops  in  out")
    for k in kernels:
        if k["median_ms"] >= min_ms:
            print(f"  {k['min_ms']:7.2f} {k['median_ms']:7.2f} {k['size']:10d} {k['ops']:6d} {k['inputs']:3d} {k['outputs']:4d}")


def add_tree_args(ap, width: int, height: int) -> None:
    """``--scene``, ``--tree``, ``--width``, ``--height``: the tree :func:`load_tree` gives."""
    ap.add_argument("--scene", default="pool")
    ap.add_argument("--tree", default=None, help="use this ray tree (.exr) instead of rendering --scene")
    ap.add_argument("--width", type=int, default=width)
    ap.add_argument("--height", type=int, default=height)


def load_tree(args):
    """``--tree`` read from its file, else the depth-1 tree of ``--scene``'s default camera at the size."""
    from specwarp.raytree import RayTree

    if args.tree:
        return RayTree.load(args.tree)
    from specwarp.server import load_scene, render

    scene = load_scene(args.scene)
    return render(scene, scene.default_camera(args.width, args.height), depth=1).tree


def kernel_work(fn) -> tuple[float, int]:
    """(summed ``execution_time`` in ms, kernel launches) of one call of ``fn``, from
    ``dr.kernel_history()``; the caller turns ``dr.JitFlag.KernelHistory`` on."""
    import drjit as dr

    dr.kernel_history()  # clear
    fn()
    dr.sync_thread()
    h = dr.kernel_history()
    return sum(x.get("execution_time", 0.0) for x in h), len(h)


# ---- the streaming benchmarks: a `specwarp` process and protocol clients ------------------------

def subprocess_env() -> dict:
    """This environment with ``src/`` first on ``PYTHONPATH``."""
    return dict(os.environ, PYTHONPATH=SRC + os.pathsep + os.environ.get("PYTHONPATH", ""))


def add_stream_args(ap, width: int, height: int, fps: float) -> None:
    """``--scene``, ``--width``, ``--height``, ``--fps``: the served scene."""
    ap.add_argument("--scene", default="pool")
    ap.add_argument("--width", type=int, default=width)
    ap.add_argument("--height", type=int, default=height)
    ap.add_argument("--fps", type=float, default=fps)


def serve_args(args, *extra: str) -> list[str]:
    """``specwarp serve`` on any free loopback port with the scene options of :func:`add_stream_args`."""
    return ["serve", args.scene, "--port", "0", "--width", str(args.width), "--height", str(args.height),
            "--fps", str(args.fps), *extra]


def start_process(args: list[str], env: dict | None = None) -> tuple[subprocess.Popen, dict]:
    """``python -m specwarp ARGS``; returns the process and the JSON line it prints when it listens."""
    p = subprocess.Popen([sys.executable, "-m", "specwarp", *args], stdout=subprocess.PIPE, text=True,
                         env=env or subprocess_env())
    line = p.stdout.readline()
    if not line:
        raise SystemExit(f"{args[0]} did not start (exit {p.wait()})")
    return p, json.loads(line)


def stop_process(p: subprocess.Popen, timeout: float = 30.0) -> str:
    """SIGTERM, then SIGKILL after ``timeout`` s; returns what the process printed after its first line."""
    if p.poll() is None:
        p.send_signal(signal.SIGTERM)
    try:
        out, _ = p.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        p.kill()
        out, _ = p.communicate()
    return out or ""


async def connect(url: str, open_timeout: float = 30.0):
    """A protocol client's WebSocket to ``url`` (no proxy, no compression, no pings)."""
    from websockets.asyncio.client import connect as ws_connect

    from specwarp.streaming import protocol as P

    return await ws_connect(url, proxy=None, compression=None, open_timeout=open_timeout, max_size=P.MAX_HEADER,
                            ping_interval=None)


async def hello(ws, name: str, timeout: float | None = None):
    """Send hello, read the welcome (within ``timeout`` s; None: no limit); returns the server's camera."""
    from specwarp.camera import Camera
    from specwarp.streaming import protocol as P

    await ws.send(P.hello_message(name))
    w = json.loads(await asyncio.wait_for(ws.recv(), timeout))
    ws.protocol.max_message_size = w["max_frame_bytes"]
    return Camera.from_dict(w["camera"])


async def send_poses(ws, cam, stop: asyncio.Event, rate: float, sway) -> None:
    """Until ``stop``: pose ``k`` = ``cam`` with its eye moved ``sway(k)`` along world x, at ``rate`` Hz."""
    from specwarp.camera import Camera
    from specwarp.streaming import protocol as P

    k = 0
    while not stop.is_set():
        m = cam.cam_to_world.copy()
        m[0, 3] += sway(k)
        await ws.send(P.pose_message(k, time.monotonic(), Camera.from_cam_to_world(
            m, width=cam.width, height=cam.height, fov_y_deg=cam.fov_y_deg)))
        k += 1
        await asyncio.sleep(1.0 / rate)


async def frames(ws, stop: asyncio.Event):
    """The binary messages (frames) ``ws`` receives until ``stop``, looking at ``stop`` every 0.5 s."""
    while not stop.is_set():
        try:
            m = await asyncio.wait_for(ws.recv(), 0.5)
        except asyncio.TimeoutError:
            continue
        if isinstance(m, bytes):
            yield m


# ---- another revision of the client, in this process -------------------------------------------

def import_client(rev: str):
    """The ``specwarp.client`` package of git revision ``rev``, imported as ``specwarp._client_<rev>``
    (its relative imports resolve in this tree's ``specwarp``: only the client differs)."""
    import specwarp

    root = subprocess.check_output(["git", "rev-parse", "--show-toplevel"], text=True,
                                   cwd=os.path.dirname(os.path.abspath(__file__))).strip()
    tmp = tempfile.mkdtemp(prefix="specwarp_client_")
    atexit.register(shutil.rmtree, tmp, True)  # (its modules stay importable until the process ends)
    tar = os.path.join(tmp, "client.tar")
    subprocess.check_call(["git", "archive", "-o", tar, rev, "src/specwarp/client"], cwd=root)
    with tarfile.open(tar) as t:
        t.extractall(tmp, filter="data")
    name = "specwarp._client_" + "".join(c if c.isalnum() else "_" for c in rev)
    path = os.path.join(tmp, "src", "specwarp", "client")
    spec = importlib.util.spec_from_file_location(name, os.path.join(path, "__init__.py"),
                                                  submodule_search_locations=[path])
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    spec.loader.exec_module(mod)
    assert specwarp is not None
    return mod
