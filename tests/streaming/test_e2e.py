"""End-to-end streaming on 127.0.0.1: real server and client processes, real renders, real wire
frames, real sockets; and the fault cases (each with its counts). Everything has a time bound."""
from __future__ import annotations

import asyncio
import json
import os
import signal
import socket
import time

import imageio.v3 as iio
import numpy as np
import pytest

from _streaming_util import SCENE, H, W, Proc, free_port, read_log, run_client, serve
from specwarp.streaming import protocol as P

pytestmark = pytest.mark.slow  # server and client processes on loopback: ~1.5 min in all on 2 cores


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    d = tmp_path_factory.mktemp("srv")
    stats = str(d / "stats.json")
    with open(d / "server.log", "w") as log:
        srv = serve("--max-clients", "8", "--idle-timeout", "20", stats=stats, log=log)
        try:
            yield srv
        finally:
            srv.stop()


@pytest.fixture(scope="module")
def scene(backend_name):
    from specwarp.server import load_scene

    return load_scene(SCENE)


def _gt(scene, cam_dict):
    from specwarp.camera import Camera
    from specwarp.server import render_composite

    return render_composite(scene, Camera.from_dict(cam_dict))


def _png_linear(path) -> np.ndarray:
    s = iio.imread(path).astype(np.float32) / 255.0
    return np.where(s <= 0.04045, s / 12.92, ((s + 0.055) / 1.055) ** 2.4).astype(np.float32)


# ----------------------------------------------------------------------------- raw protocol client
async def _connect(url, **kw):
    from websockets.asyncio.client import connect

    ws = await connect(url, proxy=None, compression=None, open_timeout=10, max_size=P.MAX_HEADER, **kw)
    await ws.send(P.hello_message("test"))
    w = json.loads(await asyncio.wait_for(ws.recv(), 10))
    assert w["type"] == "welcome" and w["version"] == P.VERSION
    ws.protocol.max_message_size = w["max_frame_bytes"]
    from specwarp.camera import Camera

    return ws, w, Camera.from_dict(w["camera"])


async def _next_frame(ws, timeout=30.0):
    """Next binary frame (skipping text), as an unpacked envelope."""
    end = time.monotonic() + timeout
    while True:
        m = await asyncio.wait_for(ws.recv(), max(0.1, end - time.monotonic()))
        if isinstance(m, bytes):
            return P.unpack_frame(m)


async def _stats(ws):
    await ws.send(json.dumps({"type": "stats"}))
    while True:
        m = await asyncio.wait_for(ws.recv(), 30)
        if isinstance(m, str) and json.loads(m)["type"] == "stats":
            return json.loads(m)


