"""``specwarp eval``: scenes × motions × methods against ground truth, written to a results folder.

Folder layout (``--out DIR``)::

    DIR/results.json      everything below, machine-readable (schema: RESULTS_SCHEMA / docs/evaluation.md)
    DIR/results.md        the summary table and one row per case and method
    DIR/index.html        the tables and every figure on one page (open it in a browser)
    DIR/figures/<scene>_<motion>_grid.png   naive | ours (gd, gn) | ground truth over ꟻLIP maps (Fig. 7)
    DIR/figures/<scene>_<motion>_flow.png   colour-wheel flows of every node (ours-gn)
    DIR/figures/convergence_<scene>_<motion>.png   Δ over solver iterations (Fig. 8)
    DIR/figures/sweep_<scene>_<motion>.png  quality versus motion magnitude per method

``results.json``::

    {"format": "specwarp-eval", "version": 1, "created": ISO time, "command": argv,
     "machine": {backend, drjit, mitsuba, llvm_version, cpu, cpu_count, ...},
     "settings": {"width", "height", "depth", "spp", "methods": [...], "repeats"},
     "metrics_convention": "...",
     "cases": [{"id": "scene/motion", "scene", "motion", "magnitude", "unit",
                "start_camera": camera.json, "end_camera": camera.json,
                "render_s": {"tree", "ground_truth"}, "prepare_ms", "spec_fraction",
                "methods": {label: {"psnr", "ssim", "flip", "psnr_spec", "ssim_spec", "flip_spec",
                                    "spec_fraction", "timings_ms": {stage: ms}, "total_ms", "wall_ms",
                                    "converged": {node: fraction}, "holes": {node: fraction},
                                    "iterations": {node: mean}}},
                "figures": {"grid": path, "flow": path}}],
     "summary": {label: {"psnr", "psnr_spec", "ssim", "ssim_spec", "flip", "flip_spec", "total_ms", "cases"}},
     "per_scene": {scene: {label: {"psnr", "psnr_spec", "flip_spec"}}},
     "sweeps": [{"scene", "motion", "unit", "magnitudes": [...], "methods": {label: [metrics dict...]},
                 "figure": path}],
     "convergence": [{"scene", "motion", "magnitude", "node", "available": bool, "reason"?,
                      "marked_pixels": [[x, y], ...],
                      "solvers": {solver: {"k", "median_deg", "p90_deg", "fraction_below_eps", "pixels"}},
                      "figure"?: path}]}

Metrics with nothing to measure (no specular pixels) are ``null``; paths are relative to ``DIR``.
"""
from __future__ import annotations

import datetime as _dt
import json
import os
import sys
from typing import Any


from . import figures as F
from ..poses import motions as MO
from ..atomic import atomic_open
from .distributed import Job, convergence_of, slim_case
from ..roundtrip import Renderer
from .runner import (EvalError, jsonable, machine, markdown_table, node_table, per_scene, per_scene_table, run_case,
                     summarise_curves, summary, summary_table)

FORMAT = "specwarp-eval"
VERSION = 1
SWEEP_FACTORS = (0.25, 0.5, 1.0, 2.0, 4.0)
METRICS_CONVENTION = (
    "display = sRGB(clip(linear, 0, 1)); PSNR (data range 1, capped at 100 dB), SSIM (scikit-image, "
    "data_range=1, Gaussian σ=1.5), ꟻLIP (LDR, 67 ppd) on display images; *_spec over the pixels whose "
    "ground-truth root has an R or T child"
)
REQUIRED_CASE_KEYS = ("id", "scene", "motion", "magnitude", "unit", "start_camera", "end_camera",
                      "render_s", "prepare_ms", "spec_fraction", "methods", "figures")
REQUIRED_METHOD_KEYS = ("psnr", "ssim", "flip", "psnr_spec", "ssim_spec", "flip_spec", "spec_fraction",
                        "timings_ms", "total_ms", "wall_ms", "converged", "holes", "iterations")


def _stem(*parts: str) -> str:
    """A file-name stem from scene names / XML paths and motion names."""
    import re

    return "_".join(re.sub(r"[^A-Za-z0-9.-]+", "-", os.path.splitext(os.path.basename(p))[0] if p.endswith(".xml") else p)
                    for p in parts)


