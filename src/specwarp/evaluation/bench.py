"""``specwarp bench``: per-stage client time on one frame, against the baselines that bound it.

In one run, on the same frame (the ray tree of ``--scene`` at its default camera, warped to the end
pose of ``--motion``), after ``--warmup`` untimed calls (kernel compilation excluded), the median of
``--runs`` synchronised calls of:

* **naive**: the depth warp of the composite (depth-based timewarp);
* **ours-gd**, **ours-gn**: our full warp with each solver (per stage, from the client's synchronised
  ``WarpResult.timings``; the wall time of the whole ``warp`` call is reported next to it);
* **re-render**: the renderer producing the same new view (``render_composite``), what a client would
  have to do without warping;
* **bandwidth floor**: one pass over the ray tree's bytes already in device memory (a Dr.Jit sum over
  all uploaded planes: RGB, Z, validity per node and the material index, float32), the least any
  per-pixel pass over the tree can cost on this machine.

Decoding (``Warper.prepare``: upload, positions, normals, specular positions, old composite) runs once
per *received* tree and the warp once per *displayed* frame; both are timed, per stage. The ratios
divide our warp time by each reference; the paper's Table 1 (GeForce GTX 765M, 2014: 18.37 ms for its
3-node tree) includes decoding, so it is compared with our decode + warp.
"""
from __future__ import annotations

import datetime as _dt
import statistics
import time

import numpy as np

from ..poses import motions as MO
from ..roundtrip import Renderer, jsonable, warp
from .runner import machine

PAPER_TOTAL_MS = 18.37
PAPER_TABLE = [
    ("Decoding", "Diffuse", 0.48), ("", "Normal", 1.01), ("", "Specular", 0.96),
    ("Warp", "Diffuse", 2.49), ("", "Reflection", 4.09), ("", "Refraction", 3.70),
    ("Hole filling", "Diffuse", 1.75), ("", "Reflection", 1.47), ("", "Refraction", 1.24),
    ("Compositing", "", 1.14),
]


def _median(xs):
    return float(statistics.median(xs)) if xs else None


def _sync():
    import drjit as dr

    dr.sync_thread()


def time_warp(warper, prepared, camera, label: str, runs: int, warmup: int) -> dict:
    """Median per-stage ms (client timings) and median wall ms of ``runs`` warm warps."""
    for _ in range(warmup):
        np.asarray(warp(warper, prepared, camera, label).image)
    stages: dict[str, list[float]] = {}
    cpu: dict[str, list[float]] = {}
    walls = []
    for _ in range(runs):
        _sync()
        t0 = time.perf_counter()
        # (the host image is the warp's output; ``WarpResult.image_dr`` is a lazy device view of
        # it, evaluated only where a caller reads it)
        res = warp(warper, prepared, camera, label)
        _sync()
        walls.append((time.perf_counter() - t0) * 1e3)
        for k, v in (getattr(res, "timings", None) or {}).items():
            stages.setdefault(str(k), []).append(float(v))
        for k, v in (getattr(res, "cpu_timings", None) or {}).items():
            cpu.setdefault(str(k), []).append(float(v))
    st = {k: _median(v) for k, v in stages.items()}
    cst = {k: _median(v) for k, v in cpu.items()}
    total = st.get("total")
    if total is None:
        total = sum(v for v in st.values() if v is not None)
    cpu_total = cst.get("total", sum(v for v in cst.values() if v is not None) if cst else None)
    return {"stages_ms": st, "total_ms": total, "wall_ms": _median(walls), "wall_runs_ms": walls,
            "cpu_stages_ms": cst, "cpu_total_ms": cpu_total}


def time_render(scene, camera, depth: int, runs: int, warmup: int) -> dict:
    from ..server import render_composite

    for _ in range(warmup):
        render_composite(scene, camera, depth=depth)
    ts = []
    for _ in range(runs):
        _sync()
        t0 = time.perf_counter()
        img = render_composite(scene, camera, depth=depth)
        np.asarray(img)
        _sync()
        ts.append((time.perf_counter() - t0) * 1e3)
    return {"ms": _median(ts), "runs_ms": ts}


