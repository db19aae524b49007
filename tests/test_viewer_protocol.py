"""The drag app over the wire: a websocket client speaking viser's format drags and clicks.

No browser: :class:`viser_client.ViserClient` (tests/viser_client.py) sends what the web client
sends (``ViewerCameraMessage`` first, then gizmo drags and GUI updates) and decodes the pose
updates the server streams back. The CLI test starts ``treeik drag`` as a user would.
"""

from __future__ import annotations

import os
import queue
import socket
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import websockets.exceptions
import websockets.sync.client

from conftest import interrupt, running_cli, wait_line
from treeik.viewer.drag import DragApp
from viser_client import ViserClient, subprotocol

TOL = 2e-3  # [m]
TIMEOUT = 15.0  # [s]
REPO = Path(__file__).resolve().parents[1]
TREEIK = [sys.executable, "-c", "import sys; from treeik.cli import main; sys.exit(main())"]


@pytest.fixture
def app() -> Iterator[DragApp]:
    a = DragApp("seed_tree", port=0)
    a.start()
    yield a
    a.stop()


@pytest.fixture
def client(app: DragApp) -> Iterator[ViserClient]:
    c = ViserClient(app.url, timeout=TIMEOUT).connect()
    # The last GUI element and scene node the app creates: the whole replay has arrived.
    assert c.wait_for(lambda: "E3 POE error" in c.labels() and "/targets/E3" in c.wxyzs)
    # GUI callbacks fire only for registered clients; registration follows the camera message.
    assert c.wait_for(lambda: len(app.server.get_clients()) == 1)
    yield c
    c.close()


def near(client: ViserClient, name: str, goal: np.ndarray, tol: float = TOL):
    return lambda: name in client.positions and np.linalg.norm(client.positions[name] - goal) < tol


def test_wrong_subprotocol_is_closed_with_1002(app: DragApp) -> None:
    url = app.url.replace("http://", "ws://")
    ws = websockets.sync.client.connect(url, subprotocols=["viser-v0.0.0"], open_timeout=5)
    with ws, pytest.raises(websockets.exceptions.ConnectionClosed) as info:
        ws.recv(timeout=TIMEOUT)
    assert info.value.rcvd is not None and info.value.rcvd.code == 1002
    assert subprotocol().startswith("viser-v")
    assert app.server.get_clients() == {}


def test_client_is_registered_and_sees_the_scene(app: DragApp, client: ViserClient) -> None:
    assert len(app.server.get_clients()) == 1
    for f in app.frames:
        assert client.nodes[f"/targets/{f}"].type == "TransformControlsMessage"
        assert client.position(f"/ee/{f}") == pytest.approx(app.ee_poses()[f][:3, 3], abs=1e-6)
    assert "/ghost/L9" in client.nodes and "/robot/L9" in client.nodes
    labels = client.labels()
    for label in (
        "solver",
        "QP backend",
        "IK loop [Hz]",
        "POE ghost",
        "Snap targets to end-effectors",
    ):
        assert label in labels
    for f in app.frames:
        assert f"{f} position cost" in labels and f"{f} error" in labels


@pytest.mark.parametrize(
    ("frame", "delta"),
    [("E1", [0.0, 0.0, 0.3]), ("E2", [0.0, 0.3, 0.0]), ("E3", [0.0, 0.5, 0.0])],
)
def test_drag_message_moves_the_robot_to_the_new_target(
    app: DragApp, client: ViserClient, frame: str, delta: list[float]
) -> None:
    T = app.targets[frame]
    goal = T[:3, 3] + delta
    wxyz = client.wxyzs[f"/targets/{frame}"]
    others = {f: client.position(f"/ee/{f}") for f in app.frames if f != frame}
    client.drag(f"/targets/{frame}", goal, wxyz)
    # The server took the drag as the new target ...
    assert client.wait_for(lambda: np.allclose(app.targets[frame][:3, 3], goal, atol=1e-9))
    # ... and the pose updates streamed back bring the end-effector there.
    assert client.wait_for(near(client, f"/ee/{frame}", goal), TIMEOUT)
    assert len(client.pose_events("/robot/L1")) + len(client.pose_events("/robot/L9")) > 0
    for f, p in others.items():
        assert client.wait_for(near(client, f"/ee/{f}", p), TIMEOUT)  # the others held
    assert np.linalg.norm(app.ee_poses()[frame][:3, 3] - goal) < TOL


def test_reset_to_home_click(app: DragApp, client: ViserClient) -> None:
    home = app.model.fk(app.model.home_q())
    goal = home["E3"][:3, 3] + [0.0, -0.6, 0.0]
    client.drag("/targets/E3", goal, client.wxyzs["/targets/E3"])
    assert client.wait_for(near(client, "/ee/E3", goal), TIMEOUT)
    client.click("Reset to home")
    for f in app.frames:
        # viser skips pose updates within np.allclose (rtol 1e-5) of the last one sent.
        assert client.wait_for(near(client, f"/ee/{f}", home[f][:3, 3], 1e-3), TIMEOUT)
        assert client.wait_for(near(client, f"/targets/{f}", home[f][:3, 3], 1e-9))
    assert np.max(np.abs(app.q - app.model.home_q())) < 1e-6


