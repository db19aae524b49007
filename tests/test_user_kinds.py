"""Task and limit classes of one's own, named from data: ``kind = "module:Class"`` (imported
when a table names it) or a name given by ``register_task`` / ``register_limit``; each misuse
one line naming the key."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from conftest import assert_one_line_error
from treeik import load_model
from treeik.errors import SolverError
from treeik.runner import run
from treeik.scenario import load_scenario
from treeik.solvers import make_solver, make_target, task_specs
from treeik.solvers.task_specs import build_task_set, register_limit, register_task

MODULE = "treeik_test_user_kinds"
SOURCE = '''
import abc

import mink
import mujoco
import numpy as np


class FloorLimit(mink.Limit):
    """A site stays at or above z_min [m]: -J_z dq <= gain (z - z_min)."""

    def __init__(self, model, site, z_min, gain=0.5):
        self.model, self.site_id, self.z_min, self.gain = model, model.site(site).id, z_min, gain

    def compute_qp_inequalities(self, configuration, dt):
        jac = np.zeros((3, self.model.nv))
        mujoco.mj_jacSite(self.model, configuration.data, jac, None, self.site_id)
        z = configuration.data.site_xpos[self.site_id, 2]
        return mink.Constraint(G=-jac[2:3], h=np.array([self.gain * (z - self.z_min)]))


class HeightTask(mink.Task):
    """A site's height at z [m]: one row."""

    def __init__(self, model, site, z, cost=1.0):
        super().__init__(cost=np.array([cost]))
        self.model, self.site, self.z = model, site, z

    def compute_error(self, configuration):
        return np.array([configuration.data.site(self.site).xpos[2] - self.z])

    def compute_jacobian(self, configuration):
        jac = np.zeros((3, self.model.nv))
        mujoco.mj_jacSite(self.model, configuration.data, jac, None, self.model.site(self.site).id)
        return jac[2:3]


class LooseFloor(FloorLimit):  # takes **kwargs: any key but treeik's own is passed on
    def __init__(self, model, site, **options):
        super().__init__(model, site, **options)


class Unfinished(mink.Limit):  # compute_qp_inequalities not written: abstract
    pass


class NotATask:
    pass
