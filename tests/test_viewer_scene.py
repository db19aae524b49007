"""The scene layer: every MJCF geom type reaches a client with its colour, posed atomically."""

from __future__ import annotations

import socket
from collections.abc import Iterator

import mujoco
import numpy as np
import pytest

from treeik.errors import ViewerError
from treeik.model import RobotModel, load_model
from treeik.viewer.meshes import capsule_mesh
from treeik.viewer.scene import (
    RobotScene,
    Viewer,
    geom_rgba,
    network_warning,
    open_server,
    robot_bounds,
)
from viser_client import ViserClient

# One geom of every type viser can draw, a material colour, a textured material, a translucent
# geom and a collision geom in group 3 (hidden, as in MuJoCo's viewer).
ALL_GEOMS = """
<mujoco model="all_geoms">
  <asset>
    <mesh name="tet" vertex="0 0 0  0.2 0 0  0 0.2 0  0 0 0.2"/>
    <hfield name="bumps" nrow="3" ncol="4" size="1 0.5 0.2 0.1"
            elevation="0 0 0 0  0 1 1 0  0 0 0 0"/>
    <material name="red" rgba="0.9 0.1 0.1 1"/>
    <texture name="checker" type="2d" builtin="checker" rgb1="1 1 1" rgb2="0 0 0"
             width="64" height="64"/>
    <material name="tiles" texture="checker" rgba="1 1 1 1"/>
  </asset>
  <worldbody>
    <geom name="floor" type="plane" size="2 3 0.1" material="tiles"/>
    <geom name="sky" type="plane" size="0 0 1" pos="0 0 5" rgba="0.2 0.3 0.9 1"/>
    <geom name="terrain" type="hfield" hfield="bumps" pos="3 0 0" rgba="0.4 0.3 0.2 1"/>
    <body name="a" pos="0 0 0.5">
      <joint name="ja" type="hinge" axis="0 0 1"/>
      <geom name="box" type="box" size="0.1 0.2 0.3" rgba="0 1 0 1"/>
      <geom name="sphere" type="sphere" size="0.15" pos="0.5 0 0" material="red"/>
      <geom name="capsule" type="capsule" size="0.05 0.25" pos="0 0.5 0"/>
      <geom name="hidden" type="box" size="1 1 1" group="3"/>
      <body name="b" pos="1 0 0">
        <joint name="jb" type="slide" axis="1 0 0" range="-1 1"/>
        <geom name="cylinder" type="cylinder" size="0.1 0.4" rgba="0 0 1 0.5"/>
        <geom name="ellipsoid" type="ellipsoid" size="0.1 0.2 0.3" pos="0 0 0.6"/>
        <geom name="mesh" type="mesh" mesh="tet" pos="0 0.4 0"/>
        <site name="tip" pos="0.2 0 0"/>
      </body>
    </body>
  </worldbody>
</mujoco>
"""


@pytest.fixture(scope="module")
def all_geoms(tmp_path_factory: pytest.TempPathFactory) -> RobotModel:
    path = tmp_path_factory.mktemp("mjcf") / "all_geoms.xml"
    path.write_text(ALL_GEOMS)
    return load_model(path)


@pytest.fixture
def viewer(all_geoms: RobotModel) -> Iterator[Viewer]:
    v = Viewer(all_geoms, port=0)
    yield v
    v.close()


