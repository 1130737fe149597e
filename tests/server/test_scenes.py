"""Scenes: Mitsuba XML files (sensor -> camera conversion, emitters, unsupported BSDFs), built-ins,
and clear errors for unknown or broken scenes."""
from __future__ import annotations

import math
import textwrap

import numpy as np
import pytest

from specwarp.camera import Camera
from specwarp.errors import CameraError, SceneError

ORIGIN = np.array([0.5, 1.5, 4.0])
TARGET = np.array([0.0, 0.5, 0.0])
BALL = np.array([0.3, 0.6, -0.2])
BALL_R = 0.4


def _xml(fov_axis: str = "y", fov: float = 50.0, w: int = 160, h: int = 90) -> str:
    return textwrap.dedent(f"""\
        <scene version="3.0.0">
          <sensor type="perspective">
            <float name="fov" value="{fov}"/>
            <string name="fov_axis" value="{fov_axis}"/>
            <transform name="to_world">
              <lookat origin="{ORIGIN[0]}, {ORIGIN[1]}, {ORIGIN[2]}" target="{TARGET[0]}, {TARGET[1]}, {TARGET[2]}" up="0, 1, 0"/>
            </transform>
            <film type="hdrfilm"><integer name="width" value="{w}"/><integer name="height" value="{h}"/></film>
          </sensor>
          <emitter type="point"><point name="position" x="2" y="4" z="3"/><rgb name="intensity" value="20"/></emitter>
          <emitter type="constant"><rgb name="radiance" value="0.3, 0.4, 0.6"/></emitter>
          <shape type="sphere">
            <point name="center" x="{BALL[0]}" y="{BALL[1]}" z="{BALL[2]}"/><float name="radius" value="{BALL_R}"/>
            <bsdf type="diffuse"><rgb name="reflectance" value="0.8, 0.2, 0.1"/></bsdf>
          </shape>
          <shape type="sphere">
            <point name="center" x="-0.9" y="0.5" z="0.3"/><float name="radius" value="0.5"/>
            <bsdf type="dielectric"><float name="int_ior" value="1.5"/></bsdf>
          </shape>
          <shape type="rectangle">
            <transform name="to_world"><scale value="5"/><rotate x="1" angle="-90"/></transform>
            <bsdf type="roughconductor" id="brushed"/>
          </shape>
          <shape type="rectangle">
            <transform name="to_world"><scale value="0.5"/><rotate x="1" angle="90"/><translate y="3"/></transform>
            <emitter type="area"><rgb name="radiance" value="4"/></emitter>
          </shape>
        </scene>
        """)


@pytest.fixture(scope="session")
def xml_scene(backend_name, tmp_path_factory):
    from specwarp import server

    p = tmp_path_factory.mktemp("xml") / "scene.xml"
    p.write_text(_xml())
    with pytest.warns(UserWarning, match="RoughConductor"):
        sc = server.load_scene(str(p))
    return sc


def test_xml_sensor_becomes_the_default_camera(xml_scene):
    cam = xml_scene.default_camera(160, 90)
    np.testing.assert_allclose(cam.eye, ORIGIN, atol=1e-6)
    fwd = (TARGET - ORIGIN) / np.linalg.norm(TARGET - ORIGIN)
    np.testing.assert_allclose(cam.forward, fwd, atol=1e-6)
    assert cam.up[1] > 0 and abs(np.dot(cam.up, fwd)) < 1e-6
    assert cam.fov_y_deg == pytest.approx(50.0, abs=1e-4)
    # a known world point projects where our own ray through that pixel finds it
    x, y, dist = cam.project(BALL)
    assert 0 < x < 160 and 0 < y < 90 and dist == pytest.approx(np.linalg.norm(BALL - ORIGIN))


def test_xml_camera_agrees_with_mitsubas_own_sensor_rays(xml_scene):
    """Mitsuba's sensor ray through a pixel centre has the direction of our camera's ray there."""
    import mitsuba as mi

    cam = xml_scene.default_camera(160, 90)
    sensor = xml_scene.mi_scene.sensors()[0]
    px = np.array([[0.5, 0.5], [159.5, 0.5], [80.0, 45.0], [10.5, 80.5], [150.25, 30.75]])
    ray, _ = sensor.sample_ray(0.0, 0.5, mi.Point2f(px[:, 0] / 160, px[:, 1] / 90), mi.Point2f(0.5, 0.5))
    d_mi = np.asarray(ray.d.numpy())
    d_mi = d_mi.T if d_mi.shape[0] == 3 else d_mi
    _, d_ours = cam.ray(px[:, 0], px[:, 1])
    np.testing.assert_allclose(d_mi, d_ours, atol=2e-6)
    # Mitsuba's ray starts on the near plane, ours at the eye (docs/conventions.md §3)
    o_mi = np.asarray(ray.o.numpy())
    o_mi = o_mi.T if o_mi.shape[0] == 3 else o_mi
    assert np.allclose(np.cross(o_mi - cam.eye, d_ours), 0, atol=1e-5)


