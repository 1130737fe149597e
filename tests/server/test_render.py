"""Server renderer against closed forms (docs/conventions.md §3, §5): root Z, reflected and refracted hit points,
the composite rule with exact Fresnel, and the Dr.Jit Fresnel kernels against the NumPy reference.

Images are 160×90; every scene is rendered once per session.
"""
from __future__ import annotations

import numpy as np
import pytest

from specwarp.camera import Camera
from specwarp.materials import child_weights, fresnel_conductor, fresnel_dielectric

W, H = 160, 90


def _room(extra: dict) -> dict:
    """A large diffuse checker floor at y = 0, a point light and a procedural sky."""
    from specwarp.server.scenes import blocks as B

    d = {
        "type": "scene",
        "env": B.envmap(),
        "floor": B.plane([0, 0, 0], "+y", [30, 30], B.diffuse(B.checker([0.8, 0.8, 0.8], [0.1, 0.1, 0.1], 60))),
        "light": {"type": "point", "position": [2.0, 6.0, 3.0], "intensity": B.rgb([30, 30, 30])},
    }
    d.update(extra)
    return d


SPHERE_C = np.array([0.0, 1.0, 0.0])
SPHERE_R = 1.0
CAM = dict(eye=[0.4, 1.6, 4.0], target=[0.0, 0.8, 0.0], fov_y_deg=40.0)


def _camera() -> Camera:
    return Camera.look_at(CAM["eye"], CAM["target"], (0, 1, 0), width=W, height=H, fov_y_deg=CAM["fov_y_deg"])


@pytest.fixture(scope="session")
def mirror_sphere(backend_name):
    from specwarp import server
    from specwarp.server.scenes import blocks as B

    sc = server.scene_from_dict(_room({"ball": B.sphere(SPHERE_C, SPHERE_R, {"type": "conductor"})}), name="mirror", camera=CAM,
                                ambient=(0.1, 0.1, 0.1))
    return sc, server.render(sc, _camera(), depth=1)


@pytest.fixture(scope="session")
def glass_sphere(backend_name):
    from specwarp import server
    from specwarp.server.scenes import blocks as B

    sc = server.scene_from_dict(_room({"ball": B.sphere(SPHERE_C, SPHERE_R, {"type": "dielectric", "int_ior": 1.5, "ext_ior": 1.0,
                                                                               "specular_transmittance": B.rgb([0.6, 0.9, 0.8])})}),
                                name="glass", camera=CAM, ambient=(0.1, 0.1, 0.1))
    return sc, server.render(sc, _camera(), depth=2)


WATER_ETA = 1.33
POOL_FLOOR = -1.0


@pytest.fixture(scope="session")
def water(backend_name):
    """A water plane (y = 0, η 1.33) over a tiled floor at y = −1, with a ball above to reflect."""
    from specwarp import server
    from specwarp.server.scenes import blocks as B

    d = {
        "type": "scene",
        "env": B.envmap(),
        "floor": B.plane([0, POOL_FLOOR, 0], "+y", [30, 30], B.diffuse(B.checker([0.9, 0.9, 0.9], [0.1, 0.3, 0.7], 60))),
        "water": B.plane([0, 0, 0], "+y", [30, 30], {"type": "dielectric", "int_ior": WATER_ETA, "ext_ior": 1.0,
                                                        "specular_transmittance": B.rgb([0.5, 0.9, 0.7])}),
        "ball": B.sphere([0, 1.0, -3.0], 1.0, B.diffuse([0.8, 0.2, 0.1])),
        "light": {"type": "point", "position": [1.0, 5.0, 2.0], "intensity": B.rgb([30, 30, 30])},
    }
    sc = server.scene_from_dict(d, name="water", camera=dict(eye=[0, 2.0, 4.0], target=[0, 0, -1.0], fov_y_deg=50.0), ambient=(0.1, 0.1, 0.1))
    return sc, server.render(sc, sc.default_camera(W, H), depth=1)


