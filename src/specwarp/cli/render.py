"""``specwarp scenes`` and ``specwarp render``: list the built-in scenes; render a ray tree and its
ground truth."""
from __future__ import annotations

import json
import os
import warnings

from specwarp.errors import SpecwarpError

RENDER_DESCRIPTION = """\
Render the RGBZ ray tree of one view of a scene (docs/conventions.md §3: nodes D, R, T, ... with radiance, ray
length Z, validity, material index and the camera) into one multi-layer OpenEXR file, and optionally
the ground-truth composite image D + w_R·R + w_T·T of that view.

SCENE is a built-in name (see `specwarp scenes`) or a Mitsuba 3 XML file (its sensor is the default
camera, its emitters light it).

examples:
  specwarp render pool -o pool.exr --composite pool.png
  specwarp render chrome-sphere --width 320 --height 180 --depth 2 -o sphere.exr
  specwarp render pool --save-camera cam.json -o a.exr      # then edit cam.json and
  specwarp render pool --camera cam.json -o b.exr --composite b.exr
  specwarp render my_scene.xml --gi --spp 64 -o tree.exr
"""


class OutputError(SpecwarpError, ValueError):
    """An output path of ``specwarp render`` cannot be written."""


def register(sub) -> None:
    from specwarp.cli import add_command
    from specwarp.cli import options as opt

    p = add_command(sub, "scenes", help="list the built-in scenes with a one-line description each")
    p.set_defaults(func=run_scenes)

    p = add_command(sub, "render", help="render a ray tree (EXR) and/or the ground-truth image of a view", description=RENDER_DESCRIPTION)
    p.add_argument("scene", metavar="SCENE", type=opt.scene, help="built-in scene name or a Mitsuba 3 XML file")
    p.add_argument("--camera", metavar="CAM.json", help="camera.json to render (default: the scene's default view)")
    p.add_argument("--width", type=opt.pixels, default=None, help="image width in pixels (default 640, or the camera file's)")
    p.add_argument("--height", type=opt.pixels, default=None, help="image height in pixels (default 360, or the camera file's)")
    p.add_argument("--depth", type=opt.integer(1, 4), default=1, help="ray-tree depth: 1 = D, R, T (the paper); up to 4 (default 1)")
    p.add_argument("--spp", type=opt.integer(1, 4096), default=1, help="samples per pixel for --gi (and for area/environment light of XML scenes)")
    p.add_argument("--gi", action="store_true", help="add path-traced diffuse global illumination (noisy; replaces the ambient term)")
    p.add_argument("--seed", type=opt.seed, default=0, help="sampler seed, 0..2^32-1 (renders are deterministic per seed; default 0)")
    p.add_argument("-o", "--output", metavar="TREE.exr", help="write the ray tree here (multi-layer OpenEXR)")
    p.add_argument("--composite", metavar="GT.png|GT.exr", help="write the ground-truth composite (PNG: sRGB 8-bit; EXR: linear float)")
    p.add_argument("--save-camera", metavar="CAM.json", help="write the camera used to this camera.json")
    p.set_defaults(func=run_render)


def run_scenes(args) -> int:
    from specwarp.server import scenes

    d = scenes.describe_builtins()
    x = scenes.describe_xml_scenes()
    if args.json:
        print(json.dumps([{"name": k, "description": v, "scale": scenes.BUILTINS[k].scale} for k, v in d.items()]
                         + [{"name": k, "description": v, "xml": scenes.xml_scene_path(k)} for k, v in x.items()], indent=2))
        return 0
    from rich.console import Console
    from rich.table import Table

    t = Table(title="built-in scenes (specwarp render NAME)")
    t.add_column("name", style="bold")
    t.add_column("description")
    for k, v in d.items():
        t.add_row(k, v)
    for k, v in x.items():
        t.add_row(k, f"{v} ({os.path.relpath(scenes.xml_scene_path(k))})")
    Console().print(t)
    return 0


