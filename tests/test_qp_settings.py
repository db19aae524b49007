"""QPSettings: the QP solver's settings as one frozen, checked type (issue 26 item 3)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from treeik import load_model
from treeik.errors import SolverError, TreeikError
from treeik.model import RobotModel
from treeik.solvers import make_target
from treeik.solvers.qp import QPSolver
from treeik.solvers.qp_settings import QPSettings, QPSettingsError
from treeik.solvers.registry import make_solver, solver_settings


@pytest.fixture(scope="module")
def tree() -> RobotModel:
    return load_model("seed_tree")


@pytest.mark.parametrize(
    ("field", "value", "words"),
    [
        ("dt", 0.0, "dt must be a number > 0"),
        ("static_dt", math.nan, "static_dt must be a number > 0"),
        ("gain", 1.5, "gain must be in (0, 1]"),
        ("limit_gain", 0.0, "limit_gain must be a number > 0"),
        ("damping", -1.0, "damping must be a number >= 0"),
        ("posture_cost", 1e308, "posture_cost must be a number >= 0 and <= "),
        ("max_iter", 0, "max_iter must be an integer >= 1"),
        ("restarts", 1.5, "restarts must be an integer >= 0"),
        ("stall_window", 1, "stall_window must be an integer >= 2"),
        ("seed", True, "seed must be an integer >= 0"),
        ("fast", "yes", "fast must be True or False"),
        ("equality_constraints", 1, "equality_constraints must be True or False"),
        ("jit", "auto", "jit must be True, False or None"),
        ("backend", "nope", "unknown or uninstalled QP backend 'nope'"),
        ("posture", [0.0, "x"], "posture must be a keyframe name or a qpos vector"),
        ("posture_joint_costs", {"J1": -2.0}, "posture_joint_costs['J1'] must be"),
        ("velocity_limits", {"J1": 0.0}, "velocity_limits['J1'] must be a number > 0"),
        ("velocity_limits", math.inf, "velocity_limits must be a number > 0"),
        ("backend_options", {"eps_abs": math.nan}, "backend_options['eps_abs'] must be"),
        ("backend_options", [1], "backend_options must be a mapping"),
        ("free_linear_velocity", 0.0, "free_linear_velocity must be a number > 0"),
        ("polish_below", -1e-3, "polish_below must be a number >= 0"),
    ],
)
def test_each_bad_field_is_one_error_naming_it(field: str, value: object, words: str) -> None:
    with pytest.raises(QPSettingsError) as info:
        QPSettings(**{field: value})
    assert words in str(info.value) and "\n" not in str(info.value)
    assert isinstance(info.value, SolverError) and isinstance(info.value, TreeikError)
    assert info.value.field == field.split("[")[0]  # what a scenario's error names


def test_settings_are_frozen_normalised_and_replaced_with_checks() -> None:
    s = QPSettings(dt=1, velocity_limits={"J1": 2}, posture=np.zeros(3))
    assert s.dt == 1.0 and isinstance(s.dt, float)
    assert s.velocity_limits == {"J1": 2.0} and s.posture == (0.0, 0.0, 0.0)
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.dt = 0.5  # type: ignore[misc]
    t = s.replace(dt=0.02, gain=0.5)
    assert (t.dt, t.gain, s.dt) == (0.02, 0.5, 1.0)
    with pytest.raises(QPSettingsError, match="gain must be in"):
        s.replace(gain=2.0)
    with pytest.raises(QPSettingsError, match="unknown setting 'dtt'; valid settings: backend"):
        s.replace(dtt=0.1)


def test_solver_from_settings_equals_solver_from_keywords(tree: RobotModel) -> None:
    """QPSolver(model, settings) is QPSolver(model, **the same keywords): the same Δq; keyword
    arguments on top of a settings object override its fields."""
    settings = QPSettings(dt=0.02, posture_cost=0.05, gain=0.5, hinge_velocity=1.0)
    a = QPSolver(tree, settings)
    b = QPSolver(tree, dt=0.02, posture_cost=0.05, gain=0.5, hinge_velocity=1.0)
    assert a.settings == b.settings == settings
    targets = [make_target("E1", [0.3, 0.2, 0.9])]
    q = tree.home_q()
    assert np.array_equal(a.delta_q(q, targets), b.delta_q(q, targets))
    assert np.abs(a.delta_q(q, targets)).max() <= 0.02 * 1.0 + 1e-12  # the velocity box
    c = QPSolver(tree, settings, dt=0.05)
    assert c.settings.dt == 0.05 and c.settings.gain == 0.5 and c.dt == 0.05
    with pytest.raises(SolverError, match="unknown setting 'gian'"):
        QPSolver(tree, gian=0.5)
    with pytest.raises(SolverError, match="settings must be a QPSettings"):
        QPSolver(tree, {"dt": 0.1})  # type: ignore[arg-type]


def test_make_solver_and_its_setting_names_come_from_the_type(tree: RobotModel) -> None:
    names = solver_settings("qp")
    assert set(QPSettings.names()) <= set(names)
    assert {"tasks", "limits", "constraints", "terms"} <= set(names)
    solver = make_solver("qp", tree, dt=0.02, restarts=3)
    assert solver.settings == QPSettings(dt=0.02, restarts=3)
    with pytest.raises(SolverError, match="unknown setting 'dtt'"):
        make_solver("qp", tree, dtt=0.02)
