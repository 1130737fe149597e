"""The second set of :mod:`unseen_scenes` (``--set 2``): six scenes built after every rule of the
client was written, none of them measured while it was (issue 12, "the same on scenes that the
project has not seen"). Meshes are written by this module (smooth vertex normals: the area-weighted
mean of the adjacent faces' normals; separate vertices, hence sharp edges, between parts).

* ``mirror-bowl``: a deep concave mirror (the inside of a sphere cap of half-angle 70°, a closed
  shell with a flat rim), tilted towards the camera, with a ball above it: focusing and inverted
  reflections;
* ``mirror-boxes``: a silver cube turned and tilted (flat faces, sharp edges) beside a perfect
  mirror box on its edge;
* ``glass-blob``: a smooth glass blob (η 1.5, a sphere with low-order bumps of a few per cent) on the
  checker floor before the back wall;
* ``glass-plate-block``: a thin glass plate leaning back 35° and a thick glass block (0.4 deep)
  turned 35°;
* ``copper-xml``: a Mitsuba XML scene the way a user writes one: a copper mesh with dents
  (concave parts) that fills most of the frame (a close-up), a checker floor, a point light and a
  textured environment map (``envmap`` from an EXR file, loaded with ``environment="ambient"``);
* ``far-mirrors``: a small mirror ball and a small gold cube far away (about 20 px across at
  320×180) in a long checker hall.
"""
from __future__ import annotations

import os

import numpy as np


def _normals(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    fn = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])  # area-weighted
    N = np.zeros_like(V)
    for k in range(3):
        np.add.at(N, F[:, k], fn)
    return N / np.maximum(np.linalg.norm(N, axis=1, keepdims=True), 1e-12)


def write_obj(path: str, parts: list[tuple[np.ndarray, np.ndarray]]) -> str:
    """Write the triangle meshes ``parts`` ((V, F) each, F 0-based) as one OBJ with smooth normals
    per part."""
    lines, base = [], 0
    for V, F in parts:
        N = _normals(V, F)
        lines += [f"v {p[0]:.6f} {p[1]:.6f} {p[2]:.6f}" for p in V]
        lines += [f"vn {n[0]:.6f} {n[1]:.6f} {n[2]:.6f}" for n in N]
        lines += ["f " + " ".join(f"{base + i + 1}//{base + i + 1}" for i in f) for f in F]
        base += len(V)
    with open(path, "w") as fh:
        fh.write("\n".join(lines) + "\n")
    return path


def _grid_faces(nr: int, nc: int, wrap: bool = True) -> np.ndarray:
    """Two triangles per cell of an ``nr × nc`` vertex grid (columns wrap around)."""
    F = []
    for i in range(nr - 1):
        for j in range(nc if wrap else nc - 1):
            a, b = i * nc + j, i * nc + (j + 1) % nc
            c, d = (i + 1) * nc + (j + 1) % nc, (i + 1) * nc + j
            F += [(a, b, c), (a, c, d)]
    return np.array(F, dtype=np.int64)


def blob(radius: float, bumps, n_lat: int = 64, n_lon: int = 128):
    """A closed star-shaped surface ``r(d) = radius·(1 + bumps(x, y, z))`` over the unit
    directions ``d = (x, y, z)`` (``bumps`` a polynomial in them: smooth at the poles too)."""
    th = np.linspace(0.0, np.pi, n_lat)[1:-1]
    ph = np.linspace(0.0, 2 * np.pi, n_lon, endpoint=False)
    T, P = np.meshgrid(th, ph, indexing="ij")
    d = np.stack([np.sin(T) * np.cos(P), np.cos(T), np.sin(T) * np.sin(P)], -1).reshape(-1, 3)
    d = np.vstack([d, [[0, 1, 0], [0, -1, 0]]])
    V = radius * (1 + bumps(d[:, 0], d[:, 1], d[:, 2]))[:, None] * d
    nr, nc = len(th), n_lon
    top, bot = nr * nc, nr * nc + 1
    F = [tuple(f) for f in _grid_faces(nr, nc)]  # outward
    F += [(top, (j + 1) % nc, j) for j in range(nc)]
    F += [(bot, (nr - 1) * nc + j, (nr - 1) * nc + (j + 1) % nc) for j in range(nc)]
    return V, np.array(F, dtype=np.int64)


