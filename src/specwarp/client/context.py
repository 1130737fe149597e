"""The context every client stage function takes: the Dr.Jit backend module, the image size, the
``dr.freeze`` recordings of the warper that owns it and, on the instrumented path, the clock that
times each stage. One per :class:`~specwarp.client.Warper`; the stage functions take it instead of
``(m, width, height, …)``.

>>> ctx = Context(m=drjit.llvm, width=640, height=360)     # doctest: +SKIP
>>> loc, valid = diffuse_flow(ctx, cam_new, root)             # doctest: +SKIP
"""
from __future__ import annotations

import time
from types import ModuleType
from typing import Callable

import drjit as dr


class Clock:
    """Per-stage synchronised timer: wall and process CPU milliseconds per stage name."""

    def __init__(self):
        self.t = time.perf_counter()
        self.c = time.process_time()
        self.ms: dict[str, float] = {}
        self.cpu_ms: dict[str, float] = {}

    def mark(self, name: str, *arrays) -> None:
        """Evaluate ``arrays``, wait for the device, and add the time since the last mark to ``name``."""
        if arrays:
            dr.eval(*arrays)
        dr.sync_thread()
        now, cnow = time.perf_counter(), time.process_time()
        self.ms[name] = self.ms.get(name, 0.0) + (now - self.t) * 1e3
        self.cpu_ms[name] = self.cpu_ms.get(name, 0.0) + (cnow - self.c) * 1e3
        self.t, self.c = now, cnow


class Context:
    """What the stage functions share.

    Attributes:
        m: the Dr.Jit backend module (``drjit.llvm`` or ``drjit.cuda``) whose types the stages use.
        width, height: the image size; every image is a flat array of ``n = width·height`` pixels.
        recordings: ``dr.freeze`` recordings by key (stage, method, solver, tree shape), owned by
            the warper (shared by the copies :meth:`timed` makes).
        clock: the instrumented path's :class:`Clock` (every stage synchronised and timed), or None
            (frozen or batched warps: a stage's outputs are evaluated, not timed).

    (A plain class, not a dataclass: a frozen stage function's closure holds its context, and
    ``dr.freeze`` would traverse a dataclass's fields, among them the recordings, as inputs.)
    """

    __slots__ = ("m", "width", "height", "recordings", "clock")

    def __init__(self, m: ModuleType, width: int, height: int, recordings: dict | None = None,
                 clock: Clock | None = None):
        self.m, self.width, self.height = m, int(width), int(height)
        self.recordings = {} if recordings is None else recordings
        self.clock = clock

    @property
    def n(self) -> int:
        """The number of pixels."""
        return self.width * self.height

    def mark(self, name: str, *arrays) -> None:
        """The end of stage ``name``: evaluate its outputs ``arrays`` (and time it with the clock).
        The same evaluation points with or without a clock, so that frozen, batched and
        instrumented warps run the same kernels."""
        if self.clock is not None:
            self.clock.mark(name, *arrays)
        elif arrays:
            dr.eval(*arrays)

    def timed(self, clock: Clock | None) -> "Context":
        """This context with ``clock`` (None: untimed); the recordings are shared."""
        return Context(self.m, self.width, self.height, self.recordings, clock)

    def frozen(self, key: tuple, fn: Callable) -> Callable:
        """``dr.freeze(fn)``, recorded once per ``key`` and replayed afterwards."""
        f = self.recordings.get(key)
        if f is None:
            f = self.recordings[key] = dr.freeze(fn)
        return f
