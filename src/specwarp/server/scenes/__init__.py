"""Scenes: the built-in test scenes (defined in Python, no downloads) and Mitsuba 3 XML files.

A :class:`Scene` wraps a loaded ``mi.Scene`` with what the renderer needs: a default camera, a
typical camera-to-subject distance (``scale``), the per-shape material table (docs/conventions.md §3) and the
lighting options. Built-in scenes are lit by point / directional / spot lights plus an analytic
ambient term only, so that a render with ``gi=False`` has no sampling noise; their environment
(a procedural latitude-longitude grid) is what rays that leave the scene see (``Z = +inf``).

Modules: :mod:`.registry` (names -> scenes, XML loading, :func:`load_scene`, :func:`scene_from_dict`),
:mod:`.scene` (:class:`Scene`, the Mitsuba sensor -> camera conversion), :mod:`.bsdf` (BSDF ->
material table), :mod:`.blocks` (scene-dictionary building blocks), and the built-in scene
definitions by family: :mod:`.planar` (the paper's cases) and :mod:`.curved` (curved mirrors,
meshes, thin and thick glass).
"""
from __future__ import annotations

from .blocks import DATA_DIR, environment_bitmap
from .bsdf import build_material_table, material_of_bsdf
from .registry import (
    BUILTINS,
    XML_SCENES,
    builtin_scenes,
    check_scene_name,
    describe_builtins,
    describe_xml_scenes,
    load_scene,
    scene_from_dict,
    xml_scene_path,
)
from .scene import Builtin, Scene, camera_from_mitsuba, camera_from_sensor

__all__ = [
    "Scene", "Builtin", "BUILTINS", "XML_SCENES", "DATA_DIR", "builtin_scenes", "describe_builtins",
    "describe_xml_scenes", "xml_scene_path", "check_scene_name", "load_scene", "scene_from_dict",
    "camera_from_mitsuba", "camera_from_sensor", "material_of_bsdf", "build_material_table",
    "environment_bitmap",
]
