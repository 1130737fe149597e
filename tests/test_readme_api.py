"""The README's "Python API" block, run as written (only the image size made small: 640×360 -> 64×36).

The block renders pool, sends the tree through the wire, warps it to a pose 3 % of the scene's scale
to the right and scores it against the server's render of that pose. Checked: the shapes, finite
values, the metric keys, and that the warp is closer to the new view's ground truth than the old
view's image is (ours must beat showing the stale frame).
"""
from __future__ import annotations

import os

import numpy as np

from doc_blocks import python_block, run_for_result

README = os.path.join(os.path.dirname(__file__), os.pardir, "README.md")
W, H = 64, 36


def api_block() -> str:
    code = python_block(README)
    assert "..." not in code, "the README's API block has a placeholder"
    assert code.count("640, 360") == 3, "the README's API block changed its image size; update this test"
    return code.replace("640, 360", f"{W}, {H}")


CHECK = r"""
import json as _json, numpy as _np
from specwarp import metrics as _m
_old = render(scene, cam).composite
_out = {"image": [list(res.image.shape), str(res.image.dtype), bool(_np.isfinite(res.image).all())],
        "mean": [list(mean.shape), bool(_np.isfinite(mean).all())],
        "gt": list(gt.composite.shape), "decoded_paths": list(tree.paths),
        "frame_bytes": len(frame), "converged": res.converged, "timings": sorted(res.timings),
        "metrics": _m.all_metrics(gt.composite, res.image, gt.tree.root_specular_mask()),
        "stale": _m.all_metrics(gt.composite, _old, gt.tree.root_specular_mask()),
        "moved_frac": float(_np.abs(new.world_to_cam - cam.world_to_cam).max() / scene.scale)}
print("RESULT " + _json.dumps(_out))
"""


def test_readme_python_api_block_runs():
    out = run_for_result(api_block() + CHECK)
    assert out["image"] == [[H, W, 3], "float32", True]
    assert out["mean"] == [[H, W, 3], True]
    assert out["gt"] == [H, W, 3]
    assert {"D", "R", "T"} <= set(out["decoded_paths"]) and out["frame_bytes"] > 0
    assert out["timings"] and "total" in out["timings"]
    assert set(out["converged"]) >= {"D"} and all(0.0 <= v <= 1.0 for v in out["converged"].values())
    assert abs(out["moved_frac"] - 0.03) < 1e-9  # the pose change is the one the README states
    m = out["metrics"]
    assert set(m) == {"psnr", "ssim", "flip", "psnr_spec", "ssim_spec", "flip_spec", "spec_fraction"}, m
    assert all(np.isfinite(v) for v in m.values()), m
    assert 0.0 < m["spec_fraction"] < 1.0 and 0.0 <= m["flip"] <= 1.0 and -1.0 <= m["ssim"] <= 1.0
    # the warp is nearer the new view than the old frame shown unchanged (whole image and specular)
    print({k: (m[k], out["stale"][k]) for k in ("psnr", "psnr_spec")})
    assert m["psnr"] > out["stale"]["psnr"], (m, out["stale"])
    assert m["psnr_spec"] > out["stale"]["psnr_spec"], (m, out["stale"])
