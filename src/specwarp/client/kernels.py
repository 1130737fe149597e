"""Low-level Dr.Jit building blocks of the client: camera as data, pixel grids, reductions,
reflect/refract, the material table with its composite weights (the Fresnel formulas of
:mod:`specwarp.materials`). Conventions: docs/conventions.md §3
(OpenGL camera, y-down pixels, centres at +0.5). Image fetches: :mod:`specwarp.client.taps`.

Every image is a flat Dr.Jit array of ``N = H·W`` entries in row-major order (index ``y·W + x``).
Nothing here knows about ray trees; the stage modules compose these functions.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import drjit as dr
import numpy as np
from drjit.llvm import Array3f, Float  # (annotations; the arrays are of the warper's backend)

from ..camera import Camera
from ..raytree import aligned
from ..materials import KINDS, fresnel_conductor_dr, fresnel_reflectance_dr, thin_dielectric_dr

KIND_DIFFUSE = KINDS.index("diffuse")
KIND_CONDUCTOR = KINDS.index("conductor")
KIND_DIELECTRIC = KINDS.index("dielectric")
KIND_THIN = KINDS.index("thindielectric")
KIND_PLASTIC = KINDS.index("plastic")


# ---------------------------------------------------------------------------------- camera as data
@dataclass
class CamParams:
    """A camera uploaded as opaque Dr.Jit values (docs/conventions.md §3), so that a new pose is new *data* and
    never new kernel code (STYLE 9).

    Attributes:
        eye: Array3f (size 1), camera position in world space.
        rx, ry, rz: Array3f (size 1), rows of the world -> camera rotation (right, up, back).
        f, cx, cy: Float (size 1), focal length and principal point in pixels.
    """

    eye: Array3f
    rx: Array3f
    ry: Array3f
    rz: Array3f
    f: Float
    cx: Float
    cy: Float

    @classmethod
    def upload(cls, m, cam: Camera) -> "CamParams":
        def vec(v):
            return m.Array3f(*(dr.opaque(m.Float, float(c)) for c in v))

        r = cam.world_to_cam[:3, :3]
        f, cx, cy = cam.intrinsics()
        return cls(
            eye=vec(cam.eye),
            rx=vec(r[0]),
            ry=vec(r[1]),
            rz=vec(r[2]),
            f=dr.opaque(m.Float, float(f)),
            cx=dr.opaque(m.Float, float(cx)),
            cy=dr.opaque(m.Float, float(cy)),
        )

    # world <-> camera
    def to_cam_dir(self, d):
        return type(d)(dr.dot(self.rx, d), dr.dot(self.ry, d), dr.dot(self.rz, d))

    def to_world_dir(self, dc):
        return self.rx * dc.x + self.ry * dc.y + self.rz * dc.z

    def ray_dir(self, x, y):
        """Unit world direction through continuous pixel coordinates ``(x, y)``."""
        dc = type(self.eye)((x - self.cx) / self.f, (self.cy - y) / self.f, -1.0)
        return dr.normalize(self.to_world_dir(dc))

    def project(self, p):
        """World points -> ``(x, y, dist, in_front)``: pixel coords, ray length, ``z_view < 0``."""
        pc = self.to_cam_dir(p - self.eye)
        zc = -pc.z
        inv = dr.rcp(dr.maximum(zc, 1e-12))
        x = self.cx + self.f * pc.x * inv
        y = self.cy - self.f * pc.y * inv
        return x, y, dr.norm(pc), zc > 1e-9

    def project_dir(self, d):
        """World directions (points at infinity) -> ``(x, y, in_front)``."""
        dc = self.to_cam_dir(d)
        zc = -dc.z
        inv = dr.rcp(dr.maximum(zc, 1e-12))
        return self.cx + self.f * dc.x * inv, self.cy - self.f * dc.y * inv, zc > 1e-9


#: the alignment (bytes) of a NumPy array that Dr.Jit maps without a copy (its widest packet load)
ALIGN = 64


def host_array(tp, a, dtype):
    """``tp(a)`` (``a``: a NumPy array, flattened, as ``dtype``) mapped without a copy where its data
    is 64-byte aligned (``RayTree`` stores its planes so), else from an aligned copy. The LLVM
    backend maps a contiguous NumPy array and flags one whose address is not a multiple of its
    packet width as *unaligned*: its kernels then use unaligned loads, and a ``dr.freeze``
    recording, whose key includes that flag, is traced anew whenever an input's alignment differs
    from the recorded call's (a fresh small NumPy array is 16-byte aligned: half the time not 32)."""
    a = np.asarray(a)
    if a.dtype != np.dtype(dtype) and a.dtype.kind in "iu" and a.dtype.itemsize == np.dtype(dtype).itemsize:
        a = a.view(dtype)  # (int32 indices >= 0 as uint32: the same bits)
    if a.dtype != np.dtype(dtype) or not a.flags.c_contiguous or a.ctypes.data % ALIGN:
        a = aligned(a, dtype, ALIGN)
    return tp(a.reshape(-1))


