"""Scenario files: every shipped file loads, runs headless and meets its tolerance; bad files are
rejected with ``FILE: key.path: reason`` on one line."""

from __future__ import annotations

import math
import warnings
from pathlib import Path

import numpy as np
import pytest

from treeik.errors import ScenarioError, SolverError
from treeik.runner import run
from treeik.scenario import load_scenario

SCENARIOS = sorted((Path(__file__).resolve().parents[1] / "scenarios").glob("*.toml"))
# Headless runs are cut to this many seconds to keep the suite quick (the shipped ones are
# shorter, so they run in full).
MAX_S = 10.0


def test_there_are_scenarios() -> None:
    names = {p.stem for p in SCENARIOS}
    assert {"2r_circle", "2r_line", "2r_square", "tree_three_effectors"} <= names


@pytest.mark.parametrize("path", SCENARIOS, ids=lambda p: p.stem)
def test_scenario_loads_runs_and_meets_its_tolerance(path: Path) -> None:
    sc = load_scenario(path)
    assert sc.frames and sc.duration > 0 and sc.rate > 0
    assert sc.tolerance_for(sc.solver.name).to_dict(), f"{path.name} states no tolerance"
    result = run(sc, duration=min(MAX_S, sc.duration))
    assert len(result.t) == math.floor(result.scenario.duration * sc.rate + 1e-9) + 1
    assert np.all(np.isfinite(result.q))
    assert result.passed, f"{path.name}: {result.failures()}"


def _write(tmp_path: Path, text: str, name: str = "bad.toml") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


GOOD = """
model = "seed_tree"
duration = 1.0
rate = 10.0
[solver]
name = "qp"
[tolerance]
max_position = 1e-3
[frames.E1]
position_only = true
trajectory = { type = "circle", relative = true, radius = 0.1, period = 2.0 }
"""


def test_good_minimal_file_loads(tmp_path: Path) -> None:
    sc = load_scenario(_write(tmp_path, GOOD, "good.toml"))
    assert sc.name == "good" and sc.solver.resolved_mode == "differential"
    traj = sc.trajectories()["E1"]
    # A relative circle starts where the frame stands.
    np.testing.assert_allclose(traj.position(0.0), [0, 4, 6], atol=1e-12)