def time_bandwidth(tree, runs: int, warmup: int) -> dict:
    """One pass over the tree's planes in device memory: ``dr.sum`` of one array holding them all."""
    import drjit as dr

    from .. import backend

    m = backend.dr_module()
    planes = []
    for p in tree.paths:
        n = tree.nodes[p]
        planes += [n.rgb.reshape(-1), n.z.reshape(-1), n.valid.astype(np.float32).reshape(-1)]
    for p, mat in tree.material.items():
        planes.append(mat.astype(np.float32).reshape(-1))
    host = np.concatenate([np.where(np.isfinite(x), x, 0).astype(np.float32) for x in planes])
    arr = m.Float(host)
    dr.eval(arr)
    _sync()
    nbytes = host.nbytes
    ts = []
    for i in range(warmup + runs):
        _sync()
        t0 = time.perf_counter()
        s = dr.sum(arr)
        dr.eval(s)
        _sync()
        if i >= warmup:
            ts.append((time.perf_counter() - t0) * 1e3)
    ms = _median(ts)
    return {"ms": ms, "runs_ms": ts, "bytes": int(nbytes), "gb_per_s": nbytes / (ms * 1e-3) / 1e9 if ms else None,
            "check_sum_rel_err": abs(float(np.asarray(s).reshape(-1)[0]) - float(host.sum(dtype=np.float64))) / max(1.0, abs(float(host.sum(dtype=np.float64))))}


def run_bench(*, width: int = 1280, height: int = 720, depth: int = 1, runs: int = 10, warmup: int = 2,
              scene: str = "pool", motion: str = "sideways-turn", render_runs: int | None = None,
              console=None, quiet: bool = False) -> dict:
    """Measure everything of the module doc on one frame; returns the JSON document."""
    from rich.progress import BarColumn, TextColumn, TimeElapsedColumn

    from ..progress import Progress

    from ..client import Warper

    renderer = Renderer(depth=depth, spp=1)
    sc = renderer.scene(scene)
    cams = MO.make(motion, sc, None, width=width, height=height)
    rr = render_runs if render_runs is not None else max(1, min(runs, 3))
    out: dict = {}
    with Progress(TextColumn("[bold]{task.description}"), BarColumn(), TimeElapsedColumn(), console=console,
                  transient=True, disable=quiet) as prog:
        task = prog.add_task("render the ray tree", total=6)
        start, t_tree = renderer.render(sc, cams[0])
        tree = start.tree
        prog.advance(task)
        prog.update(task, description="prepare (upload + decode)")
        warper = Warper(width, height, frozen=False)  # instrumented: the per-stage table
        prepared = warper.prepare(tree)
        t_prep, dec_stages = time_prepare(warper, tree, runs, warmup)
        prog.advance(task)
        for label in ("naive", "ours-gd", "ours-gn"):
            prog.update(task, description=f"warp {label} ({warmup} warm-up + {runs} runs)")
            out[label] = time_warp(warper, prepared, cams[-1], label, runs, warmup)
            prog.advance(task)
        # the production path: kernels recorded once with dr.freeze and replayed (no per-frame tracing)
        import inspect

        if "frozen" in inspect.signature(Warper).parameters:
            fw = Warper(width, height, frozen=True)
            fprep = fw.prepare(tree)
            t_fprep, _ = time_prepare(fw, tree, runs, warmup)  # the default prepare: one dr.freeze replay
            for label in ("naive", "ours-gd", "ours-gn"):
                prog.update(task, description=f"warp {label}, frozen ({warmup} warm-up + {runs} runs)")
                out[f"{label} (frozen)"] = time_warp(fw, fprep, cams[-1], label, runs, max(1, warmup))
        prog.update(task, description=f"re-render the view ({1} warm-up + {rr} runs)")
        rend = time_render(sc, cams[-1], depth, rr, 1)
        prog.advance(task)
        prog.update(task, description="bandwidth floor")
        bw = time_bandwidth(tree, max(runs, 5), warmup)
        prog.advance(task)
    doc = jsonable({
        "format": "specwarp-bench", "version": 1,
        "created": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "machine": machine(),
        "settings": {"width": width, "height": height, "depth": depth, "runs": runs, "warmup": warmup,
                     "scene": scene, "motion": motion, "nodes": tree.paths, "render_runs": rr},
        "tree_render_s": t_tree,
        "prepare_ms": _median(t_prep),
        "prepare_frozen_ms": _median(t_fprep) if "ours-gn (frozen)" in out else None,
        "decode_stages_ms": {k: _median(v) for k, v in dec_stages.items()},
        "full_ms": {lab: _median(t_prep) + out[lab]["total_ms"] for lab in out},
        "frozen_available": "ours-gn (frozen)" in out,
        "warp": out,
        "rerender_ms": rend["ms"], "rerender_runs_ms": rend["runs_ms"],
        "bandwidth_floor": bw,
        "paper_total_ms": PAPER_TOTAL_MS,
        "ratios": {f"ours-{s}": _ratios(out, s, rend, bw, _median(t_prep)) for s in ("gd", "gn")},
    })
    return doc


