"""Where glibc places Dr.Jit's small CPU arrays (Linux only; nothing here imports drjit).

Dr.Jit's CPU backend allocates an array below 2 MiB with ``posix_memalign`` (larger ones with
``mmap``). glibc serves a request above its mmap threshold (128 KiB at start; it grows only when
such a block is freed, and Dr.Jit keeps its blocks in a cache) with a fresh mapping, so every
such array starts at the same offset within a 4 KiB page. A kernel that reads a Bool image and
writes two others, all at the same page offset, ran 10–50× slower on the 2-core AMD EPYC (Zen 3)
of this project (720p: 7.8 ms against 0.14 ms; the decode's ``valid``/``used`` kernel 15 → 4.8 ms);
from glibc's heap, consecutive blocks start at different offsets. :func:`configure` sets the
threshold to 32 MiB (``mallopt(M_MMAP_THRESHOLD)``, see :data:`THRESHOLD`), so that every array Dr.Jit allocates with
``posix_memalign`` comes from the heap, and keeps up to :data:`TRIM` of free heap (see there).
The values computed are unchanged.
"""
from __future__ import annotations

import ctypes
import ctypes.util
import os
import sys

#: glibc's ``M_TRIM_THRESHOLD`` and ``M_MMAP_THRESHOLD`` parameters of ``mallopt``
M_TRIM_THRESHOLD, M_MMAP_THRESHOLD = -1, -3
#: the mmap threshold: glibc's largest dynamic one (64-bit), which it reaches by itself once a
#: block that large is freed (with 2 MiB, Dr.Jit's boundary, NumPy's larger temporaries were
#: mapped afresh at every decode: 2 700 page faults, 8–15 ms at 720p)
THRESHOLD = 32 * 1024 * 1024
#: the free memory at the heap's top that glibc keeps: twice the threshold, glibc's dynamic rule
#: (a fixed mmap threshold also fixes this one at its 128 KiB default)
TRIM = 2 * THRESHOLD
#: set to ``0`` to leave glibc's default
ENV_VAR = "SPECWARP_HEAP_ARRAYS"


def configure() -> bool:
    """Set glibc's mmap threshold (see module doc) unless ``$SPECWARP_HEAP_ARRAYS`` is ``0``;
    True where it was set. A no-op off Linux or without glibc."""
    if not sys.platform.startswith("linux") or os.environ.get(ENV_VAR, "1") == "0":
        return False
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        return bool(libc.mallopt(M_MMAP_THRESHOLD, THRESHOLD)) and bool(libc.mallopt(M_TRIM_THRESHOLD, TRIM))
    except (OSError, AttributeError):
        return False
