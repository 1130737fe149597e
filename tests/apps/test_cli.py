"""CLI of the applications: bad input gives a one-line error naming the field (exit 2), run as
subprocesses. Runs against a small analytic tree (a diffuse plane at distance 4), so it needs
neither the renderer nor the client: every check here fails before the first warp."""
from __future__ import annotations

import numpy as np
import pytest

from conftest import run_cli
from specwarp.camera import Camera
from specwarp.raytree import Node, RayTree


@pytest.fixture(scope="module")
def plane_tree(tmp_path_factory):
    d = tmp_path_factory.mktemp("apps_cli")
    cam = Camera.look_at([0, 0, 4], [0, 0, 0], [0, 1, 0], width=32, height=18, fov_y_deg=40)
    dirs = cam.ray_directions()
    z = (4.0 / -dirs[..., 2]).astype(np.float32)  # ray length to the plane z = 0
    rgb = np.full((18, 32, 3), 0.5, np.float32)
    tree = RayTree(cam, {"D": Node(rgb, z, np.ones((18, 32), bool))}, {"D": np.zeros((18, 32), np.int32)})
    path = d / "tree.exr"
    tree.save(path)
    cam.with_size(64, 36).save(d / "big.json")
    cam.save(d / "end.json")
    return d, str(path)


@pytest.mark.parametrize(
    "args, field",
    [
        (["stereo", "{t}", "--ipd", "-0.1", "-o", "{d}/l.png", "{d}/r.png"], "ipd"),
        (["stereo", "{t}", "--ipd", "nan", "-o", "{d}/l.png", "{d}/r.png"], "ipd"),
        (["stereo", "{t}", "--ipd", "3.0", "-o", "{d}/l.png", "{d}/r.png"], "ipd: expected at most"),
        (["stereo", "{t}"], "output"),
        (["stereo", "{t}", "-o", "{d}/l.jpg", "{d}/r.png"], "output"),
        (["stereo", "{t}", "-o", "{d}/nofolder/l.png", "{d}/r.png"], "does not exist"),
        (["stereo", "{t}", "--aperture", "0.01", "-o", "{d}/l.png", "{d}/r.png"], "focus_distance"),
        (["stereo", "{d}/missing.exr", "-o", "{d}/l.png", "{d}/r.png"], "tree"),
        (["multiview", "{t}", "--views", "0", "--baseline", "0.1", "-o", "{d}/mv"], "views"),
        (["multiview", "{t}", "--views", "300", "--baseline", "0.1", "-o", "{d}/mv"], "views"),
        (["multiview", "{t}", "--views", "4", "--baseline", "-1", "-o", "{d}/mv"], "baseline"),
        (["dof", "{t}", "--aperture", "0", "--focus-distance", "4", "-o", "{d}/o.png"], "aperture"),
        (["dof", "{t}", "--aperture", "0.05", "--focus-distance", "-4", "-o", "{d}/o.png"], "--focus-distance"),
        (["dof", "{t}", "--aperture", "0.05", "--focus-distance", "4", "--samples", "0", "-o", "{d}/o.png"], "samples"),
        (["dof", "{t}", "--aperture", "0.05", "--focus-at", "99", "3", "-o", "{d}/o.png"], "focus_at"),
        (["motion-blur", "{t}", "--to", "{d}/big.json", "-o", "{d}/o.png"], "end_camera"),
        (["motion-blur", "{t}", "--to", "{d}/nothere.json", "-o", "{d}/o.png"], "cannot read camera file"),
        (["motion-blur", "{t}", "--to", "{d}/end.json", "--shutter", "0.5", "0.2", "-o", "{d}/o.png"], "shutter"),
    ],
)
def test_bad_input_is_a_clear_error(plane_tree, args, field, capsys):
    """In-process (``specwarp.cli.main``, what the console script calls) for speed; the
    subprocess test below checks the same path end to end."""
    from specwarp.cli import main

    d, t = plane_tree
    rc = main([*[a.format(d=d, t=t) for a in args], "--backend", "llvm"])
    err = capsys.readouterr().err
    assert rc == 2, err
    assert field in err, err
    assert len(err.strip().splitlines()) == 1, err


def test_bad_input_subprocess(plane_tree):
    d, t = plane_tree
    r = run_cli("stereo", t, "--ipd", "-1", "-o", f"{d}/l.png", f"{d}/r.png", timeout=120)
    assert r.returncode == 2 and "ipd" in r.stderr and "Traceback" not in r.stderr, r.stderr


