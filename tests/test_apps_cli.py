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
        (["dof", "{t}", "--aperture", "0.05", "--focus-distance", "-4", "-o", "{d}/o.png"], "focus_distance"),
        (["dof", "{t}", "--aperture", "0.05", "--focus-distance", "4", "--samples", "0", "-o", "{d}/o.png"], "samples"),
        (["dof", "{t}", "--aperture", "0.05", "--focus-at", "99", "3", "-o", "{d}/o.png"], "focus_at"),
        (["motion-blur", "{t}", "--to", "{d}/big.json", "-o", "{d}/o.png"], "end_camera"),
        (["motion-blur", "{t}", "--to", "{d}/nothere.json", "-o", "{d}/o.png"], "cannot read camera file"),
        (["motion-blur", "{t}", "--to", "{d}/end.json", "--shutter", "0.5", "0.2", "-o", "{d}/o.png"], "shutter"),
    ],
)
def test_bad_input_is_a_clear_error(plane_tree, args, field):
    d, t = plane_tree
    r = run_cli(*[a.format(d=d, t=t) for a in args], "--backend", "llvm", timeout=120)
    assert r.returncode == 2, r.stderr
    assert field in r.stderr, r.stderr
    assert "Traceback" not in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1, r.stderr


def test_help_lists_every_application():
    r = run_cli("--help", timeout=60)
    for cmd in ("stereo", "multiview", "dof", "motion-blur"):
        assert cmd in r.stdout
    r = run_cli("dof", "--help", timeout=60)
    assert r.returncode == 0 and "--focus-distance" in r.stdout and "--to" in r.stdout
