"""Measure the drag viewer: pose updates a client receives, drag-to-pose latency, IK loop rate.

Everything runs on loopback against a real :class:`~treeik.viewer.drag.DragApp` on the seed
tree. Clients are the websocket client of ``tests/viser_client.py`` (what the browser does,
minus drawing) and, for the loop rate with a browser connected, headless Chromium. Prints a
Markdown report (the figures in docs/viewer.md); ``--screenshot PATH`` also saves the browser's
view after a mouse drag on E3's gizmo.

    .venv/bin/python scripts/measure_viewer.py --screenshot docs/img/viewer.png
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import statistics
import sys
import threading
import time
from pathlib import Path

import numpy as np
import viser

from treeik.model import wxyz_to_rotation
from treeik.viewer.drag import DragApp

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))  # the test-only client
from viser_client import CHROMIUM, CHROMIUM_ARGS, ViserClient, decode_frame, project

BODY = "/robot/L9"  # the body E3 hangs from: moves whenever E3's branch does
EE = "/ee/E3"


def _registered(app: DragApp, n: int = 1, timeout: float = 30.0) -> None:
    deadline = time.perf_counter() + timeout
    while len(app.server.get_clients()) < n:
        if time.perf_counter() > deadline:
            raise RuntimeError("client never registered")
        time.sleep(0.02)


class SineDrag:
    """Moves E3's target along y like a hand would: 0.5 m amplitude, 0.25 Hz, sent at ``rate``.

    ``client`` given: as gizmo drag messages over the websocket (a browser sends 20 per second);
    otherwise through the app's API.
    """

    def __init__(self, app: DragApp, rate: float, client: ViserClient | None = None):
        self.app, self.rate, self.client = app, rate, client
        self.y0 = app.targets["E3"][:3, 3].copy()
        self.wxyz = np.asarray(app.gizmos["E3"].wxyz)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        t0 = time.perf_counter()
        if self.client is not None:
            self.client.drag_start("/targets/E3")
        while not self._stop.is_set():
            t = time.perf_counter() - t0
            p = self.y0 + np.array([0.0, 0.5 * math.sin(2 * math.pi * 0.25 * t), 0.0])
            if self.client is not None:
                self.client.drag_update("/targets/E3", p, self.wxyz)
            else:
                self.app.set_target("E3", p)
            self._stop.wait(1.0 / self.rate)
        if self.client is not None:
            self.client.drag_end("/targets/E3")

    def __enter__(self) -> SineDrag:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join()


def measure_stream(seconds: float) -> dict[str, float]:
    """Pose updates per second one websocket client receives while a drag moves the robot."""
    with DragApp("seed_tree", port=0) as app, ViserClient(app.url) as client:
        client.wait_for(lambda: BODY in client.positions and "E3 POE error" in client.labels())
        _registered(app)
        with SineDrag(app, 20.0, client):
            time.sleep(1.0)  # reach steady motion
            t0, frames0 = time.perf_counter(), client.frames_received
            time.sleep(seconds)
            t1, frames1 = time.perf_counter(), client.frames_received
            rate = app.loop_rate
        events = [
            e for e in client.pose_events(BODY, since=t0) if e.t <= t1 and e.kind == "position"
        ]
        gaps = np.diff([e.t for e in events]) * 1e3
        # Two updates make one gap; a short window on a loaded host may hold fewer (seen at
        # --seconds 1 with both cores busy): the gap figures are then NaN, not a crash.
        has_gaps = gaps.size > 0
        return {
            "pose_updates_per_s": len(events) / (t1 - t0),
            "frames_per_s": (frames1 - frames0) / (t1 - t0),
            "gap_median_ms": float(np.median(gaps)) if has_gaps else float("nan"),
            "gap_p95_ms": float(np.percentile(gaps, 95)) if has_gaps else float("nan"),
            "loop_rate_hz": rate,
        }


def measure_latency(samples: int) -> dict[str, list[float]]:
    """From a drag message to the first robot pose update, and to E3 within 1 mm of the target.

    The robot is at rest before each drag (no pose update for 150 ms), so the first update after
    the message is the robot's reaction. Steps alternate ±5 cm along y (the J9 slide).
    """
    first, settle = [], []
    with DragApp("seed_tree", port=0) as app, ViserClient(app.url) as client:
        client.wait_for(lambda: BODY in client.positions and "E3 POE error" in client.labels())
        _registered(app)
        base = app.targets["E3"][:3, 3].copy()
        wxyz = client.wxyzs["/targets/E3"]
        for k in range(samples):
            while True:  # wait for rest
                last = client.pose_events(BODY)
                if not last or time.perf_counter() - last[-1].t > 0.15:
                    break
                time.sleep(0.02)
            goal = base + np.array([0.0, 0.05 if k % 2 == 0 else 0.0, 0.0])
            t0 = client.drag("/targets/E3", goal, wxyz)
            client.wait_for(lambda t0=t0: any(e.t > t0 for e in client.pose_events(BODY, t0)), 5)
            ev = client.pose_events(BODY, since=t0)
            if ev:
                first.append((ev[0].t - t0) * 1e3)
            ok = client.wait_for(
                lambda goal=goal: np.linalg.norm(client.positions[EE] - goal) < 1e-3, 5
            )
            if ok:
                reached = [
                    e.t
                    for e in client.pose_events(EE, since=t0)
                    if e.kind == "position" and np.linalg.norm(np.array(e.value) - goal) < 1e-3
                ]
                settle.append((reached[0] - t0) * 1e3)
    return {"first_update_ms": first, "within_1mm_ms": settle}


def measure_headless_rates(seconds: float) -> dict[float, float]:
    """Achieved IK loop rate for several requested rates, no client connected."""
    out = {}
    for rate in (100.0, 200.0, 500.0, 1000.0):
        with DragApp("seed_tree", port=0, rate=rate) as app, SineDrag(app, 50.0):
            time.sleep(1.0)
            t0, n0 = time.perf_counter(), app.ticks
            time.sleep(seconds)
            out[rate] = (app.ticks - n0) / (time.perf_counter() - t0)
    return out


def measure_browser(seconds: float, screenshot: Path | None) -> dict[str, float]:
    """IK loop rate and received pose updates with headless Chromium connected.

    Chromium's viser client keeps its websocket in a worker; Playwright still reports the frames
    it receives, which are decoded here to count the robot's pose updates. Playwright delivers
    those events only while the script is inside a Playwright call, hence ``wait_for_timeout``.
    """
    from playwright.sync_api import sync_playwright

    with DragApp("seed_tree", port=0) as app, sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, args=list(CHROMIUM_ARGS))
        try:
            page = browser.new_page(viewport={"width": 1280, "height": 800})
            received: list[tuple[float, int]] = []  # (arrival, pose updates of BODY in frame)

            def on_frame(payload: bytes | str) -> None:
                if isinstance(payload, bytes):
                    n = sum(
                        1
                        for m in decode_frame(payload)
                        if m.get("type") == "SetPositionMessage" and m.get("name") == BODY
                    )
                    received.append((time.perf_counter(), n))

            page.on("websocket", lambda ws: ws.on("framereceived", on_frame))
            page.goto(app.url)
            _registered(app, timeout=60)
            client = next(iter(app.server.get_clients().values()))
            page.wait_for_timeout(3000)
            rates = []
            with SineDrag(app, 20.0):
                page.wait_for_timeout(1000)
                t0, n0 = time.perf_counter(), app.ticks
                while time.perf_counter() - t0 < seconds:
                    page.wait_for_timeout(500)
                    rates.append(app.loop_rate)
                t1, n1 = time.perf_counter(), app.ticks
            page.wait_for_timeout(200)  # deliver frames that arrived in the window
            window = [(t, n) for t, n in received if t0 <= t <= t1]
            app.reset_home()
            page.wait_for_timeout(1000)
            result = {
                "loop_rate_hz": (n1 - n0) / (t1 - t0),
                "loop_rate_min_hz": min(rates),
                "browser_frames_per_s": len(window) / (t1 - t0),
                "browser_pose_updates_per_s": sum(n for _, n in window) / (t1 - t0),
            }
            if screenshot is not None:
                _drag_and_shoot(app, client, page, screenshot)
            return result
        finally:
            browser.close()


def _drag_and_shoot(app: DragApp, client: viser.ClientHandle, page, path: Path) -> None:
    handle = app.gizmos["E3"]
    cam = client.camera
    size = (cam.image_height, cam.image_width)
    axis = wxyz_to_rotation(handle.wxyz)[:, 2]  # world +y
    grab = np.asarray(handle.position) + 0.85 * handle.scale * axis
    x0, y0 = project(cam.position, cam.wxyz, cam.fov, size, grab)
    x1, y1 = project(cam.position, cam.wxyz, cam.fov, size, grab + 1.5 * axis)
    page.mouse.move(x0, y0)
    page.mouse.down()
    page.mouse.move(x1, y1, steps=25)
    page.mouse.up()
    app.wait_converged(2e-3, 20)
    close = page.locator(".mantine-Notification-root button")
    if close.count():
        close.first.click()
    time.sleep(2.0)
    path.parent.mkdir(parents=True, exist_ok=True)
    page.screenshot(path=str(path))
    moved = app.targets["E3"][:3, 3] - app.model.fk(app.model.home_q())["E3"][:3, 3]
    print(f"screenshot {path}: E3 dragged by {np.round(moved, 3).tolist()} m", file=sys.stderr)


def _stats(ms: list[float]) -> str:
    if not ms:
        return "n/a"
    return (
        f"{statistics.median(ms):.1f} / {np.percentile(ms, 95):.1f} / {max(ms):.1f} (n = {len(ms)})"
    )


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=5.0, help="length of each window [s]")
    parser.add_argument("--samples", type=int, default=40, help="drags for the latency figures")
    parser.add_argument("--screenshot", type=Path, help="save the browser's view here")
    parser.add_argument("--no-browser", action="store_true", help="skip the Chromium figures")
    args = parser.parse_args()

    stream = measure_stream(args.seconds)
    latency = measure_latency(args.samples)
    rates = measure_headless_rates(min(args.seconds, 3.0))
    browser = None
    if not args.no_browser and os.path.exists(CHROMIUM):
        browser = measure_browser(args.seconds, args.screenshot)

    print(
        f"Measured {time.strftime('%Y-%m-%d')} on {platform.machine()}, {os.cpu_count()} cores, "
        f"Python {platform.python_version()}, viser {viser.__version__}; seed tree, solver qp "
        f"(daqp), POE ghost on, IK loop requested at 200 Hz, poses published at most 60 Hz.\n"
    )
    print("| figure | value |")
    print("| --- | --- |")
    print(
        f"| pose updates per second received by a websocket client (robot moving) | "
        f"{stream['pose_updates_per_s']:.1f} (frames {stream['frames_per_s']:.1f}/s; gap median "
        f"{stream['gap_median_ms']:.1f} ms, p95 {stream['gap_p95_ms']:.1f} ms) |"
    )
    print(
        "| drag message → first robot pose update, median / p95 / max [ms] | "
        f"{_stats(latency['first_update_ms'])} |"
    )
    print(
        "| drag message → E3 within 1 mm of a 5 cm step, median / p95 / max [ms] | "
        f"{_stats(latency['within_1mm_ms'])} |"
    )
    print(
        f"| IK loop rate with the websocket client connected, robot moving [Hz] | "
        f"{stream['loop_rate_hz']:.1f} |"
    )
    if browser is not None:
        print(
            f"| IK loop rate with headless Chromium connected, robot moving [Hz] | "
            f"{browser['loop_rate_hz']:.1f} (lowest 0.5 s window {browser['loop_rate_min_hz']:.1f})"
            " |"
        )
        print(
            f"| pose updates per second received by Chromium (robot moving) | "
            f"{browser['browser_pose_updates_per_s']:.1f} (frames "
            f"{browser['browser_frames_per_s']:.1f}/s) |"
        )
    for req, got in rates.items():
        print(f"| IK loop, requested {req:g} Hz, no client [Hz] | {got:.1f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