def parse_motions(spec: str) -> list[tuple[str, float | None]]:
    """``"sideways=0.05,turn,head"`` -> [("sideways", 0.05), ("turn", None), ("head", None)]."""
    out = []
    for it in (s.strip() for s in spec.split(",")):
        if not it:
            continue
        name, _, mag = it.partition("=")
        if name not in MO.MOTIONS:
            raise EvalError(f"motions: expected names among {', '.join(MO.MOTIONS)}, got {name!r}")
        if mag:
            try:
                m = float(mag)
            except ValueError:
                raise EvalError(f"motions: {name}: expected a number after '=', got {mag!r}") from None
            out.append((name, m))
        else:
            out.append((name, None))
    if not out:
        raise EvalError("motions: expected at least one motion")
    return out


def parse_pair(spec: str | None, what: str) -> tuple[str, str, float | None] | None:
    """``"chrome-sphere:sideways=0.1"`` -> (scene, motion, magnitude or None); ``none``/empty -> None."""
    if not spec or spec.lower() == "none":
        return None
    scene, sep, rest = spec.partition(":")
    if not sep or not scene:
        raise EvalError(f"{what}: expected SCENE:MOTION[=MAGNITUDE], got {spec!r}")
    (motion, mag), = parse_motions(rest)
    return scene, motion, mag


def validate_results(doc: dict) -> list[str]:
    """Problems with a ``results.json`` document (empty list = matches the schema above)."""
    errs = []
    for k in ("format", "version", "created", "machine", "settings", "cases", "summary", "sweeps", "convergence"):
        if k not in doc:
            errs.append(f"missing key {k}")
    if doc.get("format") != FORMAT:
        errs.append(f"format: expected {FORMAT}")
    for i, c in enumerate(doc.get("cases", [])):
        for k in REQUIRED_CASE_KEYS:
            if k not in c:
                errs.append(f"cases[{i}]: missing {k}")
        for m, r in c.get("methods", {}).items():
            for k in REQUIRED_METHOD_KEYS:
                if k not in r:
                    errs.append(f"cases[{i}].methods.{m}: missing {k}")
            for k in ("psnr", "ssim", "flip"):
                if not isinstance(r.get(k), (int, float)):
                    errs.append(f"cases[{i}].methods.{m}.{k}: expected a number")
    return errs


def run_eval(*, scenes: list[str], motions: list[tuple[str, float | None]], methods: list[str], width: int,
             height: int, depth: int = 1, spp: int = 1, out: str, sweep: tuple[str, str] | None = None,
             sweep_factors=SWEEP_FACTORS, convergence: tuple[str, str] | None = None, repeats: int = 2,
             figures: bool = True, console=None, quiet: bool = False, workers: int | None = None,
             ray_address: str | None = None, environment: str = "ambient") -> dict:
    """Run the evaluation and write the results folder; returns the ``results.json`` document.

    With ``workers`` (a local Ray instance of that many CPUs) or ``ray_address`` (an existing cluster),
    every case, sweep point and the convergence run is a Ray task (:mod:`.distributed`); the results
    are the serial run's but for the timings."""
    from rich.progress import BarColumn, MofNCompleteColumn, TextColumn, TimeElapsedColumn

    from ..progress import Progress

    os.makedirs(os.path.join(out, "figures"), exist_ok=True)
    renderer = Renderer(depth=depth, spp=spp, environment=environment)
    for s in scenes:
        renderer.scene(s)  # fail early on an unknown scene name
    if sweep and sweep[0] not in scenes:
        renderer.scene(sweep[0])
    doc = _new_doc(scenes, motions, methods, width, height, depth, spp, repeats, environment)
    jobs, sweep, convergence = _jobs(scenes, motions, methods, repeats, environment, sweep, sweep_factors, convergence)
    with Progress(TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                  TextColumn("{task.fields[step]}"), console=console, transient=True, disable=quiet) as prog:
        task = prog.add_task("eval", total=len(jobs), step="")
        if workers is not None or ray_address is not None:  # Ray tasks (imported only here)
            outs = _run_on_ray(jobs, workers, ray_address, width, height, depth, spp, doc, prog, task)
        else:
            outs = _run_serial(jobs, renderer, width, height, prog, task)
        prog.update(task, description="figures", step="")
        outs = iter(outs)
        for scene in scenes:
            for motion, _ in motions:
                doc["cases"].append(_case_entry(next(outs), scene, motion, out, figures))
        if sweep:
            doc["sweeps"].append(_sweep_entry(outs, sweep, methods, out, figures))
        if convergence:
            doc["convergence"].append(_convergence_entry(next(outs), convergence, out, figures))
    doc["summary"] = summary(doc["cases"], methods)
    doc["per_scene"] = per_scene(doc["cases"], methods)
    doc = jsonable(doc)
    with atomic_open(os.path.join(out, "results.json"), "w") as f:
        json.dump(doc, f, indent=1)
    with atomic_open(os.path.join(out, "results.md"), "w") as f:
        f.write(results_markdown(doc))
    write_html(out, doc)
    return doc


