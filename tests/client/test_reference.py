"""Each Dr.Jit stage of the client against its NumPy twin (specwarp.client.reference, float64), on
real renders of built-in scenes: positions, normals, the old composite, push–pull, the diffuse
flow and the specular objective. The tolerances are float32-vs-float64 rounding; where a discrete
decision (a tie between two neighbours, a depth test at its threshold) can flip on rounding, a
stated share of the pixels must agree."""
from __future__ import annotations

import numpy as np
import pytest

from specwarp.client.decode import full_node

from client_scenes import DEPTH, moved

W, H = 96, 56  # a multiple of 8: the block-layout normals


def h1(a):
    return np.asarray(a.numpy()).reshape(H, W)


def h3(a):
    return np.stack([np.asarray(a[c].numpy(), np.float64) for c in range(3)], -1).reshape(H, W, 3)


def angle(a, b):
    return np.degrees(np.arccos(np.clip(np.sum(a * b, -1), -1.0, 1.0)))


@pytest.fixture(scope="module")
def scenes(backend_name):
    from specwarp.client import Warper
    from specwarp.server import load_scene, render

    wp = Warper(W, H, frozen=False)
    out = {}
    for name in ("pool", "chrome-sphere", "glass-slab", "showcase"):
        sc = load_scene(name)
        cam = sc.default_camera(W, H)
        tree = render(sc, cam, depth=DEPTH.get(name, 1)).tree
        out[name] = (sc, cam, tree, wp.prepare(tree))
    return wp, out


@pytest.mark.parametrize("name", ["pool", "chrome-sphere", "glass-slab", "showcase"])
def test_positions_match_twin(scenes, name):
    """Stages 1 and 3: root and specular positions within 1e-5 of the scene scale (given the
    Dr.Jit normals of the parent)."""
    from specwarp.client.reference import decode as R
    from specwarp.raytree import parent_of

    wp, sc_ = scenes
    sc, cam, tree, prep = sc_[name]
    tol = 1e-5 * sc.scale
    nd = tree.nodes["D"]
    P, d, inf = R.root_positions(cam, nd.z, nd.valid)
    got = prep.nodes["D"]
    v = h1(got.valid).astype(bool)
    assert v.any() and np.array_equal(h1(got.inf).astype(bool)[v], inf[v])
    assert np.abs(h3(got.P) - P)[v].max() < tol and np.abs(h3(got.dir_in) - d)[v].max() < 1e-6
    for p in prep.paths[1:]:
        # (a leaf's position: in its packets only, read with decode.full_node)
        par, old = prep.nodes[parent_of(p)], full_node(wp.ctx, prep.mats, prep.nodes, p)
        pv = h1(par.valid).astype(bool)
        Pc, dc, infc, inside, ok = R.specular_positions(
            tree.materials, p[-1], h3(par.P), h3(par.dir_in), h3(par.normal), np.where(pv, h1(par.material), 0),
            h1(par.inside).astype(bool), pv, h1(par.inf).astype(bool), tree.nodes[p].z,
            tree.nodes[p].valid & (tree.nodes[p].z > 0))
        v = h1(old.valid).astype(bool)
        assert np.array_equal(v, ok), p
        assert np.array_equal(h1(old.inf).astype(bool)[v], infc[v]), p
        fin = v & ~infc
        assert np.abs(h3(old.P) - Pc)[fin].max(initial=0.0) < 10 * tol, p
        assert np.abs(h3(old.dir_in) - dc)[v].max(initial=0.0) < 1e-5, p


@pytest.mark.parametrize("fit", [(True, False), (False, False), (True, True)], ids=["root", "child", "linear"])
@pytest.mark.parametrize("name,node", [("pool", "D"), ("chrome-sphere", "D"), ("glass-slab", "T"), ("showcase", "D")])
def test_normals_match_twin(scenes, name, node, fit):
    """Stage 2, every estimator (``central``, ``linear``: the root's, a child's, the fit): the
    block-layout normals (every pixel) within 0.1° of the twin's on 99.9 % of the valid pixels
    (float32 cross products of neighbouring positions: 0.03° at most seen here; a neighbour choice
    at a tie can flip on rounding)."""
    from specwarp.client.normals import reconstruct_normals
    from specwarp.client.reference import normals as R

    wp, sc_ = scenes
    nd = sc_[name][3].nodes[node]
    got = h3(reconstruct_normals(wp.ctx, nd, central=fit[0], linear=fit[1]))
    mat = None if nd.material is None else h1(nd.material)
    want = R.normals(h3(nd.P), h1(nd.valid).astype(bool), h1(nd.inf).astype(bool), mat, h3(nd.dir_in),
                     central=fit[0], linear=fit[1])
    v = h1(nd.valid).astype(bool) & ~h1(nd.inf).astype(bool)
    err = angle(got, want)[v]
    assert v.sum() > 100 and np.isfinite(got).all()
    assert np.mean(err < 0.1) > 0.999, (np.mean(err < 0.1), err.max())