def _ray_sphere(o, d, c, r):
    oc = o - c
    b = np.einsum("...i,...i", d, oc)
    disc = b * b - (np.einsum("...i,...i", oc, oc) - r * r)
    t = -b - np.sqrt(np.maximum(disc, 0))
    return np.where((disc > 0) & (t > 0), t, np.inf)


def _decode(cam, res, path, eta=1.5):
    """World points and ray directions of node ``path`` from the eye, the Zs and the exact normals
    (docs/conventions.md §4.3), for a closed object of IOR ``eta`` (an odd number of T events = inside)."""
    v = cam.ray_directions()
    p = cam.eye + res.tree.nodes["D"].z[..., None].astype(np.float64) * v
    if path == "D":
        return p, v
    for i, ev in enumerate(path):
        parent = "D" if i == 0 else path[:i]
        n = res.normals[parent].astype(np.float64)
        node = res.tree.nodes[path[: i + 1]]
        if ev == "R":
            d = v - 2 * np.einsum("...i,...i", v, n)[..., None] * n
        else:
            inside = parent.count("T") % 2 == 1
            d = _refract(v, n, eta if inside else 1.0 / eta)
        p = p + node.z[..., None].astype(np.float64) * d
        v = d
    return p, v


def _refract(v, n, eta_ratio):
    """Snell refraction of unit ``v`` through a surface with normal ``n`` facing against ``v``;
    ``eta_ratio`` = n_incident / n_transmitted. NaN under total internal reflection."""
    c = -np.einsum("...i,...i", v, n)
    k = 1 - eta_ratio**2 * (1 - c * c)
    with np.errstate(invalid="ignore"):
        t = eta_ratio * v + (eta_ratio * c - np.sqrt(k))[..., None] * n
    return np.where((k >= 0)[..., None], t, np.nan)


# ---------------------------------------------------------------------------------- root Z
def test_root_z_is_the_analytic_ray_length_to_plane_and_sphere(mirror_sphere):
    sc, res = mirror_sphere
    cam = res.tree.camera
    d = cam.ray_directions()
    o = cam.eye
    t_sphere = _ray_sphere(o, d, SPHERE_C, SPHERE_R)
    with np.errstate(divide="ignore"):
        t_plane = np.where(d[..., 1] < 0, -o[1] / d[..., 1], np.inf)
    z = res.tree.nodes["D"].z.astype(np.float64)
    on_sphere = np.isfinite(t_sphere) & (t_sphere < t_plane)
    on_plane = np.isfinite(t_plane) & ~np.isfinite(t_sphere)
    # silhouette pixels may go either way in float32; the rest must match to float precision
    core_sphere = on_sphere & (np.abs(np.linalg.norm(np.cross(d, SPHERE_C - o), axis=-1)) < SPHERE_R * 0.995)
    assert core_sphere.sum() > 0.1 * W * H and on_plane.sum() > 0.2 * W * H
    np.testing.assert_allclose(z[core_sphere], t_sphere[core_sphere], rtol=2e-6)
    far = on_plane & (t_plane < 25.0)
    np.testing.assert_allclose(z[far], t_plane[far], rtol=2e-6)
    # the sky: rays going up leave the scene
    up = d[..., 1] > 0.05
    up &= ~np.isfinite(t_sphere)
    assert up.any() and np.isinf(z[up]).all() and res.tree.nodes["D"].valid[up].all()
    assert (res.tree.nodes["D"].rgb[up].max(-1) > 0).all(), "the environment must be visible at Z = +inf"


def test_root_normals_are_exact(mirror_sphere):
    sc, res = mirror_sphere
    cam = res.tree.camera
    p, v = _decode(cam, res, "D")
    n = res.normals["D"]
    m = res.tree.material["D"] > 0  # the sphere (conductor)
    assert m.sum() > 0.1 * W * H
    n_exact = (p[m] - SPHERE_C) / SPHERE_R
    np.testing.assert_allclose(n[m], n_exact, atol=2e-5)
    floor = (res.tree.material["D"] == 0) & np.isfinite(res.tree.nodes["D"].z)
    np.testing.assert_allclose(n[floor], np.broadcast_to([0, 1, 0], n[floor].shape), atol=1e-6)


