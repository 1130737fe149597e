"""Issue 12's "the same on scenes the project has not seen": ours − naive (dB) on scenes built here
that no rule of the client was measured or tuned on, at tree depth 1 and 2.

* ``glass-torus-room``: the error budget's checker room (``custom_scenes`` "au-torus") with the
  torus mesh made of glass (η 1.5) instead of gold;
* ``small-glass``: three small glass balls (radius 0.25 at scale 4; η 1.5, 1.33, 1.7) in that room;
* ``mixed``: a copper sphere, a glass ball and a glass torus standing upright behind them;
* ``spheres-sky``: the error budget's gold and glass spheres under a uniform sky (depth 2 too);
* ``silver-torus``: a Mitsuba XML scene: the shipped torus mesh (``server/data/torus.obj``, scale 1.1,
  tilted and turned) of silver (``Ag``) in a checker room with two point lights and a constant
  ambient (loaded with ``environment="ambient"``).

``--set 2``: six more (``_unseen_set2.py``: a concave mirror bowl, mirror boxes, a glass blob mesh, a
thin tilted plate and a thick glass block, a Mitsuba XML copper mesh with dents under an EXR
envmap as a close-up, small mirrors far away); ``--set all``: both.

Motions: a pure 3° turn, 3 % and 10 % sideways, the head motion, 3 % + 2°, 5 % forward. Gains on
the specular pixels and the whole image, unfiltered and after the 2×2 box filter (display values,
:mod:`specwarp.metrics`); a row is flagged when any gain is below −0.1 dB.

    PYTHONPATH=src python benchmarks/unseen_scenes.py [--size 320x180] [--json out.json] [--set 1|2|all]
"""
from __future__ import annotations

import argparse
import os
import sys
import tempfile

import _common as C  # first: puts src/ on sys.path

MOTIONS = [("turn", 3.0), ("sideways", 0.03), ("sideways", 0.1), ("head", 1.0), ("sideways-turn", 0.03),
           ("forward", 0.05)]


def _room(objs: dict) -> dict:
    """The checker room of both sets (the error budget's ``au-torus`` room) holding ``objs``."""
    from specwarp.server.scenes import blocks as B

    d = {"type": "scene", "env": B.envmap(0.8)}
    d["floor"] = B.plane([0, 0, 0], "+y", [6, 6], B.diffuse(B.checker([0.8, 0.8, 0.75], [0.2, 0.25, 0.35], 24)))
    d["back"] = B.plane([0, 2, -3], "+z", [6, 2], B.diffuse(B.checker([0.85, 0.3, 0.2], [0.9, 0.9, 0.8], 16, 6)))
    d.update(B.lights([2.0, 4.5, 3.0], [20.0, 19.0, 17.0], sun_dir=[-0.4, -1.0, -0.3], sun_irr=[1.2, 1.15, 1.0]))
    d.update(objs)
    return d


def scenes(tmp: str, which: str = "1") -> dict:
    """name -> Scene of set ``which`` ("1", "2" or "all")."""
    from specwarp import backend

    backend.init()
    out = scenes1(tmp) if which in ("1", "all") else {}
    if which in ("2", "all"):
        import _unseen_set2

        out.update(_unseen_set2.scenes(tmp, _room))
    return out


def scenes1(tmp: str) -> dict:
    from specwarp.evaluation.custom_scenes import custom_scene, torus_obj
    from specwarp.server import scene_from_dict
    from specwarp.server.scenes import blocks as B

    T = B.transform()
    glass = {"type": "dielectric", "int_ior": 1.5, "ext_ior": 1.0}
    room = _room

    def torus(fn, to_world):
        return {"type": "obj", "filename": torus_obj(os.path.join(tmp, fn)), "face_normals": False,
                "to_world": to_world, "bsdf": glass}

    kw = dict(scale=4.0, ambient=(0.2, 0.21, 0.25))
    out = {
        "glass-torus-room": scene_from_dict(
            room({"torus": torus("a.obj", T.translate([0.0, 0.75, 0.0]) @ T.rotate([1, 0, 0], 60.0)),
                  "ball": B.sphere([0.0, 0.35, 0.0], 0.3, B.diffuse([0.15, 0.6, 0.9]))}), name="glass-torus-room",
            camera={"eye": [0.3, 1.9, 3.6], "target": [0.0, 0.7, 0.0], "fov_y_deg": 40.0}, **kw),
        "small-glass": scene_from_dict(
            room({f"g{i}": B.sphere([x, 0.25, z], 0.25, dict(glass, int_ior=ior))
                  for i, (x, z, ior) in enumerate([(-1.0, 0.0, 1.5), (0.0, 0.5, 1.33), (1.0, -0.3, 1.7)])}),
            name="small-glass", camera={"eye": [0.3, 1.6, 3.6], "target": [0.0, 0.4, 0.0], "fov_y_deg": 40.0}, **kw),
        "mixed": scene_from_dict(
            room({"copper": B.sphere([-0.7, 0.5, 0.0], 0.5, {"type": "conductor", "material": "Cu"}),
                  "glass": B.sphere([0.7, 0.4, 0.3], 0.4, glass),
                  "torus": torus("b.obj", T.translate([0.0, 1.3, -1.0]) @ T.rotate([0, 1, 0], 30.0) @ T.rotate([1, 0, 0], 80.0))}),
            name="mixed", camera={"eye": [0.0, 1.7, 3.8], "target": [0.0, 0.6, 0.0], "fov_y_deg": 45.0}, **kw),
    }
    out["spheres-sky"] = custom_scene("spheres-sky")
    out["silver-torus"] = _silver_torus(tmp)
    return out