# ----------------------------------------------------------------------------- end to end
def test_client_process_records_frames_close_to_ground_truth(server, scene, tmp_path):
    """Server and client as separate processes, 3 s of head motion at 15 Hz display."""
    from specwarp.camera import Camera
    from specwarp.metrics import psnr
    from specwarp.poses.trajectory import pose_source

    rec = tmp_path / "rec"
    s = run_client(server.url, "--display-fps", "15", "--record", str(rec), "--trajectory", "head-wander",
                   "--magnitude", "6", duration=3.0)
    log = read_log(rec)
    shown = [r for r in log if r["tree_seq"] is not None]
    assert s["frames_displayed"] == len(shown) >= 3
    assert s["frames_received"] >= 3 and s["frames_corrupt"] == 0 and s["reconnects"] == 0
    assert len(os.listdir(rec / "frames")) == len(shown)
    # latency log: causal and consistent
    for r in shown:
        assert r["t_shown"] >= r["t_pose"] and r["latency_ms"] == pytest.approx((r["t_shown"] - r["t_pose"]) * 1e3)
        assert r["tree_age_ms"] >= 0 and r["warp_ms"] > 0
    assert [r["tree_seq"] for r in shown] == sorted(r["tree_seq"] for r in shown)
    # recorded frames vs the ground truth of their displayed pose, and vs showing the stale tree
    base = scene.default_camera(W, H)
    src = pose_source("head-wander", base, scene.scale, 6.0, 4.0)
    picks = shown[:: max(1, len(shown) // 4)][:4]
    moved = []
    for r in picks:
        img = _png_linear(rec / "frames" / f"{r['i']:06d}.png")
        gt = _gt(scene, r["camera"])
        stale = _gt(scene, src(r["tree_pose_t"]).to_dict())
        p_warp, p_stale = psnr(gt, img), psnr(gt, stale)
        assert p_warp > 20.0, (r["i"], p_warp)
        if r["tree_age_ms"] > 150:
            moved.append((p_warp, p_stale))
    # where the head moved since the tree's pose, warping beats showing the stale frame (on average)
    if moved:
        assert np.mean([w for w, _ in moved]) > np.mean([st for _, st in moved]), moved


def test_proxy_latency_shows_in_tree_age(server, tmp_path):
    """netem-proxy with 100 ms each way: the tree a frame was warped from is >= 200 ms old."""
    proxy = Proc("netem-proxy", "--listen", f"127.0.0.1:{free_port()}", "--to", server.url,
                 "--latency", "100ms", "--duration", "120")
    try:
        s = run_client(proxy.url, "--display-fps", "15", "--record", str(tmp_path / "rec"), duration=3.0)
    finally:
        out = proxy.stop()
    assert s["frames_displayed"] >= 2
    assert s["tree_age_ms_median"] >= 200.0
    log = [r for r in read_log(tmp_path / "rec") if r["tree_seq"] is not None]
    assert min(r["tree_age_ms"] for r in log) >= 200.0 - 1.0
    counts = json.loads(out.strip().splitlines()[-1])
    assert counts["connections"] == 1 and counts["down_messages"] >= s["frames_received"]


def test_client_side_network_simulation_trajectory_file_and_headless_window(server, scene, tmp_path):
    """--simulate-network on the client delays both directions and the k-th frame's fate is fixed by
    the seed; the pose source is a trajectory file (evaluation's format); --window without a
    display says so and carries on."""
    from specwarp.streaming.netsim import LinkModel, NetworkConditions
    from specwarp.poses.trajectory import generated, sample

    traj = tmp_path / "trajectory.json"
    sample(generated("orbit-swing", scene.default_camera(W, H), scene.scale, 4.0, 3.0), 3.0, 20.0).save(traj)
    spec = "latency=50ms,jitter=10ms,drop=30%,seed=2"
    out: list = []
    s = run_client(server.url, "--display-fps", "10", "--simulate-network", spec, "--trajectory", str(traj),
                   "--window", "--record", str(tmp_path / "rec"), duration=3.0, stdout=out)
    assert "no display" in out[0] and "continuing without a window" in out[0]
    assert s["reconnects"] == 0 and s["frames_received"] >= 3
    m = LinkModel(NetworkConditions.parse(spec), stream=2001)  # downlink of the first connection
    expect = sum(m.fate(0.0) is None for _ in range(s["frames_received"]))
    print("NETSIM client", json.dumps({k: s[k] for k in ("frames_received", "frames_dropped_network", "frames_decoded",
                                                           "tree_age_ms_median")}))
    assert s["frames_dropped_network"] == expect
    assert s["tree_age_ms_median"] >= 80.0  # >= 2 x (50 - 10) ms
    # the displayed poses follow the file
    from specwarp.camera import Camera
    from specwarp.poses.trajectory import Trajectory

    tr = Trajectory.load(traj)
    for r in read_log(tmp_path / "rec")[:5]:
        np.testing.assert_allclose(Camera.from_dict(r["camera"]).eye, tr(r["t_pose"]).eye, atol=1e-9)


def test_server_side_network_simulation_delays_frames(backend_name):
    """In process: StreamServer with --simulate-network latency=100ms: pose -> frame takes >= 200 ms."""
    from specwarp.streaming.netsim import NetworkConditions
    from specwarp.streaming.server import ServerConfig, StreamServer

    async def main():
        cfg = ServerConfig(scene=SCENE, port=0, width=W, height=H, fps=10,
                           network=NetworkConditions.parse("latency=100ms,seed=1"))
        srv = await StreamServer(cfg).start()
        try:
            ws, w, cam = await _connect(f"ws://127.0.0.1:{srv.port}")
            rtts = []
            for k in range(3):
                t = time.monotonic()
                await ws.send(P.pose_message(k, t, cam))
                fr = await _next_frame(ws)
                rtts.append((time.monotonic() - t, fr.render_ms / 1e3, fr.pose_seq))
            await ws.close()
        finally:
            await srv.stop()
        return rtts

    for rtt, render_s, k in asyncio.run(main()):
        assert rtt >= 0.2 + render_s - 0.005, (rtt, render_s)


# ----------------------------------------------------------------------------- faults (server side)
def test_garbage_is_answered_and_the_connection_keeps_working(server):
    async def main():
        ws, w, cam = await _connect(server.url)
        bad = ["{nope", "[]", '{"type": "pose", "seq": 0, "t": "x", "camera": {}}',
               '{"type": "pose", "seq": 0, "t": 0, "camera": {"width": -1, "height": 9, "fov_y_deg": 45, "eye": [0,0,0], "target": [0,0,-1]}}',
               b"\x00binary"]
        codes = []
        for m in bad:
            await ws.send(m)
            codes.append(json.loads(await asyncio.wait_for(ws.recv(), 10))["code"])
        await ws.send(P.pose_message(1, 0.0, cam))
        fr = await _next_frame(ws)
        st = await _stats(ws)
        await ws.close()
        return codes, fr, st

    codes, fr, st = asyncio.run(main())
    print("FAULT garbage", json.dumps({"codes": codes, "session": st["session"]}))
    assert codes == ["bad-json", "bad-message", "bad-pose", "bad-pose", "binary"]
    assert fr.pose_seq == 1
    assert st["session"]["bad_messages"] == 5 and st["session"]["frames_sent"] >= 1


def test_too_many_errors_oversize_and_version_close_cleanly(server):
    from websockets.exceptions import ConnectionClosed

    async def closes(send):
        ws, w, cam = await _connect(server.url)
        try:
            await send(ws)
            while True:
                await asyncio.wait_for(ws.recv(), 20)
        except ConnectionClosed:
            pass
        return ws.close_code

    async def flood(ws):
        for _ in range(30):
            await ws.send("garbage")

    async def oversize(ws):
        await ws.send('{"type": "pose", "pad": "' + "x" * (P.MAX_CLIENT_MESSAGE + 10) + '"}')

    async def version():
        from websockets.asyncio.client import connect

        ws = await connect(server.url, proxy=None, open_timeout=10)
        await ws.send(json.dumps({"type": "hello", "version": 99}))
        err = json.loads(await asyncio.wait_for(ws.recv(), 10))
        try:
            await asyncio.wait_for(ws.recv(), 10)
        except ConnectionClosed:
            pass
        return err["code"], ws.close_code

    async def main():
        return await closes(flood), await closes(oversize), await version()

    c_flood, c_big, (v_code, c_ver) = asyncio.run(main())
    print("FAULT close codes", c_flood, c_big, v_code, c_ver)
    assert c_flood == 1008 and c_big == 1009 and (v_code, c_ver) == ("version", 1002)


def test_stalled_client_gets_newest_frames_and_others_keep_being_served(server):
    """A client that stops reading: the server supersedes its frames (newest only, bounded buffers),
    its memory stays bounded, and a well-behaved client keeps receiving frames meanwhile; when the
    stalled client reads again it gets a few buffered frames, then frames of its newest pose."""
    async def main():
        # the stalled client: tiny receive buffer, reads nothing after the welcome
        sock = socket.socket()
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
        host, port = server.url[5:].split(":")
        sock.connect((host, int(port)))
        stalled, _, cam = await _connect(server.url, sock=sock, max_queue=1)
        good, _, _ = await _connect(server.url)
        st0 = await _stats(good)
        got = 0
        t_end = time.monotonic() + 30.0  # bound; stops as soon as the stalled session supersedes
        seq = 0
        while time.monotonic() < t_end:
            seq += 1
            if seq % 10 == 0 and seq >= 40:
                st = await _stats(good)
                mine = [x for x in st["sessions"] if x["id"] != st["session"]["id"]]
                if mine and mine[0]["frames_superseded"] >= 2:
                    break
            await stalled.send(P.pose_message(seq, 0.0, cam))
            if seq % 10 == 0:  # the good client asks twice a second, the stalled one 20 times
                await good.send(P.pose_message(seq, 0.0, cam))
            try:
                while True:
                    m = await asyncio.wait_for(good.recv(), 0.05)
                    got += isinstance(m, bytes)
            except asyncio.TimeoutError:
                pass
        st1 = await _stats(good)
        sid = max(x["id"] for x in st1["sessions"] if x["id"] != st1["session"]["id"])
        mine = next(x for x in st1["sessions"] if x["id"] == sid)
        # resume reading: the backlog is only what the bounded buffers held
        buffered = 0
        last = None
        try:
            while True:
                fr = await _next_frame(stalled, timeout=3.0)
                buffered += 1
                last = fr.pose_seq
        except asyncio.TimeoutError:
            pass
        stalled.transport.abort()
        await good.close()
        return got, st0, st1, mine, buffered, last, seq

    got, st0, st1, mine, buffered, last, seq = asyncio.run(main())
    print("FAULT stall", json.dumps({"good_frames": got, "stalled": mine, "read_after_stall": buffered,
                                     "rss_before": st0["rss_bytes"], "rss_after": st1["rss_bytes"]}))
    assert got >= 3, got
    assert mine["frames_rendered"] >= 4
    assert mine["frames_superseded"] >= 2, mine
    # every rendered frame was sent or superseded, but for at most one waiting in the slot and one
    # being written (blocked in ws.send: counted as sent when the write completes)
    assert mine["frames_rendered"] - mine["frames_sent"] - mine["frames_superseded"] in (0, 1, 2)
    # what it then reads is a few frames (the socket buffers: ~2 frames of SO_SNDBUF, 1 of write_limit,
    # the slot, one render in progress), not one per pose it sent, and it ends at its newest pose
    assert buffered <= 12 and buffered < mine["poses"] / 3, (buffered, mine)
    assert last is not None and last >= seq - 25
    assert st1["rss_bytes"] - st0["rss_bytes"] < 100 * 2**20  # bounded: no per-frame backlog


def test_disconnects_and_reconnects_leave_nothing_behind(server):
    async def main():
        ws, _, cam = await _connect(server.url)
        st0 = await _stats(ws)
        for i in range(4):
            c, _, _ = await _connect(server.url)
            await c.send(P.pose_message(0, 0.0, cam))
            await _next_frame(c)
            if i % 2:
                c.transport.abort()  # vanish without a close frame
            else:
                await c.close()
        await asyncio.sleep(0.5)
        st1 = await _stats(ws)
        await ws.close()
        return st0, st1

    st0, st1 = asyncio.run(main())
    print("FAULT reconnect", json.dumps({k: (st0[k], st1[k]) for k in ("connections", "clients", "rss_bytes")}))
    assert st1["connections"] - st0["connections"] == 4
    assert st1["clients"] == st0["clients"]  # the four sessions are gone


def test_public_bind_requires_token_and_token_is_checked():
    from conftest import run_cli

    r = run_cli("serve", SCENE, "--host", "0.0.0.0", "--port", "1", timeout=60)
    assert r.returncode == 2 and "requires --token" in r.stderr

    async def probe(url, token):
        from websockets.asyncio.client import connect
        from websockets.exceptions import InvalidStatus

        try:
            ws = await connect(url, proxy=None, open_timeout=10,
                               additional_headers={"Authorization": f"Bearer {token}"} if token else None)
        except InvalidStatus as e:
            return e.response.status_code
        await ws.close()
        return 101

    async def main(url):
        return [await asyncio.wait_for(probe(url, t), 30) for t in (None, "wrong-token", "s3cret-token")]

    srv = serve("--token", "s3cret-token")
    try:
        codes = asyncio.run(main(srv.url))
        r = run_cli("client", srv.url, "--duration", "1", "--connect-timeout", "30", timeout=90)
    finally:
        srv.stop()
    assert codes == [401, 401, 101]
    assert r.returncode == 2 and "refused" in r.stderr and "--token" in r.stderr, r.stderr[-2000:]


# ----------------------------------------------------------------------------- faults (client side)
def test_client_survives_corrupt_frames_and_a_server_restart(tmp_path):
    """Server A corrupts every 3rd frame and is killed; B starts on the same port; the client keeps
    displaying the last good tree meanwhile, reconnects and goes on."""
    import subprocess
    import sys

    from conftest import subprocess_env

    port = free_port()
    url = f"ws://127.0.0.1:{port}"
    a = serve("--inject-corrupt", "3", port=port)
    rec = tmp_path / "rec"
    client = subprocess.Popen([sys.executable, "-m", "specwarp", "client", url, "--duration", "60", "--display-fps", "10",
                               "--record", str(rec), "--json"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                              text=True, env=subprocess_env())
    b = None

    def lines():
        return read_log(rec) if (rec / "log.jsonl").exists() else []

    try:
        deadline = time.monotonic() + 90  # bound on the whole test
        while len(lines()) < 20:
            assert time.monotonic() < deadline and client.poll() is None
            time.sleep(0.2)
        a.kill()  # the outage lasts as long as B takes to start
        b = serve(port=port)
        n_up = len(lines())
        # B is up: wait until the client has reconnected and displayed a tree from B (seq restarts at 0)
        while True:
            log = lines()
            back = [r for r in log[n_up:] if r["connected"]]
            if len(back) >= 5:
                break
            assert time.monotonic() < deadline and client.poll() is None
            time.sleep(0.2)
        client.send_signal(signal.SIGTERM)
        out, err = client.communicate(timeout=30)
    finally:
        if client.poll() is None:
            client.kill()
        a.kill()
        if b is not None:
            b.stop()
    assert client.returncode == 0, err[-2000:]
    s = json.loads(out.strip().splitlines()[-1])
    print("FAULT restart+corrupt", json.dumps({k: s[k] for k in ("frames_received", "frames_corrupt", "frames_decoded",
          "reconnects", "connect_failures", "frames_displayed", "ticks", "rss_start_bytes", "rss_end_bytes")}))
    assert s["frames_corrupt"] >= 1 and s["reconnects"] >= 1, s
    log = read_log(rec)
    first = next(i for i, r in enumerate(log) if r["tree_seq"] is not None)
    after = log[first:]
    # no tick without an image once the first tree arrived: disconnected ticks warp the last good tree
    assert all(r["tree_seq"] is not None and r["warp_ms"] is not None for r in after)
    assert any(not r["connected"] for r in after)
    assert s["rss_end_bytes"] - s["rss_start_bytes"] < 200 * 2**20


def test_server_started_by_a_killed_parent_stops_by_itself():
    """``specwarp view`` starts ``specwarp serve`` with SPECWARP_PARENT_PID: when the viewer is
    killed (SIGKILL, no chance to stop its child), the orphaned server notices within ~0.5 s and
    shuts down as on SIGTERM instead of rendering on for nobody. A parent that stays alive keeps it."""
    import subprocess
    import sys

    from conftest import subprocess_env

    launcher = ("import os, subprocess, sys, time\n"
                "env = dict(os.environ, SPECWARP_PARENT_PID=str(os.getpid()))\n"
                "p = subprocess.Popen([sys.executable, '-m', 'specwarp', 'serve', sys.argv[1], '--host', '127.0.0.1',"
                " '--port', '0', '--width', '32', '--height', '18', '--fps', '1', '--quiet'], env=env)\n"
                "print(p.pid, flush=True)\n"
                "time.sleep(600)\n")
    parent = subprocess.Popen([sys.executable, "-c", launcher, SCENE], stdout=subprocess.PIPE, text=True,
                              env=subprocess_env())
    try:
        pid = int(parent.stdout.readline())
        deadline = time.monotonic() + 90
        line = ""
        while time.monotonic() < deadline and "listening" not in line:
            line = parent.stdout.readline()  # serve's stdout is the launcher's
        assert "listening" in line, "serve did not start"

        def running() -> bool:
            try:
                with open(f"/proc/{pid}/stat") as f:
                    return f.read().rsplit(")", 1)[1].split()[0] != "Z"
            except FileNotFoundError:
                return False

        time.sleep(1.5)
        assert running(), "serve stopped while its parent was alive"
        parent.kill()
        parent.wait(10)
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and running():
            time.sleep(0.2)
        assert not running(), "the orphaned server is still running 30 s after its parent was killed"
    finally:
        if parent.poll() is None:
            parent.kill()
        try:
            os.kill(pid, signal.SIGKILL)
        except (ProcessLookupError, UnboundLocalError):
            pass
