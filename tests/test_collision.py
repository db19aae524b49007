"""Collision avoidance on the QP: the pairs treeik chooses, bad input, and that it keeps geoms
apart where the same motion without it penetrates."""

from __future__ import annotations

from pathlib import Path

import mujoco
import numpy as np
import pytest

from treeik.errors import SolverError
from treeik.solvers import make_solver, make_target
from treeik.solvers.collision import CollisionSettings, pair_distances, select_pairs

CHAIN = Path(__file__).parent / "models" / "closed_chain.xml"


def test_self_pairs_and_why_the_others_are_dropped(chain) -> None:
    chosen = select_pairs(chain, CollisionSettings(environment=["obstacle"]), chain.home_q())
    assert chosen.names == [("obstacle", "l2_geom")]
    reasons = {(a, b): r for a, b, r in chosen.dropped}
    assert reasons[("l1_geom", "l2_geom")] == "parent and child bodies"
    assert reasons[("obstacle", "l1_geom")] == "parent and child bodies"  # l1 hangs off the world
    unnamed = {
        k: r for k, r in reasons.items() if k[0].startswith("geom") or k[1].startswith("geom")
    }
    assert unnamed and set(unnamed.values()) == {"contype/conaffinity: cannot collide"}


def _sweep(model, solver, pairs, dt=0.01, seconds=3.0) -> float:
    """The tip sweeps a half circle through the obstacle; the smallest pair distance [m]."""
    data = mujoco.MjData(model.mj)
    q, worst = model.home_q(), np.inf
    n = int(seconds / dt)
    for k in range(n):
        a = k / n * np.pi
        q = solver.step(q, [make_target("tip", [1 + np.cos(a), 1.2 * np.sin(a), 0.0])], dt)
        data.qpos[:] = q
        mujoco.mj_kinematics(model.mj, data)
        worst = min(worst, float(pair_distances(model, data, pairs).min()))
    return worst


def test_collision_keeps_the_link_out_of_the_obstacle(chain) -> None:
    setting = {"environment": ["obstacle"], "minimum_distance": 0.02, "detection_distance": 0.1}
    on = make_solver("qp", chain, collision=setting)
    pairs = on.collision_pairs.pairs
    off = make_solver("qp", chain)
    assert _sweep(chain, off, pairs) < -0.2  # without it the link goes through the sphere
    # With it the link stays out. Known gap (issue 14): the linearised limit lets the gap fall
    # about 10 mm under minimum_distance on this sweep (measured 9.9 mm at dt = 10 ms).
    assert _sweep(chain, on, pairs) > 0.0
    assert on.failed_ticks == 0


@pytest.mark.parametrize(
    "setting,match",
    [
        ({"pairs": [("l2_geom", "nothing")]}, r"no geom or body named 'nothing'"),
        ({"pairs": []}, r"no geom pair left to watch"),
        ({"minimum_distance": -0.1}, r"minimum_distance must be a number >= 0"),
        ({"minimum_distance": 0.1, "detection_distance": 0.05}, r"must exceed minimum_distance"),
        ({"gain": 2.0}, r"gain must be in \(0, 1\]"),
        (
            {"pairs": [("obstacle", "l2_geom")], "minimum_distance": 1.5, "detection_distance": 2},
            r"at the start",
        ),
        ({"pairz": "self"}, r"unknown key 'pairz'"),
        (42, r"must be 'self' or a table"),
        ({"pairs": [("l2_geom",)]}, r"must be a pair"),
    ],
)
def test_bad_collision_settings_give_one_clear_error(chain, setting, match) -> None:
    with pytest.raises(SolverError, match=match):
        make_solver("qp", chain, collision=setting)


def test_named_pair_in_penetration_is_named(chain) -> None:
    # The obstacle moved onto l2 for this test: the pair starts 0.1 m deep.
    spec = mujoco.MjSpec.from_file(str(CHAIN))
    spec.geom("obstacle").pos = [1.5, 0.0, 0.0]
    from treeik.model import RobotModel

    moved = RobotModel(spec.compile(), "moved")
    with pytest.raises(SolverError, match=r"collision pair \(obstacle, l2_geom\) is -\d+\.\d mm"):
        make_solver("qp", moved, collision={"pairs": [("obstacle", "l2")]})