def test_primary_rays_start_at_the_eye_not_on_the_near_plane(backend_name):
    """A plane 2 units ahead: Z = 2 / cos(angle to the axis), independent of the camera's near."""
    from specwarp import server
    from specwarp.server.scenes import blocks as B

    d = {"type": "scene", "wall": B.plane([0, 0, -2.0], "+z", [50, 50], B.diffuse([0.5, 0.5, 0.5])),
         "light": {"type": "point", "position": [0, 0, 0], "intensity": B.rgb([1, 1, 1])}}
    sc = server.scene_from_dict(d, camera=dict(eye=[0, 0, 0], target=[0, 0, -1], fov_y_deg=60.0))
    cam = Camera.look_at([0, 0, 0], [0, 0, -1], width=32, height=18, fov_y_deg=60.0, near=0.5)
    res = server.render(sc, cam, depth=0)
    dirs = cam.ray_directions()
    np.testing.assert_allclose(res.tree.nodes["D"].z, 2.0 / -dirs[..., 2], rtol=2e-6)


# ---------------------------------------------------------------------------------- R and T hit points
def test_reflected_hits_of_a_mirror_sphere_lie_on_the_floor(mirror_sphere):
    sc, res = mirror_sphere
    cam = res.tree.camera
    R = res.tree.nodes["R"]
    assert R.valid.sum() > 0.1 * W * H
    assert not res.tree.nodes["T"].valid.any()
    p, v = _decode(cam, res, "R")
    on_floor = R.valid & np.isfinite(R.z)
    assert on_floor.sum() > 0.02 * W * H
    # decoded with the exact normal, the reflected point is on the plane y = 0
    assert np.abs(p[on_floor][:, 1]).max() < 2e-4 * (1 + R.z[on_floor].max())
    # rays that left the scene go upwards, or pass beyond the floor's edge (|x|, |z| > 30)
    sky = R.valid & np.isinf(R.z)
    p0, _ = _decode(cam, res, "D")
    down = sky & (v[..., 1] < 0)
    t = -p0[down][:, 1] / v[down][:, 1]
    land = p0[down] + t[:, None] * v[down]
    assert sky.sum() > 0.02 * W * H
    assert (np.maximum(np.abs(land[:, 0]), np.abs(land[:, 2])) > 29.9).all()
    np.testing.assert_allclose(res.weights["R"][R.valid], 1.0)


def test_reflection_in_a_plane_mirror_hits_the_sphere(backend_name):
    """A mirror floor under a diffuse sphere: the decoded R points lie on the sphere (or the sky)."""
    from specwarp import server
    from specwarp.server.scenes import blocks as B

    d = _room({"ball": B.sphere(SPHERE_C, SPHERE_R, B.diffuse([0.8, 0.3, 0.2]))})
    d["floor"]["bsdf"] = {"type": "conductor", "material": "Al"}
    sc = server.scene_from_dict(d, camera=CAM, ambient=(0.1, 0.1, 0.1))
    cam = _camera()
    res = server.render(sc, cam, depth=1)
    p, _ = _decode(cam, res, "R")
    R = res.tree.nodes["R"]
    hit = R.valid & np.isfinite(R.z)
    assert hit.sum() > 0.05 * W * H
    np.testing.assert_allclose(np.linalg.norm(p[hit] - SPHERE_C, axis=-1), SPHERE_R, atol=3e-4)
    # the conductor Fresnel of the kernel equals the NumPy reference at the exact cosine
    m = sc.materials[int(res.tree.material["D"][hit][0])]
    assert m.kind == "conductor" and m.cond_eta is not None
    cos = np.einsum("...i,...i", -cam.ray_directions(), res.normals["D"])
    ref = fresnel_conductor(cos[..., None], np.array(m.cond_eta), np.array(m.cond_k))
    np.testing.assert_allclose(res.weights["R"][R.valid], ref[R.valid], atol=2e-5)


