"""Client stages on analytic scenes (tests/synthetic.py): closed-form flows, pure rotation,
no recompilation on a new pose, typed errors on bad input, never NaN."""
from __future__ import annotations

import numpy as np
import pytest

import specwarp  # noqa: F401
from specwarp import Camera, Material, MaterialTable, Node, RayTree
from specwarp.errors import WarpError

from synthetic import mirror_camera, mirror_scene

W, H = 160, 90


@pytest.fixture(scope="module")
def warper(backend_name):
    from specwarp.client import Warper

    return Warper(W, H)


@pytest.fixture(scope="module")
def mirror(warper):
    cam = mirror_camera(W, H)
    tree, gt = mirror_scene(cam)
    return cam, tree, warper.prepare(tree)


def rotated(cam: Camera, yaw_deg: float, pitch_deg: float = 0.0) -> Camera:
    c2w = cam.cam_to_world.copy()
    a, b = np.radians(yaw_deg), np.radians(pitch_deg)
    ry = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
    rx = np.array([[1, 0, 0], [0, np.cos(b), -np.sin(b)], [0, np.sin(b), np.cos(b)]])
    c2w[:3, :3] = ry @ c2w[:3, :3] @ rx
    return Camera.from_cam_to_world(c2w, width=cam.width, height=cam.height, fov_y_deg=cam.fov_y_deg)


def closed_form_diffuse(cam_old, cam_new, tree_new):
    """Old-image location of every new pixel's root hit (the exact backward diffuse flow)."""
    x, y = cam_new.pixel_grid()
    z = tree_new.nodes["D"].z
    fin = np.isfinite(z)
    p = cam_new.unproject(x, y, np.where(fin, z, 1.0))
    loc = cam_old.project(p)[..., :2]
    return np.where(fin[..., None], loc, cam_old.project_direction(cam_new.ray_directions()))


def closed_form_mirror(cam_old, cam_new, tree_new):
    """Planar mirror y = 0: the old location of the reflected point is where the *mirrored* old
    camera sees it, i.e. the old projection of the point mirrored about the plane."""
    x, y = cam_new.pixel_grid()
    zd, zr = tree_new.nodes["D"].z, tree_new.nodes["R"].z
    d = cam_new.ray_directions()
    w = cam_new.unproject(x, y, np.where(np.isfinite(zd), zd, 1.0))
    r = d * np.array([1.0, -1.0, 1.0])
    q = w + np.where(np.isfinite(zr), zr, 0.0)[..., None] * r
    loc = cam_old.project(q * np.array([1.0, -1.0, 1.0]))[..., :2]
    return np.where(np.isfinite(zr)[..., None], loc, cam_old.project_direction(d))


@pytest.mark.parametrize("solver", ["gn", "gd"])
def test_planar_mirror_flow_matches_mirrored_camera(warper, mirror, solver):
    cam, tree, prep = mirror
    cam2 = mirror_camera(W, H, eye=(0.25, 1.6, 4.1), target=(0.15, 0.3, -1.0))
    tree2, gt2 = mirror_scene(cam2)
    res = warper.warp(prep, cam2, solver=solver, return_flows=True)
    fl, exp = res.flows["R"], closed_form_mirror(cam, cam2, tree2)
    conv = np.isfinite(fl[..., 0]) & tree2.nodes["R"].valid
    assert conv.sum() > 0.8 * tree2.nodes["R"].valid.sum(), res.converged
    # pixels within 2 px of the reflected wall's top edge (finite Z next to sky) are excluded: the
    # solution there sits on the rim of the old R image, where the solver can stop within ε = 1°
    # but a few pixels off (reported as a known weakness)
    from scipy.ndimage import maximum_filter, minimum_filter

    fin = np.isfinite(tree2.nodes["R"].z).astype(np.uint8)
    rim = maximum_filter(fin, 5) != minimum_filter(fin, 5)
    err_all = np.linalg.norm(fl - exp, axis=-1)[conv]
    err = np.linalg.norm(fl - exp, axis=-1)[conv & ~rim]
    assert (conv & rim).sum() < 0.15 * conv.sum()
    # measured: within 0.5 px on 98.8% (gn) / 98.5% (gd) of all converged pixels; median 0.004 px
    assert np.mean(err_all < 0.5) >= 0.97 and np.mean(err < 0.5) >= 0.985, (np.mean(err_all < 0.5), np.mean(err < 0.5))
    assert np.median(err) < 0.05, np.median(err)
    # and the diffuse flow equals its closed form
    fd = res.flows["D"]
    okd = np.isfinite(fd[..., 0])
    errd = np.linalg.norm(fd - closed_form_diffuse(cam, cam2, tree2), axis=-1)[okd]
    assert okd.mean() > 0.9 and np.percentile(errd, 99) < 0.5


