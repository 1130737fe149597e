"""Commands of the streaming area: ``serve``, ``client``, ``netem-proxy``, ``simulate``."""
from __future__ import annotations

import json
import logging
import os
import signal
import sys


def _net(args) -> "object":
    from specwarp.streaming.netsim import NetworkConditions

    return NetworkConditions.parse(getattr(args, "simulate_network", None))


def register(sub) -> None:
    _register_serve(sub)
    _register_client(sub)
    _register_proxy(sub)
    _register_simulate(sub)


def _add_guard_band(p) -> None:
    from specwarp.cli import options as opt
    from specwarp.guardband import DEFAULT_GUARD_BAND

    p.add_argument("--guard-band", type=opt.real(ge=0, le=0.5), default=DEFAULT_GUARD_BAND, metavar="FRACTION",
                   help="render the trees with this overscan margin on each side, as a fraction of the width/height "
                        f"(the client crops the displayed view; default {DEFAULT_GUARD_BAND:g}, 0 = off)")


def _add_link(p, *, latency: str, latency_help: str, jitter_help: str) -> None:
    """``--latency --jitter --drop --seed``: the emulated link of ``netem-proxy`` and ``simulate``."""
    from specwarp.cli import options as opt

    p.add_argument("--latency", type=opt.seconds(ge=0, le=60, unit="ms"), default=latency, help=latency_help)
    p.add_argument("--jitter", type=opt.seconds(ge=0, le=60, unit="ms"), default="0ms", help=jitter_help)
    p.add_argument("--drop", type=opt.fraction, default="0%", help="loss probability, e.g. 5%% (0 = none, the default)")
    p.add_argument("--seed", type=opt.seed, default=0, help="seed of the loss/jitter stream (default 0)")


def _register_serve(sub) -> None:
    from specwarp.cli import add_command
    from specwarp.cli import options as opt

    p = add_command(sub, "serve", help="stream ray trees rendered at each client's newest pose (WebSocket)",
                    description="Render SCENE as RGBZ ray trees at the newest pose each connected client sent "
                                "and stream them (protocol: docs/streaming.md). Binds to 127.0.0.1 unless --host; "
                                "any other address requires --token.")
    p.add_argument("scene", type=opt.scene, help="built-in scene name or Mitsuba XML file")
    p.add_argument("--host", default="127.0.0.1", help="bind address (default 127.0.0.1, loopback)")
    p.add_argument("--port", type=opt.port, default=8765, help="TCP port (0 = any free port; default 8765)")
    p.add_argument("--fps", type=opt.real(gt=0, le=240), default=10.0, help="frames per second per client, (0, 240] (default 10)")
    p.add_argument("--width", type=opt.pixels, default=640, help="displayed image width in pixels (default 640)")
    p.add_argument("--height", type=opt.pixels, default=360, help="displayed image height in pixels (default 360)")
    p.add_argument("--depth", type=opt.integer(1, 4), default=1, help="ray-tree depth 1..4 (default 1: D, R, T)")
    _add_guard_band(p)
    p.add_argument("--token", default=None, help="shared secret clients must send (required beyond loopback)")
    p.add_argument("--max-clients", type=opt.integer(1, 1024), default=32, help="connections at once, 1..1024 (default 32)")
    p.add_argument("--idle-timeout", type=opt.seconds(gt=0, le=opt.MAX_SECONDS), default=30.0, help="close a connection silent this long (s)")
    p.add_argument("--simulate-network", type=opt.network_spec, default=None, metavar="SPEC",
                   help="in-process link emulation on both directions, e.g. latency=120ms,jitter=30ms,drop=5%%,seed=1")
    p.add_argument("--inject-corrupt", type=opt.integer(1, 10**6, zero="off"), default=0, metavar="N",
                   help="fault injection: corrupt every Nth frame's payload in transit (testing; 0 = off, the default)")
    p.add_argument("--duration", type=opt.seconds(gt=0, le=opt.MAX_SECONDS), default=None,
                   help="stop after this many seconds, e.g. 30 or 30s (default: until Ctrl-C / SIGTERM)")
    p.add_argument("--stats", default=None, metavar="FILE", help="write the final counters as JSON")
    p.add_argument("--quiet", action="store_true", help="log warnings and errors only (no per-connection lines)")
    g = p.add_argument_group("scale-out on Ray (pip install -e '.[cluster]'; docs/cluster.md)")
    g.add_argument("--workers", type=opt.integer(1, 1024), default=None, metavar="N",
                   help="render on N Ray actors (alone: a local Ray instance with N CPUs; with --ray: N actors "
                        "on that cluster, default one per cluster CPU)")
    g.add_argument("--ray", default=None, metavar="ADDRESS",
                   help="render on an existing Ray cluster: 'auto' or the head's HOST:PORT")
    g.add_argument("--ship-scene", action="store_true",
                   help="upload the scene XML's folder to every Ray node (runtime_env working_dir); without it, "
                        "every node must see the scene at the same path")
    g.add_argument("--worker-threads", type=opt.integer(1, 256), default=1, metavar="T",
                   help="Dr.Jit threads per render actor (default 1)")
    p.set_defaults(func=run_serve)