def test_refracted_hits_follow_snell_through_the_glass_sphere(glass_sphere):
    sc, res = glass_sphere
    cam = res.tree.camera
    T = res.tree.nodes["T"]
    assert T.valid.sum() > 0.1 * W * H
    p, v = _decode(cam, res, "T")  # entering: η 1 -> 1.5
    np.testing.assert_allclose(np.linalg.norm(p[T.valid] - SPHERE_C, axis=-1), SPHERE_R, atol=3e-4)
    # leaving: TT (η 1.5 -> 1) reaches the floor or the sky
    TT = res.tree.nodes["TT"]
    p2, v2 = _decode(cam, res, "TT")
    fl = TT.valid & np.isfinite(TT.z)
    assert fl.sum() > 0.03 * W * H
    assert np.abs(p2[fl][:, 1]).max() < 1e-3
    # internal reflection TR stays inside: lands on the sphere again
    TR = res.tree.nodes["TR"]
    p3, _ = _decode(cam, res, "TR")
    assert TR.valid.sum() > 0.05 * W * H
    np.testing.assert_allclose(np.linalg.norm(p3[TR.valid] - SPHERE_C, axis=-1), SPHERE_R, atol=5e-4)


def test_refracted_hits_through_a_water_plane_land_on_the_pool_floor(water):
    sc, res = water
    cam = res.tree.camera
    T = res.tree.nodes["T"]
    assert T.valid.sum() > 0.2 * W * H
    v = cam.ray_directions()
    p0 = cam.eye + res.tree.nodes["D"].z[..., None] * v
    t_dir = _refract(v, res.normals["D"].astype(np.float64), 1.0 / WATER_ETA)
    p = p0 + T.z[..., None] * t_dir
    np.testing.assert_allclose(p[T.valid][:, 1], POOL_FLOOR, atol=2e-4)
    # and it is Snell's law, not a straight continuation: the undeviated ray would land elsewhere
    straight = p0 + T.z[..., None] * v
    assert np.abs(straight[T.valid][:, 1] - POOL_FLOOR).max() > 0.05
    # the green filter is in T's radiance, not in the weight
    np.testing.assert_allclose(res.weights["T"][T.valid], 1 - fresnel_dielectric(np.einsum("...i,...i", -v, res.normals["D"]), WATER_ETA)[T.valid][:, None] * np.ones(3), atol=2e-6)


# ---------------------------------------------------------------------------------- composite rule
def _weights_from_materials(tree, normals, path):
    """Independent weights of ``path``'s children from the saved tree, exact normals and the
    material table (signed cosine: rays with an odd number of T events are inside the object)."""
    cam = tree.camera
    v = cam.ray_directions()
    if path != "D":  # the direction of the node's ray, rebuilt from the tree
        p, v = _decode(cam, _Stub(tree, normals), path)
    cos = np.einsum("...i,...i", -v, normals[path].astype(np.float64))
    if path.count("T") % 2 == 1:
        cos = -cos
    mat = tree.material[path]
    out = {"R": np.zeros(tree.shape + (3,)), "T": np.zeros(tree.shape + (3,))}
    for i, m in enumerate(tree.materials):
        sel = mat == i
        for ev, w in child_weights(m, cos).items():
            out[ev][sel] = w[sel]
    return out


class _Stub:
    def __init__(self, tree, normals):
        self.tree, self.normals = tree, normals


def _composite(tree, normals):
    img = np.zeros(tree.shape + (3,))

    def rec(path, acc):
        node = tree.nodes[path]
        nonlocal img
        img += acc * np.where(node.valid[..., None], node.rgb, 0.0)
        kids = tree.children(path)
        if not kids:
            return
        ws = _weights_from_materials(tree, normals, path)
        for c in kids:
            rec(c, acc * ws[c[-1]] * tree.nodes[c].valid[..., None])

    rec("D", np.ones(tree.shape + (3,)))
    return img


