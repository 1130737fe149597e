"""A warp is a pure function of (tree, camera, options): the same bits whatever the memory it did
not write holds, in fresh or reused warpers, frozen or instrumented.

A specular node's packets (``packets.put``) are ``dr.empty`` outside its compacted lanes
(:class:`~specwarp.client.types.NewNode`: defined only where ``needed``), and Dr.Jit recycles
freed buffers of the same power-of-two size without clearing them: a stage that reads such a pixel
without masking it reads whatever an earlier kernel of the process left there, so the image
depends on what ran before. Here ``drjit.empty`` is replaced, for the warp, by a buffer filled
with a given bit pattern (:func:`_filled`): the images must agree bit for bit.

Scenes: ``glass-sphere`` and ``glass-panes`` at depth 2, 96x54, 3 % sideways, ``gn``. Before the
fix of ``specular_solve.flat_parent`` (a TT solve read its T parent's normal at the right and lower
neighbours without checking that the parent was needed there) the pattern 1e30 changed 87
(glass-sphere) and 98 (glass-panes) of the 5184 pixels against zeros, and the TT iterations (the
allocation cache itself, filled with -1.0 before a warp, changed as many, by up to 7e-4 and
0.073). And the hole-filled node images that ``return_nodes`` gives held NaN at every pixel where
the node is not needed with the pattern NaN (``holes.push_pull_many`` formed ``a·c + (1 − a)·up``
with a hole's own ``c``; on glass-sphere at depth 2, 64x36, 1763 of 2304 pixels of R and T);
the composite reads them only where needed, so the images kept their bits."""
from __future__ import annotations

import gc

import numpy as np
import pytest

W, H = 96, 54
#: the float32 bit patterns the unwritten memory holds
PATTERNS = (0.0, 1e30, 1.0, float("nan"))


def _filled(value: float):
    """A stand-in for ``drjit.empty``: the array filled with ``value``'s float32 bits (a 32-bit
    type; others as ``drjit.empty``)."""
    import drjit as dr

    real = dr.empty
    bits = int(np.float32(value).view(np.uint32))

    def empty(tp, shape=1):
        if dr.type_v(tp) not in (dr.VarType.Float32, dr.VarType.UInt32, dr.VarType.Int32) or dr.depth_v(tp) != 1:
            return real(tp, shape)
        u = dr.uint32_array_t(tp)
        return dr.reinterpret_array(tp, dr.opaque(u, bits, shape))  # (in memory: the kernels do not change)

    return empty


@pytest.fixture(scope="module", params=["glass-sphere", "glass-panes"])
def case(request):
    from specwarp.poses.motions import make
    from specwarp.server import load_scene, render

    scene = load_scene(request.param)
    tree = render(scene, scene.default_camera(W, H), depth=2).tree
    return request.param, tree, make("sideways", scene, 0.03, width=W, height=H)[-1]


def test_warp_bits_do_not_depend_on_unwritten_memory(case, backend_name, monkeypatch):
    """Fresh frozen warpers, one per pattern, a replay of the last one's recording, and
    instrumented warps (``return_nodes``): the same image bits and the same statistics, and the
    same hole-filled nodes."""
    import drjit as dr

    from specwarp.client import Warper

    name, tree, cam = case
    gc.collect()  # (an earlier failure's frames, Dr.Jit arrays among them, freed here, not inside a recording)
    runs = []
    for value in PATTERNS:
        w = Warper(W, H, frozen=True)
        prep = w.prepare(tree)
        with monkeypatch.context() as mp:
            mp.setattr(dr, "empty", _filled(value))
            runs.append((f"frozen, pattern {value}", w.warp(prep, cam, solver="gn")))
    runs.append(("frozen replay", w.warp(prep, cam, solver="gn")))  # (the same warper: its recording)
    wi = Warper(W, H, frozen=False)
    prep_i = wi.prepare(tree)
    inst = []
    for value in (0.0, float("nan")):  # (the hole-filled nodes too: a hole's own value weighs 0)
        with monkeypatch.context() as mp:
            mp.setattr(dr, "empty", _filled(value))
            inst.append(wi.warp(prep_i, cam, solver="gn", return_nodes=True))
        runs.append((f"instrumented, pattern {value}", inst[-1]))
    for p, (rgb, found) in inst[0].nodes.items():
        assert np.isfinite(rgb).all(), p
        assert np.array_equal(rgb, inst[1].nodes[p][0]) and np.array_equal(found, inst[1].nodes[p][1]), p
    ref_tag, ref = runs[0]
    assert np.isfinite(ref.image).all()
    assert ref.iterations.get("TT", 0) > 0  # (the depth-2 refracted nodes are solved)
    for tag, r in runs[1:]:
        diff = np.any(r.image != ref.image, axis=-1)
        assert not diff.any(), f"{name}: {tag} differs from {ref_tag} on {int(diff.sum())} pixels"
        assert r.iterations == ref.iterations and r.converged == ref.converged and r.holes == ref.holes, tag
