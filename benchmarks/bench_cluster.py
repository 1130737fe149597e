"""Scale-out benchmark of ``specwarp serve``: in-process vs Ray actors, for several client counts.

For each server setting (``in-process``: today's single render thread with Dr.Jit's default thread
count; ``ray-N``: ``--workers N``, a local Ray instance with N render actors of 1 Dr.Jit thread each)
it starts one ``specwarp serve`` process (pool, 320x180, no guard band, ``--fps 30`` per client so the
rate cap does not bind), then for each client count runs that many protocol clients in this process:
each sends a moving pose at ``--pose-rate`` Hz, receives every frame (envelope and CRC checked, frame
ids checked to increase), and samples at ``--tick`` Hz the age of its newest tree (now - the client
time of the pose it was rendered for: the motion a client's warp has to cover). Reports trees/s (all
clients, and per client), p50/p99 tree age, the server's render time and its renders per worker.

    PYTHONPATH=src python benchmarks/bench_cluster.py --clients 1,4,8 --servers in-process,ray-1,ray-2

All servers bind 127.0.0.1; Ray runs with RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0 (loopback only) and is
stopped by the server through Ray's API when it exits (never ``ray stop``).
"""
from __future__ import annotations

import argparse
import asyncio
import json
import os
import platform
import time

import numpy as np

import _common as C  # first: puts src/ on sys.path
from specwarp.streaming import protocol as P
from specwarp.streaming.client import request_stats


async def client(url: str, i: int, stop: asyncio.Event, measure: asyncio.Event, rate: float, tick: float,
                 out: dict) -> None:
    ws = await C.connect(url, open_timeout=60)
    cam = await C.hello(ws, f"bench-{i}")
    r = out.setdefault(i, {"frames": 0, "ages": [], "out_of_order": 0, "duplicate": 0})
    newest = [None]  # pose_t of the newest tree

    def sway(k: int) -> float:  # sideways
        return 0.05 * np.sin(2 * np.pi * 0.25 * time.monotonic() + i)

    async def ticks():
        while not stop.is_set():
            await asyncio.sleep(1.0 / tick)
            if measure.is_set() and newest[0] is not None:
                r["ages"].append((time.monotonic() - newest[0]) * 1e3)

    tasks = [asyncio.ensure_future(C.send_poses(ws, cam, stop, rate, sway)), asyncio.ensure_future(ticks())]
    last = -1
    try:
        async for m in C.frames(ws, stop):
            fr = P.unpack_frame(m)
            if fr.seq == last:
                r["duplicate"] += 1
            elif fr.seq < last:
                r["out_of_order"] += 1
            last = max(last, fr.seq)
            newest[0] = fr.pose_t
            if measure.is_set():
                r["frames"] += 1
    finally:
        for t in tasks:
            t.cancel()
        await ws.close()


async def stats(url: str) -> dict:
    return await request_stats(url, name="bench-stats", open_timeout=60)


async def run_n(url: str, n: int, warm: float, seconds: float, rate: float, tick: float) -> dict:
    stop, measure = asyncio.Event(), asyncio.Event()
    out: dict = {}
    tasks = [asyncio.ensure_future(client(url, i, stop, measure, rate, tick, out)) for i in range(n)]
    await asyncio.sleep(warm)  # connect, first frames
    s1 = await stats(url)
    measure.set()
    t0 = time.monotonic()
    await asyncio.sleep(seconds)
    measure.clear()
    dt = time.monotonic() - t0
    s2 = await stats(url)
    stop.set()
    await asyncio.gather(*tasks, return_exceptions=True)
    frames = [out.get(i, {}).get("frames", 0) for i in range(n)]
    ages = np.concatenate([np.asarray(out[i]["ages"]) for i in out if out[i]["ages"]] or [np.zeros(0)])
    rpw = [b - a for a, b in zip(s1["renders_per_worker"], s2["renders_per_worker"])]
    return {"clients": n, "seconds": dt, "trees_per_s": sum(frames) / dt,
            "trees_per_s_per_client_min": min(frames) / dt, "trees_per_s_per_client_median": float(np.median(frames)) / dt,
            "age_ms_p50": float(np.percentile(ages, 50)) if ages.size else None,
            "age_ms_p99": float(np.percentile(ages, 99)) if ages.size else None,
            "render_ms_median": s2["render_ms_median"], "renders_per_worker": rpw,
            "out_of_order": sum(out[i]["out_of_order"] for i in out), "duplicate": sum(out[i]["duplicate"] for i in out),
            "render_errors": s2["render_errors"] - s1["render_errors"]}


def start_server(args, setting: str):
    env = C.subprocess_env()
    env["RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"] = "0"
    env.pop("RAY_ADDRESS", None)
    extra = ["--workers", setting[4:]] if setting.startswith("ray-") else []
    return C.start_process(C.serve_args(args, "--guard-band", "0", "--max-clients", "32", "--idle-timeout", "120",
                                        "--quiet", *extra), env)


def table(rows: list[dict]) -> str:
    f = lambda v, nd=1: "–" if v is None else f"{v:.{nd}f}"  # noqa: E731
    s = ("| server | clients | trees/s (all) | per client min / median | tree age p50 | tree age p99 | render ms | renders per worker |\n"
         "|---|---:|---:|---:|---:|---:|---:|---|\n")
    for r in rows:
        s += (f"| {r['server']} | {r['clients']} | {f(r['trees_per_s'], 2)} | {f(r['trees_per_s_per_client_min'], 2)} / "
              f"{f(r['trees_per_s_per_client_median'], 2)} | {f(r['age_ms_p50'], 0)} ms | {f(r['age_ms_p99'], 0)} ms | "
              f"{f(r['render_ms_median'], 0)} | {r['renders_per_worker']} |\n")
    return s


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    C.add_stream_args(ap, width=320, height=180, fps=30.0)
    ap.add_argument("--servers", default="in-process,ray-1,ray-2")
    ap.add_argument("--clients", default="1,4,8")
    ap.add_argument("--warm", type=float, default=3.0)
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--pose-rate", type=float, default=30.0)
    ap.add_argument("--tick", type=float, default=60.0)
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    ns = [int(v) for v in args.clients.split(",")]
    cpu = C.cpu_name()
    meta = {"cpu": cpu, "cores": os.cpu_count(), "machine": platform.node(), "args": vars(args),
            "started": time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime()), "load_before": os.getloadavg()}
    rows = []
    for setting in args.servers.split(","):
        t = time.monotonic()
        srv, info = start_server(args, setting)
        try:
            url = info["listening"]
            print(f"# {setting}: up in {time.monotonic() - t:.1f} s ({info.get('workers')} worker(s))", flush=True)
            for n in ns:
                r = asyncio.run(run_n(url, n, args.warm, args.seconds, args.pose_rate, args.tick))
                r["server"] = setting
                r["load"] = os.getloadavg()[0]
                rows.append(r)
                print(json.dumps(r), flush=True)
        finally:
            C.stop_process(srv, timeout=60)
    meta["load_after"] = os.getloadavg()
    print(f"\n{cpu}, {os.cpu_count()} cores; load average before {meta['load_before'][0]:.1f}, "
          f"after {meta['load_after'][0]:.1f}; {meta['started']}\n")
    print(table(rows))
    C.write_json(args.json, {**meta, "rows": rows}, indent=2)


if __name__ == "__main__":
    main()