def test_planar_mirror_flow_within_half_pixel_with_px_tol(mirror):
    """``Warper(px_tol=0.5)`` (gn): lanes that stalled short of the solver's tolerance are accepted
    only where their residual implies < 0.5 px of location error; then the reflection flow matches
    the mirrored camera within 0.5 px on every accepted pixel (measured: 5239 pixels, max error
    below 0.5 px, median 0.004 px)."""
    from specwarp.client import Warper

    cam, tree, _ = mirror
    w = Warper(W, H, px_tol=0.5)
    cam2 = mirror_camera(W, H, eye=(0.25, 1.6, 4.1), target=(0.15, 0.3, -1.0))
    tree2, _ = mirror_scene(cam2)
    res = w.warp(w.prepare(tree), cam2, solver="gn", return_flows=True)
    fl, exp = res.flows["R"], closed_form_mirror(cam, cam2, tree2)
    conv = np.isfinite(fl[..., 0]) & tree2.nodes["R"].valid
    assert conv.sum() > 0.8 * tree2.nodes["R"].valid.sum(), res.converged
    err = np.linalg.norm(fl - exp, axis=-1)[conv]
    assert err.max() < 0.5, (np.mean(err < 0.5), (err >= 0.5).sum(), err.max())
    assert np.median(err) < 0.05
    with pytest.raises(WarpError, match="px_tol"):
        Warper(W, H, px_tol=-1.0)


def test_pure_rotation_warps_every_node_exactly(warper, mirror):
    cam, tree, prep = mirror
    cam2 = rotated(cam, 2.0, 1.0)
    tree2, gt2 = mirror_scene(cam2)
    res = warper.warp(prep, cam2, return_nodes=True, return_flows=True)
    exp = closed_form_diffuse(cam, cam2, tree2)  # a rotation moves every node like the root
    for p in ("D", "R"):
        fl = res.flows[p]
        ok = np.isfinite(fl[..., 0])
        need = tree2.nodes[p].valid
        assert ok[need].mean() > 0.93, (p, ok[need].mean())
        err = np.linalg.norm(fl - exp, axis=-1)[ok & need]
        assert np.percentile(err, 99) < 0.5 and np.median(err) < 0.01, (p, np.percentile(err, 99))
        rgb, valid = res.nodes[p]
        both = valid & need
        # finite (wall) and infinite (sky) depth are both present and both exact up to resampling
        zfin = np.isfinite(tree2.nodes[p].z)
        for sel in (both & zfin, both & ~zfin):
            assert sel.sum() > 50
            assert np.abs(rgb[sel] - tree2.nodes[p].rgb[sel]).max(-1).mean() < 0.01
    assert np.isfinite(res.image).all()


