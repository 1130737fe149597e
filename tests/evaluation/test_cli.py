"""`specwarp demo`, `eval` and `bench` end to end at tiny sizes, as a newcomer runs them (subprocesses)."""
from __future__ import annotations

import json
import os
import re

import numpy as np
import pytest

from cli_text import html_tables, md_tables, rich_tables
from conftest import run_cli
from specwarp.evaluation.evaluate import REQUIRED_METHOD_KEYS, validate_results


def _read_image(path):
    import imageio.v3 as iio

    assert os.path.getsize(path) > 0, path
    a = iio.imread(path)
    return a


def _assert_real_image(path, min_w=50, min_h=30):
    a = _read_image(path)
    assert a.ndim == 3 and a.shape[1] >= min_w and a.shape[0] >= min_h, (path, a.shape)
    assert float(a[..., :3].std()) > 1.0, f"{path} is a constant image"


def _assert_index_html(out, must_show, md_file):
    """index.html next to the report: every image it shows exists, it shows ``must_show``, and it
    shows every table of ``md_file`` (the same cells)."""
    page = (out / "index.html").read_text()
    srcs = re.findall(r'<img src="([^"]+)"', page)
    for src in srcs:
        assert (out / src).is_file(), src
    for name in must_show:
        assert name in srcs, (name, srcs)
    shown = html_tables(page)
    tables = [[[c.replace("`", "") for c in row] for row in t] for t in md_tables((out / md_file).read_text())]
    assert tables and all(t in shown for t in tables), (tables, shown)
    return srcs


@pytest.fixture(scope="module")
def demo_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo")
    r = run_cli("demo", "--width", "160", "--height", "90", "--poses", "3", "--out", str(out), timeout=240)
    assert r.returncode == 0, r.stderr[-3000:]
    return out, r


@pytest.mark.slow
def test_demo_writes_what_it_says(demo_run):
    out, r = demo_run
    from specwarp.evaluation.demo import FILES

    for f in FILES:
        assert (out / f).is_file() and (out / f).stat().st_size > 0, f
    doc = json.loads((out / "metrics.json").read_text())
    # it says where the results are and prints the metrics table: one row per pose, metrics.json's numbers
    (where,) = re.findall(r"^Results in (.+?)/ : report\.md", r.stdout, re.M)
    assert os.path.samefile(where, out), (where, out)
    (table,) = rich_tables(r.stdout)
    rows = [row for row in table if row[0].isdigit()]
    assert [int(row[0]) for row in rows] == [p["pose"] for p in doc["poses"]], table
    for row, p in zip(rows, doc["poses"]):
        assert row[2:4] == [f"{p['naive']['psnr']:.2f}", f"{p['ours-gn']['psnr']:.2f}"], (row, p["pose"])
    assert doc["settings"]["scene"] == "pool" and doc["settings"]["poses"] == 3
    assert [p["pose"] for p in doc["poses"]] == [0, 1, 2]
    for p in doc["poses"]:
        for lab in ("naive", "ours-gn"):
            assert isinstance(p[lab]["psnr"], float) and isinstance(p[lab]["psnr_spec"], float)
    # one tree, poses moving away from it: the eye moves monotonically
    shifts = [p["eye_shift"] for p in doc["poses"]]
    assert shifts[0] == 0.0 and shifts[1] < shifts[2]
    # the animation has one frame per pose, three panels side by side
    import imageio.v3 as iio

    gif = iio.imread(out / "side_by_side.gif")
    assert gif.shape[0] == 3 and gif.shape[2] >= 3 * 160
    for i in range(3):
        for k in ("naive", "ours", "truth"):
            _assert_real_image(out / "frames" / f"pose_{i}_{k}.png", 160, 90)
    _assert_real_image(out / "comparison.png")
    # report.md carries metrics.md's tables (per pose; the guard band's border region), with the JSON's numbers
    rep_tables = md_tables((out / "report.md").read_text())
    metrics_md = md_tables((out / "metrics.md").read_text())
    assert len(metrics_md) == 2 and all(t in rep_tables for t in metrics_md), (metrics_md, rep_tables)
    per_pose, border = metrics_md
    assert per_pose[0][:4] == ["pose", "t (ms)", "PSNR naive", "PSNR ours"], per_pose[0]
    for row, p in zip(per_pose[1:], doc["poses"]):
        assert row[:4] == [str(p["pose"]), f"{p['t_ms']:.0f}", f"{p['naive']['psnr']:.2f}", f"{p['ours-gn']['psnr']:.2f}"], row
    assert border[0][:2] == ["pose", "border %"], border[0]
    assert [row[1] for row in border[1:]] == [f"{100 * p['border_fraction']:.1f}" for p in doc["poses"]], border
    srcs = _assert_index_html(out, ["side_by_side.gif", "comparison.png", "frames/pose_2_ours.png"], "metrics.md")
    # one panel order everywhere: naive | ours | ground truth
    i = srcs.index("frames/pose_1_naive.png")
    assert srcs[i:i + 3] == ["frames/pose_1_naive.png", "frames/pose_1_ours.png", "frames/pose_1_truth.png"]
    # the ray tree it wrote is a valid specwarp tree of the start pose
    from specwarp.raytree import RayTree

    tree = RayTree.load(out / "tree.exr")
    # rendered with the default guard band (0.1 of the width/height on each side) around the displayed view
    assert tree.paths == ["D", "R", "T"] and tree.shape == (108, 192) and doc["settings"]["guard_band"] == 0.1
    assert all("psnr_border" in p for p in doc["poses"])
    from specwarp.poses import load_trajectory

    ts, cams = load_trajectory(out / "trajectory.json")
    assert len(cams) == 3 and ts[-1] == pytest.approx(0.15)
    np.testing.assert_allclose(cams[0].world_to_cam, tree.camera.world_to_cam, atol=1e-9)


