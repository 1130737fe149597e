"""Every command a newcomer reads about in the README exists and has a --help (STYLE 15)."""
import pathlib
import re

import pytest

from specwarp.cli import build_parser

from cli_text import assert_help_documents, help_options, subparser, usage_prog

ROOT = pathlib.Path(__file__).resolve().parents[2]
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
    listed = assert_help_documents(out, subparser(parser, command), f"specwarp {command}", require_help=True)
    assert listed.get("--backend"), listed  # every command takes (and explains) the backend choice


def test_every_command_documents_every_option():
    """Not only the README's: every command's --help lists each of its options with a help text."""
    from specwarp.cli import COMMANDS

    parser = build_parser()
    for name, _ in COMMANDS:
        sub = subparser(parser, name)
        assert_help_documents(sub.format_help(), sub, f"specwarp {name}", require_help=True)


def test_top_level_help_matches_the_full_parser():
    """``specwarp --help`` is built from the static COMMANDS table (no command module imported); it
    must print exactly what the full parser prints, so the table cannot drift from the commands."""
    import argparse

    from specwarp.cli import COMMANDS, build_top_parser

    full = build_parser()
    (sub,) = [a for a in full._actions if isinstance(a, argparse._SubParsersAction)]
    assert COMMANDS == [(a.dest, a.help) for a in sub._choices_actions]
    assert build_top_parser().format_help() == full.format_help()


def test_help_imports_no_drjit():
    """``specwarp --help`` (and a bare ``specwarp``) print the command list without importing
    drjit, mitsuba or any command module; a command's own --help still builds its full parser."""
    import subprocess
    import sys

    from conftest import subprocess_env

    code = ("import sys\nfrom specwarp.cli import main\nrc = main(sys.argv[1:])\n"
            "print('LOADED', sorted(m for m in ('drjit', 'mitsuba', 'specwarp.client', 'specwarp.server')"
            " if m in sys.modules), rc)")
    for args in (["--help"], [], ["--version"]):
        r = subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True, timeout=120,
                           env=subprocess_env())
        assert r.returncode == 0, r.stderr[-2000:]
        assert "LOADED [] 0" in r.stdout, r.stdout[-2000:]
        assert ("specwarp 0." if args == ["--version"] else "netem-proxy") in r.stdout, r.stdout[-2000:]
    r = subprocess.run([sys.executable, "-c", code, "warp", "--help"], capture_output=True, text=True, timeout=120,
                       env=subprocess_env())
    assert r.returncode == 0, r.stderr[-2000:]
    # the lazily built parser prints the full warp parser's page: the same options, the same help texts
    page = r.stdout.split("\nLOADED ")[0]
    full = subparser(build_parser(), "warp")
    assert_help_documents(page, full, "specwarp warp")
    assert {k: v for k, v in help_options(page).items() if k.startswith("-")} == \
        {k: v for k, v in help_options(full.format_help()).items() if k.startswith("-")}


def test_every_command_help_imports_no_drjit():
    """``specwarp COMMAND --help`` builds the full parser (every command module registers) but runs
    no command: drjit, mitsuba and the renderer / client packages stay unimported, for all commands
    (one fresh interpreter; modules only accumulate, so one check at the end covers every call)."""
    import subprocess
    import sys

    from conftest import subprocess_env

    from specwarp.cli import COMMANDS

    code = ("import contextlib, io, json, sys\nfrom specwarp.cli import main\nrcs, outs = {}, {}\n"
            "for c in sys.argv[1:]:\n"
            "    buf = io.StringIO()\n"
            "    with contextlib.redirect_stdout(buf):\n"
            "        rcs[c] = main([c, '--help'])\n"
            "    outs[c] = buf.getvalue()\n"
            "heavy = ('drjit', 'mitsuba', 'specwarp.client', 'specwarp.server.renderer', 'specwarp.streaming.server')\n"
            "print(json.dumps({'rc': rcs, 'out': outs, 'loaded': sorted(m for m in heavy if m in sys.modules)}))")
    names = [n for n, _ in COMMANDS]
    r = subprocess.run([sys.executable, "-c", code, *names], capture_output=True, text=True, timeout=300,
                       env=subprocess_env())
    assert r.returncode == 0, r.stderr[-2000:]
    import json

    doc = json.loads(r.stdout.strip().splitlines()[-1])
    assert doc["loaded"] == [], doc["loaded"]
    assert doc["rc"] == {n: 0 for n in names}
    for n in names:
        assert usage_prog(doc["out"][n]) == f"specwarp {n}", doc["out"][n][:500]
        assert help_options(doc["out"][n]).get("--backend"), doc["out"][n][:500]


def test_one_command_parser_matches_the_full_parser():
    """``main`` builds, for ``specwarp COMMAND ...``, the parser with COMMAND's module alone
    (:data:`COMMAND_MODULES`): each command's sub-parser there is the full parser's (same help,
    same actions and defaults), the top-level help is unchanged, and the other modules' commands
    have no options, so the table cannot name a command in the wrong module."""
    import argparse

    from specwarp.cli import COMMAND_MODULES, COMMANDS

    def subparsers(p):
        (sub,) = [a for a in p._actions if isinstance(a, argparse._SubParsersAction)]
        return sub.choices

    def actions(p):
        return [(a.dest, a.option_strings, a.default, a.required, a.nargs, a.choices, a.help) for a in p._actions]

    full = build_parser()
    assert [n for names in COMMAND_MODULES.values() for n in names] == [n for n, _ in COMMANDS]
    for names in COMMAND_MODULES.values():
        for name in names:
            one = build_parser(name)
            assert one.format_help() == full.format_help()
            for other, p in subparsers(one).items():
                if other in names:
                    assert p.format_help() == subparsers(full)[other].format_help()
                    assert actions(p) == actions(subparsers(full)[other])
                    assert p.get_default("func") is subparsers(full)[other].get_default("func")
                else:
                    assert p.get_default("func") is None and [a.dest for a in p._actions] == ["help"]
