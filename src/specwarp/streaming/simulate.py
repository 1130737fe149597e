"""``specwarp simulate``: the streaming pipeline in one process, on a simulated clock, deterministic.

The same stages as the socket path — pose uplink, server render at its frame rate from the newest
pose it holds, wire encode, downlink, wire decode, client warp of the newest tree at every display
tick — with message times from :class:`~specwarp.streaming.netsim.LinkModel` (one-way ``latency``,
``jitter``, ``drop``, seeded) instead of sockets. Because the clock is simulated, the result does
not depend on the machine's speed: the server renders at ``server_fps`` with a simulated render
time ``render_ms``, and display ticks are every ``1/display_fps``.

Timeline: display tick k at ``t_k = warmup + k/display_fps`` sends the pose ``pose(t_k)``; it
arrives at the server at ``t_k + uplink delay``. Server tick j at ``j/server_fps`` renders the
newest pose that has arrived (if it is newer than the last one rendered); the frame is ready
``render_ms`` later and arrives after the downlink delay. Display tick k shows, for each method,
the newest arrived tree warped to ``pose(t_k)``; the ground truth is the server's render of
``pose(t_k)``. Frames that no display tick ever uses are not rendered (they cannot change the result).
"""
from __future__ import annotations

import gc
import json
import math
import os
from dataclasses import dataclass

import numpy as np

from ..camera import Camera
from ..guardband import DEFAULT_GUARD_BAND
from .netsim import LinkModel, NetworkConditions
from ..poses.trajectory import pose_source
from ..atomic import atomic_open, atomic_path

SIM_METHODS = ("none", "naive", "ours")


@dataclass
class SimConfig:
    scene: str = "showcase"
    latency: float = 0.1  # s, one-way, each direction
    jitter: float = 0.0
    drop: float = 0.0
    seed: int = 0
    server_fps: float = 10.0
    display_fps: float = 30.0
    render_ms: float = 0.0  # simulated server render+encode time
    duration: float = 2.0  # s of display
    width: int = 160
    height: int = 90
    depth: int = 1
    trajectory: str = "head-wander"
    magnitude: float = 5.0
    period: float = 4.0
    methods: tuple[str, ...] = SIM_METHODS
    guard_band: float = DEFAULT_GUARD_BAND  # overscan margin of the server's trees (0 = off)
    solver: str = "gn"
    out: str | None = None
    gif_fps: float | None = None  # default display_fps


@dataclass
class Schedule:
    ticks: list[float]  # display times
    poses_arrive: list[float | None]  # arrival of tick k's pose at the server
    frames: list[dict]  # {"server_t", "pose_k", "arrive"}
    used: list[int | None]  # for each tick: index into frames of the tree displayed


def schedule(cfg: SimConfig) -> Schedule:
    """The event timeline (pure function of the config; see the module doc)."""
    cond = NetworkConditions(cfg.latency, cfg.jitter, cfg.drop, cfg.seed)
    up, down = LinkModel(cond, stream=1), LinkModel(cond, stream=2)
    warmup = 2 * cfg.latency + 2 * cfg.jitter + cfg.render_ms / 1e3 + 2.0 / cfg.server_fps
    pre = int(math.ceil(warmup * cfg.display_fps))  # ticks before the recorded window (stream running)
    n = int(round(cfg.duration * cfg.display_fps))
    ticks = [(k - pre) / cfg.display_fps + warmup for k in range(pre + n)]
    t_start = ticks[0]
    arrive = [up.fate(t) for t in ticks]
    frames = []
    last_k = -1
    j = 0
    t_end = ticks[-1]
    while True:
        st = t_start + j / cfg.server_fps
        if st > t_end:
            break
        j += 1
        ks = [k for k, a in enumerate(arrive) if a is not None and a <= st]
        if not ks or ks[-1] <= last_k:
            continue
        k = ks[-1]
        last_k = k
        ready = st + cfg.render_ms / 1e3
        frames.append({"server_t": st, "pose_k": k, "arrive": down.fate(ready)})
    used: list[int | None] = []
    for t in ticks:
        best = None
        for i, f in enumerate(frames):
            if f["arrive"] is not None and f["arrive"] <= t:
                best = i
        used.append(best)
    # keep only the recorded window
    return Schedule(ticks[pre:], arrive[pre:], [dict(f, pose_k=f["pose_k"] - pre) for f in frames], used[pre:])