@pytest.mark.parametrize("which", ["glass_sphere", "water", "mirror_sphere"])
def test_composite_equals_nodes_recombined_with_exact_fresnel(which, request, tmp_path):
    from specwarp.raytree import RayTree

    sc, res = request.getfixturevalue(which)
    path = tmp_path / "tree.exr"
    res.tree.save(path)
    tree = RayTree.load(path)  # from the file, as a client would see it
    ref = _composite(tree, res.normals)
    np.testing.assert_allclose(res.composite, ref, atol=2e-5, rtol=1e-5)
    assert np.isfinite(res.composite).all() and res.composite.max() > 0.05


def test_builtin_pool_composite_and_coverage(backend_name):
    from specwarp import server
    from specwarp.raytree import RayTree

    sc = server.load_scene("pool")
    res = server.render(sc, sc.default_camera(W, H))
    tree = res.tree
    assert tree.paths == ["D", "R", "T"]
    spec = tree.root_specular_mask()
    assert spec.mean() > 0.15, "the water must cover a good part of the default view"
    assert np.isinf(tree.nodes["R"].z[tree.nodes["R"].valid]).any(), "the sky is reflected"
    # green filter: the refracted radiance is greener than red
    t = tree.nodes["T"].rgb[tree.nodes["T"].valid]
    assert t[:, 1].mean() > t[:, 0].mean()
    np.testing.assert_allclose(res.composite, _composite(tree, res.normals), atol=2e-5, rtol=1e-5)
    np.testing.assert_allclose(res.composite, server.render_composite(sc, sc.default_camera(W, H)), atol=0)
    # the kernel's running composite equals the NumPy reference built from the nodes and weights
    np.testing.assert_allclose(res.composite, server.composite_from_nodes(tree, res.weights), atol=1e-6)


# ---------------------------------------------------------------------------------- kernels vs reference
def test_drjit_fresnel_agrees_with_numpy_reference(backend_name):
    import mitsuba as mi

    from specwarp import backend
    from specwarp.materials import fresnel_conductor_dr, fresnel_dielectric_dr, fresnel_reflectance_dr

    rng = np.random.default_rng(1)
    cos = np.concatenate([rng.uniform(-1, 1, 2000), [-1, -1e-3, 0.0, 1e-3, 1.0]]).astype(np.float32)
    for eta in (1.33, 1.5, 2.4, 1 / 1.5):
        F, _, _, _ = fresnel_dielectric_dr(mi.Float(cos), mi.Float(eta))
        np.testing.assert_allclose(np.asarray(F.numpy()), fresnel_dielectric(cos, eta), atol=1e-5)  # float32 near the critical angle
        F2 = fresnel_reflectance_dr(mi.Float(cos), mi.Float(eta))  # the client's formula
        np.testing.assert_allclose(np.asarray(F2.numpy()), fresnel_dielectric(cos, eta), atol=1e-5)
    m = backend.dr_module(backend_name)
    for eta in (1.33, 1.5, 2.4, 1 / 1.5, 1.0):
        # operation for operation Mitsuba's mi.fresnel (bit-identical), on Mitsuba's and on plain Dr.Jit arrays
        ref = [np.asarray(a.numpy()) for a in mi.fresnel(mi.Float(cos), mi.Float(eta))]
        for arr in (mi.Float, m.Float):
            got = fresnel_dielectric_dr(arr(cos), arr(eta))
            for g, r in zip(got, ref):
                np.testing.assert_array_equal(np.asarray(g.numpy()), r)
    for n, k in (((0.2, 0.9, 1.1), (3.9, 2.4, 2.2)), ((4.37, 2.92, 1.65), (5.21, 4.23, 3.75))):
        c = mi.Float(cos)
        Fc = fresnel_conductor_dr(c, mi.Color3f(*n), mi.Color3f(*k))
        got = np.asarray(Fc.numpy())
        got = got.T if got.shape[0] == 3 else got
        np.testing.assert_allclose(got, fresnel_conductor(cos[:, None], np.array(n), np.array(k)), atol=3e-6)


