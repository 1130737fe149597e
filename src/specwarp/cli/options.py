"""One validation layer for command-line options, shared by every command.

Every numeric option of every sub-command parses through one of the ``type=`` functions here, so a
bad value is refused by argparse *before any work* with one line naming the option as typed::

    specwarp serve: error: --duration: must be a finite number > 0, got 'nan'

and exit code 2 (:class:`Parser` prints that single line instead of argparse's usage block).

    from specwarp.cli import options as opt
    p.add_argument("--fps", type=opt.real(gt=0, le=240), default=10.0)
    p.add_argument("--width", type=opt.pixels, default=640)          # the one size rule
    p.add_argument("--depth", type=opt.integer(1, 4), default=1)
    p.add_argument("--duration", type=opt.seconds(gt=0))             # 2, 2s, 1500ms
    p.add_argument("--latency", type=opt.seconds(ge=0, unit="ms"))    # 100ms, 0.1s, 100 (= ms)
    p.add_argument("--drop", type=opt.fraction)                      # 5%, 0.05

Each function carries ``numeric = True`` and ``describe`` (the accepted range in words), which
``tests/cli/test_options.py`` uses to walk every option of every command with nan, inf, -1, 0 and
a huge value. Image sizes: :data:`MAX_SIDE` per side for every command, and a memory estimate
against the available memory before anything is allocated (:mod:`specwarp.memory`).
"""
from __future__ import annotations

import argparse
import math
import re

#: The one per-side image size limit of every command (render, warp, serve, simulate, demo, eval,
#: bench, ...). Whether a size also fits in memory is checked by :func:`specwarp.memory.check`.
MAX_SIDE = 16384

#: The longest duration (seconds) a command accepts: ``--duration``, ``--idle-timeout`` (one year).
MAX_SECONDS = 365 * 86400.0

_NUM = r"[+-]?(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][+-]?[0-9]+)?|[+-]?(?:nan|inf|infinity)"
_UNITS = {"s": 1.0, "ms": 1e-3, "us": 1e-6}


class Parser(argparse.ArgumentParser):
    """An ArgumentParser whose errors are ONE line on stderr (no usage block), exit code 2."""

    def error(self, message: str):  # noqa: D401 - argparse API
        m = re.match(r"argument ([^:]+): (.*)", message, re.S)
        if m:  # "argument --duration: ..." -> "--duration: ..."; "-o/--output" stays as argparse names it
            message = f"{m.group(1)}: {m.group(2)}"
        message = " ".join(message.split())
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def _fmt(x: float) -> str:
    return str(int(x)) if float(x).is_integer() and abs(x) < 1e15 else f"{x:g}"


def _bounds_text(gt=None, ge=None, lt=None, le=None) -> str:
    lo = f"> {_fmt(gt)}" if gt is not None else (f">= {_fmt(ge)}" if ge is not None else "")
    hi = f"< {_fmt(lt)}" if lt is not None else (f"<= {_fmt(le)}" if le is not None else "")
    return " and ".join(t for t in (lo, hi) if t)


def _in_bounds(v: float, gt=None, ge=None, lt=None, le=None) -> bool:
    return ((gt is None or v > gt) and (ge is None or v >= ge) and (lt is None or v < lt) and (le is None or v <= le))


def integer(lo: int | None = None, hi: int | None = None, *, zero: str | None = None):
    """An integer in ``[lo, hi]``; ``zero="meaning"`` also accepts 0 (documented: e.g. "off")."""
    rng = f"[{lo}, {hi}]" if lo is not None and hi is not None else (f">= {lo}" if lo is not None else f"<= {hi}")
    what = f"an integer in {rng}" + (f" (or 0: {zero})" if zero else "")

    def conv(text: str) -> int:
        s = str(text).strip()
        if not re.fullmatch(r"[+-]?[0-9]+", s):
            raise argparse.ArgumentTypeError(f"must be {what}, got {text!r}")
        v = int(s)
        if zero and v == 0:
            return 0
        if (lo is not None and v < lo) or (hi is not None and v > hi):
            raise argparse.ArgumentTypeError(f"must be {what}, got {text!r}")
        return v

    conv.numeric, conv.describe, conv.__name__ = True, what, "integer"
    return conv


def real(*, gt=None, ge=None, lt=None, le=None, zero: str | None = None):
    """A finite float within the bounds; ``zero="meaning"`` also accepts 0."""
    b = _bounds_text(gt, ge, lt, le)
    what = "a finite number" + (f" {b}" if b else "") + (f" (or 0: {zero})" if zero else "")

    def conv(text: str) -> float:
        s = str(text).strip()
        if not re.fullmatch(_NUM, s, re.I):
            raise argparse.ArgumentTypeError(f"must be {what}, got {text!r}")
        return _checked(float(s), text, what, zero, (gt, ge, lt, le))

    conv.numeric, conv.describe, conv.__name__ = True, what, "number"
    return conv


