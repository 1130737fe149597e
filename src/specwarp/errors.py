"""Typed errors of specwarp. Every error a user can cause is a :class:`SpecwarpError`.

Each subclass is also a :class:`ValueError` (bad values) or :class:`RuntimeError` (environment),
so that generic handlers still work. Messages say what was expected and what was found.
"""
from __future__ import annotations


class SpecwarpError(Exception):
    """Base class of every error specwarp raises on purpose."""


class BackendError(SpecwarpError, RuntimeError):
    """No usable compute backend (libLLVM missing, CUDA requested without a GPU, ...)."""


class CameraError(SpecwarpError, ValueError):
    """A camera (file or values) is invalid; the message names the field."""


class RayTreeError(SpecwarpError, ValueError):
    """A ray tree (in memory or on disk) is invalid; the message names the node/channel."""


class SceneError(SpecwarpError, ValueError):
    """A scene name or scene file cannot be used."""


class WireError(SpecwarpError, ValueError):
    """A wire-format frame is malformed (see :mod:`specwarp.wire`)."""


class WarpError(SpecwarpError, ValueError):
    """Inputs of the client warp are inconsistent (sizes, cameras)."""
