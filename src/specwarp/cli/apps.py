"""``specwarp stereo | multiview | dof | motion-blur``: the applications of one ray tree.

Every command takes the same exposure options, so that the effects combine in one call (paper
Fig. 10, bottom row): ``--aperture/--focus-distance`` add depth of field, ``--to end.json`` adds
motion blur, to any of them.
"""
from __future__ import annotations

import json
import math
import os
import sys
import time
from specwarp.atomic import atomic_open


QUILT_MAX_SIDE = 16384

EXPOSURE_HELP = """\
exposure (combine freely):
  --aperture A --focus-distance F   thin-lens depth of field: lens radius A (world units, as Mitsuba's
                                    thinlens aperture_radius), focus plane at view depth F
  --focus-at X Y                    focus at the depth of the tree's pixel (X, Y) instead of F
  --to end.json                     motion blur along the path from the tree's camera to end.json
                                    (eye linear, rotation slerp) over --shutter OPEN CLOSE
  --samples S                       pinhole warps averaged per output image (default 16 with
                                    depth of field or motion blur, else 1)
"""


def _add_exposure(p, *, lens_required: bool = False, motion_required: bool = False) -> None:
    from specwarp.cli import options as opt

    p.add_argument("tree", help="ray tree (.exr, from `specwarp render`)")
    g = p.add_argument_group("warp")
    g.add_argument("--method", choices=["ours", "diffuse", "naive", "none"], default="ours",
                   help="warping method (default ours; naive = depth-based warp of the composite)")
    g.add_argument("--solver", choices=["gn", "gd"], default="gn", help="specular solver (default gn)")
    e = p.add_argument_group("exposure")
    e.add_argument("--aperture", type=opt.real(gt=0, le=1e6) if lens_required else opt.real(ge=0, le=1e6), default=None, required=lens_required, metavar="A",
                   help="lens radius in world units (depth of field)" + (" (required, > 0)" if lens_required else "; 0 = pinhole"))
    e.add_argument("--focus-distance", type=opt.real(gt=0, le=1e9), default=None, metavar="F", help="view depth of the focus plane")
    e.add_argument("--focus-at", type=opt.real(ge=0, le=opt.MAX_SIDE), nargs=2, default=None, metavar=("X", "Y"),
                   help="focus at the root depth of the tree's pixel (X, Y); 0 0 = the top-left pixel")
    e.add_argument("--to", dest="end_camera", default=None, required=motion_required, metavar="END.json",
                   help="camera at the end of the shutter (motion blur)" + (" (required)" if motion_required else ""))
    e.add_argument("--shutter", type=opt.real(ge=0, le=1), nargs=2, default=(0.0, 1.0), metavar=("OPEN", "CLOSE"),
                   help="shutter interval as fractions of the path, each in [0, 1] (default 0 1)")
    e.add_argument("--samples", type=opt.integer(1, 1024), default=None, metavar="S",
                   help="warps averaged per image (default 16 with DoF or motion blur, else 1)")
    p.add_argument("--stats", default=None, metavar="stats.json", help="write timings and settings as JSON")


