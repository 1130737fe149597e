"""The docs are reference pages that hold together: every relative link of README.md and docs/*.md
points at a file of the checkout and, where it names an anchor, at a heading of that page (GitHub's
anchor rule); no page names a path of one machine (/work/..., /tmp/..., /root/..., /home/...)."""
from __future__ import annotations

import glob
import os
import re

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PAGES = sorted([os.path.join(ROOT, "README.md")] + glob.glob(os.path.join(ROOT, "docs", "*.md")))
LINK = re.compile(r"\[[^\]]*\]\(([^)\s]+)\)")
MACHINE_PATH = re.compile(r"(?<![\w.~-])/(work|tmp|root|home)/")


def anchors(path: str) -> set[str]:
    """GitHub's anchors of a page's headings: lower case, punctuation dropped, spaces -> '-', repeats
    numbered -1, -2, ..."""
    out, seen = set(), {}
    in_code = False
    for line in open(path, encoding="utf-8"):
        if line.startswith("```"):
            in_code = not in_code
        if in_code or not re.match(r"#{1,6} ", line):
            continue
        text = re.sub(r"[`*]", "", line.lstrip("#").strip())
        slug = re.sub(r"[^\w\- ]", "", text.lower()).replace(" ", "-")
        n = seen.get(slug, 0)
        seen[slug] = n + 1
        out.add(slug if n == 0 else f"{slug}-{n}")
    return out


def test_anchor_rule_on_known_headings(tmp_path):
    page = tmp_path / "p.md"
    page.write_text("# Speed (issue 13: a 2-core AMD EPYC)\n## `specwarp eval`\n## Tests\n## Tests\n```\n# not a heading\n```\n")
    assert anchors(str(page)) == {"speed-issue-13-a-2-core-amd-epyc", "specwarp-eval", "tests", "tests-1"}


@pytest.mark.parametrize("page", PAGES, ids=lambda p: os.path.relpath(p, ROOT))
def test_relative_links_resolve(page):
    text = open(page, encoding="utf-8").read()
    text = re.sub(r"```.*?```", "", text, flags=re.S)  # links inside code blocks are code
    broken = []
    for target in LINK.findall(text):
        if re.match(r"[a-z]+:", target):  # http:, https:, mailto:
            continue
        path, _, anchor = target.partition("#")
        dest = os.path.normpath(os.path.join(os.path.dirname(page), path)) if path else page
        if not os.path.exists(dest):
            broken.append(f"{target}: no file {os.path.relpath(dest, ROOT)}")
        elif anchor and dest.endswith(".md") and anchor not in anchors(dest):
            broken.append(f"{target}: no heading '#{anchor}' in {os.path.relpath(dest, ROOT)}")
    assert not broken, broken


@pytest.mark.parametrize("page", PAGES, ids=lambda p: os.path.relpath(p, ROOT))
def test_no_machine_paths(page):
    hits = [f"line {i}: {ln.strip()[:100]}" for i, ln in enumerate(open(page, encoding="utf-8"), 1) if MACHINE_PATH.search(ln)]
    assert not hits, hits
