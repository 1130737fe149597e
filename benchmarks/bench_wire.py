"""Wire-format measurements: frame sizes vs the paper's formula, compression ratios and times, the
depth-mapping study (normals and warp PSNR), camera precision and tone-map clipping.

    PYTHONPATH=src python benchmarks/bench_wire.py [--sections sizes,compression,filters,depth,camera,tone]
        [--scenes pool,showcase] [--study-size 320x180] [--runs 5] [--out results/wire]

Renders with the server (``specwarp.server``) and caches them under ``--out``; the warp PSNR uses
the client (``specwarp.client``) when it is importable. Prints markdown tables and writes
``<out>/bench_wire.json``. Timings: median of ``--runs`` warm runs, wall clock, one process.
"""
from __future__ import annotations

import argparse
import json
import os
import pickle
import platform
import statistics
import time

import numpy as np

import specwarp
from specwarp import backend, wire
from specwarp.client import reference as study


def render_cached(out: str, name: str, w: int, h: int, depth: int):
    from specwarp import server

    f = os.path.join(out, "cache", f"{name}_{w}x{h}_d{depth}.pkl")
    if os.path.exists(f):
        with open(f, "rb") as fh:
            return pickle.load(fh)
    sc = server.load_scene(name)
    cam = sc.default_camera(w, h)
    t0 = time.perf_counter()
    res = server.render(sc, cam, depth=depth)
    item = {"tree": res.tree, "normals": res.normals, "composite": res.composite, "weights": res.weights,
            "scale": sc.scale, "render_s": time.perf_counter() - t0}
    os.makedirs(os.path.dirname(f), exist_ok=True)
    with open(f, "wb") as fh:
        pickle.dump(item, fh)
    return item


def timed(fn, runs: int, cpu: bool = False):
    """(result, median wall ms[, median CPU ms of this process]) over ``runs`` warm runs."""
    fn()  # warm
    ts, cs = [], []
    for _ in range(runs):
        t0, c0 = time.perf_counter(), time.process_time()
        r = fn()
        ts.append(time.perf_counter() - t0)
        cs.append(time.process_time() - c0)
    if cpu:
        return r, statistics.median(ts) * 1e3, statistics.median(cs) * 1e3
    return r, statistics.median(ts) * 1e3


def md_table(rows: list[dict], cols: list[str]) -> str:
    out = ["| " + " | ".join(cols) + " |", "|" + "|".join("---" for _ in cols) + "|"]
    for r in rows:
        out.append("| " + " | ".join(_fmt(r.get(c, "")) for c in cols) + " |")
    return "\n".join(out)


def _fmt(v):
    if isinstance(v, float):
        if v == 0 or 1e-3 <= abs(v) < 1e5:
            return f"{v:.4g}" if abs(v) < 10 else f"{v:,.1f}"
        return f"{v:.3g}"
    if isinstance(v, int):
        return f"{v:,}"
    return str(v)


# ------------------------------------------------------------------------------ sections
def sec_sizes(a, res):
    rows = []
    for name in a.scenes:
        for depth in (1, 2):
            it = render_cached(a.out, name, 1280, 720, depth)
            t = it["tree"]
            raw = wire.inspect(wire.encode(t, compress=None)).size_report()
            z = wire.inspect(wire.encode(t)).size_report()
            rows.append({
                "scene": name, "depth": depth, "nodes": raw["nodes"], "M (specular)": raw["specular_materials"],
                "index bits": raw["material_bits"],
                "formula B": int(raw["paper_formula_bytes"]), "raw B": raw["raw_bytes"], "header B": raw["header_bytes"],
                "raw/formula": raw["raw_vs_paper"], "raw bit/px": raw["raw_bits_per_pixel"],
                "zstd-3 B": z["frame_bytes"], "zstd-3 ratio": z["compression_ratio"],
                "zstd-3 bit/px": z["bits_per_pixel"],
            })
    res["sizes"] = rows
    print("\n### Bytes per frame at 1280×720 vs the paper's formula P·(N·40+D+M)+12·16 bits\n")
    print(md_table(rows, list(rows[0])))


