"""The ``specwarp`` command line: one sub-command per module listed in :data:`COMMAND_MODULES`.

Each command module exposes ``register(sub)`` that adds its parser with :func:`add_command` (which
gives it the shared options ``--backend`` and ``--json``) and sets ``func=`` to a function taking
the parsed arguments and returning an exit code. Command modules import drjit / mitsuba lazily,
inside their functions. ``specwarp``, ``--help`` and ``--version`` alone build only the top-level
parser from :data:`COMMANDS` (no command module imported, no drjit, no NumPy); ``specwarp COMMAND
...`` (``--help`` included) imports only the module of COMMAND. A new command goes in both tables
(``tests/cli/test_help.py`` compares them with the full parser, help texts included).

This package is the only code that knows argparse: a command's ``func`` turns the parsed options
into a call of its area's functions with keyword arguments or a config dataclass (``ServerConfig``,
``ClientConfig``, ``SimConfig``, ``ViewerConfig``, ``Exposure``); no area takes a ``Namespace``.

Numeric options parse through the ``type=`` functions of :mod:`specwarp.cli.options` (ranges,
finite numbers, units like ``100ms`` and ``5%``; one error line naming the option, exit code 2);
``tests/cli/test_options.py`` walks every command's options and fails on a plain ``type=float``.
"""
from __future__ import annotations

import argparse
import importlib
import sys

from ..errors import SpecwarpError
from . import options

#: each command module and the commands its ``register(sub)`` adds, in the order of :data:`COMMANDS`
COMMAND_MODULES = {
    "specwarp.cli.doctor": ("doctor",),
    "specwarp.cli.render": ("scenes", "render"),
    "specwarp.cli.warp": ("warp",),
    "specwarp.cli.wire": ("encode", "decode", "inspect"),
    "specwarp.cli.apps": ("stereo", "multiview", "dof", "motion-blur"),
    "specwarp.cli.evaluate": ("demo", "eval", "bench"),
    "specwarp.cli.stream": ("serve", "client", "netem-proxy", "simulate"),
    "specwarp.cli.view": ("view",),
}

#: (command, one-line help) in the order the modules above register them: what ``specwarp --help``
#: lists without importing a command module (so it imports no drjit). tests/cli/test_help.py checks
#: that it matches the commands :func:`build_parser` registers, help text included.
COMMANDS = [
    ("doctor", "check the installation: backend, libLLVM, Dr.Jit/Mitsuba versions, and a tiny kernel"),
    ("scenes", "list the built-in scenes with a one-line description each"),
    ("render", "render a ray tree (EXR) and/or the ground-truth image of a view"),
    ("warp", "warp an RGBZ ray tree (.exr) to a new camera"),
    ("encode", "encode a ray tree (.exr) as a wire frame (.swt) and print its size against the paper's formula"),
    ("decode", "decode a wire frame (.swt) into a ray tree (.exr)"),
    ("inspect", "print a wire frame's header, planes and sizes (no decoding unless --verify)"),
    ("stereo", "both eyes of a stereo pair from one ray tree"),
    ("multiview", "N views on a line from one ray tree (light-field displays)"),
    ("dof", "thin-lens depth of field from one ray tree"),
    ("motion-blur", "camera motion blur from one ray tree"),
    ("demo", "the first thing to run: warp one ray tree of the pool along a head motion, naive vs ours vs ground truth"),
    ("eval", "scenes x motions x methods against ground truth: PSNR/SSIM/FLIP whole + specular, figures"),
    ("bench", "per-stage warp time (paper Table 1) vs naive warp, re-rendering and a memory-bandwidth floor"),
    ("serve", "stream ray trees rendered at each client's newest pose (WebSocket)"),
    ("client", "receive ray trees and warp the newest one to the current pose at display rate"),
    ("netem-proxy", "loopback WebSocket relay adding latency, jitter and loss"),
    ("simulate", "the streaming pipeline in one process on a simulated clock (none/naive/ours vs ground truth)"),
    ("view", "interactive viewer in the browser: drag the camera, see the warp at once (viser)"),
]

