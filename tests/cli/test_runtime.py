"""Hostile runtime situations, each as a real subprocess: one error line naming the cause, exit
code 2, no traceback, no partial file left behind (issue 16, README "Bad input")."""
from __future__ import annotations

import os
import resource
import signal
import socket
import subprocess
import sys
import time

import numpy as np
import pytest

from _streaming_util import H, SCENE, W, free_port, serve
from conftest import run_cli, subprocess_env


def one_error_line(r, *needles: str) -> str:
    """Exit code 2, the last stderr line is ``specwarp CMD: error: ...`` with every needle, no traceback."""
    assert r.returncode == 2, (r.returncode, r.stderr[-2000:])
    assert "Traceback" not in r.stderr, r.stderr[-3000:]
    line = r.stderr.strip().splitlines()[-1]
    assert ": error: " in line, r.stderr
    for n in needles:
        assert n in line, line
    return line


def no_leftovers(folder, allowed=()) -> None:
    left = sorted(set(os.listdir(folder)) - set(allowed))
    assert left == [], left


@pytest.fixture(scope="module")
def small_tree(tmp_path_factory):
    """A tiny real ray tree (plane, 32x18) as EXR, its camera, and its wire frame."""
    from specwarp.camera import Camera
    from specwarp.raytree import Node, RayTree
    from specwarp.wire import encode

    d = tmp_path_factory.mktemp("rt")
    cam = Camera.look_at([0, 0, 4], [0, 0, 0], [0, 1, 0], width=32, height=18, fov_y_deg=40)
    z = (4.0 / -cam.ray_directions()[..., 2]).astype(np.float32)
    tree = RayTree(cam, {"D": Node(np.full((18, 32, 3), 0.5, np.float32), z, np.ones((18, 32), bool))},
                   {"D": np.zeros((18, 32), np.int32)})
    tree.save(d / "tree.exr")
    cam.save(d / "cam.json")
    (d / "frame.swt").write_bytes(encode(tree))
    return d


# --------------------------------------------------------------------------- files
def test_warp_of_a_wire_frame_points_to_decode(small_tree, tmp_path):
    r = run_cli("warp", str(small_tree / "frame.swt"), "--camera", str(small_tree / "cam.json"), "-o", str(tmp_path / "o.png"), timeout=120)
    one_error_line(r, "wire frame", "specwarp decode")
    no_leftovers(tmp_path)


def test_output_folder_that_cannot_exist_fails_before_rendering(tmp_path):
    (tmp_path / "file").write_text("x")  # a file where a folder should be: refused even for root
    t0 = time.monotonic()
    r = run_cli("render", "pool", "-o", str(tmp_path / "file" / "tree.exr"), timeout=120)
    one_error_line(r, "-o/--output", "is not a folder")
    r = run_cli("render", "pool", "-o", str(tmp_path / "nofolder" / "tree.exr"), timeout=120)
    one_error_line(r, "-o/--output", "does not exist")
    r = run_cli("demo", "--out", str(tmp_path / "file" / "demo"), timeout=120)
    one_error_line(r, "--out", "not a folder")
    no_leftovers(tmp_path, ["file"])
    assert time.monotonic() - t0 < 120  # (bounded; the render itself would be the slow part)


def _limit_file_size(nbytes: int):
    def pre():
        resource.setrlimit(resource.RLIMIT_FSIZE, (nbytes, nbytes))
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # writes fail with EFBIG, as on a full disk

    return pre


def test_disk_full_leaves_no_partial_file(tmp_path):
    """A write that fails midway (RLIMIT_FSIZE: the process may write at most 4 KiB per file, the
    same failure a full disk gives the writer) is one error line, and neither the destination nor
    a temporary file remains."""
    out = tmp_path / "out"
    out.mkdir()
    r = subprocess.run([sys.executable, "-m", "specwarp", "render", "pool", "--width", "48", "--height", "27",
                        "-o", str(out / "tree.exr"), "--composite", str(out / "gt.png")],
                       capture_output=True, text=True, timeout=300, env=subprocess_env(),
                       preexec_fn=_limit_file_size(4096))
    one_error_line(r, "tree.exr", "cannot write")
    no_leftovers(out)


def test_atomic_writer_keeps_the_old_file_on_failure(tmp_path):
    from specwarp.atomic import OutputError, atomic_open, write_text

    p = tmp_path / "r.json"
    write_text(p, "old")
    with pytest.raises(RuntimeError):
        with atomic_open(p, "w") as f:
            f.write("half")
            raise RuntimeError("interrupted")
    assert p.read_text() == "old"
    no_leftovers(tmp_path, ["r.json"])
    with pytest.raises(OutputError, match="cannot write"):
        write_text(tmp_path / "r.json" / "x", "y")  # a file as folder