def test_second_pose_compiles_nothing(warper, mirror):
    import drjit as dr

    cam, tree, prep = mirror
    warper.warp(prep, mirror_camera(W, H, eye=(0.1, 1.5, 4.0)), method="ours", solver="gn")
    dr.kernel_history()  # clear
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    try:
        warper.warp(prep, mirror_camera(W, H, eye=(-0.2, 1.45, 3.9), target=(0.2, 0.25, -1.0)), method="ours", solver="gn")
        hist = [k for k in dr.kernel_history() if k.get("type") == dr.KernelType.JIT]
    finally:
        dr.set_flag(dr.JitFlag.KernelHistory, False)
    assert hist, "no kernels ran"
    compiled = [k for k in hist if not k.get("cache_hit")]
    assert not compiled, f"{len(compiled)} of {len(hist)} kernels compiled on the second pose"


def test_stage_units_and_fresnel(backend_name):
    """Separately callable stages: splat keeps the nearest, push-pull keeps valid pixels and fills
    holes without NaN, Dr.Jit Fresnel = the NumPy reference of specwarp.materials."""
    import drjit as dr

    from specwarp import backend
    from specwarp.client import kernels as K
    from specwarp.client.context import Context
    from specwarp.client.diffuse_flow import splat
    from specwarp.client.holes import push_pull
    from specwarp.materials import child_weights

    m = backend.dr_module()
    # splat: two sources into pixel 0 of a 2x1 image, the nearer (dist 1) wins
    target = m.Array2f([0.5, 0.7, 1.5], [0.5, 0.5, 0.5])
    buf = splat(Context(m, 3, 1), target, m.Float([3.0, 1.0, 2.0]), m.Bool([True, True, True]))
    assert [int(v) & 0xFFFFFFFF for v in buf.numpy()] == [1, 2, 0xFFFFFFFF]
    # push-pull
    rgb = dr.unravel(m.Array3f, m.Float(np.arange(48, dtype=np.float32) / 48))
    valid = m.Bool(np.arange(16) % 3 == 0)
    out = np.asarray(dr.ravel(push_pull(Context(m, 4, 4), rgb, valid)).numpy()).reshape(16, 3)
    src = (np.arange(48) / 48).reshape(16, 3)
    assert np.isfinite(out).all() and np.allclose(out[::3], src[::3], atol=1e-6)
    assert out.min() >= src[::3].min() - 1e-6 and out.max() <= src[::3].max() + 1e-6
    none = np.asarray(dr.ravel(push_pull(Context(m, 4, 4), rgb, m.Bool(np.zeros(16, bool)))).numpy())
    assert np.isfinite(none).all()
    # Fresnel
    table = MaterialTable((Material(), Material("dielectric", eta=1.5), Material("conductor", cond_eta=(0.2, 0.9, 1.1), cond_k=(3.0, 2.5, 2.2)),
                           Material("plastic", eta=1.5), Material("thindielectric", eta=1.33)))
    mats = K.MaterialArrays(m, table)
    cos = np.linspace(-1, 1, 21)
    for i in range(1, len(table)):
        wr, wt = mats.weights(m.UInt32(np.full(21, i, np.uint32)), m.Float(cos))
        ref = child_weights(table[i], cos)
        assert np.allclose(np.asarray(dr.ravel(wr).numpy()).reshape(21, 3), ref["R"], atol=1e-5), table[i].kind
        if "T" in ref:
            assert np.allclose(np.asarray(dr.ravel(wt).numpy()).reshape(21, 3), ref["T"], atol=1e-5)


def test_normals_of_a_plane_are_exact(warper, mirror):
    cam, tree, prep = mirror
    import drjit as dr

    n = np.asarray(dr.ravel(prep.nodes["D"].normal).numpy()).reshape(H, W, 3)
    floor = tree.material["D"] == 1
    from scipy.ndimage import binary_erosion

    inner = binary_erosion(floor, iterations=4)
    assert np.degrees(np.arccos(np.clip(n[inner] @ np.array([0, 1.0, 0]), -1, 1))).max() < 0.5


