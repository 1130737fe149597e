"""The first built-in scenes: planar and spherical reflection and refraction (the paper's cases):
``pool``, ``coated-floor``, ``chrome-sphere``, ``glass-slab``, ``glass-sphere``, ``showcase``."""
from __future__ import annotations

from .blocks import box, checker, cylinder, diffuse, lights, plane, props, rgb, room, scene_dict, sphere
from .scene import Builtin


def _coated_floor() -> dict:
    # A polished, low-contrast floor with a strong coat (η 2.5, F0 ≈ 18%): the reflections, not the
    # point-sampled checker edges of the diffuse base, dominate the specular pixels (client tests
    # measure the specular warp there; a high-contrast 1-spp checker masks it with resampling error).
    floor = {"type": "plastic", "int_ior": 2.5, "ext_ior": 1.0,
             "diffuse_reflectance": checker([0.45, 0.45, 0.42], [0.33, 0.33, 0.33], 24)}
    d = room(floor_bsdf=floor)
    d.update(props())
    d.update(lights([1.5, 4.0, 2.5], [18.0, 17.0, 15.0], sun_dir=[-0.4, -1.0, -0.3], sun_irr=[1.2, 1.15, 1.0]))
    return scene_dict(d)


def _chrome_sphere() -> dict:
    d = room()
    d.update(props())
    del d["green_ball"]
    d["chrome"] = sphere([0.0, 1.0, 0.2], 1.0, {"type": "conductor", "material": "Cr"})
    d.update(lights([2.0, 4.5, 3.0], [20.0, 19.0, 17.0], sun_dir=[-0.4, -1.0, -0.3], sun_irr=[1.2, 1.15, 1.0]))
    return scene_dict(d)


def _glass_slab() -> dict:
    d = room()
    d.update(props())
    del d["green_ball"]
    d["slab"] = box([0.0, 0.87, 0.6], [1.1, 0.85, 0.15], {"type": "dielectric", "int_ior": 1.5, "ext_ior": 1.0}, rot_y=-15.0)
    d.update(lights([2.5, 4.5, 3.5], [20.0, 19.0, 17.0], sun_dir=[-0.4, -1.0, -0.3], sun_irr=[1.2, 1.15, 1.0]))
    return scene_dict(d)


def _glass_sphere() -> dict:
    d = room()
    d.update(props())
    del d["green_ball"]
    d["glass_ball"] = sphere([0.0, 0.9, 0.4], 0.9, {"type": "dielectric", "int_ior": 1.5, "ext_ior": 1.0})
    d.update(lights([2.5, 4.5, 3.5], [20.0, 19.0, 17.0], sun_dir=[-0.4, -1.0, -0.3], sun_irr=[1.2, 1.15, 1.0]))
    return scene_dict(d)


def _pool() -> dict:
    """Water (η 1.33, green transmission filter) in a tiled basin, a tiled deck around it, props and sky."""
    hw, hd, depth = 2.0, 3.0, 1.5  # pool half-width (x), half-length (z), depth
    d: dict = {}
    walls = {
        "pool_wall_n": ([0, -depth / 2, -hd], "+z", [hw, depth / 2]),
        "pool_wall_s": ([0, -depth / 2, hd], "-z", [hw, depth / 2]),
        "pool_wall_w": ([-hw, -depth / 2, 0], "+x", [hd, depth / 2]),
        "pool_wall_e": ([hw, -depth / 2, 0], "-x", [hd, depth / 2]),
    }
    tile = 0.25  # tile edge length; Mitsuba's checkerboard has 2·s squares over a uv span scaled by s
    white, blue = [0.92, 0.95, 0.97], [0.15, 0.45, 0.75]
    for k, (c, ax, sz) in walls.items():
        d[k] = plane(c, ax, sz, diffuse(checker(white, blue, sz[0] / tile, sz[1] / tile)))
    d["pool_floor"] = plane([0, -depth, 0], "+y", [hw, hd], diffuse(checker(white, blue, hw / tile, hd / tile)))
    # deck: four slabs around the opening (0.5 x 0.5 stone tiles)
    W = 8.0

    def deck(a: float, b: float) -> dict:
        return diffuse(checker([0.75, 0.68, 0.55], [0.45, 0.38, 0.3], a / 0.5, b / 0.5))

    ns, ew = (W - hd) / 2, (W - hw) / 2  # half-extents of the north/south and east/west slabs
    d["deck_n"] = plane([0, 0, -(hd + ns)], "+y", [W, ns], deck(W, ns))
    d["deck_s"] = plane([0, 0, hd + ns], "+y", [W, ns], deck(W, ns))
    d["deck_w"] = plane([-(hw + ew), 0, 0], "+y", [ew, hd], deck(ew, hd))
    d["deck_e"] = plane([hw + ew, 0, 0], "+y", [ew, hd], deck(ew, hd))
    # water: one-sided interface facing up, interior (below) η = 1.33, green filter
    d["water"] = plane([0, 0, 0], "+y", [hw, hd], {"type": "dielectric", "int_ior": 1.33, "ext_ior": 1.0,
                                                     "specular_transmittance": rgb([0.55, 0.9, 0.7])})
    # surroundings to reflect
    d["wall_far"] = plane([0, 1.5, -5.5], "+z", [W, 1.5], diffuse(checker([0.85, 0.3, 0.2], [0.95, 0.9, 0.8], 16, 3)))
    d["red_ball"] = sphere([-0.8, 0.6, -3.75], 0.6, diffuse([0.85, 0.12, 0.1]))
    d["yellow_pillar"] = cylinder([1.0, 0.0, -3.6], [1.0, 2.2, -3.6], 0.3, diffuse([0.95, 0.8, 0.15]))
    d["blue_box"] = box([3.2, 0.5, -1.5], [0.5, 0.5, 0.5], diffuse(checker([0.1, 0.25, 0.85], [0.8, 0.85, 1.0], 4)), rot_y=20)
    d.update(lights([1.0, 5.0, 2.0], [40.0, 38.0, 34.0], sun_dir=[-0.3, -1.0, 0.5], sun_irr=[1.4, 1.3, 1.15]))
    return scene_dict(d)


