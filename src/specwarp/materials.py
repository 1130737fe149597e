"""The material table sent with every ray tree, and the Fresnel weights of the composite (docs/conventions.md §3).

The composite is ``I = D + w_R·R + w_T·T`` (recursively for deeper nodes); node radiance carries the
view-independent filter colours but not the Fresnel term. The weights depend on the material of the
parent surface:

============== ============ ========== ==================================================
kind           D            children   weights
============== ============ ========== ==================================================
diffuse        shaded       none       --
conductor      0            R          w_R = conductor Fresnel (complex IOR eta + i k per
                                       channel); 1 for a perfect mirror (``eta`` is None)
dielectric     0            R, T       w_R = F(cos θ, η), w_T = 1 − F
thindielectric 0            R, T       w_R = R' = F + (1−F)²F/(1−F²), w_T = 1 − R'
                                       (T continues undeviated)
plastic        diffuse base R          w_R = F(cos θ, η)
============== ============ ========== ==================================================

``eta`` of a dielectric is interior / exterior IOR. ``cos θ`` is the cosine between the unit
direction *towards the viewer* and the surface normal; a negative value means the viewer is on the
interior side (the ray leaves the medium), in which case the relative IOR is 1/η.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from .errors import RayTreeError

KINDS = ("diffuse", "conductor", "dielectric", "thindielectric", "plastic")
#: which children each kind spawns
CHILDREN = {
    "diffuse": (),
    "conductor": ("R",),
    "dielectric": ("R", "T"),
    "thindielectric": ("R", "T"),
    "plastic": ("R",),
}


def _vec3(name: str, v: Any) -> tuple[float, float, float]:
    try:
        a = np.asarray(v, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        raise RayTreeError(f"material {name}: expected 3 numbers, got {v!r}") from None
    if a.size == 1:
        a = np.repeat(a, 3)
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise RayTreeError(f"material {name}: expected 3 finite numbers, got {v!r}")
    return (float(a[0]), float(a[1]), float(a[2]))


@dataclass(frozen=True)
class Material:
    """One entry of the material table.

    Args:
        kind: one of :data:`KINDS`.
        eta: interior/exterior IOR (dielectric, thindielectric, plastic); 1 otherwise.
        cond_eta, cond_k: complex IOR per RGB channel of a conductor; both None for a perfect mirror.
        specular_reflectance, specular_transmittance: filter colours already multiplied into the
            R / T radiance by the server (informational for the client).
        name: a label (the Mitsuba BSDF id), for reports.
    """

    kind: str = "diffuse"
    eta: float = 1.0
    cond_eta: tuple[float, float, float] | None = None
    cond_k: tuple[float, float, float] | None = None
    specular_reflectance: tuple[float, float, float] = (1.0, 1.0, 1.0)
    specular_transmittance: tuple[float, float, float] = (1.0, 1.0, 1.0)
    name: str = ""

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise RayTreeError(f"material kind: expected one of {', '.join(KINDS)}, got {self.kind!r}")
        try:
            eta = float(self.eta)
        except (TypeError, ValueError):
            raise RayTreeError(f"material eta: expected a number, got {self.eta!r}") from None
        if not np.isfinite(eta) or eta <= 0:
            raise RayTreeError(f"material eta: expected a finite positive number, got {self.eta!r}")
        object.__setattr__(self, "eta", eta)
        if (self.cond_eta is None) != (self.cond_k is None):
            raise RayTreeError("material cond_eta/cond_k: give both (a real conductor) or neither (a perfect mirror)")
        if self.cond_eta is not None:
            object.__setattr__(self, "cond_eta", _vec3("cond_eta", self.cond_eta))
            object.__setattr__(self, "cond_k", _vec3("cond_k", self.cond_k))
        object.__setattr__(self, "specular_reflectance", _vec3("specular_reflectance", self.specular_reflectance))
        object.__setattr__(self, "specular_transmittance", _vec3("specular_transmittance", self.specular_transmittance))
        object.__setattr__(self, "name", str(self.name))

    @property
    def children(self) -> tuple[str, ...]:
        return CHILDREN[self.kind]

    @property
    def is_specular(self) -> bool:
        return bool(CHILDREN[self.kind])

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: Any) -> "Material":
        if not isinstance(d, dict):
            raise RayTreeError(f"material: expected an object, got {type(d).__name__}")
        known = {f for f in cls.__dataclass_fields__}
        extra = set(d) - known
        if extra:
            raise RayTreeError(f"material: unknown fields {sorted(extra)}")
        return cls(**d)


DIFFUSE = Material("diffuse", name="diffuse")


@dataclass(frozen=True)
class MaterialTable:
    """The per-frame material table. Entry 0 is always the plain diffuse material."""

    materials: tuple[Material, ...] = field(default_factory=lambda: (DIFFUSE,))

    def __post_init__(self) -> None:
        mats = tuple(self.materials)
        if not mats:
            mats = (DIFFUSE,)
        if not all(isinstance(m, Material) for m in mats):
            raise RayTreeError("material table: expected Material entries")
        if mats[0].kind != "diffuse":
            raise RayTreeError(f"material table: entry 0 must be diffuse, got {mats[0].kind!r}")
        if len(mats) > 256:
            raise RayTreeError(f"material table: at most 256 materials, got {len(mats)}")
        object.__setattr__(self, "materials", mats)

    def __len__(self) -> int:
        return len(self.materials)

    def __getitem__(self, i: int) -> Material:
        return self.materials[i]

    def __iter__(self):
        return iter(self.materials)

    def add(self, m: Material) -> tuple["MaterialTable", int]:
        """Return (table with ``m``, its index); reuses an equal entry."""
        for i, e in enumerate(self.materials):
            if e == m:
                return self, i
        return MaterialTable(self.materials + (m,)), len(self.materials)

    @property
    def bits(self) -> int:
        """Bits per pixel needed for an index into this table."""
        return max(0, int(np.ceil(np.log2(len(self.materials))))) if len(self.materials) > 1 else 0

    def to_list(self) -> list[dict]:
        return [m.to_dict() for m in self.materials]

    @classmethod
    def from_list(cls, items: Any) -> "MaterialTable":
        if not isinstance(items, list):
            raise RayTreeError(f"material table: expected a list, got {type(items).__name__}")
        return cls(tuple(Material.from_dict(d) for d in items))

    # Arrays for kernels: kind code, eta, conductor eta/k (perfect mirror: k = -1 marker)
    def arrays(self) -> dict[str, np.ndarray]:
        """Per-material arrays (float32) for kernels: ``kind`` (index into KINDS), ``eta``,
        ``cond_eta`` (M, 3), ``cond_k`` (M, 3), ``perfect`` (1 for a perfect mirror)."""
        n = len(self.materials)
        out = {
            "kind": np.array([KINDS.index(m.kind) for m in self.materials], np.int32),
            "eta": np.array([m.eta for m in self.materials], np.float32),
            "cond_eta": np.ones((n, 3), np.float32),
            "cond_k": np.zeros((n, 3), np.float32),
            "perfect": np.zeros(n, np.int32),
        }
        for i, m in enumerate(self.materials):
            if m.kind == "conductor":
                if m.cond_eta is None:
                    out["perfect"][i] = 1
                else:
                    out["cond_eta"][i] = m.cond_eta
                    out["cond_k"][i] = m.cond_k
        return out


# ---------------------------------------------------------------------------------- Fresnel: NumPy reference
def fresnel_dielectric(cos_theta_i, eta):
    """Unpolarised Fresnel reflectance of a dielectric interface (as ``mi.fresnel``).

    Args:
        cos_theta_i: (...) cosine of the incident direction (towards the viewer) with the normal;
            negative = viewer on the interior side.
        eta: interior / exterior IOR.

    Returns:
        (...) reflectance F in [0, 1] (1 under total internal reflection).
    """
    c = np.asarray(cos_theta_i, dtype=np.float64)
    eta = np.asarray(eta, dtype=np.float64)
    outside = c >= 0
    eta_it = np.where(outside, eta, 1.0 / eta)
    c = np.abs(c)
    sin2_t = (1.0 - c * c) / (eta_it * eta_it)
    tir = sin2_t >= 1.0
    cos_t = np.sqrt(np.maximum(0.0, 1.0 - sin2_t))
    with np.errstate(invalid="ignore", divide="ignore"):  # 0/0 only under TIR at grazing, masked below
        rs = (c - eta_it * cos_t) / (c + eta_it * cos_t)
        rp = (eta_it * c - cos_t) / (eta_it * c + cos_t)
    f = 0.5 * (rs * rs + rp * rp)
    return np.where(tir, 1.0, f)


def fresnel_conductor(cos_theta_i, eta, k):
    """Unpolarised Fresnel reflectance of a conductor with complex IOR ``eta + i k`` (per channel)."""
    c = np.clip(np.abs(np.asarray(cos_theta_i, dtype=np.float64)), 0.0, 1.0)
    n = np.asarray(eta, dtype=np.float64)
    k = np.asarray(k, dtype=np.float64)
    c2 = c * c
    s2 = 1.0 - c2
    n2, k2 = n * n, k * k
    t0 = n2 - k2 - s2
    a2b2 = np.sqrt(np.maximum(t0 * t0 + 4 * n2 * k2, 0.0))
    t1 = a2b2 + c2
    a = np.sqrt(np.maximum(0.5 * (a2b2 + t0), 0.0))
    t2 = 2.0 * c * a
    rs = (t1 - t2) / (t1 + t2)
    t3 = c2 * a2b2 + s2 * s2
    t4 = t2 * s2
    rp = rs * (t3 - t4) / (t3 + t4)
    return 0.5 * (rp + rs)


# ---------------------------------------------------------------------------------- Fresnel: Dr.Jit (any array type)
def fresnel_dielectric_dr(cos_theta_i, eta):
    """:func:`fresnel_dielectric` on Dr.Jit arrays of any type (``mi.Float``, ``drjit.llvm.Float``,
    ``drjit.cuda.Float``, ...): ``(F, cos_theta_t, eta_it, eta_ti)``. Operation for operation the
    formula of Mitsuba's ``mi.fresnel`` (bit-identical to it), so the renderer's weights are
    Mitsuba's; it needs no Mitsuba variant.

    Args:
        cos_theta_i: signed cosine of the direction towards the viewer with the normal (negative:
            viewer on the interior side, relative IOR ``1/eta``).
        eta: interior / exterior IOR.

    Returns:
        F (1 under total internal reflection, 0 for ``eta == 1``), the signed cosine of the
        transmitted direction (opposite sign to ``cos_theta_i``), the relative IOR in the direction
        of travel ``eta_it`` and its reciprocal ``eta_ti``.
    """
    import drjit as dr

    outside = cos_theta_i >= 0.0
    rcp_eta = dr.rcp(eta)
    eta_it = dr.select(outside, eta, rcp_eta)
    eta_ti = dr.select(outside, rcp_eta, eta)
    # Snell: cos² θ_t = 1 − (1 − cos² θ_i) · η_ti²  (as fused multiply-adds, like Mitsuba)
    cos_t_sqr = dr.fma(-dr.fma(-cos_theta_i, cos_theta_i, 1.0), eta_ti * eta_ti, 1.0)
    c_i = dr.abs(cos_theta_i)
    c_t = dr.safe_sqrt(cos_t_sqr)
    index_matched = eta == 1.0
    special = index_matched | (c_i == 0.0)
    a_s = dr.fma(-eta_it, c_t, c_i) / dr.fma(eta_it, c_t, c_i)
    a_p = dr.fma(-eta_it, c_i, c_t) / dr.fma(eta_it, c_i, c_t)
    F = 0.5 * (dr.square(a_s) + dr.square(a_p))
    F = dr.select(special, dr.select(index_matched, 0.0, 1.0), F)
    # Mitsuba's mulsign_neg: the sign opposite to cos_theta_i's sign *bit* (cos_theta_i = +0 gives −c_t)
    negative = dr.reinterpret_array(dr.int32_array_t(type(cos_theta_i)), cos_theta_i) < 0
    cos_t = dr.select(negative, c_t, -c_t)
    return F, cos_t, eta_it, eta_ti


def fresnel_reflectance_dr(cos_theta_i, eta):
    """F alone of :func:`fresnel_dielectric` on Dr.Jit arrays of any type, written as the NumPy
    reference is (plain products and divisions; no fused multiply-adds): the client's kernels'
    formula. In float32 it rounds differently from :func:`fresnel_dielectric_dr` (Mitsuba's): on a
    third of the cosines, by up to 5e-4 near grazing incidence and the critical angle (measured on
    10^6 cosines, η 1.33 to 2.5), and for ``eta == 1`` it returns 1 where ``|cos| < 2.4e-4`` (the
    TIR test ``1 − cos² >= 1`` in float32; Mitsuba's gives 0). Each side keeps the formula its
    images were made with: replacing one by the other changes renders or warped images."""
    import drjit as dr

    outside = cos_theta_i >= 0.0
    eta_it = dr.select(outside, eta, dr.rcp(eta))
    c = dr.abs(cos_theta_i)
    sin2_t = (1.0 - c * c) / (eta_it * eta_it)
    tir = sin2_t >= 1.0
    cos_t = dr.safe_sqrt(1.0 - sin2_t)
    rs = (c - eta_it * cos_t) / dr.maximum(c + eta_it * cos_t, 1e-12)
    rp = (eta_it * c - cos_t) / dr.maximum(eta_it * c + cos_t, 1e-12)
    return dr.select(tir, 1.0, 0.5 * (rs * rs + rp * rp))


def fresnel_conductor_dr(cos_theta_i, eta, k):
    """:func:`fresnel_conductor` on Dr.Jit arrays of any type (``eta``/``k`` may be per-channel
    arrays such as ``Color3f`` or one channel's ``Float``). Used by the server's and the client's
    kernels, so both composite with the same formula."""
    import drjit as dr

    c = dr.clip(dr.abs(cos_theta_i), 0.0, 1.0)
    c2 = c * c
    s2 = 1.0 - c2
    n2, k2 = eta * eta, k * k
    t0 = n2 - k2 - s2
    a2b2 = dr.safe_sqrt(t0 * t0 + 4.0 * n2 * k2)
    t1 = a2b2 + c2
    a = dr.safe_sqrt(0.5 * (a2b2 + t0))
    t2 = 2.0 * c * a
    rs = (t1 - t2) / dr.maximum(t1 + t2, 1e-12)
    t3 = c2 * a2b2 + s2 * s2
    t4 = t2 * s2
    rp = rs * (t3 - t4) / dr.maximum(t3 + t4, 1e-12)
    return 0.5 * (rp + rs)


def thin_dielectric_dr(F):
    """Reflectance ``R' = F + (1−F)²F/(1−F²)`` of a thin dielectric sheet (both interfaces, all
    inter-reflections) from one interface's ``F``, on Dr.Jit arrays (NumPy: :func:`child_weights`)."""
    import drjit as dr

    return F + (1.0 - F) * (1.0 - F) * F / dr.maximum(1.0 - F * F, 1e-12)


# ---------------------------------------------------------------------------------- composite weights
def child_weights(m: Material, cos_theta_i) -> dict[str, np.ndarray]:
    """The composite weights of ``m``'s children at ``cos_theta_i`` (see module doc): {child: (..., 3)}."""
    c = np.asarray(cos_theta_i, dtype=np.float64)
    ones = np.ones(c.shape + (3,))
    if m.kind == "diffuse":
        return {}
    if m.kind == "conductor":
        if m.cond_eta is None:
            return {"R": ones}
        return {"R": fresnel_conductor(c[..., None], np.array(m.cond_eta), np.array(m.cond_k))}
    f = fresnel_dielectric(c, m.eta)[..., None] * ones
    if m.kind == "plastic":
        return {"R": f}
    if m.kind == "thindielectric":
        f = fresnel_dielectric(np.abs(c), m.eta)[..., None] * ones
        r = f + (1 - f) ** 2 * f / np.maximum(1 - f * f, 1e-12)
        return {"R": r, "T": 1 - r}
    return {"R": f, "T": 1 - f}