def _new_doc(scenes, motions, methods, width, height, depth, spp, repeats, environment) -> dict[str, Any]:
    """The ``results.json`` document before any case (module doc)."""
    return {
        "format": FORMAT, "version": VERSION,
        "created": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "command": ["specwarp", *sys.argv[1:]] if sys.argv and "specwarp" in sys.argv[0] else sys.argv,
        "machine": machine(),
        "settings": {"width": width, "height": height, "depth": depth, "spp": spp, "methods": methods,
                     "environment": environment,
                     "repeats": repeats, "scenes": scenes,
                     "motions": [{"name": n, "magnitude": m} for n, m in motions]},
        "metrics_convention": METRICS_CONVENTION,
        "cases": [], "summary": {}, "sweeps": [], "convergence": [],
    }


def _jobs(scenes, motions, methods, repeats, environment, sweep, sweep_factors, convergence):
    """The jobs, in the order of the results: every case, then the sweep's cases, then convergence.
    Returns ``(jobs, sweep, convergence)`` with the magnitudes resolved: ``sweep`` as
    ``(scene, motion, [magnitudes])``, ``convergence`` as ``(scene, motion, magnitude)`` (or None)."""
    jobs = [Job("case", scene, motion, mag, tuple(methods), repeats, "ours-gn", environment)
            for scene in scenes for motion, mag in motions]
    if sweep:
        sw_scene, sw_motion, base = sweep
        base = MO.MOTIONS[sw_motion].default if base is None else base
        sweep = (sw_scene, sw_motion, [base * f for f in sweep_factors])
        jobs += [Job("case", sw_scene, sw_motion, mag, tuple(methods), 1, None, environment) for mag in sweep[2]]
    if convergence:
        cv_scene, cv_motion, cmag = convergence
        convergence = (cv_scene, cv_motion, MO.MOTIONS[cv_motion].default if cmag is None else cmag)
        jobs.append(Job("convergence", *convergence, environment=environment))
    return jobs, sweep, convergence


def _run_on_ray(jobs, workers, ray_address, width, height, depth, spp, doc, prog, task) -> list:
    from .distributed import RayJobs

    rj = RayJobs(workers, ray_address)
    doc["machine"]["cluster"] = rj.info
    prog.update(task, description=f"eval on Ray ({rj.info['cpus']:g} CPUs, {rj.info['nodes']} node(s))")
    try:
        return rj.run(jobs, width, height, depth, spp, on_done=lambda j: prog.advance(task))
    finally:
        rj.close()


def _run_serial(jobs, renderer, width, height, prog, task) -> list:
    """Every job in this process; the convergence reuses its case's prepared tree."""
    outs = []
    keep: dict = {}
    warpers: dict = {}
    for j in jobs:
        prog.update(task, description=f"{'convergence ' if j.kind == 'convergence' else ''}{j.scene} / {j.motion}")
        step = lambda s: prog.update(task, step=s)  # noqa: E731
        if j.kind == "convergence":
            case = keep.get((j.scene, j.motion, j.magnitude)) or run_case(
                renderer, warpers, j.scene, j.motion, j.magnitude, ["ours-gn"], width, height, repeats=1,
                flows_for=None)
            outs.append(convergence_of(case))
        else:
            case = run_case(renderer, warpers, j.scene, j.motion, j.magnitude, list(j.methods), width, height,
                            repeats=j.repeats, flows_for=j.flows_for, on_step=step)
            if j.flows_for is not None:
                keep[(j.scene, j.motion, case["magnitude"])] = case
            outs.append(slim_case(case))
        prog.advance(task)
    return outs


