#!/usr/bin/env bash
# Set up a virtual environment in .venv (if needed) and run the whole test suite.
# This is the README's test command; .ci/run calls this very script.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
[ -x .venv/bin/python ] || "$PY" -m venv .venv
.venv/bin/python -m pip install -q --upgrade pip
.venv/bin/python -m pip install -q -e '.[test,viewer,cluster]'  # cluster: Ray, for tests/test_cluster.py
# the viewer's browser test drives Debian's Chromium through playwright (playwright's own browser
# download cannot work offline)
command -v chromium >/dev/null || (apt-get update -q && apt-get install -y -q chromium) || echo "chromium: not installed; the viewer's browser test will skip" >&2
# --durations=20: the CI log lists the twenty slowest tests (setup, call and teardown each)
exec .venv/bin/python -m pytest -q --durations=20 "$@"