def _check_out(path: str | None, exts: tuple[str, ...], option: str) -> None:
    if path is None:
        return
    ext = os.path.splitext(path)[1].lower()
    if ext not in exts:
        raise OutputError(f"{option}: expected a file name ending in {' or '.join(exts)}, got {path!r}")
    from specwarp.atomic import check_writable

    check_writable(path, option)  # a real probe in the folder (root, read-only mounts, ENOTDIR)


def _camera(args, scene):
    """The view: --camera (resized by --width/--height) or the scene's default camera."""
    from specwarp.camera import Camera
    from specwarp.cli import options as opt
    from specwarp.errors import CameraError

    if args.camera:
        cam = Camera.load(args.camera)
        if args.width or args.height:
            cam = cam.with_size(args.width or cam.width, args.height or cam.height)
        if max(cam.width, cam.height) > opt.MAX_SIDE:  # the one size rule, also for camera files
            raise CameraError(f"--camera: {cam.width}x{cam.height} in {args.camera} exceeds {opt.MAX_SIDE} px a side")
    else:
        nw, nh = scene.native_size or (640, 360)  # an XML sensor's film size, else 640x360
        cam = scene.default_camera(args.width or nw, args.height or nh)
    return cam


def _write(args, res, cam) -> list[str]:
    """Write the outputs asked for; the paths written."""
    from specwarp.errors import CameraError

    written = []
    if args.output:
        res.tree.save(args.output)
        written.append(args.output)
    if args.composite:
        from specwarp.imageio import save_image

        save_image(args.composite, res.composite)
        written.append(args.composite)
    if args.save_camera:
        try:
            cam.save(args.save_camera)
        except OSError as e:
            raise CameraError(f"--save-camera: cannot write {args.save_camera} ({e.strerror})") from None
        written.append(args.save_camera)
    return written


def run_render(args) -> int:
    from specwarp.errors import SceneError

    if not (args.output or args.composite or args.save_camera):
        raise SceneError("output: give at least one of -o TREE.exr, --composite GT.png|GT.exr, --save-camera CAM.json")
    _check_out(args.output, (".exr",), "-o/--output")
    _check_out(args.composite, (".png", ".exr"), "--composite")
    _check_out(args.save_camera, (".json",), "--save-camera")
    if args.width and args.height:  # sizes given: refuse before loading anything (render() checks again)
        from specwarp.memory import check as check_memory

        check_memory("render", args.width, args.height, args.depth, field="--width/--height")

    from specwarp.server import load_scene, render

    from rich.console import Console
    from rich.progress import BarColumn, TextColumn, TimeElapsedColumn

    from specwarp.progress import Progress

    console = Console(stderr=True)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        scene = load_scene(args.scene)
    for w in caught:
        console.print(f"[yellow]warning:[/] {w.message}")
    cam = _camera(args, scene)

    with Progress(TextColumn("[bold]render[/] {task.description}"), BarColumn(), TextColumn("{task.completed}/{task.total} nodes"),
                  TimeElapsedColumn(), console=console, transient=args.json, disable=args.json) as prog:
        task = prog.add_task(f"{scene.name} {cam.width}x{cam.height} depth {args.depth}", total=None)

        def progress(done: int, total: int) -> None:
            prog.update(task, completed=done, total=total)

        res = render(scene, cam, depth=args.depth, spp=args.spp, gi=args.gi, seed=args.seed, progress=progress)
    written = _write(args, res, cam)
    summary = {
        "scene": scene.name,
        "width": cam.width,
        "height": cam.height,
        "depth": args.depth,
        "spp": args.spp,
        "gi": bool(args.gi),
        "seconds": round(res.seconds, 3),
        "nodes": {p: round(float(n.valid.mean()), 4) for p, n in res.tree.nodes.items()},
        "written": written,
    }
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        cov = ", ".join(f"{p} {100 * v:.0f}%" for p, v in summary["nodes"].items())
        console.print(f"rendered {scene.name} {cam.width}x{cam.height} in {res.seconds:.2f} s (valid: {cov}); wrote {', '.join(written)}")
    return 0
