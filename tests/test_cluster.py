"""Scale-out on Ray (issue 17): ``serve --ray`` on a two-node loopback cluster with an actor killed
mid-run, ``eval --workers`` equal to the serial run, and ``serve`` without these options never
importing Ray.

Every Ray process here binds 127.0.0.1 only (``RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0``, asserted from
/proc/net/tcp); clusters are started and shut down through Ray's API (never ``ray stop``).
"""
from __future__ import annotations

import asyncio
import json
import os
import signal
import socket
import subprocess
import sys
import time

import pytest

from _streaming_util import Proc
from conftest import run_cli, subprocess_env

LOOPBACK_ENV = "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"
STORE = 80 * 2**20  # bytes of object store per node (Ray's minimum is 75 MiB)


# ----------------------------------------------------------------------------------- helpers
def _descendants(root: int) -> set[int]:
    """``root`` and every process below it (from /proc)."""
    kids: dict[int, list[int]] = {}
    for d in os.listdir("/proc"):
        if not d.isdigit():
            continue
        try:
            with open(f"/proc/{d}/stat") as f:
                ppid = int(f.read().rsplit(")", 1)[1].split()[1])
        except (OSError, ValueError, IndexError):
            continue
        kids.setdefault(ppid, []).append(int(d))
    out, todo = set(), [root]
    while todo:
        p = todo.pop()
        if p not in out:
            out.add(p)
            todo += kids.get(p, [])
    return out


def _listening(pids: set[int]) -> list[tuple[int, str]]:
    """(pid, local address) of every listening TCP socket owned by ``pids``."""
    inode_pid = {}
    for p in pids:
        try:
            for fd in os.listdir(f"/proc/{p}/fd"):
                try:
                    link = os.readlink(f"/proc/{p}/fd/{fd}")
                except OSError:
                    continue
                if link.startswith("socket:["):
                    inode_pid[link[8:-1]] = p
        except OSError:
            continue
    out = []
    for name in ("tcp", "tcp6"):
        try:
            with open(f"/proc/net/{name}") as f:
                rows = f.read().splitlines()[1:]
        except OSError:
            continue
        for row in rows:
            c = row.split()
            if c[3] == "0A" and c[9] in inode_pid:  # LISTEN
                out.append((inode_pid[c[9]], c[1].split(":")[0]))
    return out


LOOPBACK_HEX = {"0100007F", "00000000000000000000000001000000", "0000000000000000FFFF00000100007F"}


async def _stats(url: str) -> dict:
    from specwarp.streaming.client import request_stats

    return await request_stats(url, name="test-stats", recv_timeout=30)


def stats(url: str) -> dict:
    return asyncio.run(_stats(url))


@pytest.fixture(scope="module")
def cluster():
    """A two-node Ray cluster on 127.0.0.1 (one CPU per node), through ray.cluster_utils."""
    old = os.environ.get(LOOPBACK_ENV)
    os.environ[LOOPBACK_ENV] = "0"
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    from ray.cluster_utils import Cluster

    c = Cluster(initialize_head=True, head_node_args=dict(num_cpus=1, include_dashboard=False,
                                                          object_store_memory=STORE))
    try:
        c.add_node(num_cpus=1, object_store_memory=STORE)
        c.wait_for_nodes()
        yield c
    finally:
        c.shutdown()
        if old is None:
            os.environ.pop(LOOPBACK_ENV, None)
        else:
            os.environ[LOOPBACK_ENV] = old


# ----------------------------------------------------------------------------------- serve --ray
N_CLIENTS = 4
SCENE_XML = """<scene version="3.0.0">
    <sensor type="perspective">
        <float name="fov" value="45"/>
        <transform name="to_world"><lookat origin="0, 1.5, 4" target="0, 0.5, 0" up="0, 1, 0"/></transform>
        <film type="hdrfilm"><integer name="width" value="64"/><integer name="height" value="36"/></film>
    </sensor>
    <emitter type="point">
        <point name="position" x="2" y="4" z="3"/>
        <rgb name="intensity" value="20, 20, 20"/>
    </emitter>
    <shape type="rectangle">
        <transform name="to_world"><scale x="4" y="4"/><rotate x="1" angle="-90"/></transform>
        <bsdf type="diffuse"><rgb name="reflectance" value="0.6, 0.6, 0.5"/></bsdf>
    </shape>
    <shape type="sphere">
        <point name="center" x="-0.8" y="0.5" z="0"/>
        <float name="radius" value="0.5"/>
        <bsdf type="conductor"/>
    </shape>
    <shape type="obj">
        <string name="filename" value="torus.obj"/>
        <transform name="to_world"><rotate x="1" angle="60"/><translate x="0.7" y="0.6" z="0"/></transform>
        <bsdf type="diffuse"><rgb name="reflectance" value="0.2, 0.3, 0.8"/></bsdf>
    </shape>
</scene>
"""  # a mirror sphere and a mesh (torus.obj, beside the XML) on a floor, lit by a point light


