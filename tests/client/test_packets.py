"""The stages' interleaved hand-offs (specwarp.client.packets): every packed field comes back
bit for bit (full-size packing, lane scatters, packet gathers at other indices), including the
UInt32 bits of a material index shared with a Bool and an Array2f split over two packets."""
from __future__ import annotations

import numpy as np
import pytest

N = 1000


@pytest.fixture(scope="module")
def m(backend_name):
    from specwarp import backend

    return backend.dr_module(backend_name)


def _node(m, rng):
    from specwarp.client.types import NewNode

    def f3():
        return m.Array3f(*(m.Float(rng.standard_normal(N).astype(np.float32)) for _ in range(3)))

    return NewNode(valid=m.Bool(rng.random(N) < 0.7), needed=m.Bool(True), loc=m.Array2f(
        m.Float(rng.random(N).astype(np.float32) * 99), m.Float(rng.random(N).astype(np.float32) * 55)),
        P=f3(), inf=m.Bool(rng.random(N) < 0.2), dir_in=f3(), rgb=f3(), normal=f3(), naive=f3(),
        material=m.UInt32(rng.integers(0, 2 ** 31, N).astype(np.uint32)), inside=m.Bool(rng.random(N) < 0.5))


def _host(a):
    import drjit as dr

    return np.stack([np.asarray(c.numpy()) for c in a], -1) if dr.depth_v(a) > 1 else np.asarray(a.numpy())


NAMES = ("loc", "P", "inf", "dir_in", "rgb", "normal", "naive", "material", "inside")


def test_pack_unpack_gather_bit_identical(m):
    import drjit as dr

    from specwarp.client.packets import gather, pack, unpack

    node = _node(m, np.random.default_rng(1))
    packed = pack(m, N, node)
    assert packed.packets is not None and all(getattr(packed, f) is None for f in NAMES)
    assert len(packed.packets) <= 6  # (nine fields, twenty-two values: six 16-byte packets at most)
    dr.eval(*packed.packets.values())
    back = unpack(m, N, packed)
    idx = m.UInt32(np.random.default_rng(2).integers(0, N, 300).astype(np.uint32))
    for f in NAMES:
        want = _host(getattr(node, f))
        assert np.array_equal(_host(getattr(back, f)).view(np.uint8), want.view(np.uint8)), f
        got = _host(gather(m, packed, f, type(getattr(node, f)), idx))
        assert np.array_equal(got.view(np.uint8), want[_host(idx)].view(np.uint8)), f


def test_dense_root_packets_bit_identical(m):
    """The root's dense layout (``pipeline.ROOT_PACKETS``: vectors split over two packets, the
    flow left unpacked): four packets, every field back bit for bit, full-size and gathered."""
    import drjit as dr

    from specwarp.client.packets import gather, pack, unpack
    from specwarp.client.pipeline import ROOT_PACKETS

    node = _node(m, np.random.default_rng(4))
    packed = pack(m, N, node, dense=ROOT_PACKETS)
    assert len(packed.packets) == 4 and packed.loc is node.loc
    dr.eval(*packed.packets.values())
    back = unpack(m, N, packed)
    idx = m.UInt32(np.random.default_rng(5).integers(0, N, 300).astype(np.uint32))
    for f in ("P", "inf", "dir_in", "rgb", "normal", "naive", "material"):
        want = _host(getattr(node, f))
        assert np.array_equal(_host(getattr(back, f)).view(np.uint8), want.view(np.uint8)), f
        got = _host(gather(m, packed, f, type(getattr(node, f)), idx))
        assert np.array_equal(got.view(np.uint8), want[_host(idx)].view(np.uint8)), f


def test_put_scatters_lanes(m):
    from specwarp.client.packets import put, unpack
    from specwarp.client.types import NewNode

    rng = np.random.default_rng(3)
    lanes = np.sort(rng.choice(N, 400, replace=False)).astype(np.uint32)
    vals = {"rgb": m.Array3f(*(m.Float(rng.standard_normal(400).astype(np.float32)) for _ in range(3))),
            "loc": m.Array2f(m.Float(rng.random(400).astype(np.float32)), m.Float(rng.random(400).astype(np.float32))),
            "iters": m.Float(rng.integers(0, 7, 400).astype(np.float32)), "rigid": m.Float(rng.random(400).astype(np.float32))}
    node = NewNode(valid=m.Bool(False), needed=m.Bool(False), loc=None, P=None, inf=None, dir_in=None, rgb=None)
    back = unpack(m, N, put(m, N, m.UInt32(lanes), vals, node))
    for f, v in vals.items():
        assert np.array_equal(_host(getattr(back, f))[lanes], _host(v)), f


def test_unknown_field_is_an_error(m):
    from specwarp.client.packets import layout

    with pytest.raises(ValueError, match="no slot kind"):
        layout(["rgb", "weight"])
