"""The drag app, server side: gizmo callbacks move targets, the IK loop makes the robot follow.

Drags are chosen to be reachable by the report's tree with every other target held (its 9
joints can hold 3 positions, not 3 full poses, so the app defaults to position-only tasks):
E3 along y is the J9 slide, E3 along x turns J8 while J9 takes up the radius, E2 along y is J6
with J9 compensating, E1 along z turns J5.
"""

from __future__ import annotations

import socket
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import pytest
import viser

from treeik.errors import SolverError, TargetError, ViewerError
from treeik.model import load_model, rotation_to_wxyz
from treeik.viewer.drag import DragApp, default_orientation_cost, pose_error

TOL = 2e-3  # [m] convergence tolerance of the live loop (it keeps polishing below this)
TIMEOUT = 15.0  # [s] generous: 2 shared cores


def wait(pred: Callable[[], bool], timeout: float = TIMEOUT) -> bool:
    deadline = time.perf_counter() + timeout
    while time.perf_counter() < deadline:
        if pred():
            return True
        time.sleep(0.01)
    return pred()


@pytest.fixture
def app() -> Iterator[DragApp]:
    a = DragApp("seed_tree", port=0)
    a.start()
    # The first POE step of a process loads its compiled kernel: start once the loop runs.
    assert wait(lambda: a.ticks > 20)
    yield a
    a.stop()


def let_ticks(app: DragApp, n: int = 40) -> None:
    """Wait until the loop has ticked ``n`` more times (a "did not move" check must not pass
    because the loop stalled)."""
    t0 = app.ticks
    assert wait(lambda: app.ticks >= t0 + n), f"the IK loop stalled at {app.ticks} ticks"


def drag_by_callback(app: DragApp, frame: str, delta: np.ndarray) -> np.ndarray:
    """Move a gizmo as viser does on a client message, then run the app's callback."""
    h = app.gizmos[frame]
    goal = np.asarray(h.position) + delta
    for phase, p in (("start", h.position), ("update", goal), ("end", goal)):
        h.position = p  # viser sets the handle's pose before calling the callbacks
        app.gizmo_callbacks[frame](
            viser.TransformControlsEvent(client=None, client_id=None, target=h, phase=phase)
        )
    return goal


def test_defaults_are_position_only_for_the_report_tree(app: DragApp) -> None:
    assert app.frames == ["E1", "E2", "E3"]
    assert default_orientation_cost(app.model, 3) == 0.0  # 9 joints < 18 pose numbers
    assert {c.orientation_cost for c in app.controls.values()} == {0.0}
    assert app.url.startswith("http://127.0.0.1:")
    assert app.server.get_host() == "127.0.0.1"
    assert app.warning is None


@pytest.mark.parametrize(
    ("frame", "delta"),
    [("E3", [0.0, 0.5, 0.0]), ("E3", [1.0, 0.0, 0.0]), ("E2", [0.0, 0.3, 0.0])],
)
def test_gizmo_callback_moves_target_and_robot_follows(
    app: DragApp, frame: str, delta: list[float]
) -> None:
    before = app.ee_poses()
    goal = drag_by_callback(app, frame, np.array(delta))
    assert app.targets[frame][:3, 3] == pytest.approx(goal)
    assert not app.controls[frame].dragging  # "end" was seen last
    assert app.wait_converged(TOL, TIMEOUT)
    after = app.ee_poses()
    assert np.linalg.norm(after[frame][:3, 3] - goal) < TOL
    assert np.linalg.norm(after[frame][:3, 3] - before[frame][:3, 3]) > 0.25
    for other in set(app.frames) - {frame}:  # the other targets held
        assert np.linalg.norm(after[other][:3, 3] - before[other][:3, 3]) < TOL


def test_slide_drag_is_taken_up_by_the_slide(app: DragApp) -> None:
    drag_by_callback(app, "E3", np.array([0.0, 0.5, 0.0]))
    assert app.wait_converged(1e-4, TIMEOUT)
    j9 = app.model.joint("J9").qpos_adr
    q = app.q
    assert q[j9] == pytest.approx(0.5, abs=1e-3)
    # The other joints may wander in the QP's transient but end near home (posture task).
    assert np.max(np.abs(np.delete(q, j9))) < 0.05


def test_dragging_flag_follows_the_phases(app: DragApp) -> None:
    h = app.gizmos["E1"]
    cb = app.gizmo_callbacks["E1"]
    cb(viser.TransformControlsEvent(client=None, client_id=None, target=h, phase="start"))
    assert app.controls["E1"].dragging
    cb(viser.TransformControlsEvent(client=None, client_id=None, target=h, phase="end"))
    assert not app.controls["E1"].dragging


