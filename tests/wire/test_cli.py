"""`specwarp encode / inspect / decode` round trip through files, in subprocesses."""
from __future__ import annotations

import json

import numpy as np

from specwarp import RayTree

from cli_text import field_table, rich_tables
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
    assert r.returncode == 0, r.stderr
    # the printed size table holds the frame's real numbers (parsed, not searched for words)
    sizes, planes = rich_tables(r.stdout)[:2]
    f = {k: v for k, v in sizes}
    assert f["image"] == "80x45" and f["nodes / depth"] == "3 / 1" and f["compression"] == "zstd", f
    assert f["paper formula P(N·40+D+M)+192 bits"] == f"{rep['paper_formula_bytes']:,.0f} B", f
    assert f["frame"].startswith(f"{frame.stat().st_size:,} B "), f
    head, rows = planes[0], planes[1:]
    col = {name: i for i, name in enumerate(head)}
    assert {row[0] for row in rows} >= {f"{p}.{k}" for p in t.paths for k in ("rgb", "depth", "valid")}, rows
    stored = sum(int(row[col["stored B"]].replace(",", "")) for row in rows)
    assert 0 < stored < frame.stat().st_size, (stored, frame.stat().st_size)  # planes + header = the frame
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
    assert r.returncode == 0, r.stderr
    f = field_table(r.stdout)
    assert f["compression"] == "none" and f["depth mapping"] == "half", f
    assert f["frame"].startswith(f"{frame.stat().st_size:,} B "), f
    raw = int(f["uncompressed frame"].split(" B")[0].replace(",", ""))
    assert raw == frame.stat().st_size, f  # nothing compressed: the frame is its raw size