def _register_client(sub) -> None:
    from specwarp.cli import add_command
    from specwarp.cli import options as opt

    p = add_command(sub, "client", help="receive ray trees and warp the newest one to the current pose at display rate",
                    description="Connect to a `specwarp serve` server, send a pose stream, warp the newest received "
                                "ray tree to the current pose at every display tick.")
    p.add_argument("url", type=opt.ws_url, help="ws://HOST:PORT")
    p.add_argument("--trajectory", default="head-wander",
                   help="trajectory.json file, a loop (head-wander, orbit-swing, sway) or a motion of eval "
                        "(head, orbit, ...: 150 ms, then held); default head-wander")
    p.add_argument("--magnitude", type=opt.real(ge=0, le=180), default=5.0,
                   help="loops: amplitude in degrees, 0..180 (0 = hold still; default 5)")
    p.add_argument("--period", type=opt.seconds(gt=0, le=3600), default=4.0, help="loops: period in seconds")
    p.add_argument("--display-fps", type=opt.real(gt=0, le=1000), default=60.0, help="display rate, (0, 1000] Hz (default 60)")
    p.add_argument("--pose-rate", type=opt.real(gt=0, le=1000), default=None, help="poses sent per second (default: min(display fps, 30))")
    p.add_argument("--method", default="ours", choices=["ours", "naive", "diffuse", "none"],
                   help="warp method: ours (per-node flows, default), naive (depth warp of the composite), diffuse, none")
    p.add_argument("--solver", default="gn", choices=["gn", "gd"],
                   help="specular solver: Gauss-Newton/LM (gn, default) or the paper's gradient descent (gd)")
    p.add_argument("--record", default=None, metavar="DIR", help="write displayed frames, log.jsonl, summary.json")
    p.add_argument("--window", action="store_true", help="show the frames in a window (needs a display)")
    p.add_argument("--duration", type=opt.seconds(gt=0, le=opt.MAX_SECONDS), default=10.0, help="seconds of display (default 10)")
    p.add_argument("--token", default=None, help="the server's shared secret (serve --token), sent when connecting")
    p.add_argument("--connect-timeout", type=opt.seconds(gt=0, le=3600), default=60.0,
                   help="give up when no server answers within this many seconds (default 60)")
    p.add_argument("--simulate-network", type=opt.network_spec, default=None, metavar="SPEC",
                   help="in-process link emulation on both directions, e.g. latency=120ms,jitter=30ms,drop=5%%")
    p.set_defaults(func=run_client_cmd)


def _register_proxy(sub) -> None:
    from specwarp.cli import add_command
    from specwarp.cli import options as opt

    p = add_command(sub, "netem-proxy", help="loopback WebSocket relay adding latency, jitter and loss",
                    description="Relay WebSocket messages between clients and a server, delaying each direction by "
                                "latency ± jitter and dropping poses/frames with probability drop (seeded).")
    p.add_argument("--listen", type=opt.host_port, default="127.0.0.1:8766", help="HOST:PORT to listen on (loopback only)")
    p.add_argument("--to", type=opt.ws_url, required=True, help="upstream server, ws://HOST:PORT")
    _add_link(p, latency="0ms", latency_help="one-way delay, e.g. 120ms (0 = none, the default)",
              jitter_help="uniform ± jitter, e.g. 30ms (0 = none, the default)")
    p.add_argument("--duration", type=opt.seconds(gt=0, le=opt.MAX_SECONDS), default=None, help="stop after this many seconds (default: until Ctrl-C)")
    p.set_defaults(func=run_proxy)


