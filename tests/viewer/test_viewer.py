"""``specwarp view``: the page in a real headless Chromium (playwright, WebGL through SwiftShader),
the browser/specwarp camera conversion, the letterbox, the token gate and the option checks."""
from __future__ import annotations

import math
import os
import time
import urllib.error
import urllib.request

import numpy as np
import pytest

import _viewer_browser as VB
from conftest import run_cli


def _psnr(a, b) -> float:
    """PSNR of 8-bit display images (0..255): :func:`specwarp.metrics.psnr_display` of a/255, b/255."""
    from specwarp.metrics import psnr_display

    return psnr_display(np.asarray(a, np.float64) / 255.0, np.asarray(b, np.float64) / 255.0)


# --------------------------------------------------------------------------- camera conversion
def test_viser_pose_converts_to_the_same_view_as_a_look_at_camera():
    """A viser pose (OpenCV axes) built from eye/target/up must give Camera.look_at's view matrix."""
    from specwarp.camera import Camera
    from specwarp.viewer import poses as PO

    eye, target = np.array([1.0, 2.0, 6.0]), np.array([0.0, 0.5, 0.0])
    ref = Camera.look_at(eye, target, (0, 1, 0), width=320, height=180, fov_y_deg=40)
    # OpenCV camera -> world rotation: columns right, down, forward
    r_cv = np.stack([ref.right, -ref.up, ref.forward], axis=1)
    # its quaternion (w, x, y, z)
    w = math.sqrt(max(0.0, 1 + np.trace(r_cv))) / 2
    q = np.array([w, (r_cv[2, 1] - r_cv[1, 2]) / (4 * w), (r_cv[0, 2] - r_cv[2, 0]) / (4 * w), (r_cv[1, 0] - r_cv[0, 1]) / (4 * w)])
    cam, size = PO.warp_camera(q, eye, math.radians(40), 16 / 9, 320, 180)
    assert np.allclose(cam.world_to_cam, ref.world_to_cam, atol=1e-9)
    assert size == (320, 180) and abs(cam.fov_y_deg - 40) < 1e-9
    p = target + np.array([0.3, -0.2, 0.1])
    assert np.allclose(cam.project(p), ref.project(p), atol=1e-6)


@pytest.mark.parametrize("aspect", [16 / 9, 2.4, 1.0, 0.5])
def test_letterbox_matches_the_browser_frustum(aspect):
    """The W×H warp padded to the canvas aspect spans exactly the browser's frustum: a point at the
    browser camera's image edge (vertical fov 50°, canvas aspect a) lands on the padded image's edge."""
    from specwarp.viewer import poses as PO

    W, H, fov = 320, 180, math.radians(50)
    fov_w, pw, ph = PO.warp_geometry(fov, aspect, W, H)
    assert abs(pw / ph - aspect) < 0.01
    # the browser's half-extents at unit depth, and the warp camera's, in padded-image pixels
    ty_b, tx_b = math.tan(fov / 2), math.tan(fov / 2) * aspect
    f = (H / 2) / math.tan(math.radians(fov_w) / 2)  # warp focal length in pixels
    assert abs(tx_b * f - pw / 2) < 1.0 and abs(ty_b * f - ph / 2) < 1.0
    img = np.full((H, W, 3), 200, np.uint8)
    out = PO.letterbox(img, (pw, ph))
    assert out.shape == (ph, pw, 3) and (out == 200).sum() == img.size


# --------------------------------------------------------------------------- option checks
@pytest.mark.parametrize("args, field", [
    (["pool", "--host", "0.0.0.0"], "host"),
    (["pool", "--token", "short"], "token"),
    (["pool", "--width", "4"], "width"),
    (["pool", "--latency", "fast"], "latency"),
    (["pool", "--server-fps", "0"], "server-fps"),
    (["missing_tree.exr"], "source"),
])
def test_bad_options_give_one_line_and_exit_2(args, field):
    pytest.importorskip("viser", reason="viser is absent (pip install -e '.[viewer]')")
    r = run_cli("view", *args, "--no-browser", timeout=120)
    assert r.returncode == 2, r.stderr
    lines = [ln for ln in r.stderr.strip().splitlines() if ln.strip()]
    assert len(lines) == 1 and field in lines[0], r.stderr


