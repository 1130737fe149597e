"""specwarp: reflective and refractive novel-view synthesis from RGBZ ray trees.

Conventions (world frame, camera, pixels, depth, node names, radiance model) are those of
docs/conventions.md §3, summarised in :mod:`specwarp.camera` and :mod:`specwarp.raytree`.

Importing specwarp configures libLLVM for Dr.Jit (see :mod:`specwarp._llvm`), so import
specwarp *before* drjit or mitsuba.
"""
from __future__ import annotations

from . import _llvm, _malloc

_llvm.configure()
_malloc.configure()

from .errors import (  # noqa: E402
    BackendError,
    CameraError,
    RayTreeError,
    SceneError,
    SpecwarpError,
    WarpError,
    WireError,
)

#: the data types, imported on first use (``from specwarp import Camera``) so that ``import
#: specwarp`` -- and ``specwarp --help`` -- loads no NumPy
_LAZY = {"Camera": "camera", "Material": "materials", "MaterialTable": "materials", "Node": "raytree",
         "RayTree": "raytree"}


def __getattr__(name: str):
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__version__ = "0.1.0"

__all__ = [
    "Camera",
    "Material",
    "MaterialTable",
    "Node",
    "RayTree",
    "SpecwarpError",
    "BackendError",
    "CameraError",
    "RayTreeError",
    "SceneError",
    "WarpError",
    "WireError",
    "__version__",
]
