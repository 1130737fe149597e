"""The scene registry (built-in and shipped XML scenes by name) and scene loading: built-ins from
their Python definitions, Mitsuba 3 XML files, and scene dictionaries."""
from __future__ import annotations

import os
import warnings

import numpy as np

from ...camera import Camera
from ...errors import CameraError, SceneError
from .blocks import DATA_DIR
from .bsdf import build_material_table
from .curved import BUILTINS as CURVED
from .planar import BUILTINS as PLANAR
from .scene import Builtin, Scene, camera_from_sensor

BUILTINS: dict[str, Builtin] = {**PLANAR, **CURVED}
"""Built-in scenes by name: the paper's cases (:mod:`.planar`), then curved and mesh scenes (:mod:`.curved`)."""


XML_SCENES: dict[str, tuple[str, str]] = {
    "room-xml": ("room_torus.xml", "Mitsuba XML: chrome sphere, gold torus mesh (OBJ, smooth normals) and glass ball in a "
                 "checker room, two point lights, a constant sky"),
}
"""Shipped Mitsuba XML scenes: name -> (file in ``DATA_DIR``, description). Loaded as XML (their sensor,
their emitters), by name or by path."""


def builtin_scenes() -> list[str]:
    """Names of the built-in scenes (defined in Python; the shipped XML scenes are :data:`XML_SCENES`)."""
    return list(BUILTINS)


def xml_scene_path(name: str) -> str:
    """The file of a shipped XML scene (:data:`XML_SCENES`)."""
    return os.path.join(DATA_DIR, XML_SCENES[name][0])


def describe_builtins() -> dict[str, str]:
    return {k: v.description for k, v in BUILTINS.items()}


def describe_xml_scenes() -> dict[str, str]:
    return {k: v[1] for k, v in XML_SCENES.items()}


def _mean_environment(ms) -> tuple[float, float, float] | None:
    """Mean radiance of the scene's environment emitter over the sphere of directions (a fixed
    64 × 128 grid of directions, area-weighted: deterministic), or None without one."""
    import drjit as dr
    import mitsuba as mi

    env = ms.environment()
    if env is None:
        return None
    nt, nph = 64, 128
    t = (np.arange(nt) + 0.5) / nt * np.pi
    ph = (np.arange(nph) + 0.5) / nph * 2 * np.pi
    T_, P_ = np.meshgrid(t, ph, indexing="ij")
    d = np.stack([np.sin(T_) * np.cos(P_), np.cos(T_), np.sin(T_) * np.sin(P_)], -1).reshape(-1, 3)
    w = np.sin(T_).reshape(-1)
    si = dr.zeros(mi.SurfaceInteraction3f, d.shape[0])
    si.wi = mi.Vector3f(-d[:, 0], -d[:, 1], -d[:, 2])
    L = np.asarray(env.eval(si).numpy(), np.float64)
    if L.shape[0] != 3:  # (N, 3) or (3, N) depending on the version
        L = L.T
    m = (L * w[None]).sum(1) / w.sum()
    return (float(m[0]), float(m[1]), float(m[2]))


def _finish(name: str, mi_scene, cam, scale: float, description: str, ambient, light_env: bool, env_ambient: bool = False) -> Scene:
    table, mapping = build_material_table(mi_scene)
    return Scene(name=name, mi_scene=mi_scene, scale=float(scale), description=description, materials=table,
                 shape_materials=mapping, ambient=ambient, light_with_environment=light_env,
                 environment_as_ambient=env_ambient, _camera=cam)


def scene_from_dict(scene_dict: dict, *, name: str = "custom", camera: Camera | dict | None = None, scale: float | None = None,
                    ambient: tuple[float, float, float] | None = None, light_with_environment: bool = False) -> Scene:
    """A :class:`Scene` from a Mitsuba scene dictionary (for tests and analytic set-ups).

    Args:
        scene_dict: a ``mi.load_dict`` dictionary (``{"type": "scene", ...}``).
        name: the scene's name.
        camera: the default camera: a :class:`Camera` or ``{"eye", "target", "up"?, "fov_y_deg"}``;
            None: a view of the bounding box.
        scale: typical camera-to-subject distance (default: from the camera and bounding box).
        ambient: analytic ambient radiance added as ``albedo · ambient`` (noise-free), or None.
        light_with_environment: let area/environment emitters light diffuse surfaces (sampled).
    """
    from ... import backend

    backend.current()
    import mitsuba as mi

    if not isinstance(scene_dict, dict) or scene_dict.get("type") != "scene":
        raise SceneError("scene_dict: expected a Mitsuba scene dictionary with type 'scene'")
    try:
        ms = mi.load_dict(scene_dict)
    except Exception as e:
        msg = str(e).strip().splitlines()
        raise SceneError(f"scene {name}: Mitsuba cannot build it ({msg[-1] if msg else type(e).__name__})") from None
    if scale is None:
        bb = ms.bbox()
        lo, hi = np.array(bb.min, dtype=np.float64).reshape(-1), np.array(bb.max, dtype=np.float64).reshape(-1)
        ctr = 0.5 * (lo + hi)
        if isinstance(camera, Camera):
            scale = float(np.linalg.norm(ctr - camera.eye))
        elif isinstance(camera, dict):
            scale = float(np.linalg.norm(np.asarray(camera["target"], float) - np.asarray(camera["eye"], float)))
        else:
            scale = 1.1 * float(np.linalg.norm(hi - lo))
        if not np.isfinite(scale) or scale <= 0:
            scale = 1.0
    amb = tuple(float(x) for x in ambient) if ambient is not None else None
    return _finish(name, ms, camera, scale, f"custom scene {name}", amb, light_with_environment)


