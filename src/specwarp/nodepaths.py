"""Node paths of a ray tree (docs/conventions.md §3): ``D`` (the root), then one ``R`` (reflection)
or ``T`` (refraction) per specular event, at most 8: ``R``, ``T``, ``RR``, ``RT``, ``TR``, ``TT``, ..."""
from __future__ import annotations

import re
from typing import Iterable

PATH_RE = re.compile(r"^(D|[RT]{1,8})$")
"""A valid node path."""


def parent_of(path: str) -> str | None:
    """Parent node path: ``R -> D``, ``RT -> R``, ``D -> None``."""
    if path == "D":
        return None
    return "D" if len(path) == 1 else path[:-1]


def child_path(parent: str, event: str) -> str:
    """Path of the ``event`` (``R`` or ``T``) child of ``parent``."""
    return event if parent == "D" else parent + event


def node_depth(path: str) -> int:
    """Number of specular events on the path (``D`` = 0)."""
    return 0 if path == "D" else len(path)


def all_paths(depth: int) -> list[str]:
    """Every node path of a full tree of ``depth`` in pre-order: depth 1 -> D, R, T."""
    out = ["D"]
    stack = [c for c in ("T", "R")] if depth >= 1 else []
    while stack:  # iterative pre-order (R before T); no recursive closure, so no reference cycle
        p = stack.pop()
        out.append(p)
        if len(p) < depth:
            stack.extend((p + "T", p + "R"))
    return out


def preorder(paths: Iterable[str]) -> list[str]:
    """Sort node paths in pre-order (parents before children; R before T)."""
    full = all_paths(max((node_depth(p) for p in paths), default=0))
    s = set(paths)
    return [p for p in full if p in s]
