"""NumPy twin of :mod:`specwarp.client.composite` (stage 7, float64): ``I(p) = rgb(p) + Σ_c w_c·I(c)``
from the leaves up, with the composite weights of the node's material
(:func:`specwarp.materials.child_weights`) at ``cos θ = |dir_in·n|``, negative where the ray
travels inside the medium (docs/conventions.md §3).
"""
from __future__ import annotations

import numpy as np

from ...materials import child_weights
from ...raytree import child_path


def radiance(table, nodes: dict, p: str = "D") -> np.ndarray:
    """The subtree radiance of node ``p``. ``nodes``: {path: dict(rgb, valid, needed, dir_in,
    normal, material, inside)} (H, W[, 3]) arrays, ``material``/``normal`` for internal nodes."""
    nd = nodes[p]
    out = np.where(nd["valid"][..., None], nd["rgb"], 0.0).astype(np.float64)
    kids = [(e, child_path(p, e)) for e in "RT" if child_path(p, e) in nodes]
    if not kids or nd.get("material") is None:
        return out
    cos = np.abs(np.sum(nd["dir_in"] * nd["normal"], -1))
    cos = np.where(nd["inside"], -cos, cos)
    for e, cp in kids:
        w = np.zeros(out.shape)
        for i, mt in enumerate(table):
            sel = nd["valid"] & (nd["material"] == i)
            wts = child_weights(mt, cos[sel])
            if e in wts:
                w[sel] = wts[e]
        out = out + np.where(nodes[cp]["needed"][..., None], w * radiance(table, nodes, cp), 0.0)
    return out
