"""Scenario files speak mink: [[tasks]] and [[limits]] tables, checked at load, honoured in runs."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from treeik import load_model
from treeik.errors import ScenarioError
from treeik.runner import run
from treeik.scenario import load_scenario, scenario_from_dict

ROOT = Path(__file__).resolve().parents[1]


def test_tree_tasks_scenario_honours_its_tasks() -> None:
    sc = load_scenario(ROOT / "scenarios" / "tree_tasks.toml")
    assert [t["kind"] for t in sc.tasks] == ["RelativeFrameTask", "DofFreezingTask"]
    result = run(sc)
    assert result.passed, result.failures()
    q = result.q
    assert np.all(q[:, 0] == q[0, 0])  # J1 held exactly (a constraint)
    dt = 1.0 / sc.rate
    assert np.abs(np.diff(q[:, 1])).max() / dt <= 0.5 + 1e-9  # J2's own velocity limit
    model = load_model("seed_tree")
    rel = []
    for qi in q[::20]:
        P = model.fk(qi, ["E2", "E3"])
        rel.append((np.linalg.inv(P["E2"]) @ P["E3"])[:3, 3])
    drift = np.linalg.norm(np.array(rel) - rel[0], axis=1).max()
    assert drift <= 1e-5  # E3 stays where it stood relative to E2 (measured 1.6e-6 m)
    moved = np.linalg.norm(q[-1] - q[0])
    assert moved > 0.05  # and the robot did move


BASE = {
    "model": "seed_tree",
    "duration": 1.0,
    "rate": 10.0,
    "frames": {"E1": {"position_only": True, "trajectory": {"type": "hold"}}},
}


@pytest.mark.parametrize(
    "extra,match",
    [
        ({"tasks": [{"kind": "NoSuchTask"}]}, r"f\.toml: tasks\[0\]\.kind: unknown mink task"),
        ({"limits": [{"kind": "VelocityLimit", "velocities": {"J99": 1}}]}, r"limits\[0\]"),
        (
            {"tasks": [{"kind": "DampingTask", "cost": 1}], "solver": {"name": "poe"}},
            r"f\.toml: tasks: solver 'poe' takes no mink tasks or limits; use qp",
        ),
        (
            {"solver": {"name": "qp", "settings": {"tasks": []}}},
            r"solver\.settings\.tasks: mink objects come from the top-level \[\[tasks\]\]",
        ),
        ({"tasks": {"kind": "DampingTask"}}, r"tasks must be an array of tables"),
    ],
)
def test_bad_task_tables_name_file_and_key(extra, match) -> None:
    with pytest.raises(ScenarioError, match=match):
        scenario_from_dict({**BASE, **extra}, file="f.toml")


def test_other_solvers_refuse_a_scenario_with_tasks() -> None:
    sc = load_scenario(ROOT / "scenarios" / "tree_tasks.toml")
    with pytest.raises(ScenarioError, match="takes no mink tasks or limits"):
        sc.with_overrides(solver="poe")