def sec_compression(a, res):
    rows = []
    settings = [("none", None), ("zstd", -3), ("zstd", 1), ("zstd", 3), ("zstd", 9), ("zstd", 19), ("zlib", 1), ("zlib", 6), ("lzma", 0)]
    for name in a.scenes:
        for depth in (1, 2):
            t = render_cached(a.out, name, 1280, 720, depth)["tree"]
            for comp, lvl in settings:
                c = None if comp == "none" else comp
                data, enc_ms, enc_cpu = timed(lambda: wire.encode(t, compress=c, level=lvl), a.runs if lvl is None or lvl < 19 else 1, cpu=True)
                _, dec_ms, dec_cpu = timed(lambda: wire.decode(data), a.runs, cpu=True)
                rep = wire.inspect(data).size_report()
                rows.append({"scene": name, "depth": depth, "compression": comp if lvl is None else f"{comp}-{lvl}",
                             "MB": len(data) / 1e6, "ratio": rep["compression_ratio"], "bit/px": rep["bits_per_pixel"],
                             "encode ms": enc_ms, "encode CPU ms": enc_cpu, "decode ms": dec_ms, "decode CPU ms": dec_cpu})
                print(f"  {name} d{depth} {rows[-1]['compression']}: {len(data)/1e6:.3f} MB, {enc_ms:.0f}/{dec_ms:.0f} ms "
                      f"(CPU {enc_cpu:.0f}/{dec_cpu:.0f})", flush=True)
    res["compression"] = rows
    print("\n### Lossless compression at 1280×720 (median of %d warm runs; wall and process CPU time)\n" % a.runs)
    print(md_table(rows, list(rows[0])))


def sec_filters(a, res):
    rows = []
    for name in a.scenes:
        t = render_cached(a.out, name, 1280, 720, 1)["tree"]
        for rgbp, predict, shuffle in ((False, False, False), (False, False, True), (False, True, False), (False, True, True), (True, True, True)):
            data = wire.encode(t, predict=predict, shuffle=shuffle, rgb_predict=rgbp)
            info = wire.inspect(data)
            per = {k: sum(p.stored_len for p in info.planes if p.kind == kk) / 1e3 for k, kk in (("rgb kB", 0), ("depth kB", 1), ("valid kB", 2), ("material kB", 3))}
            rows.append({"scene": name, "rgb delta": rgbp, "depth delta": predict, "depth shuffle": shuffle, "MB": len(data) / 1e6, **per})
    res["filters"] = rows
    print("\n### Plane filters before zstd-3 (depth 1, 1280×720)\n")
    print(md_table(rows, list(rows[0])))


def _client():
    try:
        from specwarp.client import Warper
    except Exception:
        return None
    return Warper


def client_normals(warper, tree) -> np.ndarray:
    """(H, W, 3) the client's reconstructed D normals at every pixel (docs/conventions.md §4.2 in Dr.Jit).

    ``Warper.prepare`` forms normals only where a warp reads them (pixels with a specular child and
    their taps), so this asks the client's normal stage for all of them (``used=None``)."""
    from specwarp.client.normals import reconstruct_normals

    n = reconstruct_normals(warper.ctx, warper.prepare(tree).nodes["D"])
    return np.stack([np.asarray(c, np.float64) for c in (n.x, n.y, n.z)], -1).reshape(tree.shape + (3,))


