"""The browser side of ``specwarp view``: the viser web server (with the token gate in front of it
beyond loopback) and each tab's control panel."""
from __future__ import annotations

import contextlib
import io
import math

from . import poses as PO
from .config import METHODS, SOLVERS, ViewerConfig, ViewerError


def start_web(cfg: ViewerConfig, camera, orbit_distance: float, on_connect, on_disconnect):
    """Start viser (behind a :class:`~specwarp.viewer.gate.TokenGate` when ``cfg.token`` is set), its
    initial camera ``camera`` orbiting ``orbit_distance`` in front; -> (viser server, gate or None, URL)."""
    import viser

    gated = cfg.token is not None
    host = "127.0.0.1" if gated else cfg.host
    port = 0 if gated else cfg.port
    with contextlib.redirect_stdout(io.StringIO()):  # viser prints its own (internal) URL in a box
        server = viser.ViserServer(host=host, port=port, label="specwarp view", verbose=False)
    bound = server.get_port()
    if not gated and cfg.port not in (0, bound):  # viser moves on to the next port when one is taken
        server.stop()
        raise ViewerError(f"port: {cfg.port} is in use (pass another --port, or 0 for any free port)")
    server.gui.configure_theme(control_layout="floating", control_width="medium", dark_mode=True,
                               show_logo=False, show_share_button=False)
    server.scene.set_up_direction("+y")
    ic = server.initial_camera
    ic.fov = math.radians(camera.fov_y_deg)
    ic.near, ic.far = camera.near, camera.far
    ic.position = tuple(camera.eye)
    ic.look_at = tuple(PO.orbit_target(camera, orbit_distance))
    ic.up = (0.0, 1.0, 0.0)
    server.on_client_connect(on_connect)
    server.on_client_disconnect(on_disconnect)
    if not gated:
        return server, None, f"http://{cfg.host}:{bound}/"
    from .gate import TokenGate

    gate = TokenGate(cfg.host, cfg.port, bound, cfg.token, max_connections=8 * cfg.max_clients).start()
    shown_host = cfg.host if cfg.host not in ("0.0.0.0", "::") else "127.0.0.1"
    return server, gate, f"http://{shown_host}:{gate.port}/?token={cfg.token}"


def stop_web(server) -> None:
    try:
        with contextlib.redirect_stdout(io.StringIO()):  # "(viser) Server stopped"
            server.stop()
    except Exception:  # noqa: BLE001
        pass


def build_panel(tab, cfg: ViewerConfig, *, title: str, views, guard_band: float, on_change) -> None:
    """The tab's controls (method, solver, guard band, show) and its readout; ``on_change()`` after
    each change (the new values are in ``tab``, ``tab.settings_version`` counts them)."""
    gui = tab.client.gui
    gui.add_markdown(title)
    g = tab.gui
    g["method"] = gui.add_dropdown("method", METHODS, initial_value=tab.method,
                                   hint="ours: per-node flows; naive: depth warp of the image; none: the tree as it is")
    g["solver"] = gui.add_dropdown("solver", SOLVERS, initial_value=tab.solver,
                                   hint="specular solver: gn (Gauss-Newton) or gd (the paper's gradient descent)")
    if guard_band > 0:
        g["guard"] = gui.add_checkbox("guard band", initial_value=True,
                                      hint=f"the server renders {100 * guard_band:g} % more on each side; "
                                           "off: warp only the displayed window of each tree")
    g["view"] = gui.add_dropdown("show", views, initial_value="warp",
                                 hint="ground truth: the renderer's image of this pose (rendered on request); "
                                      "error map: FLIP of the warp against it")
    g["readout"] = gui.add_markdown("waiting for the first ray tree …")

    def changed(_e, tab=tab) -> None:
        tab.method = g["method"].value
        tab.solver = g["solver"].value
        tab.view = g["view"].value
        tab.guard = bool(g["guard"].value) if "guard" in g else True
        tab.settings_version += 1
        on_change()

    for k in ("method", "solver", "view", "guard"):
        if k in g:
            g[k].on_update(changed)
