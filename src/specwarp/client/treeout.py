"""The warped ray tree: a :class:`~specwarp.client.WarpResult` as a ray tree of the *new* view, in
the renderer's file format (``specwarp warp --tree-out new.exr``), and its per-node comparison with
the renderer's own tree of that view.

Each node holds its own warped colour where the warp found it (``valid``, before hole filling; 0
elsewhere, as the renderer writes invalid pixels), its ray length ``Z`` from the warped positions
(root: from the new eye; child: from its parent's warped hit; ``+inf`` where the warped point is
a direction; where the client does not reconstruct the warped hit — the root's diffuse pixels,
leaves — the old node's hit at the nearest old pixel of its flow), its material index (internal nodes) and ``<node>.delta``, the specular solver's final
Δ in degrees (NaN where not solved). A child is kept valid only where its parent is and the
parent's material has that child, as every ray tree must be.
"""
from __future__ import annotations

import numpy as np

from ..camera import Camera
from ..errors import WarpError
from ..materials import CHILDREN, KINDS, MaterialTable
from ..raytree import Node, RayTree, child_path, parent_of, preorder


def warped_tree(res, camera: Camera, materials: MaterialTable, meta: dict | None = None,
                source: RayTree | None = None) -> RayTree:
    """The ray tree of ``res`` (a warp with ``return_nodes=True`` and, for Δ and leaf depths,
    ``return_flows=True``) at ``camera`` (the warp's target); ``source``: the tree it was warped
    from (a leaf's Z is its old Z read through the flow; without ``source`` such a leaf is invalid
    where its Z is unknown). Raises :class:`WarpError` for a warp without node data
    (``naive``/``none`` keep no nodes)."""
    data = getattr(res, "node_data", None) or {}
    if "D" not in data:
        raise WarpError("tree-out: the warp kept no nodes (methods ours and diffuse do; naive and none warp the composite)")
    h, w = camera.height, camera.width
    kinds = np.array([KINDS.index(m.kind) for m in materials])
    has = {ev: np.array([ev in CHILDREN[k] for k in KINDS]) for ev in "RT"}
    nodes, material, delta = {}, {}, {}
    eye = camera.eye.astype(np.float32)
    for p in preorder(data):
        d = data[p]
        valid = np.asarray(res.nodes[p][1], bool).copy()
        inf = (d["inf"] if d["inf"] is not None else np.zeros((h, w), bool)) & valid
        par = parent_of(p)
        if par is not None:
            pv = nodes[par].valid & ~np.isinf(nodes[par].z)
            pm = material.get(par)
            allowed = has[p[-1]][kinds[pm]] if pm is not None else np.zeros((h, w), bool)
            valid &= pv & allowed
            origin = data[par]["P"]
        else:
            origin = eye[None, None, :]
        z = np.full((h, w), np.nan, np.float32)
        old_z = None
        if source is not None and p in source.nodes and p in getattr(res, "flows", {}):
            # the old node's Z at the nearest old pixel of the node's flow
            fl = res.flows[p]
            sh, sw = source.shape
            ok_f = np.isfinite(fl).all(-1)
            xi = np.clip(np.floor(np.nan_to_num(fl[..., 0])).astype(int), 0, sw - 1)
            yi = np.clip(np.floor(np.nan_to_num(fl[..., 1])).astype(int), 0, sh - 1)
            old_z = np.where(ok_f, source.nodes[p].z[yi, xi], np.nan).astype(np.float32)
            if p == "D":  # the root's old hit, seen from the new eye
                pw = source.camera.unproject(np.nan_to_num(fl[..., 0]), np.nan_to_num(fl[..., 1]), np.nan_to_num(old_z, posinf=0.0))
                old_z = np.where(np.isinf(old_z), np.inf, np.linalg.norm(pw - camera.eye, axis=-1)).astype(np.float32)
        if d["P"] is not None:
            zp = np.linalg.norm(d["P"].astype(np.float64) - origin, axis=-1).astype(np.float32)
            # the client forms the root's warped hit only where it is not diffuse (P = 0 elsewhere)
            have = np.any(d["P"] != 0.0, axis=-1) | inf
            z = np.where(inf, np.inf, np.where(have, zp, np.nan)).astype(np.float32)
        if old_z is not None:
            z = np.where(np.isnan(z), old_z, z)
        ok = valid & (inf | (np.isfinite(z) & (z > 0 if p == "D" else z >= 0)))
        rgb = np.nan_to_num(d["rgb"], nan=0.0, posinf=0.0, neginf=0.0).clip(0.0, None)
        nodes[p] = Node(np.where(ok[..., None], rgb, 0.0).astype(np.float32), np.where(ok, z, np.inf).astype(np.float32), ok)
        if "material" in d:
            material[p] = np.where(ok, d["material"], 0).astype(np.int32)
        if p in getattr(res, "delta", {}):
            delta[p] = np.where(ok, res.delta[p], np.nan).astype(np.float32)
    if "D" not in material:
        material["D"] = np.zeros((h, w), np.int32)
    for p in list(nodes):  # an internal node needs a material (its children are invalid without one)
        if any(child_path(p, e) in nodes for e in "RT") and p not in material:
            material[p] = np.zeros((h, w), np.int32)
    m = {"warped": True, "method": getattr(res, "method", None), "solver": getattr(res, "solver", None), **(meta or {})}
    return RayTree(camera=camera, nodes=nodes, material=material, materials=materials, meta=m, delta=delta)


def node_metrics(gt_tree: RayTree, warped: RayTree | dict, valid: dict | None = None) -> dict:
    """Per node of both trees: PSNR (display sRGB(clip), as every metric here) of the warped node's
    colour against the renderer's tree of the new view, over the pixels valid in both, and the
    coverage (the fraction of the renderer's valid pixels where the warp found the node).

    ``warped``: a tree from :func:`warped_tree`, or ``{path: rgb}`` with ``valid`` ``{path: mask}``.
    Returns ``{path: {"psnr", "coverage", "pixels"}}`` (``psnr`` None where no pixel is shared).
    """
    from ..metrics import psnr

    if isinstance(warped, RayTree):
        cols = {p: n.rgb for p, n in warped.nodes.items()}
        valid = {p: n.valid for p, n in warped.nodes.items()}
    else:
        cols = warped
    out = {}
    for p in gt_tree.paths:
        if p not in cols:
            continue
        g = gt_tree.nodes[p]
        both = g.valid & valid[p]
        n_gt = int(g.valid.sum())
        out[p] = {"psnr": psnr(g.rgb, cols[p], both) if both.any() else None,
                  "coverage": (float(both.sum()) / n_gt) if n_gt else None, "pixels": n_gt}
    return out
