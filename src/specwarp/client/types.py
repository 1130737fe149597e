"""The client's data types: the nodes of the old (transmitted) frame and of the warped one, a
prepared (decoded) tree, and what a warp or a batch of warps returns.

Dr.Jit arrays are of the warper's backend (``drjit.llvm`` or ``drjit.cuda``, the same types on
either; annotated with the LLVM ones, which the other modules import from here). An image is a flat array of ``N = H·W`` pixels in
row-major order (docs/conventions.md §3).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
# (the annotations' types; Dr.Jit resolves a dataclass's annotations when ``dr.freeze`` traverses
# it, and takes the arrays' own types, so the same classes serve the CUDA backend)
from drjit.llvm import Array2f, Array3f, Bool, Float, UInt32

from ..camera import Camera
from ..materials import MaterialTable
from .kernels import CamParams, MaterialArrays

__all__ = ["OldNode", "NewNode", "Prepared", "WarpResult", "BatchResult", "Array2f", "Array3f", "Bool", "Float", "UInt32"]


@dataclass
class OldNode:
    """One decoded node of the transmitted (old) frame. All arrays have N entries.

    Attributes:
        valid: the node exists here. key: the node's Z where valid and -1 elsewhere (fetch guard).
        z: ray length from the parent hit (+inf = environment), as uploaded (read only where valid).
        inf: ``z == +inf``. P: world position of the hit, or the unit ray direction where ``inf``.
        dir_in: unit direction of the ray that hit it. rgb: radiance.
            A leaf child (N a multiple of 8) has ``P``, ``dir_in``, ``rgb``, ``key`` and ``inside``
            None: its position, colour and key lie only in ``pk`` and ``ck``, which the warps read
            (41 bytes per pixel fewer written); :func:`specwarp.client.decode.full_node` forms all
            five (the same bits) where a reader wants them field by field (the ``diffuse`` baseline).
        material: material index (internal nodes, else None).
        normal: unit normal facing against ``dir_in`` (internal nodes, else None).
        inside: the node's ray travels inside a dielectric (odd number of refractions).
        pk: (4N) a child's ``P`` (the root's old composite) and ``key`` interleaved per pixel, read
            together by the fetches (:class:`~specwarp.client.taps.Taps` ``pk``).
        ck: (4N) a child's ``rgb`` and ``key`` interleaved per pixel (its colour reads: a leaf's
            :class:`~specwarp.client.taps.Taps` read both in one packet per tap).
        pn: three (4N) Float: the root's ``P``, ``normal`` and ``spec_old`` interleaved per pixel
            as the packets ``(P, s.x)``, ``(normal, s.y)``, ``(s.z, 0, 0, 0)`` (its geometry read).
        spec_old: the root only, where it has no ``pn`` (which carries it): the old composite minus
            the root's own colour (its children's contribution at the old view); ``pk`` then
            interleaves the old composite (as it does with ``pn``).
    """

    valid: Bool
    key: Float
    z: Float
    inf: Bool
    P: Array3f
    dir_in: Array3f
    rgb: Array3f
    material: UInt32 | None = None
    normal: Array3f | None = None
    inside: Bool | None = None
    pk: Float | None = None
    ck: Float | None = None
    pn: tuple | None = None
    spec_old: Array3f | None = None
    #: an internal child node: its subtree radiance at the old view (``I(p)`` of the old composite)
    sub: Array3f | None = None


@dataclass
class NewNode:
    """One node warped to the new view (N entries each, unless stated).

    Attributes:
        valid: the warp found this node here (before hole filling).
        needed: the node contributes here (parent valid and its material has this child).
        loc: old-image pixel coordinates the node was read from.
        P, inf, dir_in, normal, material, inside, rgb: as :class:`OldNode`, at the new pixel.
        delta: final angular error Δ in degrees (specular nodes; 0 for D).
        iters: solver iterations per pixel (specular nodes of ``ours``).
        converged: Δ < ε (specular nodes of ``ours``; the statistics and the reported flows);
            None: ``valid``.
        rigid: the share in [0, 1] of the naive warp's value (the rigid-subtree rule), or None.
        delta_parent: Δ of the parent flow's candidate (``Warper.warp(return_flows=True)``).
        lanes: a specular child: its compacted lanes (UInt32, L entries: every pixel where it
            is needed is one). sibling_needed: the R node of a sibling pair: the T sibling's
            ``needed``; the T node's solve reuses both.
        naive: the root only: the old composite read through the diffuse flow (the naive warp).
        weight: given composite weights of this node (the error budget's Fresnel oracle), or None.

    For a specular child, the fields other than the masks (``valid``, ``needed``, ``inf``,
    ``inside``) are defined only where ``needed`` (uninitialised elsewhere): read them masked.
    The stages hand nodes on packed (``packets``, :mod:`specwarp.client.packets`); a stage
    unpacks the nodes it reads.
    """

    valid: Bool
    needed: Bool
    loc: Array2f | None
    P: Array3f | None
    inf: Bool | None
    dir_in: Array3f | None
    rgb: Array3f | None
    material: UInt32 | None = None
    normal: Array3f | None = None
    inside: Bool | None = None
    delta: Float | None = None
    iters: Float | None = None
    converged: Bool | None = None
    rigid: Float | None = None
    #: the share in [0, 1] of the naive warp's value where the node is a hole (``specular_flow._hole_naive``)
    hole_naive: Float | None = None
    delta_parent: Float | None = None
    lanes: UInt32 | None = None
    sibling_needed: Bool | None = None
    naive: Array3f | None = None
    weight: Array3f | None = None
    #: an internal child node: ``OldNode.sub`` read through the parent's flow (else at ``loc``),
    #: where ``valid``; the composite's fallback where a needed child was not found
    sub: Array3f | None = None
    #: a refracted internal node: the share in [0, 1] of ``sub`` in its subtree radiance, from how
    #: fast the normals that place it and refract its children turn (``parallax.unsure_at``); a
    #: reflected internal node: 0 (its ``sub`` also where not found: ``composite.unread_refracted``)
    unsure: Float | None = None
    #: the packed fields (:mod:`specwarp.client.packets`): {"name,name,…": (4N) Float}; those
    #: fields are then None until :func:`~specwarp.client.packets.unpack`
    packets: dict | None = None
    #: a specular child's statistics summed in its own stage ({name: 1-entry Float},
    #: ``kernels.lane_sums``; with ``sibling.`` the R sibling's): ``pipeline.node_stats`` takes them
    stats: dict | None = None

    def found(self) -> Bool:
        """Where the node counts as found (``converged``, else ``valid``)."""
        return self.valid if self.converged is None else self.converged


@dataclass
class Prepared:
    """A ray tree uploaded and decoded for one :class:`~specwarp.client.Warper` (positions,
    normals, specular positions), reusable for many target cameras.

    Attributes:
        camera: the camera the tree was rendered with. paths: node paths in pre-order.
        nodes: {path: :class:`OldNode`}. materials: the tree's material table; mats: its arrays.
        cam: ``camera`` as data. width, height: the size. owner: ``id`` of the warper.
        old_composite: the composite at the old view from the reconstructed normals (the input of
            the ``none`` and ``naive`` methods): a lazy view of ``old_composite_k``'s first three
            slots (the decode writes it only there; the warps read the packets).
        timings: {stage: ms} of the decode; cpu_timings: {stage: ms} of process CPU time (all threads).
        leaf_specular: {leaf path: Bool (N)}: valid old pixels of a depth-1 leaf (a child of the
            root) whose ray hit a refractive surface (dielectric or thin dielectric); only for
            leaves that came with a material index, and not where a T leaf looks through a window
            (see ``Warper``'s ``leaf_flow`` and ``options.WINDOW_DEG``).
        old_composite_k: (4N) the old composite and the root's key interleaved per pixel (what the
            warps read: ``naive``, ``none``, the rigid rule).
        entries: the material table as opaque width-1 values (``MaterialArrays.table_entries``;
            None for a long table): the warp reads it by select chains, not gathers.
        kinds: the material kinds in the table (``MaterialArrays.table_kinds``; None: any), which
            the warp's Fresnel weights and its recordings' key take.
    """

    camera: Camera
    paths: list[str]
    nodes: dict[str, OldNode]
    materials: MaterialTable
    mats: MaterialArrays
    cam: CamParams
    old_composite: Array3f
    timings: dict[str, float]
    width: int
    height: int
    owner: int
    leaf_specular: dict[str, Bool] = field(default_factory=dict)
    old_composite_k: Float | None = None
    cpu_timings: dict[str, float] = field(default_factory=dict)
    entries: dict | None = None
    kinds: tuple | None = None


@dataclass
class WarpResult:
    """One warped frame.

    Attributes:
        image: (H, W, 3) float32 NumPy, the composite at the new view (holes filled, never NaN).
        image_dr: the same as a Dr.Jit Array3f (N = H·W entries, row-major): a lazy view of the
            device copy the host image came from, evaluated where it is read.
        nodes: {path: (rgb (H, W, 3) float32 hole-filled, valid (H, W) bool before filling)} on request;
            for an internal node of a deeper tree, rgb is its hole-filled subtree radiance.
        node_data: {path: {"rgb": the node's own warped colour (not filled; 0 where not valid), "P":
            its world hit point (or direction where "inf"), "inf", "material" (internal nodes)}} with
            ``return_nodes`` (``ours`` and ``diffuse``): what :func:`specwarp.client.treeout.warped_tree` writes.
        flows: {path: (H, W, 2) float32 old-image pixel coordinates read at each new pixel; NaN where
            undefined} on request.
        delta: {path: (H, W) float32 final angular error Δ in degrees of specular nodes; NaN where not
            solved} on request (``return_flows``). delta_parent: the same for the parent flow's
            candidate (the naive warp's location ``p_d``; ``delta ≤ delta_parent`` by construction).
        timings: {stage: ms}, synchronised (``dr.eval`` + ``dr.sync_thread``). cpu_timings: the
            process CPU time of each stage (all threads; less noisy on a shared machine).
        converged: {path: fraction} (D: pixels with a converged diffuse flow; children: solved lanes
            that reached Δ < ε). holes: {path: fraction of the pixels where the node is needed that
            had to be filled}. iterations: {path: mean solver iterations}.
        method, solver: what ran. first_call: this call compiled kernels (timings include it).
    """

    image: np.ndarray
    image_dr: Array3f
    timings: dict[str, float]
    converged: dict[str, float]
    holes: dict[str, float]
    iterations: dict[str, float]
    cpu_timings: dict[str, float] = field(default_factory=dict)
    nodes: dict[str, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)
    flows: dict[str, np.ndarray] = field(default_factory=dict)
    delta: dict[str, np.ndarray] = field(default_factory=dict)
    node_data: dict[str, dict[str, np.ndarray | None]] = field(default_factory=dict)
    delta_parent: dict[str, np.ndarray] = field(default_factory=dict)
    method: str = "ours"
    solver: str = "gn"
    first_call: bool = False


@dataclass
class BatchResult:
    """The result of :meth:`Warper.warp_many <specwarp.client.Warper.warp_many>`.

    Attributes:
        image: (H, W, 3) float32 NumPy, the mean of the S warps (``mean=True``; holes filled, never
            NaN), else None. image_dr: the same as a Dr.Jit Array3f.
        images: ``mean=False``: the S warped images (each as ``Warper.warp``), NumPy and Dr.Jit
            (``images_dr``); empty with ``mean=True``.
        converged: {path: [fraction per sample]} (as ``WarpResult.converged``).
        holes: {path: [fraction per sample]}. iterations: {path: [mean solver iterations per sample]}.
        coverage: fraction of the pixels where at least one sample found the root.
        sample_ms: wall milliseconds of each sample (synchronised after each). timings: {stage: ms}
            of the batch (``samples``, ``fill``, ``download``, ``total``).
        method, solver, fill: what ran. frozen: the stages were ``dr.freeze`` replays.
    """

    image: np.ndarray | None
    image_dr: Array3f | None
    images: list[np.ndarray] = field(default_factory=list)
    images_dr: list[Array3f] = field(default_factory=list)
    converged: dict[str, list[float]] = field(default_factory=dict)
    holes: dict[str, list[float]] = field(default_factory=dict)
    iterations: dict[str, list[float]] = field(default_factory=dict)
    coverage: float = 1.0
    sample_ms: list[float] = field(default_factory=list)
    timings: dict[str, float] = field(default_factory=dict)
    method: str = "ours"
    solver: str = "gn"
    fill: str = "each"
    frozen: bool = False

    def mean_converged(self) -> dict[str, float]:
        """{path: mean converged fraction over the samples}."""
        return {k: float(np.mean(v)) for k, v in self.converged.items()}