# --------------------------------------------------------------------------- the token gate
def test_token_gate_refuses_without_the_token_and_relays_with_it():
    """In front of a real HTTP server: no/wrong token -> 401 (nothing relayed); ?token= -> 303
    with the cookie; the cookie or a Bearer header -> the upstream's own bytes."""
    import http.server
    import threading

    from specwarp.viewer.gate import COOKIE, TokenGate

    class H(http.server.BaseHTTPRequestHandler):
        def do_GET(self):
            body = f"upstream {self.path}".encode()
            self.send_response(200)
            self.send_header("Content-Length", str(len(body)))
            self.end_headers()
            self.wfile.write(body)

        def log_message(self, *a):
            pass

    up = http.server.ThreadingHTTPServer(("127.0.0.1", 0), H)
    threading.Thread(target=up.serve_forever, daemon=True).start()
    gate = TokenGate("127.0.0.1", 0, up.server_address[1], "s3cret-token-1").start()
    base = f"http://127.0.0.1:{gate.port}"

    class NoRedirect(urllib.request.HTTPRedirectHandler):
        def redirect_request(self, *a, **k):
            return None

    opener = urllib.request.build_opener(NoRedirect)

    def get(path, headers=None):
        try:
            with opener.open(urllib.request.Request(base + path, headers=headers or {}), timeout=10) as r:
                return r.status, r.read().decode(), dict(r.headers)
        except urllib.error.HTTPError as e:
            return e.code, e.read().decode(), dict(e.headers)

    try:
        assert get("/")[0] == 401
        assert get("/?token=wrong-token-xx")[0] == 401
        assert get("/", {"Cookie": f"{COOKIE}=nope"})[0] == 401
        st, _, hd = get("/?token=s3cret-token-1&x=1")
        assert st == 303 and hd["Location"] == "/?x=1" and f"{COOKIE}=s3cret-token-1" in hd["Set-Cookie"]
        assert "HttpOnly" in hd["Set-Cookie"]
        assert get("/assets/a.js", {"Cookie": f"{COOKIE}=s3cret-token-1"})[:2] == (200, "upstream /assets/a.js")
        assert get("/b", {"Authorization": "Bearer s3cret-token-1"})[:2] == (200, "upstream /b")
        assert gate.c["rejected_auth"] == 3
    finally:
        gate.stop()
        up.shutdown()