def time_prepare(warper, tree, runs: int, warmup: int) -> tuple[list[float], dict[str, list[float]]]:
    """Wall ms of ``runs`` synchronised ``Warper.prepare`` calls after ``warmup`` ones, and the
    client's per-stage decode times of each."""
    t_prep, dec_stages = [], {}
    for _ in range(max(1, warmup)):
        warper.prepare(tree)
    for _ in range(max(1, runs)):
        _sync()
        t0 = time.perf_counter()
        pr = warper.prepare(tree)
        _sync()
        t_prep.append((time.perf_counter() - t0) * 1e3)
        for k, v in (getattr(pr, "timings", None) or {}).items():
            dec_stages.setdefault(str(k), []).append(float(v))
    return t_prep, dec_stages


def _ratios(out: dict, s: str, rend: dict, bw: dict, prep_ms: float) -> dict:
    """Our warp time (solver ``s``) over each reference of the module doc."""
    ours, naive = out[f"ours-{s}"], out["naive"]
    return {
        "vs_naive": ours["total_ms"] / naive["total_ms"] if naive["total_ms"] else None,
        "vs_rerender": ours["total_ms"] / rend["ms"] if rend["ms"] else None,
        "vs_bandwidth_floor": ours["total_ms"] / bw["ms"] if bw["ms"] else None,
        "vs_paper": (prep_ms + ours["total_ms"]) / PAPER_TOTAL_MS,
        # the production path (the default Warper): frozen ours over the frozen naive warp
        "frozen_vs_naive_frozen": (out[f"ours-{s} (frozen)"]["wall_ms"] / out["naive (frozen)"]["wall_ms"]
                                   if "naive (frozen)" in out and out["naive (frozen)"]["wall_ms"] else None),
    }