def bowl(radius: float, thick: float, half_deg: float, n_ring: int = 40, n_seg: int = 128):
    """A spherical shell cap (centre at the origin, opening +Y, bottom at −radius): its inside
    (normals towards the centre: concave), outside and flat rim, as three parts (sharp rim edges)."""
    a = np.radians(np.linspace(0.0, half_deg, n_ring))[1:]
    ph = np.linspace(0.0, 2 * np.pi, n_seg, endpoint=False)
    A, P = np.meshgrid(a, ph, indexing="ij")
    d = np.stack([np.sin(A) * np.cos(P), -np.cos(A), np.sin(A) * np.sin(P)], -1).reshape(-1, 3)
    nc = n_seg
    ring = _grid_faces(len(a), nc)
    pole_in = [(len(d), (j + 1) % nc, j) for j in range(nc)]
    inner = np.vstack([radius * d, [[0, -radius, 0]]]), np.array([*ring.tolist(), *pole_in])
    R2 = radius + thick
    outer = np.vstack([R2 * d, [[0, -R2, 0]]]), np.array([*[f[::-1] for f in ring.tolist()], *[f[::-1] for f in pole_in]])
    e = d[-nc:]  # the rim's directions
    rim_v = np.vstack([radius * e, R2 * e])
    rim_f = [(j, nc + (j + 1) % nc, nc + j) for j in range(nc)] + [(j, (j + 1) % nc, nc + (j + 1) % nc) for j in range(nc)]
    return [inner, outer, (rim_v, np.array(rim_f))]


COPPER_XML = """<scene version="3.0.0">
  <sensor type="perspective"><float name="fov" value="35"/><string name="fov_axis" value="y"/>
    <transform name="to_world"><lookat origin="0.4, 1.35, 2.3" target="0, 0.75, 0" up="0, 1, 0"/></transform>
    <film type="hdrfilm"><integer name="width" value="640"/><integer name="height" value="360"/></film></sensor>
  <emitter type="envmap"><string name="filename" value="sky.exr"/><float name="scale" value="0.8"/></emitter>
  <emitter type="point"><point name="position" x="1.5" y="3.5" z="2.5"/><rgb name="intensity" value="16, 15, 13"/></emitter>
  <bsdf type="diffuse" id="floor"><texture type="checkerboard" name="reflectance">
    <rgb name="color0" value="0.8, 0.75, 0.6"/><rgb name="color1" value="0.15, 0.2, 0.3"/>
    <transform name="to_uv"><scale x="20" y="20"/></transform></texture></bsdf>
  <shape type="rectangle"><transform name="to_world"><scale x="5" y="5"/><rotate x="1" angle="-90"/></transform><ref id="floor"/></shape>
  <shape type="sphere"><point name="center" x="-0.9" y="0.25" z="-0.6"/><float name="radius" value="0.25"/>
    <bsdf type="diffuse"><rgb name="reflectance" value="0.1, 0.6, 0.2"/></bsdf></shape>
  <shape type="obj"><string name="filename" value="dented.obj"/>
    <transform name="to_world"><rotate y="1" angle="20"/><translate x="0" y="0.72" z="0"/></transform>
    <bsdf type="conductor"><string name="material" value="Cu"/></bsdf></shape>
</scene>
"""


def _copper_xml(tmp: str):
    import mitsuba as mi

    from specwarp.server import load_scene
    from specwarp.server.scenes import blocks as B

    mi.Bitmap(B.environment_bitmap()).write(os.path.join(tmp, "sky.exr"))
    # three lobes around +Y and a waist: hollows between the lobes (concave), saddles at the waist
    write_obj(os.path.join(tmp, "dented.obj"), [blob(0.6, lambda x, y, z: 0.22 * (x**3 - 3 * x * z**2) - 0.12 * (3 * y**2 - 1) * (1 - y**2)
                                                     + 0.1 * x * y)])
    path = os.path.join(tmp, "copper.xml")
    with open(path, "w") as fh:
        fh.write(COPPER_XML)
    return load_scene(path, environment="ambient")


