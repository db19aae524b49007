"""Property tests of the API's promise under bad input: every error is a ``TreeikError``.

Hypothesis puts values of the wrong type or shape (None, booleans, huge integers, NaN, strings,
bytes, nested lists, dicts, arrays of any shape, plain objects) into each argument of the public
functions — ``load_model``, ``make_target``, ``validate_target`` / ``check_targets``,
``make_solver`` and its settings, ``scenario_from_dict`` at any key — and requires either a
valid result or a ``TreeikError`` with a one-line message; a ``TypeError``, ``ValueError`` or
``AttributeError`` from deep inside fails the test.
"""

from __future__ import annotations

import copy
import os
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from conftest import assert_one_line_error
from treeik.errors import ScenarioError, SolverError, TargetError, TreeikError
from treeik.model import RobotModel, load_model
from treeik.solvers import make_solver, make_target
from treeik.solvers.base import Target, check_targets, validate_target
from treeik.solvers.registry import solver_names

SEED = load_model("seed_tree")
GOOD = make_target("E1", [0.0, 4.0, 6.0])
FAST = settings(
    max_examples=int(os.environ.get("TREEIK_API_EXAMPLES", "80")),
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture],
)

scalars = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(min_value=-(10**30), max_value=10**30),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=6),
    st.binary(max_size=4),
    st.complex_numbers(max_magnitude=10),
    st.just(object()),
    st.just(np.float32(1.0)),
)
arrays = st.builds(
    lambda shape, fill: np.full(shape, fill),
    st.lists(st.integers(0, 5), max_size=3).map(tuple),
    st.floats(allow_nan=True, allow_infinity=True),
)
garbage = st.recursive(
    st.one_of(scalars, arrays),
    lambda inner: st.one_of(
        st.lists(inner, max_size=5),
        st.tuples(inner, inner, inner),
        st.dictionaries(st.text(max_size=3), inner, max_size=3),
    ),
    max_leaves=8,
)


def treeik_error_or_ok(fn: Callable[[], Any]) -> Any:
    """Run ``fn``: a result, or a TreeikError whose message is one line."""
    try:
        return fn()
    except TreeikError as exc:
        assert "\n" not in str(exc), str(exc)
        return exc


# ---------------------------------------------------------------------- the cases
@pytest.mark.parametrize(
    ("fn", "cls", "words"),
    [
        (lambda: make_target("E1", "abc"), TargetError, ["position", "3 finite numbers"]),
        (lambda: make_target("E1", [1, 2, 3], ["a", "b", "c", "d"]), TargetError, ["quaternion"]),
        (lambda: make_target("E1", None), TargetError, ["position"]),
        (lambda: make_target(None, [1, 2, 3]), TargetError, ["frame", "string"]),
        (lambda: check_targets(SEED, None), TargetError, ["sequence of Targets", "NoneType"]),
        (lambda: check_targets(SEED, GOOD), TargetError, ["one Target", "[target]"]),
        (lambda: make_solver("qp", SEED, frobnicate=1), SolverError,
         ["unknown setting 'frobnicate'", "backend", "damping"]),
        (lambda: make_solver("poe", SEED, frobnicate=1), SolverError,
         ["unknown setting 'frobnicate'", "max_iter"]),
        (lambda: make_solver("qp", None), TreeikError, ["RobotModel"]),
        (lambda: load_model(None), TreeikError, ["model name or an MJCF path", "NoneType"]),
        (lambda: load_model(""), TreeikError, ["not a model name or path"]),
        (lambda: load_model("x" * 5000), TreeikError, ["not a usable path"]),
        (lambda: validate_target(Target("E1", "abc")), TargetError, ["4x4"]),
        (lambda: validate_target(Target("E1", np.eye(4), position_only=np.ones(3))), TargetError,
         ["position_only"]),
    ],
    ids=["target-text", "quat-text", "target-None", "frame-None", "set-None", "bare-Target",
         "qp-setting", "poe-setting", "model-None", "load-None", "load-empty", "load-long",
         "T-text", "position_only-array"],
)  # fmt: skip
def test_wrong_types_raise_treeik_errors(
    fn: Callable[[], Any], cls: type, words: list[str]
) -> None:
    assert_one_line_error(cls, fn, *words)


@pytest.mark.parametrize("name", ["qp", "poe"])
@pytest.mark.parametrize("targets", [None, 3, GOOD], ids=["None", "int", "bare-Target"])
def test_solve_and_step_reject_what_is_not_a_target_set(name: str, targets: object) -> None:
    s = make_solver(name, SEED)
    with pytest.raises(TargetError, match="sequence of Targets"):
        s.solve(targets)  # type: ignore[arg-type]
    with pytest.raises(TargetError, match="sequence of Targets"):
        s.step(SEED.home_q(), targets, 0.01)  # type: ignore[arg-type]


# ---------------------------------------------------------------------- properties
@FAST
@given(arg=st.sampled_from(["frame", "position", "wxyz", "position_cost", "orientation_cost"]),
       value=garbage)  # fmt: skip
