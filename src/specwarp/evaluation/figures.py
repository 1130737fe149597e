"""Figures of the evaluation (matplotlib, Agg): the comparison grid (paper Fig. 7), the solver
convergence plot (Fig. 8), flow visualisations, quality versus motion magnitude, and the labelled
side-by-side frames of the demo's animation.

Every image shown is the display image of :mod:`.metrics` (``sRGB(clip(linear, 0, 1))``); error maps
are ꟻLIP maps in [0, 1] (magma colour map, as ꟻLIP's own tool shows them).
"""
from __future__ import annotations

import math
import os
from typing import Sequence

import numpy as np

from ..metrics import display, error_maps, to_uint8
from ..atomic import atomic_path



def _save(fig, path, title: str, dpi: int) -> None:
    """The figure's title, tight layout, written atomically to ``path``, closed."""
    import matplotlib.pyplot as plt

    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    with atomic_path(path, "figure") as tmp:
        fig.savefig(tmp, dpi=dpi)
    plt.close(fig)

def _plt():
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    return plt


def save_png(path: str | os.PathLike, img: np.ndarray) -> None:
    """Write a linear (H, W, 3) float image as an 8-bit sRGB PNG (module convention)."""
    import imageio.v3 as iio

    with atomic_path(path, "image") as tmp:
        iio.imwrite(tmp, to_uint8(img))


def _fmt(v, nd=2):
    return "–" if v is None else f"{v:.{nd}f}"


# ---------------------------------------------------------------------------------------- Fig. 7
def comparison_grid(path: str | os.PathLike, ref: np.ndarray, images: dict[str, np.ndarray],
                    mask: np.ndarray | None = None, metrics: dict[str, dict] | None = None,
                    title: str = "", order: Sequence[str] = ("naive", "ours")) -> None:
    """The paper's Fig. 7 for one case: top row ``naive | ours | ground truth`` (the methods in
    ``order``, then any others, then the ground truth: the one panel order of every specwarp figure,
    GIF and page), bottom row the ꟻLIP error map of each method against the ground truth (magma,
    0-1) and, under the ground truth, the specular-pixel mask the ``*_spec`` metrics use.

    Args:
        path: PNG to write.
        ref: (H, W, 3) linear ground truth.
        images: {method: (H, W, 3) linear warped image}.
        mask: (H, W) bool specular pixels of the ground truth (optional).
        metrics: {method: all_metrics dict} for the panel titles (optional).
        title: figure title.
        order: the methods placed first, left to right.
    """
    plt = _plt()
    methods = [m for m in order if m in images] + [m for m in images if m not in order]
    cols = methods + ["ground truth"]
    h, w = ref.shape[:2]
    fig_w = 3.2 * len(cols)
    fig, axes = plt.subplots(2, len(cols), figsize=(fig_w, 2 * 3.2 * h / w + 0.9), squeeze=False)
    for j, name in enumerate(cols):
        top, bot = axes[0, j], axes[1, j]
        if name == "ground truth":
            top.imshow(display(ref))
            top.set_title("ground truth", fontsize=9)
            if mask is not None:
                bot.imshow(mask, cmap="gray", vmin=0, vmax=1)
                bot.set_title(f"specular pixels ({100 * mask.mean():.0f} %)", fontsize=9)
        else:
            img = images[name]
            top.imshow(display(img))
            m = (metrics or {}).get(name, {})
            top.set_title(f"{name}\nPSNR {_fmt(m.get('psnr'))} dB / spec {_fmt(m.get('psnr_spec'))} dB", fontsize=8)
            fmap = error_maps(ref, img)["flip"]
            bot.imshow(fmap, cmap="magma", vmin=0, vmax=1)
            bot.set_title(f"ꟻLIP error {_fmt(m.get('flip'), 3)} / spec {_fmt(m.get('flip_spec'), 3)}", fontsize=8)
        for a in (top, bot):
            a.set_xticks([])
            a.set_yticks([])
    _save(fig, path, title, dpi=110)


