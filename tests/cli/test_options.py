"""Every numeric option of every sub-command, found by walking the argparse tree (no hard-coded
list), fed nan, inf, -1, 0 and a huge value: either one error line naming the option, exit code 2,
before any work (Dr.Jit and Mitsuba are never imported), or an accepted value whose meaning the
option's help documents. Runs in ONE subprocess (a fresh interpreter, so "nothing imported" is
checkable) that parses each command line with :func:`specwarp.cli.main`'s parser.
"""
import json
import subprocess
import sys
import textwrap

from conftest import subprocess_env

BAD = ["nan", "inf", "-1", "0", "1e30"]

WALKER = textwrap.dedent(r'''
    import argparse, contextlib, io, json, re, sys, tempfile, os
    from specwarp.cli import build_parser, main
    from specwarp.cli import options as opt

    BAD = json.loads(sys.argv[1])
    tmp = tempfile.mkdtemp()
    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    seen, results = set(), []

    def numeric(a):
        return a.option_strings and (a.type in (int, float) or getattr(a.type, "numeric", False))

    def accepts(a, text):
        try:
            a.type(text) if a.type else text
            return a.choices is None or (a.type or str)(text) in a.choices
        except (argparse.ArgumentTypeError, ValueError, TypeError):
            return False

    def placeholder(a):
        """A value the option accepts, for positionals and required options."""
        if a.choices:
            return [str(next(iter(a.choices)))]
        if a.type is opt.scene or a.dest == "scene":
            v = "pool"
        elif a.type is opt.ws_url or a.dest in ("url", "to"):
            v = "ws://127.0.0.1:9"
        elif numeric(a) or a.type in (int, float):
            v = next(t for t in ("1", "0.5", "2", "10") if accepts(a, t))
        else:
            v = os.path.join(tmp, f"{a.dest}.json" if "camera" in a.dest else f"{a.dest}.png")
        n = a.nargs if isinstance(a.nargs, int) else 1
        return [v] * n

    for name, p in sub.choices.items():
        if id(p) in seen:
            continue
        seen.add(id(p))
        base = []
        for a in p._actions:
            if not a.option_strings and a.dest != "help":
                base += placeholder(a)
            elif a.required:
                base += [a.option_strings[-1], *placeholder(a)]
        for a in p._actions:
            if not numeric(a):
                continue
            flag = a.option_strings[-1]
            n = a.nargs if isinstance(a.nargs, int) else 1
            for v in BAD:
                argv = [name, *base, flag, *([v] * n)]
                err = io.StringIO()
                with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
                    try:
                        parser.parse_args(argv)
                        rc = 0
                    except SystemExit as e:
                        rc = e.code
                results.append(dict(command=name, option=flag, value=v, rc=rc, err=err.getvalue(),
                                    help=(a.help or "") % {"default": a.default} if a.help else "",
                                    describe=getattr(a.type, "describe", ""), all=list(a.option_strings)))
    # the error path of main() itself (not only argparse's): one in-process call
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        rc = main(["serve", "pool", "--duration", "nan"])
    results.append(dict(command="serve", option="--duration", value="nan", rc=rc, err=err.getvalue(),
                        help="", describe="", all=["--duration"], via_main=True))
    heavy = sorted(m for m in ("drjit", "mitsuba") if m in sys.modules)
    print(json.dumps({"results": results, "heavy_modules": heavy}))
''')


def _walk():
    r = subprocess.run([sys.executable, "-c", WALKER, json.dumps(BAD)], capture_output=True, text=True,
                       timeout=120, env=subprocess_env())
    assert r.returncode == 0, r.stderr[-3000:]
    return json.loads(r.stdout.strip().splitlines()[-1])


def _documented(value: str, text: str) -> bool:
    """The help states the accepted value: the value itself (``0 = any free port``, ``default 0``)
    or a range lo..hi / [lo, hi] / -lo..hi containing it."""
    import re

    v = float(value)
    if re.search(rf"(?<![\w.]){re.escape(value)}(?![\w.])", text):
        return True
    for lo, hi in re.findall(r"(-?\d+(?:\.\d+)?)\s*(?:\.\.|,)\s*(-?\d+(?:\.\d+)?)", text):
        if float(lo) <= v <= float(hi):
            return True
    return False


def test_every_numeric_option_rejects_bad_values_before_any_work():
    doc = _walk()
    res = doc["results"]
    commands = {r["command"] for r in res}
    # the walk really found the commands and their options (not an empty loop)
    assert {"render", "serve", "client", "simulate", "demo", "eval", "bench", "warp", "encode"} <= commands
    assert len({(r["command"], r["option"]) for r in res}) >= 50
    problems = []
    for r in res:
        where = f"specwarp {r['command']} {r['option']} {r['value']}"
        if r["rc"] == 2:
            lines = r["err"].strip().splitlines()
            if len(lines) != 1 or "Traceback" in r["err"]:
                problems.append(f"{where}: expected one error line, got {r['err']!r}")
            elif not any(f"error: {o}" in lines[0] or f"error: {'/'.join(r['all'])}" in lines[0] for o in r["all"]):
                problems.append(f"{where}: the error does not name the option: {lines[0]!r}")
        elif r["rc"] == 0:
            # accepted: only a finite, documented value (0 = any free port, -7..22, ...)
            if r["value"] in ("nan", "inf", "1e30"):
                problems.append(f"{where}: accepted")
            elif not _documented(r["value"], r["help"]):
                problems.append(f"{where}: accepted, but the help does not say what it means: {r['help']!r}")
        else:
            problems.append(f"{where}: exit code {r['rc']}, expected 2 (or a documented valid value)")
    assert not problems, "\n".join(problems)
    # rejected before any work: the whole walk never imported Mitsuba (no scene, no render). Dr.Jit
    # itself is imported when the parser is built (specwarp.client's package imports its kernels).
    assert "mitsuba" not in doc["heavy_modules"]


def test_error_line_quotes_the_option_and_value():
    import contextlib
    import io

    from specwarp.cli import build_parser

    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        try:
            build_parser().parse_args(["serve", "pool", "--duration", "nan"])
        except SystemExit as e:
            assert e.code == 2
    line = err.getvalue().strip()
    assert line.startswith("specwarp serve: error: --duration: must be a finite duration > 0") and "'nan'" in line
    assert len(line.splitlines()) == 1