'''
Z_START, Z_MIN = 6.0, 5.5  # E1's height at home, the floor [m]


@pytest.fixture
def user_module(tmp_path, monkeypatch):
    """The module above on sys.path (and PYTHONPATH, for the CLI), not yet imported."""
    (tmp_path / f"{MODULE}.py").write_text(SOURCE)
    (tmp_path / "treeik_test_broken.py").write_text("raise RuntimeError('boom\\nsecond line')\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    saved = {k: dict(v) for k, v in (("t", task_specs.TASK_KINDS), ("l", task_specs.LIMIT_KINDS))}
    yield tmp_path
    for name in (MODULE, "treeik_test_broken"):
        sys.modules.pop(name, None)
    for kinds, key in ((task_specs.TASK_KINDS, "t"), (task_specs.LIMIT_KINDS, "l")):
        kinds.clear()
        kinds.update(saved[key])


def _scenario(folder: Path, limits: str) -> Path:
    """E1 pulled 1 m down in 1 s and held: a floor at 5.5 m stops it half-way."""
    path = folder / "floor.toml"
    path.write_text(
        f"""
model = "seed_tree"
duration = 1.5
rate = 100.0
[frames.E1]
position_only = true
trajectory = {{ type = "line", relative = true, end = [0.0, 0.0, -1.0], duration = 1.0 }}
{limits}
"""
    )
    return path


FLOOR = f"""
[[limits]]
kind = "{MODULE}:FloorLimit"
site = "E1"
z_min = {Z_MIN}       # [m]
"""


def test_a_limit_of_ones_own_is_held_when_a_scenario_names_it(user_module) -> None:
    """Measured: with the limit E1's lowest height is 5.5 m to 3e-15 (the floor); without,
    it follows the line to 5.0 m."""
    assert MODULE not in sys.modules
    free = run(load_scenario(_scenario(user_module, "")))
    assert MODULE not in sys.modules  # imported only when a table names it
    held = run(load_scenario(_scenario(user_module, FLOOR)))
    assert MODULE in sys.modules
    z_free, z_held = free.p_actual["E1"][:, 2], held.p_actual["E1"][:, 2]
    assert z_free[0] == pytest.approx(Z_START, abs=1e-9)
    assert z_free.min() == pytest.approx(5.0, abs=1e-3)
    assert z_held.min() >= Z_MIN - 1e-9
    assert z_held[-1] == pytest.approx(Z_MIN, abs=1e-3)
    assert held.failed_ticks == 0


def test_a_task_of_ones_own_by_path_by_name_and_from_the_cli(user_module) -> None:
    """The same HeightTask three ways; each holds E1 at 5 m while E3 reaches its goal."""
    model = load_model("seed_tree")
    q = model.home_q()
    goal = make_target("E3", model.fk(q, ["E3"])["E3"][:3, 3] + [0.0, 0.3, 0.0])
    table = {"site": "E1", "z": 5.0, "cost": 10.0}
    from_path = build_task_set(model, [{"kind": f"{MODULE}:HeightTask", **table}])
    import treeik_test_user_kinds as mod  # type: ignore[import-not-found]

    register_task("HeightTask", mod.HeightTask)
    register_task("HeightTask", mod.HeightTask)  # the same class again: no clash
    by_name = build_task_set(model, [{"kind": "HeightTask", **table}])
    for ts in (from_path, by_name):
        assert type(ts.tasks[0]) is mod.HeightTask
        result = make_solver("qp", model, **ts.settings()).solve([goal], q)
        assert result.converged, result.message
        assert model.fk(result.q, ["E1"])["E1"][2, 3] == pytest.approx(5.0, abs=0.05)
    tasks = user_module / "tasks.toml"
    tasks.write_text(
        f'[[tasks]]\nkind = "{MODULE}:HeightTask"\nsite = "E1"\nz = 5.0\ncost = 10.0\n'
    )
    p = goal.position
    env = {**os.environ, "PYTHONPATH": str(user_module)}
    res = subprocess.run(
        [sys.executable, "-m", "treeik", "solve", "seed_tree", "--target",
         f"E3={p[0]},{p[1]},{p[2]}", "--tasks", str(tasks), "--json"],
        capture_output=True, text=True, timeout=300, env=env,
    )  # fmt: skip
    assert res.returncode == 0, res.stderr
    q_cli = np.array(json.loads(res.stdout)["q"])
    assert model.fk(q_cli, ["E1"])["E1"][2, 3] == pytest.approx(5.0, abs=0.05)
    tasks.write_text('[[tasks]]\nkind = "treeik_test_nowhere:HeightTask"\n')
    res = subprocess.run(
        [sys.executable, "-m", "treeik", "solve", "seed_tree", "--target", "E3=3,-9.7,6",
         "--tasks", str(tasks)], capture_output=True, text=True, timeout=300, env=env,
    )  # fmt: skip
    assert res.returncode == 2 and res.stderr.count("\n") == 1, res.stderr
    assert "tasks[0].kind: cannot import 'treeik_test_nowhere' (ModuleNotFoundError" in res.stderr


@pytest.mark.parametrize(
    ("table", "limit", "words"),
    [
        ({"kind": "treeik_test_nowhere:X"}, False,
         ["tasks[0].kind: cannot import 'treeik_test_nowhere' (ModuleNotFoundError"]),
        ({"kind": "treeik_test_broken:X"}, False,
         ["cannot import 'treeik_test_broken' (RuntimeError: boom second line)"]),
        ({"kind": f"{MODULE}:Nope"}, False, [f"module '{MODULE}' has no 'Nope'"]),
        ({"kind": f"{MODULE}:"}, False, ["give 'package.module:Class'"]),
        ({"kind": f"{MODULE}:NotATask"}, False, ["NotATask is not a mink.Task subclass"]),
        ({"kind": f"{MODULE}:FloorLimit"}, False, ["FloorLimit is not a mink.Task subclass"]),
        ({"kind": f"{MODULE}:HeightTask"}, True, ["limits[0].kind", "not a mink.Limit subclass"]),
        ({"kind": f"{MODULE}:Unfinished"}, True, ["Unfinished is abstract"]),
        ({"kind": f"{MODULE}:np"}, True, ["module is not a mink.Limit subclass"]),
        ({"kind": f"{MODULE}:FloorLimit", "site": "E1", "z_mn": 1.0}, True,
         ["FloorLimit has no argument 'z_mn'; valid: site, z_min, gain"]),
        ({"kind": f"{MODULE}:FloorLimit", "site": "E1"}, True,
         ["limits[0]:", "TypeError", "missing 1 required positional argument: 'z_min'"]),
        ({"kind": f"{MODULE}:FloorLimit", "site": "E1", "z_min": float("nan")}, True,
         ["limits[0].z_min: must be a number", "got nan"]),
        ({"kind": f"{MODULE}:FloorLimit", "site": "nowhere", "z_min": 1.0}, True,
         ["limits[0]:", "nowhere"]),
    ],
)  # fmt: skip
def test_a_bad_user_class_or_argument_is_one_line_naming_the_key(
    user_module, table, limit, words
) -> None:
    model = load_model("seed_tree")
    q = model.home_q()
    goal = [make_target("E1", [0.0, 4.0, 5.0])]

    def build_and_step():
        kind = "limits" if limit else "tasks"
        ts = build_task_set(model, **{kind: [table]})
        make_solver("qp", model, **ts.settings()).step(q, goal)

    assert_one_line_error(SolverError, build_and_step, *words)


def test_register_refuses_what_is_not_a_new_name_for_a_class(user_module) -> None:
    import treeik_test_user_kinds as mod  # type: ignore[import-not-found]

    assert_one_line_error(SolverError, lambda: register_task("FrameTask", mod.HeightTask),
                          "register_task: 'FrameTask' names FrameTask already")  # fmt: skip
    assert_one_line_error(SolverError, lambda: register_task("a b", mod.HeightTask),
                          "must be an identifier")  # fmt: skip
    assert_one_line_error(SolverError, lambda: register_limit("Floor", mod.HeightTask),
                          "HeightTask is not a mink.Limit subclass")  # fmt: skip
    assert_one_line_error(SolverError, lambda: register_limit("Floor", mod.Unfinished),
                          "Unfinished is abstract")  # fmt: skip
    assert "Floor" not in task_specs.LIMIT_KINDS  # nothing half-registered
    register_limit("Floor", mod.FloorLimit)
    ts = build_task_set(load_model("seed_tree"), limits=[{"kind": "Floor", "site": "E1",
                                                          "z_min": Z_MIN}])  # fmt: skip
    assert type(ts.limits[0]) is mod.FloorLimit and ts.limits[0].z_min == Z_MIN
    loose = {"kind": f"{MODULE}:LooseFloor", "site": "E1", "z_min": Z_MIN, "gain": 0.25}
    ts = build_task_set(load_model("seed_tree"), limits=[loose])
    assert (ts.limits[0].z_min, ts.limits[0].gain) == (Z_MIN, 0.25)
    assert_one_line_error(
        SolverError,
        lambda: build_task_set(load_model("seed_tree"), limits=[{**loose, "zz": 1.0}]),
        "limits[0]: ",
        "TypeError",
        "unexpected keyword argument 'zz'",
    )