def check_scene_name(name_or_path: str | os.PathLike) -> str:
    """Refuse, without loading anything, a name that is neither a built-in scene, a shipped XML
    scene nor an existing file. Returns the name as given."""
    s = str(name_or_path)
    if s in BUILTINS or s in XML_SCENES:
        return s
    if not (s.lower().endswith(".xml") or os.path.sep in s or os.path.exists(s)):
        raise SceneError(f"scene: expected a built-in name ({', '.join([*BUILTINS, *XML_SCENES])}) or a Mitsuba XML file, got {s!r}")
    if not os.path.isfile(s):
        raise SceneError(f"scene {s}: no such file")
    return s


def load_scene(name_or_path: str | os.PathLike, *, environment: str = "sampled") -> Scene:
    """Load a built-in scene by name (see :func:`builtin_scenes`), a shipped XML scene by name
    (:data:`XML_SCENES`) or a Mitsuba 3 XML file.

    XML scenes: the first sensor becomes the default camera; all emitters light the scene (area
    lights and environment maps by sampled direct lighting, ``max(spp, 16)`` samples: noisy);
    BSDFs other than diffuse, conductor, dielectric, thindielectric and plastic are shaded as
    diffuse with one ``UserWarning``. ``environment="ambient"``: the environment emitter lights
    diffuse surfaces as an analytic ambient term of its mean radiance instead (no visibility, no
    noise; rays that leave the scene still see the environment itself). Built-ins ignore it.

    Raises:
        SceneError: unknown name, missing/unreadable file, or a file Mitsuba cannot parse.
    """
    from ... import backend

    backend.current()
    import mitsuba as mi

    s = str(name_or_path)
    if environment not in ("sampled", "ambient"):
        raise SceneError(f"environment: expected 'sampled' or 'ambient', got {environment!r}")
    if s in XML_SCENES:
        s = xml_scene_path(s)
    if s in BUILTINS:
        b = BUILTINS[s]
        try:
            ms = mi.load_dict(b.build())
        except Exception as e:  # pragma: no cover - a bug in a built-in
            raise SceneError(f"scene {s}: Mitsuba could not build it ({e})") from None
        return _finish(s, ms, dict(b.camera), b.scale, b.description, b.ambient, False)
    check_scene_name(s)
    try:
        ms = mi.load_file(s)
    except Exception as e:
        msg = str(e).strip().splitlines()
        raise SceneError(f"scene {s}: Mitsuba cannot load it ({msg[-1] if msg else type(e).__name__})") from None
    cam = None
    sensors = list(ms.sensors())
    if sensors:
        try:
            cam = camera_from_sensor(sensors[0])
        except (SceneError, CameraError) as e:
            warnings.warn(f"scene {s}: ignoring its sensor ({e}); using a default view", UserWarning, stacklevel=2)
    bb = ms.bbox()
    lo, hi = np.array(bb.min, dtype=np.float64).reshape(-1), np.array(bb.max, dtype=np.float64).reshape(-1)
    if cam is not None:
        ctr = 0.5 * (lo + hi) if np.all(np.isfinite(lo)) else cam.eye + cam.forward
        scale = float(np.linalg.norm(ctr - cam.eye)) or 1.0
    else:
        scale = 1.1 * float(np.linalg.norm(hi - lo)) if np.all(np.isfinite(hi - lo)) else 1.0
    amb = _mean_environment(ms) if environment == "ambient" else None
    return _finish(s, ms, cam, scale, f"Mitsuba scene {os.path.basename(s)}", amb, True, amb is not None)
