"""``specwarp demo``: the first thing to run. One ray tree of the ``pool`` scene, a short head motion,
and for every pose of it the naive depth warp, our warp and the ground truth, side by side.

Writes to ``--out`` (default ``results/demo``)::

    report.md             what you are looking at, the metrics table, timings
    index.html            the same with the images on one page (open it in a browser)
    side_by_side.gif      the animation: naive | ours | ground truth, one frame per pose
    comparison.png        the last pose as the paper's Fig. 7 (images over ꟻLIP error maps)
    metrics.md, metrics.json
    tree.exr              the one ray tree everything is warped from (pose 0)
    trajectory.json       the head-motion poses (timestamped cameras)
    frames/pose_<i>_{naive,ours,truth}.png
"""
from __future__ import annotations

import datetime as _dt
import json
import os
import time

import numpy as np

from . import figures as F
from .. import metrics as M
from ..poses import motions as MO
from ..poses.trajectory import save_trajectory
from .. import guardband as G
from ..guardband import DEFAULT_GUARD_BAND
from ..roundtrip import Renderer, jsonable, warp_and_score
from .runner import machine
from ..atomic import atomic_open

DEMO_SCENE = "pool"
DEMO_MOTION = "head"
FILES = ("report.md", "index.html", "side_by_side.gif", "comparison.png", "metrics.md", "metrics.json", "tree.exr", "trajectory.json")


def run_demo(*, width: int = 640, height: int = 360, poses: int = 6, out: str = "results/demo",
             scene: str = DEMO_SCENE, magnitude: float = 1.0, solver: str = "gn", console=None,
             quiet: bool = False, guard_band: float = DEFAULT_GUARD_BAND) -> dict:
    """Run the demo; returns the metrics document (also written to ``metrics.json``).

    ``guard_band``: the tree is rendered with that overscan margin (:mod:`specwarp.guardband`) and
    warped to the displayed camera; with a margin, ours is also warped from a tree without one
    (the ``ours-no-guard`` columns) and both are scored on the border region too."""
    from rich.progress import BarColumn, MofNCompleteColumn, TextColumn, TimeElapsedColumn

    from ..progress import Progress

    from ..client import Warper

    guard_band = G.check_fraction(guard_band, "guard-band")

    t_start = time.perf_counter()
    os.makedirs(os.path.join(out, "frames"), exist_ok=True)
    renderer = Renderer(depth=1, spp=1)
    sc = renderer.scene(scene)
    cams = MO.make(DEMO_MOTION, sc, magnitude, steps=poses, width=width, height=height)
    ts = MO.times(DEMO_MOTION, poses)
    save_trajectory(os.path.join(out, "trajectory.json"), cams, ts)
    ours = f"ours-{solver}"
    rows, frames = [], []
    with Progress(TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                  console=console, transient=True, disable=quiet) as prog:
        task = prog.add_task("render the ray tree at pose 0", total=poses + 1)
        tree_cam = G.overscan(cams[0], guard_band)
        start, t_tree = renderer.render(sc, tree_cam)
        start.tree.save(os.path.join(out, "tree.exr"))
        warper = Warper(tree_cam.width, tree_cam.height)
        prepared = warper.prepare(start.tree)
        plain = None
        if guard_band > 0:  # the same warp from a tree without a guard band, for comparison
            w0 = Warper(width, height)
            plain = (w0, w0.prepare(renderer.render(sc, cams[0])[0].tree))
        prog.advance(task)
        last = None
        for i in range(len(cams)):
            prog.update(task, description=f"pose {i + 1}/{poses}: ground truth + warps")
            row, frame, last = _pose(renderer, sc, warper, prepared, plain, cams, i, ts, ours, solver, out)
            rows.append(row)
            frames.append(frame)
            prog.advance(task)
    F.save_gif(os.path.join(out, "side_by_side.gif"), frames, fps=3.0)
    ref, mask, res = last
    F.comparison_grid(os.path.join(out, "comparison.png"), ref, {"naive": res["naive"].image, "ours": res[ours].image},
                      mask, {"naive": res["naive"].metrics, "ours": res[ours].metrics},
                      title=f"{scene}, head motion, last pose ({1e3 * ts[-1]:.0f} ms after the ray tree)")
    doc = jsonable({
        "format": "specwarp-demo", "version": 1,
        "created": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "machine": machine(),
        "settings": {"scene": scene, "motion": DEMO_MOTION, "magnitude": magnitude, "width": width,
                     "height": height, "poses": poses, "solver": solver, "depth": 1, "spp": 1,
                     "guard_band": guard_band, "tree_size": [tree_cam.width, tree_cam.height]},
        "tree_render_s": t_tree, "poses": rows,
        "seconds_total": time.perf_counter() - t_start,
        "files": list(FILES),
    })
    _write_docs(out, doc, ours, guard_band)
    return doc


