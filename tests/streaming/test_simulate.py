"""``specwarp simulate``: the in-process pipeline on a simulated clock (real renders, wire, warps)."""
from __future__ import annotations

import csv
import json

import imageio.v3 as iio
import pytest

from cli_text import md_tables
from conftest import run_cli

pytestmark = pytest.mark.slow  # two simulate runs as subprocesses: ~12 s


def _simulate(tmp_path_factory, trajectory: str):
    out = tmp_path_factory.mktemp("sim")
    r = run_cli("simulate", "pool", "--latency", "100ms", "--server-fps", "10", "--display-fps", "10",
                "--duration", "1.0", "--width", "160", "--height", "90", "--trajectory", trajectory,
                "--magnitude", "5", "--out", str(out), "--json", timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    with open(out / "quality.csv") as f:
        rows = list(csv.DictReader(f))
    return out, json.loads(r.stdout.strip().splitlines()[-1]), rows


@pytest.fixture(scope="module")
def sim(tmp_path_factory):
    """Head motion (mostly rotation, the client's default trajectory)."""
    return _simulate(tmp_path_factory, "head-wander")


@pytest.fixture(scope="module")
def sim_sway(tmp_path_factory):
    """Sideways head sway (translation: parallax, where reflections and refractions move differently
    from the surface they are seen in; under pure rotation every layer moves alike and the naive
    warp is already right)."""
    return _simulate(tmp_path_factory, "sway")


def test_simulate_writes_video_plot_and_table(sim):
    out, s, rows = sim
    assert s["ticks"] == 10 == len(rows) and s["ticks_without_tree"] == 0
    gif = iio.imread(out / "side_by_side.gif", index=None)
    assert gif.shape[0] == 10 and gif.shape[2] == 4 * 160  # none | naive | ours | ground truth
    assert (out / "quality_over_time.png").stat().st_size > 1000
    # quality.md: a column per method, its mean rows are summary.json's means
    table = md_tables((out / "quality.md").read_text())[0]
    head = table[0]
    means = {row[0]: row for row in table[1:] if row[0].startswith("mean")}
    for m in ("none", "naive", "ours"):
        c = head.index(f"PSNR {m} (dB)")
        assert means["mean"][c] == f"{s[f'psnr_{m}_mean']:.2f}", (m, means)
        assert means["mean, specular pixels"][c] == f"{s[f'psnr_spec_{m}_mean']:.2f}", (m, means)
    # the simulated clock: 100 ms each way -> every displayed tree is 200..(200 + 100 + 100) ms old
    for r in rows:
        assert 200.0 - 1e-6 <= float(r["tree_age_ms"]) <= 400.0 + 1e-6


def test_simulate_warping_beats_the_stale_frame(sim):
    _, s, rows = sim
    assert s["psnr_naive_mean"] > s["psnr_none_mean"] + 1.0
    assert s["psnr_ours_mean"] > s["psnr_none_mean"] + 1.0


def test_simulate_ours_closest_to_ground_truth_at_100ms(sim_sway):
    """100 ms each way, 10 Hz server, sideways sway of ±5 % of the scene scale: the per-node warp is
    closer to the ground truth of every displayed pose than no warp and the naive warp, on the
    whole image and on the specular pixels (means over the displayed frames)."""
    _, s, rows = sim_sway
    print("SIMULATE sway", json.dumps({k: round(v, 2) for k, v in s.items() if k.startswith("psnr") and v}))
    assert s["psnr_ours_mean"] > s["psnr_naive_mean"] > s["psnr_none_mean"]
    assert s["psnr_spec_ours_mean"] > s["psnr_spec_naive_mean"] > s["psnr_spec_none_mean"]