def test_make_target_any_argument(arg: str, value: Any) -> None:
    kw: dict[str, Any] = {"frame": "E1", "position": [0.0, 4.0, 6.0], "wxyz": [1.0, 0, 0, 0]}
    kw[arg] = value
    out = treeik_error_or_ok(lambda: make_target(**kw))
    if isinstance(out, Target):  # accepted: then it really is a checked target
        assert out.T_world_target.shape == (4, 4) and np.all(np.isfinite(out.T_world_target))
        assert validate_target(out) is out


TARGET_FIELDS = ["frame", "T_world_target", "position_only", "position_cost", "orientation_cost",
                 "linear_velocity", "angular_velocity"]  # fmt: skip


@FAST
@given(field=st.sampled_from(TARGET_FIELDS), value=garbage)
def test_validate_target_any_field(field: str, value: Any) -> None:
    kw: dict[str, Any] = {"frame": "E1", "T_world_target": np.eye(4), field: value}
    out = treeik_error_or_ok(lambda: check_targets(SEED, [Target(**kw)]))
    if not isinstance(out, TreeikError):
        (t,) = out
        assert t.T_world_target.shape == (4, 4) and not t.T_world_target.flags.writeable


@FAST
@given(value=garbage)
def test_check_targets_any_set(value: Any) -> None:
    treeik_error_or_ok(lambda: check_targets(SEED, value))
    treeik_error_or_ok(lambda: check_targets(SEED, [value]))


@FAST
@given(value=garbage)
def test_load_model_any_argument(value: Any) -> None:
    out = treeik_error_or_ok(lambda: load_model(value))
    assert isinstance(out, TreeikError | RobotModel)


@FAST
@given(name=st.one_of(garbage, st.sampled_from(solver_names())), model=garbage)
def test_make_solver_any_name_and_model(name: Any, model: Any) -> None:
    assert isinstance(treeik_error_or_ok(lambda: make_solver(name, model)), TreeikError)


@FAST
@given(name=st.sampled_from(solver_names()), key=st.text(min_size=1, max_size=8))
def test_make_solver_unknown_setting_names_the_valid_ones(name: str, key: str) -> None:
    from treeik.solvers.registry import solver_settings

    if key in solver_settings(name):
        return
    with pytest.raises(SolverError, match="unknown setting") as info:
        make_solver(name, SEED, **{key: 1})
    assert "valid settings:" in str(info.value)


# ---------------------------------------------------------------------- scenario dicts
SCENARIO: dict[str, Any] = {
    "model": "planar_2r",
    "duration": 1.0,
    "rate": 10.0,
    "solver": {"name": "poe", "iterations": 10, "settings": {}},
    "tolerance": {"max_position": 1e-6, "poe": {"max_position": 1e-6}},
    "frames": {
        "tool": {
            "position_only": True,
            "tolerance": {"max_position": 1e-3},
            "trajectory": {
                "type": "via",
                "waypoints": [
                    {"t": 0.0, "position": [2.0, 2.0, 0.0]},
                    {"t": 1.0, "position": [2.5, 2.5, 0.0], "orientation": [1.0, 0, 0, 0]},
                ],
            },
        }
    },
}


def _key_paths(x: Any, prefix: tuple = ()) -> list[tuple]:
    out = [prefix] if prefix else []
    if isinstance(x, dict):
        for k, v in x.items():
            out += _key_paths(v, (*prefix, k))
    elif isinstance(x, list):
        for i, v in enumerate(x):
            out += _key_paths(v, (*prefix, i))
    return out


PATHS = _key_paths(SCENARIO)


@settings(max_examples=int(os.environ.get("TREEIK_API_EXAMPLES", "120")), deadline=None)
@given(path=st.sampled_from(PATHS), value=garbage)
def test_scenario_any_key_any_value(path: tuple, value: Any) -> None:
    """Any key of a valid scenario set to any value: a Scenario or a ScenarioError naming the
    file."""
    from treeik.scenario import Scenario, scenario_from_dict

    data = copy.deepcopy(SCENARIO)
    node = data
    for k in path[:-1]:
        node = node[k]
    node[path[-1]] = value
    out = treeik_error_or_ok(lambda: scenario_from_dict(data, file="fuzz.toml"))
    if isinstance(out, TreeikError):
        assert isinstance(out, ScenarioError) and str(out).startswith("fuzz.toml: "), str(out)
    else:
        assert isinstance(out, Scenario)


@FAST
@given(value=garbage)
def test_scenario_from_dict_any_document(value: Any) -> None:
    from treeik.scenario import scenario_from_dict

    out = treeik_error_or_ok(lambda: scenario_from_dict(value, file="doc.toml"))
    assert isinstance(out, ScenarioError)


@pytest.mark.parametrize("name", ["qp", "poe", "poe-lm", "poe-broyden", "poe-damped"])
def test_absurd_iteration_limits_are_refused_not_allocated(name: str) -> None:
    """A huge max_iter (with a recorded history) is one SolverError naming the limit, not a
    MemoryError from allocating 10^12 rows."""
    s = make_solver(name, SEED)
    for value in (10**12, 10**30):
        with pytest.raises(SolverError, match="over the limit of 1,000,000"):
            s.solve([GOOD], max_iter=value, record_history=True)
    with pytest.raises(SolverError, match="over the limit of 1,000,000"):
        make_solver(name, SEED, max_iter=10**12).solve([GOOD])