def run_simulation(cfg: SimConfig, progress=None) -> dict:
    """Run the simulation; returns the result dict (per-frame table and summary) and writes ``out``."""
    from ..client import Warper
    from ..roundtrip import psnr_pair, transmit, warp
    from .render import SceneRenderer

    renderer = SceneRenderer(cfg.scene, cfg.width, cfg.height, cfg.depth, guard_band=cfg.guard_band)
    base = renderer.info.camera
    source = pose_source(cfg.trajectory, base, renderer.info.scale, cfg.magnitude, cfg.period)
    sch = schedule(cfg)
    # pose of a (possibly pre-window) tick index relative to the window
    dt = 1.0 / cfg.display_fps

    def pose_at_k(k: int) -> tuple[float, Camera]:
        t = sch.ticks[0] + k * dt
        return t, source(t)

    warper = Warper(*renderer.tree_size)
    needed = sorted({u for u in sch.used if u is not None})
    rows = []
    frames_out = []
    wire_bytes = []
    cache_i, cache_prep = None, None
    total = len(needed) + len(sch.ticks)
    done = 0
    for k, t in enumerate(sch.ticks):
        u = sch.used[k]
        cam = source(t)
        gt_res = renderer.render_display(cam)  # the displayed view (no guard band)
        gt, spec = gt_res.composite, gt_res.tree.root_specular_mask()
        row = {"k": k, "t": t, "tree": u, "specular_fraction": float(spec.mean())}
        imgs = {}
        if u is not None:
            if u != cache_i:
                f = sch.frames[u]
                _, pcam = pose_at_k(f["pose_k"])
                tree, nbytes = transmit(renderer.render_tree(pcam).tree)
                wire_bytes.append(nbytes)
                cache_prep = None
                gc.collect()  # the warper's results hold Dr.Jit arrays in reference cycles
                if cache_i is None:
                    gc.freeze()  # long-lived state out of the collector's sight (cheap collections)
                cache_prep = warper.prepare(tree)
                cache_i = u
                done += 1
            f = sch.frames[u]
            row["tree_pose_t"] = sch.ticks[0] + f["pose_k"] * dt
            row["tree_age_ms"] = (t - row["tree_pose_t"]) * 1e3
            for m in cfg.methods:
                imgs[m] = img = warp(warper, cache_prep, cam, m, solver=cfg.solver).image
                row[f"psnr_{m}"], row[f"psnr_spec_{m}"] = psnr_pair(gt, img, spec)
        rows.append(row)
        frames_out.append((gt, imgs))
        done += 1
        if progress is not None:
            progress(done, total)
    summary = {"config": {k: (list(v) if isinstance(v, tuple) else v) for k, v in cfg.__dict__.items()},
               "frames_rendered": len(needed), "frames_scheduled": len(sch.frames),
               "frames_lost": sum(1 for f in sch.frames if f["arrive"] is None),
               "ticks": len(sch.ticks), "ticks_without_tree": sum(1 for u in sch.used if u is None),
               "wire_bytes_median": float(np.median(wire_bytes)) if wire_bytes else None}
    for m in cfg.methods:
        v = [r[f"psnr_{m}"] for r in rows if r.get(f"psnr_{m}") is not None]
        summary[f"psnr_{m}_mean"] = float(np.mean(v)) if v else None
        summary[f"psnr_{m}_median"] = float(np.median(v)) if v else None
        summary[f"psnr_{m}_min"] = float(np.min(v)) if v else None
        v = [r[f"psnr_spec_{m}"] for r in rows if r.get(f"psnr_spec_{m}") is not None]
        summary[f"psnr_spec_{m}_mean"] = float(np.mean(v)) if v else None
    ages = [r["tree_age_ms"] for r in rows if "tree_age_ms" in r]
    summary["tree_age_ms_mean"] = float(np.mean(ages)) if ages else None
    result = {"summary": summary, "rows": rows}
    if cfg.out:
        write_outputs(cfg, result, frames_out)
    return result


