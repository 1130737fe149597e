"""Streaming under load and a bounded soak: N clients against one ``specwarp serve`` on 127.0.0.1,
then a long run through ``specwarp netem-proxy`` with loss and jitter (issue 16).

Phase "load": for each N in ``--clients`` (default 1,4,16,32 = the server's ``--max-clients``), N
protocol clients connect directly, each sends its pose at ``--pose-rate`` Hz and receives every
frame (envelope checked, no warping: the server is what is measured) for ``--seconds`` (at least
3 x N median render times, so that each client can get ~3 frames from the one render thread).
With all 32 connected, a 33rd connection must be refused with HTTP 503 (timed).

Phase "soak": ``--soak-clients`` clients through the netem proxy (``--latency``, ``--jitter``,
``--drop``) for ``--soak-seconds``; every ``--sample`` s the server's and the proxy's resident
memory (/proc/PID/status VmRSS) and the frames received so far. Flat memory = nothing unbounded.

Per phase (from the first connection to the last close): frames served by the server (its own
counters), superseded (rendered but replaced by a newer frame before the socket took it), dropped
(by the proxy), frames received by the clients; over the measured window after a 2 s start: frames
per client per second, and pose -> frame latency p50/p99 (the frame header echoes the pose's send
time; one machine, one monotonic clock).

    PYTHONPATH=src python benchmarks/soak_streaming.py                      # ~5 min
    PYTHONPATH=src python benchmarks/soak_streaming.py --seconds 5 --soak-seconds 30   # quick look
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


def rss_mib(pid: int) -> float:
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    return float("nan")


class Client:
    """One protocol client: poses at ``rate`` Hz, counts frames and pose -> frame latency."""

    def __init__(self, url: str, i: int, rate: float):
        self.url, self.i, self.rate = url, i, rate
        self.frames = 0
        self.lat_ms: list[float] = []
        self.error: str | None = None

    async def run(self, stop: asyncio.Event) -> None:
        try:
            ws = await C.connect(self.url)
        except Exception as e:  # noqa: BLE001 - reported in the table
            self.error = f"{type(e).__name__}: {e}"
            return
        try:
            cam = await C.hello(ws, f"soak-{self.i}", timeout=30)
            task = asyncio.ensure_future(C.send_poses(ws, cam, stop, self.rate,
                                                      lambda k: 0.01 * np.sin(k * 0.1 + self.i)))
            try:
                async for m in C.frames(ws, stop):
                    pose_t = P.unpack_frame(m).pose_t  # envelope checked
                    self.frames += 1
                    self.lat_ms.append((time.monotonic() - pose_t) * 1e3)
            finally:
                task.cancel()
                await asyncio.gather(task, return_exceptions=True)
        except Exception as e:  # noqa: BLE001
            self.error = f"{type(e).__name__}: {e}"
        finally:
            await ws.close()


async def server_stats(url: str, tries: int = 20) -> dict:
    from websockets.exceptions import InvalidStatus

    for k in range(tries):  # the server may still count just-closed sessions (HTTP 503)
        try:
            return await request_stats(url)
        except InvalidStatus:
            await asyncio.sleep(0.5)
    return await request_stats(url)


async def try_extra(url: str) -> dict:
    """One more connection while the server is full: expect HTTP 503, quickly."""
    from websockets.asyncio.client import connect
    from websockets.exceptions import InvalidStatus

    t0 = time.perf_counter()
    try:
        ws = await connect(url, proxy=None, open_timeout=30)
    except InvalidStatus as e:
        return {"refused": True, "status": e.response.status_code, "ms": (time.perf_counter() - t0) * 1e3}
    await ws.close()
    return {"refused": False, "status": 101, "ms": (time.perf_counter() - t0) * 1e3}


def _pct(v, q):
    return float(np.percentile(v, q)) if v else None


async def phase(url: str, stats_url: str, n: int, seconds: float, rate: float, srv_pid: int, extra: bool = False,
                sample: float | None = None, pids: dict | None = None, render_ms: float | None = None) -> dict:
    s0 = await server_stats(stats_url)
    render_ms = s0.get("render_ms_median") or render_ms
    if not sample and render_ms:  # load phases: long enough for ~3 frames per client
        seconds = max(seconds, 3.0 * n * render_ms / 1e3)
    stop = asyncio.Event()
    cs = [Client(url, i, rate) for i in range(n)]
    tasks = [asyncio.ensure_future(c.run(stop)) for c in cs]
    await asyncio.sleep(2.0)  # connect, first frames (not counted below)
    f0 = [c.frames for c in cs]
    for c in cs:
        c.lat_ms.clear()
    refused = await try_extra(url) if extra else None
    t_start = time.monotonic()
    rss_series = []
    while time.monotonic() - t_start < seconds:
        await asyncio.sleep(min(sample or seconds, seconds - (time.monotonic() - t_start)))
        row = {"t_s": round(time.monotonic() - t_start, 1), "frames": sum(c.frames for c in cs) - sum(f0)}
        for k, pid in (pids or {"server": srv_pid}).items():
            row[f"{k}_rss_mib"] = round(rss_mib(pid), 1)
        rss_series.append(row)
        if sample:
            print(json.dumps({"sample": row}), flush=True)
    elapsed = time.monotonic() - t_start
    got = [c.frames - f for c, f in zip(cs, f0)]
    lat = [x for c in cs for x in c.lat_ms]
    stop.set()
    await asyncio.gather(*tasks, return_exceptions=True)
    await asyncio.sleep(0.5)
    s1 = await server_stats(stats_url)
    return {
        "clients": n, "seconds": round(elapsed, 1),
        "served": s1["frames_sent"] - s0["frames_sent"], "superseded": s1["frames_superseded"] - s0["frames_superseded"],
        "renders": s1["renders"] - s0["renders"], "received": sum(c.frames for c in cs), "received_measured": sum(got),
        "per_client_fps_median": float(np.median(got)) / elapsed, "per_client_fps_min": min(got) / elapsed,
        "latency_ms_p50": _pct(lat, 50), "latency_ms_p99": _pct(lat, 99),
        "render_ms_median": s1["render_ms_median"], "server_rss_mib": round(rss_mib(srv_pid), 1),
        "errors": [c.error for c in cs if c.error], "extra_client": refused, "rss_series": rss_series,
    }


def table(doc: dict) -> str:
    rows = ["| phase | clients | s | frames served | superseded | dropped (proxy) | received | per client fps median (min) "
            "| pose→frame p50 / p99 ms | server RSS MiB | 33rd client |",
            "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|"]
    for r in doc["load"] + ([doc["soak"]] if doc.get("soak") else []):
        x = r.get("extra_client")
        extra = "—" if x is None else (f"refused, HTTP {x['status']} in {x['ms']:.0f} ms" if x["refused"] else "ACCEPTED")
        rows.append(f"| {r['phase']} | {r['clients']} | {r['seconds']:.0f} | {r['served']} | {r['superseded']} | "
                    f"{r.get('dropped', 0)} | {r['received']} | {r['per_client_fps_median']:.2f} ({r['per_client_fps_min']:.2f}) | "
                    f"{r['latency_ms_p50']:.0f} / {r['latency_ms_p99']:.0f} | {r['server_rss_mib']:.0f} | {extra} |")
    return "\n".join(rows)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    C.add_stream_args(ap, width=160, height=90, fps=10.0)
    ap.add_argument("--clients", default="1,4,16,32")
    ap.add_argument("--seconds", type=float, default=15.0, help="measured seconds per load phase")
    ap.add_argument("--pose-rate", type=float, default=10.0)
    ap.add_argument("--soak-clients", type=int, default=8)
    ap.add_argument("--soak-seconds", type=float, default=180.0)
    ap.add_argument("--sample", type=float, default=15.0, help="soak: seconds between RSS samples")
    ap.add_argument("--latency", default="40ms")
    ap.add_argument("--jitter", default="20ms")
    ap.add_argument("--drop", default="5%")
    ap.add_argument("--json", default=None)
    ap.add_argument("--md", default=None)
    args = ap.parse_args()
    ns = [int(v) for v in args.clients.split(",")]
    max_clients = max(ns)
    t_all = time.monotonic()
    srv, info = C.start_process(C.serve_args(args, "--max-clients", str(max_clients), "--quiet"))
    url = info["listening"]
    doc = {"machine": {"node": platform.node(), "cpu": C.cpu_name(), "cores": os.cpu_count()}, "args": vars(args),
           "load": [], "soak": None}
    proxy = None
    try:
        render_ms = None
        for n in ns:
            r = asyncio.run(phase(url, url, n, args.seconds, args.pose_rate, srv.pid, extra=(n == max_clients),
                                  render_ms=render_ms))
            render_ms = r["render_ms_median"] or render_ms
            r["phase"] = "load, loopback"
            doc["load"].append(r)
            print(json.dumps({k: v for k, v in r.items() if k != "rss_series"}), flush=True)
        if args.soak_seconds > 0:
            proxy, pinfo = C.start_process(["netem-proxy", "--listen", "127.0.0.1:0", "--to", url, "--latency",
                                            args.latency, "--jitter", args.jitter, "--drop", args.drop, "--seed", "1"])
            r = asyncio.run(phase(pinfo["listening"], url, args.soak_clients, args.soak_seconds, args.pose_rate, srv.pid,
                                  sample=args.sample, pids={"server": srv.pid, "proxy": proxy.pid}))
            out = C.stop_process(proxy)
            proxy = None
            c = json.loads(out.strip().splitlines()[-1])
            r["dropped"] = c["down_dropped"]
            r["poses_dropped"] = c["up_dropped"]
            r["phase"] = f"soak, proxy {args.latency} ± {args.jitter}, drop {args.drop}"
            ser = r["rss_series"]
            if len(ser) >= 2:
                t = np.array([s["t_s"] for s in ser]) / 60.0
                r["server_rss_slope_mib_per_min"] = float(np.polyfit(t, [s["server_rss_mib"] for s in ser], 1)[0])
                r["proxy_rss_slope_mib_per_min"] = float(np.polyfit(t, [s["proxy_rss_mib"] for s in ser], 1)[0])
            doc["soak"] = r
            print(json.dumps({k: v for k, v in r.items() if k != "rss_series"}), flush=True)
    finally:
        if proxy is not None:
            C.stop_process(proxy)
        C.stop_process(srv)
    doc["wall_s"] = round(time.monotonic() - t_all, 1)
    md = table(doc)
    if doc["soak"]:
        md += "\n\nSoak, resident memory over time (MiB):\n\n| t (s) | frames received | server RSS | proxy RSS |\n|---:|---:|---:|---:|\n"
        md += "\n".join(f"| {s['t_s']:.0f} | {s['frames']} | {s['server_rss_mib']:.1f} | {s['proxy_rss_mib']:.1f} |"
                        for s in doc["soak"]["rss_series"])
        md += (f"\n\nslope: server {doc['soak'].get('server_rss_slope_mib_per_min', float('nan')):+.2f} MiB/min, "
               f"proxy {doc['soak'].get('proxy_rss_slope_mib_per_min', float('nan')):+.2f} MiB/min")
    md += f"\n\n{doc['machine']['cpu']}, {doc['machine']['cores']} cores; whole run {doc['wall_s']:.0f} s"
    print(md)
    C.write_json(args.json, doc, indent=2)
    C.write_text(args.md, md)


if __name__ == "__main__":
    main()