def pixel_grid(m, width: int, height: int):
    """``(idx, x, y)``: flat index (UInt32) and pixel-centre coordinates (Float) of every pixel."""
    idx = dr.arange(m.UInt32, width * height)
    yi = idx // width
    xi = idx - yi * width
    return idx, m.Float(xi) + 0.5, m.Float(yi) + 0.5


def sum1(m, x, active=True):
    """``Σ x`` as a 1-entry Float array via one atomic ``scatter_reduce(Add)``.

    Used instead of ``dr.sum``/``dr.count``/``dr.mean``, whose block-reduction kernels are
    specialised to the array size (a new compile for every compacted lane count) and, with the
    libLLVM 23 of this project, can abort in instruction selection (``fmaximum``). Stays on the
    device (no host read), so it can run inside a frozen function."""
    buf = dr.zeros(m.Float, 1)
    dr.scatter_reduce(dr.ReduceOp.Add, buf, m.Float(x), m.UInt32(0), active)
    return buf


def lane_sums(m, need, got, iters=None) -> dict:
    """A node's named statistics over its lanes or pixels (1-entry Floats, :func:`sum1`): ``need``
    (where it is needed), ``got`` (found there) and, with ``iters``, ``it_sum`` (its solver
    iterations summed where needed); integer sums, exact in float32 below 2^24 in any order."""
    out = {"need": sum1(m, 1.0, need), "got": sum1(m, 1.0, got)}
    if iters is not None:
        out["it_sum"] = sum1(m, iters, need)
    return out


def finite3(m, rgb):
    """``rgb`` (Array3f) with its non-finite channel values set to 0 (the NaN guard of an upload
    and of a warp's output image)."""
    return m.Array3f(*(dr.select(dr.isfinite(rgb[c]), rgb[c], 0.0) for c in range(3)))


def concat(m, arrays):
    """The Float arrays ``arrays`` one after the other, as one Float array (on the device)."""
    out = dr.zeros(m.Float, sum(dr.width(a) for a in arrays))
    o = 0
    for a in arrays:
        dr.scatter(out, a, dr.arange(m.UInt32, dr.width(a)) + o)
        o += dr.width(a)
    return out


def interleave(m, chans):
    """The Float arrays ``chans`` (N entries each) interleaved per entry: one (len·N) Float array
    (so that one pixel's channels share a cache line)."""
    # one kernel with packet stores (measured at 720p: 8 channels 3.5 ms, against 11.3 ms as one
    # scatter per channel)
    if len(chans) == 4:
        return dr.ravel(m.Array4f(*chans))
    return dr.ravel(m.ArrayXf(*[m.Float(a) for a in chans]))


def total(m, x) -> float:
    """``Σ x`` as a Python float (a host read of :func:`sum1`)."""
    return float(sum1(m, x).numpy()[0])


# ---------------------------------------------------------------------------------- vector helpers
def reflect(v, n):
    """Mirror the incident direction ``v`` about the normal ``n`` (GLSL ``reflect``)."""
    return v - 2.0 * dr.dot(v, n) * n


def refract(v, n, eta_rel):
    """GLSL ``refract(v, n, eta_rel)``: ``v`` unit incident direction, ``n`` unit normal facing
    against ``v``, ``eta_rel = n1 / n2``. Returns ``(direction, ok)``; ``ok`` is False under total
    internal reflection (direction then zero)."""
    c = dr.dot(n, v)
    k = 1.0 - eta_rel * eta_rel * (1.0 - c * c)
    ok = k >= 0.0
    t = eta_rel * v - (eta_rel * c + dr.safe_sqrt(k)) * n
    return dr.select(ok, dr.normalize(t), 0.0), ok


def angle_deg(a, b):
    """Angle in degrees between unit vectors (robust ``2·asin(|a−b|/2)``)."""
    return dr.rad2deg(2.0 * dr.safe_asin(dr.minimum(dr.norm(a - b) * 0.5, 1.0)))