@pytest.mark.slow
def test_serve_ray_two_nodes_survives_a_killed_actor(cluster, tmp_path):
    """2 actors on 2 nodes, 4 clients, one actor SIGKILLed mid-run: every client keeps receiving
    frames, none lost to errors, none duplicated or out of order, the restart counted, and the
    restarted actor renders again. The clients run until that is seen (about 10 s unloaded)."""
    # the scene: an XML file with a mesh beside it, shipped to both nodes by Ray (runtime_env working_dir)
    import shutil

    from specwarp.server.scenes import DATA_DIR

    scene_dir = tmp_path / "scenes"
    scene_dir.mkdir()
    shutil.copy(os.path.join(DATA_DIR, "torus.obj"), scene_dir / "torus.obj")
    (scene_dir / "mirror_torus.xml").write_text(SCENE_XML)
    st_path = tmp_path / "server_stats.json"
    srv_log = open(tmp_path / "server.log", "w")
    srv = Proc("serve", str(scene_dir / "mirror_torus.xml"), "--ray", cluster.address, "--workers", "2", "--ship-scene",
               "--port", "0", "--fps", "8", "--width", "64", "--height", "36", "--duration", "300", "--quiet",
               "--stats", str(st_path), log=srv_log, timeout=180)
    clients = []
    try:
        assert srv.info["workers"] == 2 and srv.info["worker_backend"] == "ray"
        s0 = stats(srv.url)
        info = s0["worker_info"]
        assert len(info) == 2 and len({w["node"] for w in info}) == 2, info  # one actor per node
        for w in info:  # each actor opened its node's copy of the scene, not the path given
            assert w["scene_path"].endswith("mirror_torus.xml") and not w["scene_path"].startswith(str(tmp_path)), w
        # Ray's processes (the cluster's and the server's) listen on loopback only
        socks = _listening(_descendants(os.getpid()))
        assert socks and all(a in LOOPBACK_HEX for _, a in socks), socks
        env = subprocess_env()
        env.pop("DISPLAY", None)
        for i in range(N_CLIENTS):
            rec = tmp_path / f"client{i}"
            clients.append((rec, subprocess.Popen(
                [sys.executable, "-m", "specwarp", "client", srv.url, "--duration", "90", "--method", "none",
                 "--display-fps", "10", "--pose-rate", "10", "--record", str(rec), "--json"],
                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)))
        # every client is receiving
        deadline = time.monotonic() + 120
        while True:
            s1 = stats(srv.url)
            sess = [x for x in s1["sessions"] if x["poses"] > 0]
            if len(sess) == N_CLIENTS and all(x["frames_sent"] >= 1 for x in sess):
                break
            assert time.monotonic() < deadline and all(p.poll() is None for _, p in clients), s1["sessions"]
            time.sleep(1.0)
        victim = s1["worker_info"][0]
        os.kill(victim["pid"], signal.SIGKILL)  # mid-run: both actors are busy with 4 clients
        # the others keep being served; the victim comes back (Ray's restart, counted)
        # the other actor keeps serving every client; the victim comes back (Ray's restart, counted)
        before = {x["id"]: x["frames_sent"] for x in sess}
        seen = dict(before)  # frames sent to each client, the newest count seen while it was connected
        deadline = time.monotonic() + 150
        done, s2 = False, s1
        while not done:  # (on a loaded machine the restart, a fresh Mitsuba process, takes seconds)
            assert time.monotonic() < deadline, (seen, before, s2)
            assert all(p.poll() is None for _, p in clients), "a client ended early"
            time.sleep(1.0)
            s2 = stats(srv.url)
            for x in s2["sessions"]:
                if x["id"] in seen:
                    seen[x["id"]] = max(seen[x["id"]], x["frames_sent"])
            done = (s2["worker_restarts"] >= 1 and s2["renders_per_worker"][0] >= victim["renders"] + 2
                    and all(seen[k] >= before[k] + 2 for k in before))
        for _, p in clients:  # SIGTERM: the client ends its display loop and prints its summary
            p.send_signal(signal.SIGTERM)
        summaries = []
        for rec, p in clients:
            out, err = p.communicate(timeout=120)
            assert p.returncode == 0, err[-3000:]
            summaries.append((rec, json.loads(out.strip().splitlines()[-1])))
    finally:
        for _, p in clients:
            if p.poll() is None:
                p.kill()
                p.communicate()
        srv.stop(timeout=60)
        srv_log.close()
    final = json.loads(st_path.read_text())
    print("\nkilled worker", victim, "\nfinal", {k: final[k] for k in (
        "workers", "worker_restarts", "renders_per_worker", "renders_requeued", "render_errors", "renders")})
    for _, s in summaries:
        print({k: s[k] for k in ("frames_received", "frames_decoded", "frames_out_of_order", "frames_duplicate",
                                 "server_errors", "reconnects", "trees_used")})
    # every client kept receiving after the kill
    for sid, n in before.items():
        assert seen[sid] >= n + 2, (sid, n, seen)
    for rec, s in summaries:
        assert s["frames_received"] >= 3, s
        assert s["frames_out_of_order"] == 0 and s["frames_duplicate"] == 0, s
        for k in ("server_errors", "decode_errors", "frames_corrupt", "frames_bad", "warp_errors", "reconnects"):
            assert s[k] == 0, (k, s)
        log = [json.loads(x) for x in open(rec / "log.jsonl")]
        seqs = [r["tree_seq"] for r in log if r["tree_seq"] is not None]
        assert seqs == sorted(seqs), "the displayed trees' frame ids went back"
    assert final["workers"] == 2 and final["worker_restarts"] == 1, final
    assert final["render_errors"] == 0
    assert all(n > 0 for n in final["renders_per_worker"]), final["renders_per_worker"]
    w0 = final["worker_info"][0]
    assert w0["pid"] != victim["pid"] and w0["restarts"] == 1 and w0["alive"]
    assert final["renders_per_worker"][0] > victim["renders"], "the restarted actor rendered again"


