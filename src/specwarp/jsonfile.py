"""Reading a small JSON file (a camera, a trajectory) with one-line errors that name the file."""
from __future__ import annotations

import json
import os


def read_json(path: str | os.PathLike, what: str, error: type[Exception], max_bytes: int, **loads):
    """The JSON value in the first ``max_bytes`` of ``path``; a file that cannot be read or is not valid
    JSON raises ``error("<path>: cannot read <what> file (...)")`` or ``error("<path>: not valid JSON (...)")``."""
    try:
        with open(path) as f:
            text = f.read(max_bytes)
    except OSError as e:
        raise error(f"{path}: cannot read {what} file ({e.strerror})") from None
    try:
        return json.loads(text, **loads)
    except json.JSONDecodeError as e:
        raise error(f"{path}: not valid JSON ({e.msg} at line {e.lineno})") from None