@pytest.mark.parametrize(
    ("edit", "key", "reason"),
    [
        (("[frames.E1]", "[frames.E4]"), "frames.E4", "unknown frame 'E4'"),
        (("duration = 1.0\n", ""), "duration", "missing required key"),
        (("rate = 10.0", 'rate = "fast"'), "rate", "expected a number [Hz], got a string"),
        (("rate = 10.0", "rate = -5.0"), "rate", "must be > 0 [Hz]"),
        (('name = "qp"', 'name = "ipopt"'), "solver.name", "unknown solver 'ipopt'"),
        (("radius = 0.1", "radius = 0.0"), "frames.E1.trajectory.radius", "must be > 0 [m]"),
        (
            ("radius = 0.1", "radius = 0.1, colour = 1"),
            "frames.E1.trajectory.colour",
            "unknown key",
        ),
        (('type = "circle"', 'type = "spiral"'), "frames.E1.trajectory.type", "unknown value"),
        (
            ("position_only = true", "position_only = 1"),
            "frames.E1.position_only",
            "expected true or false",
        ),
        (("max_position = 1e-3", "max_position = -1e-3"), "tolerance.max_position", "must be >= 0"),
        (('model = "seed_tree"', 'model = "no_such_robot"'), "model", "unknown model"),
        (("rate = 10.0", "rate = 10.0\nstart = [0, 0]"), "start", "has 2 values but model"),
        (("rate = 10.0", 'rate = 10.0\nstart = "crouch"'), "start", "unknown keyframe 'crouch'"),
        (("duration = 1.0", "duration = 1.0\nspeed = 3"), "speed", "unknown key"),
        # huge numbers: named with the limit, before anything is built
        (("rate = 10.0", "rate = 1e12"), "duration, rate", "makes 1e+12 samples, over the limit"),
        (("duration = 1.0", "duration = 1e15"), "duration, rate", "1e+16 samples"),
        (('name = "qp"', 'name = "poe"\niterations = 2000000'), "solver.iterations",
         "2,000,000 is over the limit of 1,000,000"),
        (("radius = 0.1", "radius = 1e308"), "frames.E1.trajectory.radius", "at most 1e+06 [m]"),
        (("relative = true,", "relative = true, normal = [1e308, 0, 0],"),
         "frames.E1.trajectory.normal", "at most 1e+06"),
        (("radius = 0.1, period = 2.0", "radius = 1e6, period = 1e-303"),
         "frames.E1.trajectory", "overflow: not finite at t = 0 s"),
        (("rate = 10.0", "rate = 10.0\nstart = [1e9, 0, 0, 0, 0, 0, 0, 0, 0]"), "start",
         "at most 1e+06"),
        (('name = "qp"', 'name = "qp"\nsettings = { max_iter = 1000000000000 }'),
         "solver.settings.max_iter", "over the limit of 1,000,000"),
        (('name = "qp"', 'name = "qp"\nsettings = { frobnicate = 1 }'),
         "solver.settings.frobnicate", "unknown setting of solver 'qp'; valid: "),
    ],
)  # fmt: skip
def test_bad_file_rejected_with_file_key_and_reason(
    tmp_path: Path, edit: tuple[str, str], key: str, reason: str
) -> None:
    assert edit[0] in GOOD
    p = _write(tmp_path, GOOD.replace(edit[0], edit[1], 1))
    with pytest.raises(ScenarioError) as info:
        load_scenario(p)
    msg = str(info.value)
    assert "\n" not in msg
    assert msg.startswith(f"{p}: {key}: "), msg
    assert reason in msg, msg


def test_unknown_frame_lists_valid_frames(tmp_path: Path) -> None:
    p = _write(tmp_path, GOOD.replace("[frames.E1]", "[frames.E4]"))
    with pytest.raises(ScenarioError, match=r"valid .*E1, E2, E3"):
        load_scenario(p)


def test_invalid_toml_and_missing_file(tmp_path: Path) -> None:
    p = _write(tmp_path, "model = \n")
    with pytest.raises(ScenarioError, match=rf"^{p}: invalid TOML"):
        load_scenario(p)
    with pytest.raises(ScenarioError, match="not found"):
        load_scenario(tmp_path / "nope.toml")


def test_via_waypoint_errors_name_the_waypoint(tmp_path: Path) -> None:
    text = GOOD.replace(
        'trajectory = { type = "circle", relative = true, radius = 0.1, period = 2.0 }',
        'trajectory = { type = "via", waypoints = [{ t = 0.0, position = [0, 4, 6] },'
        " { t = 0.0, position = [0, 4, 7] }] }",
    )
    with pytest.raises(ScenarioError) as info:
        load_scenario(_write(tmp_path, text))
    assert ": frames.E1.trajectory.waypoints[1].t: waypoint times must increase" in str(info.value)


def test_negative_waypoint_time_names_the_waypoint(tmp_path: Path) -> None:
    """``t = -1`` is rejected at the waypoint's own key, not later at the whole trajectory."""
    text = GOOD.replace(
        'trajectory = { type = "circle", relative = true, radius = 0.1, period = 2.0 }',
        'trajectory = { type = "via", waypoints = [{ t = -1, position = [0, 4, 6] },'
        " { t = 1.0, position = [0, 4, 7] }] }",
    )
    p = _write(tmp_path, text)
    with pytest.raises(ScenarioError) as info:
        load_scenario(p)
    assert str(info.value) == (
        f"{p}: frames.E1.trajectory.waypoints[0].t: must be >= 0 [s], got -1"
    )