EPILOG = "Conventions: docs/conventions.md §3 (OpenGL camera, y-down pixels, ray-length depth). Docs: README.md"


def add_command(sub, name: str, *, help: str, description: str | None = None) -> argparse.ArgumentParser:
    """Add a sub-command with the shared options (``--backend``, ``--json``)."""
    p = sub.add_parser(
        name,
        help=help,
        description=description or help,
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog=EPILOG,
    )
    g = p.add_argument_group("shared options")
    g.add_argument(
        "--backend",
        choices=["auto", "llvm", "cuda"],
        default=None,
        help="compute backend: cuda when a GPU is usable, else llvm (CPU); default from $SPECWARP_BACKEND or auto",
    )
    g.add_argument("--json", action="store_true", help="print machine-readable JSON instead of tables")
    return p


def _top_parser() -> tuple[argparse.ArgumentParser, argparse._SubParsersAction]:
    from .. import __version__

    parser = options.Parser(
        prog="specwarp",
        description=(
            "specwarp: novel-view synthesis of rendered frames with correct mirror reflections and "
            "refractions. A server renders RGBZ ray trees (Mitsuba 3); the client warps every node "
            "with its own flow to a new camera and composites them (Lochmann et al. 2014)."
        ),
        epilog="Start with `specwarp demo`. Every command has --help.",
    )
    parser.add_argument("--version", action="version", version=f"specwarp {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=options.Parser)
    return parser, sub


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The full parser: every command module registers its command(s) and their options. With
    ``command``, only the module of that command registers; the other commands keep their place
    and help line but get no options (``specwarp warp ...`` imports ``cli.warp`` alone)."""
    parser, sub = _top_parser()
    helps = dict(COMMANDS)
    for mod, names in COMMAND_MODULES.items():
        if command is None or command in names:
            importlib.import_module(mod).register(sub)
        else:
            for name in names:
                sub.add_parser(name, help=helps[name])
    return parser


def build_top_parser() -> argparse.ArgumentParser:
    """The top-level parser alone (``specwarp``, ``--help``, ``--version``): the commands of
    :data:`COMMANDS` with their help lines but no options; imports no command module."""
    parser, sub = _top_parser()
    for name, help in COMMANDS:
        sub.add_parser(name, help=help)
    return parser


def _command_of(argv: list[str]) -> str | None:
    """The command named by ``argv``, or None: no command (only top-level options such as ``-h``,
    ``--help``, ``--version``, or nothing) or a word that is no command (argparse's error then)."""
    for a in argv:
        if not (a.startswith("-") and a not in ("-", "--")):
            return a if a in dict(COMMANDS) else None
    return None


def _top_level_only(argv: list[str]) -> bool:
    """No command named: only top-level options (``-h``, ``--help``, ``--version`` or none)."""
    return all(a.startswith("-") and a not in ("-", "--") for a in argv)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = build_top_parser() if _top_level_only(argv) else build_parser(_command_of(argv))
    try:
        args = parser.parse_args(argv)  # every option's validation (options.py): one line, exit 2
    except SystemExit as e:
        return int(e.code or 0) if not isinstance(e.code, str) else 2
    if not getattr(args, "func", None):
        parser.print_help()
        return 0
    try:
        if getattr(args, "backend", None):
            from .. import backend

            backend.init(None if args.backend == "auto" else args.backend)
        rc = args.func(args)
        return int(rc or 0)
    except SpecwarpError as e:
        print(f"specwarp {args.command}: error: {e}", file=sys.stderr)
        return 2
    except MemoryError:
        print(f"specwarp {args.command}: error: out of memory (try a smaller --width/--height)", file=sys.stderr)
        return 2
    except OSError as e:  # an environment failure no module turned into a SpecwarpError: still one line
        where = f"{e.filename}: " if getattr(e, "filename", None) else ""
        print(f"specwarp {args.command}: error: {where}{e.strerror or e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