def register(sub) -> None:
    from specwarp.cli import add_command
    from specwarp.cli import options as opt

    p = add_command(sub, "stereo", help="both eyes of a stereo pair from one ray tree",
                    description="Warp one ray tree to the two eyes of a stereo rig (paper Fig. 10).\n\n"
                    "The tree's camera is the cyclopean eye (midpoint) or, with --eye left, the left eye.\n\n" + EXPOSURE_HELP)
    _add_exposure(p)
    p.add_argument("--ipd", type=opt.real(gt=0, le=1e6), default=0.064, help="eye separation in world units (default 0.064)")
    p.add_argument("--eye", choices=["cyclopean", "left"], default="cyclopean", help="what the tree's camera is")
    p.add_argument("--convergence", type=opt.real(gt=0, le=1e9), default=None, metavar="C",
                   help="view depth of the zero-parallax plane (sheared frusta); default parallel")
    p.add_argument("-o", "--output", nargs=2, default=None, metavar=("LEFT", "RIGHT"), help="left and right images (.png/.exr)")
    p.add_argument("--side-by-side", default=None, metavar="SBS.png", help="left|right image")
    p.add_argument("--anaglyph", default=None, metavar="A.png", help="red-cyan anaglyph")
    p.set_defaults(func=run_stereo)

    p = add_command(sub, "multiview", help="N views on a line from one ray tree (light-field displays)",
                    description="Warp one ray tree to N views evenly spaced over a baseline along the camera's "
                    "x axis, centred on it; optionally tile them into a quilt (view 0 bottom-left).\n\n" + EXPOSURE_HELP)
    _add_exposure(p)
    p.add_argument("--views", type=opt.integer(1, 256), required=True, help="number of views, 1..256")
    p.add_argument("--baseline", type=opt.real(ge=0, le=1e6), required=True, help="distance between the outermost views (world units; 0 = all at the centre)")
    p.add_argument("--convergence", type=opt.real(gt=0, le=1e9), default=None, metavar="C", help="view depth of the zero-parallax plane")
    p.add_argument("-o", "--output", required=True, metavar="DIR", help="folder for view_000.png ... (created)")
    p.add_argument("--quilt", default=None, metavar="Q.png", help="also write all views tiled into one quilt image")
    p.add_argument("--quilt-cols", type=opt.integer(1, 256), default=None, help="quilt columns (default ceil(sqrt(N)))")
    p.set_defaults(func=run_multiview)

    p = add_command(sub, "dof", help="thin-lens depth of field from one ray tree",
                    description="Average S warps to pinholes on the lens disk, each frustum sheared so that the "
                    "focus plane images like the lens centre.\n\n" + EXPOSURE_HELP)
    _add_exposure(p, lens_required=True)
    p.add_argument("-o", "--output", required=True, metavar="OUT.png", help="output image (.png/.exr)")
    p.set_defaults(func=run_dof)

    p = add_command(sub, "motion-blur", help="camera motion blur from one ray tree",
                    description="Average S warps along the camera path from the tree's camera to --to over the "
                    "shutter interval.\n\n" + EXPOSURE_HELP)
    _add_exposure(p, motion_required=True)
    p.add_argument("-o", "--output", required=True, metavar="OUT.png", help="output image (.png/.exr)")
    p.set_defaults(func=run_motion_blur)


# --------------------------------------------------------------------------- shared plumbing
def _focus_from_pixel(tree, x: float, y: float) -> float:
    """View depth (along the optical axis) of the tree's root hit at pixel (x, y)."""
    import numpy as np

    from specwarp.apps.rig import AppError

    cam = tree.camera
    if not (0 <= x < cam.width and 0 <= y < cam.height):
        raise AppError(f"focus_at: expected a pixel inside {cam.width}x{cam.height}, got ({x}, {y})")
    i, j = int(x), int(y)
    d = tree.nodes["D"]
    z = float(d.z[j, i])
    if not d.valid[j, i] or not math.isfinite(z):
        raise AppError(f"focus_at: pixel ({i}, {j}) has no finite root depth (sky or invalid)")
    ray = cam.ray(i + 0.5, j + 0.5)[1]
    return float(z * np.dot(ray, cam.forward))


def _exposure(args, tree):
    from specwarp.camera import Camera
    from specwarp.apps.rig import AppError, Exposure

    aperture = 0.0 if args.aperture is None else args.aperture
    focus = args.focus_distance
    if args.focus_at is not None:
        if focus is not None:
            raise AppError("focus_distance: give --focus-distance or --focus-at, not both")
        focus = _focus_from_pixel(tree, *args.focus_at)
    if (args.aperture or 0) > 0 and focus is None:
        raise AppError("focus_distance: --aperture needs --focus-distance F or --focus-at X Y")
    end = None
    if args.end_camera is not None:
        end = Camera.load(args.end_camera)
        if end.shape != tree.camera.shape:
            raise AppError(f"end_camera: expected the ray tree's size {tree.camera.width}x{tree.camera.height}, "
                           f"got {end.width}x{end.height} in {args.end_camera}")
    effects = aperture > 0 or end is not None
    samples = args.samples if args.samples is not None else (16 if effects else 1)
    return Exposure(samples=samples, aperture=aperture, focus_distance=focus, end_camera=end, shutter=tuple(args.shutter))