def _register_simulate(sub) -> None:
    from specwarp.cli import add_command
    from specwarp.cli import options as opt

    p = add_command(sub, "simulate", help="the streaming pipeline in one process on a simulated clock (none/naive/ours vs ground truth)",
                    description="Deterministic simulation of remote rendering: poses up, trees down with latency, "
                                "display-rate warping. Writes side_by_side.gif, quality_over_time.png, quality.csv/.md.")
    p.add_argument("scene", type=opt.scene, help="built-in scene name or Mitsuba XML file")
    _add_link(p, latency="100ms", latency_help="one-way delay of each direction (default 100ms; 0 = none)",
              jitter_help="uniform ± jitter (0 = none, the default)")
    p.add_argument("--server-fps", type=opt.real(gt=0, le=240), default=10.0, help="server frame rate, (0, 240] (default 10)")
    p.add_argument("--display-fps", type=opt.real(gt=0, le=240), default=30.0, help="display rate, (0, 240] (default 30)")
    p.add_argument("--render-ms", type=opt.real(ge=0, le=60000), default=0.0, help="simulated server render time (0 = instant, the default)")
    p.add_argument("--duration", type=opt.seconds(gt=0, le=600), default=2.0, help="seconds of display, at most 600 (default 2)")
    p.add_argument("--width", type=opt.pixels, default=320, help="displayed image width in pixels (default 320)")
    p.add_argument("--height", type=opt.pixels, default=180, help="displayed image height in pixels (default 180)")
    p.add_argument("--depth", type=opt.integer(1, 4), default=1, help="ray-tree depth 1..4 (default 1: D, R, T)")
    p.add_argument("--trajectory", default="head-wander", help="as for client (default head-wander)")
    p.add_argument("--magnitude", type=opt.real(ge=0, le=180), default=5.0, help="loops: degrees, 0..180 (0 = hold still; default 5)")
    p.add_argument("--period", type=opt.seconds(gt=0, le=3600), default=4.0, help="loops: period in seconds (default 4)")
    p.add_argument("--methods", default="none,naive,ours",
                   help="comma-separated warp methods to compare (none, naive, diffuse, ours; default none,naive,ours)")
    _add_guard_band(p)
    p.add_argument("--out", default="simulate-out", help="results folder (default simulate-out)")
    p.set_defaults(func=run_simulate)


def _setup_logging(quiet: bool = False) -> None:
    logging.basicConfig(level=logging.WARNING if quiet else logging.INFO,
                        format="%(asctime)s %(name)s: %(message)s", stream=sys.stderr)
    logging.getLogger("websockets").setLevel(logging.WARNING)


PARENT_ENV = "SPECWARP_PARENT_PID"  #: set by ``specwarp view`` for its server: stop when that process is gone


async def _watch_parent(pid: int, stop, period_s: float = 0.5) -> None:
    """Set ``stop`` once this process's parent is no longer ``pid``: the process that started it
    exited or was killed (SIGKILL included), and it was re-parented. The server then shuts down as
    on SIGTERM instead of rendering on for nobody."""
    import asyncio

    while not stop.is_set():
        if os.getppid() != pid:
            logging.getLogger("specwarp.serve").warning("the process that started this server (%d) is gone: "
                                                        "stopping", pid)
            stop.set()
            return
        await asyncio.sleep(period_s)


def run_serve(args) -> int:
    import asyncio

    from specwarp.memory import check as check_memory, overscan
    from specwarp.streaming.server import ServerConfig, check_port_free, run_server

    # one render at a time per process; with --workers N alone, N local Ray actors render at once
    n_local = args.workers if (args.workers and not args.ray) else 1
    check_memory(("render",) * n_local, *overscan(args.width, args.height, args.guard_band), args.depth,
                 field=f"--width/--height{f' (+ --guard-band {args.guard_band:g})' if args.guard_band else ''}")
    if args.stats:
        from specwarp.atomic import check_writable

        check_writable(args.stats, "--stats")

    cfg = ServerConfig(scene=args.scene, host=args.host, port=args.port, fps=args.fps, width=args.width,
                       height=args.height, depth=args.depth, token=args.token, max_clients=args.max_clients,
                       idle_timeout=args.idle_timeout, network=_net(args), inject_corrupt=args.inject_corrupt,
                       guard_band=args.guard_band, workers=args.workers, ray=args.ray,
                       worker_threads=args.worker_threads, ship_scene=args.ship_scene)
    cfg.validate()
    check_port_free(cfg.host, cfg.port, "--port")
    _setup_logging(args.quiet)

    async def main() -> dict:
        stop = asyncio.Event()
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, stop.set)
        parent = os.environ.get(PARENT_ENV, "")
        watch = loop.create_task(_watch_parent(int(parent), stop)) if parent.isdigit() else None

        def ready(srv):
            print(json.dumps({"listening": f"ws://{cfg.host}:{srv.port}", "scene": srv.info.name,
                              "width": cfg.width, "height": cfg.height, "fps": cfg.fps,
                              "workers": len(srv.pool.workers), "worker_backend": srv.pool.kind}), flush=True)

        try:
            return await run_server(cfg, ready=ready, stop=stop, stats_path=args.stats, duration=args.duration)
        finally:
            if watch is not None:
                watch.cancel()

    st = asyncio.run(main())
    if args.json:
        print(json.dumps(st))
    elif not args.quiet:
        print(f"served {st['connections']} connections, {st['frames_sent']} frames sent, "
              f"{st['frames_superseded']} superseded, {st['bad_messages']} malformed messages", flush=True)
    return 0


