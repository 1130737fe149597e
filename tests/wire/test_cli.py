"""`specwarp encode / inspect / decode` round trip through files, in subprocesses."""
from __future__ import annotations

import json

import numpy as np

from specwarp import RayTree

from conftest import run_cli
from wire_trees import smooth_tree


def test_cli_roundtrip(tmp_path):
    t = smooth_tree(45, 80)
    src, frame, out = tmp_path / "tree.exr", tmp_path / "frame.swt", tmp_path / "back.exr"
    t.save(src)
    r = run_cli("encode", str(src), "-o", str(frame), "--depth-map", "log", "--compress", "zstd", "--level", "5", "--json", timeout=120)
    assert r.returncode == 0, r.stderr
    rep = json.loads(r.stdout)
    assert rep["frame_bytes"] == frame.stat().st_size and rep["compression_ratio"] > 1
    assert rep["paper_formula_bytes"] == (45 * 80 * (3 * 40 + 1 + 1) + 192) / 8
    r = run_cli("inspect", str(frame), "--verify", timeout=120)
    assert r.returncode == 0 and "formula" in r.stdout, r.stderr
    r = run_cli("decode", str(frame), "-o", str(out), timeout=120)
    assert r.returncode == 0, r.stderr
    u = RayTree.load(out)
    assert u.camera == t.camera and u.paths == t.paths
    for p in t.paths:
        assert np.array_equal(u.nodes[p].valid, t.nodes[p].valid)
    # a damaged frame is a one-line typed error, exit code 2, no traceback
    (tmp_path / "bad.swt").write_bytes(frame.read_bytes()[:100])
    r = run_cli("decode", str(tmp_path / "bad.swt"), timeout=120)
    assert r.returncode == 2 and "Traceback" not in r.stderr and "header" in r.stderr
    r = run_cli("encode", str(src), "--compress", "none", "--depth-map", "half", "-o", str(frame), timeout=120)
    assert r.returncode == 0 and "formula" in r.stdout, r.stderr