def test_gui_inputs_change_the_server_state(app: DragApp, client: ViserClient) -> None:
    client.set_value("E2 enabled", False)
    assert client.wait_for(lambda: not app.controls["E2"].enabled)
    client.set_value("E1 orientation cost", 2.5)
    assert client.wait_for(lambda: app.controls["E1"].orientation_cost == 2.5)
    client.set_value("solver", "poe-lm")
    assert client.wait_for(lambda: app.solver_name == "poe-lm")
    client.set_value("POE ghost", False)
    assert client.wait_for(lambda: not app.ghost_enabled)
    # Read-outs arrive as GUI updates: the loop rate is a positive number.
    rate = client.element("IK loop [Hz]")
    assert client.wait_for(lambda: isinstance(rate.value, float | int) and rate.value > 0)


def _listeners(port: int) -> list[str]:
    """Local addresses in LISTEN state on ``port``, from /proc/net/tcp{,6}."""
    out = []
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        if not os.path.exists(table):
            continue
        with open(table) as fh:
            for line in fh.readlines()[1:]:
                local, state = line.split()[1], line.split()[3]
                addr, port_hex = local.rsplit(":", 1)
                if state == "0A" and int(port_hex, 16) == port:
                    out.append(addr)
    return out


def _drain(lines: queue.Queue[str]) -> list[str]:
    out = []
    while not lines.empty():
        out.append(lines.get_nowait())
    return out


def test_cli_starts_on_loopback_follows_a_drag_and_stops_on_ctrl_c() -> None:
    with running_cli("drag", "--port", "0") as (proc, lines):
        url = wait_line(lines, r"open (http://127\.0\.0\.1:(\d+))").group(1)
        port = int(url.rsplit(":", 1)[1])
        # Loopback only: 0100007F is 127.0.0.1 in /proc's byte order.
        assert _listeners(port) == ["0100007F"]
        with ViserClient(url, timeout=TIMEOUT) as c:
            assert c.wait_for(lambda: "/ee/E3" in c.positions and "/targets/E3" in c.wxyzs)
            goal = c.positions["/ee/E3"] + [0.0, 0.5, 0.0]
            c.drag("/targets/E3", goal, c.wxyzs["/targets/E3"])
            reached = c.wait_for(near(c, "/ee/E3", goal), TIMEOUT)
            assert reached, f"E3 at {c.positions['/ee/E3']}; output: {_drain(lines)}"
        interrupt(proc)
    assert _listeners(port) == []


def test_cli_busy_port_is_one_line_and_exit_2() -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        res = subprocess.run(
            [*TREEIK, "drag", "--port", str(port)],
            capture_output=True,
            text=True,
            timeout=60,
            cwd=REPO,
        )
    assert res.returncode == 2
    assert res.stderr.strip().splitlines() == [
        f"treeik drag: error: port {port} on 127.0.0.1 is already in use; pass another --port "
        "(or --port 0 for any free port)"
    ]


def test_cli_other_host_prints_a_network_warning() -> None:
    with running_cli("drag", "--port", "0", "--host", "0.0.0.0", "planar_2r") as (proc, lines):
        wait_line(lines, r"open http://")
        wait_line(lines, r"warning: listening on 0\.0\.0\.0: .*reachable from the network")
        interrupt(proc)


def test_cli_com_frame_gets_a_translation_only_gizmo() -> None:
    """``--frames ...,com`` on the floating-base humanoid: a gizmo at the centre of mass with
    its rotation rings off; with a POE solver, one line and exit 2."""
    with running_cli("drag", "humanoid", "--frames", "left_foot,com", "--port", "0") as (
        proc,
        lines,
    ):
        url = wait_line(lines, r"open (http://127\.0\.0\.1:\d+)").group(1)
        with ViserClient(url, timeout=TIMEOUT) as c:
            assert c.wait_for(lambda: "/targets/com" in c.nodes and "/ee/com" in c.positions)
            props = c.nodes["/targets/com"].props
            assert props["disable_rotations"] is True
            assert c.nodes["/targets/left_foot"].props["disable_rotations"] is False
            assert c.position("/ee/com") == pytest.approx(c.position("/targets/com"), abs=1e-6)
        interrupt(proc)
    res = subprocess.run(
        [*TREEIK, "drag", "humanoid", "--frames", "left_foot,com", "--solver", "poe"],
        capture_output=True,
        text=True,
        timeout=60,
        cwd=REPO,
    )
    assert res.returncode == 2
    assert res.stderr.strip().splitlines() == [
        "treeik drag: error: solver 'poe' cannot track the centre of mass (com); use --solver qp"
    ]
