"""libLLVM discovery and backend choice (docs/conventions.md §2, §8)."""
import json
import os
import pathlib

import pytest

from conftest import run_cli
from specwarp import _llvm

ROOT = pathlib.Path(__file__).resolve().parents[1]


def test_version_parsing():
    assert _llvm._version_of("/x/libLLVM.so.23.1") == 23
    assert _llvm._version_of("/usr/lib/x86_64-linux-gnu/libLLVM-15.so.1") == 15
    assert _llvm._version_of("/usr/lib/llvm-19/lib/libLLVM.so") == 19


def test_a_working_libllvm_was_found():
    assert _llvm.path is not None, _llvm.INSTALL_HINT
    v = _llvm._version_of(_llvm.path)
    assert v is None or v >= _llvm.MIN_LLVM


def test_doctor_reports_backend_and_llvm():
    r = run_cli("doctor", "--json", "--backend", "llvm")
    assert r.returncode == 0, r.stderr
    info = json.loads(r.stdout)
    assert info["backend"] == "llvm" and info["ok"] is True
    assert int(info["llvm_version"].split(".")[0]) >= 16


def _env_run(extra):
    import subprocess
    import sys

    from conftest import subprocess_env

    env = subprocess_env()
    env.update(extra)
    return subprocess.run([sys.executable, "-m", "specwarp", "doctor"], capture_output=True, text=True, env=env, timeout=120)


def test_user_libllvm_path_that_does_not_exist_is_a_clear_error():
    r = _env_run({"DRJIT_LIBLLVM_PATH": "/nonexistent/libLLVM.so.99", "SPECWARP_BACKEND": "llvm"})
    assert r.returncode == 2
    assert "does not exist" in r.stderr and "Traceback" not in r.stderr


@pytest.mark.skipif(not os.path.exists("/usr/lib/x86_64-linux-gnu/libLLVM-15.so.1"), reason="needs Debian's libLLVM 15")
def test_user_libllvm_15_is_refused_with_the_fix():
    r = _env_run({"DRJIT_LIBLLVM_PATH": "/usr/lib/x86_64-linux-gnu/libLLVM-15.so.1", "SPECWARP_BACKEND": "llvm"})
    assert r.returncode == 2
    assert "karellen-llvm-core" in r.stderr and "Traceback" not in r.stderr


def test_bad_backend_name():
    r = _env_run({"SPECWARP_BACKEND": "opengl"})
    assert r.returncode == 2 and "SPECWARP_BACKEND" in r.stderr


def _commands(path) -> list[list[str]]:
    """The shell commands of a script (comments and blank lines dropped), each split as the shell does."""
    import shlex

    return [shlex.split(ln, comments=True) for ln in path.read_text().splitlines() if shlex.split(ln, comments=True)]


def test_readme_commands_are_the_ones_ci_runs():
    """The README's two commands are what CI runs: its "Two commands" section holds exactly two bash
    blocks, the main job (install the checkout, run the demo) and ``./scripts/test.sh``; ``.ci/run``
    ends by exec-ing that script, and the script ends by exec-ing pytest with the caller's arguments
    and the slowest-test report (``--durations``) that CI output records."""
    import re
    import shlex

    readme = (ROOT / "README.md").read_text()
    section = re.search(r"^## Two commands\n(.*?)^## ", readme, re.S | re.M).group(1)
    blocks = re.findall(r"^```bash\n(.*?)^```", section, re.S | re.M)
    assert len(blocks) == 2, blocks
    main_job = [shlex.split(c) for c in blocks[0].strip().split("&&")]
    assert main_job[0][:3] == ["python3", "-m", "venv"], main_job  # a fresh venv ...
    venv = main_job[0][3]
    assert main_job[1:] == [[f"{venv}/bin/pip", "install", "-e", "."], [f"{venv}/bin/specwarp", "demo"]], main_job
    assert shlex.split(blocks[1]) == ["./scripts/test.sh"], blocks[1]
    assert _commands(ROOT / ".ci" / "run")[-1] == ["exec", "./scripts/test.sh"]
    last = _commands(ROOT / "scripts" / "test.sh")[-1]
    assert last[:4] == ["exec", ".venv/bin/python", "-m", "pytest"] and last[-1] == "$@", last
    assert any(re.fullmatch(r"--durations=\d+", a) for a in last), last


def test_heap_arrays_threshold(monkeypatch):
    """``specwarp._malloc.configure`` sets glibc's mmap threshold on Linux (mallopt returns 1)
    and leaves it alone when ``$SPECWARP_HEAP_ARRAYS`` is 0."""
    import sys

    from specwarp import _malloc

    monkeypatch.setenv(_malloc.ENV_VAR, "0")
    assert _malloc.configure() is False
    monkeypatch.delenv(_malloc.ENV_VAR)
    assert _malloc.configure() is sys.platform.startswith("linux")