# ---------------------------------------------------------------------------------- materials
#: the longest material table read by select chains (:func:`take_chain`)
TAKE_CHAIN_MAX = 8


def take(tp, table, index, active=True):
    """``dr.gather(tp, table, index, active)`` of a small table without a masked gather (the same
    values): an unmasked gather at ``select(active, index, 0)`` whose inactive entries are set to
    zero. On a CPU without fast gathers (AMD's with AVX2) LLVM turns a masked gather into a branch
    per lane, mispredicted wherever ``active`` is incoherent (720p, a random mask: 4.1 against
    0.8 ms)."""
    if active is True:
        return dr.gather(tp, table, index)
    g = dr.gather(tp, table, dr.select(active, index, 0))
    return dr.select(active, g, dr.zeros(tp))


def take_chain(entries: list, index, active=True):
    """:func:`take` of a small table given as its ``entries`` (width-1 opaque values: kernel
    inputs read once, not per lane) by a chain of selects: the same values for indices below
    ``len(entries)``, without the vector gather (on AMD's AVX2 CPUs ~0.5 ms per read of a 720p
    image)."""
    idx = index if active is True else dr.select(active, index, 0)
    out = entries[0]
    for j, e in enumerate(entries[1:], 1):
        out = dr.select(idx == j, e, out)
    return out if active is True else dr.select(active, out, dr.zeros(type(out)))