def _load(args):
    from specwarp.raytree import RayTree
    from specwarp.apps.rig import AppError

    if not os.path.isfile(args.tree):
        raise AppError(f"tree: no such file {args.tree!r}")
    return RayTree.load(args.tree)


def _warper(tree, warps: int = 1):
    """The client for the tree's size; with several warps the ``dr.freeze`` replay
    (``Warper(frozen=True)``: recorded on the first warp, no tracing on the others)."""
    from specwarp.client import Warper

    return Warper(tree.camera.width, tree.camera.height, frozen=warps > 1)


class _Progress:
    """A rich progress bar over the sample warps (stderr), silent with --json."""

    def __init__(self, total: int, label: str, quiet: bool) -> None:
        self.quiet = quiet or total < 2
        self.total, self.label = total, label

    def __enter__(self):
        if not self.quiet:
            from rich.progress import Progress

            self._p = Progress(transient=True, console=_stderr_console())
            self._p.__enter__()
            self._t = self._p.add_task(self.label, total=self.total)
        return self

    def step(self) -> None:
        if not self.quiet:
            self._p.advance(self._t)

    def __exit__(self, *exc):
        if not self.quiet:
            self._p.__exit__(*exc)
        return False


def _stderr_console():
    from rich.console import Console

    return Console(stderr=True)


def _report(args, command: str, outputs: list[str], info: dict) -> None:
    info = {"command": command, "outputs": outputs, **info}
    if args.stats:
        with atomic_open(args.stats, "w", "stats") as f:
            json.dump(info, f, indent=2)
    if args.json:
        print(json.dumps(info, indent=2))
        return
    from rich.console import Console
    from rich.table import Table

    t = Table(title=f"specwarp {command}", show_header=False)
    for k, v in info.items():
        if k == "outputs":
            v = "\n".join(v)
        elif isinstance(v, float):
            v = f"{v:.4g}"
        t.add_row(k, str(v))
    Console().print(t)


def _exposure_info(ex, n_images: int, seconds: float, method: str, solver: str, warp_ms: list[float],
                   results=None) -> dict:
    import numpy as np

    conv: dict[str, float] = {}
    for r in results or []:
        for k, v in r.converged.items():
            conv[k] = conv.get(k, 0.0) + v / len(results)
    return {
        "method": method,
        "solver": solver,
        "samples": ex.samples,
        "aperture": ex.aperture,
        "focus_distance": ex.focus_distance,
        "motion": ex.end_camera is not None,
        "shutter": list(ex.shutter),
        "images": n_images,
        "warps": len(warp_ms),
        "seconds": seconds,
        "median_warp_ms": float(np.median(warp_ms)) if warp_ms else 0.0,
        "converged": {k: round(v, 4) for k, v in conv.items()},
    }


def _run_rig(args, tree, offsets, convergence, label: str):
    """Prepare once, then one exposure per eye offset, with a progress bar over all warps."""
    from specwarp.apps.views import check_method, eye_exposures

    check_method(args.method, args.solver)
    ex = _exposure(args, tree)
    warper = _warper(tree, len(offsets) * ex.samples)
    t0 = time.perf_counter()
    with _Progress(len(offsets) * ex.samples, label, args.json) as bar:
        results = eye_exposures(warper, tree, offsets, exposure=ex, convergence=convergence, method=args.method,
                                solver=args.solver, on_sample=bar.step)
    seconds = time.perf_counter() - t0
    ms = [m for r in results for m in r.warp_ms]
    return ex, results, seconds, ms


def _check_outputs(*pairs) -> None:
    from specwarp.apps.images import check_output_path

    for name, path in pairs:
        if path is not None:
            check_output_path(name, path)


