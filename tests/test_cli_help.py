"""Every command a newcomer reads about in the README exists and has a --help (STYLE 15)."""
import pathlib
import re

import pytest

from specwarp.cli import build_parser

ROOT = pathlib.Path(__file__).resolve().parents[1]
README_COMMANDS = sorted(set(re.findall(r"(?:^|/)specwarp ([a-z-]+)", (ROOT / "README.md").read_text(), re.M)))


def test_readme_lists_commands():
    assert {"demo", "render", "warp", "encode", "serve", "eval", "bench"} <= set(README_COMMANDS)


@pytest.mark.parametrize("command", README_COMMANDS)
def test_every_readme_command_has_help(command, capsys):
    parser = build_parser()
    with pytest.raises(SystemExit) as e:
        parser.parse_args([command, "--help"])
    assert e.value.code == 0
    out = capsys.readouterr().out
    assert f"specwarp {command}" in out and "--backend" in out
