"""The ``view`` command: the warp in the browser (docs/viewer.md)."""
from __future__ import annotations

import json
import logging
import sys


def register(sub) -> None:
    from specwarp.cli import add_command
    from specwarp.cli import options as opt

    p = add_command(sub, "view", help="interactive viewer in the browser: drag the camera, see the warp at once (viser)",
                    description="Serve a web page (viser) that shows the ray tree warped to the browser's camera; "
                                "orbit with the left mouse button, pan with the right one, zoom with the wheel "
                                "(WASD/QE keys too). With a SCENE, a `specwarp serve` subprocess re-renders at the "
                                "newest pose at --server-fps, each direction delayed by --latency; with a TREE.exr "
                                "everything is warped from that one tree. Binds to 127.0.0.1 unless --host; any "
                                "other address requires --token. Needs viser: pip install 'specwarp[viewer]'.")
    p.add_argument("source", metavar="SCENE|TREE.exr", help="built-in scene name, Mitsuba XML file, or a ray tree (.exr)")
    p.add_argument("--host", default="127.0.0.1", help="bind address (default 127.0.0.1, loopback)")
    p.add_argument("--port", type=opt.port, default=8080, help="TCP port of the page (0 = any free port; default 8080)")
    p.add_argument("--width", type=opt.pixels, default=640, help="ray-tree width (default 640; a TREE.exr keeps its own)")
    p.add_argument("--height", type=opt.pixels, default=360, help="ray-tree height (default 360)")
    p.add_argument("--depth", type=opt.integer(1, 4), default=1, help="ray-tree depth 1..4 (default 1: D, R, T)")
    p.add_argument("--latency", type=opt.seconds(ge=0, le=60, unit="ms"), default="100ms", help="one-way network delay of each direction (default 100ms; 0 = none)")
    p.add_argument("--server-fps", type=opt.real(gt=0, le=240), default=5.0, help="ray trees per second rendered per tab (default 5)")
    p.add_argument("--guard-band", type=opt.real(ge=0, le=0.5), default=None, metavar="FRACTION",
                   help="overscan of the server's trees per side (default: serve's, 0.1; 0 = off); the page "
                        "switches it off and on for the warp")
    p.add_argument("--token", default=None, help="shared secret in the page URL (required beyond loopback)")
    p.add_argument("--method", default="ours", choices=["ours", "naive", "diffuse", "none"], help="initial method")
    p.add_argument("--solver", default="gn", choices=["gn", "gd"], help="initial specular solver")
    p.add_argument("--max-clients", type=opt.integer(1, 1024), default=8, help="browser tabs served at once (default 8)")
    p.add_argument("--no-browser", action="store_true", help="print the URL only; do not open a browser")
    p.add_argument("--duration", type=opt.seconds(gt=0, le=opt.MAX_SECONDS), default=None, help="stop after this many seconds")
    p.set_defaults(func=run_view)


def run_view(args) -> int:
    from specwarp.viewer.app import ViewerConfig, ViewerError, run_viewer

    try:
        import viser  # noqa: F401
    except ImportError:
        raise ViewerError("view: needs the viser package: pip install 'specwarp[viewer]'") from None
    logging.basicConfig(level=logging.WARNING, format="%(asctime)s %(name)s: %(message)s", stream=sys.stderr)
    if args.duration is not None and not args.duration > 0:
        raise ViewerError(f"duration: expected > 0 seconds, got {args.duration}")
    cfg = ViewerConfig(source=args.source, host=args.host, port=args.port, width=args.width, height=args.height,
                       latency=args.latency, server_fps=args.server_fps, token=args.token,
                       depth=args.depth, method=args.method, solver=args.solver, max_clients=args.max_clients,
                       guard_band=args.guard_band,
                       open_browser=not args.no_browser, backend=args.backend)
    cfg.validate()

    def ready(v) -> None:
        print(json.dumps({"url": v.url, "source": cfg.source, "scene": v.scene_name, "width": cfg.width,
                          "height": cfg.height, "server": v.server_proc.url if v.server_proc else None}) if args.json
              else f"specwarp view: open {v.url}", flush=True)
        if cfg.open_browser:
            import webbrowser

            try:
                webbrowser.open(v.url)
            except Exception:  # noqa: BLE001 - no browser: the URL is printed
                pass

    st = run_viewer(cfg, duration=args.duration, ready=ready)
    if args.json:
        print(json.dumps(st), flush=True)
    else:
        print(f"viewer stopped: {st['tabs_opened']} tabs, {st['frames']} frames shown, "
              f"{st['trees_prepared']} trees received", flush=True)
    return 0
