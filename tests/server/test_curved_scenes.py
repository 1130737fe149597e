"""The curved, mesh and glass scenes of issue 12: they load and render at depth 1 and 2, and the
renderer's ground truth on their objects (the shipped torus mesh with its smooth normals, a glass
ball, a glass mesh, thin glass) matches Mitsuba's own ``path`` integrator traced along the very
same primary rays."""
from __future__ import annotations

import os

import numpy as np
import pytest

from specwarp.metrics import psnr

NEW_BUILTINS = ["curved-mirrors", "gold-torus", "glass-torus", "glass-panes"]


def _path_reference(scene, cam, spp: int) -> np.ndarray:
    """Mitsuba's ``path`` integrator (no Russian roulette, 64 bounces) along our primary rays
    (one per pixel centre, from the eye), ``spp`` samples per pixel averaged."""
    import drjit as dr
    import mitsuba as mi

    from specwarp.server.renderer import primary_rays

    integ = mi.load_dict({"type": "path", "max_depth": 64, "rr_depth": 1000, "hide_emitters": False})
    o, d = primary_rays(cam)
    n = cam.width * cam.height
    src = dr.arange(mi.UInt32, n * spp) // spp
    ray = mi.Ray3f(o + dr.zeros(mi.Vector3f, n * spp), dr.gather(mi.Vector3f, d, src))
    sampler = mi.load_dict({"type": "independent"})
    sampler.seed(1, n * spp)
    L, _, _ = integ.sample(scene.mi_scene, sampler, ray, None, True)
    acc = dr.zeros(mi.Color3f, n)
    dr.scatter_add(acc, mi.Color3f(L) * (1.0 / spp), src)
    a = np.asarray(acc.numpy())
    if a.shape[0] == 3:
        a = a.T
    return a.reshape(cam.height, cam.width, 3)


@pytest.mark.parametrize("name", NEW_BUILTINS)
def test_new_builtins_render_at_depth_1_and_2(backend_name, name):
    from specwarp import server

    sc = server.load_scene(name)
    cam = sc.default_camera(48, 27)
    r1 = server.render(sc, cam, depth=1, max_bounces=4)
    r2 = server.render(sc, cam, depth=2, max_bounces=4)
    assert r1.tree.root_specular_mask().mean() > 0.1, name
    assert set(r2.tree.paths) == {"D", "R", "T", "RR", "RT", "TR", "TT"}
    # a depth-2 tree's leaves carry their subtrees: the same image, up to the one extra bounce the
    # deeper tree follows within max_bounces (measured: at most 0.027, in the thick pane)
    assert np.abs(r1.composite - r2.composite).mean() < 1e-3, name
    assert psnr(r1.composite, r2.composite) > 40.0, name
    assert np.isfinite(r2.composite).all()


def test_shipped_meshes_have_smooth_normals(backend_name):
    """The OBJ files carry per-vertex normals that Mitsuba interpolates: on the gold torus, the
    shading normal at each hit is the analytic torus normal there (within the interpolation error,
    median < 0.5°), not a facet's (facets of 360°/64 would be off by up to ~3°; the check also runs
    on a face-normal copy of the mesh, which must fail it)."""
    import mitsuba as mi

    from specwarp import server
    from specwarp.server.scenes.blocks import DATA_DIR
    from specwarp.server.scenes.blocks import transform as _T

    T = _T()
    to_world = T.rotate([1, 0, 0], 62.0)
    errs = {}
    for face in (False, True):
        sc = server.scene_from_dict({"type": "scene", "torus": {"type": "obj", "filename": os.path.join(DATA_DIR, "torus.obj"),
                                                                 "to_world": to_world, "face_normals": face,
                                                                 "bsdf": {"type": "conductor", "material": "Au"}}},
                                    camera={"eye": [0.2, 0.6, 2.4], "target": [0, 0, 0], "fov_y_deg": 40.0})
        r = server.render(sc, sc.default_camera(96, 72), depth=1, max_bounces=1)
        hit = r.tree.nodes["D"].valid & np.isfinite(r.tree.nodes["D"].z)
        m = np.asarray(to_world.matrix, np.float64).reshape(4, 4)[:3, :3]
        p = r.positions["D"][hit] @ m  # object space (a pure rotation: the inverse is the transpose)
        ring = p * np.array([1.0, 0.0, 1.0])
        ring = 0.6 * ring / np.linalg.norm(ring, axis=-1, keepdims=True)
        n_true = (p - ring) / np.linalg.norm(p - ring, axis=-1, keepdims=True)
        n = r.normals["D"][hit] @ m
        # the renderer orients normals towards the viewer: compare up to sign
        errs[face] = np.degrees(np.arccos(np.clip(np.abs((n * n_true).sum(-1)), 0, 1)))
        assert hit.mean() > 0.15
    assert np.median(errs[False]) < 0.5 and np.percentile(errs[False], 90) < 1.0, np.percentile(errs[False], [50, 90])
    assert np.median(errs[True]) > 1.0, np.median(errs[True])