def test_overflowing_values_fail_at_load_without_warnings(tmp_path: Path) -> None:
    """A line to 1e308 printed two RuntimeWarnings, loaded, then failed mid-run without file or
    key; now it fails at load, naming both, and warns nothing."""
    text = GOOD.replace(
        'trajectory = { type = "circle", relative = true, radius = 0.1, period = 2.0 }',
        'trajectory = { type = "line", end = [1e308, 1e308, 0] }',
    )
    p = _write(tmp_path, text)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(ScenarioError, match=rf"^{p}: frames.E1.trajectory.end: values must"):
            load_scenario(p)


def test_model_path_is_relative_to_the_scenario_file(tmp_path: Path) -> None:
    src = Path(__file__).resolve().parents[1] / "models" / "planar_2r.xml"
    (tmp_path / "robots").mkdir()
    (tmp_path / "robots" / "arm.xml").write_text(src.read_text())
    text = GOOD.replace('model = "seed_tree"', 'model = "robots/arm.xml"').replace("E1", "tool")
    sc = load_scenario(_write(tmp_path, text, "arm.toml"))
    assert sc.model.name == "arm"


@pytest.mark.parametrize(
    ("solver", "field", "toml", "value"),
    [
        ("qp", "damping", "-1.0", -1.0),
        ("qp", "gain", "2.0", 2.0),
        ("qp", "max_iter", "0", 0),
        ("qp", "restarts", "-1", -1),
        ("qp", "fast", "1", 1),
        ("qp", "backend", '"nope"', "nope"),
        ("qp", "velocity_limits", "-1.0", -1.0),
        ("qp", "posture_joint_costs", "{ E1 = -1.0 }", {"E1": -1.0}),
        ("qp", "polish_below", '"small"', "small"),
        ("poe-lm", "rcond", "0.9", 0.9),
        ("poe-lm", "mu0", "-1.0", -1.0),
        ("poe-lm", "restarts", "-1", -1),
        ("poe-damped", "step_size", "3.0", 3.0),
        ("poe", "step_size", "0.5", 0.5),
        ("poe", "iterations_per_step", "0", 0),
        ("poe", "convergence", '"loose"', "loose"),
        ("poe", "max_iter", "-3", -3),
    ],
)
def test_bad_solver_setting_is_the_settings_own_error(
    tmp_path: Path, solver: str, field: str, toml: str, value: object
) -> None:
    """A bad ``[solver.settings]`` value fails at load, one line naming file, key and the
    reason the settings type's one validator gives: the same text as the Python API's."""
    from treeik.model import load_model
    from treeik.solvers import make_solver

    with pytest.raises(SolverError) as py:
        make_solver(solver, load_model("seed_tree"), **{field: value})
    assert getattr(py.value, "field", None) == field  # the validator names the field
    text = GOOD.replace('name = "qp"', f'name = "{solver}"\nsettings = {{ {field} = {toml} }}')
    p = _write(tmp_path, text)
    with pytest.raises(ScenarioError) as info:
        load_scenario(p)
    msg = str(info.value)
    assert "\n" not in msg
    assert msg == f"{p}: solver.settings.{field}: {' '.join(str(py.value).split())}"


def test_bad_solver_setting_on_the_command_line_is_exit_2_and_one_line(tmp_path: Path) -> None:
    """``treeik run`` on a file with a bad solver setting: exit code 2, one stderr line naming
    the file, the key and the settings type's reason; nothing on stdout."""
    import subprocess
    import sys

    text = GOOD.replace('name = "qp"', 'name = "qp"\nsettings = { gain = 2.0 }')
    p = _write(tmp_path, text)
    out = subprocess.run(
        [sys.executable, "-m", "treeik", "run", str(p)],
        capture_output=True, text=True, timeout=300, check=False,
    )  # fmt: skip
    assert out.returncode == 2 and out.stdout == "", out
    assert out.stderr.splitlines() == [
        f"treeik run: error: {p}: solver.settings.gain: QP setting gain must be in (0, 1], got 2.0"
    ]
