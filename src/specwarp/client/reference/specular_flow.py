"""NumPy twin of :mod:`specwarp.client.specular_flow`'s objective (stage 5, paper §3.4, float64):
the new specular direction ``ω`` at a warped parent, and the angular error
``Δ(p) = ∠(ω, Ws(p) − w)`` of an old-image location ``p``, ``Ws`` read bilinearly without crossing
discontinuities (:class:`~specwarp.client.reference.taps.Taps`, ``tau = 0.15``). A converged
solution of the Dr.Jit solvers has ``Δ < ε`` here too.
"""
from __future__ import annotations

import numpy as np

from .decode import child_direction
from .taps import Taps

TAU_SPECULAR = 0.15


def new_direction(table, event: str, w, n, v, material, inside):
    """``(ω, ok)``: the child ray of the warped parent (``w`` hit, ``n`` normal, ``v`` incoming ray)."""
    omega, ok, _ = child_direction(table, event, v, n, material, inside)
    return omega, ok


def delta_deg(old_key: np.ndarray, old_P: np.ndarray, w, omega, p):
    """``(Δ degrees, ok)`` at old-image locations ``p`` (..., 2); ``old_P`` (H, W, 3) the child's
    hits (its directions where its key is +inf)."""
    taps = Taps(old_key, p[..., 0], p[..., 1], TAU_SPECULAR)
    q = taps.lerp(old_P)
    u = np.where(np.isinf(taps.z_best)[..., None], q, q - w)
    ln = np.linalg.norm(u, axis=-1, keepdims=True)
    ok = taps.valid & (ln[..., 0] > 0)
    d = u / np.where(ln > 0, ln, 1.0)
    e = np.degrees(2.0 * np.arcsin(np.minimum(np.linalg.norm(d - omega, axis=-1) * 0.5, 1.0)))
    return np.where(ok, e, np.inf), ok