# --------------------------------------------------------------------------- the page in Chromium
@pytest.mark.slow
def test_view_pool_in_headless_chromium(tmp_path):
    """`specwarp view pool` in a real browser: the first frame is the renderer's image of the
    browser's initial camera (PSNR of the screenshot against ground truth, left of the control
    panel), a drag changes it, no JavaScript error, and closing the tab frees its state."""
    reason = VB.skip_reason()
    if reason:
        pytest.skip(reason)
    import json

    from specwarp.server import load_scene, render_composite
    from specwarp.color import to_srgb8

    W, H = 320, 180  # the tree; the browser is 2x that (the image is scaled up by the page)
    scene = load_scene("pool")
    gt = to_srgb8(render_composite(scene, scene.default_camera(W, H))).astype(np.float64)
    left = slice(0, 145)  # the control panel floats over the right half

    def psnrs(shot):
        half = shot.astype(np.float64).reshape(H, 2, W, 2, 3).mean(axis=(1, 3))  # back to W×H
        # against the ground truth, and against the same image 3 px off (the margin that proves alignment)
        return _psnr(half[:, left], gt[:, left]), _psnr(half[:, left], gt[:, 3:148])

    port = VB.free_port()
    with VB.viewer_process("pool", "--port", str(port), "--width", str(W), "--height", str(H),
                           "--server-fps", "2", "--latency", "50ms") as (proc, url, err):
        assert url == f"http://127.0.0.1:{port}/"
        with VB.browser_page(url, 2 * W, 2 * H) as (page, errors):
            VB.hide_notifications(page)
            VB.wait_frames(page, 2)
            # the first images can answer the camera of a canvas still being laid out (another
            # aspect); the page settles on the initial camera within seconds
            deadline = time.monotonic() + 30
            while True:
                page.wait_for_timeout(300)
                a = VB.screenshot(page)
                p_same, p_shift = psnrs(a)
                if p_same > 26.0 or time.monotonic() > deadline:
                    break
            n = VB.shown_count(page)
            VB.drag(page, 60)
            VB.wait_frames(page, n + 2)
            page.wait_for_timeout(300)
            b = VB.screenshot(page)
            # the guard band switch (the server's trees carry serve's default 0.1): off warps each
            # tree's displayed window; a frame still arrives and nothing fails
            box = page.get_by_label("guard band")
            assert box.is_checked()
            n = VB.shown_count(page)
            box.click()
            VB.wait_frames(page, n + 1)
            assert not box.is_checked()
            shot = os.environ.get("SPECWARP_VIEWER_SCREENSHOT")
            if shot:  # benchmarks/viewer_browser.py --screenshot uses its own run; this is for CI logs
                import imageio.v3 as iio

                iio.imwrite(shot, b)
            assert errors == [] and page.evaluate("window.__sw.errors") == [], errors
        proc.terminate()
        out, _ = proc.communicate(timeout=60)
    stats = json.loads(out.strip().splitlines()[-1])
    # not blank, and what it shows is the pool seen from the initial camera
    assert a.std() > 20
    assert p_same > 26.0 and p_same > p_shift + 3.0, (p_same, p_shift)
    # the drag moved the camera: the frame changed
    diff = np.abs(a.astype(float) - b)[:, : 2 * 145].mean()
    assert diff > 8.0, diff
    # the tab's state was freed when the browser closed
    assert stats["tabs_opened"] == 1 and stats["tabs_closed"] == 1, stats
    assert stats["frames"] >= 3 and stats["trees_prepared"] >= 1 and stats["errors"] == 0, stats


def test_fast_srgb_matches_the_display_convention():
    from specwarp.color import to_srgb8
    from specwarp.viewer.app import to_srgb8_fast

    x = np.concatenate([np.linspace(-0.1, 1.2, 3000), [np.nan, 0.0031308, 1.0]]).astype(np.float32).reshape(1, -1, 3)
    assert np.array_equal(to_srgb8_fast(x), to_srgb8(x))


def test_guard_band_off_is_the_tree_rendered_without_it():
    """The page's "guard band" switch: the displayed window of an overscanned tree is the tree the
    renderer makes of the displayed camera (same pixel centres: equal up to float noise)."""
    from specwarp.guardband import overscan
    from specwarp.server import load_scene, render
    from specwarp.viewer.app import crop_tree

    sc = load_scene("pool")
    cam = sc.default_camera(64, 36)
    wide = render(sc, overscan(cam, 0.25)).tree
    assert wide.shape == (54, 96)
    got, ref = crop_tree(wide, 64, 36), render(sc, cam).tree
    assert np.allclose(got.camera.world_to_cam, cam.world_to_cam) and abs(got.camera.fov_y_deg - cam.fov_y_deg) < 1e-9
    assert got.camera.principal_point == pytest.approx(cam.principal_point)
    for p in ref.nodes:
        a, b = got.nodes[p], ref.nodes[p]
        assert (a.valid == b.valid).mean() > 0.999
        v = a.valid & b.valid
        assert np.abs(a.rgb[v] - b.rgb[v]).max() < 1e-3 and np.allclose(a.z[v], b.z[v], rtol=1e-4)
