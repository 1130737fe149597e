"""Commands ``specwarp demo``, ``specwarp eval`` and ``specwarp bench``.

Shared conventions: a ``--out DIR`` results folder, ``--json`` prints the results document on stdout
instead of tables, progress bars (stderr, transient) for long work, and nothing else on success but
the summary.
"""
from __future__ import annotations

import json
import os
from specwarp.atomic import atomic_open

DEFAULT_EVAL_MOTIONS = "sideways-turn,sideways,orbit,turn,forward,head"


def register(sub) -> None:
    _register_demo(sub)
    _register_eval(sub)
    _register_bench(sub)


def _side():
    """``type=`` of --width/--height: SSIM's 7x7 window and FLIP need MIN_SIZE pixels a side;
    MAX_SIDE is every command's limit."""
    from specwarp.cli import options as opt
    from specwarp.metrics import MIN_SIZE

    return opt.integer(MIN_SIZE, opt.MAX_SIDE)


def _register_demo(sub) -> None:
    from specwarp.cli import add_command
    from specwarp.cli import options as opt

    side = _side()
    p = add_command(
        sub, "demo",
        help="the first thing to run: warp one ray tree of the pool along a head motion, naive vs ours vs ground truth",
        description=(
            "Render ONE ray tree of the built-in `pool` scene, move the head for 150 ms (a few poses at a typical "
            "head speed), and synthesise every pose from that one tree with the naive depth warp and with our "
            "reflective/refractive warp; the server's render of each pose is the ground truth. Writes a results "
            "folder (report.md, side_by_side.gif, comparison.png, metrics table, frames) and prints the table. "
            "Well under 2 minutes on a 2-core CPU at the default size (about 35 s measured)."
        ),
    )
    p.add_argument("--out", default="results/demo", help="results folder (default: results/demo)")
    p.add_argument("--width", type=side, default=640, help="image width (default 640)")
    p.add_argument("--height", type=side, default=360, help="image height (default 360)")
    p.add_argument("--poses", type=opt.integer(2, 1000), default=6, help="poses along the 150 ms head motion, 2..1000 (default 6)")
    p.add_argument("--solver", choices=["gn", "gd"], default="gn", help="specular solver of `ours` (default gn)")
    p.add_argument("--scene", type=opt.scene, default="pool", help="scene (built-in name or Mitsuba XML; default pool)")
    p.add_argument("--guard-band", type=opt.real(ge=0, le=0.5), default=None, metavar="FRACTION",
                   help="overscan margin of the ray tree on each side, as a fraction of the displayed width/height "
                        "(default 0.1; 0 = off)")
    p.set_defaults(func=run_demo)


