"""Long work shows progress also when its output is not a terminal (CI logs, pipes): a plain line
every few seconds (``SPECWARP_PROGRESS_INTERVAL``), not rich's live bar that draws nothing there."""
from __future__ import annotations

import io
import re
import subprocess
import sys
import time

from conftest import subprocess_env


def test_line_progress_prints_lines_while_a_step_takes_long():
    from specwarp.progress import LineProgress, Progress
    from rich.console import Console

    buf = io.StringIO()
    prog = Progress(console=Console(file=buf, force_terminal=False), interval=0.05)
    assert isinstance(prog, LineProgress)
    with prog:
        t = prog.add_task("render", total=3, step="")
        prog.update(t, description="pool / head", step="ours-gn")
        prog.advance(t)
        time.sleep(0.4)  # one slow step: the heartbeat keeps printing
    lines = [ln for ln in buf.getvalue().splitlines() if ln]
    assert len(lines) >= 3, lines
    # each line is "[specwarp <elapsed> s] <description>  <done>/<total>  <step>", parsed
    parsed = [re.fullmatch(r"\[specwarp (\d+) s\] (.+?)  (\d+)/(\d+)  (\S+)", ln) for ln in lines]
    assert all(parsed), lines
    assert {m.groups()[1:] for m in parsed} == {("pool / head", "1", "3", "ours-gn")}, lines
    secs = [int(m.group(1)) for m in parsed]
    assert secs == sorted(secs) and secs[-1] <= 5, secs  # elapsed time, never backwards


def test_render_cli_shows_progress_lines_when_stderr_is_a_pipe(tmp_path):
    env = subprocess_env()
    env["SPECWARP_PROGRESS_INTERVAL"] = "0.05"
    r = subprocess.run([sys.executable, "-m", "specwarp", "render", "pool", "--width", "64", "--height", "36", "--gi", "--spp", "32",
                        "-o", str(tmp_path / "t.exr")], capture_output=True, text=True, timeout=300, env=env)
    assert r.returncode == 0, r.stderr
    lines = [ln for ln in r.stderr.splitlines() if ln.startswith("[specwarp ")]
    assert lines, r.stderr
    assert all(re.match(r"\[specwarp \d+ s\] pool 64x36 depth 1\b", ln) for ln in lines), lines
    assert (tmp_path / "t.exr").is_file()