def test_rotating_a_gizmo_sets_the_target_orientation(app: DragApp) -> None:
    h = app.gizmos["E1"]
    h.wxyz = (np.cos(0.2), np.sin(0.2), 0.0, 0.0)  # 0.4 rad about x
    app.gizmo_callbacks["E1"](
        viser.TransformControlsEvent(client=None, client_id=None, target=h, phase="update")
    )
    T = app.targets["E1"]
    assert T[:3, :3] @ [0, 1, 0] == pytest.approx([0, np.cos(0.4), np.sin(0.4)], abs=1e-9)


def test_orientation_task_turns_the_end_effector(app: DragApp) -> None:
    # E1 alone, full pose: turning it about x in place is a planar motion of J1-J3 and J5.
    app.set_costs("E2", enabled=False)
    app.set_costs("E3", enabled=False)
    app.set_costs("E1", orientation=1.0)
    T = app.targets["E1"]
    Rx = np.array([[1, 0, 0], [0, np.cos(0.3), -np.sin(0.3)], [0, np.sin(0.3), np.cos(0.3)]])
    app.set_target("E1", T[:3, 3], rotation_to_wxyz(Rx @ T[:3, :3]))
    assert app.targets["E1"][:3, :3] == pytest.approx(Rx @ T[:3, :3], abs=1e-9)
    assert wait(lambda: app.errors()["E1"].rotation < 1e-3 and app.errors()["E1"].position < TOL)
    R = app.ee_poses()["E1"][:3, :3]
    assert pose_error(np.eye(4), _rot4(R.T @ T[:3, :3])).rotation == pytest.approx(0.3, abs=1e-3)