def _register_eval(sub) -> None:
    from specwarp.cli import add_command
    from specwarp.cli import options as opt

    side = _side()
    p = add_command(
        sub, "eval",
        help="scenes x motions x methods against ground truth: PSNR/SSIM/FLIP whole + specular, figures",
        description=(
            "For every scene and camera motion: render the ray tree at the start pose and the ground truth at the "
            "end pose, warp with each method (none, naive, diffuse, ours-gd, ours-gn), and report PSNR, SSIM and "
            "FLIP over the whole image and over the specular pixels, plus per-stage timings. Writes DIR/results.json, "
            "DIR/results.md and DIR/figures/ (comparison grids as the paper's Fig. 7, solver convergence as Fig. 8, "
            "flows, quality versus motion magnitude).\n\nMotions: sideways, forward (fraction of the scene's "
            "camera-to-subject distance), orbit, turn (degrees), sideways-turn (3 % + 2°), head (150 ms at a typical "
            "head speed); NAME=MAGNITUDE overrides the default size."
        ),
    )
    p.add_argument("--out", default="results/eval", help="results folder (default: results/eval)")
    p.add_argument("--scenes", type=opt.scene_list, default=None, help="comma-separated scenes (default: every built-in scene)")
    p.add_argument("--motions", default=DEFAULT_EVAL_MOTIONS, help=f"comma-separated motions, NAME[=MAG] (default {DEFAULT_EVAL_MOTIONS})")
    p.add_argument("--methods", default="none,naive,diffuse,ours", help="comma-separated methods; ours = ours-gd,ours-gn (default: all)")
    p.add_argument("--width", type=side, default=320, help="image width (default 320)")
    p.add_argument("--height", type=side, default=180, help="image height (default 180)")
    p.add_argument("--depth", type=opt.integer(1, 4), default=1, help="ray tree depth (default 1: D, R, T)")
    p.add_argument("--spp", type=opt.integer(1, 4096), default=1, help="samples per pixel of the renders (default 1)")
    p.add_argument("--sweep", default="chrome-sphere:sideways", help="SCENE:MOTION[=MAG] for quality vs magnitude (MAG x 0.25 .. x 4), or none (default chrome-sphere:sideways)")
    p.add_argument("--convergence", default="chrome-sphere:sideways=0.1", help="SCENE:MOTION[=MAG] for the solver convergence plot (Fig. 8), or none (default chrome-sphere:sideways=0.1)")
    p.add_argument("--repeats", type=opt.integer(1, 100), default=2, help="warps per method; the last one's timings are reported (default 2)")
    p.add_argument("--no-figures", action="store_true", help="skip the figures")
    p.add_argument("--environment", choices=["ambient", "sampled"], default="ambient",
                   help="XML scenes: light diffuse surfaces with the environment's mean radiance, noise-free (ambient, "
                        "default), or by max(spp, 16) samples (sampled: at 16 the noise caps PSNR near 23 dB; raise --spp)")
    g = p.add_argument_group("scale-out on Ray (pip install -e '.[cluster]'; docs/cluster.md)")
    g.add_argument("--workers", type=opt.integer(1, 1024), default=None, metavar="N",
                   help="run the cases as Ray tasks on a local Ray instance with N CPUs (results as the serial run's)")
    g.add_argument("--ray", default=None, metavar="ADDRESS",
                   help="run the cases as Ray tasks on an existing cluster: 'auto' or the head's HOST:PORT")
    p.set_defaults(func=run_eval)


def _register_bench(sub) -> None:
    from specwarp.cli import add_command
    from specwarp.cli import options as opt

    side = _side()
    p = add_command(
        sub, "bench",
        help="per-stage warp time (paper Table 1) vs naive warp, re-rendering and a memory-bandwidth floor",
        description=(
            "Time, on one frame, after warm-up, the median of N synchronised runs of: the naive depth warp, our full "
            "warp with each solver (per stage), re-rendering the same view with the renderer, and one pass over the "
            "ray tree's bytes in memory. Prints the paper's Table 1 layout with ratios and the paper's 18.37 ms."
        ),
    )
    p.add_argument("--out", default=None, help="folder for bench.json and bench.md (default: print only)")
    p.add_argument("--width", type=side, default=1280, help="image width (default 1280)")
    p.add_argument("--height", type=side, default=720, help="image height (default 720)")
    p.add_argument("--depth", type=opt.integer(1, 4), default=1, help="ray tree depth (default 1)")
    p.add_argument("--runs", type=opt.integer(1, 10000), default=10, help="timed runs, median reported (default 10)")
    p.add_argument("--warmup", type=opt.integer(0, 1000), default=2, help="untimed warm-up runs (0 = none; default 2)")
    p.add_argument("--render-runs", type=opt.integer(1, 1000), default=None, help="timed re-render runs (default min(runs, 3))")
    p.add_argument("--scene", type=opt.scene, default="pool", help="scene (default pool)")
    p.add_argument("--motion", default="sideways-turn", help="motion giving the new pose (default sideways-turn)")
    p.set_defaults(func=run_bench)


def _console():
    from rich.console import Console

    return Console(stderr=True)


def _print_md_table(md: str, title: str | None = None) -> None:
    """Print a markdown table with rich (stdout)."""
    from rich.console import Console
    from rich.table import Table

    lines = [ln for ln in md.strip().splitlines() if ln.startswith("|")]
    if len(lines) < 2:
        print(md)
        return
    cells = lambda ln: [c.strip().replace("**", "") for c in ln.strip().strip("|").split("|")]  # noqa: E731
    t = Table(title=title)
    for j, h in enumerate(cells(lines[0])):
        t.add_column(h, no_wrap=(j == 0), justify="left" if j == 0 else "right")
    for ln in lines[2:]:
        t.add_row(*cells(ln))
    con = Console()
    if not con.is_terminal:  # piped / captured: do not squeeze the table into 80 columns
        con = Console(width=140)
    con.print(t)


