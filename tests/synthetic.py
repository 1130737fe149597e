"""Analytic ray trees for client tests, traced in NumPy (no renderer needed).

Scene "mirror": a perfect planar mirror floor (y = 0, |x| < 3, -4 < z < 2) in front of a textured
wall (z = -4) under a textured sky at infinity. D is the wall/sky (diffuse) or 0 on the mirror;
R is what the mirror reflects (wall or sky). Everything is smooth so bilinear resampling is accurate.
"""
from __future__ import annotations

import numpy as np

from specwarp import Camera, Material, MaterialTable, Node, RayTree


def wall_rgb(p):
    x, y = p[..., 0], p[..., 1]
    return np.stack([0.5 + 0.4 * np.sin(3.1 * x), 0.5 + 0.4 * np.sin(2.3 * y + 0.5), 0.5 + 0.3 * np.cos(1.7 * (x + y))], -1)


def sky_rgb(d):
    return np.stack([0.3 + 0.2 * d[..., 0], 0.5 + 0.3 * d[..., 1], 0.8 + 0.1 * d[..., 2]], -1)


WALL_TOP = 1.2  # the wall ends here; above it the sky (Z = +inf)


def _trace_diffuse(o, d):
    """Trace rays against the wall (z = -4) only: (t, rgb); t = inf -> sky."""
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (-4.0 - o[..., 2]) / d[..., 2]
    hit = np.isfinite(t) & (t > 1e-6)
    p = o + np.where(hit, t, 0)[..., None] * d
    hit &= p[..., 1] < WALL_TOP
    t = np.where(hit, t, np.inf)
    rgb = np.where(hit[..., None], wall_rgb(p), sky_rgb(d))
    return t, rgb


MIRROR = Material("conductor", name="mirror")


def mirror_scene(cam: Camera):
    """Returns (tree, ground-truth composite) of the mirror scene seen by ``cam``."""
    h, w = cam.shape
    d = cam.ray_directions()
    o = np.broadcast_to(cam.eye, d.shape)
    with np.errstate(divide="ignore", invalid="ignore"):
        tf = -o[..., 1] / d[..., 1]
    pf = o + np.where(np.isfinite(tf), tf, 0)[..., None] * d
    on_floor = np.isfinite(tf) & (tf > 1e-6) & (np.abs(pf[..., 0]) < 3) & (pf[..., 2] > -4) & (pf[..., 2] < 2)
    tw, rgbw = _trace_diffuse(o, d)
    on_floor &= tf < tw
    table, mi = MaterialTable().add(MIRROR)
    zD = np.where(on_floor, tf, tw).astype(np.float32)
    rgbD = np.where(on_floor[..., None], 0.0, rgbw).astype(np.float32)
    mat = np.where(on_floor, mi, 0).astype(np.int32)
    # reflection
    n = np.array([0.0, 1.0, 0.0])
    dr_ = d - 2 * (d @ n)[..., None] * n
    tr, rgbr = _trace_diffuse(pf, dr_)
    validR = on_floor
    zR = np.where(validR, tr, np.inf).astype(np.float32)
    rgbR = np.where(validR[..., None], rgbr, 0).astype(np.float32)
    tree = RayTree(
        camera=cam,
        nodes={"D": Node(rgbD, zD, np.ones((h, w), bool)), "R": Node(rgbR, zR, validR)},
        material={"D": mat},
        materials=table,
    )
    gt = (rgbD + np.where(validR[..., None], rgbR, 0)).astype(np.float32)
    return tree, gt


def mirror_camera(width=160, height=90, eye=(0.0, 1.5, 4.0), target=(0.0, 0.3, -1.0)):
    return Camera.look_at(eye, target, (0, 1, 0), width=width, height=height, fov_y_deg=50)
