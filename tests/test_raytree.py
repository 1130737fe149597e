import json

import numpy as np
import pytest

from specwarp import Camera, Material, MaterialTable, Node, RayTree, RayTreeError
from specwarp.materials import child_weights, fresnel_conductor, fresnel_dielectric
from specwarp.raytree import all_paths, parent_of


def make_tree(h=9, w=16, depth=1, seed=0):
    rng = np.random.default_rng(seed)
    cam = Camera.look_at([0, 1, 5], [0, 0, 0], width=w, height=h, fov_y_deg=45)
    mt = MaterialTable((Material(), Material("dielectric", eta=1.5, name="glass")))
    nodes = {}
    for p in all_paths(depth):
        v = rng.random((h, w)) > 0.2
        par = parent_of(p)
        if par is not None:
            v &= nodes[par].valid
        z = rng.uniform(0.1, 10, (h, w)).astype(np.float32)
        z[rng.random((h, w)) > 0.9] = np.inf
        nodes[p] = Node(rng.random((h, w, 3)).astype(np.float32), z, v)
    material = {p: np.ones((h, w), np.int32) for p in all_paths(depth) if len(p) < depth or p == "D"}
    return RayTree(cam, nodes, material, mt, meta={"scene": "random"})


def test_paths():
    assert all_paths(1) == ["D", "R", "T"]
    assert all_paths(2) == ["D", "R", "RR", "RT", "T", "TR", "TT"]


@pytest.mark.parametrize("depth", [1, 2])
def test_exr_roundtrip_exact(tmp_path, depth):
    t = make_tree(depth=depth)
    f = tmp_path / "t.exr"
    t.save(f)
    u = RayTree.load(f)
    assert u.camera == t.camera and u.paths == t.paths and u.materials == t.materials
    for p in t.paths:
        assert np.array_equal(u.nodes[p].rgb, t.nodes[p].rgb)
        assert np.array_equal(u.nodes[p].z, t.nodes[p].z)
        assert np.array_equal(u.nodes[p].valid, t.nodes[p].valid)
    for p in t.material:
        assert np.array_equal(u.material[p], t.material[p])
    assert u.meta == {"scene": "random"}


def test_truncated_file(tmp_path):
    t = make_tree()
    f = tmp_path / "t.exr"
    t.save(f)
    data = f.read_bytes()
    g = tmp_path / "cut.exr"
    for n in (10, len(data) // 3, len(data) - 20):
        g.write_bytes(data[:n])
        with pytest.raises(RayTreeError):
            RayTree.load(g)


def test_foreign_exr(tmp_path):
    import OpenEXR

    f = tmp_path / "foreign.exr"
    with OpenEXR.File({"compression": OpenEXR.ZIP_COMPRESSION}, {"RGB": np.zeros((4, 4, 3), np.float32)}) as x:
        x.write(str(f))
    with pytest.raises(RayTreeError, match="not a specwarp ray tree"):
        RayTree.load(f)
    (tmp_path / "x.exr").write_bytes(b"hello world")
    with pytest.raises(RayTreeError, match="not an OpenEXR"):
        RayTree.load(tmp_path / "x.exr")


def _rewrite_header(src, dst, mutate):
    import OpenEXR

    with OpenEXR.File(str(src), separate_channels=True) as f:
        hdr = dict(f.header())
        ch = {k: v.pixels for k, v in f.channels().items()}
    meta = json.loads(hdr["specwarp"])
    mutate(meta)
    hdr = {"compression": OpenEXR.ZIP_COMPRESSION, "specwarp": json.dumps(meta)}
    with OpenEXR.File(hdr, ch) as f:
        f.write(str(dst))


@pytest.mark.parametrize(
    "mutate,match",
    [
        (lambda m: m.update(version=99), "version"),
        (lambda m: m["camera"].update(fov_y_deg=float("nan")), "fov_y_deg"),
        (lambda m: m["camera"]["view_matrix"][0].__setitem__(3, float("nan")), "view_matrix"),
        (lambda m: m["camera"].update(width=17), "camera size|shape"),
        (lambda m: m.update(nodes=["D", "R", "T", "TT"]), "missing channels"),
        (lambda m: m.update(materials=[{"kind": "unobtainium"}]), "material kind"),
    ],
)
def test_wrong_header(tmp_path, mutate, match):
    t = make_tree()
    f = tmp_path / "t.exr"
    t.save(f)
    g = tmp_path / "bad.exr"
    _rewrite_header(f, g, mutate)
    with pytest.raises(RayTreeError, match=match):
        RayTree.load(g)


def test_validation_rejects_bad_trees():
    t = make_tree()
    bad = t.copy()
    bad.nodes["R"].valid[:] = True
    bad.nodes["D"].valid[0, 0] = False
    with pytest.raises(RayTreeError, match="parent"):
        bad.validate()
    bad = t.copy()
    bad.nodes["D"].z[bad.nodes["D"].valid] = np.nan
    with pytest.raises(RayTreeError, match="z"):
        bad.validate()
    bad = t.copy()
    bad.material["D"][:] = 7
    with pytest.raises(RayTreeError, match="material D"):
        bad.validate()


def test_fresnel_reference_values():
    # normal incidence: ((n-1)/(n+1))^2
    assert abs(fresnel_dielectric(1.0, 1.5) - 0.04) < 1e-12
    # grazing: 1
    assert abs(fresnel_dielectric(0.0, 1.5) - 1.0) < 1e-12
    # from inside beyond the critical angle: total internal reflection
    assert fresnel_dielectric(-0.2, 1.5) == 1.0
    # conductor with k = 0 equals the dielectric formula
    for c in (0.1, 0.5, 0.9):
        assert abs(fresnel_conductor(c, 1.5, 0.0) - fresnel_dielectric(c, 1.5)) < 1e-9
    w = child_weights(Material("dielectric", eta=1.33), np.array([0.7]))
    assert np.allclose(w["R"] + w["T"], 1.0)
    assert np.allclose(child_weights(Material("conductor"), np.array([0.3]))["R"], 1.0)