def test_every_geom_type_reaches_the_client_with_its_colour(viewer: Viewer) -> None:
    with ViserClient(viewer.url) as client:
        assert client.wait_for(lambda: "/robot/b/mesh" in client.nodes)
        nodes = client.nodes
        kinds = {n.split("/")[-1]: nodes[n].type for n in nodes if n.startswith("/robot/")}
        assert kinds["box"] == "BoxMessage"
        assert kinds["sphere"] == "IcosphereMessage"
        assert kinds["ellipsoid"] == "IcosphereMessage"
        assert kinds["cylinder"] == "CylinderMessage"
        assert kinds["capsule"] == "MeshMessage"  # viser has no capsule primitive
        assert kinds["mesh"] == "MeshMessage"
        assert kinds["floor"] == "GridMessage" and kinds["sky"] == "GridMessage"
        assert kinds["terrain"] == "MeshMessage"
        assert "hidden" not in kinds  # group 3, like MuJoCo's viewer
        props = {n.split("/")[-1]: nodes[n].props for n in nodes if n.startswith("/robot/")}
        assert props["box"]["dimensions"] == pytest.approx([0.2, 0.4, 0.6])
        assert props["box"]["color"] == [0, 255, 0]
        assert props["sphere"]["color"] == pytest.approx([230, 26, 26], abs=1)  # material
        assert props["sphere"]["radius"] == pytest.approx(0.15)
        assert props["ellipsoid"]["scale"] == pytest.approx([0.1, 0.2, 0.3])
        assert props["cylinder"]["height"] == pytest.approx(0.8)
        assert props["cylinder"]["opacity"] == pytest.approx(0.5)
        assert props["floor"]["width"] == pytest.approx(4.0)
        assert props["floor"]["height"] == pytest.approx(6.0)
        assert props["sky"]["infinite_grid"] is True  # size 0 means infinite in MuJoCo
        # Checker of white and black: the mean colour is mid-grey.
        assert props["floor"]["plane_color"] == pytest.approx([128, 128, 128], abs=2)
        assert props["sky"]["plane_color"] == pytest.approx([51, 77, 230], abs=1)


def test_geom_rgba_follows_mujoco_precedence(all_geoms: RobotModel) -> None:
    mj = all_geoms.mj
    gid = {mj.geom(g).name: g for g in range(mj.ngeom)}
    assert geom_rgba(mj, gid["sphere"]) == pytest.approx([0.9, 0.1, 0.1, 1])  # material
    assert geom_rgba(mj, gid["box"]) == pytest.approx([0, 1, 0, 1])  # own rgba
    assert geom_rgba(mj, gid["capsule"]) == pytest.approx([0.5, 0.5, 0.5, 1])  # default


def test_hfield_mesh_follows_the_elevation(all_geoms: RobotModel) -> None:
    from treeik.viewer.scene import hfield_mesh

    verts, faces = hfield_mesh(all_geoms.mj, 0)
    assert verts.shape == (12, 3) and faces.shape == (2 * 2 * 3, 3)
    assert verts[:, 0].min() == pytest.approx(-1.0) and verts[:, 1].max() == pytest.approx(0.5)
    # The two raised samples sit in the middle row at x = ±1/3, 0.2 m up.
    top = verts[verts[:, 2] > 0.1]
    assert top[:, 2] == pytest.approx([0.2, 0.2], abs=1e-6)
    assert sorted(top[:, 0]) == pytest.approx([-1 / 3, 1 / 3], abs=1e-6)
    assert top[:, 1] == pytest.approx([0.0, 0.0], abs=1e-6)


def test_capsule_mesh_spans_radius_plus_half_length() -> None:
    verts, faces = capsule_mesh(0.05, 0.25)
    assert verts.min(axis=0) == pytest.approx([-0.05, -0.05, -0.30], abs=1e-6)
    assert verts.max(axis=0) == pytest.approx([0.05, 0.05, 0.30], abs=1e-6)
    assert faces.max() < len(verts)


