"""``specwarp doctor``: which backend, Dr.Jit, Mitsuba and libLLVM are in use, and a smoke kernel."""
from __future__ import annotations

import json


def register(sub) -> None:
    from . import add_command

    p = add_command(
        sub,
        "doctor",
        help="check the installation: backend, libLLVM, Dr.Jit/Mitsuba versions, and a tiny kernel",
    )
    p.set_defaults(func=run)


def run(args) -> int:
    from .. import backend

    backend.init(None if args.backend in (None, "auto") else args.backend)
    info = backend.describe()
    import drjit as dr

    m = backend.dr_module()
    x = dr.arange(m.Float, 1024)
    info["smoke_kernel_sum"] = float(dr.sum(x * 2.0).numpy().reshape(-1)[0])
    info["ok"] = abs(info["smoke_kernel_sum"] - 1023 * 1024) < 1e-3
    if args.json:
        print(json.dumps(info, indent=2))
    else:
        from rich.console import Console
        from rich.table import Table

        t = Table(title="specwarp doctor", show_header=False)
        for k, v in info.items():
            t.add_row(k, str(v))
        Console().print(t)
    return 0 if info["ok"] else 1