def table_markdown(doc: dict) -> str:
    """The paper's Table 1 layout (stage, node, time) for gd and gn, then the reference rows and ratios."""
    w = doc["warp"]
    gd, gn = w["ours-gd"]["stages_ms"], w["ours-gn"]["stages_ms"]
    keys = [k for k in gd if k != "total"] + [k for k in gn if k not in gd and k != "total"]
    f = lambda v, nd=2: "–" if v is None else f"{v:.{nd}f}"  # noqa: E731
    s = doc["settings"]
    dec = doc.get("decode_stages_ms") or {}
    lines = ["| stage | ours-gd ms | ours-gn ms |", "|---|---:|---:|"]
    for k, v in dec.items():
        lines.append(f"| decode: {k} | {f(v)} | {f(v)} |")
    lines.append(f"| decode total (once per received tree) | {f(doc['prepare_ms'])} | {f(doc['prepare_ms'])} |")
    for k in keys:
        lines.append(f"| warp: {k} | {f(gd.get(k))} | {f(gn.get(k))} |")
    lines.append(f"| warp total (once per displayed frame) | {f(w['ours-gd']['total_ms'])} | {f(w['ours-gn']['total_ms'])} |")
    lines.append(f"| wall time of `warp()` | {f(w['ours-gd']['wall_ms'])} | {f(w['ours-gn']['wall_ms'])} |")
    if w["ours-gn"].get("cpu_total_ms"):
        lines.append(f"| process CPU time of the warp (all threads) | {f(w['ours-gd']['cpu_total_ms'])} | {f(w['ours-gn']['cpu_total_ms'])} |")
    full = doc.get("full_ms") or {}
    lines.append(f"| **total: decode + warp (the paper's Total)** | **{f(full.get('ours-gd'))}** | **{f(full.get('ours-gn'))}** |")
    if "ours-gn (frozen)" in w:
        lines.append(f"| warp, frozen (the default `Warper()`, wall) | {f(w['ours-gd (frozen)']['wall_ms'])} | {f(w['ours-gn (frozen)']['wall_ms'])} |")
        dfz = doc.get("prepare_frozen_ms") or doc["prepare_ms"]
        lines.append(f"| decode, frozen (the default `Warper()`, wall) | {f(dfz)} | {f(dfz)} |")
        fz = {k: dfz + w[f"ours-{k} (frozen)"]["wall_ms"] for k in ("gd", "gn")}
        lines.append(f"| **frozen decode + frozen warp** | **{f(fz['gd'])}** | **{f(fz['gn'])}** |")
    lines += ["", "| reference, same frame | ms | ours-gd / ref | ours-gn / ref |", "|---|---:|---:|---:|"]
    # ratios: our warp total (per displayed frame) over each reference, except the paper's row
    r = doc["ratios"]
    bw = doc["bandwidth_floor"]
    refs = [
        ("naive depth warp (instrumented)", w["naive"]["total_ms"], "vs_naive"),
        ("re-render the view (renderer)", doc["rerender_ms"], "vs_rerender"),
        (f"one pass over the tree ({bw['bytes'] / 1e6:.1f} MB, {f(bw['gb_per_s'], 1)} GB/s)", bw["ms"], "vs_bandwidth_floor"),
        ("paper Table 1 total (GTX 765M; vs our decode+warp)", PAPER_TOTAL_MS, "vs_paper"),
    ]
    for name, ms, key in refs:
        lines.append(f"| {name} | {f(ms)} | {f(r['ours-gd'][key])}× | {f(r['ours-gn'][key])}× |")
    if "naive (frozen)" in w:
        lines.append(f"| naive depth warp, frozen (vs our frozen warp) | {f(w['naive (frozen)']['wall_ms'])} | "
                     f"{f(r['ours-gd'].get('frozen_vs_naive_frozen'))}× | {f(r['ours-gn'].get('frozen_vs_naive_frozen'))}× |")
    mach = doc["machine"]
    load = f", load average {mach['load_average_1m']:.1f} at the start" if "load_average_1m" in mach else ""
    head = (f"{s['width']}×{s['height']}, depth {s['depth']} ({', '.join(s['nodes'])}), scene {s['scene']}, "
            f"motion {s['motion']}; median of {s['runs']} runs after {s['warmup']} warm-up; "
            f"backend {mach.get('backend')}, {mach.get('cpu', '?')} ({mach.get('cpu_count')} cores){load}\n\n")
    return head + "\n".join(lines) + "\n"


def paper_table_markdown() -> str:
    s = "| stage | node | paper ms |\n|---|---|---:|\n"
    for st, node, ms in PAPER_TABLE:
        s += f"| {st} | {node} | {ms:.2f} |\n"
    return s + f"| **Total** | | **{PAPER_TOTAL_MS:.2f}** |\n"