def _rot4(R: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = R
    return T


def test_disabled_frame_is_ignored(app: DragApp) -> None:
    app.set_costs("E3", enabled=False)
    app.set_target("E3", app.targets["E3"][:3, 3] + [0.0, 2.0, 0.0])
    let_ticks(app)  # E1 and E2 are stepped each tick; E3 pulls nothing
    assert np.max(np.abs(app.q - app.model.home_q())) < 1e-6
    assert app.errors()["E3"].position == pytest.approx(2.0, abs=1e-6)
    app.set_costs("E3", enabled=True)
    assert app.wait_converged(TOL, TIMEOUT)


def test_costs_are_validated_and_shown_in_the_gui(app: DragApp) -> None:
    with pytest.raises(TargetError, match="position_cost"):
        app.set_costs("E1", position=-1.0)
    app.set_costs("E2", position=3.0, orientation=0.5)
    assert app.gui["E2.position_cost"].value == pytest.approx(3.0)
    assert app.gui["E2.orientation_cost"].value == pytest.approx(0.5)
    with pytest.raises(ViewerError, match="not a dragged frame"):
        app.set_costs("nope", position=1.0)


def test_reset_to_home_restores_robot_targets_and_gizmos(app: DragApp) -> None:
    drag_by_callback(app, "E3", np.array([1.0, 0.0, 0.0]))
    assert app.wait_converged(TOL, TIMEOUT)
    assert np.max(np.abs(app.q - app.model.home_q())) > 0.05
    app.reset_home()
    home = app.model.fk(app.model.home_q())
    assert np.array_equal(app.q, app.model.home_q())
    for f in app.frames:
        assert app.targets[f] == pytest.approx(home[f])
        assert np.asarray(app.gizmos[f].position) == pytest.approx(home[f][:3, 3])
    let_ticks(app)  # the loop keeps it there
    assert np.max(np.abs(app.q - app.model.home_q())) < 1e-6


def test_snap_targets_to_end_effectors(app: DragApp) -> None:
    # Unreachable while E2 and E3 hold: the robot stops short, then snap ends the pull.
    app.set_target("E1", app.targets["E1"][:3, 3] + [1.5, 0.0, 0.0])
    let_ticks(app, 100)
    assert max(e.position for e in app.errors().values()) > 0.05
    app.snap_targets()
    errs = app.errors()
    assert max(e.position for e in errs.values()) < 1e-3
    q = app.q
    let_ticks(app)  # the pull has ended: the robot stays where it stopped
    assert np.max(np.abs(app.q - q)) < 1e-3
    for f in app.frames:
        assert np.asarray(app.gizmos[f].position) == pytest.approx(app.targets[f][:3, 3])


def test_ghost_tracks_the_same_targets_with_poe(app: DragApp) -> None:
    goal = drag_by_callback(app, "E3", np.array([0.0, -0.8, 0.0]))
    assert app.wait_converged(TOL, TIMEOUT, ghost=True)
    ghost = app.ee_poses(ghost=True)
    assert np.linalg.norm(ghost["E3"][:3, 3] - goal) < TOL
    assert app._ghost_solver is not None and app._ghost_solver.name == "poe"
    app.gui["ghost"].value = False  # as the checkbox would: viser runs the update callback
    assert wait(lambda: not app.ghost_enabled)
    q_ghost = app.q_ghost
    drag_by_callback(app, "E3", np.array([0.0, 1.0, 0.0]))
    assert app.wait_converged(TOL, TIMEOUT)
    assert np.array_equal(app.q_ghost, q_ghost)  # the ghost no longer steps


def test_switching_solver_and_backend(app: DragApp) -> None:
    app.set_solver("poe")
    goal = drag_by_callback(app, "E2", np.array([0.0, -0.4, 0.0]))
    assert app.wait_converged(TOL, TIMEOUT)
    assert np.linalg.norm(app.ee_poses()["E2"][:3, 3] - goal) < TOL
    with pytest.raises(SolverError, match="unknown solver"):
        app.set_solver("simplex")
    assert app.solver_name == "poe"
    from treeik.solvers.registry import installed_backends

    other = [b for b in installed_backends() if b != "daqp"]
    if other:
        app.set_solver("qp", other[0])
        assert app.backend == other[0]
        goal = drag_by_callback(app, "E3", np.array([0.0, 0.4, 0.0]))
        assert app.wait_converged(TOL, TIMEOUT)


def test_readouts_show_errors_and_loop_rate(app: DragApp) -> None:
    # Every task off: the robot holds still, so each error is exactly the target's offset.
    for f in app.frames:
        app.set_costs(f, enabled=False)
    E1 = app.targets["E1"][:3, 3]
    app.set_target("E1", E1 + np.array([1.5, 0.0, 0.0]))
    # Read-outs refresh at 5 Hz: each shows the state's value within a second.
    assert wait(lambda: app.gui["E1.error"].value == "1.50e+00 m, rotation free (cost 0)", 2.0), (
        app.gui["E1.error"].value
    )
    assert app.gui["E2.error"].value == "0.00e+00 m, rotation free (cost 0)"
    assert app.gui["E1.ghost_error"].value == "1.50e+00 m, rotation free (cost 0)"
    app.set_target("E1", E1 + np.array([0.0, 0.3, 0.4]))
    assert wait(lambda: app.gui["E1.error"].value == "5.00e-01 m, rotation free (cost 0)", 2.0)
    # The rate read-out is the loop's own measurement, rounded to 0.1 Hz.
    assert wait(lambda: app.loop_rate > 0 and app.gui["rate"].value == round(app.loop_rate, 1))
    assert app.ticks > 0 and app.step_errors == 0


def test_readout_shows_no_error_for_a_zero_cost_component(app: DragApp) -> None:
    """A component with cost 0 is no goal: its read-out says so instead of a distance the
    solver never tried to close (a pelvis read "error 9.03e-02 m" at position cost 0)."""
    for f in app.frames:
        app.set_costs(f, enabled=False)
    E1 = app.targets["E1"][:3, 3]
    app.set_target("E1", E1 + np.array([0.5, 0.0, 0.0]))
    app.set_costs("E1", position=0.0)
    assert wait(lambda: app.gui["E1.error"].value.startswith("position free (cost 0)"), 2.0), (
        app.gui["E1.error"].value
    )
    app.set_costs("E1", position=1.0, orientation=0.0)
    assert wait(lambda: app.gui["E1.error"].value == "5.00e-01 m, rotation free (cost 0)", 2.0), (
        app.gui["E1.error"].value
    )


def test_other_model_and_frames(tmp_path) -> None:
    with DragApp("planar_2r", port=0) as a:
        assert a.frames == ["tool"]
        goal = drag_by_callback(a, "tool", np.array([-0.5, 0.5, 0.0]))
        assert a.wait_converged(TOL, TIMEOUT)
        assert np.linalg.norm(a.ee_poses()["tool"][:3, 3] - goal) < TOL
    with pytest.raises(ViewerError, match="twice"):
        DragApp("seed_tree", ["E1", "E1"], port=0)
    with pytest.raises(Exception, match="unknown frame"):
        DragApp("seed_tree", ["E9"], port=0)


def test_busy_port_raises_and_nothing_is_left_running() -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        a = DragApp("seed_tree", port=s.getsockname()[1])
        with pytest.raises(ViewerError, match="already in use"):
            a.start()
        assert not a.running and a.viewer is None


def test_stop_is_idempotent_and_ends_the_loop() -> None:
    a = DragApp("seed_tree", port=0)
    a.start()
    thread = a._thread
    assert thread is not None and thread.is_alive()
    a.stop()
    a.stop()
    assert not thread.is_alive() and a.wait(0)


def test_pose_error_metric() -> None:
    T = np.eye(4)
    U = np.eye(4)
    U[:3, 3] = [0.3, 0.4, 0.0]
    U[:3, :3] = [[1, 0, 0], [0, np.cos(0.5), -np.sin(0.5)], [0, np.sin(0.5), np.cos(0.5)]]
    e = pose_error(T, U)
    assert e.position == pytest.approx(0.5) and e.rotation == pytest.approx(0.5)


SCENARIO = "scenarios/2r_circle.toml"


def test_scenario_plays_pauses_and_finishes() -> None:
    from treeik.scenario import load_scenario

    sc = load_scenario(SCENARIO)
    with DragApp("planar_2r", solver="poe", port=0) as a:
        a.play_scenario(sc, speed=10.0)  # 20 s circle in ~2 s
        assert wait(lambda: a.play_time > 2.0)
        a.pause_scenario(True)
        time.sleep(0.1)
        t_paused = a.play_time
        time.sleep(0.4)
        assert a.play_time == t_paused and a.playing
        a.pause_scenario(False)
        assert wait(lambda: not a.playing)
        assert a.scenario_state.startswith("done 2r_circle (poe): tolerance met")
        end = sc.trajectories()["tool"].sample(sc.duration).T_world_target[:3, 3]
        assert np.linalg.norm(a.ee_poses()["tool"][:3, 3] - end) < 1e-6
        assert "tool" in a.viewer.paths  # the desired circle
        trace = a.viewer.traces["tool"].points  # the actual path, on the circle
        radius = np.linalg.norm(trace[:, :2] - [2.5, 2.5], axis=1)
        assert len(trace) > 20 and np.max(np.abs(radius - np.sqrt(0.5))) < 1e-3
        assert a.errors()["tool"].position < 1e-6  # targets snapped to the final pose


def test_scenario_stop_and_model_mismatch() -> None:
    with DragApp("planar_2r", solver="poe", port=0) as a:
        a.play_scenario(SCENARIO, speed=1.0)
        assert wait(lambda: a.play_time > 0.1)
        a.stop_scenario()
        assert not a.playing and a.scenario_state.startswith("stopped at")
    with DragApp("seed_tree", port=0) as b, pytest.raises(ViewerError, match="for model"):
        b.play_scenario(SCENARIO)


def test_scenario_model_check_uses_kinematics_not_names() -> None:
    from treeik.viewer.drag import _same_model

    assert _same_model(load_model("planar_2r"), load_model("planar_2r"))
    assert not _same_model(load_model("planar_2r"), load_model("seed_tree"))


def test_an_mjcf_nobody_here_wrote() -> None:
    """MuJoCo's own test model: free and ball joints, hfield, mesh, cube texture, 11 sites."""
    import mujoco

    path = Path(mujoco.__file__).parent / "testdata" / "model.xml"
    if not path.exists():
        pytest.skip(f"{path} is not in this mujoco wheel")
    model = load_model(path)
    # Its weld (world, cylinder) is active: the POE solvers refuse active equality constraints.
    assert model.mj.neq == 1 and model.mj.eq_active0[0]
    model.mj.eq_active0[:] = 0
    with DragApp(model, port=0, solver="poe-lm") as a:
        assert a.frames == model.site_names() and len(a.frames) == 11
        assert a.viewer.robot.skipped == []
        # Reachable by construction: knee's pose with hipz_0 turned by 0.1 rad.
        q = model.home_q()
        q[model.joint("hipz_0").qpos_adr] += 0.1
        goal = model.fk(q, ["knee"])["knee"][:3, 3]
        for f in a.frames:
            a.set_costs(f, enabled=f == "knee")
        a.set_target("knee", goal)
        assert a.wait_converged(1e-4, TIMEOUT)
        assert a.step_errors == 0


def test_foreign_humanoid_hand_drag_with_feet_planted() -> None:
    """A humanoid written in another style (degrees, bodies only, free root): drag a hand."""
    model = load_model(Path(__file__).parent / "models" / "foreign_humanoid.xml")
    frames = ["body:l_hand", "body:r_hand", "body:l_foot", "body:r_foot"]
    with DragApp(model, frames, port=0, ghost=False, orientation_cost=0.0) as a:
        for foot in ("body:l_foot", "body:r_foot"):
            a.set_costs(foot, position=10.0, orientation=10.0)
        feet0 = {f: a.ee_poses()[f].copy() for f in frames[2:]}
        goal = drag_by_callback(a, "body:r_hand", np.array([0.1, 0.0, 0.1]))
        assert a.wait_converged(TOL, TIMEOUT)
        after = a.ee_poses()
        assert np.linalg.norm(after["body:r_hand"][:3, 3] - goal) < TOL
        for f, T0 in feet0.items():
            assert np.linalg.norm(after[f][:3, 3] - T0[:3, 3]) < 1e-3, f  # planted within 1 mm
        lo, hi = model.lower_upper()
        assert np.all(a.q >= lo - 1e-9) and np.all(a.q <= hi + 1e-9)


def test_failed_qp_ticks_are_counted_and_shown(app: DragApp) -> None:
    """A tick whose QP has no solution returns q unchanged; the status says so, with a count.

    A target 1e30 m away is a finite pose (accepted), and daqp finds no solution for it.
    """
    assert app.failed_ticks == 0 and app.status_text == "ok"
    far = app.targets["E1"][:3, 3] + [1e30, 0.0, 0.0]
    app.set_target("E1", far)
    assert wait(lambda: app.failed_ticks >= 20)
    text = app.status_text
    assert text.startswith("ok; solver failed on ") and "last: no solution" in text, text
    assert wait(lambda: app.gui["status"].value.startswith("ok; solver failed on "))
    assert np.max(np.abs(app.q - app.model.home_q())) == 0.0  # each failed tick kept q
    app.reset_home()
    let_ticks(app)  # a tick already in flight toward the far target may still fail once
    n = app.failed_ticks
    let_ticks(app)
    assert app.failed_ticks == n  # reachable targets again: no more failures ...
    assert f"solver failed on {n} of " in app.status_text  # ... and the count stays shown
    assert app.step_errors == 0


def test_com_gizmo_on_a_floating_base_humanoid() -> None:
    """``com`` is a frame of the viewer: a translation-only gizmo at the centre of mass; the
    QP moves the CoM to it with the feet planted; the POE ghost, which has no CoM task,
    follows the feet and says so."""
    import mujoco

    from treeik.model import com_position

    frames = ["left_foot", "right_foot", "com"]
    with DragApp("humanoid", frames, port=0) as a:
        assert a.model.joint("root").type == "free"
        assert a.controls["com"].orientation_cost == 0.0  # a point
        assert a.gui["com.orientation_cost"].disabled
        for foot in frames[:2]:
            a.set_costs(foot, position=10.0, orientation=10.0)
        data = mujoco.MjData(a.model.mj)
        data.qpos[:] = a.model.home_q()
        mujoco.mj_kinematics(a.model.mj, data)
        com0 = com_position(a.model, data)
        assert a.targets["com"][:3, 3] == pytest.approx(com0, abs=1e-12)
        assert np.asarray(a.gizmos["com"].position) == pytest.approx(com0, abs=1e-12)
        feet0 = {f: a.ee_poses()[f][:3, 3].copy() for f in frames[:2]}
        goal = drag_by_callback(a, "com", np.array([0.0, 0.05, -0.03]))
        assert a.wait_converged(1e-4, TIMEOUT)
        assert a.ee_poses()["com"][:3, 3] == pytest.approx(goal, abs=1e-4)
        for f, p in feet0.items():
            assert np.linalg.norm(a.ee_poses()[f][:3, 3] - p) < 1e-3, f  # planted within 1 mm
        assert wait(lambda: a.gui["com.ghost_error"].value == "(the POE ghost has no CoM task)")
        assert a.gui["com.error"].value.endswith(" m") and "rad" not in a.gui["com.error"].value
        assert a.step_errors == 0 and a.failed_ticks == 0
        lo, hi = a.model.lower_upper()
        assert np.all(a.q >= lo - 1e-9) and np.all(a.q <= hi + 1e-9)
        with pytest.raises(ViewerError, match="cannot track the centre of mass"):
            a.set_solver("poe")
        assert a.solver_name == "qp"
    with pytest.raises(ViewerError, match="cannot track the centre of mass"):
        DragApp("humanoid", frames, solver="poe-lm", port=0)
