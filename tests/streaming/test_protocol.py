"""Streaming protocol, network emulation, pose sources and the simulated timeline (no rendering)."""
from __future__ import annotations

import asyncio
import json
import math
import zlib

import numpy as np
import pytest

from specwarp.camera import Camera
from specwarp.streaming import protocol as P
from specwarp.streaming.netsim import DelayLine, LinkModel, NetworkConditions, NetworkSpecError
from specwarp.poses.trajectory import Trajectory, TrajectoryError, generated, interpolate, pose_source
from specwarp.streaming.simulate import SimConfig, schedule

CAM = Camera.look_at([0, 1, 5], [0, 1, 0], width=160, height=90, fov_y_deg=45)


# ----------------------------------------------------------------------------- client messages
def test_pose_roundtrip():
    m = P.parse_client_message(P.pose_message(7, 1.25, CAM))
    assert isinstance(m, P.Pose) and m.seq == 7 and m.t == 1.25 and m.camera == CAM


@pytest.mark.parametrize("msg, code, field", [
    ("{not json", "bad-json", "message"),
    ("[1, 2]", "bad-message", "JSON object"),
    ('{"type": "teleport"}', "bad-message", "type"),
    ('{"type": "pose", "t": 0, "camera": {}}', "bad-pose", "pose.seq"),
    ('{"type": "pose", "seq": -1, "t": 0, "camera": {}}', "bad-pose", "pose.seq"),
    ('{"type": "pose", "seq": 1, "t": NaN, "camera": {}}', "bad-pose", "pose.t"),
    ('{"type": "pose", "seq": 1, "t": "soon", "camera": {}}', "bad-pose", "pose.t"),
    ('{"type": "pose", "seq": 1, "t": 0, "camera": {"width": 160}}', "bad-pose", "height"),
    ('{"type": "pose", "seq": 1, "t": 0, "camera": {"width": 16, "height": 9, "fov_y_deg": 45, '
     '"view_matrix": [[2,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]}}', "bad-pose", "view_matrix"),
    ('{"type": "hello", "version": "one"}', "bad-message", "hello.version"),
])
def test_malformed_client_messages_name_the_field(msg, code, field):
    with pytest.raises(P.ProtocolError) as e:
        P.parse_client_message(msg)
    assert e.value.code == code
    assert field in str(e.value)


def test_binary_and_oversized_messages_refused():
    with pytest.raises(P.ProtocolError) as e:
        P.parse_client_message(b"\x00\x01")
    assert e.value.code == "binary"
    with pytest.raises(P.ProtocolError, match="at most"):
        P.parse_client_message('{"type": "pose", "pad": "' + "x" * P.MAX_CLIENT_MESSAGE + '"}')
    with pytest.raises(P.ProtocolError):
        P.parse_client_message("[" * 100000 + "]" * 100000)


# ----------------------------------------------------------------------------- frames
def _frame(payload=b"\x01\x02\x03" * 100, **kw):
    args = dict(seq=3, pose_seq=9, pose_t=0.5, camera=CAM, render_ms=12.0, server_t=1e9, payload=payload)
    args.update(kw)
    return P.pack_frame(**args)


def test_frame_roundtrip():
    f = P.unpack_frame(_frame())
    assert (f.seq, f.pose_seq, f.pose_t, f.render_ms) == (3, 9, 0.5, 12.0)
    assert f.camera == CAM and f.payload == b"\x01\x02\x03" * 100


def test_frame_faults_detected():
    good = bytearray(_frame())
    bad = bytearray(good)
    bad[-5] ^= 0xFF  # payload flipped in transit
    with pytest.raises(P.ProtocolError) as e:
        P.unpack_frame(bytes(bad))
    assert e.value.code == "corrupt-frame"
    for data, what in [(bytes(good[:3]), "at least"), (b"XXXX" + bytes(good[4:]), "magic"),
                       (bytes(good[:-1]), "payload_bytes"), (bytes(good[:4]) + b"\xff\xff\xff\x7f" + bytes(good[8:]), "header_length")]:
        with pytest.raises(P.ProtocolError, match=what):
            P.unpack_frame(data)


def test_welcome_version_checked():
    w = {"type": "welcome", "version": 2, "width": 1, "height": 1, "depth": 1, "max_frame_bytes": 1}
    with pytest.raises(P.ProtocolError) as e:
        P.parse_server_text(json.dumps(w))
    assert e.value.code == "version"


def test_frame_bound_covers_paper_formula():
    # P·(N·40 + D + M) bits for depth 1 (3 nodes), 1 material bit: the bound must exceed it
    w, h = 1280, 720
    assert P.frame_bound_bytes(w, h, 1) > w * h * (3 * 40 + 3 + 8) / 8