def test_update_sends_every_body_pose_in_one_frame(viewer: Viewer, all_geoms: RobotModel) -> None:
    scene = viewer.robot
    assert scene.node_names == ["/robot/a", "/robot/b"]
    with ViserClient(viewer.url) as client:
        assert client.wait_for(lambda: "/robot/b" in client.positions)
        n0 = len(client.events)
        q = np.array([0.7, 0.3])
        data = scene.update_q(q)
        assert client.wait_for(
            lambda: np.allclose(client.positions["/robot/b"], data.xpos[2], atol=1e-5)
        )
        events = [e for e in client.events[n0:] if e.name.startswith("/robot/")]
        # Everything that changed (a only turns in place), all in one websocket frame.
        assert {(e.name, e.kind) for e in events} == {
            ("/robot/a", "wxyz"),
            ("/robot/b", "position"),
            ("/robot/b", "wxyz"),
        }
        assert len({e.t for e in events}) == 1
        assert client.wxyzs["/robot/a"] == pytest.approx(data.xquat[1], abs=1e-6)
        # MuJoCo's own FK of the same q: body b sits 1.3 m along a's rotated x axis.
        expected = np.array([1.3 * np.cos(0.7), 1.3 * np.sin(0.7), 0.5])
        assert client.positions["/robot/b"] == pytest.approx(expected, abs=1e-5)


def test_viewer_draws_end_effector_and_target_axes_paths_and_traces(viewer: Viewer) -> None:
    circle = np.array([[np.cos(a), np.sin(a), 1.0] for a in np.linspace(0, 2 * np.pi, 50)])
    viewer.set_path("tip", circle)
    T_target = np.eye(4)
    T_target[:3, 3] = [1.0, 0.5, 0.5]
    for k in range(20):
        viewer.show(np.array([0.05 * k, 0.0]), {"tip": T_target}, force=True)
    with ViserClient(viewer.url) as client:
        assert client.wait_for(lambda: "/traces/tip" in client.nodes)
        assert client.nodes["/paths/tip"].type == "LineSegmentsMessage"
        assert client.nodes["/traces/tip"].type == "LineSegmentsMessage"
        assert client.nodes["/ee/tip"].type == "FrameMessage"
        assert client.position("/targets_axes/tip") == pytest.approx([1.0, 0.5, 0.5])
    trace = viewer.traces["tip"].points
    assert len(trace) == 20  # one point per tick: each moved more than min_step
    radius = np.linalg.norm(trace[:, :2], axis=1)
    assert radius == pytest.approx(np.full(20, np.hypot(1.2, 0.0)), abs=1e-9)


def test_ghost_scene_is_translucent_and_tinted(viewer: Viewer, all_geoms: RobotModel) -> None:
    ghost = RobotScene(viewer.server, all_geoms, root="/ghost", opacity=0.3, tint=(1, 2, 3))
    with ViserClient(viewer.url) as client:
        assert client.wait_for(lambda: "/ghost/b/mesh" in client.nodes)
        box = client.nodes["/ghost/a/box"].props
        assert box["opacity"] == pytest.approx(0.3) and box["color"] == [1, 2, 3]
    assert ghost.node_names == ["/ghost/a", "/ghost/b"]


def test_camera_frames_the_seed_tree() -> None:
    model = load_model("seed_tree")
    lo, hi = robot_bounds(model)
    sites = model.fk(model.home_q())
    for T in sites.values():
        assert np.all(T[:3, 3] >= lo - 1e-9) and np.all(T[:3, 3] <= hi + 1e-9)
    assert hi[2] - lo[2] > 6.0  # the trunk stands 6 m tall
    with Viewer(model, port=0) as v:
        cam = v.server.initial_camera
        # Aimed near the robot's centre (nudged sideways for the GUI panel), from outside it.
        assert np.linalg.norm(cam.look_at - (lo + hi) / 2) < 0.25 * np.linalg.norm(hi - lo)
        assert np.linalg.norm(cam.position - (lo + hi) / 2) > np.linalg.norm(hi - lo) / 2


def test_busy_port_is_an_error_not_a_silent_move() -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        busy = s.getsockname()[1]
        with pytest.raises(ViewerError, match=f"port {busy} .* already in use"):
            open_server("127.0.0.1", busy)


def test_unbindable_host_is_an_error() -> None:
    with pytest.raises(ViewerError, match=r"cannot (listen|resolve)"):
        open_server("192.0.2.1", 0)  # TEST-NET-1: not an address of this machine


