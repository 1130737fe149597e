"""``specwarp warp`` as a user types it (subprocess, tiny analytic tree)."""
from __future__ import annotations

import json

import numpy as np

from conftest import run_cli
from synthetic import mirror_camera, mirror_scene


def test_warp_cli_writes_image_nodes_flow_and_stats(tmp_path):
    tree, _ = mirror_scene(mirror_camera(80, 45))
    tree.save(tmp_path / "tree.exr")
    mirror_camera(80, 45, eye=(0.2, 1.5, 4.0)).save(tmp_path / "new.json")
    r = run_cli("warp", str(tmp_path / "tree.exr"), "--camera", str(tmp_path / "new.json"), "-o", str(tmp_path / "out.png"),
                "--solver", "gd", "--nodes", str(tmp_path / "nodes"), "--flow", str(tmp_path / "flow.png"),
                "--stats", str(tmp_path / "stats.json"), "--backend", "llvm", timeout=240)
    assert r.returncode == 0, r.stderr
    import imageio.v3 as iio

    img = iio.imread(tmp_path / "out.png")
    assert img.shape == (45, 80, 3)
    assert iio.imread(tmp_path / "flow.png").shape == (45, 160, 3)  # D and R panels
    assert sorted(p.name for p in (tmp_path / "nodes").iterdir()) == ["D.png", "R.png"]
    st = json.loads((tmp_path / "stats.json").read_text())
    assert {"stages_ms", "compile_ms", "converged", "holes", "iterations"} <= set(st)
    assert 0.5 < st["converged"]["R"] <= 1.0 and np.isfinite(st["stages_ms"]["total"])


def test_warp_cli_rejects_a_camera_of_another_size(tmp_path):
    tree, _ = mirror_scene(mirror_camera(80, 45))
    tree.save(tmp_path / "tree.exr")
    mirror_camera(64, 36).save(tmp_path / "new.json")
    r = run_cli("warp", str(tmp_path / "tree.exr"), "--camera", str(tmp_path / "new.json"), "-o", str(tmp_path / "out.png"), timeout=120)
    assert r.returncode == 2
    assert "camera: expected size 80x45" in r.stderr and "Traceback" not in r.stderr


def test_warp_cli_px_tol_rejects_stalled_lanes_and_bad_values(tmp_path):
    """``--px-tol 0.5`` accepts no more reflection pixels than the default, and a non-positive
    value is a one-line error naming the option."""
    cam = mirror_camera(80, 45)
    tree, _ = mirror_scene(cam)
    tree.save(tmp_path / "tree.exr")
    mirror_camera(80, 45, eye=(0.2, 1.55, 4.05)).save(tmp_path / "new.json")
    conv = {}
    for name, extra in (("default", []), ("px", ["--px-tol", "0.5"])):
        r = run_cli("warp", str(tmp_path / "tree.exr"), "--camera", str(tmp_path / "new.json"), "-o", str(tmp_path / f"{name}.png"),
                    "--stats", str(tmp_path / f"{name}.json"), *extra, timeout=120)
        assert r.returncode == 0, r.stderr
        conv[name] = json.loads((tmp_path / f"{name}.json").read_text())["converged"]["R"]
    assert 0.5 < conv["px"] <= conv["default"] + 1e-9, conv
    r = run_cli("warp", str(tmp_path / "tree.exr"), "--camera", str(tmp_path / "new.json"), "-o", str(tmp_path / "bad.png"),
                "--px-tol", "-1", timeout=120)
    assert r.returncode == 2 and "--px-tol" in r.stderr and "Traceback" not in r.stderr
