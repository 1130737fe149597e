"""Parse what the CLI prints, so tests check values instead of the presence of words: rich's boxed
tables (``specwarp encode`` / ``inspect`` / ``demo``), markdown tables (results.md, quality.md), HTML
tables (index.html) and argparse's ``--help`` pages."""
from __future__ import annotations

import re

#: the vertical rules rich draws between cells (light and heavy boxes)
_BARS = "│┃"
_TOP_OR_MIDDLE = "┌┏├┡┢┣╞╟"


def rich_tables(text: str) -> list[list[list[str]]]:
    """Every boxed table in ``text`` as a list of rows, each a list of stripped cell strings
    (header rows included, ruling lines dropped); a table ends at its bottom rule or at any line
    that is not part of a box."""
    tables: list[list[list[str]]] = []
    cur: list[list[str]] = []
    for line in text.splitlines():
        s = line.strip()
        if s and s[0] in _BARS and s[-1] in _BARS:  # a row: cells between the bars
            cur.append([c.strip() for c in re.split(f"[{_BARS}]", s)[1:-1]])
            continue
        if s and s[0] in _TOP_OR_MIDDLE:  # a ruling line inside or atop the box
            continue
        if cur:  # the bottom rule, or text after the box
            tables.append(cur)
            cur = []
    if cur:
        tables.append(cur)
    return tables


def field_table(text: str, index: int = 0) -> dict[str, str]:
    """The ``index``-th two-column (field, value) table of ``text`` as a dict."""
    rows = rich_tables(text)[index]
    assert all(len(r) == 2 for r in rows), rows
    return {k: v for k, v in rows}


def md_tables(text: str) -> list[list[list[str]]]:
    """Every markdown pipe table in ``text`` as a list of rows (the header first, the ``|---|``
    rule dropped), cells stripped of spaces and ``**`` emphasis."""
    tables: list[list[list[str]]] = []
    cur: list[list[str]] = []
    for line in text.splitlines():
        s = line.strip()
        if s.startswith("|") and s.endswith("|"):
            cells = [c.strip().replace("**", "") for c in s[1:-1].split("|")]
            if not all(re.fullmatch(r":?-+:?", c) for c in cells):
                cur.append(cells)
            continue
        if cur:
            tables.append(cur)
            cur = []
    if cur:
        tables.append(cur)
    return tables


def html_tables(page: str) -> list[list[list[str]]]:
    """Every ``<table>`` of an HTML page as rows of cell texts (``th`` and ``td``, tags inside a cell
    dropped, whitespace collapsed)."""
    from html.parser import HTMLParser

    class _P(HTMLParser):
        def __init__(self):
            super().__init__()
            self.tables, self.cell = [], None

        def handle_starttag(self, tag, attrs):
            if tag == "table":
                self.tables.append([])
            elif tag == "tr" and self.tables:
                self.tables[-1].append([])
            elif tag in ("td", "th"):
                self.cell = []

        def handle_endtag(self, tag):
            if tag in ("td", "th") and self.cell is not None:
                self.tables[-1][-1].append(" ".join("".join(self.cell).split()))
                self.cell = None

        def handle_data(self, data):
            if self.cell is not None:
                self.cell.append(data)

    p = _P()
    p.feed(page)
    return p.tables


def help_options(text: str) -> dict[str, str]:
    """argparse ``--help`` output -> {name: help text} for every argument it lists (options by each
    of their strings, e.g. both ``-o`` and ``--output``; positionals by their metavar), the usage
    block skipped; continuation lines joined."""
    out: dict[str, str] = {}
    key = None
    body = text.split("\n\n", 1)[1] if "\n\n" in text else ""
    for line in body.splitlines():
        m = re.match(r"^  (\S.*?)(?:\s{2,}(\S.*))?$", line)
        if m:
            names = [n.split(" ")[0] for n in m.group(1).split(", ")]
            for n in names:
                out[n] = (m.group(2) or "").strip()
            key = names
        elif key and line.startswith("   ") and line.strip():
            for n in key:
                out[n] = (out[n] + " " + line.strip()).strip()
        else:
            key = None
    return out


def parser_options(parser) -> dict[str, str]:
    """{option string: help} of an argparse parser's own arguments (the ones ``--help`` must list)."""
    import argparse

    return {o: a.help or "" for a in parser._actions if a.help != argparse.SUPPRESS for o in a.option_strings}


def subparser(parser, command: str):
    """The sub-parser of ``command`` in the top-level ``specwarp`` parser."""
    import argparse

    (sub,) = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    return sub.choices[command]


def assert_help_documents(text: str, parser, prog: str, require_help: bool = False) -> dict[str, str]:
    """``text`` is ``prog``'s help: its usage names ``prog`` and it lists every option of ``parser``;
    with ``require_help`` each long option also has a non-empty help text. Returns the parsed
    {option: help}."""
    assert usage_prog(text) == prog, text[:300]
    listed = help_options(text)
    expected = parser_options(parser)
    assert expected, prog
    missing = sorted(o for o in expected if o not in listed)
    undocumented = sorted(o for o in expected if require_help and o in listed and not listed[o] and o.startswith("--"))
    assert not missing and not undocumented, (prog, "not listed:", missing, "no help text:", undocumented)
    return listed


def help_commands(text: str) -> dict[str, str]:
    """The top-level ``--help`` page's command list -> {command: its one-line description}."""
    out: dict[str, str] = {}
    key = None
    for line in text.splitlines():
        m = re.match(r"^    ([a-z][a-z-]*)(?:\s{2,}(\S.*))?$", line)
        if m:
            key = m.group(1)
            out[key] = (m.group(2) or "").strip()
        elif key and line.startswith("     ") and line.strip():
            out[key] = (out[key] + " " + line.strip()).strip()
        else:
            key = None
    return out


def usage_prog(text: str) -> str:
    """The program name of the usage line (``usage: specwarp render [-h] ...`` -> ``specwarp render``)."""
    m = re.match(r"usage: (\S+(?: [a-z][a-z-]*)?)", text.strip())
    assert m, text[:200]
    return m.group(1)