def run_client_cmd(args) -> int:
    from rich.console import Console

    from specwarp.streaming.client import ClientConfig, run_client

    _setup_logging(True)
    if args.record:
        from specwarp.atomic import check_folder

        check_folder(args.record, "--record")
    cfg = ClientConfig(url=args.url, trajectory=args.trajectory, display_fps=args.display_fps, method=args.method,
                       solver=args.solver, record=args.record, window=args.window, duration=args.duration,
                       token=args.token, network=_net(args), pose_rate=args.pose_rate, magnitude=args.magnitude,
                       period=args.period, connect_timeout=args.connect_timeout)
    import threading

    stop = threading.Event()  # SIGTERM ends the display loop cleanly (summary still written)
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    s = run_client(cfg, stop=stop, notify=lambda line: print(f"specwarp client: {line}", file=sys.stderr, flush=True))
    if args.json:
        print(json.dumps(s))
        return 0
    from rich.table import Table

    t = Table(title=f"specwarp client {args.url} ({args.method})")
    t.add_column("quantity")
    t.add_column("value", justify="right")
    for k in ("frames_displayed", "ticks_missed", "trees_used", "frames_received", "frames_corrupt", "frames_out_of_order",
              "frames_duplicate", "reconnects",
              "latency_ms_median", "latency_ms_p95", "warp_ms_median", "tree_age_ms_median", "tree_age_ms_p95"):
        v = s.get(k)
        t.add_row(k, "—" if v is None else (f"{v:.1f}" if isinstance(v, float) else str(v)))
    Console().print(t)
    return 0


def run_proxy(args) -> int:
    import asyncio

    from specwarp.streaming.netsim import NetworkConditions
    from specwarp.streaming.proxy import Relay

    host, _, port = args.listen.rpartition(":")
    try:
        port_i = int(port)
    except ValueError:
        from specwarp.streaming.netsim import NetworkSpecError
        raise NetworkSpecError(f"listen: expected HOST:PORT, got {args.listen!r}") from None
    cond = NetworkConditions(latency=args.latency, jitter=args.jitter, drop=args.drop, seed=args.seed)
    from specwarp.streaming.server import check_port_free

    check_port_free(host or "127.0.0.1", port_i, "--listen")
    _setup_logging()

    async def main() -> dict:
        relay = await Relay(host or "127.0.0.1", port_i, args.to, cond).start()
        print(json.dumps({"listening": f"ws://{relay.host}:{relay.port}", "to": args.to, "network": cond.describe()}), flush=True)
        stop = asyncio.Event()
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, stop.set)
        try:
            await asyncio.wait_for(stop.wait(), args.duration)
        except asyncio.TimeoutError:
            pass
        await relay.stop()
        return relay.c

    c = asyncio.run(main())
    print(json.dumps(c))
    return 0


def run_simulate(args) -> int:
    from rich.console import Console
    from specwarp.progress import Progress

    from specwarp.streaming.netsim import NetworkConditions, NetworkSpecError
    from specwarp.streaming.simulate import SimConfig, markdown_table, run_simulation

    cond = NetworkConditions(latency=args.latency, jitter=args.jitter, drop=args.drop, seed=args.seed)
    methods = tuple(m.strip() for m in args.methods.split(",") if m.strip())
    from specwarp.memory import check as check_memory, overscan

    ticks = int(round(args.duration * args.display_fps))
    # kept for the GIF: per tick the ground truth and one image per method, float32 RGB
    from specwarp.atomic import check_folder

    check_folder(args.out, "--out")
    check_memory(("render", "warp"), *overscan(args.width, args.height, args.guard_band), args.depth,
                 field=f"--width/--height/--duration{f' (+ --guard-band {args.guard_band:g})' if args.guard_band else ''}",
                 extra=ticks * (1 + len(methods)) * 12 * args.width * args.height)
    if args.duration * args.display_fps < 1:
        raise NetworkSpecError(f"--duration: must cover at least one display tick (1/--display-fps = "
                               f"{1 / args.display_fps:g} s), got {args.duration:g} s")
    cfg = SimConfig(scene=args.scene, latency=cond.latency, jitter=cond.jitter, drop=cond.drop, seed=cond.seed,
                    server_fps=args.server_fps, display_fps=args.display_fps, render_ms=args.render_ms,
                    duration=args.duration, width=args.width, height=args.height, depth=args.depth,
                    trajectory=args.trajectory, magnitude=args.magnitude, period=args.period,
                    methods=methods, out=args.out, guard_band=args.guard_band)
    with Progress(transient=True) as prog:
        task = prog.add_task("simulating", total=None)
        res = run_simulation(cfg, progress=lambda d, n: prog.update(task, completed=d, total=n))
    if args.json:
        print(json.dumps(res["summary"]))
    else:
        Console().print(markdown_table(cfg, res))
        print(f"wrote {args.out}/side_by_side.gif, quality_over_time.png, quality.csv, quality.md, summary.json")
    return 0