def _check_memory(args, guard_band: float = 0.0) -> None:
    """Before any work: the results folder can be created and the job fits in memory."""
    from specwarp.atomic import check_folder
    from specwarp.memory import check, overscan

    if args.out:
        check_folder(args.out, "--out")
    check(("render", "warp"), *overscan(args.width, args.height, guard_band), getattr(args, "depth", 1),
          field=f"--width/--height{f' (+ --guard-band {guard_band:g})' if guard_band else ''}")


def run_demo(args) -> int:
    from specwarp.evaluation.demo import metrics_table, run_demo as _run

    from specwarp.guardband import DEFAULT_GUARD_BAND

    gb = DEFAULT_GUARD_BAND if args.guard_band is None else args.guard_band
    _check_memory(args, gb)
    doc = _run(width=args.width, height=args.height, poses=args.poses, out=args.out, scene=args.scene,
               solver=args.solver, console=_console(), quiet=args.json, guard_band=gb)
    if args.json:
        print(json.dumps(doc, indent=1))
        return 0
    _print_md_table(metrics_table(doc, f"ours-{args.solver}"), title=f"specwarp demo: {args.scene}, head motion, "
                    f"{args.width}x{args.height} (PSNR dB, FLIP; spec = reflective/refractive pixels)")
    print(f"Results in {os.path.abspath(args.out)}/ : report.md (start here), side_by_side.gif, comparison.png, "
          f"metrics.md, frames/   ({doc['seconds_total']:.0f} s)")
    return 0


def run_eval(args) -> int:
    from specwarp.evaluation.evaluate import parse_motions, parse_pair, run_eval as _run
    from specwarp.evaluation.runner import parse_methods, summary_table

    motions, methods = parse_motions(args.motions), parse_methods(args.methods)
    sweep, convergence = parse_pair(args.sweep, "sweep"), parse_pair(args.convergence, "convergence")
    _check_memory(args)

    if args.scenes:
        scenes = [s.strip() for s in args.scenes.split(",") if s.strip()]
    else:
        from specwarp.server import builtin_scenes

        scenes = list(builtin_scenes())
    doc = _run(scenes=scenes, motions=motions, methods=methods,
               width=args.width, height=args.height, depth=args.depth, spp=args.spp, out=args.out,
               sweep=sweep, convergence=convergence,
               repeats=args.repeats, figures=not args.no_figures, console=_console(), quiet=args.json,
               workers=args.workers, ray_address=args.ray, environment=args.environment)
    if args.json:
        print(json.dumps(doc, indent=1))
        return 0
    _print_md_table(summary_table(doc["summary"]),
                    title=f"specwarp eval: mean over {len(doc['cases'])} cases ({args.width}x{args.height})")
    print(f"Results in {os.path.abspath(args.out)}/ : results.md, results.json, figures/")
    return 0


def run_bench(args) -> int:
    from specwarp.evaluation.bench import run_bench as _run, table_markdown

    _check_memory(args)

    doc = _run(width=args.width, height=args.height, depth=args.depth, runs=args.runs, warmup=max(0, args.warmup),
               scene=args.scene, motion=args.motion, render_runs=args.render_runs, console=_console(), quiet=args.json)
    md = table_markdown(doc)
    if args.out:
        os.makedirs(args.out, exist_ok=True)
        with atomic_open(os.path.join(args.out, "bench.json"), "w") as f:
            json.dump(doc, f, indent=1)
        with atomic_open(os.path.join(args.out, "bench.md"), "w") as f:
            f.write(md)
    if args.json:
        print(json.dumps(doc, indent=1))
        return 0
    head, _, rest = md.partition("\n\n")
    print(head)
    tables = rest.split("\n\n")
    for t in tables:
        _print_md_table(t)
    if args.out:
        print(f"Results in {os.path.abspath(args.out)}/ : bench.json, bench.md")
    return 0
