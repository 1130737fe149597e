"""Wire format round trips within the stated quantisation bounds, and typed errors for bad frames."""
from __future__ import annotations

import lzma
import struct
import tracemalloc
import zlib

import numpy as np
import pytest

from specwarp import RayTree, wire
from specwarp.wire import depth as dm
from specwarp.wire import fuzz
from specwarp.wire.format import PLANE as _PLANE
from specwarp.wire.format import PREAMBLE as _PREAMBLE

from wire_trees import MATERIALS, check_roundtrip, random_tree, smooth_tree

OFF_W, OFF_H, OFF_FOV, OFF_CPREC, OFF_NNODES, OFF_TONE, OFF_NMAT, OFF_VM = 16, 20, 24, 64, 66, 68, 72, 80


@pytest.mark.parametrize("depth_map", ["log", "linear", "inverse", "half"])
@pytest.mark.parametrize("compress", ["zstd", None, "zlib", "lzma"])
def test_roundtrip_all_mappings_and_compressions(depth_map, compress):
    t = random_tree(h=23, w=31, depth=2, seed=3)
    check_roundtrip(t, wire.encode(t, depth_map=depth_map, compress=compress))


def test_roundtrip_smooth_and_filters():
    t = smooth_tree(45, 80)
    for predict in (False, True):
        for shuffle in (False, True):
            check_roundtrip(t, wire.encode(t, predict=predict, shuffle=shuffle, rgb_predict=predict))
    # lossless compression of a smooth frame actually compresses
    info = wire.inspect(wire.encode(t))
    assert info.size_report()["compression_ratio"] > 2


@pytest.mark.parametrize("bits,rtol", [(64, 0.0), (32, 2e-7), (16, 2e-3)])
def test_camera_precision(bits, rtol):
    t = random_tree(seed=5)
    check_roundtrip(t, wire.encode(t, camera_precision=bits), cam_rtol=rtol)


def test_tone_scale_maps_percentile_of_composite_to_255():
    t = random_tree(h=40, w=50, seed=1, rgb_max=4.0)
    bound = wire.composite_bound(t)
    s = wire.choose_tone_scale(t)
    top = np.percentile(bound.max(-1)[t.nodes["D"].valid], 99.9)
    assert abs(s * top - 255) < 1e-3 * 255
    # a given composite is used as is; a fixed scale is honoured
    comp = np.full(t.shape + (3,), 2.0, np.float32)
    assert abs(wire.choose_tone_scale(t, composite=comp) - 127.5) < 1e-4
    assert wire.inspect(wire.encode(t, tone_scale=100.0)).tone_scale == 100.0


def test_composite_bound_is_an_upper_bound_of_the_fresnel_composite():
    from specwarp.materials import child_weights

    t = random_tree(h=20, w=20, depth=1, seed=2)
    cos = np.random.default_rng(0).uniform(-1, 1, t.shape)
    comp = t.nodes["D"].rgb.astype(np.float64).copy()
    for i, m in enumerate(t.materials):
        sel = t.material["D"] == i
        wts = child_weights(m, cos)
        for c, wgt in wts.items():
            comp += np.where(sel[..., None], wgt * t.nodes[c].rgb, 0)
    assert np.all(comp <= wire.composite_bound(t) + 1e-6)


def test_size_against_paper_formula():
    t = random_tree(h=90, w=160, depth=1, seed=0)
    data = wire.encode(t, compress=None)
    info = wire.inspect(data)
    rep = info.size_report()
    P, N = 160 * 90, 3
    k = MATERIALS.bits  # 5 materials -> 3 bits
    assert k == 3
    # ours: 40 bits per node + one validity bit per node + k bits for the one internal node (D)
    assert rep["raw_bits_per_pixel"] == pytest.approx(N * 40 + N + k, abs=0.01)
    assert rep["frame_bytes"] == len(data) == rep["raw_bytes"]
    assert rep["paper_formula_bytes"] == wire.paper_formula_bits(P, N, 1, 4) / 8
    assert 1.0 < rep["raw_vs_paper"] < 1.05


