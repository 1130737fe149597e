"""`specwarp scenes` and `specwarp render` as a user runs them (subprocess, tiny sizes)."""
from __future__ import annotations

import json

import numpy as np
import pytest

from conftest import run_cli


def test_scenes_lists_the_builtins():
    r = run_cli("scenes", "--json", timeout=120)
    assert r.returncode == 0, r.stderr
    names = [d["name"] for d in json.loads(r.stdout)]
    assert names == ["pool", "coated-floor", "chrome-sphere", "glass-slab", "glass-sphere", "showcase",
                     "curved-mirrors", "gold-torus", "glass-torus", "glass-panes", "room-xml"]
    assert all(d["description"] for d in json.loads(r.stdout))


def test_render_writes_tree_composite_and_camera(tmp_path, backend_name):
    from specwarp import server
    from specwarp.imageio import load_image
    from specwarp.raytree import RayTree

    out, gt, cam = tmp_path / "t.exr", tmp_path / "gt.png", tmp_path / "cam.json"
    r = run_cli("render", "pool", "--width", "96", "--height", "54", "-o", str(out), "--composite", str(gt), "--save-camera", str(cam))
    assert r.returncode == 0, r.stderr
    tree = RayTree.load(out)
    assert tree.paths == ["D", "R", "T"] and tree.shape == (54, 96)
    assert tree.meta["scene"] == "pool"
    img = load_image(gt)
    assert img.shape == (54, 96, 3) and img.max() > 0.1
    # the saved camera re-renders the same view; the EXR composite equals the in-process render
    gt2 = tmp_path / "gt.exr"
    r = run_cli("render", "pool", "--camera", str(cam), "--composite", str(gt2), "--json")
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["written"] == [str(gt2)]
    sc = server.load_scene("pool")
    ref = server.render_composite(sc, sc.default_camera(96, 54))
    np.testing.assert_allclose(load_image(gt2), ref, atol=1e-6)
    # PNG = clipped, sRGB-encoded 8-bit of the same image
    np.testing.assert_allclose(img, load_image(gt2).clip(0, 1), atol=0.03)


@pytest.mark.parametrize(
    "args, message",
    [
        (["render", "no-such-scene", "-o", "{tmp}/x.exr"], "built-in name"),
        (["render", "pool", "--camera", "{tmp}/bad.json", "-o", "{tmp}/x.exr"], "not valid JSON"),
        (["render", "pool", "-o", "{tmp}/no/such/dir/x.exr"], "does not exist"),
        (["render", "pool", "-o", "{tmp}/x.png"], "ending in .exr"),
        (["render", "pool"], "at least one of"),
        (["render", "{tmp}/broken.xml", "-o", "{tmp}/x.exr"], "cannot load"),
    ],
)
def test_render_errors_are_one_clear_line(tmp_path, args, message):
    (tmp_path / "bad.json").write_text('{"width": 3')
    (tmp_path / "broken.xml").write_text("<scene version='3.0.0'><shape")
    r = run_cli(*[a.format(tmp=tmp_path) for a in args], timeout=120)
    assert r.returncode == 2
    assert message in r.stderr and "Traceback" not in r.stderr
    assert r.stderr.strip().startswith("specwarp render: error:")


def test_render_help_documents_every_option():
    """``render --help`` is the render parser's page: its usage names ``specwarp render`` and it lists
    every option the parser accepts, each with a help text (parsed, not searched for words)."""
    from specwarp.cli import build_parser

    from cli_text import assert_help_documents, subparser

    r = run_cli("render", "--help", timeout=60)
    assert r.returncode == 0, r.stderr
    listed = assert_help_documents(r.stdout, subparser(build_parser(), "render"), "specwarp render", require_help=True)
    assert listed["SCENE"], listed  # the positional is explained too


def test_render_xml_uses_its_sensor_size_and_warns_once(tmp_path):
    from specwarp.raytree import RayTree

    xml = tmp_path / "s.xml"
    xml.write_text("""<scene version="3.0.0">
      <sensor type="perspective"><float name="fov" value="45"/>
        <transform name="to_world"><lookat origin="0, 1, 4" target="0, 0.5, 0" up="0, 1, 0"/></transform>
        <film type="hdrfilm"><integer name="width" value="40"/><integer name="height" value="30"/></film></sensor>
      <emitter type="point"><point name="position" x="2" y="4" z="3"/><rgb name="intensity" value="20"/></emitter>
      <shape type="sphere"><point name="center" x="0" y="0.5" z="0"/><float name="radius" value="0.5"/><bsdf type="principled"/></shape>
      <shape type="rectangle"><transform name="to_world"><scale value="5"/><rotate x="1" angle="-90"/></transform><bsdf type="plastic"/></shape>
    </scene>""")
    out = tmp_path / "t.exr"
    r = run_cli("render", str(xml), "-o", str(out))
    assert r.returncode == 0, r.stderr
    assert r.stderr.count("warning:") == 1 and "Principled" in r.stderr and "Traceback" not in r.stderr
    tree = RayTree.load(out)
    assert tree.shape == (30, 40)
    assert {m.kind for m in tree.materials} == {"diffuse", "plastic"}