# ------------------------------------------------------------------ bad input
def test_bad_inputs_give_typed_errors(warper, mirror):
    from specwarp.client import Warper, warp

    cam, tree, prep = mirror
    with pytest.raises(WarpError, match="camera: expected size 160x90"):
        warper.warp(prep, cam.with_size(80, 45))
    with pytest.raises(WarpError, match="camera"):
        warper.warp(prep, "camera.json")
    with pytest.raises(WarpError, match="method"):
        warper.warp(prep, cam, method="magic")
    with pytest.raises(WarpError, match="solver"):
        warper.warp(prep, cam, solver="newton")
    with pytest.raises(WarpError, match="tree: expected size"):
        Warper(80, 45).prepare(tree)
    bad = mirror_camera(W, H)
    object.__setattr__(bad, "world_to_cam", np.full((4, 4), np.nan))  # a corrupted (non-finite) camera
    with pytest.raises(WarpError, match="finite"):
        warper.warp(prep, bad)
    singular = mirror_camera(W, H)
    object.__setattr__(singular, "world_to_cam", np.diag([1.0, 1.0, 0.0, 1.0]))
    with pytest.raises(WarpError, match="rigid"):
        warper.warp(prep, singular)
    empty = RayTree(camera=cam, nodes={"D": Node(np.zeros((H, W, 3), np.float32), np.zeros((H, W), np.float32), np.zeros((H, W), bool))},
                    material={"D": np.zeros((H, W), np.int32)})
    with pytest.raises(WarpError, match="no valid pixels"):
        warp(empty, cam)


@pytest.mark.parametrize("method", ["ours", "diffuse", "naive", "none"])
def test_extreme_motions_give_finite_images(warper, mirror, method):
    cam, tree, prep = mirror
    cams = [
        mirror_camera(W, H, eye=(0.0, -1.0, 1.0), target=(0.0, -1.0, -3.0)),  # below the mirror (behind the surface)
        mirror_camera(W, H, eye=(0.0, 0.0, -4.0), target=(0.0, 0.0, -8.0)),   # inside the wall, looking away
        rotated(cam, 170.0),                                                   # nothing in common with the old view
        mirror_camera(W, H, eye=(5.0, 6.0, 9.0), target=(0.0, 0.0, 0.0)),      # huge motion: little converges
    ]
    for c in cams:
        res = warper.warp(prep, c, method=method, solver="gd" if method == "ours" else "gn")
        assert res.image.shape == (H, W, 3) and res.image.dtype == np.float32
        assert np.isfinite(res.image).all()
        assert all(np.isfinite(v) for v in res.timings.values())


@pytest.mark.parametrize("method", ["ours", "diffuse", "naive", "none"])
def test_frozen_replay_equals_instrumented(mirror, method):
    """``Warper(frozen=True)`` (dr.freeze recordings replayed per frame) gives the instrumented
    path's image and statistics, pose after pose."""
    from specwarp.client import Warper

    cam, tree, _ = mirror
    a, b = Warper(W, H, frozen=False), Warper(W, H, frozen=True)
    pa, pb = a.prepare(tree), b.prepare(tree)
    for i in range(4):
        c = mirror_camera(W, H, eye=(0.05 + 0.07 * i, 1.5 - 0.02 * i, 4.0))
        for solver in ("gn", "gd") if method == "ours" else ("gn",):
            ra, rb = a.warp(pa, c, method=method, solver=solver), b.warp(pb, c, method=method, solver=solver)
            assert np.abs(ra.image - rb.image).max() < 1e-5
            assert ra.converged == pytest.approx(rb.converged) and ra.iterations == pytest.approx(rb.iterations)
    rec = b.ctx.recordings
    assert all(f.n_recordings <= 2 for f in rec.values()), {k: f.n_recordings for k, f in rec.items()}



def _refraction_point_np(eye, w, n, q, eta):
    """The reference of ``specular_solve.refraction_point`` in float64: bisection of Snell's law in
    the plane of incidence (60 halvings)."""
    H = np.einsum("ij,ij->i", eye - w, n)
    D = np.einsum("ij,ij->i", w - q, n)
    fe = eye - H[:, None] * n
    a = q + D[:, None] * n - fe
    L = np.linalg.norm(a, axis=1)
    lo, hi = np.zeros_like(L), L.copy()
    for _ in range(60):
        s = 0.5 * (lo + hi)
        f = eta * s / np.hypot(s, H) - (L - s) / np.hypot(L - s, D)
        lo, hi = np.where(f < 0, s, lo), np.where(f < 0, hi, s)
    return fe + (0.5 * (lo + hi) / L)[:, None] * a