def _checked(v: float, text: str, what: str, zero, bounds) -> float:
    """``v`` if finite and within ``bounds`` (gt, ge, lt, le), 0 where 0 has a documented meaning."""
    if zero and v == 0:
        return 0.0
    if not math.isfinite(v) or not _in_bounds(v, *bounds):
        raise argparse.ArgumentTypeError(f"must be {what}, got {text!r}")
    return v


def seconds(*, gt=None, ge=None, lt=None, le=None, unit: str = "s", zero: str | None = None):
    """A duration: ``2``, ``2s``, ``1500ms``, ``250us`` -> seconds (float). A bare number is in
    ``unit`` (``s``, or ``ms`` for network latencies). Bounds are in seconds."""
    b = _bounds_text(*(None if x is None else x / _UNITS[unit] for x in (gt, ge, lt, le)))
    eg = "100ms, 0.1s or 100" if unit == "ms" else "2, 2s or 1500ms"
    what = ("a finite duration" + (f" {b} {unit}" if b else "") + f" (like {eg})"
            + (f" (or 0: {zero})" if zero else ""))

    def conv(text: str) -> float:
        s = str(text).strip()
        m = re.fullmatch(rf"({_NUM})\s*(ms|s|us)?", s, re.I)
        if not m:
            raise argparse.ArgumentTypeError(f"must be {what}, got {text!r}")
        return _checked(float(m.group(1)) * _UNITS[(m.group(2) or unit).lower()], text, what, zero,
                        (gt, ge, lt, le))

    conv.numeric, conv.describe, conv.__name__ = True, what, "duration"
    return conv


def _fraction(text: str) -> float:
    s = str(text).strip()
    m = re.fullmatch(rf"({_NUM})\s*(%?)", s, re.I)
    what = "a percentage like 5% or a fraction like 0.05, in [0, 100%]"
    if not m:
        raise argparse.ArgumentTypeError(f"must be {what}, got {text!r}")
    v = float(m.group(1)) / (100.0 if m.group(2) else 1.0)
    if not math.isfinite(v) or not 0.0 <= v <= 1.0:
        raise argparse.ArgumentTypeError(f"must be {what}, got {text!r}")
    return v


_fraction.numeric, _fraction.describe = True, "a percentage like 5% or a fraction like 0.05, in [0, 100%]"
fraction = _fraction

#: An image side in pixels: the one rule of every command.
pixels = integer(1, MAX_SIDE)
pixels.__name__ = "pixels"

#: A TCP port; 0 = any free port.
port = integer(0, 65535)

#: A seed of a random stream.
seed = integer(0, 2**32 - 1)


def network_spec(text: str) -> str:
    """``--simulate-network latency=120ms,jitter=30ms,drop=5%,seed=1``: validated here, returned as given."""
    from ..streaming.netsim import NetworkConditions, NetworkSpecError

    try:
        NetworkConditions.parse(text)
    except NetworkSpecError as e:
        raise argparse.ArgumentTypeError(str(e)) from None
    return text


network_spec.describe = "key=value list: latency, jitter, drop, seed"


def host_port(text: str) -> str:
    """``HOST:PORT`` (port 0..65535)."""
    host, sep, p = str(text).rpartition(":")
    if not sep or not re.fullmatch(r"[0-9]{1,5}", p) or int(p) > 65535:
        raise argparse.ArgumentTypeError(f"must be HOST:PORT with PORT in [0, 65535], got {text!r}")
    return text


def ws_url(text: str) -> str:
    """``ws://HOST:PORT`` or ``wss://HOST:PORT``."""
    m = re.fullmatch(r"wss?://([^/:\s]+|\[[0-9a-fA-F:]+\])(?::([0-9]{1,5}))?(/\S*)?", str(text))
    if not m or (m.group(2) and int(m.group(2)) > 65535):
        raise argparse.ArgumentTypeError(f"must be ws://HOST:PORT or wss://HOST:PORT, got {text!r}")
    return text


def scene(text: str) -> str:
    """A built-in scene name or an existing Mitsuba XML file (checked without loading it)."""
    from ..errors import SceneError
    from ..server.scenes import check_scene_name

    try:
        return check_scene_name(text)
    except SceneError as e:
        raise argparse.ArgumentTypeError(str(e).removeprefix("scene: ")) from None


def scene_list(text: str) -> str:
    """Comma-separated scene names, each checked as :func:`scene`; returned as given."""
    names = [t.strip() for t in str(text).split(",") if t.strip()]
    if not names:
        raise argparse.ArgumentTypeError(f"expected comma-separated scene names, got {text!r}")
    for n in names:
        scene(n)
    return text