# --------------------------------------------------------------------------- commands
def run_stereo(args) -> int:
    from specwarp.apps.images import anaglyph, save_image, side_by_side
    from specwarp.apps.rig import AppError, eye_offsets
    from specwarp.apps.views import check_rig_extent

    if args.output is None and args.side_by_side is None and args.anaglyph is None:
        raise AppError("output: give -o LEFT RIGHT, --side-by-side or --anaglyph")
    _check_outputs(*(("output", o) for o in (args.output or [])), ("side_by_side", args.side_by_side), ("anaglyph", args.anaglyph))
    offs = eye_offsets(args.ipd, args.eye)
    tree = _load(args)
    check_rig_extent("ipd", args.ipd, tree)
    ex, (left, right), seconds, ms = _run_rig(args, tree, offs, args.convergence, "stereo")
    outputs = []
    if args.output:
        save_image(args.output[0], left.image)
        save_image(args.output[1], right.image)
        outputs += list(args.output)
    if args.side_by_side:
        save_image(args.side_by_side, side_by_side(left.image, right.image))
        outputs.append(args.side_by_side)
    if args.anaglyph:
        save_image(args.anaglyph, anaglyph(left.image, right.image))
        outputs.append(args.anaglyph)
    info = {"ipd": args.ipd, "eye": args.eye, "convergence": args.convergence,
            **_exposure_info(ex, 2, seconds, args.method, args.solver, ms, [left, right])}
    _report(args, "stereo", outputs, info)
    return 0


def run_multiview(args) -> int:
    from specwarp.apps.images import quilt, quilt_grid, save_image
    from specwarp.apps.rig import AppError, check_count, multiview_offsets
    from specwarp.apps.views import check_rig_extent

    offs = multiview_offsets(args.views, args.baseline)
    if args.quilt is not None:
        _check_outputs(("quilt", args.quilt))
        if args.quilt_cols is not None:
            check_count("quilt_cols", args.quilt_cols, 1, args.views)
    if os.path.exists(args.output) and not os.path.isdir(args.output):
        raise AppError(f"output: {args.output!r} exists and is not a folder")
    tree = _load(args)
    check_rig_extent("baseline", args.baseline, tree)
    if args.quilt is not None:
        cols, rows = quilt_grid(args.views, args.quilt_cols)
        if cols * tree.camera.width > QUILT_MAX_SIDE or rows * tree.camera.height > QUILT_MAX_SIDE:
            raise AppError(f"quilt: expected at most {QUILT_MAX_SIDE} px a side, got "
                           f"{cols * tree.camera.width}x{rows * tree.camera.height}; use fewer views or --quilt-cols")
    ex, results, seconds, ms = _run_rig(args, tree, offs, args.convergence, "multiview")
    os.makedirs(args.output, exist_ok=True)
    outputs = []
    for i, r in enumerate(results):
        p = os.path.join(args.output, f"view_{i:03d}.png")
        save_image(p, r.image)
        outputs.append(p)
    if args.quilt:
        save_image(args.quilt, quilt([r.image for r in results], args.quilt_cols))
        outputs.append(args.quilt)
    info = {"views": args.views, "baseline": args.baseline, "convergence": args.convergence,
            **_exposure_info(ex, len(results), seconds, args.method, args.solver, ms, results)}
    _report(args, "multiview", outputs if len(outputs) <= 8 else outputs[:3] + ["..."] + outputs[-2:], info)
    return 0


def _run_single(args, command: str) -> int:
    from specwarp.apps.images import save_image
    from specwarp.apps.views import check_rig_extent

    _check_outputs(("output", args.output))
    tree = _load(args)
    ex = _exposure(args, tree)
    if ex.has_lens:
        check_rig_extent("aperture", ex.aperture, tree)
    ex_, (res,), seconds, ms = _run_rig(args, tree, [0.0], None, command)
    save_image(args.output, res.image)
    _report(args, command, [args.output], _exposure_info(ex_, 1, seconds, args.method, args.solver, ms, [res]))
    return 0


def run_dof(args) -> int:
    from specwarp.apps.rig import check_positive

    check_positive("aperture", args.aperture)
    return _run_single(args, "dof")


def run_motion_blur(args) -> int:
    return _run_single(args, "motion-blur")


if __name__ == "__main__":  # pragma: no cover
    from specwarp.cli import main

    sys.exit(main(["stereo", *sys.argv[1:]]))
