"""Building blocks of the built-in scenes (Mitsuba scene-dictionary pieces): transforms, colours,
checker textures, shapes, the procedural environment, lights, the shared room and props.
Tests and benchmarks build their own scenes from them (with :func:`~specwarp.server.scene_from_dict`)."""
from __future__ import annotations

import os

import numpy as np

DATA_DIR = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "data")
"""The shipped meshes (``scripts/make_meshes.py``) and XML scenes."""


def transform():
    import mitsuba as mi

    return mi.ScalarTransform4f


def rgb(c) -> dict:
    return {"type": "rgb", "value": [float(x) for x in c]}


def checker(c0, c1, n: float, nv: float | None = None) -> dict:
    """Mitsuba's checkerboard: 2·n × 2·nv squares over the shape's uv square (nv defaults to n)."""
    nv = n if nv is None else nv
    return {"type": "checkerboard", "color0": rgb(c0), "color1": rgb(c1), "to_uv": transform().scale([n, nv, 1.0])}


def diffuse(c) -> dict:
    return {"type": "diffuse", "reflectance": rgb(c) if not isinstance(c, dict) else c}


def plane(center, normal_axis: str, size, bsdf: dict, flip: bool = False) -> dict:
    """A rectangle centred at ``center`` facing +``normal_axis`` (or − with ``flip``), half-size ``size`` (a, b)."""
    T = transform()
    rot = {
        "+y": T.rotate([1, 0, 0], -90.0),
        "-y": T.rotate([1, 0, 0], 90.0),
        "+z": T.rotate([0, 1, 0], 0.0),
        "-z": T.rotate([0, 1, 0], 180.0),
        "+x": T.rotate([0, 1, 0], 90.0),
        "-x": T.rotate([0, 1, 0], -90.0),
    }[normal_axis]
    return {"type": "rectangle", "to_world": T.translate(list(center)) @ rot @ T.scale([size[0], size[1], 1.0]), "bsdf": bsdf}


def sphere(center, r, bsdf) -> dict:
    return {"type": "sphere", "center": list(center), "radius": float(r), "bsdf": bsdf}


def box(center, half, bsdf, rot_y: float = 0.0) -> dict:
    T = transform()
    return {"type": "cube", "to_world": T.translate(list(center)) @ T.rotate([0, 1, 0], rot_y) @ T.scale(list(half)), "bsdf": bsdf}


def cylinder(p0, p1, r, bsdf) -> dict:
    return {"type": "cylinder", "p0": list(p0), "p1": list(p1), "radius": float(r), "bsdf": bsdf}


_ENV_CACHE: dict = {}


def environment_bitmap(width: int = 512, height: int = 256) -> np.ndarray:
    """A procedural latitude-longitude sky (H, W, 3) float32: a blue-to-white gradient above the
    horizon, a brown ground below, and a grid of thin dark lines every 15° so that directions at
    ``Z = +inf`` are recognisable (and their warp measurable)."""
    key = (width, height)
    if key in _ENV_CACHE:
        return _ENV_CACHE[key]
    v = (np.arange(height) + 0.5) / height  # 0 = up, 1 = down
    u = (np.arange(width) + 0.5) / width
    theta = v * np.pi  # polar angle from +Y
    elev = 0.5 * np.pi - theta
    sky_top = np.array([0.25, 0.45, 0.95])
    sky_hor = np.array([0.85, 0.9, 1.0])
    ground = np.array([0.35, 0.28, 0.2])
    t = np.clip(elev / (0.5 * np.pi), 0, 1)[:, None]
    sky = sky_hor[None] * (1 - t) + sky_top[None] * t
    col = np.where((elev > 0)[:, None], sky, ground[None] * (0.6 + 0.4 * np.clip(-elev, 0, 1)[:, None]))
    img = np.repeat(col[:, None, :], width, axis=1)
    lon_deg = u * 360.0
    lat_deg = np.degrees(elev)
    line_u = (np.abs(((lon_deg + 7.5) % 15.0) - 7.5) < 0.6)[None, :]
    line_v = (np.abs(((lat_deg + 7.5) % 15.0) - 7.5) < 0.6)[:, None]
    grid = line_u | line_v
    img = np.where(grid[..., None], img * 0.35, img)
    # a warm "sun" blob, for orientation
    sun = np.exp(-(((lon_deg[None, :] - 60.0) / 6.0) ** 2 + ((lat_deg[:, None] - 35.0) / 6.0) ** 2))
    img = img + sun[..., None] * np.array([2.0, 1.7, 1.2])
    img = img.astype(np.float32)
    _ENV_CACHE[key] = img
    return img


def envmap(scale: float = 1.0) -> dict:
    import mitsuba as mi

    return {"type": "envmap", "bitmap": mi.Bitmap(environment_bitmap()), "scale": float(scale)}


def lights(point_pos, intensity, sun_dir=None, sun_irr=None) -> dict:
    d = {"light_point": {"type": "point", "position": list(point_pos), "intensity": rgb(intensity)}}
    if sun_dir is not None:
        d["light_sun"] = {"type": "directional", "direction": list(sun_dir), "irradiance": rgb(sun_irr)}
    return d


# a shared room: checker floor, checker back/side walls, coloured props
def room(floor_bsdf=None, size: float = 6.0, wall: bool = True) -> dict:
    d = {
        "floor": plane([0, 0, 0], "+y", [size, size], floor_bsdf or diffuse(checker([0.85, 0.85, 0.8], [0.12, 0.12, 0.15], 24))),
    }
    if wall:
        d["back_wall"] = plane([0, size * 0.5, -size * 0.5], "+z", [size, size * 0.5], diffuse(checker([0.8, 0.35, 0.2], [0.95, 0.9, 0.75], 16, 8)))
        d["left_wall"] = plane([-size * 0.7, size * 0.5, 0], "+x", [size, size * 0.5], diffuse(checker([0.2, 0.5, 0.8], [0.9, 0.9, 0.95], 16, 8)))
    return d


def props() -> dict:
    return {
        "red_ball": sphere([-1.2, 0.45, -0.6], 0.45, diffuse([0.8, 0.1, 0.08])),
        "blue_box": box([1.3, 0.4, -0.9], [0.4, 0.4, 0.4], diffuse(checker([0.1, 0.2, 0.8], [0.7, 0.8, 1.0], 4)), rot_y=25.0),
        "yellow_pillar": cylinder([0.2, 0.0, -1.8], [0.2, 1.6, -1.8], 0.25, diffuse([0.9, 0.75, 0.1])),
        "green_ball": sphere([0.6, 0.3, 0.9], 0.3, diffuse([0.15, 0.7, 0.2])),
    }


def scene_dict(objs: dict) -> dict:
    d = {"type": "scene", "env": envmap(0.8)}
    d.update(objs)
    return d


def mesh(name: str, to_world, bsdf: dict) -> dict:
    """A shipped OBJ mesh (``DATA_DIR/name``) with its smooth vertex normals."""
    return {"type": "obj", "filename": os.path.join(DATA_DIR, name), "to_world": to_world, "bsdf": bsdf}