@pytest.mark.parametrize("axis", ["x", "y", "diagonal", "smaller", "larger"])
def test_camera_from_mitsuba_fov_axes(axis):
    from specwarp.server import camera_from_mitsuba

    w, h, fov = 200, 100, 60.0
    ext = {"x": w, "y": h, "diagonal": math.hypot(w, h), "smaller": h, "larger": w}[axis]
    to_world = np.eye(4)  # Mitsuba camera at the origin looking along +Z, +X left
    cam = camera_from_mitsuba(to_world, fov, axis, w, h)
    # the image edge along that axis sits at fov/2 from the axis
    half = 0.5 * ext
    f = cam.focal_px
    assert math.degrees(math.atan(half / f)) == pytest.approx(fov / 2, abs=1e-9)
    np.testing.assert_allclose(cam.forward, [0, 0, 1], atol=1e-12)
    np.testing.assert_allclose(cam.right, [-1, 0, 0], atol=1e-12)  # Mitsuba +X is left
    np.testing.assert_allclose(cam.up, [0, 1, 0], atol=1e-12)
    with pytest.raises(CameraError, match="fov_axis"):
        camera_from_mitsuba(to_world, fov, "z", w, h)


def test_xml_scene_renders_with_its_emitters(xml_scene):
    from specwarp import server

    cam = xml_scene.default_camera(160, 90)
    res = server.render(xml_scene, cam, depth=1, spp=2)
    tree = res.tree
    z = tree.nodes["D"].z
    # the projected ball centre: Z is the analytic ray length to the ball at that pixel
    x, y, _ = cam.project(BALL)
    xi, yi = int(x), int(y)
    o, d = cam.ray(xi + 0.5, yi + 0.5)
    oc = o - BALL
    b = d @ oc
    t = -b - math.sqrt(b * b - (oc @ oc - BALL_R**2))
    assert z[yi, xi] == pytest.approx(t, rel=2e-6)
    assert tree.root_specular_mask().any(), "the glass ball has R and T"
    # the rough conductor was shaded as a diffuse surface (entry 0); the area light shows up
    assert len(tree.materials) == 2 and tree.materials[1].kind == "dielectric"
    assert np.isfinite(res.composite).all() and res.composite.max() > 1.0
    sky = np.isinf(z)
    assert sky.any()
    np.testing.assert_allclose(tree.nodes["D"].rgb[sky], np.broadcast_to([0.3, 0.4, 0.6], tree.nodes["D"].rgb[sky].shape), atol=1e-6)


def test_unknown_and_broken_scenes_give_scene_errors(backend_name, tmp_path):
    from specwarp import server

    with pytest.raises(SceneError, match="built-in name"):
        server.load_scene("no-such-scene")
    with pytest.raises(SceneError, match="no such file"):
        server.load_scene(str(tmp_path / "missing.xml"))
    bad = tmp_path / "bad.xml"
    bad.write_text("<scene version='3.0.0'><shape type='sphere'>")
    with pytest.raises(SceneError, match="cannot load"):
        server.load_scene(str(bad))
    unknown = tmp_path / "unknown.xml"
    unknown.write_text("<scene version='3.0.0'><shape type='teapot_of_doom'/></scene>")
    with pytest.raises(SceneError, match="cannot load"):
        server.load_scene(str(unknown))


@pytest.mark.slow
def test_builtins_have_cameras_and_specular_coverage(backend_name):
    """Every built-in loads, has a default camera with a good specular share, and its tree is valid."""
    from specwarp import server

    assert server.builtin_scenes() == ["pool", "coated-floor", "chrome-sphere", "glass-slab", "glass-sphere", "showcase",
                                      "curved-mirrors", "gold-torus", "glass-torus", "glass-panes"]
    for name in server.builtin_scenes():
        sc = server.load_scene(name)
        cam = sc.default_camera(48, 27)
        assert isinstance(cam, Camera) and sc.scale > 0 and sc.mi_scene is not None
        res = server.render(sc, cam, max_bounces=2)
        assert res.tree.root_specular_mask().mean() > 0.15, name
        assert np.isinf(res.tree.nodes["D"].z).any() or np.isinf(res.tree.nodes["R"].z).any(), f"{name}: the sky is seen"
        assert np.isfinite(res.composite).all()


def test_xml_without_sensor_gets_a_view_of_its_bounding_box(backend_name, tmp_path):
    from specwarp import server

    p = tmp_path / "nosensor.xml"
    p.write_text("<scene version='3.0.0'><shape type='sphere'><float name='radius' value='2'/></shape>"
                 "<emitter type='directional'><vector name='direction' x='0' y='-1' z='-1'/></emitter></scene>")
    sc = server.load_scene(str(p))
    cam = sc.default_camera(40, 30)
    x, y, _ = cam.project(np.zeros(3))
    assert abs(x - 20) < 1e-6 and abs(y - 15) < 1e-6  # looks at the centre
    res = server.render(sc, cam, depth=1)
    z = res.tree.nodes["D"].z
    assert np.isfinite(z[15, 20]) and np.isinf(z[0, 0])
    assert res.composite[15, 20].max() > 0 and (res.composite[0, 0] == 0).all()  # no environment: black
