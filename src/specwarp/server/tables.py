"""Dr.Jit copies of a scene's material table, shape -> material map and emitter lists, built once
per :class:`~specwarp.server.scenes.Scene` (kept in ``scene._kernel_tables``) for the renderer's kernels."""
from __future__ import annotations

import numpy as np

from ..materials import KINDS


class Tables:
    """Dr.Jit copies of the material table and the shape -> material map (built once per scene)."""

    def __init__(self, scene) -> None:
        import drjit as dr
        import mitsuba as mi

        mats = scene.materials
        arr = mats.arrays()
        n_ids = (max(scene.shape_materials) + 1) if scene.shape_materials else 1
        smap = np.zeros(n_ids + 1, np.uint32)
        for sid, idx in scene.shape_materials.items():
            smap[sid] = idx
        self.shape_to_mat = mi.UInt32(smap)
        self.kind = mi.UInt32(arr["kind"].astype(np.uint32))
        self.eta = mi.Float(arr["eta"])
        self.perfect = mi.Bool(arr["perfect"].astype(bool))
        self.cond_eta = mi.Color3f(*[mi.Float(arr["cond_eta"][:, i]) for i in range(3)])
        self.cond_k = mi.Color3f(*[mi.Float(arr["cond_k"][:, i]) for i in range(3)])
        sr = np.array([m.specular_reflectance for m in mats], np.float32)
        st = np.array([m.specular_transmittance for m in mats], np.float32)
        self.spec_r = mi.Color3f(*[mi.Float(sr[:, i]) for i in range(3)])
        self.spec_t = mi.Color3f(*[mi.Float(st[:, i]) for i in range(3)])
        emitters = list(scene.mi_scene.emitters())
        self.delta_emitters = [e for e in emitters if mi.has_flag(e.flags(), mi.EmitterFlags.Delta)]
        self.other_emitters = [e for e in emitters if not mi.has_flag(e.flags(), mi.EmitterFlags.Delta)
                               and not (scene.environment_as_ambient and mi.has_flag(e.flags(), mi.EmitterFlags.Infinite))]
        # shadow rays ignore dielectric interfaces: trace them in a scene of the opaque shapes only
        shapes = list(scene.mi_scene.shapes())
        ids = np.asarray(dr.reinterpret_array(mi.UInt32, scene.mi_scene.shapes_dr()).numpy()).reshape(-1) if shapes else []
        see_through = {KINDS.index("dielectric"), KINDS.index("thindielectric")}
        opaque = [sh for sh, sid in zip(shapes, ids) if int(arr["kind"][scene.shape_materials.get(int(sid), 0)]) not in see_through]
        if len(opaque) == len(shapes):
            self.shadow_scene = scene.mi_scene
        else:
            self.shadow_scene = mi.load_dict({"type": "scene", **{f"shape_{i}": sh for i, sh in enumerate(opaque)}})
        amb = scene.ambient
        self.ambient = mi.Color3f(*amb) if amb is not None else None
        self._gi = None

    def gi_integrator(self, max_depth: int):
        import mitsuba as mi

        if self._gi is None or self._gi[0] != max_depth:
            self._gi = (max_depth, mi.load_dict({"type": "path", "max_depth": int(max_depth), "hide_emitters": False}))
        return self._gi[1]


def tables(scene) -> Tables:
    if scene._kernel_tables is None:
        scene._kernel_tables = Tables(scene)
    return scene._kernel_tables