@pytest.fixture(scope="module")
def eval_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("eval")
    r = run_cli("eval", "--scenes", "chrome-sphere", "--motions", "sideways-turn", "--methods", "none,naive,ours",
                "--width", "160", "--height", "90", "--sweep", "chrome-sphere:sideways", "--repeats", "1",
                "--convergence", "chrome-sphere:sideways-turn", "--out", str(out), "--json", timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    return out, r


@pytest.mark.slow
def test_eval_json_schema_and_figures(eval_run):
    out, r = eval_run
    doc = json.loads((out / "results.json").read_text())
    assert json.loads(r.stdout) == doc  # --json prints the same document
    assert validate_results(doc) == []
    assert doc["settings"]["methods"] == ["none", "naive", "ours-gd", "ours-gn"]
    (case,) = doc["cases"]
    assert case["id"] == "chrome-sphere/sideways-turn" and case["magnitude"] == 0.03
    assert 0.05 < case["spec_fraction"] < 0.6  # the sphere covers part of the view
    for m, res in case["methods"].items():
        assert set(REQUIRED_METHOD_KEYS) <= set(res)
        assert 0 < res["psnr"] <= 100 and -1 <= res["ssim"] <= 1 and 0 <= res["flip"] <= 1
        assert res["spec_fraction"] == case["spec_fraction"]
    assert case["methods"]["ours-gn"]["timings_ms"] and case["methods"]["ours-gn"]["converged"]
    # the summary of one case is that case
    assert doc["summary"]["naive"]["psnr"] == pytest.approx(case["methods"]["naive"]["psnr"])
    # the figures exist and are real images
    for key in ("grid", "flow"):
        _assert_real_image(out / case["figures"][key])
    (sw,) = doc["sweeps"]
    assert len(sw["magnitudes"]) == 5 and all(len(v) == 5 for v in sw["methods"].values())
    _assert_real_image(out / sw["figure"])
    (cv,) = doc["convergence"]
    assert cv["available"] is True
    for s in ("gd", "gn"):
        d = cv["solvers"][s]
        assert d["k"] == list(range(11)) and d["pixels"] > 10
        assert all(0 <= f <= 1 for f in d["fraction_below_eps"])
    _assert_real_image(out / cv["figure"])
    # results.md's case table holds the JSON's numbers: one row per method, PSNR/SSIM as written
    (table,) = [t for t in md_tables((out / "results.md").read_text()) if t[0][:3] == ["scene", "motion", "method"]]
    head, rows = table[0], table[1:]
    col = {h: i for i, h in enumerate(head)}
    mine = {row[col["method"]]: row for row in rows if row[:2] == ["chrome-sphere", "sideways-turn 0.03"]}
    assert sorted(mine) == sorted(doc["settings"]["methods"]), rows
    for m, row in mine.items():
        res = case["methods"][m]
        assert row[col["PSNR dB"]] == f"{res['psnr']:.2f}" and row[col["SSIM"]] == f"{res['ssim']:.4f}", (m, row)
    _assert_index_html(out, [case["figures"]["grid"], case["figures"]["flow"], sw["figure"], cv["figure"]], "results.md")


@pytest.mark.slow
def test_bench_json_fields(tmp_path):
    r = run_cli("bench", "--width", "160", "--height", "90", "--runs", "2", "--warmup", "1", "--render-runs", "1",
                "--out", str(tmp_path), "--json", timeout=240)
    assert r.returncode == 0, r.stderr[-3000:]
    doc = json.loads(r.stdout)
    assert doc == json.loads((tmp_path / "bench.json").read_text())
    # bench.md is the JSON's numbers in the paper's Table 1 layout (stage rows, then the references)
    stages, refs = md_tables((tmp_path / "bench.md").read_text())[:2]
    st = {row[0]: row[1:] for row in stages[1:]}
    assert st["decode total (once per received tree)"] == [f"{doc['prepare_ms']:.2f}"] * 2, st
    assert st["warp total (once per displayed frame)"] == [f"{doc['warp'][s]['total_ms']:.2f}" for s in ("ours-gd", "ours-gn")], st
    assert {k[len("warp: "):] for k in st if k.startswith("warp: ")} == \
        (set(doc["warp"]["ours-gd"]["stages_ms"]) | set(doc["warp"]["ours-gn"]["stages_ms"])) - {"total"}, st
    rr = {row[0]: row[1:] for row in refs[1:]}["re-render the view (renderer)"]
    assert rr == [f"{doc['rerender_ms']:.2f}"] + [f"{doc['ratios'][s]['vs_rerender']:.2f}×" for s in ("ours-gd", "ours-gn")], rr
    assert doc["settings"]["width"] == 160 and doc["settings"]["runs"] == 2
    for lab in ("naive", "ours-gd", "ours-gn"):
        w = doc["warp"][lab]
        assert w["total_ms"] > 0 and w["wall_ms"] > 0 and len(w["wall_runs_ms"]) == 2 and w["stages_ms"]
    assert doc["rerender_ms"] > 0
    bw = doc["bandwidth_floor"]
    # D, R, T: rgb + z + valid (5 floats) each, plus the material index of every node (the server
    # writes leaf materials too): 18 float32 per pixel
    assert bw["bytes"] == 160 * 90 * 18 * 4 and bw["ms"] > 0 and bw["check_sum_rel_err"] < 1e-4
    # the ratios are the documented quotients of the measured times (vs_paper: decode + warp over the
    # paper's Table 1 total)
    w, rr, bwms = doc["warp"], doc["rerender_ms"], bw["ms"]
    for s in ("ours-gd", "ours-gn"):
        r, t = doc["ratios"][s], w[s]["total_ms"]
        assert r["vs_naive"] == pytest.approx(t / w["naive"]["total_ms"], rel=1e-9)
        assert r["vs_rerender"] == pytest.approx(t / rr, rel=1e-9)
        assert r["vs_bandwidth_floor"] == pytest.approx(t / bwms, rel=1e-9)
        assert r["vs_paper"] == pytest.approx((doc["prepare_ms"] + t) / doc["paper_total_ms"], rel=1e-9)
        assert r["vs_paper"] == pytest.approx(doc["full_ms"][s] / doc["paper_total_ms"], rel=1e-9)
    for s in ("ours-gd", "ours-gn"):
        assert set(doc["ratios"][s]) == {"vs_naive", "vs_rerender", "vs_bandwidth_floor", "vs_paper", "frozen_vs_naive_frozen"}
        assert doc["ratios"][s]["frozen_vs_naive_frozen"] > 0


def test_bad_arguments_give_one_line_errors():
    r = run_cli("eval", "--motions", "spin", "--scenes", "pool", "--out", os.devnull, timeout=60)
    assert r.returncode == 2 and "motions:" in r.stderr and "Traceback" not in r.stderr
    r = run_cli("eval", "--methods", "best", "--scenes", "pool", timeout=60)
    assert r.returncode == 2 and "methods:" in r.stderr and "Traceback" not in r.stderr
    r = run_cli("demo", "--width", "0", timeout=60)
    assert r.returncode == 2 and "width" in r.stderr
