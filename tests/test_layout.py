"""The package's layout: issue 14's hard maxima, the layers of docs/architecture.md, and that page's
tables naming real files and names.

* scripts/audit_layout.py's own code (:func:`audit`): no import cycle among the modules of
  src/specwarp (function-level imports included), no module over 500 lines, no function over 100
  lines (the script prints the softer targets, 400 and 80). The audit itself is checked on a small
  package with a known cycle, long module and long function, so a broken audit cannot pass.
* Every module belongs to one layer of docs/architecture.md's layer table and imports only from
  lower layers (inside layer 0, from layer 0 too).
* Every file the page's stage and type tables name exists, and every function or type they name is
  defined (``def`` / ``class``, or a module-level name) in one of the files of its row."""
from __future__ import annotations

import ast
import importlib.util
import os
import re

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
MAX_MODULE_LINES = 500
MAX_FUNCTION_LINES = 100


def _audit_module():
    spec = importlib.util.spec_from_file_location("audit_layout", os.path.join(ROOT, "scripts", "audit_layout.py"))
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def layout():
    return _audit_module().audit(os.path.join(ROOT, "src", "specwarp"))


def test_audit_finds_a_planted_cycle_long_module_and_long_function(tmp_path):
    pkg = tmp_path / "specwarp"
    (pkg / "sub").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "sub" / "__init__.py").write_text("from . import a\n")
    (pkg / "sub" / "a.py").write_text("def f():\n    from .b import g\n    return g\n")  # function-level import
    (pkg / "sub" / "b.py").write_text("from specwarp.sub.a import f\n\n\ndef g():\n" + "    x = 1\n" * 120 + "    return x\n")
    (pkg / "c.py").write_text("from .sub import b\n" + "# line\n" * 600)
    a = _audit_module().audit(str(pkg))
    assert a.modules["specwarp.c"] == 601 and a.modules["specwarp.sub.b"] == 125
    assert [(n, os.path.basename(p), name) for n, p, name in a.functions if n > MAX_FUNCTION_LINES] == [(122, "b.py", "g")]
    assert a.cycles == [["specwarp.sub.a", "specwarp.sub.b"]], a.cycles  # through the function-level import


def test_no_import_cycle(layout):
    assert layout.cycles == [], layout.cycles


def test_no_module_over_500_lines(layout):
    over = {m: n for m, n in layout.modules.items() if n > MAX_MODULE_LINES}
    assert len(layout.modules) > 50
    assert not over, over


def test_no_function_over_100_lines(layout):
    over = sorted((n, f"{os.path.relpath(p, ROOT)}:{name}") for n, p, name in layout.functions if n > MAX_FUNCTION_LINES)
    assert len(layout.functions) > 500
    assert not over, over


# ------------------------------------------------------------------------ docs/architecture.md
ARCH = os.path.join(ROOT, "docs", "architecture.md")
SRC = os.path.join(ROOT, "src", "specwarp")


def _md_table(text: str, first_header: str) -> list[list[str]]:
    """The rows of the markdown table whose header starts with ``first_header``."""
    lines = text.splitlines()
    start = next(i for i, ln in enumerate(lines) if ln.startswith(f"| {first_header} |"))
    rows = []
    for ln in lines[start + 2:]:
        if not ln.startswith("|"):
            break
        rows.append([c.strip() for c in ln.strip().strip("|").split("|")])
    return rows


def _layers() -> dict[str, int]:
    """{top-level module or package of specwarp: layer} from the page's layer table."""
    out = {}
    for layer, mods in _md_table(open(ARCH, encoding="utf-8").read(), "layer"):
        for m in re.findall(r"`([^`]+)`", mods):
            name = m.rstrip("/").removesuffix(".py")
            out["specwarp" if name == "__init__" else f"specwarp.{name}"] = int(layer)
    return out


def _top(module: str) -> str:
    """The top-level unit of a dotted module name: ``specwarp.client.taps`` -> ``specwarp.client``."""
    return ".".join(module.split(".")[:2])


def test_every_module_has_a_layer_and_imports_only_below_it(layout):
    layers = _layers()
    tops = {_top(m) for m in layout.modules}
    assert tops == set(layers), ("add each new module to docs/architecture.md's layer table (and its picture);"
                                 " in src/specwarp but not in the table:", sorted(tops - set(layers)),
                                 "in the table but not in src/specwarp:", sorted(set(layers) - tops))
    audit = _audit_module()
    wrong = []
    for dp, _dn, fn in os.walk(SRC):
        for f in fn:
            if not f.endswith(".py"):
                continue
            p = os.path.join(dp, f)
            rel = os.path.relpath(p, os.path.dirname(SRC)).replace(os.sep, ".")[:-3].removesuffix(".__init__")
            for node in ast.walk(ast.parse(open(p, encoding="utf-8").read())):
                for m in audit._imports(node, rel, p):
                    if m not in layout.modules or _top(m) == _top(rel):
                        continue
                    a, b = layers[_top(rel)], layers[_top(m)]
                    if b > a or (b == a and a > 0):
                        wrong.append(f"{rel} (layer {a}) imports {m} (layer {b})")
    assert not wrong, sorted(set(wrong))


def _named_rows(header: str) -> list[tuple[list[str], list[str]]]:
    """(files, names) of every row of a table of the page: the backticked paths ending in ``.py`` or
    ``/`` and the backticked identifiers of the row."""
    out = []
    for row in _md_table(open(ARCH, encoding="utf-8").read(), header):
        ticks = [t for cell in row for t in re.findall(r"`([^`]+)`", cell)]
        files = [t for t in ticks if t.endswith(".py") or t.endswith("/")]
        names = [re.sub(r"\(.*", "", t).split(".")[-1] for t in ticks if t not in files and re.fullmatch(r"[A-Za-z_][\w.]*(\(\))?", t)]
        out.append((files, names))
    return out


def _defined(path: str) -> set[str]:
    """Names defined in a module or a package: classes, functions, methods, module-level assignments."""
    paths = [path] if path.endswith(".py") else [os.path.join(dp, f) for dp, _dn, fn in os.walk(path) for f in fn if f.endswith(".py")]
    names = set()
    for p in paths:
        for node in ast.walk(ast.parse(open(p, encoding="utf-8").read())):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
                names.add(node.name)
            elif isinstance(node, (ast.Assign, ast.AnnAssign)):
                for t in node.targets if isinstance(node, ast.Assign) else [node.target]:
                    names.update(n.id for n in ast.walk(t) if isinstance(n, ast.Name))
    return names


@pytest.mark.parametrize("header", ["paper (Lochmann et al. 2014)", "type"])
def test_architecture_tables_name_real_files_and_names(header):
    rows = _named_rows(header)
    assert len(rows) >= 15, rows
    problems = []
    for files, names in rows:
        assert files, (header, names)
        for f in files:
            if not os.path.exists(os.path.join(SRC, f)):
                problems.append(f"{f}: no such file in src/specwarp")
        defined = set().union(*(_defined(os.path.join(SRC, f)) for f in files if os.path.exists(os.path.join(SRC, f))))
        problems += [f"{n}: not defined in {files}" for n in names if n not in defined and n not in {"D", "R", "T", "RR", "gd", "gn"}]
    assert not problems, problems
