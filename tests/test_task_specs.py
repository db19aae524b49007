"""mink tasks and limits from TOML tables: every class by name, errors naming file and key."""

from __future__ import annotations

import math
from pathlib import Path

import mink
import numpy as np
import pytest

from treeik import load_model
from treeik.errors import SolverError, TreeikError
from treeik.solvers import make_solver, make_target
from treeik.solvers.task_specs import (
    LIMIT_KINDS,
    TASK_KINDS,
    build_task_set,
    load_task_file,
)

NAN = math.nan
CHAIN = Path(__file__).parent / "models" / "closed_chain.xml"

EXAMPLE = """
[[tasks]]
kind = "RelativeFrameTask"
frame = "E2"
root = "E3"
position_cost = 1.0
orientation_cost = 0.0
target = [0.0, 6.0, 0.0]

[[tasks]]
kind = "DofFreezingTask"
dof_indices = [0]
hold = true

[[limits]]
kind = "VelocityLimit"
velocities = { J2 = 0.5 }
"""


def test_every_mink_class_is_reachable_by_name() -> None:
    for name in (
        "FrameTask",
        "RelativeFrameTask",
        "PostureTask",
        "ComTask",
        "DampingTask",
        "DofFreezingTask",
        "AxisAlignTask",
        "LookAtTask",
        "EqualityConstraintTask",
        "KineticEnergyRegularizationTask",
    ):
        assert name in TASK_KINDS
    for name in ("ConfigurationLimit", "VelocityLimit", "FreeJointVelocityLimit"):
        assert name in LIMIT_KINDS
    assert "CollisionAvoidanceLimit" in LIMIT_KINDS


def test_task_file_drives_the_solver(tmp_path, seed_tree) -> None:
    path = tmp_path / "tasks.toml"
    path.write_text(EXAMPLE)
    ts = load_task_file(seed_tree, path)
    assert [type(t).__name__ for t in ts.tasks] == ["RelativeFrameTask"]
    assert [type(t).__name__ for t in ts.constraints] == ["DofFreezingTask"]
    assert [type(t).__name__ for t in ts.limits] == ["VelocityLimit"]
    solver = make_solver("qp", seed_tree, **ts.settings())
    q0 = seed_tree.home_q()
    goal = make_target("E1", seed_tree.fk(q0, ["E1"])["E1"][:3, 3] + [0.0, 0.3, -0.2])
    res = solver.solve([goal], q0)
    assert res.converged, res.message
    assert res.q[0] == pytest.approx(q0[0], abs=1e-9)  # J1 frozen: held exactly
    # The relative task shapes the answer: E2 moved toward 6 m from E3 along E3's y.
    poses = seed_tree.fk(res.q, ["E2", "E3"])
    rel = np.linalg.inv(poses["E3"]) @ poses["E2"]
    poses0 = seed_tree.fk(q0, ["E2", "E3"])
    rel0 = np.linalg.inv(poses0["E3"]) @ poses0["E2"]
    target = np.array([0.0, 6.0, 0.0])
    assert np.linalg.norm(rel[:3, 3] - target) < np.linalg.norm(rel0[:3, 3] - target)


def test_targets_and_conveniences() -> None:
    chain = load_model(CHAIN)
    ts = build_task_set(
        chain,
        tasks=[
            {"kind": "FrameTask", "frame": "tip", "position_cost": 1.0, "orientation_cost": 0.0,
             "target": [1.5, 0.5, 0.0]},
            {"kind": "PostureTask", "cost": 0.1, "target": [0.0] * chain.nq},
            {"kind": "KineticEnergyRegularizationTask", "cost": 1e-4, "dt": 0.01},
            {"kind": "EqualityConstraintTask", "cost": 1.0, "equalities": ["loop"]},
            {"kind": "LookAtTask", "frame": "tip", "target": [3.0, 3.0, 0.0]},
        ],
        limits=[
            {"kind": "CollisionAvoidanceLimit",
             "geom_pairs": [[["l1_geom", "l2_geom"], ["obstacle"]]]},
        ],
    )  # fmt: skip
    frame = ts.tasks[0]
    assert isinstance(frame, mink.FrameTask) and frame.frame_type == "site"
    np.testing.assert_allclose(frame.transform_target_to_world.translation(), [1.5, 0.5, 0.0])
    assert ts.tasks[2].inv_dt_sq == pytest.approx(1e4)
    assert isinstance(ts.limits[0], mink.CollisionAvoidanceLimit)
    q = make_solver("qp", chain, **ts.settings()).step(chain.home_q(), [], 0.01)
    assert np.all(np.isfinite(q))


