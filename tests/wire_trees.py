"""Synthetic ray trees for the wire tests (NumPy only, no renderer)."""
from __future__ import annotations

import numpy as np

from specwarp import Camera, Material, MaterialTable, Node, RayTree, wire
from specwarp.wire import depth as dm
from specwarp.materials import CHILDREN
from specwarp.raytree import all_paths, parent_of

MATERIALS = MaterialTable(
    (
        Material(name="diffuse"),
        Material("dielectric", eta=1.33, specular_transmittance=(0.6, 0.9, 0.7), name="water"),
        Material("conductor", name="mirror"),
        Material("conductor", cond_eta=(0.2, 0.9, 1.1), cond_k=(3.9, 2.4, 2.2), name="gold"),
        Material("plastic", eta=1.5, name="coat"),
    )
)


def random_tree(h=9, w=16, depth=1, seed=0, materials=MATERIALS, drop=0.0, rgb_max=1.0, z_max=10.0, inf_frac=0.1,
                leaf_materials=False):
    """A random but valid tree: every node of a full tree of ``depth`` (each non-root node dropped
    with probability ``drop``), random masks consistent with the materials, values in range;
    ``leaf_materials``: leaves carry a material index too (the material their ray hit)."""
    rng = np.random.default_rng(seed)
    cam = Camera.look_at(rng.normal(size=3) * 3 + [0, 1, 5], [0, 0, 0], width=w, height=h, fov_y_deg=float(rng.uniform(20, 90)))
    kinds = [m.kind for m in materials]
    spec = [i for i, m in enumerate(materials) if m.is_specular]
    paths = [p for p in all_paths(depth) if p == "D" or rng.random() >= drop]
    paths = [p for p in paths if all(q in paths for q in _ancestors(p))]
    nodes, material = {}, {}
    for p in paths:
        par = parent_of(p)
        v = rng.random((h, w)) > 0.2
        if par is not None:
            v &= nodes[par].valid
            pm = material[par]
            v &= np.array([p[-1] in CHILDREN[k] for k in kinds])[pm]
        z = rng.uniform(0.0 if par else 1e-4 * z_max, z_max, (h, w)).astype(np.float32)
        z[rng.random((h, w)) < inf_frac] = np.inf
        rgb = (rng.random((h, w, 3)) * rgb_max).astype(np.float32)
        nodes[p] = Node(rgb, z, v)
        has_children = any(c in paths for c in ((p if p != "D" else "") + e for e in "RT"))
        if has_children or p == "D" or leaf_materials:
            choices = spec if (has_children and spec) else list(range(len(materials)))
            material[p] = rng.choice(choices, (h, w)).astype(np.int32)
    # children only where the parent's material has them (re-applied after materials are chosen)
    for p in paths:
        par = parent_of(p)
        if par is not None:
            ok = np.array([p[-1] in CHILDREN[k] for k in kinds])[material[par]] & nodes[par].valid
            nodes[p].valid &= ok
    return RayTree(cam, nodes, material, materials, meta={"scene": "random", "seed": seed})


def _ancestors(p):
    out = []
    while (p := parent_of(p)) is not None:
        out.append(p)
    return out


