"""The POE Newton solvers' settings as one checked type (issue 26 item 3).

:class:`NewtonSettings` is what ``PoeSolver``'s keywords, ``make_solver`` and scenario files
build; its one validator raises one :class:`NewtonSettingsError` per bad field, naming it.
"""

from __future__ import annotations

import dataclasses
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from treeik.errors import SolverError, TreeikError
from treeik.model import load_model
from treeik.solvers import make_solver, make_target
from treeik.solvers.newton import PoeSolver
from treeik.solvers.newton_settings import NewtonSettings, NewtonSettingsError
from treeik.solvers.policy import RestartPolicy
from treeik.solvers.registry import solver_settings

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def seed_tree():
    return load_model("seed_tree")


@pytest.mark.parametrize(
    ("field", "value", "words"),
    [
        ("method", "gauss", "unknown POE method 'gauss'"),
        ("convergence", "exact", "convergence must be one of pose, twist"),
        ("step_size", 0.5, "step_size applies to method 'damped' only"),
        ("rcond", 0.0, "rcond must be a number > 0"),
        ("rcond", float("nan"), "rcond"),
        ("mu0", -1.0, "mu0 must be a number > 0"),
        ("mu0", "1", "mu0"),
        ("iterations_per_step", 0, "iterations_per_step must be an int from 1"),
        ("iterations_per_step", True, "iterations_per_step"),
        ("max_iter", -3, "max_iter must be an int >= 0"),
        ("max_iter", 10**9, "max_iter 1,000,000,000 is over the limit"),
        ("policy", {"restarts": 3}, "policy must be a RestartPolicy"),
        ("jit", "yes", "jit must be True, False or None"),
        ("hold_base", 1, "hold_base must be True or False"),
    ],
)
def test_each_bad_field_is_one_error_naming_it(field, value, words) -> None:
    with pytest.raises(NewtonSettingsError, match=words.replace("(", r"\(")) as info:
        NewtonSettings(**{field: value})
    assert info.value.field == field
    assert isinstance(info.value, SolverError) and isinstance(info.value, TreeikError)
    assert field in str(info.value) or field == "method"  # the method error quotes the value
    assert "\n" not in str(info.value)


def test_damped_step_size_is_checked_for_damped_only() -> None:
    for bad in (0.0, 2.5, float("inf"), True):
        with pytest.raises(NewtonSettingsError, match="step_size must be a number in") as info:
            NewtonSettings(method="damped", step_size=bad)
        assert info.value.field == "step_size"
    # the defaults the settings resolve to: λ and the iteration limit of each method
    assert (NewtonSettings().step, NewtonSettings().iterations) == (1.0, 100)
    assert (NewtonSettings(method="lm").iterations, NewtonSettings(method="broyden").step) == (
        200,
        1.0,
    )
    damped = NewtonSettings(method="damped")
    assert (damped.step, damped.iterations) == (0.01, 2500)  # max(50, ⌈25/λ⌉)
    assert NewtonSettings(method="damped", step_size=0.5).iterations == 50
    assert NewtonSettings(method="lm", max_iter=7).iterations == 7


def test_settings_are_frozen_and_the_policy_keywords_fill_the_policy() -> None:
    s = NewtonSettings(method="lm")
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.mu0 = 1.0  # type: ignore[misc]
    built = NewtonSettings.build(s, restarts=4, seed=9, mu0=0.3)
    assert built.policy == RestartPolicy(restarts=4, seed=9)
    assert (built.method, built.mu0) == ("lm", 0.3)
    assert s.mu0 == 0.1  # the base is untouched
    for key, value in (("restarts", -1), ("stall_window", 1.5), ("seed", "x")):
        with pytest.raises(NewtonSettingsError, match=f"{key} must be an integer >= 0") as info:
            NewtonSettings.build(**{key: value})
        assert info.value.field == key
    with pytest.raises(NewtonSettingsError, match="unknown POE setting 'mu'") as info:
        NewtonSettings.build(mu=1.0)
    assert info.value.field == "mu"