@pytest.mark.parametrize(
    "tasks,limits,match",
    [
        ([{"kind": "FrameTsk"}], [], r"unknown mink task 'FrameTsk'; valid: FrameTask"),
        ([{"kind": "FrameTask", "frame": "E9"}], [], r"tasks\[0\]\.frame: unknown frame 'E9'"),
        ([{"kind": "DampingTask", "cost": 1, "gain": 2}], [], r"has no argument 'gain'"),
        ([{"kind": "FrameTask", "frame": "E1", "position_cost": 1, "orientation_cost": 1,
           "target": [1, 2]}], [], r"tasks\[0\]\.target: give 3"),
        ([{"kind": "DofFreezingTask", "dof_indices": [99]}], [], r"tasks\[0\]: DofFreezingTask"),
        ([], [{"kind": "ConfigurationLimit", "gain": -1}],
         r"limits\[0\]\.gain: must be a number >= 0 and <= 1, got -1"),
        # issue 25: mink takes NaN, 0 and 1e308 as they are (a ZeroDivisionError for dt = 0,
        # every QP tick failed for 1e308), and hold = "yes" was silently not a constraint.
        ([{"kind": "KineticEnergyRegularizationTask", "cost": 1.0, "dt": 0}], [],
         r"tasks\[0\]\.dt: must be a number >= 1e-06 and <= 1000, got 0"),
        ([{"kind": "KineticEnergyRegularizationTask", "cost": 1.0, "dt": NAN}], [],
         r"tasks\[0\]\.dt: .* got nan"),
        ([{"kind": "FrameTask", "frame": "E1", "position_cost": 1, "orientation_cost": 0,
           "lm_damping": NAN}], [], r"tasks\[0\]\.lm_damping: must be a number >= 0 and <= 1e\+06"),
        ([{"kind": "FrameTask", "frame": "E1", "position_cost": 1e308, "orientation_cost": 0}], [],
         r"tasks\[0\]\.position_cost: must be a number >= 0 and <= 1e\+06, got 1e\+308"),
        ([{"kind": "FrameTask", "frame": "E1", "position_cost": [1, 1, math.inf],
           "orientation_cost": 0}], [], r"tasks\[0\]\.position_cost\[2\]: .* got inf"),
        ([{"kind": "FrameTask", "frame": "E1", "position_cost": True, "orientation_cost": 0}], [],
         r"tasks\[0\]\.position_cost: .* got True"),
        ([{"kind": "FrameTask", "frame": "E1", "position_cost": 1, "orientation_cost": 0,
           "target": [1e300, 0, 0]}], [], r"tasks\[0\]\.target\[0\]: .* <= 1e\+06, got 1e\+300"),
        ([{"kind": "DampingTask", "cost": 1, "hold": "yes"}], [],
         r"tasks\[0\]\.hold must be true or false, got 'yes'"),
        ([], [{"kind": "VelocityLimit", "velocities": {"J1": NAN}}],
         r"limits\[0\]\.velocities\['J1'\]: must be a number > 0 and <= 1e\+06, got nan"),
        ([], [{"kind": "CollisionAvoidanceLimit",
               "geom_pairs": [[["L1_collision"], ["L5_collision"]]],
               "minimum_distance_from_collisions": NAN}],
         r"limits\[0\]\.minimum_distance_from_collisions: .* got nan"),
        ([], [{"kind": "ConfigurationLimit", "hold": True}],
         r"limits\[0\]\.hold: a limit is always held"),
        ([], [{"kind": "RelativeFrameTask"}], r"limits\[0\]\.kind: unknown mink limit"),
        ("nope", [], r"tasks must be an array of tables"),
        ([3], [], r"tasks\[0\]: expected a table"),
    ],
)  # fmt: skip
def test_bad_tables_give_one_clear_error(seed_tree, tasks, limits, match) -> None:
    with pytest.raises(SolverError, match=match):
        build_task_set(seed_tree, tasks, limits, where="f.toml")


def test_bad_files(tmp_path, seed_tree) -> None:
    with pytest.raises(TreeikError, match="cannot read"):
        load_task_file(seed_tree, tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[[tasks]\n")
    with pytest.raises(TreeikError, match=r"bad\.toml: invalid TOML"):
        load_task_file(seed_tree, bad)
    bad.write_text("[[task]]\nkind = 'DampingTask'\n")
    with pytest.raises(TreeikError, match="unknown key 'task'; valid: tasks, limits"):
        load_task_file(seed_tree, bad)