def test_network_warning_only_off_loopback() -> None:
    assert network_warning("127.0.0.1") is None
    assert network_warning("localhost") is None
    warning = network_warning("0.0.0.0")
    assert warning is not None and "reachable from the network" in warning


def test_kinematics_of_update_match_mujoco(all_geoms: RobotModel) -> None:
    data = mujoco.MjData(all_geoms.mj)
    data.qpos[:] = [0.2, -0.4]
    mujoco.mj_kinematics(all_geoms.mj, data)
    with Viewer(all_geoms, port=0) as v:
        v.robot.update(data)
        with ViserClient(v.url) as client:
            assert client.wait_for(lambda: "/robot/b" in client.positions)
            assert client.positions["/robot/b"] == pytest.approx(data.xpos[2], abs=1e-6)
            assert client.wxyzs["/robot/b"] == pytest.approx(data.xquat[2], abs=1e-6)


def test_runner_streams_through_tick_callback() -> None:
    from treeik.runner import run
    from treeik.scenario import load_scenario

    sc = load_scenario("scenarios/2r_circle.toml").with_overrides(duration=2.0)
    with Viewer(sc.model, [f.frame for f in sc.frames], port=0) as v:
        v.draw_scenario(sc)
        with ViserClient(v.url) as client:
            assert client.wait_for(lambda: "/paths/tool" in client.nodes)
            # Speed 2: 20 samples/s, below the viewer's 60 publishes/s, so every sample is drawn.
            result = run(sc, on_tick=v.tick_callback(speed=2.0, duration=sc.duration))
            final = result.p_actual["tool"][-1]
            assert client.wait_for(lambda: "/ee/tool" in client.positions)
            assert client.wait_for(
                lambda: np.allclose(client.positions["/ee/tool"], final, atol=1e-4)
            )
            assert client.position("/targets_axes/tool") == pytest.approx(
                result.p_target["tool"][-1], abs=1e-4
            )
            assert "/traces/tool" in client.nodes
        trace = v.traces["tool"].points
        # The actual path, sampled at most 60 times a second, lies on the report's circle.
        radius = np.linalg.norm(trace[:, :2] - [2.5, 2.5], axis=1)
        assert len(trace) >= 10 and np.max(np.abs(radius - np.sqrt(0.5))) < 1e-3
        assert trace[-1] == pytest.approx(final, abs=1e-12)


def test_pacer_holds_samples_to_speed_and_stops() -> None:
    import threading
    import time

    from treeik.viewer.scene import Pacer, PlaybackStoppedError

    stop, pause = threading.Event(), threading.Event()
    pacer = Pacer(speed=4.0, paused=pause, stopped=stop)
    t0 = time.perf_counter()
    pacer.wait_until(0.0)  # the first sample sets the clock and is due at once
    # Lower bounds are the pacer's promise; upper ones only catch a wait that should not be
    # there, with room for a loaded shared machine.
    assert time.perf_counter() - t0 < 0.5
    pacer.wait_until(0.4)  # 0.4 s of sample time at 4x: 0.1 s of wall time
    held = time.perf_counter() - t0
    assert 0.1 - 1e-3 <= held < 0.1 + 0.5, held
    pacer.wait_until(0.2)  # already past: no wait
    assert time.perf_counter() - t0 - held < 0.5
    # A 0.3 s pause does not count as run time: 0.8 s is due 0.1 s later plus the pause.
    pause.set()
    threading.Timer(0.3, pause.clear).start()
    pacer.wait_until(0.8)
    total = time.perf_counter() - t0
    assert 0.2 + 0.3 - 1e-3 <= total < 0.5 + 0.5, total
    stop.set()
    t1 = time.perf_counter()
    with pytest.raises(PlaybackStoppedError):
        pacer.wait_until(100.0)
    assert time.perf_counter() - t1 < 1.0  # stop takes effect at once, not at t = 100 s
    with pytest.raises(ViewerError, match="speed"):
        Pacer(speed=0.0)