def test_the_solver_takes_settings_and_the_keywords_build_the_same(seed_tree) -> None:
    """PoeSolver(model, settings=...) and PoeSolver(model, method, **keywords) are one solver:
    the same settings, the same iterates; keywords override the settings' fields."""
    targets = [make_target("E1", [0.2, 3.5, 6.2]), make_target("E2", [0.5, -3.0, 5.0])]
    settings = NewtonSettings(method="lm", mu0=0.05, policy=RestartPolicy(restarts=7, seed=3))
    a = PoeSolver(seed_tree, settings=settings, jit=False)
    b = PoeSolver(seed_tree, "lm", mu0=0.05, restarts=7, seed=3, jit=False)
    c = make_solver("poe-lm", seed_tree, settings=settings, jit=False)
    assert a.settings == b.settings == c.settings
    assert (a.method, a.mu0, a.restarts, a.seed, a.name) == ("lm", 0.05, 7, 3, "poe-lm")
    ra, rb, rc = (s.solve(targets) for s in (a, b, c))
    assert ra.iterations == rb.iterations == rc.iterations > 0
    np.testing.assert_array_equal(ra.q, rb.q)
    np.testing.assert_array_equal(ra.q, rc.q)
    # make_solver's fixed method wins over the settings'; keywords over the settings' fields
    d = make_solver("poe", seed_tree, settings=settings, mu0=0.2, seed=5)
    assert (d.method, d.mu0, d.seed, d.restarts) == ("newton", 0.2, 5, 7)
    with pytest.raises(NewtonSettingsError, match="settings must be a NewtonSettings"):
        PoeSolver(seed_tree, settings={"method": "lm"})  # type: ignore[arg-type]
    with pytest.raises(NewtonSettingsError, match="unknown POE setting 'rcnd'") as info:
        PoeSolver(seed_tree, rcnd=1e-8)
    assert info.value.field == "rcnd"


def test_the_registry_lists_exactly_the_settings_fields() -> None:
    """make_solver, the CLI and scenario files learn the valid keys from the solver's signature,
    which is built from NewtonSettings: one list of settings."""
    fields = {f.name for f in dataclasses.fields(NewtonSettings)}
    expected = (fields - {"method"}) | {"restarts", "stall_window", "seed", "settings"}
    for name in ("poe", "poe-damped", "poe-lm", "poe-broyden"):
        assert set(solver_settings(name)) == expected


@pytest.mark.skipif(shutil.which("ruff") is None and not (ROOT / ".venv/bin/ruff").exists(),
                    reason="ruff not installed")  # fmt: skip
def test_no_newton_function_takes_over_12_parameters_outside_compiled_kernels() -> None:
    """Issue 26's bound (12 parameters, cyclomatic complexity 20) on the Newton solvers' and
    the drag viewer's Python; the compiled kernels (_newton_kernels*) are exempt."""
    files = sorted(str(p) for p in (ROOT / "src/treeik/solvers").glob("newton*.py"))
    files.append(str(ROOT / "src/treeik/viewer/drag.py"))
    out = subprocess.run(
        [sys.executable, "-m", "ruff", "check", "--no-cache", "--select", "C901,PLR0913",
         "--config", "lint.mccabe.max-complexity=20", "--config", "lint.pylint.max-args=12",
         "--output-format", "concise", *files],
        capture_output=True, text=True, check=False,
    )  # fmt: skip
    assert out.returncode == 0, out.stdout + out.stderr


def test_drag_app_takes_one_options_value_and_refuses_an_unknown_keyword() -> None:
    """DragApp's 16 settings are one DragOptions (keywords build it, and override it)."""
    from treeik.errors import ViewerError
    from treeik.viewer.drag import DragApp, DragOptions

    opts = DragOptions(ghost=False, rate=100.0, port=0, position_cost=2.0)
    app = DragApp("seed_tree", ["E1"], options=opts, rate=50.0)
    assert (app.rate, app.dt, app.port, app.frames) == (50.0, 0.02, 0, ["E1"])
    assert app.state.ghost_solver is None and app.state.controls["E1"].position_cost == 2.0
    assert opts.rate == 100.0  # the value given is not changed
    with pytest.raises(ViewerError, match="unknown DragApp option 'prot'; valid: solver, "):
        DragApp("seed_tree", prot=0)
    with pytest.raises(ViewerError, match="options must be a DragOptions"):
        DragApp("seed_tree", options={"port": 0})  # type: ignore[arg-type]
    with pytest.raises(ViewerError, match="rate must be between 1 and 5000 Hz"):
        DragApp("seed_tree", options=DragOptions(rate=0.5, port=0))
