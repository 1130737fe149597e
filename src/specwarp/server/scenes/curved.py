"""Built-in scenes with curved mirrors, meshes and thin/thick glass (issue 12): ``curved-mirrors``,
``gold-torus``, ``glass-torus``, ``glass-panes``."""
from __future__ import annotations

from .blocks import box, cylinder, lights, mesh, props, room, scene_dict, sphere, transform
from .scene import Builtin

_MIRROR = {"type": "conductor", "material": "none"}  # a perfect mirror (w_R = 1)
_GOLD = {"type": "conductor", "material": "Au"}
_GLASS = {"type": "dielectric", "int_ior": 1.5, "ext_ior": 1.0}
_LIGHTS = dict(point_pos=[2.0, 4.5, 3.0], intensity=[20.0, 19.0, 17.0], sun_dir=[-0.4, -1.0, -0.3], sun_irr=[1.2, 1.15, 1.0])


def _curved_mirrors() -> dict:
    T = transform()
    d = room()
    d.update(props())
    del d["green_ball"]
    # a concave spherical mirror (focal length 0.8) facing the camera, a convex mirror cylinder, a mirror ball
    d["dish"] = mesh("dish.obj", T.translate([-0.55, 1.05, -1.2]) @ T.rotate([0, 1, 0], 18.0), _MIRROR)
    d["mirror_cylinder"] = cylinder([1.05, 0.0, 0.1], [1.05, 1.5, 0.1], 0.32, {"type": "conductor", "material": "Al"})
    d["mirror_ball"] = sphere([-0.35, 0.38, 0.75], 0.38, _MIRROR)
    d.update(lights(**_LIGHTS))
    return scene_dict(d)


def _gold_torus() -> dict:
    T = transform()
    d = room()
    d.update(props())
    del d["green_ball"]
    # standing, tilted towards the camera: the inner ring (a saddle) reflects the torus itself
    d["gold_torus"] = mesh("torus.obj", T.translate([0.0, 0.9, 0.2]) @ T.rotate([0, 1, 0], -25.0) @ T.rotate([1, 0, 0], 62.0), _GOLD)
    d.update(lights(**_LIGHTS))
    return scene_dict(d)


def _glass_torus() -> dict:
    T = transform()
    d = room()
    d.update(props())
    del d["green_ball"]
    d["glass_torus"] = mesh("torus.obj", T.translate([0.0, 0.9, 0.3]) @ T.rotate([0, 1, 0], -20.0) @ T.rotate([1, 0, 0], 55.0), _GLASS)
    d.update(lights(**_LIGHTS))
    return scene_dict(d)


def _glass_panes() -> dict:
    d = room()
    d.update(props())
    del d["green_ball"]
    # thin (one interface pair, undeviated) and thick (a 12 cm slab: displaced) glass at the same angle
    T = transform()
    d["thin_pane"] = {"type": "rectangle", "to_world": T.translate([-0.75, 0.8, 0.7]) @ T.rotate([0, 1, 0], 20.0) @ T.scale([0.6, 0.75, 1.0]),
                      "bsdf": {"type": "thindielectric", "int_ior": 1.5, "ext_ior": 1.0}}
    d["thick_pane"] = box([0.75, 0.8, 0.7], [0.6, 0.75, 0.06], dict(_GLASS), rot_y=-20.0)
    d["glass_ball"] = sphere([0.0, 0.3, 1.35], 0.3, dict(_GLASS))
    d.update(lights(**_LIGHTS))
    return scene_dict(d)



BUILTINS: dict[str, Builtin] = {
    # issue 12: curved mirrors, a conductor mesh with concave parts, glass meshes, thin and thick glass
    "curved-mirrors": Builtin(_curved_mirrors, "concave spherical mirror (mesh), convex mirror cylinder and mirror ball in a checker room: curved reflection",
                               {"eye": [0.3, 1.4, 4.4], "target": [0.0, 0.8, -0.2], "fov_y_deg": 36.0}, 4.6),
    "gold-torus": Builtin(_gold_torus, "gold (conductor Au) torus mesh with smooth normals: saddle and concave parts, self-reflection",
                           {"eye": [0.3, 1.5, 3.6], "target": [0.0, 0.85, 0.2], "fov_y_deg": 38.0}, 3.5),
    "glass-torus": Builtin(_glass_torus, "glass (η 1.5) torus mesh with smooth normals: curved refraction through a mesh",
                            {"eye": [0.3, 1.5, 3.6], "target": [0.0, 0.85, 0.3], "fov_y_deg": 38.0}, 3.4),
    "glass-panes": Builtin(_glass_panes, "thin glass pane (thindielectric) beside a 12 cm thick glass pane, and a small glass ball",
                            {"eye": [0.2, 1.3, 4.4], "target": [0.0, 0.75, 0.4], "fov_y_deg": 40.0}, 4.0),
}
