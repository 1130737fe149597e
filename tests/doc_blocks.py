"""Running a Markdown page's "## Python API" block as written, in a fresh interpreter (the README's
and docs/client.md's block tests): the block, then a check that prints one ``RESULT {json}`` line."""
from __future__ import annotations

import json
import os
import re
import subprocess
import sys

from conftest import subprocess_env

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def python_block(path: str, heading: str = "Python API") -> str:
    """The ```python block right under ``## heading`` of the Markdown file ``path``."""
    text = open(path, encoding="utf-8").read()
    m = re.search(rf"^## {re.escape(heading)}\n+```python\n(.*?)^```", text, re.S | re.M)
    assert m, f"{os.path.relpath(path, ROOT)} has no '## {heading}' python block"
    return m.group(1)


def run_for_result(code: str, timeout: float = 300) -> dict:
    """Run ``code`` with ``python -c`` from this checkout; the JSON of the one line it prints as ``RESULT ...``."""
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=timeout,
                       env=subprocess_env())
    assert r.returncode == 0, r.stderr[-3000:]
    lines = [ln for ln in r.stdout.splitlines() if ln.startswith("RESULT ")]
    assert len(lines) == 1, r.stdout[-2000:]
    return json.loads(lines[0][len("RESULT "):])