def test_empty_and_degenerate_trees():
    t = random_tree(h=1, w=1, depth=1, seed=0)
    check_roundtrip(t, wire.encode(t))
    t = random_tree(h=7, w=3, depth=1, seed=0, inf_frac=1.0)  # only sky
    check_roundtrip(t, wire.encode(t))
    t.nodes["D"].valid[:] = False
    for n in t.nodes.values():
        n.valid[:] = False
    t.validate()
    check_roundtrip(t, wire.encode(t))


def test_depth_range_override_clips_within_bound():
    t = random_tree(h=10, w=10, seed=4, z_max=10)
    data = wire.encode(t, depth_range=(1.0, 5.0))
    info = wire.inspect(data)
    assert all((p.p0, p.p1) == (1.0, 5.0) for p in info.planes if p.kind == 1)
    check_roundtrip(t, data)


def test_encoder_rejects_bad_options():
    t = random_tree()
    for kw in ({"depth_map": "cubic"}, {"compress": "brotli"}, {"level": 99}, {"camera_precision": 8},
               {"tone_scale": float("nan")}, {"compress": "zlib", "level": -1}, {"tone_percentile": 101},
               {"composite": np.zeros((2, 2, 3))}, {"depth_range": (5.0, 1.0)}):
        with pytest.raises(wire.WireError):
            wire.encode(t, **kw)
    with pytest.raises(wire.WireError, match="tree"):
        wire.encode("not a tree")
    t.meta = {"x": float("nan")}
    with pytest.raises(wire.WireError, match="meta"):
        wire.encode(t)


def test_frame_length_for_stream_parsers():
    t = random_tree()
    data = wire.encode(t)
    assert wire.frame_length(data[:10]) is None
    assert wire.frame_length(data + b"next frame") == len(data)
    assert wire.decode(memoryview(bytearray(data))).paths == t.paths
    hdr = wire.inspect(data).header_bytes
    info = wire.inspect(data[:hdr], partial=True)  # header-only peek before the payload arrives
    assert info.frame_bytes == len(data) and info.paths == t.paths
    with pytest.raises(wire.TruncatedFrame):
        wire.inspect(data[:hdr])


# ------------------------------------------------------------------------------ hostile frames
def _patched(data: bytes, fmt: str, off: int, value) -> bytes:
    b = bytearray(data)
    struct.pack_into(fmt, b, off, value)
    return fuzz.fix_checksums(b, fuzz.plane_table(data))


@pytest.fixture(scope="module")
def frame():
    t = random_tree(h=12, w=20, depth=1, seed=7)
    return wire.encode(t)