def sec_depth(a, res):
    from specwarp import server

    w, h = (int(x) for x in a.study_size.split("x"))
    Warper = _client()
    rows = []
    for name in a.all_scenes:
        it = render_cached(a.out, name, w, h, 1)
        t, nx = it["tree"], it["normals"]["D"].astype(np.float64)
        D, cam = t.nodes["D"], t.camera
        warper = Warper(w, h) if Warper is not None else None

        def normals(tree):
            if warper is not None:
                return client_normals(warper, tree)
            return study.reference_normals(tree.camera, tree.nodes["D"].z, tree.nodes["D"].valid)

        nf = normals(t)
        m = D.valid & np.isfinite(D.z) & np.isfinite(nf).all(-1) & (np.linalg.norm(nx, axis=-1) > 0.5) & (np.linalg.norm(nf, axis=-1) > 0.5)
        ang = lambda u, v: float(np.nanmean(study.angle_deg(u, v)[m]))  # noqa: E731
        base = {"scene": name, "mapping": "float32", "normal err °": ang(nf, nx),
                "raw normal err °": ang(study.raw_normals(cam, D.z, D.valid), nx)}
        if warper is not None:
            tc = study.study_motion(cam, it["scale"])
            gres = server.render(server.load_scene(name), tc, depth=1)
            gt, spec = gres.composite, gres.tree.root_specular_mask()
            img = warper.warp(t, tc).image
            base["warp PSNR dB"] = study.psnr(gt, img)
            base["specular PSNR dB"] = study.psnr(gt, img, spec)
        rows.append(base)
        for mp in ("log", "linear", "inverse", "half"):
            data = wire.encode(t, depth_map=mp)
            u = wire.decode(data)
            info = wire.inspect(data)
            zu = u.nodes["D"].z
            fin = D.valid & np.isfinite(D.z)
            rel = float(np.max(np.abs(zu[fin].astype(np.float64) - D.z[fin]) / D.z[fin]))
            pl = next(p for p in info.planes if p.kind == 1 and p.path == "D")
            n = normals(u)
            r = {"scene": name, "mapping": mp, "D near": pl.p0 if mp != "half" else "", "D far": pl.p1 if mp != "half" else "",
                 "max rel z err": rel, "normal err °": ang(n, nx),
                 "raw normal err °": ang(study.raw_normals(cam, zu, D.valid), nx),
                 "Δ vs float-z normals °": ang(n, nf), "zstd-3 kB": len(data) / 1e3}
            if warper is not None:
                img = warper.warp(u, tc).image
                r["warp PSNR dB"] = study.psnr(gt, img)
                r["specular PSNR dB"] = study.psnr(gt, img, spec)
                r["Δ PSNR vs float dB"] = r["warp PSNR dB"] - base["warp PSNR dB"]
            rows.append(r)
        print(f"  depth study: {name} done", flush=True)
    res["depth_" + a.study_size] = res["depth"] = {"size": a.study_size,
                    "normals": "client Warper.prepare (Dr.Jit)" if Warper else "reference (specwarp.client.reference, docs/conventions.md §4.2)",
                    "warp": "client Warper.warp, method=ours, solver=gn" if Warper else "client not available", "rows": rows}
    print(f"\n### Depth mappings at {a.study_size}: D-node normals vs the renderer's exact normals "
          f"(normals: {res['depth']['normals']}; 'raw' = unsmoothed cross products, NumPy); warp to a moved camera "
          f"(3% of the scene scale sideways, 1.5% up, 1.5° yaw) vs the server's render there ({res['depth']['warp']})\n")
    cols = ["scene", "mapping", "D near", "D far", "max rel z err", "normal err °", "raw normal err °", "Δ vs float-z normals °", "zstd-3 kB"]
    if Warper is not None:
        cols += ["warp PSNR dB", "Δ PSNR vs float dB", "specular PSNR dB"]
    print(md_table(rows, cols))
    summ = []
    for mp in ("float32", "log", "linear", "inverse", "half"):
        rr = [r for r in rows if r["mapping"] == mp]
        s_ = {"mapping": mp}
        for c in cols[4:]:
            vals = [r[c] for r in rr if c in r]
            if vals:
                s_[c] = float(np.mean(vals))
        summ.append(s_)
    res["depth"]["summary"] = summ
    print("\nMean over scenes:\n")
    print(md_table(summ, ["mapping"] + cols[4:]))


