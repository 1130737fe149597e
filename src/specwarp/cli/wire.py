"""``specwarp encode`` / ``decode`` / ``inspect``: ray tree EXR <-> wire frame (``.swt``)."""
from __future__ import annotations

import json
import os
import sys
import time

from specwarp.errors import WireError
from specwarp.atomic import check_writable, write_bytes

MAX_FILE = 4 << 30


def _read(path: str) -> bytes:
    try:
        size = os.path.getsize(path)
    except OSError as e:
        raise WireError(f"{path}: cannot read ({e.strerror})") from None
    if size > MAX_FILE:
        raise WireError(f"{path}: {size} bytes is more than any frame this decoder accepts")
    with open(path, "rb") as f:
        return f.read(MAX_FILE + 1)


def _print_report(args, rep: dict, title: str, extra: dict | None = None) -> None:
    if args.json:
        print(json.dumps({**rep, **(extra or {})}, indent=2))
        return
    from rich.console import Console
    from rich.table import Table

    t = Table(title=title, show_header=False)
    t.add_column("field")
    t.add_column("value", justify="right")
    rows = [
        ("image", f"{rep['width']}x{rep['height']}"),
        ("nodes / depth", f"{rep['nodes']} / {rep['depth']}"),
        ("specular materials / index bits", f"{rep['specular_materials']} / {rep['material_bits']}"),
        ("depth mapping", ", ".join(rep["depth_maps"])),
        ("compression", ", ".join(rep["compression"])),
        ("paper formula P(N·40+D+M)+192 bits", f"{rep['paper_formula_bytes']:,.0f} B"),
        ("uncompressed frame", f"{rep['raw_bytes']:,} B ({rep['raw_vs_paper']:.4f}× formula)"),
        ("frame", f"{rep['frame_bytes']:,} B ({rep['bits_per_pixel']:.2f} bit/px)"),
        ("compression ratio", f"{rep['compression_ratio']:.3f}"),
        ("frame / formula", f"{rep['frame_vs_paper']:.4f}"),
    ]
    for k, v in (extra or {}).items():
        rows.append((k, str(v)))
    for r in rows:
        t.add_row(*r)
    Console(width=None if sys.stdout.isatty() else 132).print(t)


def run_encode(args) -> int:
    from specwarp.raytree import RayTree
    from specwarp.wire import encode, inspect

    out = args.output or os.path.splitext(args.tree)[0] + ".swt"
    check_writable(out, "-o/--output")
    tree = RayTree.load(args.tree)
    t0 = time.perf_counter()
    data = encode(
        tree,
        depth_map=args.depth_map,
        compress=None if args.compress == "none" else args.compress,
        level=args.level,
        camera_precision=args.camera_precision,
    )
    ms = (time.perf_counter() - t0) * 1e3
    write_bytes(out, data, "wire frame")
    _print_report(args, inspect(data).size_report(), f"{args.tree} -> {out}", {"output": out, "encode_ms": round(ms, 2)})
    return 0


def run_decode(args) -> int:
    from specwarp.wire import decode

    out = args.output or os.path.splitext(args.frame)[0] + ".exr"
    check_writable(out, "-o/--output")
    data = _read(args.frame)
    t0 = time.perf_counter()
    tree = decode(data, max_pixels=args.max_pixels)
    ms = (time.perf_counter() - t0) * 1e3
    tree.save(out)
    info = {"output": out, "nodes": tree.paths, "width": tree.shape[1], "height": tree.shape[0], "decode_ms": round(ms, 2)}
    if args.json:
        print(json.dumps(info, indent=2))
    else:
        print(f"{args.frame} -> {out}: {tree.shape[1]}x{tree.shape[0]}, nodes {' '.join(tree.paths)}, decoded in {ms:.1f} ms")
    return 0


def run_inspect(args) -> int:
    from specwarp.wire import decode, inspect

    data = _read(args.frame)
    info = inspect(data, max_pixels=args.max_pixels)
    if args.verify:
        decode(data, max_pixels=args.max_pixels)
    if args.json:
        print(json.dumps({**info.to_dict(), "verified": bool(args.verify)}, indent=2))
        return 0
    _print_report(args, info.size_report(), f"{args.frame} (wire v{info.version}{', verified' if args.verify else ''})")
    from rich.console import Console
    from rich.table import Table

    t = Table(title="planes")
    for c in ("plane", "encoding", "filter", "compression", "raw B", "stored B", "near", "far"):
        t.add_column(c)
    for p in info.planes:
        d = p.to_dict()
        t.add_row(d["plane"], str(d["encoding"]), d["filter"], f"{d['compression']}:{d['level']}", f"{d['raw_bytes']:,}",
                  f"{d['stored_bytes']:,}", f"{d.get('near', ''):.6g}" if "near" in d else "", f"{d.get('far', ''):.6g}" if "far" in d else "")
    Console(width=None if sys.stdout.isatty() else 132).print(t)
    return 0


def register(sub) -> None:
    from specwarp.cli import add_command
    from specwarp.cli import options as opt

    p = add_command(
        sub,
        "encode",
        help="encode a ray tree (.exr) as a wire frame (.swt) and print its size against the paper's formula",
        description=(
            "Encode a ray tree EXR as one wire frame: 8-bit RGB with one linear tone-map scale, 16-bit depth,\n"
            "validity bits, material indices, camera (paper §3.2; layout in docs/wire.md)."
        ),
    )
    p.add_argument("tree", help="ray tree .exr (as written by `specwarp render`)")
    p.add_argument("-o", "--output", help="output frame (default: <tree>.swt)")
    p.add_argument("--depth-map", choices=["log", "linear", "inverse", "half"], default="log",
                   help="16-bit depth mapping (default log, the most accurate normals)")
    p.add_argument("--compress", choices=["zstd", "zlib", "lzma", "none"], default="zstd", help="lossless plane compression (default zstd)")
    p.add_argument("--level", type=opt.integer(-7, 22), default=None, help="compression level (zstd -7..22, default 3; zlib 0..9; lzma 0..9)")
    p.add_argument("--camera-precision", type=opt.integer(16, 64), choices=[64, 32, 16], default=64, help="bits per view-matrix entry (default 64)")
    p.set_defaults(func=run_encode)

    p = add_command(sub, "decode", help="decode a wire frame (.swt) into a ray tree (.exr)")
    p.add_argument("frame", help="wire frame .swt")
    p.add_argument("-o", "--output", help="output ray tree .exr (default: <frame>.exr)")
    p.add_argument("--max-pixels", type=opt.integer(1, opt.MAX_SIDE ** 2), default=None, help="refuse frames larger than this many pixels (default 4096²)")
    p.set_defaults(func=run_decode)

    p = add_command(sub, "inspect", help="print a wire frame's header, planes and sizes (no decoding unless --verify)")
    p.add_argument("frame", help="wire frame .swt")
    p.add_argument("--verify", action="store_true", help="also decode every plane (checksums, codes, tree consistency)")
    p.add_argument("--max-pixels", type=opt.integer(1, opt.MAX_SIDE ** 2), default=None, help="refuse frames larger than this many pixels (default 4096²)")
    p.set_defaults(func=run_inspect)