class MaterialArrays:
    """The material table as small Dr.Jit arrays (``MaterialTable.arrays()``), gathered per pixel;
    with ``entries`` (:meth:`table_entries`), read by :func:`take_chain` select chains instead."""

    def __init__(self, m, table=None, arrays: dict | None = None, entries: dict | None = None,
                 kinds: tuple | None = None):
        self.m = m
        self.entries = entries
        #: the material kinds the table holds (:meth:`table_kinds`), or None (any): the weights
        #: then leave out the formulas of the absent ones (a recording's key holds them)
        self.kinds = None if kinds is None else tuple(kinds)
        if arrays is not None:  # rebuilt from :meth:`as_dict` (inside a frozen function)
            for k, v in arrays.items():
                setattr(self, k, v)
            return
        a = table.arrays()
        self.kind = host_array(m.UInt32, a["kind"], np.uint32)
        self.eta = host_array(m.Float, a["eta"], np.float32)
        self.cond_eta = m.Array3f(*(host_array(m.Float, a["cond_eta"][:, c], np.float32) for c in range(3)))
        self.cond_k = m.Array3f(*(host_array(m.Float, a["cond_k"][:, c], np.float32) for c in range(3)))
        self.perfect = host_array(m.Bool, a["perfect"], bool)
        dr.eval(self.kind, self.eta, self.cond_eta, self.cond_k, self.perfect)

    @staticmethod
    def table_entries(m, table) -> dict | None:
        """{field: [one opaque width-1 value per material]} of a table of at most
        :data:`TAKE_CHAIN_MAX` materials (else None): the ``entries`` of a decode, whose
        ``dr.freeze`` key holds their count (a list's length)."""
        if len(table) > TAKE_CHAIN_MAX:
            return None
        a = table.arrays()

        def vec(row):
            return m.Array3f(*(dr.opaque(m.Float, float(x)) for x in row))

        return {"kind": [dr.opaque(m.UInt32, int(v)) for v in a["kind"]],
                "eta": [dr.opaque(m.Float, float(v)) for v in a["eta"]],
                "cond_eta": [vec(r) for r in a["cond_eta"]], "cond_k": [vec(r) for r in a["cond_k"]],
                "perfect": [dr.opaque(m.Bool, bool(v)) for v in a["perfect"]]}

    @staticmethod
    def table_kinds(table) -> tuple:
        """The kinds (indices into ``materials.KINDS``) of the materials in ``table``, sorted."""
        return tuple(sorted({int(k) for k in table.arrays()["kind"]}))

    def has_kind(self, kind: int) -> bool:
        """Whether a material of ``kind`` may be in the table (always, without :attr:`kinds`)."""
        return self.kinds is None or kind in self.kinds

    def _take(self, tp, name: str, mat, active):
        if self.entries is None:
            return take(tp, getattr(self, name), mat, active)
        return take_chain(self.entries[name], mat, active)

    def as_dict(self) -> dict:
        """The arrays, as a PyTree for ``dr.freeze`` inputs."""
        return {k: getattr(self, k) for k in ("kind", "eta", "cond_eta", "cond_k", "perfect")}

    def kind_of(self, mat, active=True):
        return self._take(self.m.UInt32, "kind", mat, active)

    def eta_of(self, mat, active=True):
        return self._take(self.m.Float, "eta", mat, active)

    def has_child(self, mat, event: str, active=True):
        """Whether a surface of material ``mat`` spawns the ``event`` child (``R`` or ``T``)."""
        k = self.kind_of(mat, active)
        if event == "R":
            return active & ((k == KIND_CONDUCTOR) | (k == KIND_DIELECTRIC) | (k == KIND_THIN) | (k == KIND_PLASTIC))
        return active & ((k == KIND_DIELECTRIC) | (k == KIND_THIN))

    def _conductor(self, cos_i, mat, active):
        m = self.m
        ce = self._take(m.Array3f, "cond_eta", mat, active)
        ck = self._take(m.Array3f, "cond_k", mat, active)
        perfect = self._take(m.Bool, "perfect", mat, active)
        fc = m.Array3f(*(fresnel_conductor_dr(cos_i, ce[c], ck[c]) for c in range(3)))
        return dr.select(perfect, 1.0, fc)

    def weights(self, mat, cos_i, active=True, branch: bool = True):
        """Composite weights ``(w_R, w_T)`` (Array3f each) of a surface of material ``mat`` seen at
        ``cos_i`` (docs/conventions.md §3 table; the formulas of :func:`specwarp.materials.child_weights`,
        in Dr.Jit: ``materials.fresnel_reflectance_dr``, ``thin_dielectric_dr``, ``fresnel_conductor_dr``).
        ``branch``: the thin-dielectric and conductor formulas under symbolic ``if``s (the same
        values); False inside the warp's composite, itself under a symbolic ``if``, where the
        nested branches cost more than they skip (720p/360p pool, AMD EPYC 2-core Zen 3: the
        composite's kernel about 1.7× as long with them). With :attr:`kinds`, the formula of a
        kind the table does not hold is left out (its value is selected only on that kind's
        pixels: the same weights; 720p pool, whose table has no conductor and no thin dielectric:
        the composite kernel 11.5 -> 10.4 ms with one thread, 514 -> 345 operations)."""
        m = self.m
        k = self.kind_of(mat, active)
        eta = dr.select(active, self.eta_of(mat, active), 1.0)
        f = fresnel_reflectance_dr(cos_i, eta)
        if not (self.has_kind(KIND_THIN) or self.has_kind(KIND_CONDUCTOR)):
            r_thin, fc = m.Float(0.0), m.Array3f(0.0)
        elif not branch:
            r_thin = thin_dielectric_dr(fresnel_reflectance_dr(dr.abs(cos_i), eta)) if self.has_kind(KIND_THIN) \
                else m.Float(0.0)
            fc = self._conductor(cos_i, mat, active) if self.has_kind(KIND_CONDUCTOR) else m.Array3f(0.0)
        else:
            # (symbolic ``if``s: SIMD packets without a thin dielectric or a conductor skip their
            # formulas, whose values are selected only there)
            r_thin = dr.if_stmt(args=(cos_i, eta), cond=k == KIND_THIN, label="weights: thin dielectric",
                                true_fn=lambda c, e: thin_dielectric_dr(fresnel_reflectance_dr(dr.abs(c), e)),
                                false_fn=lambda c, e: m.Float(0.0))
            fc = dr.if_stmt(args=(cos_i, mat, active), cond=k == KIND_CONDUCTOR, label="weights: conductor",
                            true_fn=self._conductor, false_fn=lambda c, mt, a: m.Array3f(0.0))
        w_r = dr.select(k == KIND_CONDUCTOR, fc, m.Array3f(dr.select(k == KIND_THIN, r_thin, f)))
        w_r = dr.select(active & (k != KIND_DIFFUSE), w_r, 0.0)
        w_t = m.Array3f(dr.select(k == KIND_THIN, 1.0 - r_thin, 1.0 - f))
        w_t = dr.select(active & ((k == KIND_DIELECTRIC) | (k == KIND_THIN)), w_t, 0.0)
        return w_r, w_t


def gaussian_kernel(radius: int = 3, sigma: float = 1.5) -> list[float]:
    """Normalised 1-D Gaussian taps ``[-radius, radius]`` (7 taps: the paper's 7×7, separable)."""
    w = [math.exp(-0.5 * (k / sigma) ** 2) for k in range(-radius, radius + 1)]
    s = sum(w)
    return [v / s for v in w]
