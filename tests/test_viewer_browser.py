"""A real browser drags a gizmo: Debian's Chromium under Playwright, software WebGL.

The mouse grabs E3's gizmo arrow that points along world +y (the J9 slide) where the browser's
own camera projects it, and drags it about a metre. SwiftShader draws only a few frames per
second on two cores, so the assertions are on the server's state (phases seen, the new target,
the robot reaching it), not on pixels; the screenshot is evidence, saved under tmp_path.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from treeik.model import wxyz_to_rotation
from treeik.viewer.drag import DragApp
from viser_client import CHROMIUM, CHROMIUM_ARGS, project, require_browser, wait_until

pytestmark = pytest.mark.browser

TOL = 2e-3  # [m]


@pytest.fixture
def app() -> Iterator[DragApp]:
    require_browser()
    a = DragApp("seed_tree", port=0)
    a.start()
    yield a
    a.stop()


def test_mouse_drag_on_a_gizmo_moves_the_robot(app: DragApp, tmp_path: Path) -> None:
    from playwright.sync_api import sync_playwright

    frame = "E3"
    handle = app.gizmos[frame]
    phases: list[str] = []
    handle.on_update(lambda event: phases.append(event.phase))
    before = app.ee_poses()
    target0 = app.targets[frame][:3, 3].copy()

    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, args=list(CHROMIUM_ARGS))
        try:
            # SwiftShader draws every pixel on the CPU and each of the drag's 25 mouse moves
            # waits for the page: 640 x 400, a quarter of 1280 x 800's pixels, took the test
            # from 166 s to 104 s (same run, load 13-16); the arrow still spans 20+ px.
            page = browser.new_page(viewport={"width": 640, "height": 400})
            page.goto(app.url)
            assert wait_until(lambda: len(app.server.get_clients()) == 1, 60), (
                "browser never connected"
            )
            client = next(iter(app.server.get_clients().values()))
            assert wait_until(lambda: client.camera.image_height > 0, 30)
            # The first camera report can predate the page applying the server's initial camera;
            # projecting with it would aim the mouse off the gizmo (seen under load).
            wanted = np.asarray(app.server.initial_camera.position)
            assert wait_until(
                lambda: np.allclose(
                    client.camera.position, wanted, atol=1e-3 * (1 + np.abs(wanted).max())
                ),
                30,
            ), f"camera at {client.camera.position}, expected {wanted}"
            time.sleep(2.0)  # let SwiftShader draw the gizmos once before grabbing one

            cam = client.camera
            size = (cam.image_height, cam.image_width)
            axis = wxyz_to_rotation(handle.wxyz)[:, 2]  # E3's z axis is world +y
            assert axis == pytest.approx([0, 1, 0], abs=1e-9)
            grab = np.asarray(handle.position) + 0.85 * handle.scale * axis
            release = grab + 1.0 * axis
            x0, y0 = project(cam.position, cam.wxyz, cam.fov, size, grab)
            x1, y1 = project(cam.position, cam.wxyz, cam.fov, size, release)
            assert 0 < x0 < size[1] and 0 < y0 < size[0]
            assert abs(x1 - x0) > 20  # the arrow is not end-on to the camera

            page.mouse.move(x0, y0)
            page.mouse.down()
            page.mouse.move(x1, y1, steps=25)
            page.mouse.up()
            assert wait_until(lambda: "end" in phases, 20), f"phases seen: {phases}"
            assert phases[0] == "start" and phases.count("update") >= 5

            moved = app.targets[frame][:3, 3] - target0
            assert moved[1] > 0.3, f"target moved by {moved}"  # along the dragged arrow
            assert abs(moved[0]) < 1e-6 and abs(moved[2]) < 1e-6  # and only along it

            assert app.wait_converged(TOL, 20.0)
            after = app.ee_poses()
            assert np.linalg.norm(after[frame][:3, 3] - app.targets[frame][:3, 3]) < TOL
            for other in ("E1", "E2"):
                assert np.linalg.norm(after[other][:3, 3] - before[other][:3, 3]) < TOL

            close = page.locator(".mantine-Notification-root button")
            if close.count():  # the "software WebGL" notice would cover the view
                close.first.click()
            time.sleep(1.5)
            shot = tmp_path / "viewer.png"
            page.screenshot(path=str(shot))
            assert shot.stat().st_size > 20_000
        finally:
            browser.close()