def test_truncated(frame):
    for n in (0, 3, 15, 16, 40, len(frame) // 2, len(frame) - 1):
        with pytest.raises(wire.TruncatedFrame):
            wire.decode(frame[:n])


def test_magic_version_flags(frame):
    with pytest.raises(wire.BadMagic, match="magic"):
        wire.decode(b"GARB" + frame[4:])
    with pytest.raises(wire.UnsupportedVersion, match="version"):
        wire.decode(frame[:4] + struct.pack("<H", 2) + frame[6:])
    with pytest.raises(wire.UnsupportedVersion, match="flags"):
        wire.decode(frame[:6] + struct.pack("<H", 1) + frame[8:])
    with pytest.raises(wire.WireError, match="data"):
        wire.decode("a string")


def test_checksums(frame):
    b = bytearray(frame)
    b[OFF_FOV] ^= 1
    with pytest.raises(wire.ChecksumMismatch, match="header_crc"):
        wire.decode(bytes(b))
    b = bytearray(frame)
    b[-3] ^= 0x10
    with pytest.raises(wire.ChecksumMismatch, match="plane"):
        wire.decode(bytes(b))


def test_absurd_sizes_fail_before_allocating(frame):
    tracemalloc.start()
    try:
        for off, fmt, v, err in [
            (OFF_W, "<I", 65536, wire.CorruptHeader),  # 65536x12 pixels: allowed size, planes too short
            (OFF_H, "<I", 65536 * 4, wire.CorruptHeader),
            (OFF_W, "<I", 0, wire.CorruptHeader),
            (OFF_W, "<I", 0xFFFFFFFF, wire.CorruptHeader),
            (OFF_NNODES, "<H", 60000, wire.FrameTooLarge),
            (OFF_NMAT, "<H", 0, wire.CorruptHeader),
        ]:
            with pytest.raises(err):
                wire.decode(_patched(frame, fmt, off, v))
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert peak < 4 * len(frame) + (1 << 20)
    with pytest.raises(wire.FrameTooLarge, match="pixels"):
        wire.decode(frame, max_pixels=100)
    with pytest.raises(wire.FrameTooLarge, match="bytes"):
        wire.decode(frame, max_bytes=1000)
    # an 8192x8192 or 65536x65536 header: refused by its size before anything else
    for wh in (8192, 65536):
        with pytest.raises(wire.FrameTooLarge, match="pixels"):
            wire.decode(_patched(_patched(frame, "<I", OFF_W, wh), "<I", OFF_H, wh))
    b = bytearray(frame)
    struct.pack_into("<I", b, 8, 1 << 30)  # header_len
    with pytest.raises(wire.FrameTooLarge, match="header_len"):
        wire.decode(bytes(b))


@pytest.mark.parametrize("value", [float("nan"), float("inf"), -float("inf"), 1e300])
@pytest.mark.parametrize("off", [OFF_FOV, OFF_FOV + 8, OFF_FOV + 16, OFF_FOV + 24, OFF_VM, OFF_VM + 24, OFF_VM + 88])
def test_camera_nan_inf(frame, off, value):
    with pytest.raises(wire.BadCamera, match="camera"):
        wire.decode(_patched(frame, "<d", off, value))


def test_non_rigid_camera(frame):
    with pytest.raises(wire.BadCamera, match="rigid"):
        wire.decode(_patched(frame, "<d", OFF_VM, 2.0))


def test_tone_scale_and_precision_fields(frame):
    with pytest.raises(wire.CorruptHeader, match="tone_scale"):
        wire.decode(_patched(frame, "<f", OFF_TONE, float("nan")))
    with pytest.raises(wire.CorruptHeader, match="camera_precision"):
        wire.decode(_patched(frame, "<B", OFF_CPREC, 33))


def _descriptor(data, i):
    return fuzz.plane_table(data)[i][0]


def test_plane_descriptor_fields(frame):
    d0 = _descriptor(frame, 0)
    for field_off, fmt, v, match in [
        (0, "<B", 9, "kind"),
        (1, "<B", 77, "node"),
        (3, "<B", 3, "filter"),
        (4, "<B", 9, "compression"),
        (6, "<B", 1, "reserved"),
        (24, "<Q", 5, "raw_len"),
        (32, "<Q", 1 << 60, "stored_len"),
    ]:
        with pytest.raises(wire.CorruptHeader, match=match):
            wire.decode(_patched(frame, fmt, d0 + field_off, v))
    d1 = _descriptor(frame, 1)  # D.depth
    for p0, p1 in [(float("nan"), 1.0), (5.0, 1.0), (0.0, 1.0), (1.0, 1e300)]:
        with pytest.raises(wire.CorruptHeader, match="near/far"):
            wire.decode(_patched(_patched(frame, "<d", d1 + 8, p0), "<d", d1 + 16, p1))


def test_missing_material_plane_and_bad_material_table(frame):
    info = wire.inspect(frame)
    i = next(k for k, p in enumerate(info.planes) if p.kind == 3)
    with pytest.raises(wire.CorruptHeader, match="duplicate|material"):
        wire.decode(_patched(frame, "<B", _descriptor(frame, i), 0))  # material plane relabelled as rgb
    # material eta out of range (first material's eta lives after the fixed header, vm and nodes)
    off = OFF_VM + 96 + 2 * len(info.paths) + 2
    with pytest.raises(wire.CorruptHeader, match="material 0"):
        wire.decode(_patched(frame, "<d", off, -1.0))


def test_inconsistent_tree_is_typed():
    t = random_tree(h=12, w=20, depth=1, seed=7)
    data = wire.encode(t, compress=None)
    info = wire.inspect(data)
    pl = next(p for p in info.planes if p.kind == 2 and p.path == "R")
    b = bytearray(data)
    b[pl.offset : pl.offset + pl.stored_len] = b"\xff" * (pl.stored_len - 1) + b"\xf0" * 1  # R valid everywhere
    bad = fuzz.fix_checksums(b, fuzz.plane_table(data))
    with pytest.raises(wire.InconsistentTree, match="valid"):
        wire.decode(bad)
    # material indices beyond the table (3 bits, 5 materials)
    pl = next(p for p in info.planes if p.kind == 3)
    b = bytearray(data)
    b[pl.offset : pl.offset + pl.stored_len] = b"\xff" * pl.stored_len
    with pytest.raises(wire.WireError):
        wire.decode(fuzz.fix_checksums(b, fuzz.plane_table(data)))


def test_half_float_nan_codes_are_rejected():
    t = random_tree(h=6, w=6, seed=1)
    data = wire.encode(t, depth_map="half", compress=None, predict=False, shuffle=False)
    info = wire.inspect(data)
    pl = next(p for p in info.planes if p.kind == 1 and p.path == "D")
    b = bytearray(data)
    struct.pack_into("<H", b, pl.offset, 0x7E00)  # NaN
    with pytest.raises(wire.CorruptPlane, match="NaN"):
        wire.decode(fuzz.fix_checksums(b, fuzz.plane_table(data)))


@pytest.mark.parametrize("kind", ["zstd_nosize", "zstd_size", "zstd_wrong_size", "zlib", "lzma", "garbage"])
def test_decompression_bombs(frame, kind):
    import zstandard

    info = wire.inspect(frame)
    i = 0
    raw_len = info.planes[i].raw_len
    big = b"\0" * (raw_len * 1000)
    payload, comp = {
        "zstd_nosize": (lambda: (zstandard.ZstdCompressor(write_content_size=False).compress(big), 1)),
        "zstd_size": (lambda: (zstandard.ZstdCompressor().compress(big), 1)),
        "zstd_wrong_size": (lambda: (zstandard.ZstdCompressor().compress(b"\0" * (raw_len - 1)), 1)),
        "zlib": (lambda: (zlib.compress(big, 9), 2)),
        "lzma": (lambda: (lzma.compress(big, preset=0), 3)),
        "garbage": (lambda: (b"\x28\xb5\x2f\xfd" + bytes(range(200)), 1)),
    }[kind]()
    b = bytearray(frame)
    b[_descriptor(frame, i) + 4] = comp
    bad = fuzz._set_stored(b, fuzz.plane_table(frame), i, payload)
    tracemalloc.start()
    try:
        with pytest.raises(wire.CorruptPlane):
            wire.decode(bad)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert peak < 8 * raw_len + (1 << 20)


def test_trailing_bytes(frame):
    with pytest.raises(wire.CorruptHeader, match="after the last plane"):
        wire.decode(frame + b"\0")


def test_depth_mapping_normals_on_a_ground_plane():
    """Analytic: a ground plane to the horizon (exact normal +Y, depth range ~200:1). Normals from
    the decoded depth (NumPy reference of docs/conventions.md §4.2) against the exact normal: float depth gives
    ~1e-5°, the default log mapping ~0.01°; linear spends its codes on the far range (~0.8°, over
    ten times log's), half floats have 4.9e-4 relative precision everywhere."""
    from specwarp.client import reference as study

    t = smooth_tree(90, 160)
    D = t.nodes["D"]
    up = np.array([0.0, 1.0, 0.0])
    nf = study.reference_normals(t.camera, D.z, D.valid)
    m = D.valid & np.isfinite(nf).all(-1)
    err = {"float": np.mean(study.angle_deg(nf, up)[m])}
    for mp in ("log", "linear", "inverse", "half"):
        u = wire.decode(wire.encode(t, depth_map=mp))
        err[mp] = np.mean(study.angle_deg(study.reference_normals(t.camera, u.nodes["D"].z, D.valid), up)[m])
    assert err["float"] < 1e-3, err
    assert err["log"] < 0.05 and err["inverse"] < 0.05, err
    assert err["linear"] > 10 * err["log"] and err["half"] > 5 * err["log"], err


def test_docstring_examples_run():
    import doctest

    from specwarp.wire import depth

    assert doctest.testmod(depth).failed == 0
