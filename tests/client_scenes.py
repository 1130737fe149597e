"""The four built-in scenes of the client's ground-truth tests (tests/client/test_scenes.py,
tests/client/test_leaf_flow.py, tests/client/test_decode.py; also benchmarks/psnr_table.py): their tree
depths and the standard move; they score with :func:`specwarp.metrics.psnr` (display values,
docs/conventions.md §9)."""
from __future__ import annotations

import numpy as np

from specwarp import Camera
from specwarp.metrics import psnr  # noqa: F401 (the tests' one PSNR)

SCENES = ["coated-floor", "chrome-sphere", "glass-slab", "pool"]
#: tree depth per scene: glass-slab is a thick free-standing box, so its depth-1 T leaf is the hit on
#: the back face and carries view-dependent radiance (the wall seen through the second interface;
#: docs/conventions.md §3, "the reason for deeper trees"); at depth 2 the TT node reaches the wall.
DEPTH = {"glass-slab": 2}


def moved(cam: Camera, scale: float, frac: float = 0.03, turn_deg: float = 2.0) -> Camera:
    """Move the eye sideways by ``frac·scale`` and turn it by ``turn_deg`` about world +Y."""
    c2w = cam.cam_to_world.copy()
    c2w[:3, 3] += frac * scale * cam.right
    a = np.radians(turn_deg)
    ry = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
    c2w[:3, :3] = ry @ c2w[:3, :3]
    return Camera.from_cam_to_world(c2w, width=cam.width, height=cam.height, fov_y_deg=cam.fov_y_deg)
