"""Issue 13's image guard: speed work keeps the warped images "bit-identical or within 0.05 dB of
today's on the six built-ins × both solvers". Each case (built-in scene × motion × solver, 128×72,
depth 1, ``ours``) is scored against the renderer's ground truth of the new view (PSNR on display
values over the specular pixels and the whole image, :func:`specwarp.roundtrip.psnr_pair`) and
compared with the reference in ``tests/data/image_reference.json``: neither PSNR may fall more
than 0.05 dB below it (a gain passes). The reference also keeps each image's SHA-256, reported
when the bits differ. A change that trades quality on purpose rewrites the reference and says so
in its commit:

    PYTHONPATH=src python tests/client/test_image_reference.py --write
"""
from __future__ import annotations

import hashlib
import json
import math
import os
import sys

import numpy as np
import pytest

SCENES = ("pool", "coated-floor", "chrome-sphere", "glass-slab", "glass-sphere", "showcase")
MOTIONS = (("sideways", 0.1), ("sideways-turn", None))  # 10 % sideways; 3 % + 2°
SOLVERS = ("gn", "gd")
W, H = 128, 72
TOL_DB = 0.05
REFERENCE = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "data", "image_reference.json")


def measure(name: str) -> dict:
    """``{"motion/solver": {"spec": dB or None, "whole": dB, "sha256": hex}}`` of one scene."""
    from specwarp.client import Warper
    from specwarp.poses.motions import make
    from specwarp.roundtrip import psnr_pair, render
    from specwarp.server import load_scene

    sc = load_scene(name)
    cam = sc.default_camera(W, H)
    tree = render(sc, cam, depth=1).tree
    wp = Warper(W, H)
    prep = wp.prepare(tree)
    out = {}
    for motion, mag in MOTIONS:
        cam2 = make(motion, cam, mag, scale=sc.scale)[-1]
        new = render(sc, cam2, depth=1)
        spec = new.tree.root_specular_mask()
        for solver in SOLVERS:
            img = np.asarray(wp.warp(prep, cam2, method="ours", solver=solver).image, dtype=np.float32)
            whole, sp = psnr_pair(new.composite, img, spec)
            out[f"{motion}/{solver}"] = dict(spec=None if sp is None else round(float(sp), 4),
                                             whole=round(float(whole), 4),
                                             sha256=hashlib.sha256(np.ascontiguousarray(img).tobytes()).hexdigest())
    return out


@pytest.mark.slow
@pytest.mark.parametrize("name", SCENES)
def test_images_within_0_05_db_of_the_reference(backend_name, name):
    if backend_name != "llvm":
        pytest.skip("the reference was written with the LLVM backend")
    with open(REFERENCE) as f:
        ref = json.load(f)["cases"][name]
    got = measure(name)
    assert set(got) == set(ref)
    for case, r in ref.items():
        g = got[case]
        assert all(v is None or math.isfinite(v) for v in (g["spec"], g["whole"])), (name, case, g)
        why = f"{name} {case}: now {g}, reference {r} (bits {'same' if g['sha256'] == r['sha256'] else 'differ'})"
        assert g["whole"] >= r["whole"] - TOL_DB, why
        assert (g["spec"] is None) == (r["spec"] is None), why
        if r["spec"] is not None:
            assert g["spec"] >= r["spec"] - TOL_DB, why


def _write() -> int:
    from specwarp import backend

    backend.init()
    cases = {name: measure(name) for name in SCENES}
    os.makedirs(os.path.dirname(REFERENCE), exist_ok=True)
    with open(REFERENCE, "w") as f:
        json.dump(dict(size=[W, H], depth=1, method="ours", tolerance_db=TOL_DB, cases=cases), f, indent=1)
        f.write("\n")
    print(f"wrote {REFERENCE}: {sum(len(c) for c in cases.values())} cases")
    return 0


if __name__ == "__main__":
    if sys.argv[1:] != ["--write"]:
        sys.exit("usage: PYTHONPATH=src python tests/client/test_image_reference.py --write")
    sys.exit(_write())
