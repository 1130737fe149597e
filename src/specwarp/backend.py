"""The one place that decides the compute backend.

``llvm`` (Dr.Jit's CPU backend, SIMD and multi-threaded) or ``cuda`` (NVIDIA GPUs). The choice is,
in order: the explicit argument (``--backend`` on every command), the ``SPECWARP_BACKEND``
environment variable, then ``cuda`` when a CUDA device is usable and ``llvm`` otherwise.

After :func:`init`, Mitsuba is set to the matching variant (``llvm_ad_rgb`` / ``cuda_ad_rgb``) and
:func:`dr_module` returns the plain (non-AD) Dr.Jit array namespace the client kernels use
(``drjit.llvm`` / ``drjit.cuda``).
"""
from __future__ import annotations

import os
from typing import Literal

from . import _llvm
from .errors import BackendError

Backend = Literal["llvm", "cuda"]
BACKENDS: tuple[str, ...] = ("llvm", "cuda")
ENV_VAR = "SPECWARP_BACKEND"
MITSUBA_VARIANTS = {"llvm": "llvm_ad_rgb", "cuda": "cuda_ad_rgb"}

_current: str | None = None


def _cuda_available() -> bool:
    import drjit as dr

    try:
        return bool(dr.has_backend(dr.JitBackend.CUDA))
    except Exception:
        return False


def resolve(name: str | None = None) -> str:
    """Return the backend name that :func:`init` would choose, without initialising Mitsuba."""
    choice = name or os.environ.get(ENV_VAR) or "auto"
    choice = choice.strip().lower()
    if choice not in (*BACKENDS, "auto"):
        raise BackendError(
            f"backend: expected one of llvm, cuda, auto; got {choice!r}"
            + (f" (from ${ENV_VAR})" if not name else "")
        )
    if choice == "auto":
        choice = "cuda" if _cuda_available() else "llvm"
    if choice == "llvm":
        _llvm.check()
    elif choice == "cuda" and not _cuda_available():
        raise BackendError("backend cuda was requested but no CUDA device is usable; use --backend llvm")
    return choice


def init(name: str | None = None) -> str:
    """Choose the backend (see module doc), set the Mitsuba variant, and return its name."""
    global _current
    chosen = resolve(name)
    import mitsuba as mi

    variant = MITSUBA_VARIANTS[chosen]
    if mi.variant() != variant:
        mi.set_variant(variant)
    _current = chosen
    return chosen


def current() -> str:
    """The initialised backend, initialising the default one on first use."""
    return _current if _current is not None else init()


def dr_module(name: str | None = None):
    """The non-AD Dr.Jit array namespace of the backend (``drjit.llvm`` or ``drjit.cuda``)."""
    b = init(name) if (name is not None or _current is None) else _current
    if b == "cuda":
        import drjit.cuda as m
    else:
        import drjit.llvm as m
    return m


def describe() -> dict:
    """Backend facts for ``specwarp doctor`` and benchmark reports."""
    import drjit as dr

    info = {
        "backend": current(),
        "drjit": dr.__version__,
        "libllvm_path": _llvm.path,
        "libllvm_source": _llvm.source,
        "cuda_available": _cuda_available(),
    }
    try:
        import mitsuba as mi

        info["mitsuba"] = mi.__version__
        info["mitsuba_variant"] = mi.variant()
    except Exception:  # pragma: no cover
        pass
    try:
        if dr.has_backend(dr.JitBackend.LLVM):
            info["llvm_version"] = ".".join(map(str, dr.detail.llvm_version()))
    except Exception:
        pass
    return info