def _pose(renderer, sc, warper, prepared, plain, cams, i: int, ts, ours: str, solver: str, out: str):
    """Pose ``i``: its ground truth, the naive and our warps scored against it (whole, specular and
    border region; with a guard band also ours from the tree without one), the frames written.
    Returns ``(row of metrics.json, labelled frame of the GIF, (ref, mask, results))``."""
    cam = cams[i]
    gt, t_gt = renderer.render(sc, cam)
    ref = np.asarray(gt.composite, np.float32)
    mask = gt.tree.root_specular_mask()
    res = {lab: warp_and_score(warper, prepared, cam, lab, ref, mask, repeats=2 if i == 0 else 1)
           for lab in ("naive", ours)}
    border = G.border_mask(gt.positions["D"], gt.tree.nodes["D"].valid, ~np.isfinite(gt.tree.nodes["D"].z), cam, cams[0])
    bmetrics = {lab: (M.psnr(ref, res[lab].image, border) if border.any() else None) for lab in res}
    if plain is not None:
        r0 = warp_and_score(plain[0], plain[1], cam, ours, ref, mask, repeats=1)
        bmetrics["ours-no-guard"] = M.psnr(ref, r0.image, border) if border.any() else None
        bmetrics["ours-no-guard-whole"] = r0.metrics["psnr"]
    for lab, name in (("naive", "naive"), (ours, "ours")):
        F.save_png(os.path.join(out, "frames", f"pose_{i}_{name}.png"), res[lab].image)
    F.save_png(os.path.join(out, "frames", f"pose_{i}_truth.png"), ref)
    frame = F.labelled_row([(f"naive depth warp  t={1e3 * ts[i]:.0f} ms", res["naive"].image),
                            (f"ours ({solver})", res[ours].image), ("ground truth", ref)])
    row = {"pose": i, "t_ms": 1e3 * ts[i], "eye_shift": float(np.linalg.norm(cam.eye - cams[0].eye)),
           "ground_truth_render_s": t_gt, "border_fraction": float(border.mean()),
           "psnr_border": bmetrics,
           **{lab: res[lab].to_json() for lab in res}}
    return row, frame, (ref, mask, res)


def _write_docs(out: str, doc: dict, ours: str, guard_band: float) -> None:
    """metrics.json, metrics.md, report.md and index.html."""
    with atomic_open(os.path.join(out, "metrics.json"), "w") as f:
        json.dump(doc, f, indent=1)
    table = metrics_table(doc, ours)
    with atomic_open(os.path.join(out, "metrics.md"), "w") as f:
        f.write(table)
    if guard_band > 0:
        table += "\n" + guard_table(doc, ours)
        with atomic_open(os.path.join(out, "metrics.md"), "w") as f:
            f.write(table)
    with atomic_open(os.path.join(out, "report.md"), "w") as f:
        f.write(report(doc, table, ours))
    write_html(out, doc, table, ours)


def write_html(out: str, doc: dict, table: str, ours: str) -> str:
    """``index.html``: the GIF, the comparison figure, every pose's frames (naive | ours | ground
    truth) and the report with its table."""
    from . import html as H

    s = doc["settings"]
    poses = [H.row([(f"frames/pose_{r['pose']}_naive.png", f"naive, pose {r['pose']} (t = {r['t_ms']:.0f} ms)"),
                    (f"frames/pose_{r['pose']}_ours.png", f"ours ({s['solver']})"),
                    (f"frames/pose_{r['pose']}_truth.png", "ground truth")]) for r in doc["poses"]]
    sections = [
        H.figure("side_by_side.gif", "side_by_side.gif: naive | ours | ground truth along the head motion"),
        H.figure("comparison.png", "comparison.png: the last pose; bottom row: ꟻLIP error maps (brighter = more "
                                   "visible error) and the specular pixels"),
        "<h2>Metrics</h2>", H.markdown_to_html(table),
        "<h2>Every pose</h2>", *poses,
    ]
    return H.write_index(out, f"specwarp demo: {s['scene']}, head motion", sections, report(doc, table, ours))


def metrics_table(doc: dict, ours: str) -> str:
    f = lambda v, nd=2: "–" if v is None else f"{v:.{nd}f}"  # noqa: E731
    s = ("| pose | t (ms) | PSNR naive | PSNR ours | PSNR spec naive | PSNR spec ours | ꟻLIP spec naive | ꟻLIP spec ours | warp ms ours |\n"
         "|---:|---:|---:|---:|---:|---:|---:|---:|---:|\n")
    for r in doc["poses"]:
        n, o = r["naive"], r[ours]
        s += (f"| {r['pose']} | {r['t_ms']:.0f} | {f(n['psnr'])} | {f(o['psnr'])} | {f(n['psnr_spec'])} | "
              f"{f(o['psnr_spec'])} | {f(n['flip_spec'], 4)} | {f(o['flip_spec'], 4)} | {f(o['total_ms'], 1)} |\n")
    return s


