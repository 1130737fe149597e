"""Property-based round trips (hypothesis) and a fuzz test of the decoder: zero crashes, every
failure a typed WireError, every accepted frame a valid tree. More cases: benchmarks/fuzz_wire.py."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from specwarp import Material, MaterialTable, wire
from specwarp.wire import fuzz

from wire_trees import MATERIALS, check_roundtrip, fuzz_frames, random_tree


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    h=st.integers(1, 24),
    w=st.integers(1, 24),
    depth=st.integers(1, 3),
    drop=st.sampled_from([0.0, 0.3, 0.6]),
    seed=st.integers(0, 2**31),
    n_mat=st.integers(1, 5),
    depth_map=st.sampled_from(["log", "linear", "inverse", "half"]),
    compress=st.sampled_from(["zstd", None, "zlib", "lzma"]),
    rgb_max=st.sampled_from([1e-3, 1.0, 50.0]),
    z_max=st.sampled_from([1e-3, 10.0, 3e4]),
    inf_frac=st.sampled_from([0.0, 0.1, 1.0]),
    cam_bits=st.sampled_from([64, 32]),
    leaf_mat=st.booleans(),
)
def test_property_roundtrip(h, w, depth, drop, seed, n_mat, depth_map, compress, rgb_max, z_max, inf_frac, cam_bits, leaf_mat):
    mats = MaterialTable(MATERIALS.materials[:n_mat])
    t = random_tree(h=h, w=w, depth=depth, seed=seed, materials=mats, drop=drop, rgb_max=rgb_max, z_max=z_max, inf_frac=inf_frac,
                    leaf_materials=leaf_mat)
    assert not leaf_mat or all(p in t.material for p in t.paths)
    check_roundtrip(t, wire.encode(t, depth_map=depth_map, compress=compress, camera_precision=cam_bits),
                    cam_rtol=0.0 if cam_bits == 64 else 2e-7)


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_fuzz_decoder():
    stats, crashes, worst, _ = fuzz.run(fuzz_frames(), 3000, seed=0)
    assert not crashes, crashes[:5]
    assert sum(stats.values()) == 3000
    # the mutations reach every layer of the decoder
    for name in ("TruncatedFrame", "BadMagic", "ChecksumMismatch", "CorruptHeader", "CorruptPlane", "InconsistentTree", "BadCamera"):
        assert stats[name] > 0, (name, stats)
