"""Shared fixtures. ``specwarp`` is imported first so that libLLVM is configured before drjit."""
from __future__ import annotations

import os
import sys

import specwarp  # noqa: F401  (configures DRJIT_LIBLLVM_PATH)
import pytest

SRC = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "src")


@pytest.fixture(scope="session")
def backend_name() -> str:
    from specwarp import backend

    return backend.init(os.environ.get("SPECWARP_BACKEND") or None)


def subprocess_env() -> dict:
    """Environment for running ``python -m specwarp`` from this checkout in a subprocess."""
    env = dict(os.environ)
    env["PYTHONPATH"] = SRC + os.pathsep + env.get("PYTHONPATH", "")
    return env


def run_cli(*args: str, timeout: float = 300):
    import subprocess

    return subprocess.run(
        [sys.executable, "-m", "specwarp", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        env=subprocess_env(),
    )