@pytest.mark.parametrize("name", ["pool", "glass-slab", "showcase"])
def test_quadric_fit_normals_match_twin(scenes, name):
    """Stage 2's quadric fit (``normals_fit.fit_normals``, on the root's dielectric pixels, from the
    Dr.Jit blurred normals): within 0.1° of the float64 twin's on 99.9 % of those pixels (float32
    normal equations; measured 0.02° at most on the glass spheres of the showcase)."""
    from specwarp.client.kernels import KIND_DIELECTRIC
    from specwarp.client.normals import reconstruct_normals
    from specwarp.client.normals_fit import fit_normals
    from specwarp.client.reference import normals as R

    wp, sc_ = scenes
    tree, prep = sc_[name][2], sc_[name][3]
    nd = prep.nodes["D"]
    n0 = reconstruct_normals(wp.ctx, nd, central=True)
    good = nd.valid & ~nd.inf
    gate = good & (prep.mats.kind_of(nd.material, nd.valid) == KIND_DIELECTRIC)
    got = h3(fit_normals(wp.ctx, nd.P, good, nd.material, n0, gate))
    g = h1(gate).astype(bool)
    want = R.fit_normals(h3(nd.P), h1(good).astype(bool), h1(nd.material), h3(n0), g)
    err = angle(got, want)[g]
    assert g.sum() > 50 and np.isfinite(got).all()
    assert np.mean(err < 0.1) > 0.999, (np.mean(err < 0.1), err.max())


@pytest.mark.parametrize("name", ["pool", "glass-slab", "showcase"])
def test_old_composite_matches_twin(scenes, name):
    """Stage 7 at the old view (Fresnel weights of materials.child_weights): within 1e-5 of the twin."""
    from specwarp.client.reference.composite import radiance
    from specwarp.raytree import parent_of

    wp, sc_ = scenes
    _, _, tree, prep = sc_[name]
    nodes = {}
    for p in prep.paths:
        nd = full_node(wp.ctx, prep.mats, prep.nodes, p)
        valid = h1(nd.valid).astype(bool)
        if p == "D":
            needed = np.ones((H, W), bool)
        else:
            par = nodes[parent_of(p)]
            ok_kids = {e: np.array([e in __import__("specwarp.materials", fromlist=["CHILDREN"]).CHILDREN[m.kind]
                                    for m in tree.materials]) for e in "RT"}
            needed = par["valid"] & ok_kids[p[-1]][np.where(par["valid"], par["material"], 0)]
        nodes[p] = dict(rgb=h3(nd.rgb), valid=valid, needed=needed, dir_in=h3(nd.dir_in),
                        normal=None if nd.normal is None else h3(nd.normal),
                        material=None if nd.material is None else h1(nd.material), inside=h1(nd.inside).astype(bool))
    want = radiance(tree.materials, nodes)
    got = h3(prep.old_composite)
    assert np.abs(got - want).max() < 1e-5 * max(1.0, np.abs(want).max())


@pytest.mark.parametrize("size,frac", [((37, 23), None), ((64, 32), None), ((37, 23), "weights"), ((64, 36), "weights"),
                                        ((64, 36), None)])