def scenes(tmp: str, room) -> dict:
    """The second set: name -> Scene; ``room(objs)`` is the first set's checker room."""
    from specwarp.server import scene_from_dict
    from specwarp.server.scenes import blocks as B

    T = B.transform()
    glass = {"type": "dielectric", "int_ior": 1.5, "ext_ior": 1.0}
    mirror = {"type": "conductor", "material": "none"}
    kw = dict(scale=4.0, ambient=(0.2, 0.21, 0.25))

    def obj(fn, parts, to_world, bsdf):
        return {"type": "obj", "filename": write_obj(os.path.join(tmp, fn), parts), "face_normals": False,
                "to_world": to_world, "bsdf": bsdf}

    def cube(to_world, bsdf):
        return {"type": "cube", "to_world": to_world, "bsdf": bsdf}

    hall = {"type": "scene", "env": B.envmap(0.8),
            "floor": B.plane([0, 0, -6], "+y", [4, 12], B.diffuse(B.checker([0.8, 0.8, 0.75], [0.2, 0.25, 0.35], 16, 48))),
            "back": B.plane([0, 2, -16], "+z", [4, 2], B.diffuse(B.checker([0.85, 0.3, 0.2], [0.9, 0.9, 0.8], 8, 4))),
            "left": B.plane([-4, 2, -6], "+x", [12, 2], B.diffuse(B.checker([0.2, 0.5, 0.8], [0.9, 0.9, 0.95], 24, 4))),
            "ball": B.sphere([0.6, 0.3, -9.5], 0.3, mirror),
            "cube": cube(T.translate([-0.5, 0.25, -10.0]) @ T.rotate([0, 1, 0], 30.0) @ T.scale(0.25), {"type": "conductor", "material": "Au"}),
            "red": B.sphere([1.6, 0.4, -12.0], 0.4, B.diffuse([0.8, 0.1, 0.08]))}
    hall.update(B.lights([1.0, 4.0, -6.0], [40.0, 38.0, 34.0], sun_dir=[-0.4, -1.0, -0.3], sun_irr=[1.2, 1.15, 1.0]))
    return {
        "mirror-bowl": scene_from_dict(
            room({"bowl": obj("bowl.obj", bowl(0.6, 0.04, 70.0), T.translate([0.0, 0.62, 0.0]) @ T.rotate([1, 0, 0], 25.0),
                              {"type": "conductor", "material": "Al"}),
                  "ball": B.sphere([0.5, 1.15, 0.4], 0.15, B.diffuse([0.9, 0.7, 0.1]))}), name="mirror-bowl",
            camera={"eye": [0.2, 2.2, 2.9], "target": [0.0, 0.55, 0.0], "fov_y_deg": 38.0}, **kw),
        "mirror-boxes": scene_from_dict(
            room({"silver": cube(T.translate([-0.55, 0.55, 0.0]) @ T.rotate([0, 1, 0], 35.0) @ T.rotate([1, 0, 0], 20.0) @ T.scale(0.4),
                                 {"type": "conductor", "material": "Ag"}),
                  "mirror": cube(T.translate([0.75, 0.5, 0.4]) @ T.rotate([0, 1, 0], -20.0) @ T.rotate([0, 0, 1], 45.0) @ T.scale([0.35, 0.35, 0.2]),
                                 mirror),
                  "ball": B.sphere([0.2, 0.2, 1.2], 0.2, B.diffuse([0.15, 0.6, 0.9]))}), name="mirror-boxes",
            camera={"eye": [0.3, 1.7, 3.6], "target": [0.0, 0.55, 0.0], "fov_y_deg": 40.0}, **kw),
        "glass-blob": scene_from_dict(
            room({"blob": obj("blob.obj", [blob(0.55, lambda x, y, z: 0.08 * (x**2 - z**2) + 0.05 * x * y - 0.04 * y**3)],
                              T.translate([0.0, 0.6, 0.3]) @ T.rotate([0, 1, 0], 25.0), glass),
                  "ball": B.sphere([-0.9, 0.3, -0.8], 0.3, B.diffuse([0.8, 0.1, 0.08]))}), name="glass-blob",
            camera={"eye": [0.3, 1.5, 3.6], "target": [0.0, 0.6, 0.0], "fov_y_deg": 38.0}, **kw),
        "glass-plate-block": scene_from_dict(
            room({"plate": {"type": "rectangle", "to_world": T.translate([-0.7, 0.7, 0.5]) @ T.rotate([0, 1, 0], -15.0)
                            @ T.rotate([1, 0, 0], -35.0) @ T.scale([0.55, 0.6, 1.0]),
                            "bsdf": {"type": "thindielectric", "int_ior": 1.5, "ext_ior": 1.0}},
                  "block": cube(T.translate([0.75, 0.45, 0.3]) @ T.rotate([0, 1, 0], 35.0) @ T.scale([0.4, 0.45, 0.2]), glass),
                  "ball": B.sphere([0.0, 0.25, -0.9], 0.25, B.diffuse([0.15, 0.6, 0.9]))}), name="glass-plate-block",
            camera={"eye": [0.0, 1.5, 3.8], "target": [0.0, 0.55, 0.0], "fov_y_deg": 40.0}, **kw),
        "copper-xml": _copper_xml(tmp),
        "far-mirrors": scene_from_dict(hall, name="far-mirrors",
                                       camera={"eye": [0.0, 1.3, 0.0], "target": [0.0, 0.4, -10.0], "fov_y_deg": 40.0},
                                       scale=10.0, ambient=(0.2, 0.21, 0.25)),
    }