def _case_entry(case: dict, scene: str, motion: str, out: str, figures: bool) -> dict:
    """A case's ``results.json`` entry, with its comparison grid and flow figures written."""
    cj = case["json"]
    cj["figures"] = {}
    if not figures:
        return cj
    stem = _stem(scene, motion)
    imgs = {m: v for m, v in case["images"].items() if m in ("naive", "ours-gd", "ours-gn")}
    if imgs:
        p = os.path.join("figures", f"{stem}_grid.png")
        F.comparison_grid(os.path.join(out, p), case["ref"], imgs, case["mask"], case["metrics"],
                          title=f"{scene}: {MO.describe(motion, case['magnitude'])}",
                          order=("naive", "ours-gd", "ours-gn"))
        cj["figures"]["grid"] = p
    fr = case["flows"]
    if fr is not None:
        p = os.path.join("figures", f"{stem}_flow.png")
        F.flow_figure(os.path.join(out, p), fr["flows"], fr["valid"],
                      title=f"{scene}: {fr['label']} backward flows (new pixel → old pixel)")
        cj["figures"]["flow"] = p
    return cj


def _sweep_entry(outs, sweep, methods: list[str], out: str, figures: bool) -> dict:
    """Quality versus magnitude: the next ``len(magnitudes)`` results of ``outs``, and its plot."""
    sw_scene, sw_motion, sw_mags = sweep
    sw = {"scene": sw_scene, "motion": sw_motion, "unit": MO.MOTIONS[sw_motion].unit, "magnitudes": sw_mags,
          "methods": {m: [] for m in methods}}
    pts: dict[str, list] = {m: [] for m in methods}
    for mag in sw_mags:
        case = next(outs)
        for m in methods:
            met = case["json"]["methods"][m]
            sw["methods"][m].append({x: met[x] for x in ("psnr", "ssim", "flip", "psnr_spec", "ssim_spec", "flip_spec")})
            pts[m].append((mag, met))
    if figures:
        p = os.path.join("figures", f"sweep_{_stem(sw_scene, sw_motion)}.png")
        F.sweep_plot(os.path.join(out, p), pts, f"{sw_motion} magnitude ({MO.MOTIONS[sw_motion].unit})",
                     title=f"{sw_scene}: quality versus motion magnitude")
        sw["figure"] = p
    return sw


def _convergence_entry(c: dict, convergence, out: str, figures: bool) -> dict:
    """Solver convergence (Fig. 8): the entry and its plot."""
    cv_scene, cv_motion, cmag = convergence
    node, cv = c["node"], c["cv"]
    entry: dict[str, Any] = {"scene": cv_scene, "motion": cv_motion, "magnitude": cmag, "node": node}
    if cv is None:
        entry.update(available=False, reason="the client exposes no iteration cap / per-pixel Δ")
        return entry
    entry.update(available=True, solvers=summarise_curves(cv["curves"]), marked_pixels=cv["pixels"])
    if figures:
        p = os.path.join("figures", f"convergence_{_stem(cv_scene, cv_motion)}.png")
        F.convergence_plot(os.path.join(out, p), cv["curves"], cv["pixels"], c["ref"],
                           title=f"{cv_scene}: Δ of node {node} over solver iterations")
        entry["figure"] = p
    return entry