def _showcase() -> dict:
    floor = {"type": "plastic", "int_ior": 1.5, "diffuse_reflectance": checker([0.55, 0.55, 0.5], [0.08, 0.08, 0.1], 24)}
    d = room(floor_bsdf=floor, size=8.0)
    d["chrome"] = sphere([-1.6, 0.75, -0.4], 0.75, {"type": "conductor", "material": "Cr"})
    d["glass_ball"] = sphere([0.2, 0.6, 0.6], 0.6, {"type": "dielectric", "int_ior": 1.5})
    d["slab"] = box([1.8, 0.72, -0.3], [0.7, 0.7, 0.12], {"type": "dielectric", "int_ior": 1.5}, rot_y=-30.0)
    d["pane"] = plane([0.0, 0.8, -2.2], "+z", [1.0, 0.8], {"type": "thindielectric", "int_ior": 1.5,
                                                              "specular_transmittance": rgb([0.7, 0.85, 1.0])})
    d["red_ball"] = sphere([-0.5, 0.35, -1.2], 0.35, diffuse([0.8, 0.1, 0.08]))
    d["yellow_pillar"] = cylinder([0.9, 0.0, -3.0], [0.9, 1.8, -3.0], 0.25, diffuse([0.9, 0.75, 0.1]))
    d["blue_box"] = box([2.6, 0.35, -2.2], [0.35, 0.35, 0.35], diffuse(checker([0.1, 0.2, 0.8], [0.7, 0.8, 1.0], 4)), rot_y=25.0)
    d.update(lights([1.5, 5.0, 3.0], [30.0, 28.0, 25.0], sun_dir=[-0.4, -1.0, -0.3], sun_irr=[1.2, 1.15, 1.0]))
    return scene_dict(d)


BUILTINS: dict[str, Builtin] = {
    "pool": Builtin(_pool, "water (η 1.33, green filter) over a tiled pool with a deck, props and sky: reflection + refraction (paper Fig. 1)",
                     {"eye": [0.8, 1.2, 5.2], "target": [0.0, -0.2, -1.5], "fov_y_deg": 50.0}, 6.0),
    "coated-floor": Builtin(_coated_floor, "plastic-coated checker floor reflecting coloured objects: planar reflection",
                             {"eye": [0.4, 1.3, 4.2], "target": [0.0, 0.3, -0.6], "fov_y_deg": 45.0}, 4.5),
    "chrome-sphere": Builtin(_chrome_sphere, "chromium sphere over a checker floor and walls: curved reflection",
                              {"eye": [0.3, 1.6, 4.4], "target": [0.0, 0.9, 0.0], "fov_y_deg": 40.0}, 4.5),
    "glass-slab": Builtin(_glass_slab, "thick glass slab (η 1.5) in front of checker walls and props: planar refraction",
                           {"eye": [0.5, 1.2, 4.2], "target": [0.0, 0.8, 0.0], "fov_y_deg": 40.0}, 4.0),
    "glass-sphere": Builtin(_glass_sphere, "glass sphere (η 1.5) over a checker floor: curved refraction",
                             {"eye": [0.3, 1.4, 4.2], "target": [0.0, 0.8, 0.2], "fov_y_deg": 38.0}, 4.0),
    "showcase": Builtin(_showcase, "all of them: coated floor, chrome and glass spheres, glass slab, thin tinted pane",
                         {"eye": [0.2, 1.8, 5.2], "target": [0.0, 0.6, -0.4], "fov_y_deg": 45.0}, 5.5),
}
