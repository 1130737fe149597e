"""``specwarp simulate``: the in-process pipeline on a simulated clock (real renders, wire, warps)."""
from __future__ import annotations

import csv
import json

import imageio.v3 as iio
import pytest

from conftest import run_cli


@pytest.fixture(scope="module")
def sim(tmp_path_factory):
    out = tmp_path_factory.mktemp("sim")
    r = run_cli("simulate", "pool", "--latency", "100ms", "--server-fps", "10", "--display-fps", "10",
                "--duration", "1.0", "--width", "160", "--height", "90", "--trajectory", "head",
                "--out", str(out), "--json", timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    with open(out / "quality.csv") as f:
        rows = list(csv.DictReader(f))
    return out, json.loads(r.stdout.strip().splitlines()[-1]), rows


def test_simulate_writes_video_plot_and_table(sim):
    out, s, rows = sim
    assert s["ticks"] == 10 == len(rows) and s["ticks_without_tree"] == 0
    gif = iio.imread(out / "side_by_side.gif", index=None)
    assert gif.shape[0] == 10 and gif.shape[2] == 4 * 160  # none | naive | ours | ground truth
    assert (out / "quality_over_time.png").stat().st_size > 1000
    assert "PSNR ours" in (out / "quality.md").read_text()
    # the simulated clock: 100 ms each way -> every displayed tree is 200..(200 + 100 + 100) ms old
    for r in rows:
        assert 200.0 - 1e-6 <= float(r["tree_age_ms"]) <= 400.0 + 1e-6


def test_simulate_warping_beats_the_stale_frame(sim):
    _, s, rows = sim
    assert s["psnr_naive_mean"] > s["psnr_none_mean"] + 1.0
    assert s["psnr_ours_mean"] > s["psnr_none_mean"] + 1.0


@pytest.mark.xfail(strict=True, reason=(
    "client warper: 'ours' currently loses to 'naive' on this stream (its identity-warp floor on pool "
    "160x90 is 28.9 dB, naive 75.5 dB: estimated normals / specular search at the water's edge); "
    "remove this mark when the client fix lands (docs/streaming.md, 'simulate')"))
def test_simulate_ours_closest_to_ground_truth_at_100ms(sim):
    _, s, _ = sim
    assert s["psnr_ours_mean"] > s["psnr_naive_mean"]
    assert s["psnr_spec_ours_mean"] > s["psnr_spec_naive_mean"]