# ----------------------------------------------------------------------------- network emulation
def test_network_spec_parse():
    c = NetworkConditions.parse("latency=120ms,jitter=30ms,drop=5%,seed=3")
    assert (c.latency, c.jitter, c.drop, c.seed) == (0.12, 0.03, 0.05, 3)
    assert NetworkConditions.parse("latency=0.1s").latency == pytest.approx(0.1)
    for bad in ["latency=fast", "drop=150%", "colour=red", "latency"]:
        with pytest.raises(NetworkSpecError):
            NetworkConditions.parse(bad)


def test_link_model_reproducible_ordered_and_lossy():
    c = NetworkConditions(0.1, 0.03, 0.05, seed=1)
    ts = np.arange(2000) / 100.0
    a = [LinkModel(c).fate(t) for t in ts[:1]]
    m1, m2 = LinkModel(c), LinkModel(c)
    f1 = [m1.fate(t) for t in ts]
    f2 = [m2.fate(t) for t in ts]
    assert f1 == f2 and a[0] == f1[0]
    got = [(t, d) for t, d in zip(ts, f1) if d is not None]
    assert all(b[1] >= a[1] for a, b in zip(got, got[1:]))  # in order
    delays = np.array([d - t for t, d in got])
    assert delays.min() >= 0.07 - 1e-9 and np.median(delays) == pytest.approx(0.1, abs=0.01)
    assert 0.03 < 1 - len(got) / len(ts) < 0.07  # ~5 % lost


def test_delay_line_bounded_and_delayed():
    async def main():
        got = []
        loop = asyncio.get_running_loop()

        async def deliver(m):
            got.append((m, loop.time()))

        line = DelayLine(NetworkConditions(0.05), deliver, capacity=4, clock=loop.time).start()
        t0 = loop.time()
        for i in range(10):
            line.put(i)
        assert len(line) == 4 and line.stats.dropped_overflow == 6
        await asyncio.sleep(0.15)
        await line.close()
        return got, t0

    got, t0 = asyncio.run(main())
    assert [m for m, _ in got] == [6, 7, 8, 9]
    assert all(t - t0 >= 0.045 for _, t in got)


# ----------------------------------------------------------------------------- poses
def test_trajectory_file_roundtrip_and_interpolation(tmp_path):
    a = CAM
    m = a.cam_to_world.copy()
    m[:3, 3] += [1.0, 0, 0]
    b = Camera.from_cam_to_world(m, width=160, height=90, fov_y_deg=45)
    tr = Trajectory((0.0, 2.0), (a, b))
    tr.save(tmp_path / "t.json")
    tr2 = Trajectory.load(tmp_path / "t.json")
    assert tr2(0.0) == a
    np.testing.assert_allclose(tr2(1.0).eye, (a.eye + b.eye) / 2, atol=1e-12)
    np.testing.assert_allclose(tr2(5.0).eye, b.eye, atol=1e-12)
    # evaluation's format (a list of camera dicts with "t") is the file format
    assert isinstance(json.loads((tmp_path / "t.json").read_text()), list)
    (tmp_path / "bad.json").write_text('[{"t": 1}, {"t": 0, "width": 1}]')
    with pytest.raises(TrajectoryError):
        Trajectory.load(tmp_path / "bad.json")


def test_interpolated_rotation_is_halfway():
    src = generated("orbit-swing", CAM, scale=5.0, magnitude=10.0, period=4.0)
    c0, c1 = src(0.0), src(1.0)  # 0 and +10 degrees of orbit
    mid = interpolate(c0, c1, 0.5)
    ang = math.degrees(math.acos(np.clip(np.dot(mid.forward, c0.forward), -1, 1)))
    assert ang == pytest.approx(5.0, abs=1e-6)


def test_generated_motions_move_smoothly():
    for name in ("orbit-swing", "head-wander"):
        src = pose_source(name, CAM, 5.0, 5.0, 4.0)
        cams = [src(t) for t in np.linspace(0, 4, 41)]
        steps = [np.linalg.norm(b.eye - a.eye) + np.linalg.norm(b.forward - a.forward) for a, b in zip(cams, cams[1:])]
        assert max(steps) < 0.2 and sum(steps) > 0.05


# ----------------------------------------------------------------------------- simulated timeline
def test_schedule_tree_age_closed_form():
    cfg = SimConfig(latency=0.1, server_fps=10, display_fps=30, duration=2.0)
    s = schedule(cfg)
    assert all(u is not None for u in s.used)
    dt = 1 / 30
    for k, (t, u) in enumerate(zip(s.ticks, s.used)):
        age = t - (s.ticks[0] + s.frames[u]["pose_k"] * dt)
        # round trip 2L, plus waiting for the server tick (< 1/server_fps) and for the display tick
        assert 0.2 - 1e-9 <= age <= 0.2 + 0.1 + dt + 1e-9
    assert schedule(cfg) == s  # deterministic
