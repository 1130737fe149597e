"""``specwarp warp --tree-out``: the warped ray tree in the renderer's EXR format round-trips
through the reader, its per-node colours are the warp's, and at the tree's own view it is the
renderer's tree again (closed form: the identity warp)."""
from __future__ import annotations

import json

import numpy as np
import pytest

from conftest import run_cli

pytestmark = pytest.mark.slow  # renders and warps pool, then reads and writes trees: ~25 s


@pytest.fixture(scope="module")
def files(tmp_path_factory, backend_name):
    from specwarp.server import load_scene, render

    d = tmp_path_factory.mktemp("treeout")
    sc = load_scene("glass-panes")
    cam = sc.default_camera(96, 54)
    start = render(sc, cam, depth=2)
    start.tree.save(d / "a.exr")
    new = cam.with_pose(cam.world_to_cam @ np.array([[1, 0, 0, -0.08], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]]))
    new.save(d / "new.json")
    cam.save(d / "same.json")
    render(sc, new, depth=2).tree.save(d / "b.exr")
    return d


def test_tree_out_round_trips_and_holds_the_warps_nodes(files, backend_name):
    from specwarp.camera import Camera
    from specwarp.client import Warper
    from specwarp.client.treeout import node_metrics, warped_tree
    from specwarp.raytree import RayTree

    d = files
    r = run_cli("warp", str(d / "a.exr"), "--camera", str(d / "new.json"), "-o", str(d / "w.png"), "--tree-out", str(d / "w.exr"))
    assert r.returncode == 0, r.stderr
    w = RayTree.load(d / "w.exr")
    assert w.paths == ["D", "R", "RR", "RT", "T", "TR", "TT"] and w.meta["warped"] and w.meta["method"] == "ours"
    assert set(w.delta) == {"R", "RR", "RT", "T", "TR", "TT"}
    # the same warp in this process: the file holds its nodes (colour where found, nothing else)
    src = RayTree.load(d / "a.exr")
    cam = Camera.load(d / "new.json")
    warper = Warper(96, 54)
    res = warper.warp(warper.prepare(src), cam, return_nodes=True, return_flows=True)
    mine = warped_tree(res, cam, src.materials, source=src)
    for p in w.paths:
        assert np.array_equal(w.nodes[p].valid, mine.nodes[p].valid), p
        assert np.array_equal(w.nodes[p].rgb, mine.nodes[p].rgb), p
        np.testing.assert_array_equal(w.nodes[p].z, mine.nodes[p].z)
        assert (w.nodes[p].valid <= res.nodes[p][1]).all(), p
        v = w.nodes[p].valid
        np.testing.assert_array_equal(w.nodes[p].rgb[v], res.node_data[p]["rgb"][v])
    for p in w.delta:
        np.testing.assert_array_equal(w.delta[p], mine.delta[p])
        assert np.isnan(w.delta[p][~w.nodes[p].valid]).all()
    # saving what was loaded gives the same file content
    w.save(d / "w2.exr")
    w2 = RayTree.load(d / "w2.exr")
    for p in w.paths:
        assert np.array_equal(w2.nodes[p].rgb, w.nodes[p].rgb) and np.array_equal(w2.nodes[p].z, w.nodes[p].z)
    # per node against the renderer's tree of the new view: every node found somewhere, D closely
    met = node_metrics(RayTree.load(d / "b.exr"), w)
    assert met["D"]["coverage"] > 0.95 and met["D"]["psnr"] > 20.0  # measured 97 %, 22.3 dB (a 1-spp checker at 96x54)
    assert met["T"]["coverage"] > 0.5 and met["R"]["pixels"] > 0


def test_tree_out_at_the_trees_own_view_is_the_tree(files, backend_name):
    """The identity warp: every node the warp finds has the renderer's colour (≥ 60 dB) and Z
    (median relative error < 1e-4) at the same pixels, and D is found everywhere. (How much of
    each specular node the solver finds is the client's fidelity, not asserted here; measured:
    R/T ≥ 90 %, RR 66 % on glass-panes.)"""
    from specwarp.client.treeout import node_metrics
    from specwarp.raytree import RayTree

    d = files
    r = run_cli("warp", str(d / "a.exr"), "--camera", str(d / "same.json"), "-o", str(d / "s.png"), "--tree-out", str(d / "s.exr"),
                "--json")
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout.strip().splitlines()[-1])["output"].endswith("s.png")
    w, a = RayTree.load(d / "s.exr"), RayTree.load(d / "a.exr")
    met = node_metrics(a, w)
    assert met["D"]["coverage"] > 0.999
    for p, m in met.items():
        if m["pixels"] > 20:
            assert m["psnr"] >= 60.0 and m["coverage"] > 0.3, (p, m)
            b = w.nodes[p].valid & a.nodes[p].valid & np.isfinite(a.nodes[p].z)
            assert np.median(np.abs(w.nodes[p].z[b] - a.nodes[p].z[b]) / a.nodes[p].z[b]) < 1e-4, p


def test_tree_out_errors(files):
    d = files
    for extra, msg in ((["--method", "naive"], "--tree-out: needs --method ours or diffuse"),
                       ([], "ending in .exr")):
        out = str(d / "x.exr") if extra else str(d / "x.png")
        r = run_cli("warp", str(d / "a.exr"), "--camera", str(d / "new.json"), "-o", str(d / "x.png"), "--tree-out", out, *extra)
        assert r.returncode == 2 and msg in r.stderr and "Traceback" not in r.stderr