def test_help_lists_every_application():
    """``specwarp --help`` lists the four applications as commands (the parsed command list of the
    top-level page), and each application's page documents every option of its parser."""
    from specwarp.cli import build_parser

    from cli_text import assert_help_documents, help_commands, subparser

    r = run_cli("--help", timeout=60)
    assert r.returncode == 0, r.stderr
    commands = help_commands(r.stdout)
    parser = build_parser()
    for cmd in ("stereo", "multiview", "dof", "motion-blur"):
        assert commands.get(cmd), (cmd, commands)  # listed, with a one-line description
        page = subparser(parser, cmd).format_help()
        assert_help_documents(page, subparser(parser, cmd), f"specwarp {cmd}", require_help=True)
    r = run_cli("dof", "--help", timeout=60)  # the page a user gets is the parser's page
    assert r.returncode == 0
    dof = assert_help_documents(r.stdout, subparser(parser, "dof"), "specwarp dof", require_help=True)
    assert dof["--focus-distance"] and dof["--aperture"], dof


# --------------------------------------------------------------------------- smoke runs (real tree)
@pytest.fixture(scope="module")
def pool_tree(tmp_path_factory, backend_name):
    from specwarp.poses.motions import make
    from specwarp.server import load_scene, render

    d = tmp_path_factory.mktemp("apps_cli_pool")
    scene = load_scene("pool")
    cam = scene.default_camera(64, 36)
    render(scene, cam).tree.save(d / "tree.exr")
    make("sideways-turn", cam, 0.03, scale=scene.scale)[-1].save(d / "end.json")
    return d


def _png(path):
    import imageio.v3 as iio

    return iio.imread(path)


@pytest.mark.slow
@pytest.mark.parametrize(
    "args, outputs",
    [
        (["stereo", "{d}/tree.exr", "--ipd", "0.1", "-o", "{d}/l.png", "{d}/r.png", "--side-by-side", "{d}/sbs.png",
          "--anaglyph", "{d}/a.png"], {"l.png": (36, 64), "r.png": (36, 64), "sbs.png": (36, 128), "a.png": (36, 64)}),
        (["stereo", "{d}/tree.exr", "--ipd", "0.1", "--eye", "left", "--aperture", "0.1", "--focus-distance", "6",
          "--to", "{d}/end.json", "--samples", "3", "-o", "{d}/cl.png", "{d}/cr.exr"], {"cl.png": (36, 64)}),
        (["multiview", "{d}/tree.exr", "--views", "5", "--baseline", "0.3", "-o", "{d}/mv", "--quilt", "{d}/q.png"],
         {"mv/view_000.png": (36, 64), "mv/view_004.png": (36, 64), "q.png": (72, 192)}),
        (["dof", "{d}/tree.exr", "--aperture", "0.1", "--focus-at", "32", "20", "--samples", "4", "-o", "{d}/dof.png"],
         {"dof.png": (36, 64)}),
        (["motion-blur", "{d}/tree.exr", "--to", "{d}/end.json", "--samples", "4", "--method", "naive", "-o", "{d}/mb.png"],
         {"mb.png": (36, 64)}),
    ],
)
def test_cli_runs(pool_tree, args, outputs):
    d = pool_tree
    r = run_cli(*[a.format(d=d) for a in args], "--json", "--backend", "llvm", timeout=240)
    assert r.returncode == 0, r.stderr
    import json

    info = json.loads(r.stdout)
    assert info["warps"] == info["images"] * info["samples"]
    for name, shape in outputs.items():
        img = _png(d / name)
        assert img.shape == (*shape, 3) and img.dtype == np.uint8
        assert img.max() > 0  # not a black image


def test_focus_at_reads_the_view_depth_of_the_pixel(plane_tree):
    """The plane z = 0 seen from (0, 0, 4) looking down −Z: view depth 4 at every pixel."""
    from specwarp.cli.apps import _focus_from_pixel
    from specwarp.raytree import RayTree

    tree = RayTree.load(plane_tree[1])
    for x, y in ((0, 0), (31.5, 17.2), (16, 9)):
        assert abs(_focus_from_pixel(tree, x, y) - 4.0) < 1e-5


def test_docs_python_example_runs(pool_tree, monkeypatch):
    """The Python API example of docs/apps.md runs as written (on a 64x36 pool tree)."""
    import os
    import re

    doc = open(os.path.join(os.path.dirname(__file__), "..", "..", "docs", "apps.md")).read()
    code = re.search(r"```python\n(.*?)```", doc, re.S).group(1)
    monkeypatch.chdir(pool_tree)
    ns: dict = {}
    exec(compile(code, "docs/apps.md", "exec"), ns)
    assert ns["pair"].left.image.shape == (36, 64, 3)
    assert len(ns["views"]) == 9 and ns["dof"].shape == ns["blur"].shape == (36, 64, 3)
    assert len(ns["both"].left.cameras) == 16