def test_render_is_deterministic_and_gi_is_finite(backend_name):
    from specwarp import server

    sc = server.load_scene("coated-floor")
    cam = sc.default_camera(64, 36)
    a = server.render(sc, cam)
    b = server.render(sc, cam)
    np.testing.assert_array_equal(a.composite, b.composite)
    g1 = server.render(sc, cam, spp=2, gi=True, seed=3)
    g2 = server.render(sc, cam, spp=2, gi=True, seed=3)
    np.testing.assert_array_equal(g1.composite, g2.composite)
    assert np.isfinite(g1.composite).all()
    assert not np.array_equal(g1.composite, a.composite)
    # GI brightens on average compared with no indirect light at all (ambient term switched off)
    assert g1.composite.mean() > 0.5 * a.composite.mean()


def test_bad_arguments_raise_typed_errors(mirror_sphere):
    from specwarp import server
    from specwarp.errors import CameraError, SceneError

    sc, _ = mirror_sphere
    with pytest.raises(SceneError, match="depth"):
        server.render(sc, _camera(), depth=9)
    with pytest.raises(SceneError, match="spp"):
        server.render(sc, _camera(), spp=0)
    with pytest.raises(CameraError, match="camera"):
        server.render(sc, "not a camera")
    with pytest.raises(SceneError, match="scene"):
        server.render("pool", _camera())


@pytest.mark.parametrize("name", ["coated-floor", "showcase"])
def test_plastic_and_thin_dielectric_composites(name, backend_name):
    """Plastic (D = diffuse base, w_R = F) and thin dielectric (R' and 1 − R') follow the table too."""
    from specwarp import server

    sc = server.load_scene(name)
    res = server.render(sc, sc.default_camera(64, 36))
    kinds = {sc.materials[i].kind for i in np.unique(res.tree.material["D"])}
    assert "plastic" in kinds and (name != "showcase" or {"thindielectric", "dielectric", "conductor"} <= kinds)
    np.testing.assert_allclose(res.composite, _composite(res.tree, res.normals), atol=2e-5, rtol=1e-5)
    plastic = np.isin(res.tree.material["D"], [i for i, m in enumerate(sc.materials) if m.kind == "plastic"])
    assert (res.tree.nodes["D"].rgb[plastic].max(-1) > 0).all(), "the plastic base is shaded in D"
    assert (res.weights["R"][plastic] < 1).all() and (res.weights["R"][plastic] > 0.03).all()


@pytest.mark.slow
def test_principal_point_and_deep_trees(backend_name):
    """Sheared frusta (principal point) keep Z exact; depth 0..3 trees are complete and valid."""
    from specwarp import server
    from specwarp.raytree import all_paths
    from specwarp.server.scenes import blocks as B

    d = {"type": "scene", "wall": B.plane([0, 0, -2.0], "+z", [50, 50], B.diffuse([0.5, 0.5, 0.5])),
         "light": {"type": "point", "position": [0, 0, 0], "intensity": B.rgb([1, 1, 1])}}
    sc = server.scene_from_dict(d, camera=dict(eye=[0, 0, 0], target=[0, 0, -1], fov_y_deg=60.0))
    cam = Camera.look_at([0, 0, 0], [0, 0, -1], width=32, height=18, fov_y_deg=60.0, principal_point=(4.0, 15.5))
    res = server.render(sc, cam, depth=0)
    np.testing.assert_allclose(res.tree.nodes["D"].z, 2.0 / -cam.ray_directions()[..., 2], rtol=2e-6)

    sc = server.load_scene("glass-sphere")
    cam = sc.default_camera(48, 27)
    for depth in (0, 3):
        res = server.render(sc, cam, depth=depth)
        assert res.tree.paths == all_paths(depth)
        assert np.isfinite(res.composite).all()
    # a deeper tree re-distributes the same light: with the same total number of specular events
    # (tree depth + max_bounces below the leaves) the composite is the same
    c1 = server.render(sc, cam, depth=1, max_bounces=10).composite
    np.testing.assert_allclose(res.composite, c1, atol=2e-5)