# ---------------------------------------------------------------------------------------- Fig. 8
def convergence_plot(path: str | os.PathLike, curves: dict[str, np.ndarray], pixels: Sequence[tuple[int, int]],
                     image: np.ndarray | None = None, eps_deg: float = 1.0, title: str = "") -> None:
    """The paper's Fig. 8: the energy Δ (degrees) over solver iterations.

    Args:
        path: PNG to write.
        curves: {solver: (K + 1, N) float array}: Δ after k = 0..K iterations at N specular pixels
            (NaN where undefined); the first ``len(pixels)`` columns are the marked pixels.
        pixels: (x, y) of the marked pixels (drawn on ``image``).
        image: (H, W, 3) linear image on which the marked pixels are shown (optional).
        eps_deg: the convergence threshold ε drawn as a line.
    """
    plt = _plt()
    ncol = 3 if image is not None else 2
    fig, axes = plt.subplots(1, ncol, figsize=(4.2 * ncol, 3.4), squeeze=False)
    axes = axes[0]
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    styles = {"gd": "-", "gn": "--"}
    k0 = 0
    if image is not None:
        ax = axes[0]
        ax.imshow(display(image))
        for i, (x, y) in enumerate(pixels):
            ax.plot([x], [y], "o", mfc="none", mec=colours[i % len(colours)], ms=9, mew=2)
            ax.annotate(str(i), (x, y), xytext=(5, -5), textcoords="offset points", color=colours[i % len(colours)], fontsize=8)
        ax.set_title("marked pixels", fontsize=9)
        ax.set_xticks([])
        ax.set_yticks([])
        k0 = 1
    ax = axes[k0]
    for solver, c in curves.items():
        c = np.asarray(c, dtype=np.float64)
        it = np.arange(c.shape[0])
        for i in range(min(len(pixels), c.shape[1])):
            ax.plot(it, np.maximum(c[:, i], 1e-4), styles.get(solver, "-"), color=colours[i % len(colours)],
                    label=f"{solver} px {i}" if i < 4 else None, lw=1.4)
    ax.axhline(eps_deg, color="k", lw=0.8, ls=":")
    ax.set_yscale("log")
    ax.set_xlabel("iteration cap k (Warper.max_iter)")
    ax.set_ylabel("Δ (degrees)")
    ax.set_title("Δ at the marked pixels (solid gd, dashed gn)", fontsize=9)
    ax.legend(fontsize=6, ncol=2)
    ax = axes[k0 + 1]
    ax2 = ax.twinx()
    for j, (solver, c) in enumerate(curves.items()):
        c = np.asarray(c, dtype=np.float64)
        it = np.arange(c.shape[0])
        with np.errstate(all="ignore"):
            q = np.array([np.nanpercentile(r, [25, 50, 90]) if np.isfinite(r).any() else [np.nan] * 3 for r in c])
            conv = np.array([np.mean(np.nan_to_num(r, nan=np.inf) < eps_deg) for r in c])
        col = colours[j % len(colours)]
        ax.plot(it, np.maximum(q[:, 1], 1e-4), styles.get(solver, "-"), color=col, label=f"{solver} median")
        ax.fill_between(it, np.maximum(q[:, 0], 1e-4), np.maximum(q[:, 2], 1e-4), color=col, alpha=0.2,
                        label=f"{solver} 25–90 %")
        ax2.plot(it, 100 * conv, styles.get(solver, "-"), color="k", lw=0.9, alpha=0.6, label=f"{solver} % < ε")
    ax.axhline(eps_deg, color="k", lw=0.8, ls=":")
    ax.set_yscale("log")
    ax.set_xlabel("iteration cap k (Warper.max_iter)")
    ax.set_ylabel("Δ (degrees)")
    ax2.set_ylabel("% of pixels with Δ < ε (black)")
    ax2.set_ylim(0, 100)
    ax.set_title(f"distribution over {c.shape[1]} specular pixels", fontsize=9)
    ax.legend(fontsize=6, loc="upper right")
    _save(fig, path, title, dpi=110)


# ---------------------------------------------------------------------------------------- flows
def flow_to_rgb(flow: np.ndarray, valid: np.ndarray | None = None, max_px: float | None = None) -> np.ndarray:
    """Colour-wheel visualisation (hue = direction, saturation = length) of a backward flow.

    Args:
        flow: (H, W, 2) old-image pixel coordinates read by every new pixel (the client's ``flows``).
        valid: (H, W) bool; invalid pixels are black.
        max_px: displacement shown fully saturated (default: the 99th percentile).

    Returns:
        (H, W, 3) uint8.
    """
    from matplotlib.colors import hsv_to_rgb

    f = np.asarray(flow, dtype=np.float64)
    h, w = f.shape[:2]
    xs, ys = np.meshgrid(np.arange(w) + 0.5, np.arange(h) + 0.5)
    d = np.stack([f[..., 0] - xs, f[..., 1] - ys], axis=-1)
    ok = np.isfinite(d).all(axis=-1)
    if valid is not None:
        ok &= np.asarray(valid, bool)
    mag = np.linalg.norm(np.where(ok[..., None], d, 0.0), axis=-1)
    if max_px is None:
        max_px = float(np.percentile(mag[ok], 99)) if ok.any() else 1.0
    max_px = max(max_px, 1e-6)
    ang = (np.arctan2(-d[..., 1], d[..., 0]) / (2 * math.pi)) % 1.0
    hsv = np.stack([np.where(ok, ang, 0), np.clip(mag / max_px, 0, 1), np.where(ok, 1.0, 0.0)], axis=-1)
    return np.round(hsv_to_rgb(hsv) * 255).astype(np.uint8)


