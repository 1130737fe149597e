"""docs/client.md's "Python API" block, run as written (320×180 pool, a move of 3 % of the scene's
scale to the right), in a subprocess.

Checked against what the block's comments state: the new camera is the old one with the eye moved
exactly ``0.03·scale`` along ``cam.right`` (closed form, 1e-12); the image is (H, W, 3) float32 and
finite; ``res.delta["R"] <= res.delta_parent["R"]`` wherever both are defined (the solver never ends
worse than its starting point, 1e-6°); the module-level ``warp`` equals a fresh ``Warper``'s warp
of the same tree bit for bit; ``Warper(frozen=False)`` is the instrumented path (per-stage timings).
"""
from __future__ import annotations

import os

from doc_blocks import python_block, run_for_result

DOC = os.path.join(os.path.dirname(__file__), os.pardir, os.pardir, "docs", "client.md")
W, H = 320, 180


def api_block() -> str:
    code = python_block(DOC)
    assert "(...)" not in code, "docs/client.md's API block has a placeholder"
    return code


CHECK = r"""
import json as _json, numpy as _np
_plain = Warper(320, 180).warp(Warper(320, 180).prepare(tree), new_cam).image
_d, _dp = res.delta["R"], res.delta_parent["R"]
_ok = _np.isfinite(_d) & _np.isfinite(_dp)
_t = timed.warp(timed.prepare(tree), new_cam)
_out = {"image": [list(res.image.shape), str(res.image.dtype), bool(_np.isfinite(res.image).all())],
        "eye_err": float(_np.abs((new_cam.eye - cam.eye) - 0.03 * scene.scale * cam.right).max()),
        "same_intrinsics": [new_cam.width, new_cam.height, new_cam.fov_y_deg] == [cam.width, cam.height, cam.fov_y_deg],
        "delta_pixels": int(_ok.sum()), "delta_worse": float(_np.max(_d[_ok] - _dp[_ok])),
        "module_warp_equal": bool(_np.array_equal(_plain, img)),
        "flows": sorted(res.flows), "timed_stages": sorted(_t.timings)}
print("RESULT " + _json.dumps(_out))
"""


def test_client_doc_python_api_block_runs():
    out = run_for_result(api_block() + CHECK)
    assert out["image"] == [[H, W, 3], "float32", True]
    assert out["eye_err"] < 1e-12 and out["same_intrinsics"], out
    assert out["delta_pixels"] > 1000 and out["delta_worse"] <= 1e-6, out
    assert out["module_warp_equal"]
    assert {"D", "R", "T"} <= set(out["flows"]), out["flows"]
    # the instrumented path times each stage, not only the frozen replay's "warp"/"download"
    assert len(out["timed_stages"]) > 3 and "total" in out["timed_stages"], out["timed_stages"]
