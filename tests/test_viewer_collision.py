"""Collision avoidance in the drag viewer: the GUI toggle, the closest pairs drawn, and a hand
dragged into the torso that stops at the margin (and goes in once the toggle is off)."""

from __future__ import annotations

import time

import mujoco
import numpy as np

from treeik.solvers.collision import pair_distances
from treeik.viewer.drag import DragApp
from treeik.viewer.ik_loop import step_once

SETTING = {"minimum_distance": 0.02, "detection_distance": 0.08, "gain": 0.5}
FRONT = [0.40, -0.20, 1.15]  # [m]: in front of the right shoulder
CHEST = [0.0, -0.05, 1.15]  # [m]: inside the chest
RATE = 100  # [Hz] the drag loop's ticks


def _settle(app: DragApp, ticks: int = 30, hang_guard_s: float = 120.0) -> None:
    """Let the loop run until ``ticks`` ticks in a row leave the robot where it was.

    Counted in the loop's own ticks, not in seconds: on a loaded host a tick takes longer and
    the robot needs as many of them (a 3 s wall-clock wait failed there). The guard only stops
    a loop that hangs.
    """
    deadline = time.perf_counter() + hang_guard_s
    q, since = app.q, app.ticks
    while time.perf_counter() < deadline:
        time.sleep(0.05)
        q_now = app.q
        if np.max(np.abs(q_now - q)) >= 1e-5:
            q, since = q_now, app.ticks
        elif app.ticks - since >= ticks:
            return


def _closest(app: DragApp) -> float:
    pairs = app.state.solver.collision_pairs
    data = mujoco.MjData(app.model.mj)
    data.qpos[:] = app.q
    mujoco.mj_kinematics(app.model.mj, data)
    return float(pair_distances(app.model, data, pairs.pairs).min())


def test_hand_dragged_into_the_torso_stops_at_the_margin() -> None:
    with DragApp(
        "humanoid",
        ["right_hand", "pelvis", "head"],
        port=0,
        ghost=False,
        collision=SETTING,
        rate=100,
    ) as app:
        # Pelvis and head held: the torso cannot lean out of the hand's way.
        app.set_costs("pelvis", 10.0, 10.0)
        app.set_costs("head", 10.0, 10.0)
        app.set_costs("right_hand", 1.0, 0.0)  # position only
        app.start()
        assert app.gui["collision"].value is True and app.collision_on
        watched = app.state.solver.collision_pairs
        app.set_target("right_hand", FRONT)  # in front of the chest, then into it
        _settle(app)
        assert app.errors()["right_hand"].position < 1e-3
        app.set_target("right_hand", CHEST)
        _settle(app)
        assert _closest(app) >= SETTING["minimum_distance"] - 1e-3
        assert app.errors()["right_hand"].position > 0.1  # held out of the chest
        assert app.failed_ticks == 0 and app.step_errors == 0
        # The closest pairs are drawn with their distances; the hand's pair is among them.
        shown = app.closest_pairs
        assert shown and shown[0][2] >= SETTING["minimum_distance"] - 1e-3
        assert any(
            "right" in a + b and ("chest" in a + b or "abdomen" in a + b) for a, b, _ in shown
        )
        # Toggle off (the GUI's callback): the hand goes into the chest.
        app._gui_set_collision(False)
        assert not app.collision_on and app.gui["collision"].value is False
        assert app.state.solver.collision_pairs is None
        deadline = time.perf_counter() + 5.0
        while app.closest_pairs and time.perf_counter() < deadline:  # the loop clears them
            time.sleep(0.02)
        assert app.closest_pairs == []
        _settle(app)
        data = mujoco.MjData(app.model.mj)
        data.qpos[:] = app.q
        mujoco.mj_kinematics(app.model.mj, data)
        assert float(pair_distances(app.model, data, watched.pairs).min()) < 0.0
        assert app.errors()["right_hand"].position < 0.01


def test_collision_toggle_on_a_model_without_collision_geoms_says_why() -> None:
    with DragApp("planar_2r", port=0, ghost=False) as app:
        app.start()
        assert app.gui["collision"].value is False
        app._gui_set_collision(True)
        assert not app.collision_on and app.gui["collision"].value is False
        assert "no geom pair left to watch" in app.status


def test_scenario_obstacles_are_drawn() -> None:
    """A scenario's obstacles are world geoms of its model: the viewer draws them."""
    from pathlib import Path

    from treeik.scenario import load_scenario
    from treeik.viewer.scene import Viewer

    sc = load_scenario(Path(__file__).resolve().parents[1] / "scenarios" / "tree_obstacle.toml")
    viewer = Viewer(sc.model, ["E1"], port=0)
    try:
        assert viewer.robot.geom_nodes[sc.model.mj.geom("post").id] == "/robot/world/post"
    finally:
        viewer.close()


def _ticks(app: DragApp, n: int, until_still: int = 0) -> list[float]:
    """Run ``n`` ticks of the loop's own step (:func:`~treeik.viewer.ik_loop.step_once` at
    its ``dt``, no thread: each tick seen), or fewer once ``until_still`` ticks in a row left
    the robot where it was; each tick's largest joint move [rad]."""
    moves: list[float] = []
    q = app.q
    for _ in range(n):
        step_once(app.state, 1.0 / RATE)
        app.state.count_tick()
        q_now = app.q
        moves.append(float(np.max(np.abs(q_now - q))))
        q = q_now
        if until_still and len(moves) >= until_still and max(moves[-until_still:]) < 1e-5:
            break
    return moves


def test_a_hand_pressed_on_the_chest_comes_to_rest() -> None:
    """Held on the chest, the arm rests: the step guard's re-solve only takes motion away
    first (before that box, the elbow and wrist swung at their speed limit, one tick each
    way: ~110 of 120 samples moving, every tick re-solved). Counted in the loop's ticks, not
    in seconds (a wall-clock wait failed once at load ~11)."""
    app = DragApp(
        "humanoid", ["right_hand", "pelvis", "head"], port=0, ghost=False, collision=SETTING,
        rate=RATE,
    )  # fmt: skip
    app.set_costs("pelvis", 10.0, 10.0)
    app.set_costs("head", 10.0, 10.0)
    app.set_costs("right_hand", 1.0, 0.0)
    app.set_target("right_hand", FRONT)
    assert len(_ticks(app, 1000, until_still=30)) < 1000  # there in ~70 ticks
    app.set_target("right_hand", CHEST)
    approach = _ticks(app, 300)  # the approach takes ~55 ticks
    assert max(approach) > 0.01  # it moved
    guarded = app.state.solver.guarded_ticks
    # Then 2 s of the loop's ticks: the robot at rest moves less than 1e-5 rad in each.
    rest = _ticks(app, 2 * RATE)
    moving = sum(m >= 1e-5 for m in rest)
    assert moving <= 2, f"{moving} of {len(rest)} ticks after contact still moving"
    assert app.state.solver.guarded_ticks - guarded > RATE  # the guard re-solved them
    assert app.errors()["right_hand"].position > 0.1  # held out of the chest
    assert app.failed_ticks == 0 and app.step_errors == 0