def flow_figure(path: str | os.PathLike, flows: dict[str, np.ndarray], valid: dict[str, np.ndarray] | None = None,
                title: str = "") -> None:
    """One panel per node flow (colour wheel, common saturation scale) plus the wheel's legend."""
    plt = _plt()
    # nodes without a single defined flow vector (no T in a scene without glass) are left out
    names = [n for n in flows if np.isfinite(flows[n]).all(axis=-1).any()
             and (valid is None or n not in valid or np.asarray(valid[n]).any())]
    if not names:
        names = list(flows)[:1]
    if not names:
        return
    allmag = []
    for n in names:
        f = flows[n]
        h, w = f.shape[:2]
        xs, ys = np.meshgrid(np.arange(w) + 0.5, np.arange(h) + 0.5)
        m = np.hypot(f[..., 0] - xs, f[..., 1] - ys)
        ok = np.isfinite(m) & (valid[n] if valid and n in valid else True)
        allmag.append(m[ok])
    cat = np.concatenate(allmag) if allmag else np.zeros(1)
    vmax = float(np.percentile(cat, 99)) if cat.size else 1.0
    fig, axes = plt.subplots(1, len(names) + 1, figsize=(3.2 * (len(names) + 1), 2.4), squeeze=False)
    for a, n in zip(axes[0], names):
        a.imshow(flow_to_rgb(flows[n], valid.get(n) if valid else None, vmax))
        a.set_title(f"flow {n}", fontsize=9)
        a.set_xticks([])
        a.set_yticks([])
    # legend wheel
    s = 64
    yy, xx = np.mgrid[0:s, 0:s] + 0.5
    wheel = np.stack([xx - s / 2, yy - s / 2], axis=-1) * (vmax / (s / 2))
    wheel_flow = wheel + np.stack(np.meshgrid(np.arange(s) + 0.5, np.arange(s) + 0.5), axis=-1)
    inside = np.hypot(xx - s / 2, yy - s / 2) <= s / 2
    a = axes[0][-1]
    a.imshow(flow_to_rgb(wheel_flow, inside, vmax))
    a.set_title(f"key (full colour = {vmax:.1f} px)", fontsize=8)
    a.set_xticks([])
    a.set_yticks([])
    _save(fig, path, title, dpi=100)


# ---------------------------------------------------------------------------------------- sweeps
def sweep_plot(path: str | os.PathLike, sweep: dict[str, list[tuple[float, dict]]], xlabel: str,
               title: str = "") -> None:
    """Quality versus motion magnitude: PSNR (whole / specular) and ꟻLIP (specular) per method.

    Args:
        sweep: {method: [(magnitude, all_metrics dict), ...]}.
    """
    plt = _plt()
    keys = [("psnr", "PSNR whole (dB)"), ("psnr_spec", "PSNR specular (dB)"), ("flip_spec", "ꟻLIP specular (lower = better)")]
    fig, axes = plt.subplots(1, 3, figsize=(12, 3.2))
    for ax, (k, lab) in zip(axes, keys):
        for method, pts in sweep.items():
            pts = sorted(pts, key=lambda p: p[0])
            xs = [p[0] for p in pts]
            ys = [np.nan if p[1].get(k) is None else p[1][k] for p in pts]
            ax.plot(xs, ys, "o-", label=method, ms=3)
        ax.set_xlabel(xlabel)
        ax.set_ylabel(lab)
        if all(p[0] > 0 for pts in sweep.values() for p in pts):
            ax.set_xscale("log")  # the magnitudes are a geometric series
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    _save(fig, path, title, dpi=110)


# ---------------------------------------------------------------------------------------- animation
def labelled_row(panels: Sequence[tuple[str, np.ndarray]], gap: int = 4) -> np.ndarray:
    """Linear images side by side with a caption strip above each: (H + bar, ΣW + gaps, 3) uint8."""
    from PIL import Image, ImageDraw, ImageFont

    h = max(p[1].shape[0] for p in panels)
    bar = 18 if h < 200 else 24
    try:
        font = ImageFont.load_default(size=bar - 6)
    except TypeError:  # Pillow < 10.1
        font = ImageFont.load_default()
    width = sum(p[1].shape[1] for p in panels) + gap * (len(panels) - 1)
    out = Image.new("RGB", (width, h + bar), (24, 24, 24))
    draw = ImageDraw.Draw(out)
    x = 0
    for label, img in panels:
        out.paste(Image.fromarray(to_uint8(img)), (x, bar))
        draw.text((x + 4, 2), label, fill=(235, 235, 235), font=font)
        x += img.shape[1] + gap
    return np.asarray(out)


def save_gif(path: str | os.PathLike, frames: Sequence[np.ndarray], fps: float = 4.0) -> None:
    """An endlessly looping animated GIF of uint8 frames (imageio / Pillow)."""
    import imageio.v3 as iio

    with atomic_path(path, "animation") as tmp:
        iio.imwrite(tmp, np.stack(frames), extension=".gif", duration=int(1000 / fps), loop=0)
