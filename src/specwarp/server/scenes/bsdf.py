"""The material table of a Mitsuba scene: each BSDF classified into a
:class:`~specwarp.materials.Material` (docs/conventions.md §3 table)."""
from __future__ import annotations

import warnings
from typing import Callable

import numpy as np

from ...materials import DIFFUSE, Material, MaterialTable


_DIFFUSE_CLASSES = {"SmoothDiffuse", "TwoSidedBRDF"}


def _color(params, key: str, default=1.0) -> tuple[float, float, float]:
    if key in params.keys():
        a = np.asarray(params[key], dtype=np.float64).reshape(-1)
        if a.size == 1:
            a = np.repeat(a, 3)
        return (float(a[0]), float(a[1]), float(a[2]))
    return (float(default),) * 3


def _scalar(v) -> float:
    return float(np.asarray(v, dtype=np.float64).reshape(-1)[0])


def material_of_bsdf(bsdf, warn: Callable[[str], None] | None = None) -> Material:
    """Classify a Mitsuba BSDF into a :class:`~specwarp.materials.Material` (docs/conventions.md §3 table) by its
    class and the parameters ``mi.traverse`` exposes. Unsupported BSDFs become ``diffuse`` (shaded by
    their diffuse reflectance) and are reported through ``warn``."""
    import mitsuba as mi

    if bsdf is None:
        return DIFFUSE
    cname = bsdf.class_name()
    p = mi.traverse(bsdf)
    keys = set(p.keys())
    name = bsdf.id() or cname

    def textured(prefix: str) -> bool:
        return any(k.startswith(prefix + ".") for k in keys) and f"{prefix}.value" not in keys

    for pref in ("specular_reflectance", "specular_transmittance"):
        if textured(pref) and warn:
            warn(f"BSDF {name!r}: textured {pref} is not supported; using 1")
    sr = _color(p, "specular_reflectance.value")
    st = _color(p, "specular_transmittance.value")
    if cname == "SmoothConductor":
        eta = np.asarray(p["eta.value"], dtype=np.float64).reshape(-1) if "eta.value" in keys else np.zeros(1)
        k = np.asarray(p["k.value"], dtype=np.float64).reshape(-1) if "k.value" in keys else np.ones(1)
        if np.all(eta == 0.0):  # Mitsuba's material="none": a perfect mirror
            return Material("conductor", specular_reflectance=sr, name=name)
        eta3 = np.resize(eta, 3)
        k3 = np.resize(k, 3)
        return Material("conductor", cond_eta=tuple(eta3), cond_k=tuple(k3), specular_reflectance=sr, name=name)
    if cname in ("SmoothDielectric", "ThinDielectric"):
        kind = "dielectric" if cname == "SmoothDielectric" else "thindielectric"
        return Material(kind, eta=_scalar(p["eta"]), specular_reflectance=sr, specular_transmittance=st, name=name)
    if cname == "SmoothPlastic":
        return Material("plastic", eta=_scalar(p["eta"]), specular_reflectance=sr, name=name)
    if cname not in _DIFFUSE_CLASSES and warn:
        warn(f"BSDF {name!r} ({cname}) is not one of diffuse/conductor/dielectric/thindielectric/plastic; shading it as diffuse")
    return Material("diffuse", name=name)


def build_material_table(mi_scene) -> tuple[MaterialTable, dict[int, int]]:
    """(table, {shape registry id: material index}) for every shape of ``mi_scene``; warns once
    (``UserWarning``) listing the BSDFs shaded as diffuse."""
    import drjit as dr
    import mitsuba as mi

    table = MaterialTable()
    notes: list[str] = []
    shapes = list(mi_scene.shapes())
    ids = np.asarray(dr.reinterpret_array(mi.UInt32, mi_scene.shapes_dr()).numpy()).reshape(-1) if shapes else np.zeros(0, np.uint32)
    mapping: dict[int, int] = {}
    seen_bsdfs: dict[int, int] = {}
    for sh, sid in zip(shapes, ids):
        b = sh.bsdf()
        key = id(b)
        if key in seen_bsdfs:
            mapping[int(sid)] = seen_bsdfs[key]
            continue
        m = material_of_bsdf(b, notes.append)
        if m.kind == "diffuse":  # every diffuse surface shares entry 0 (keeps the table small)
            idx = 0
        elif len(table) >= 256:
            notes.append(f"more than 255 specular materials; {m.name!r} shaded as diffuse")
            idx = 0
        else:
            table, idx = table.add(m)
        seen_bsdfs[key] = idx
        mapping[int(sid)] = idx
    if notes:
        warnings.warn("specwarp scene: " + "; ".join(sorted(set(notes))), UserWarning, stacklevel=3)
    return table, mapping