def test_push_pull_matches_twin(backend_name, size, frac):
    """Stage 6: push–pull of a random image with 60 % holes (or fractional weights) within 1e-5
    (odd widths: a gather per pixel; even widths: a block row's pixel pair as one packet load, an
    odd height's last block row half outside)."""
    import drjit as dr

    from specwarp import backend
    from specwarp.client.context import Context
    from specwarp.client.holes import push_pull
    from specwarp.client.reference.holes import push_pull as push_pull_ref

    m = backend.dr_module()
    w_, h_ = size
    rng = np.random.default_rng(5)
    rgb = rng.random((h_, w_, 3))
    mask = rng.random((h_, w_)) < 0.4 if frac is None else np.clip(rng.random((h_, w_)) * 1.5 - 0.25, 0, 1)
    valid = m.Bool(mask.reshape(-1)) if frac is None else m.Float(mask.reshape(-1).astype(np.float32))
    got = push_pull(Context(m, w_, h_), dr.unravel(m.Array3f, m.Float(rgb.astype(np.float32).reshape(-1))), valid)
    got = np.asarray(dr.ravel(got).numpy()).reshape(h_, w_, 3)
    assert np.abs(got - push_pull_ref(rgb.astype(np.float32).astype(np.float64), mask)).max() < 1e-5


@pytest.mark.parametrize("name", ["pool", "chrome-sphere", "showcase"])
def test_diffuse_flow_matches_twin(scenes, name):
    """Stage 4 after a 3 % sideways move and a 2° turn: the same valid pixels on 99 %, and where both
    are valid the locations within 0.01 px on 99 % (a splat's depth test or a discontinuity test at
    its threshold can pick another source on rounding)."""
    from specwarp.client.diffuse_flow import diffuse_flow
    from specwarp.client.kernels import CamParams
    from specwarp.client.reference.diffuse_flow import diffuse_flow as diffuse_flow_ref

    wp, sc_ = scenes
    sc, cam, tree, prep = sc_[name]
    cam2 = moved(cam, sc.scale)
    root = prep.nodes["D"]
    loc, valid = diffuse_flow(wp.ctx, CamParams.upload(wp.m, cam2), root)
    got_v = h1(valid).astype(bool)
    got = np.stack([h1(loc.x), h1(loc.y)], -1)
    want, want_v = diffuse_flow_ref(cam2, h3(root.P), h1(root.z), h1(root.inf).astype(bool), h1(root.valid).astype(bool))
    assert np.mean(got_v == want_v) > 0.99 and got_v.mean() > 0.5
    both = got_v & want_v
    assert np.mean(np.linalg.norm(got - want, axis=-1)[both] < 0.01) > 0.99


@pytest.mark.parametrize("name,solver", [("chrome-sphere", "gn"), ("chrome-sphere", "gd"), ("pool", "gn"),
                                         ("glass-slab", "gn"), ("glass-slab", "gd")])
def test_specular_solutions_meet_eps_in_twin(scenes, name, solver):
    """Stage 5: where a child's solve converged (Δ < ε = 1°), the twin's Δ at the same location,
    from the same warped parent, is below ε + 0.02° on 99.5 % of those pixels."""
    from specwarp.client.kernels import CamParams
    from specwarp.client.pipeline import StageInputs, run
    from specwarp.client.reference.specular_flow import delta_deg, new_direction
    from specwarp.raytree import parent_of

    wp, sc_ = scenes
    sc, cam, tree, prep = sc_[name]
    inp = StageInputs(cam_new=CamParams.upload(wp.m, moved(cam, sc.scale)), cam_old=prep.cam, nodes=prep.nodes,
                      mats=prep.mats.as_dict(), old_composite_k=prep.old_composite_k, leaf_specular=prep.leaf_specular)
    _, nodes_new, _ = run(wp.ctx, wp.options, wp.stages, inp, "ours", solver)
    checked = 0
    for p in prep.paths[1:]:
        par, nw, old = nodes_new[parent_of(p)], nodes_new[p], full_node(wp.ctx, prep.mats, prep.nodes, p)
        conv = h1(nw.found()).astype(bool) & h1(nw.needed).astype(bool)
        leaf = prep.leaf_specular.get(p)
        if leaf is not None:  # those pixels are read through the parent's flow, not solved
            continue
        if conv.sum() < 20:
            continue
        pv = h1(par.valid).astype(bool)
        omega, ok = new_direction(tree.materials, p[-1], h3(par.P), h3(par.normal), h3(par.dir_in),
                                  np.where(pv, h1(par.material), 0), h1(par.inside).astype(bool))
        loc = np.stack([h1(nw.loc.x), h1(nw.loc.y)], -1)
        e, _ = delta_deg(h1(old.key), h3(old.P), h3(par.P), omega, loc)
        assert np.mean(e[conv & ok] < wp.eps_deg + 0.02) > 0.995, (p, np.mean(e[conv & ok] < wp.eps_deg + 0.02))
        checked += 1
    assert checked >= 1