def _label(img8: np.ndarray, text: str) -> np.ndarray:
    """Draw ``text`` in the top-left corner (PIL's default bitmap font)."""
    from PIL import Image, ImageDraw

    im = Image.fromarray(img8)
    d = ImageDraw.Draw(im)
    d.rectangle([0, 0, 6 * len(text) + 4, 12], fill=(0, 0, 0))
    d.text((2, 1), text, fill=(255, 255, 255))
    return np.asarray(im)


def write_outputs(cfg: SimConfig, result: dict, frames_out) -> None:
    import imageio.v2 as iio2
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ..color import to_srgb8

    os.makedirs(cfg.out, exist_ok=True)
    rows = result["rows"]
    # side by side: none | naive | ours | ground truth
    strip = []
    for row, (gt, imgs) in zip(rows, frames_out):
        panels = []
        for m in cfg.methods:
            img = imgs.get(m)
            p = np.zeros((cfg.height, cfg.width, 3), np.uint8) if img is None else to_srgb8(img)
            txt = m if img is None else f"{m} {row[f'psnr_{m}']:.1f}dB"
            panels.append(_label(p, txt))
        panels.append(_label(to_srgb8(gt), "ground truth"))
        strip.append(np.concatenate(panels, axis=1))
    fps = cfg.gif_fps or cfg.display_fps
    with atomic_path(os.path.join(cfg.out, "side_by_side.gif"), "animation") as tmp:
        iio2.mimsave(tmp, strip, duration=1000.0 / fps, loop=0)
    # quality over time
    fig, ax = plt.subplots(figsize=(7, 3.2), dpi=120)
    for m in cfg.methods:
        ts = [r["t"] for r in rows if r.get(f"psnr_{m}") is not None]
        vs = [r[f"psnr_{m}"] for r in rows if r.get(f"psnr_{m}") is not None]
        ax.plot(ts, vs, label=m)
    ax.set_xlabel("display time (s)")
    ax.set_ylabel("PSNR vs ground truth (dB)")
    ax.set_title(f"{cfg.scene}: {cfg.latency * 1e3:g} ms one-way, server {cfg.server_fps:g} fps, display {cfg.display_fps:g} fps")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    with atomic_path(os.path.join(cfg.out, "quality_over_time.png"), "figure") as tmp:
        fig.savefig(tmp)
    plt.close(fig)
    # table
    with atomic_open(os.path.join(cfg.out, "quality.csv"), "w") as f:
        cols = (["k", "t", "tree", "tree_age_ms"] + [f"psnr_{m}" for m in cfg.methods]
                + [f"psnr_spec_{m}" for m in cfg.methods])
        f.write(",".join(cols) + "\n")
        for r in rows:
            f.write(",".join("" if r.get(c) is None else (f"{r[c]:.4f}" if isinstance(r[c], float) else str(r[c])) for c in cols) + "\n")
    with atomic_open(os.path.join(cfg.out, "quality.md"), "w") as f:
        f.write(markdown_table(cfg, result))
    with atomic_open(os.path.join(cfg.out, "summary.json"), "w") as f:
        json.dump(result["summary"], f, indent=2)


def markdown_table(cfg: SimConfig, result: dict, every: int | None = None) -> str:
    rows = result["rows"]
    every = every or max(1, len(rows) // 12)
    ms = cfg.methods
    out = ["| t (s) | tree age (ms) | " + " | ".join(f"PSNR {m} (dB)" for m in ms) + " |",
           "|---:|---:|" + "---:|" * len(ms)]
    for r in rows[::every]:
        age = "—" if r.get("tree_age_ms") is None else f"{r['tree_age_ms']:.0f}"
        out.append(f"| {r['t']:.3f} | {age} | " + " | ".join(
            "—" if r.get(f"psnr_{m}") is None else f"{r[f'psnr_{m}']:.2f}" for m in ms) + " |")
    s = result["summary"]
    age = "—" if s["tree_age_ms_mean"] is None else f"{s['tree_age_ms_mean']:.0f}"
    out.append(f"| **mean** | {age} | "
               + " | ".join("—" if s[f"psnr_{m}_mean"] is None else f"**{s[f'psnr_{m}_mean']:.2f}**" for m in ms) + " |")
    out.append(f"| **mean, specular pixels** | {age} | "
               + " | ".join("—" if s[f"psnr_spec_{m}_mean"] is None else f"**{s[f'psnr_spec_{m}_mean']:.2f}**" for m in ms) + " |")
    return "\n".join(out) + "\n"