def test_gold_torus_mesh_matches_mitsuba_path(backend_name):
    """A gold torus (the shipped OBJ) under the procedural sky: conductor paths are deterministic,
    so Mitsuba's path integrator is exact per ray. Tolerance: 35 dB on display values
    (:mod:`specwarp.metrics`; measured 37.8: 25 of 3072 pixels differ, silhouette pixels where
    Mitsuba blackens a shading normal facing away; the median difference is 0)."""
    import mitsuba as mi

    from specwarp.server import render, scene_from_dict
    from specwarp.server.scenes.blocks import DATA_DIR, environment_bitmap
    from specwarp.server.scenes.blocks import transform as _T

    T = _T()
    sc = scene_from_dict({"type": "scene", "env": {"type": "envmap", "bitmap": mi.Bitmap(environment_bitmap())},
                          "torus": {"type": "obj", "filename": os.path.join(DATA_DIR, "torus.obj"), "to_world": T.rotate([1, 0, 0], 60.0),
                                    "bsdf": {"type": "conductor", "material": "Au"}}},
                         camera={"eye": [0.2, 0.6, 2.4], "target": [0, 0, 0], "fov_y_deg": 40.0})
    cam = sc.default_camera(64, 48)
    ours = render(sc, cam, depth=1).composite
    ref = _path_reference(sc, cam, 1)
    assert psnr(ours, ref) > 35.0
    assert np.median(np.abs(ours - ref)) < 1e-4


@pytest.mark.parametrize("shape,depth,min_db", [("ball", 2, 40.0), ("torus", 1, 32.0), ("thin", 1, 44.0)])
def test_glass_matches_mitsuba_path(backend_name, shape, depth, min_db):
    """Glass (a ball, the torus mesh, a thin pane) in front of an emissive checker wall under a
    constant sky: Mitsuba's path integrator picks R or T at random (256 spp), ours follows both.
    Measured at 64×48 (display values, :mod:`specwarp.metrics`): ball 46.6 dB, torus 35.4, thin
    51.9 dB; the torus' residual is noise plus a few silhouette pixels (Mitsuba's shading-normal test)."""
    from specwarp.server import render, scene_from_dict
    from specwarp.server.scenes.blocks import DATA_DIR
    from specwarp.server.scenes.blocks import transform as _T

    T = _T()
    glass = {"type": "dielectric", "int_ior": 1.5}
    objs = {
        "ball": {"type": "sphere", "radius": 0.6, "center": [0, 0, 0], "bsdf": glass},
        "torus": {"type": "obj", "filename": os.path.join(DATA_DIR, "torus.obj"), "to_world": T.rotate([1, 0, 0], 60.0), "bsdf": glass},
        "thin": {"type": "rectangle", "to_world": T.rotate([0, 1, 0], 35.0) @ T.scale([0.8, 0.8, 1]),
                 "bsdf": {"type": "thindielectric", "int_ior": 1.5}},
    }
    wall = {"type": "rectangle", "to_world": T.translate([0, 0, -2.0]) @ T.scale([4, 3, 1]),
            "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0, 0, 0]}},
            "emitter": {"type": "area", "radiance": {"type": "checkerboard", "color0": {"type": "rgb", "value": [0.9, 0.6, 0.2]},
                                                      "color1": {"type": "rgb", "value": [0.1, 0.2, 0.6]}, "to_uv": T.scale([8, 6, 1])}}}
    sc = scene_from_dict({"type": "scene", "env": {"type": "constant", "radiance": {"type": "rgb", "value": [0.3, 0.35, 0.4]}},
                          "wall": wall, "obj": objs[shape]},
                         camera={"eye": [0.2, 0.5, 2.6], "target": [0, 0, 0], "fov_y_deg": 40.0})
    cam = sc.default_camera(64, 48)
    ours = render(sc, cam, depth=depth).composite
    ref = _path_reference(sc, cam, 256)
    assert psnr(ours, ref) > min_db


def test_shipped_xml_scene_by_name_and_noise_free_environment(backend_name):
    """``room-xml`` loads by name through the XML path (its sensor is the camera); with
    ``environment="ambient"`` its constant sky becomes the analytic ambient (its radiance exactly)
    and renders do not depend on the seed; sampled (the default) they do."""
    from specwarp import server
    from specwarp.server.scenes import XML_SCENES, xml_scene_path

    assert "room-xml" in XML_SCENES and os.path.isfile(xml_scene_path("room-xml"))
    amb = server.load_scene("room-xml", environment="ambient")
    assert amb.native_size == (640, 360) and amb.scale > 0
    np.testing.assert_allclose(amb.ambient, (0.35, 0.4, 0.5), rtol=1e-5)
    kinds = sorted({m.kind for m in amb.materials})
    assert kinds == ["conductor", "dielectric", "diffuse"]
    cam = amb.default_camera(48, 27)
    a0 = server.render(amb, cam, seed=0).composite
    a1 = server.render(amb, cam, seed=1).composite
    assert np.array_equal(a0, a1)
    smp = server.load_scene("room-xml")
    s0 = server.render(smp, cam, seed=0).composite
    s1 = server.render(smp, cam, seed=1).composite
    assert np.abs(s0 - s1).max() > 1e-3
    with pytest.raises(Exception, match="environment"):
        server.load_scene("room-xml", environment="bogus")