def smooth_tree(h=90, w=160, seed=0):
    """A depth-1 tree of a camera above a ground plane with a mirror/water patch: smooth depth and
    colour, like a render (for compression and normal-reconstruction checks)."""
    cam = Camera.look_at([0, 2, 6], [0, 0, 0], width=w, height=h, fov_y_deg=50, near=0.1, far=100)
    d = cam.ray_directions()
    t = -cam.eye[1] / np.minimum(d[..., 1], -1e-9)
    hit = d[..., 1] < -1e-3
    p = cam.eye + d * t[..., None]
    zd = np.where(hit, t, np.inf).astype(np.float32)
    check = ((np.floor(p[..., 0]) + np.floor(p[..., 2])) % 2).astype(np.float32)
    rgb = np.stack([0.2 + 0.6 * check, 0.3 + 0.4 * check, 0.5 * np.ones_like(check)], -1).astype(np.float32)
    rgb[~hit] = 0
    water = hit & (np.abs(p[..., 0]) < 1.5) & (np.abs(p[..., 2]) < 1.5)
    mat = np.where(water, 1, 0).astype(np.int32)
    rgb_d = np.where(water[..., None], 0.0, rgb).astype(np.float32)
    r = d.copy()
    r[..., 1] *= -1
    rz = np.full((h, w), np.inf, np.float32)
    rr = np.where(water[..., None], np.array([0.5, 0.7, 1.0], np.float32) * (0.5 + 0.5 * r[..., 1:2]), 0).astype(np.float32)
    tz = np.where(water, 0.5 / np.maximum(-d[..., 1], 1e-3), np.inf).astype(np.float32)
    tt = np.where(water[..., None], rgb * np.array([0.6, 0.9, 0.7], np.float32), 0).astype(np.float32)
    nodes = {"D": Node(rgb_d, zd, hit), "R": Node(rr, rz, water), "T": Node(tt, tz, water)}
    return RayTree(cam, nodes, {"D": mat}, MaterialTable(MATERIALS.materials[:2]), meta={"scene": "smooth"})


def check_roundtrip(t: RayTree, data: bytes, cam_rtol: float = 0.0):
    info = wire.inspect(data)
    u = wire.decode(data)
    s = info.tone_scale
    assert u.paths == t.paths and u.materials == t.materials and u.meta == t.meta
    for p in t.paths:
        a, b = t.nodes[p], u.nodes[p]
        assert np.array_equal(a.valid, b.valid), p
        # colour: ±0.5 LSB of the shared tone map (values above the range clip to 255)
        ref = np.clip(a.rgb, 0, 255 / s)
        assert np.abs(b.rgb - ref).max() * s <= 0.5 + 1e-3, p
        # depth: +inf exactly, finite within the mapping's stated bound
        v = a.valid
        assert np.array_equal(np.isinf(a.z[v]), np.isinf(b.z[v])), p
        fin = v & np.isfinite(a.z)
        pl = next(q for q in info.planes if q.kind == 1 and q.path == p)
        bound = dm.error_bound(pl.encoding, a.z[fin], pl.p0, pl.p1)
        assert np.all(np.abs(b.z[fin].astype(np.float64) - a.z[fin]) <= bound), (p, dm.NAMES[pl.encoding])
        assert np.all(np.isinf(b.z[~v])) and not b.rgb[~v].any()
    for p in t.material:
        assert np.array_equal(u.material[p], t.material[p]), p
    if cam_rtol == 0:
        assert u.camera == t.camera
    else:
        c, d = t.camera, u.camera
        assert (c.width, c.height, c.fov_y_deg, c.near, c.far, c.principal_point) == (d.width, d.height, d.fov_y_deg, d.near, d.far, d.principal_point)
        assert np.abs(c.world_to_cam - d.world_to_cam).max() <= cam_rtol * max(1.0, np.abs(c.world_to_cam).max())
    return u, info


def fuzz_frames():
    """A few small frames covering every compression, mapping, depth 1-3 and camera precision."""
    return [
        wire.encode(random_tree(h=12, w=20, depth=1, seed=1), compress="zstd"),
        wire.encode(random_tree(h=9, w=13, depth=2, seed=2), depth_map="half", compress=None),
        wire.encode(random_tree(h=7, w=11, depth=1, seed=3), depth_map="linear", compress="zlib"),
        wire.encode(random_tree(h=8, w=8, depth=3, seed=4, drop=0.3), depth_map="inverse", compress="lzma", camera_precision=16),
        wire.encode(random_tree(h=9, w=10, depth=2, seed=5, leaf_materials=True), compress="zstd"),  # leaf materials
    ]
