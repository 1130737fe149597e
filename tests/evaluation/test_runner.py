"""Plumbing of the evaluation: option parsing, JSON sanitising, schema check, figure writers (no renders)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from specwarp.evaluation import figures as F
from specwarp.evaluation.evaluate import parse_motions, parse_pair, validate_results
from specwarp.evaluation.runner import EvalError, jsonable, parse_methods, summarise_curves


def test_parse_methods():
    assert parse_methods(None) == ["none", "naive", "diffuse", "ours-gd", "ours-gn"]
    assert parse_methods("naive,ours") == ["naive", "ours-gd", "ours-gn"]
    assert parse_methods("gn, naive, ours-gn") == ["ours-gn", "naive"]
    with pytest.raises(EvalError, match="^methods:"):
        parse_methods("best")
    with pytest.raises(EvalError, match="^methods:"):
        parse_methods(",")


def test_parse_motions_and_pairs():
    assert parse_motions("sideways=0.05,turn") == [("sideways", 0.05), ("turn", None)]
    assert parse_pair("chrome-sphere:orbit=10", "sweep") == ("chrome-sphere", "orbit", 10.0)
    assert parse_pair("none", "sweep") is None
    for bad in ("spin", "turn=x"):
        with pytest.raises(EvalError, match="^motions:"):
            parse_motions(bad)
    with pytest.raises(EvalError, match="^sweep:"):
        parse_pair("chrome-sphere", "sweep")


def test_jsonable_removes_non_finite_numbers():
    d = jsonable({"a": float("inf"), "b": np.float32(2.5), "c": [np.int64(3), float("nan")], "d": np.bool_(True),
                  "e": np.arange(2)})
    assert d == {"a": None, "b": 2.5, "c": [3, None], "d": True, "e": [0, 1]}


def test_summarise_curves_closed_form():
    # 3 pixels: Δ halves per iteration from 4°, 2°, and one undefined pixel
    c = np.array([[4.0 / 2**k, 2.0 / 2**k, np.nan] for k in range(4)])
    s = summarise_curves({"gd": c})["gd"]
    assert s["k"] == [0, 1, 2, 3] and s["pixels"] == 3
    assert s["median_deg"] == pytest.approx([3.0, 1.5, 0.75, 0.375])
    # below ε = 1° (strictly), of 3 pixels (undefined counts as not converged): 4,2 | 2,1 | 1,.5 | .5,.25
    assert s["fraction_below_eps"] == pytest.approx([0, 0, 1 / 3, 2 / 3])


def test_validate_results_finds_missing_keys():
    errs = validate_results({"format": "specwarp-eval", "cases": [{"id": "x", "methods": {"naive": {"psnr": 1.0}}}]})
    assert any("missing key machine" in e for e in errs)
    assert any("cases[0]: missing scene" in e for e in errs)
    assert any("methods.naive: missing ssim" in e for e in errs)


def test_flow_colour_wheel_directions():
    h, w = 9, 11
    xs, ys = np.meshgrid(np.arange(w) + 0.5, np.arange(h) + 0.5)
    right = np.stack([xs + 2.0, ys], -1)  # every new pixel reads 2 px to the right: hue 0 (red)
    rgb = F.flow_to_rgb(right, max_px=2.0)
    assert rgb.dtype == np.uint8 and rgb.shape == (h, w, 3)
    assert tuple(rgb[4, 5]) == (255, 0, 0)
    zero = F.flow_to_rgb(np.stack([xs, ys], -1), max_px=1.0)
    assert tuple(zero[0, 0]) == (255, 255, 255)  # no motion: white
    inval = F.flow_to_rgb(right, valid=np.zeros((h, w), bool))
    assert inval.max() == 0  # invalid: black


def test_labelled_row_and_gif(tmp_path):
    import imageio.v3 as iio

    a = np.full((30, 40, 3), 0.2, np.float32)
    row = F.labelled_row([("a", a), ("b", a * 2)], gap=4)
    assert row.shape[1] == 84 and row.shape[0] > 30 and row.dtype == np.uint8
    F.save_gif(tmp_path / "x.gif", [row, row[::-1].copy()])
    g = iio.imread(tmp_path / "x.gif")
    assert g.shape[0] == 2 and g.shape[1:3] == row.shape[:2]
