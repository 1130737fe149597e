"""Curved specular scenes built in code (issue 12): a gold torus mesh (an OBJ with smooth vertex
normals written at load time) in a textured room, gold and glass spheres under a uniform sky; and
the three motions of the error budget, as named motions of :mod:`specwarp.poses.motions`.
Used by ``benchmarks/error_budget.py`` and ``tests/client/test_fidelity.py`` (scored with
:func:`specwarp.metrics.psnr_box2`). Noise-free lighting: point and directional lights plus an
analytic ambient term (the environment does not light surfaces).
"""
from __future__ import annotations

import os
import tempfile

import numpy as np

MOTIONS = {
    "turn3": "pure 3° turn about the eye",
    "side3turn2": "3% sideways + 2° turn",
    "side10": "10% sideways",
}
"""The error budget's motions: label -> what it is (:data:`MOTION_OF` gives the named motion)."""
MOTION_OF = {"turn3": ("turn", 3.0), "side3turn2": ("sideways-turn", 0.03), "side10": ("sideways", 0.10)}
"""label -> (motion name, magnitude) of :mod:`specwarp.poses.motions`."""


def torus_obj(path: str, R: float = 0.8, r: float = 0.32, nu: int = 96, nv: int = 48) -> str:
    """A torus as an OBJ mesh with smooth vertex normals (axis +Y, centred at 0)."""
    lines = []
    for i in range(nu):
        u = 2 * np.pi * i / nu
        for j in range(nv):
            v = 2 * np.pi * j / nv
            c = np.array([np.cos(u), 0.0, np.sin(u)])
            n = np.cos(v) * c + np.array([0.0, np.sin(v), 0.0])
            p = R * c + r * n
            lines.append(f"v {p[0]:.6f} {p[1]:.6f} {p[2]:.6f}")
            lines.append(f"vn {n[0]:.6f} {n[1]:.6f} {n[2]:.6f}")
    for i in range(nu):
        for j in range(nv):
            a = i * nv + j + 1
            b = ((i + 1) % nu) * nv + j + 1
            c_ = ((i + 1) % nu) * nv + (j + 1) % nv + 1
            d = i * nv + (j + 1) % nv + 1
            lines.append(f"f {a}//{a} {d}//{d} {c_}//{c_}")
            lines.append(f"f {a}//{a} {c_}//{c_} {b}//{b}")
    with open(path, "w") as f:
        f.write("\n".join(lines) + "\n")
    return path


def custom_scene(name: str):
    """Scenes built in code: a gold torus mesh in a checker room, gold and glass spheres under a
    uniform sky (the issue's pure-turn case)."""
    from specwarp.server import scene_from_dict
    from specwarp.server.scenes.blocks import checker as _checker, diffuse as _diffuse, envmap as _envmap
    from specwarp.server.scenes.blocks import lights as _lights, plane as _plane, sphere as _sphere, transform as _T

    if name == "au-torus":
        d = {"type": "scene", "env": _envmap(0.8)}
        d["floor"] = _plane([0, 0, 0], "+y", [6, 6], _diffuse(_checker([0.8, 0.8, 0.75], [0.2, 0.25, 0.35], 24)))
        d["back"] = _plane([0, 2, -3], "+z", [6, 2], _diffuse(_checker([0.85, 0.3, 0.2], [0.9, 0.9, 0.8], 16, 6)))
        d["ball"] = _sphere([0.0, 0.35, 0.0], 0.3, _diffuse([0.15, 0.6, 0.9]))
        T = _T()
        d.update(_lights([2.0, 4.5, 3.0], [20.0, 19.0, 17.0], sun_dir=[-0.4, -1.0, -0.3], sun_irr=[1.2, 1.15, 1.0]))
        with tempfile.TemporaryDirectory(prefix="specwarp_torus_") as tmp:  # Mitsuba reads it at load
            d["torus"] = {"type": "obj", "filename": torus_obj(os.path.join(tmp, "torus.obj")), "face_normals": False,
                          "to_world": T.translate([0.0, 0.75, 0.0]) @ T.rotate([1, 0, 0], 60.0),
                          "bsdf": {"type": "conductor", "material": "Au"}}
            return scene_from_dict(d, name=name, camera={"eye": [0.3, 1.9, 3.6], "target": [0.0, 0.7, 0.0], "fov_y_deg": 40.0},
                                   scale=4.0, ambient=(0.2, 0.21, 0.25))
    if name == "spheres-sky":
        d = {"type": "scene", "sky": {"type": "constant", "radiance": {"type": "rgb", "value": [0.6, 0.7, 0.9]}}}
        d["floor"] = _plane([0, 0, 0], "+y", [6, 6], _diffuse(_checker([0.8, 0.8, 0.75], [0.2, 0.25, 0.35], 24)))
        d["gold"] = _sphere([-0.8, 0.7, 0.0], 0.7, {"type": "conductor", "material": "Au"})
        d["glass"] = _sphere([0.8, 0.7, 0.0], 0.7, {"type": "dielectric", "int_ior": 1.5, "ext_ior": 1.0})
        d.update(_lights([2.0, 4.5, 3.0], [20.0, 19.0, 17.0]))
        return scene_from_dict(d, name=name, camera={"eye": [0.0, 1.5, 4.0], "target": [0.0, 0.6, 0.0], "fov_y_deg": 40.0},
                               scale=4.0, ambient=(0.2, 0.21, 0.25))
    from specwarp.server import load_scene

    return load_scene(name)


def move(cam, scale: float, motion: str):
    """The end camera of the budget motion ``motion`` (a key of :data:`MOTIONS`) from ``cam``, with
    ``scale`` the scene's translation unit."""
    from ..poses.motions import make

    name, mag = MOTION_OF[motion]
    return make(name, cam, mag, scale=scale)[-1]
