"""NumPy twin of :mod:`specwarp.client.decode` (stages 1 and 3, paper §3.3, float64): root
positions ``Wd = eye + Z·dir(pixel centre)`` and specular positions ``Ws = W_parent + Z_s·ŝ``,
``ŝ`` the reflected or refracted parent ray (docs/conventions.md §3–4).
"""
from __future__ import annotations

import numpy as np

from ...camera import Camera
from ...materials import KINDS


def root_positions(camera: Camera, z: np.ndarray, valid: np.ndarray):
    """``(P, dir, inf)``, each (H, W, ·): the hit ``eye + z·dir`` (the unit direction where
    ``z = +inf``), the unit ray direction, and where the ray left the scene."""
    d = camera.ray_directions().astype(np.float64)
    inf = valid & np.isinf(z)
    zz = np.where(valid & ~inf, z, 0.0).astype(np.float64)
    P = np.where(inf[..., None], d, camera.eye + zz[..., None] * d)
    return P, d, inf


def reflect(v: np.ndarray, n: np.ndarray) -> np.ndarray:
    return v - 2.0 * np.sum(v * n, -1, keepdims=True) * n


def refract(v: np.ndarray, n: np.ndarray, eta_rel: np.ndarray):
    """GLSL ``refract`` (``n`` facing against ``v``): ``(t, ok)``, ``ok`` False under total internal
    reflection (``t`` 0 there)."""
    c = np.sum(n * v, -1, keepdims=True)
    e = np.asarray(eta_rel, np.float64)[..., None]
    k = 1.0 - e * e * (1.0 - c * c)
    ok = k[..., 0] >= 0.0
    t = e * v - (e * c + np.sqrt(np.maximum(k, 0.0))) * n
    with np.errstate(invalid="ignore", divide="ignore"):
        t = t / np.linalg.norm(t, axis=-1, keepdims=True)
    return np.where(ok[..., None], t, 0.0), ok


def child_direction(table, event: str, v, n, material, inside):
    """The child ray of ``event`` (``R``/``T``) at hits of material index ``material`` (``inside``:
    the parent ray travels in the medium, relative IOR ``η``, else ``1/η``; a thin dielectric
    transmits undeviated): ``(direction, ok, child_inside)``."""
    if event == "R":
        return reflect(v, n), np.ones(v.shape[:-1], bool), inside
    kinds = np.array([KINDS.index(mt.kind) for mt in table])
    etas = np.array([getattr(mt, "eta", 1.0) or 1.0 for mt in table], np.float64)
    kind, eta = kinds[material], etas[material]
    t, ok = refract(v, n, np.where(inside, eta, 1.0 / eta))
    thin = kind == KINDS.index("thindielectric")
    t = np.where(thin[..., None], v, t)
    return t, ok | thin, np.where(kind == KINDS.index("dielectric"), ~inside, inside)


def specular_positions(table, event: str, parent_P, parent_dir, parent_normal, parent_material, parent_inside,
                       parent_valid, parent_inf, z, valid):
    """Stage 3: ``(P, dir, inf, inside, ok)`` of a child node (``P`` its direction where ``z = +inf``)."""
    d, ok, inside = child_direction(table, event, parent_dir, parent_normal, parent_material, parent_inside)
    ok = ok & valid & parent_valid & ~parent_inf
    inf = ok & np.isinf(z)
    zz = np.where(ok & ~inf, z, 0.0)
    return np.where(inf[..., None], d, parent_P + zz[..., None] * d), d, inf, inside, ok