SILVER_TORUS_XML = """<scene version="3.0.0">
  <sensor type="perspective"><float name="fov" value="50"/><string name="fov_axis" value="y"/>
    <transform name="to_world"><lookat origin="-1.2, 1.1, 3.6" target="0.2, 0.6, 0" up="0, 1, 0"/></transform>
    <film type="hdrfilm"><integer name="width" value="640"/><integer name="height" value="360"/></film></sensor>
  <emitter type="constant"><rgb name="radiance" value="0.3, 0.3, 0.35"/></emitter>
  <emitter type="point"><point name="position" x="-1.5" y="3.5" z="2.5"/><rgb name="intensity" value="18, 17, 15"/></emitter>
  <emitter type="point"><point name="position" x="2.5" y="2.0" z="1.0"/><rgb name="intensity" value="5, 6, 8"/></emitter>
  <bsdf type="diffuse" id="floor"><texture type="checkerboard" name="reflectance">
    <rgb name="color0" value="0.2, 0.5, 0.25"/><rgb name="color1" value="0.9, 0.9, 0.85"/>
    <transform name="to_uv"><scale x="16" y="16"/></transform></texture></bsdf>
  <bsdf type="diffuse" id="wall"><texture type="checkerboard" name="reflectance">
    <rgb name="color0" value="0.25, 0.3, 0.7"/><rgb name="color1" value="0.9, 0.8, 0.6"/>
    <transform name="to_uv"><scale x="10" y="5"/></transform></texture></bsdf>
  <shape type="rectangle"><transform name="to_world"><scale x="4" y="4"/><rotate x="1" angle="-90"/></transform><ref id="floor"/></shape>
  <shape type="rectangle"><transform name="to_world"><scale x="4" y="2"/><translate x="0" y="2" z="-2"/></transform><ref id="wall"/></shape>
  <shape type="rectangle"><transform name="to_world"><scale x="2" y="2"/><rotate y="1" angle="90"/><translate x="-2.5" y="2" z="0"/></transform><ref id="wall"/></shape>
  <shape type="obj"><string name="filename" value="torus.obj"/>
    <transform name="to_world"><scale value="1.1"/><rotate x="1" angle="50"/><rotate y="1" angle="-25"/><translate x="0.1" y="0.9" z="0.0"/></transform>
    <bsdf type="conductor"><string name="material" value="Ag"/></bsdf></shape>
</scene>
"""


def _silver_torus(tmp: str):
    """The ``silver-torus`` XML scene, written to ``tmp`` beside a copy of the shipped torus mesh."""
    import shutil

    from specwarp import server
    from specwarp.server import load_scene

    shutil.copy(os.path.join(os.path.dirname(server.__file__), "data", "torus.obj"), os.path.join(tmp, "torus.obj"))
    path = os.path.join(tmp, "silver-torus.xml")
    with open(path, "w") as fh:
        fh.write(SILVER_TORUS_XML)
    return load_scene(path, environment="ambient")


def run(width: int, height: int, which: str = "1") -> list[dict]:
    from specwarp import metrics as M
    from specwarp.client import Warper
    from specwarp.poses import motions as MO
    from specwarp.server import render

    rows = []
    with tempfile.TemporaryDirectory(prefix="specwarp_unseen_") as tmp:
        for name, sc in scenes(tmp, which).items():
            cam = sc.default_camera(width, height)
            for depth in (1, 2):
                old = render(sc, cam, depth=depth)
                warper = Warper(width, height)
                prep = warper.prepare(old.tree)
                for motion, mag in MOTIONS:
                    cam2 = MO.make(motion, sc, mag, width=width, height=height)[-1]
                    new = render(sc, cam2, depth=depth)
                    ref, spec = new.composite, new.tree.root_specular_mask()
                    o, n = warper.warp(prep, cam2).image, warper.warp(prep, cam2, method="naive").image
                    g = [f(ref, o, mk) - f(ref, n, mk) for f in (M.psnr, M.psnr_box2) for mk in (spec, None)]
                    row = {"scene": name, "depth": depth, "motion": motion, "magnitude": mag,
                           "gain_spec": g[0], "gain_whole": g[1], "gain_spec_box2": g[2], "gain_whole_box2": g[3]}
                    rows.append(row)
                    flag = "  <-- below naive - 0.1" if min(g) < -0.1 else ""
                    print(f"| {name} | {depth} | {motion} {mag:g} | " + " | ".join(f"{v:+.2f}" for v in g) + f" |{flag}",
                          flush=True)
    return rows


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--size", default="320x180")
    ap.add_argument("--json")
    ap.add_argument("--set", default="1", choices=["1", "2", "all"], help="which scenes: the first set, the second (_unseen_set2.py) or both")
    a = ap.parse_args()
    w, h = map(int, a.size.split("x"))
    print("| scene | depth | motion | gain spec | gain whole | gain spec 2×2 | gain whole 2×2 |\n|---|---:|---|---:|---:|---:|---:|")
    C.write_json(a.json, run(w, h, a.set))
    return 0


if __name__ == "__main__":
    sys.exit(main())