# ----------------------------------------------------------------------------------- no Ray in-process
def test_serve_in_process_does_not_import_ray():
    code = (
        "import asyncio, sys, specwarp\n"
        "from specwarp.streaming.server import ServerConfig, run_server\n"
        "st = asyncio.run(run_server(ServerConfig(scene='pool', port=0, width=32, height=18), duration=0.2))\n"
        "print(st['workers'], st['worker_backend'], 'ray' in sys.modules)\n"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, env=subprocess_env())
    assert r.returncode == 0, r.stderr[-2000:]
    assert r.stdout.split() == ["1", "in-process", "False"]


def test_serve_bad_cluster_options_exit_2():
    r = run_cli("serve", "pool", "--workers", "0", "--port", "0", timeout=60)
    assert r.returncode == 2 and "workers" in r.stderr and "Traceback" not in r.stderr
    # nothing listens there: one line naming the option, at once (Ray itself would retry for minutes)
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    t = time.monotonic()
    r = run_cli("serve", "pool", "--ray", f"127.0.0.1:{port}", "--port", "0", timeout=120)
    assert r.returncode == 2 and "ray: no Ray cluster answers" in r.stderr and "Traceback" not in r.stderr, r.stderr
    assert time.monotonic() - t < 60


# ----------------------------------------------------------------------------------- eval on Ray
TIMING_KEYS = {"render_s", "prepare_ms", "timings_ms", "total_ms", "wall_ms"}


def _strip(v):
    """A results document without what differs between runs (timings, time of day, machine)."""
    if isinstance(v, dict):
        return {k: _strip(x) for k, x in v.items() if k not in TIMING_KEYS}
    if isinstance(v, list):
        return [_strip(x) for x in v]
    return v


@pytest.mark.slow
def test_eval_on_ray_equals_serial(tmp_path):
    """The scenes x motions x methods sweep as Ray tasks (a local instance, 2 workers) gives the serial
    run's results: every metric, convergence curve and setting equal (timings aside)."""
    args = ["eval", "--scenes", "chrome-sphere", "--motions", "sideways,turn", "--methods", "naive,ours-gn",
            "--width", "48", "--height", "27", "--sweep", "none", "--convergence", "chrome-sphere:sideways=0.1",
            "--repeats", "1", "--no-figures", "--json"]
    env = subprocess_env()
    env[LOOPBACK_ENV] = "0"
    env.pop("RAY_ADDRESS", None)
    procs = {}
    for name, extra in (("serial", []), ("ray", ["--workers", "2"])):
        procs[name] = subprocess.Popen([sys.executable, "-m", "specwarp", *args, "--out", str(tmp_path / name), *extra],
                                       stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    docs = {}
    for name, p in procs.items():
        out, err = p.communicate(timeout=400)
        assert p.returncode == 0, err[-3000:]
        docs[name] = json.loads((tmp_path / name / "results.json").read_text())
    ser, ray_ = docs["serial"], docs["ray"]
    assert ray_["machine"]["cluster"]["mode"] == "local" and ray_["machine"]["cluster"]["cpus"] == 2
    assert "cluster" not in ser["machine"]
    assert [c["id"] for c in ray_["cases"]] == [c["id"] for c in ser["cases"]] == [
        "chrome-sphere/sideways", "chrome-sphere/turn"]
    assert ser["convergence"][0]["available"] and ser["cases"][0]["methods"]["ours-gn"]["psnr"] > 10
    for k in ("settings", "cases", "summary", "per_scene", "sweeps", "convergence"):
        assert _strip(ray_[k]) == _strip(ser[k]), k