def test_refraction_point_obeys_snell(backend_name):
    """The T solve's specular start (``specular_solve.refraction_point``) against its float64
    reference and Snell's law: random planes, eyes above, points below, into water and out of glass
    and through a thin dielectric (η 1). Started, as the warp does, from the point where a nearby
    eye (2 % of the distance away: the new view) sees the same point, the default 3 Newton steps
    land within 5e-5 of the distance (all but one of 4000 within 1e-6); from anywhere on the
    plane, 40 steps (the bisection's bracket) land within 1e-6. The eye's ray through it refracts (``kernels.refract``) towards the point."""
    from specwarp import backend
    from specwarp.client.kernels import refract
    from specwarp.client.specular_solve import refraction_point

    m = backend.dr_module()
    rng = np.random.default_rng(3)
    k = 4000
    n = rng.normal(size=(k, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    t1 = np.cross(n, rng.normal(size=(k, 3)))
    t1 /= np.linalg.norm(t1, axis=1, keepdims=True)
    t2 = np.cross(n, t1)
    c = rng.uniform(-2, 2, size=(k, 3))

    def at(a, b, h):  # a point a·t1 + b·t2 at height h over the plane (c, n)
        return c + a[:, None] * t1 + b[:, None] * t2 + h[:, None] * n

    eye = at(rng.uniform(-4, 4, k), rng.uniform(-4, 4, k), rng.uniform(0.5, 6, k))
    q = at(rng.uniform(-3, 3, k), rng.uniform(-3, 3, k), -rng.uniform(0.05, 3, k))
    eta = np.where(rng.uniform(size=k) < 0.5, 1 / 1.33, 1.5)
    eta[::7] = 1.0
    dist = np.linalg.norm(q - eye, axis=1, keepdims=True)
    eye_new = eye + 0.02 * dist * rng.normal(size=(k, 3)) / np.sqrt(3)
    eye_new += np.maximum(0.1 - np.einsum("ij,ij->i", eye_new - c, n), 0)[:, None] * n  # (above the plane)
    ref = _refraction_point_np(eye, c, n, q, eta)
    A = lambda a: m.Array3f(*(m.Float(a[:, j].astype(np.float32)) for j in range(3)))  # noqa: E731
    E = m.Float(eta.astype(np.float32))
    back = lambda x: np.stack([np.asarray(x[j].numpy()) for j in range(3)], 1).astype(np.float64)  # noqa: E731
    far = at(rng.uniform(-5, 5, k), rng.uniform(-5, 5, k), 0 * eta)
    for start, steps in ((_refraction_point_np(eye_new, c, n, q, eta), 3), (far, 40)):
        x, ok = refraction_point(A(eye), A(start), A(n), A(q), E, steps)
        xs = back(x)
        assert np.asarray(ok.numpy()).all()
        tol = 5e-5 if steps == 3 else 1e-6  # (of the distance eye-point: 0.003 deg at most)
        assert (np.linalg.norm(xs - ref, axis=1) / dist[:, 0]).max() < tol, steps
    v = (xs - eye) / np.linalg.norm(xs - eye, axis=1, keepdims=True)
    t, no_tir = refract(A(v), A(n), E)
    to_q = (q - xs) / np.linalg.norm(q - xs, axis=1, keepdims=True)
    assert np.asarray(no_tir.numpy()).all()
    assert np.linalg.norm(back(t) - to_q, axis=1).max() < 1e-4
    # a point above the plane: no such point
    _, bad = refraction_point(A(eye), A(c), A(n), A(2 * c - q), E)
    assert not np.asarray(bad.numpy()).any()