def sec_camera(a, res):
    """Reprojection error of decoded root positions into a moved camera, per view-matrix precision."""
    rows = []
    for name in a.scenes:
        it = render_cached(a.out, name, 1280, 720, 1)
        t = it["tree"]
        D = t.nodes["D"]
        fin = D.valid & np.isfinite(D.z)
        tc = study.study_motion(t.camera, it["scale"])
        ref = tc.project(study.positions(t.camera, D.z)[fin])[:, :2]
        for bits in (64, 32, 16):
            u = wire.decode(wire.encode(t, camera_precision=bits))
            p = tc.project(study.positions(u.camera, D.z)[fin])[:, :2]
            e = np.linalg.norm(p - ref, axis=-1)
            eye = float(np.linalg.norm(u.camera.eye - t.camera.eye))
            rows.append({"scene": name, "view matrix": f"float{bits}", "header B": 12 * bits // 8,
                         "eye moved": eye, "eye moved / scale": eye / it["scale"],
                         "mean reproj px": float(e.mean()), "max reproj px": float(e.max())})
    res["camera"] = rows
    print("\n### Camera precision: decoded root positions reprojected into a moved 1280×720 camera\n")
    print(md_table(rows, list(rows[0])))


def sec_tone(a, res):
    """Tone-map scale, clipping, and the composite (exact Fresnel weights, no warp) of the decoded
    tree against the float tree's: the colour quantisation alone."""
    from specwarp.server import composite_from_nodes

    rows = []
    w, h = (int(x) for x in a.study_size.split("x"))
    for name in a.all_scenes:
        it = render_cached(a.out, name, w, h, 1)
        t, comp, wts = it["tree"], it["composite"], it["weights"]
        ref = composite_from_nodes(t, wts)
        for label, kw in (("bound p99.9 (default)", {}), ("bound p99", {"tone_percentile": 99.0}),
                          ("bound p99.99", {"tone_percentile": 99.99}), ("bound max", {"tone_percentile": 100.0}),
                          ("exact composite p99.9", {"composite": comp})):
            s = wire.choose_tone_scale(t, kw.get("tone_percentile", 99.9), kw.get("composite"))
            clipped = sum(int((t.nodes[p].rgb[t.nodes[p].valid] * s > 255.5).sum()) for p in t.paths)
            total = sum(int(t.nodes[p].valid.sum()) * 3 for p in t.paths)
            u = wire.decode(wire.encode(t, **kw))
            rows.append({"scene": name, "scale from": label, "tone scale": s,
                         "clipped node samples %": 100 * clipped / max(total, 1),
                         "max node rgb": float(max(t.nodes[p].rgb.max() for p in t.paths)),
                         "composite PSNR dB": study.psnr(ref, composite_from_nodes(u, wts))})
    res["tone"] = rows
    print("\n### Tone-map scale (99.9th percentile of the composite -> 255), clipping, and the decoded "
          "tree's composite (exact weights) vs the float tree's\n")
    print(md_table(rows, ["scene", "scale from", "tone scale", "clipped node samples %", "max node rgb", "composite PSNR dB"]))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sections", default="sizes,compression,filters,depth,camera,tone")
    ap.add_argument("--scenes", default="pool,showcase", help="scenes for the 1280×720 sections")
    ap.add_argument("--study-scenes", default="all", help="scenes for the depth/tone study (default: all built-ins)")
    ap.add_argument("--study-size", default="320x180")
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--out", default="results/wire")
    a = ap.parse_args()
    backend.init()
    from specwarp import server

    a.scenes = a.scenes.split(",")
    a.all_scenes = server.builtin_scenes() if a.study_scenes == "all" else a.study_scenes.split(",")
    os.makedirs(a.out, exist_ok=True)
    path = os.path.join(a.out, "bench_wire.json")
    res = {}
    if os.path.exists(path):  # keep the sections of earlier runs
        with open(path) as f:
            res = json.load(f)
    res.update({"machine": f"{platform.node()} {platform.processor() or platform.machine()}, {os.cpu_count()} cores (shared)",
                "backend": str(backend.describe()) if hasattr(backend, "describe") else "", "numpy": np.__version__})
    for s in a.sections.split(","):
        {"sizes": sec_sizes, "compression": sec_compression, "filters": sec_filters, "depth": sec_depth,
         "camera": sec_camera, "tone": sec_tone}[s](a, res)
        with open(path, "w") as f:
            json.dump(res, f, indent=2, default=str)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