def results_markdown(doc: dict) -> str:
    """``results.md``: the summary, per-scene tables, every case, sweeps and solver convergence."""
    s = doc["settings"]
    mach = doc["machine"]
    ps = doc.get("per_scene", {})
    txt = [f"# specwarp eval — {s['width']}×{s['height']}, tree depth {s['depth']}, {s['spp']} spp\n\n",
           f"Machine: {mach.get('cpu', '?')} ({mach.get('cpu_count')} cores), backend {mach.get('backend')}, "
           f"Dr.Jit {mach.get('drjit')}, Mitsuba {mach.get('mitsuba')}. {doc['created']}.\n\n",
           f"Metrics: {doc['metrics_convention']}. Warp ms: the client's synchronised per-stage times summed, "
           "warm (the last of the repeated calls).\n\n",
           "## Mean over all cases\n\n", summary_table(doc["summary"]),
           "\n## PSNR over the specular pixels (dB), mean over each scene's motions\n\n",
           per_scene_table(ps, s["methods"], "psnr_spec"),
           "\n## PSNR over the whole image (dB), mean over each scene's motions\n\n",
           per_scene_table(ps, s["methods"], "psnr"),
           "\n## Per case\n\n", markdown_table(doc["cases"], s["methods"])]
    nt = node_table(doc["cases"], s["methods"])
    if nt:
        txt += ["\n## Per node (each node's own warped colour against the renderer's tree of the new view)\n\n",
                "PSNR over the pixels where both have the node; found % = share of the renderer's pixels of that node "
                "where the warp found it (before hole filling).\n\n", nt]
    for sw in doc.get("sweeps", []):
        txt.append(f"\n## Sweep: {sw['scene']} / {sw['motion']} ({sw['unit']}), PSNR over the specular pixels (dB)\n\n")
        txt.append("| method | " + " | ".join(f"{m:g}" for m in sw["magnitudes"]) + " |\n")
        txt.append("|---|" + "---:|" * len(sw["magnitudes"]) + "\n")
        for m, rows in sw["methods"].items():
            vals = " | ".join("–" if r["psnr_spec"] is None else f"{r['psnr_spec']:.2f}" for r in rows)
            txt.append(f"| {m} | {vals} |\n")
    for cv in doc.get("convergence", []):
        txt.append(f"\n## Solver convergence: {cv['scene']} / {cv['motion']} {cv.get('magnitude', '')}, node {cv['node']}\n\n")
        if not cv.get("available"):
            txt.append(f"not available: {cv.get('reason')}\n")
            continue
        ks = next(iter(cv["solvers"].values()))["k"]
        txt.append("| solver | " + " | ".join(f"k={k}" for k in ks) + " |\n|---|" + "---:|" * len(ks) + "\n")
        for sname, d in cv["solvers"].items():
            txt.append(f"| {sname} median Δ° | " + " | ".join("–" if v is None else f"{v:.3f}" for v in d["median_deg"]) + " |\n")
            txt.append(f"| {sname} % Δ<1° | " + " | ".join(f"{100 * v:.0f}" for v in d["fraction_below_eps"]) + " |\n")
        txt.append("\nk is the client's iteration cap (`Warper.max_iter`); Δ is read at the same pixels for every k; "
                   "pixels the solver leaves undefined count as not below 1°.\n")
    return "".join(txt)


def write_html(out: str, doc: dict) -> str:
    """``index.html``: every case's figure (naive | ours | ground truth over ꟻLIP maps) and flows,
    after the tables of ``results.md``, the sweeps and the convergence figure."""
    from . import html as H

    sections = [H.markdown_to_html(results_markdown(doc))]
    for sw in doc.get("sweeps", []):
        if sw.get("figure"):
            sections += [f"<h2>Quality versus motion magnitude: {sw['scene']} / {sw['motion']}</h2>",
                         H.figure(sw["figure"])]
    for cv in doc.get("convergence", []):
        if cv.get("figure"):
            sections += [f"<h2>Solver convergence: {cv['scene']} / {cv['motion']}, node {cv['node']}</h2>",
                         H.figure(cv["figure"])]
    cases = [c for c in doc.get("cases", []) if c.get("figures")]
    if cases:
        sections.append("<h2>Every case</h2>")
    for c in cases:
        figs = c["figures"]
        items = [(figs[k], cap) for k, cap in (("grid", "naive | ours | ground truth, over ꟻLIP error maps"),
                                              ("flow", "flows of every node (ours-gn)")) if k in figs]
        sections += [f"<h3>{c['id']}</h3>", H.row(items)]
    return H.write_index(out, "specwarp eval", sections)
