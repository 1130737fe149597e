"""Layout audit (issue 14): modules over 400 lines, functions over 80 lines, import cycles in src/specwarp.

    python scripts/audit_layout.py [src/specwarp]

tests/test_layout.py runs the same checks (:func:`audit`) against the hard maxima (no module over
500 lines, no function over 100 lines, no import cycle).
"""
import ast
import collections
import os
import sys
from typing import NamedTuple

MODULE_LINES = 400
FUNCTION_LINES = 80


class Audit(NamedTuple):
    modules: dict  # {dotted module name: line count}
    functions: list  # [(lines, path, name)] of every function and method
    cycles: list  # [sorted module names] of every import cycle (function-level imports included)


def _imports(node, rel: str, path: str) -> set:
    """The specwarp modules (and ``module.name`` candidates) one import statement names."""
    out = set()
    if isinstance(node, ast.ImportFrom):
        if node.level:
            base = rel.split(".")
            if not path.endswith("__init__.py"):
                base = base[:-1]
            if node.level > 1:
                base = base[:-(node.level - 1)]
            m = ".".join(base + ([node.module] if node.module else []))
        else:
            m = node.module or ""
        if m.startswith("specwarp"):
            out.add(m)
            out.update(m + "." + a.name for a in node.names)
    elif isinstance(node, ast.Import):
        out.update(a.name for a in node.names if a.name.startswith("specwarp"))
    return out


def _cycles(graph: dict) -> list:
    """Strongly connected components with more than one module (Tarjan)."""
    idx, low, stack, on, sccs, counter = {}, {}, [], set(), [], [0]

    def visit(v):
        idx[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in graph.get(v, ()):
            if w not in idx:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], idx[w])
        if low[v] == idx[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                sccs.append(sorted(comp))

    sys.setrecursionlimit(max(10000, sys.getrecursionlimit()))
    for v in list(graph):
        if v not in idx:
            visit(v)
    return sccs


def audit(root: str = "src/specwarp") -> Audit:
    """Line counts of every module under ``root``, the length of every function, the import cycles."""
    mods, funcs, edges = {}, [], collections.defaultdict(set)
    for dp, _dn, fn in os.walk(root):
        for f in sorted(fn):
            if not f.endswith(".py"):
                continue
            p = os.path.join(dp, f)
            src = open(p, encoding="utf-8").read()
            rel = os.path.relpath(p, os.path.dirname(root)).replace(os.sep, ".")[:-3]
            if rel.endswith(".__init__"):
                rel = rel[:-9]
            mods[rel] = src.count("\n")
            for node in ast.walk(ast.parse(src)):
                if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                    funcs.append((node.end_lineno - node.lineno + 1, p, node.name))
                edges[rel] |= _imports(node, rel, p)
    graph = {m: {e for e in es if e in mods and e != m} for m, es in edges.items()}
    return Audit(mods, funcs, _cycles(graph))


def main(argv: list) -> int:
    a = audit(argv[1] if len(argv) > 1 else "src/specwarp")
    print(f"modules > {MODULE_LINES}:")
    for m, n in sorted(a.modules.items(), key=lambda x: -x[1]):
        if n > MODULE_LINES:
            print(f"  {n:5d} {m}")
    print(f"functions > {FUNCTION_LINES}:")
    for ln, p, name in sorted((f for f in a.functions if f[0] > FUNCTION_LINES), reverse=True):
        print(f"  {ln:4d} {p}:{name}")
    print("import cycles (incl. function-level imports):")
    for s in a.cycles:
        print("  ", s)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