def guard_table(doc: dict, ours: str) -> str:
    """Per pose: the border region's share and PSNR (whole image and border) with and without the guard band."""
    f = lambda v, nd=2: "–" if v is None else f"{v:.{nd}f}"  # noqa: E731
    s = ("| pose | border % | PSNR ours | PSNR ours, no guard band | border PSNR ours | border PSNR ours, no guard band | border PSNR naive |\n"
         "|---:|---:|---:|---:|---:|---:|---:|\n")
    for r in doc["poses"]:
        b = r["psnr_border"]
        s += (f"| {r['pose']} | {100 * r['border_fraction']:.1f} | {f(r[ours]['psnr'])} | {f(b.get('ours-no-guard-whole'))} | "
              f"{f(b.get(ours))} | {f(b.get('ours-no-guard'))} | {f(b.get('naive'))} |\n")
    return s


def report(doc: dict, table: str, ours: str) -> str:
    s = doc["settings"]
    m = doc["machine"]
    return f"""# specwarp demo: the `{s['scene']}` scene under a head motion

**What you are looking at.** The server rendered *one* RGBZ ray tree of the pool (`tree.exr`: the
diffuse node D — tiles seen directly —, the reflection node R and the refraction node T of the water
surface, each with its own depth) at pose 0. The head then keeps moving for
{doc['poses'][-1]['t_ms']:.0f} ms ({s['poses']} poses, `trajectory.json`: about 0.2 m/s sideways and
40°/s of yaw, a typical head). For every pose the client synthesises the new view from that one tree,
without asking the server again, in two ways:

* **naive** (left in `side_by_side.gif`): the finished image warped with its depth, as depth-based
  timewarp does. Reflections and refractions move as if they were painted on the water surface: the
  tiles seen *through* the water and the walls seen *in* it slide with the surface.
* **ours** (middle): every node of the ray tree is warped with its own flow — the diffuse flow for D,
  and for R and T the position in the old image whose reflected / refracted point is seen along the
  new specular ray (solver `{ours.split('-')[1]}`), then holes are filled and the nodes are composited
  with Fresnel weights of the new view.
* **ground truth** (right): the server's render of that pose, for comparison only.

{guard_text(doc)}

`index.html` shows all of it on one page. `comparison.png` shows the last pose with ꟻLIP error maps (brighter = more visible error) and the
specular pixels (water) over which the "spec" metrics are computed. `frames/` holds every image.

## Metrics (against ground truth; display images sRGB(clip(linear)))

{table}
PSNR in dB (higher is better), ꟻLIP in [0, 1] (lower is better); "spec" = pixels whose ground-truth
ray tree has a reflection or refraction. Pose 0 is the tree's own view (a warp to the same pose).

Size {s['width']}×{s['height']}, ray tree rendered in {doc['tree_render_s']:.2f} s; whole demo
{doc['seconds_total']:.1f} s on {m.get('cpu', '?')} ({m.get('cpu_count')} cores), backend {m.get('backend')}.
Warp times are the client's synchronised per-stage times summed; pose 0 is warped twice so that kernel
compilation is not in its time.

Next: `specwarp eval` (all scenes, motions and methods, with figures) and `specwarp bench` (timings).
"""


def guard_text(doc: dict) -> str:
    s = doc["settings"]
    g = s.get("guard_band", 0.0)
    if not g:
        return ("**No guard band** (`--guard-band 0`): the tree covers exactly the displayed view, so the strip a "
                "head turn brings into view is only smeared by hole filling.")
    w, h = s["tree_size"]
    last = doc["poses"][-1]
    return (f"**Guard band.** The tree was rendered {w}×{h}, {w - s['width']} px wider and {h - s['height']} px taller "
            f"than displayed (`--guard-band {g:g}`: {g:.0%} of the width on the left and right, of the height above "
            "and below; same focal length, so a wider field of view), and every pose is warped to the displayed "
            "camera's window of it, as remote-rendering timewarp does. The **border region** of a pose is the set of "
            "its pixels whose visible surface lies outside the pose-0 displayed view: what a tree without a guard "
            f"band never saw ({100 * last['border_fraction']:.1f} % of the last pose, at its leading edge). The second "
            "table scores ours with the guard band against the same warp from a tree without one, over the whole "
            "image and over the border region. `--guard-band 0` turns it off.")
