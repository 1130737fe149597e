"""Load test of ``specwarp serve``: N clients at once on 127.0.0.1.

Starts one server process, then for each N opens N protocol clients in this process (each sends its
pose at ``--pose-rate`` Hz and receives every frame, checking the envelope and CRC; no warping, so
the server is what is measured), runs ``--seconds`` and reads the server's own counters. Reports the
server's total frame rate, per-client frame rate, and server memory (RSS) with N clients; memory
per client is the slope of RSS over N.

    PYTHONPATH=src python benchmarks/load_streaming.py --clients 1,2,4,8,16,32 --seconds 6
"""
from __future__ import annotations

import argparse
import asyncio
import json
import platform

import numpy as np

import _common as C  # first: puts src/ on sys.path
from specwarp.streaming import protocol as P
from specwarp.streaming.client import request_stats


async def client(url: str, stop: asyncio.Event, rate: float, counts: dict, i: int) -> None:
    ws = await C.connect(url)
    cam = await C.hello(ws, f"load-{i}")
    task = asyncio.ensure_future(C.send_poses(ws, cam, stop, rate, lambda k: 0.01 * np.sin(k * 0.1 + i)))
    try:
        async for m in C.frames(ws, stop):
            P.unpack_frame(m)
            counts[i] = counts.get(i, 0) + 1
    finally:
        task.cancel()
        await ws.close()


async def stats(url: str) -> dict:
    return await request_stats(url)


async def run_n(url: str, n: int, seconds: float, rate: float) -> dict:
    stop = asyncio.Event()
    counts: dict = {}
    s0 = await stats(url)
    tasks = [asyncio.ensure_future(client(url, stop, rate, counts, i)) for i in range(n)]
    await asyncio.sleep(1.0)  # connect + first frames
    c0 = dict(counts)
    s1 = await stats(url)
    # long enough for every client to get a few frames: the server renders them in turn
    seconds = max(seconds, 3.0 * n * (s1["render_ms_median"] or 100.0) / 1e3)
    await asyncio.sleep(seconds)
    c1 = dict(counts)
    s2 = await stats(url)
    stop.set()
    await asyncio.gather(*tasks, return_exceptions=True)
    per = [c1.get(i, 0) - c0.get(i, 0) for i in range(n)]
    renders = s2["renders"] - s1["renders"]
    return {"clients": n, "seconds": seconds, "server_fps": renders / seconds, "received_fps_total": sum(per) / seconds,
            "per_client_fps_median": float(np.median(per)) / seconds, "per_client_fps_min": min(per) / seconds,
            "render_ms_median": s2["render_ms_median"], "rss_mib": s2["rss_bytes"] / 2**20,
            "rss_idle_mib": s0["rss_bytes"] / 2**20, "superseded": s2["frames_superseded"] - s1["frames_superseded"]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    C.add_stream_args(ap, width=160, height=90, fps=10.0)
    ap.add_argument("--clients", default="1,2,4,8,16,32")
    ap.add_argument("--seconds", type=float, default=6.0)
    ap.add_argument("--pose-rate", type=float, default=30.0)
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    ns = [int(v) for v in args.clients.split(",")]
    srv, info = C.start_process(C.serve_args(args, "--max-clients", str(max(ns) + 2), "--quiet"))
    try:
        url = info["listening"]
        rows = []
        for n in ns:
            r = asyncio.run(run_n(url, n, args.seconds, args.pose_rate))
            rows.append(r)
            print(json.dumps(r), flush=True)
        if len(rows) > 1:
            x = np.array([r["clients"] for r in rows], float)
            y = np.array([r["rss_mib"] for r in rows])
            slope = float(np.polyfit(x, y, 1)[0])
            print(json.dumps({"rss_mib_per_client": slope}))
        C.write_json(args.json, {"machine": platform.node(), "args": vars(args), "rows": rows}, indent=2)
    finally:
        C.stop_process(srv, timeout=20)


if __name__ == "__main__":
    main()