# --------------------------------------------------------------------------- memory
def test_a_render_that_does_not_fit_in_memory_is_refused_before_allocating(tmp_path):
    r = run_cli("render", "pool", "--width", "16384", "--height", "16384", "-o", str(tmp_path / "t.exr"), timeout=120)
    line = one_error_line(r, "--width/--height", "needs about", "available")
    need = float(line.split("needs about ")[1].split(" GiB")[0])
    # the estimate: 16384^2 px x (470 + 117 x 3 nodes) B = 205 GiB (specwarp.memory, measured constants)
    assert abs(need - 16384**2 * (470 + 117 * 3) / 2**30) < 0.1
    no_leftovers(tmp_path)


def test_memory_limit_applies_to_every_command(tmp_path):
    env = {**subprocess_env(), "SPECWARP_MEM_LIMIT": "64M"}
    for args in (["render", "pool", "--width", "640", "--height", "360", "-o", str(tmp_path / "t.exr")],
                 ["serve", "pool", "--width", "640", "--height", "360", "--port", "0"],
                 ["demo", "--width", "640", "--height", "360", "--out", str(tmp_path / "d")],
                 ["simulate", "pool", "--width", "640", "--height", "360", "--out", str(tmp_path / "s")]):
        r = subprocess.run([sys.executable, "-m", "specwarp", *args], capture_output=True, text=True, timeout=120, env=env)
        one_error_line(r, "needs about", "64 MiB available", "SPECWARP_MEM_LIMIT")
    no_leftovers(tmp_path)


def test_eval_with_an_unknown_scene_creates_nothing(tmp_path):
    r = run_cli("eval", "--scenes", "pool,nosuch", "--out", str(tmp_path / "ev"), timeout=60)
    one_error_line(r, "--scenes", "nosuch")
    no_leftovers(tmp_path)


# --------------------------------------------------------------------------- network
def test_serve_on_a_port_in_use():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen(1)
        port = s.getsockname()[1]
        r = run_cli("serve", "pool", "--port", str(port), "--duration", "5", timeout=120)
        one_error_line(r, "--port", f"127.0.0.1:{port}", "in use")
        r = run_cli("netem-proxy", "--listen", f"127.0.0.1:{port}", "--to", "ws://127.0.0.1:9", "--duration", "5", timeout=120)
        one_error_line(r, "--listen", f"127.0.0.1:{port}", "in use")


def test_client_with_nothing_listening_says_so_at_once_then_gives_up():
    port = free_port()
    t0 = time.monotonic()
    p = subprocess.Popen([sys.executable, "-m", "specwarp", "client", f"ws://127.0.0.1:{port}", "--connect-timeout", "2",
                          "--duration", "1"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=subprocess_env())
    first = p.stderr.readline()  # the status line comes before any waiting
    t_first = time.monotonic() - t0
    out, rest = p.communicate(timeout=120)
    r = subprocess.CompletedProcess(p.args, p.returncode, out, first + rest)
    assert first.startswith(f"specwarp client: connecting to ws://127.0.0.1:{port} (retrying, up to 2 s)"), first
    line = one_error_line(r, "no server answered", "within 2 s", "attempts")
    assert "refused" in line.lower()
    assert t_first < time.monotonic() - t0  # the line came first, the error after the retries


@pytest.mark.slow
def test_full_server_and_server_gone_mid_stream(tmp_path):
    """--max-clients 1: a second client is told the server is full (exit 2); then the server is
    killed under the first client, which says so and gives up after --connect-timeout (exit 2)."""
    env = subprocess_env()
    with open(tmp_path / "server.log", "w") as log:
        srv = serve("--max-clients", "1", log=log)
        try:
            a = subprocess.Popen([sys.executable, "-m", "specwarp", "client", srv.url, "--duration", "120",
                                  "--connect-timeout", "3", "--record", str(tmp_path / "rec")],
                                 stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
            deadline = time.monotonic() + 120
            logf = tmp_path / "rec" / "log.jsonl"
            while time.monotonic() < deadline and not (logf.exists() and logf.stat().st_size > 0):
                assert a.poll() is None, a.communicate()[1][-2000:]
                time.sleep(0.2)
            assert logf.stat().st_size > 0, "client A displayed nothing"
            r = run_cli("client", srv.url, "--connect-timeout", "2", "--duration", "1", timeout=120)
            one_error_line(r, "no server answered", "the server is full (HTTP 503")
        finally:
            srv.p.kill()  # gone, not a clean close
            srv.p.communicate(timeout=10)
    out, err = a.communicate(timeout=60)
    r = subprocess.CompletedProcess(a.args, a.returncode, out, err)
    one_error_line(r, "went away", "did not come back within 3 s")
    assert "lost the connection" in err
