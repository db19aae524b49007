"""The POE Newton–Raphson solver: against Modern Robotics, on the seed tree, at limits."""

from __future__ import annotations

import itertools
import json
import math
import os
import subprocess
import sys
from pathlib import Path

import modern_robotics as mr
import mujoco
import numpy as np
import pytest

from conftest import random_q
from treeik.errors import SolverError, UnsupportedJointError
from treeik.model import RobotModel, load_model
from treeik.poe import PoeTree, core
from treeik.solvers import Target, make_solver, make_target, newton_jit, pose_errors
from treeik.solvers.newton import METHODS, PoeSolver, ik_body, ik_space
from treeik.solvers.policy import (
    DEFAULT_RESTARTS,
    DEFAULT_STALL_WINDOW,
    RestartPolicy,
    StallDetector,
)

FRAMES = ["E1", "E2", "E3"]
# MR's book example (Modern Robotics, IKinSpace / IKinBody docstrings)
SLIST = np.array([[0, 0, 1, 4, 0, 0], [0, 0, 0, 0, 1, 0], [0, 0, -1, -6, 0, -0.1]]).T
BLIST = np.array([[0, 0, -1, 2, 0, 0], [0, 0, 0, 0, 1, 0], [0, 0, 1, 0, 0, 0.1]]).T
M_BOOK = np.array([[-1, 0, 0, 0], [0, 1, 0, 6], [0, 0, -1, 2], [0, 0, 0, 1]])
T_BOOK = np.array([[0, 1, 0, -5], [1, 0, 0, 4], [0, 0, -1, 1.6858], [0, 0, 0, 1]])


def targets_at(model: RobotModel, q: np.ndarray, frames: list[str] = FRAMES) -> list[Target]:
    return [Target(f, T) for f, T in model.fk(q, frames).items()]


# ------------------------------------------------------------------ Modern Robotics
def test_book_example_ik_body_matches_documented_output():
    th, ok, _ = ik_body(BLIST, M_BOOK, T_BOOK, [1.5, 2.5, 3], 0.01, 0.001)
    assert ok
    np.testing.assert_allclose(th, [1.57073819, 2.999667, 3.14153913], atol=1e-8)
    th_mr, ok_mr = mr.IKinBody(BLIST, M_BOOK, T_BOOK, np.array([1.5, 2.5, 3]), 0.01, 0.001)
    assert ok_mr
    np.testing.assert_allclose(th, th_mr, atol=1e-12)


def test_book_example_ik_space_matches_mr():
    th, ok, _ = ik_space(SLIST, M_BOOK, T_BOOK, [1.5, 2.5, 3], 0.01, 0.001)
    th_mr, ok_mr = mr.IKinSpace(SLIST, M_BOOK, T_BOOK, np.array([1.5, 2.5, 3]), 0.01, 0.001)
    assert ok and ok_mr
    np.testing.assert_allclose(th, th_mr, atol=1e-12)
    np.testing.assert_allclose(th, [1.57073783, 2.99966384, 3.1415342], atol=1e-8)


def test_ik_space_matches_mr_on_e3_chain(seed_tree):
    tree = PoeTree(seed_tree)
    fc = tree.frame("E3")
    chain = list(fc.chain)
    S = tree.S[:, chain]
    rng = np.random.default_rng(1)
    compared = 0
    for _ in range(60):
        th = rng.uniform(-1.0, 1.0, len(chain))
        T = mr.FKinSpace(fc.M, S, th)
        th0 = th + rng.normal(0, 0.2, len(chain))
        th_mr, ok_mr = mr.IKinSpace(S, fc.M, T, th0, 1e-7, 1e-7)
        ours = ik_space(S, fc.M, T, th0, 1e-7, 1e-7)
        assert ours.success == ok_mr
        if ok_mr:
            compared += 1
            # the 8-joint chain is redundant: round-off moves the answer along the null space
            # by up to ~1e-8 (measured 1.5e-8), far inside the 1e-7 tolerances
            np.testing.assert_allclose(ours.thetalist, th_mr, atol=1e-7)
    assert compared >= 50


def test_poe_solver_matches_mr_where_mr_stays_in_limits(seed_tree):
    """On the tree, `poe` with MR's stopping test gives MR's θ when MR's answer is in range."""
    solver = PoeSolver(seed_tree, convergence="twist", max_iter=20)
    tree = solver.tree
    fc = tree.frame("E3")
    chain = list(fc.chain)
    S = tree.S[:, chain]
    rng = np.random.default_rng(2)
    compared = 0
    for _ in range(40):
        th = rng.uniform(0.5 * tree.theta_lower, 0.5 * tree.theta_upper)
        th[8] = rng.uniform(2.0, 8.0)  # J9 [m], mid-range
        T = tree.fk(th, "E3")
        th0 = th + rng.normal(0, 0.05, tree.n)
        th0[4] = 0.0  # J5 is not on the E3 chain
        th_mr, ok_mr = mr.IKinSpace(S, fc.M, T, th0[chain], 1e-6, 1e-6)
        inside = np.all(th_mr >= tree.theta_lower[chain]) and np.all(
            th_mr <= tree.theta_upper[chain]
        )
        if not (ok_mr and inside):
            continue
        res = solver.solve([Target("E3", T)], tree.qpos(th0), tol_pos=1e-6, tol_rot=1e-6)
        assert res.converged
        np.testing.assert_allclose(res.q[chain], th_mr, atol=1e-7)
        compared += 1
    assert compared >= 30


# ------------------------------------------------------------------ the seed tree
@pytest.mark.parametrize("method", METHODS)
def test_every_method_converges_on_three_frames_from_near_starts(seed_tree, method):
    rng = np.random.default_rng(3)
    solver = PoeSolver(seed_tree, method, **({"step_size": 0.5} if method == "damped" else {}))
    for _ in range(15):
        q_goal = random_q(seed_tree, rng)
        lo, hi = seed_tree.lower_upper()
        q0 = np.clip(q_goal + rng.normal(0, 0.05, seed_tree.nq), lo, hi)
        targets = targets_at(seed_tree, q_goal)
        res = solver.solve(targets, q0)
        assert res.converged, (method, res.message)
        # the returned q reproduces the targets through MuJoCo FK
        for e in pose_errors(seed_tree, res.q, targets).values():
            assert e.position <= 1e-6 and e.rotation <= 1e-6
        assert seed_tree.limit_margin(res.q) >= 0.0


def test_result_errors_equal_mujoco_fk(seed_tree):
    rng = np.random.default_rng(4)
    solver = PoeSolver(seed_tree, max_iter=1)  # stop early so the errors are not tiny
    targets = targets_at(seed_tree, random_q(seed_tree, rng))
    res = solver.solve(targets, random_q(seed_tree, rng))
    ref = pose_errors(seed_tree, res.q, targets)
    for f in FRAMES:
        assert res.errors[f].position == pytest.approx(ref[f].position, abs=1e-12)
        assert res.errors[f].rotation == pytest.approx(ref[f].rotation, abs=1e-12)


@pytest.mark.parametrize("name", ["poe", "poe-lm", "poe-broyden"])
def test_from_home_every_consistent_target_converges_with_restarts(seed_tree, name):
    rng = np.random.default_rng(5)
    sets = [targets_at(seed_tree, random_q(seed_tree, rng)) for _ in range(40)]
    results = [make_solver(name, seed_tree).solve(t) for t in sets]
    # Measured 200 of 200 (seed 0) for each variant with 100 restarts (the default is 200,
    # window 8).
    assert all(r.converged for r in results), [r.message for r in results if not r.converged]
    # Without restarts clamped Newton stalls in a local minimum of the boxed problem (a slide,
    # J6, at its limit) on about a quarter of them (measured 9 of 40 with this seed).
    bare = make_solver("poe", seed_tree, restarts=0)
    stalled = [r for r in (bare.solve(t) for t in sets) if not r.converged]
    assert 1 <= len(stalled) <= 20
    assert all(seed_tree.limit_margin(r.q) >= 0 for r in stalled)


def test_position_only_and_weights(seed_tree):
    q_goal = np.deg2rad([10, 20, 30, 5, 45, 0, 0, 0, 0])
    T = seed_tree.fk(q_goal, ["E1"])["E1"]
    res = PoeSolver(seed_tree).solve([make_target("E1", T[:3, 3])])
    assert res.converged
    assert res.errors["E1"].position <= 1e-6 and res.errors["E1"].rotation == 0.0


def _twist_cost(model: RobotModel, q: np.ndarray, targets: list[Target]) -> float:
    """Σ ‖log6(T_target T_frame⁻¹)‖² over the targets (unit weights): LM's weighted cost."""
    poses = model.fk(q, [t.frame for t in targets])
    total = 0.0
    for t in targets:
        xi = core.log6(t.T_world_target @ core.trans_inv(poses[t.frame]))
        total += float(xi @ xi)
    return total


def test_lm_cost_never_increases(seed_tree):
    """Every LM iterate, accepted or a rejected trial (θ unchanged), has a cost no larger than
    the one before it; checked step by step over several solves, by MuJoCo FK."""
    rng = np.random.default_rng(6)
    steps = rejected = 0
    for _ in range(8):
        targets = targets_at(seed_tree, random_q(seed_tree, rng))
        res = PoeSolver(seed_tree, "lm", restarts=0).solve(
            targets, random_q(seed_tree, rng), record_history=True
        )
        assert res.history is not None and res.history.shape[1] == seed_tree.nq
        costs = [_twist_cost(seed_tree, q, targets) for q in res.history]
        for before, after in itertools.pairwise(costs):
            # FK by MuJoCo and by POE agree to ~1e-15: a relative slack of 1e-9 covers it
            assert after <= before * (1 + 1e-9) + 1e-24, (before, after)
            steps += 1
            rejected += after == before
        if res.converged:
            assert costs[-1] < 1e-10
    assert steps >= 40 and rejected >= 1  # both kinds of iteration are checked


def test_clamping_keeps_q_inside_limits_for_unreachable_targets(seed_tree):
    far = [make_target("E1", [50, 50, 50]), make_target("E3", [-40, 60, -30], [0, 1, 0, 0])]
    lo, hi = seed_tree.lower_upper()
    for method in METHODS:
        res = PoeSolver(seed_tree, method).solve(far, max_iter=300)
        assert not res.converged
        assert np.all(np.isfinite(res.q))
        assert np.all(res.q >= lo) and np.all(res.q <= hi), method


def test_singular_starts_give_finite_answers(seed_tree, planar_2r):
    # 2R stretched out (q = 0): rank-1 position Jacobian
    for method in METHODS:
        res = PoeSolver(planar_2r, method).solve([make_target("tool", [3, 2, 0])], np.zeros(2))
        assert np.all(np.isfinite(res.q)), method
        assert planar_2r.limit_margin(res.q) >= 0.0
        # Measured: the pseudo-inverse step next to the singularity is huge, so newton and
        # damped end pinned at the ±π limits; lm (10 iterations) and broyden (59) converge.
        if method in ("lm", "broyden"):
            assert res.converged, (method, res.message)
    # seed tree at home: J1, J2, J3 parallel; three full-pose targets
    targets = targets_at(seed_tree, np.deg2rad([10, 20, 30, 5, 45, 20, 12, 26, 30]))
    for method in METHODS:
        res = PoeSolver(seed_tree, method).solve(targets, np.zeros(9), max_iter=300)
        assert np.all(np.isfinite(res.q)), method
        assert seed_tree.limit_margin(res.q) >= 0.0


def test_exact_singular_saddle_stops_without_nan(planar_2r):
    # target on the stretched arm's own line: the Jacobian has no x component at q = 0
    for method in METHODS:
        res = PoeSolver(planar_2r, method).solve([make_target("tool", [4, 0, 0])], np.zeros(2))
        assert np.all(np.isfinite(res.q)), method


UNLIMITED_2R = """
<mujoco><worldbody><body>
  <joint name="a" type="hinge" axis="0 0 1"/><geom size="0.1" mass="1"/>
  <body pos="1 0 0">
    <joint name="b" type="hinge" axis="0 0 1"/><geom size="0.1" mass="1"/>
    <site name="tip" pos="1 0 0"/>
  </body>
</body></worldbody></mujoco>
"""


def test_unlimited_hinges_wrap_into_minus_pi_pi():
    model = RobotModel(mujoco.MjModel.from_xml_string(UNLIMITED_2R), "unlimited_2r")
    q_goal = np.array([3.0, -2.9])
    targets = targets_at(model, q_goal, ["tip"])
    res = PoeSolver(model).solve(targets, np.array([-3.0, 3.0]), record_history=True)
    assert res.converged
    assert np.all(res.history > -math.pi) and np.all(res.history <= math.pi)


def test_step_warm_starts_and_tracks(seed_tree):
    solver = PoeSolver(seed_tree, iterations_per_step=10)
    q_goal = np.deg2rad([10, 20, 30, 5, 45, 0, 12, 26, 0])
    targets = targets_at(seed_tree, q_goal)
    q = np.deg2rad([9, 18, 27, 4, 46, 0, 10, 23, 0])
    q1 = solver.step(q, targets, 0.01)
    err = pose_errors(seed_tree, q1, targets)
    assert max(e.position for e in err.values()) <= 1e-6
    one = PoeSolver(seed_tree, "damped", step_size=0.1, iterations_per_step=1)
    e0 = max(e.position for e in pose_errors(seed_tree, q, targets).values())
    e1 = max(
        e.position for e in pose_errors(seed_tree, one.step(q, targets, 0.01), targets).values()
    )
    assert e1 == pytest.approx(0.9 * e0, rel=0.05)  # one update of λ = 0.1 removes ≈ 10%


def test_free_joint_held_where_q0_puts_it_with_hold_base():
    model = load_model("humanoid")
    q0 = model.home_q()
    q0[0] += 0.3  # pelvis moved 0.3 m along x: not where the home keyframe has it
    solver = PoeSolver(model, hold_base=True)
    hand = model.fk(q0, ["left_hand"])["left_hand"]
    target = make_target("left_hand", hand[:3, 3] + [0.05, 0.05, 0.05])
    res = solver.solve([target], q0)
    assert res.converged, res.message
    np.testing.assert_allclose(res.q[:7], q0[:7], atol=0)


def test_settings_are_validated(seed_tree, planar_2r):
    with pytest.raises(SolverError):
        PoeSolver(seed_tree, "gauss")
    with pytest.raises(SolverError):
        PoeSolver(seed_tree, "newton", step_size=0.5)
    with pytest.raises(SolverError):
        PoeSolver(seed_tree, "damped", step_size=0.0)
    with pytest.raises(SolverError):
        PoeSolver(seed_tree, rcond=-1.0)
    with pytest.raises(SolverError):
        PoeSolver(seed_tree, iterations_per_step=0)
    with pytest.raises(SolverError):
        PoeSolver(seed_tree, convergence="fast")
    solver = PoeSolver(seed_tree)
    t = [make_target("E1", [0, 4, 6])]
    with pytest.raises(SolverError):
        solver.solve(t, tol_pos=0.0)
    with pytest.raises(SolverError):
        solver.solve(t, max_iter=-1)
    with pytest.raises(SolverError):
        solver.step(seed_tree.home_q(), t, 0.0)
    assert PoeSolver(seed_tree, "damped").max_iter == 2500
    assert repr(PoeSolver(seed_tree, "damped", jit=False)) == (
        "PoeSolver(model='seed_tree', method='damped', step_size=0.01, loop='python')"
    )
    if newton_jit.available():  # every method runs in the one loop, compiled when warm
        assert "loop='auto'" in repr(PoeSolver(seed_tree, "lm"))
        assert "loop='compiled'" in repr(PoeSolver(seed_tree, "lm", jit=True))


def test_registry_names(seed_tree):
    for name, method in [("poe", "newton"), ("poe-damped", "damped"), ("poe-lm", "lm"),
                         ("poe-broyden", "broyden")]:  # fmt: skip
        s = make_solver(name, seed_tree)
        assert isinstance(s, PoeSolver) and s.method == method and s.name == name


def test_model_without_poe_joints_is_rejected():
    model = RobotModel(
        mujoco.MjModel.from_xml_string(
            "<mujoco><worldbody><body><freejoint/><geom size='0.1' mass='1'/><site name='s'/>"
            "</body></worldbody></mujoco>"
        )
    )
    with pytest.raises(UnsupportedJointError):
        PoeSolver(model)


def test_com_target_is_a_clear_solver_error(seed_tree):
    with pytest.raises(SolverError, match="centre of mass"):
        PoeSolver(seed_tree).solve([make_target("com", [0, 0, 3])])


def test_orientation_only_target_converges_and_reports_no_position_error(seed_tree):
    q_goal = np.deg2rad([10, 20, 30, 5, 45, 0, 0, 0, 0])
    T = seed_tree.fk(q_goal, ["E1"])["E1"]
    far = T.copy()
    far[:3, 3] += [5.0, 5.0, 5.0]  # the position must not matter
    res = PoeSolver(seed_tree).solve([Target("E1", far, position_cost=0.0)])
    assert res.converged, res.message
    assert res.errors["E1"].position == 0.0 and res.errors["E1"].rotation <= 1e-6
    R = seed_tree.fk(res.q, ["E1"])["E1"][:3, :3]
    assert np.linalg.norm(core.log3(R.T @ T[:3, :3])) <= 1e-6


def test_restarts_keyword_turns_restarts_off_for_one_solve(seed_tree):
    rng = np.random.default_rng(5)
    sets = [targets_at(seed_tree, random_q(seed_tree, rng)) for _ in range(40)]
    solver = make_solver("poe", seed_tree)
    for t in sets:
        res = solver.solve(t, restarts=0)
        assert "restarts" not in res.message
        if not res.converged:
            assert res.iterations <= solver.max_iter
            return
    pytest.fail("expected at least one stall without restarts")


# ------------------------------------------------------------------ compiled loop
needs_jit = pytest.mark.skipif(
    not newton_jit.available(), reason=f"compiled loop: {newton_jit.unavailable_reason()}"
)


def _jit_cases(seed_tree: RobotModel, offsets_model: RobotModel):
    """(model, solver settings, target sets, starts) covering every branch of the loop."""
    rng = np.random.default_rng(21)
    unlimited = RobotModel(mujoco.MjModel.from_xml_string(UNLIMITED_2R), "unlimited_2r")
    methods = [
        {},
        {"method": "damped", "step_size": 0.5},
        {"convergence": "twist"},
        {"method": "lm"},
        {"method": "broyden"},
    ]
    for k in range(20):
        q_goal, q0 = random_q(seed_tree, rng), random_q(seed_tree, rng)
        poses = seed_tree.fk(q_goal, FRAMES)
        targets = [
            Target(
                f,
                poses[f],
                position_only=(k % 4 == 1 and f == "E2"),
                position_cost=0.0 if (k % 4 == 3 and f == "E1") else float(rng.uniform(0.5, 2)),
                orientation_cost=float(rng.uniform(0.5, 2)),
            )
            for f in FRAMES
        ]
        if k % 5 == 4:  # unreachable: stalls, restarts, ends at the iteration limit
            targets[2] = make_target("E3", [40.0, 0.0, 0.0])
        yield seed_tree, {**methods[k % 5], "restarts": 3}, targets, q0
    for k in range(5):  # rotated bodies, joint offsets, two sites
        q_goal, q0 = random_q(offsets_model, rng), random_q(offsets_model, rng)
        frames = offsets_model.names("site")
        yield offsets_model, methods[k], targets_at(offsets_model, q_goal, frames), q0
        q_goal = rng.uniform(-math.pi, math.pi, 2)
        yield unlimited, methods[k], targets_at(unlimited, q_goal, ["tip"]), rng.uniform(-3, 3, 2)


def test_the_python_loop_is_the_compiled_loops_own_function():
    """One source: the uncompiled path runs the dispatcher's py_func, not a copy."""
    from treeik.solvers import _newton_kernels

    assert newton_jit.loop(False) is _newton_kernels.loop
    if newton_jit.available():
        assert newton_jit.loop(True).py_func is _newton_kernels.loop


@needs_jit
def test_compiled_loop_gives_the_python_iterates(seed_tree, offsets_model):
    """The compiled loop and its py_func take the same steps: every iterate (history), the
    iteration counts and messages are equal; the numbers agree to round-off (LLVM may order a
    few operations differently; measured ≤ 2e-15)."""
    worst, n, converged = 0.0, 0, 0
    for model, settings, targets, q0 in _jit_cases(seed_tree, offsets_model):
        fast = PoeSolver(model, jit=True, **settings)
        ref = PoeSolver(model, jit=False, **settings)
        a = fast.solve(targets, q0, record_history=True)
        b = ref.solve(targets, q0, record_history=True)
        assert (a.converged, a.iterations, a.message) == (b.converged, b.iterations, b.message)
        assert a.history.shape == b.history.shape
        worst = max(worst, float(np.abs(a.history - b.history).max()))
        for f in a.errors:
            worst = max(worst, abs(a.errors[f].position - b.errors[f].position))
            worst = max(worst, abs(a.errors[f].rotation - b.errors[f].rotation))
        qa = fast.step(q0, targets, 0.01)
        worst = max(worst, float(np.abs(qa - ref.step(q0, targets, 0.01)).max()))
        n += 1
        converged += a.converged
    assert n == 30 and 10 <= converged < n  # both outcomes are exercised
    assert worst <= 1e-12, worst


def test_jit_setting_is_validated(seed_tree):
    with pytest.raises(SolverError, match="jit"):
        PoeSolver(seed_tree, jit="yes")  # type: ignore[arg-type]
    assert PoeSolver(seed_tree, jit=False).jit is False
    assert PoeSolver(seed_tree).jit is newton_jit.available()


def test_treeik_no_jit_keeps_the_numpy_loop():
    code = (
        "from treeik.model import load_model; from treeik.solvers.newton import PoeSolver;"
        "from treeik.solvers import make_target, newton_jit;"
        "s = PoeSolver(load_model('planar_2r'));"
        "r = s.solve([make_target('tool', [1.0, 1.0, 0.0])]);"
        "print(s.jit, newton_jit.unavailable_reason(), r.converged)"
    )
    env = {**os.environ, "TREEIK_NO_JIT": "1"}
    out = subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120
    )
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["False", "disabled", "by", "TREEIK_NO_JIT", "True"]


ONE_OFF = (
    "import sys; from treeik.cli import main;"
    "rc = main(['solve', 'seed_tree', '--target', 'E1=-0.395,3.376,6.883', '--solver', 'poe',"
    " '--json']);"
    "print('numba' in sys.modules, rc)"
)


@needs_jit
def test_a_one_off_solve_does_not_load_numba():
    """`treeik solve --solver poe` in a new process: the Python loop answers in milliseconds
    instead of waiting 0.2-0.3 s (idle machine) for Numba to import and build its registries."""
    out = subprocess.run(
        [sys.executable, "-c", ONE_OFF], capture_output=True, text=True, timeout=120
    )
    assert out.returncode == 0, out.stderr
    lines = out.stdout.splitlines()
    assert lines[-1] == "False 0"
    result = json.loads(lines[0])
    assert result["converged"]  # in ~4 ms, measured by the bench's cold start (0.2-1.2 s before)


@needs_jit
def test_auto_mode_loads_the_compiled_loop_once_its_python_budget_is_spent():
    code = (
        "from treeik import load_model;"
        "from treeik.solvers import make_solver, make_target, newton_jit;"
        "s = make_solver('poe', load_model('seed_tree'));"
        "r = s.solve([make_target('E3', [40.0, 0.0, 0.0])]);"  # unreachable: every restart
        # it switches before a descent would overrun the budget (newton: 30 iterations expected)
        "spent = newton_jit.KERNEL.python_seconds + newton_jit._python_estimate(0, *[0] * 18, 1.0);"
        "print(newton_jit.loaded(), spent > newton_jit.PYTHON_BUDGET_S, r.converged)"
    )
    env = {**os.environ, "TREEIK_NO_AOT": "1"}  # the JIT's budget: without an ahead-of-time loop
    out = subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=600
    )
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["True", "True", "False"]


@pytest.mark.parametrize("shape", [(6, 8), (6, 9), (18, 9), (3, 2), (6, 6), (9, 3), (2, 5)])
def test_compiled_least_squares_equals_numpy_lstsq(shape):
    """QR and the Jacobi-SVD fallback give numpy's minimum-norm answer, rank deficient too
    (the loop's least squares, run as plain Python: the compiled loop runs the same code)."""
    from treeik.solvers import _newton_kernels as kernels

    m, n = shape
    rng = np.random.default_rng(m * 100 + n)
    worst = 0.0
    for k in range(60):
        J = rng.normal(size=shape)
        if k % 3 == 0:
            J[:, rng.integers(n)] = 0.0  # a joint off every chain
        if k % 2 == 0 and m > 2:
            J[2] = 0.7 * J[1]  # an uncontrolled rotation: dependent rows
        if k % 5 == 0 and n > 1:
            J[:, 1] = 2.0 * J[:, 0]  # dependent joints
        if k % 7 == 0:
            J *= 1e-3
        r = rng.normal(size=m)
        ref = np.linalg.lstsq(J, r, rcond=1e-10)[0]
        got = kernels.lstsq(J, r, 1e-10)
        worst = max(worst, float(np.abs(got - ref).max() / max(1.0, np.abs(ref).max())))
    assert worst <= 1e-12, worst
    bad = np.ones(shape)
    bad[0, 0] = np.inf
    assert np.all(kernels.lstsq(bad, np.ones(m), 1e-10) == 0.0)  # no step from overflow


# Frame chains as joint masks: a humanoid-like tree (a shared base, two short legs, two arms
# on a shared torso; wide, 30 rows × 20 joints) and a tall one; "non-tree": joint 2's
# ancestors 0 and 1 share no chain (the ancestor pattern then falls back to dense).
_TRUNK, _LEG, _TORSO = [0, 1, 2], [[3, 4], [5, 6]], [7, 8]
_ARMS = [[9, 10, 11, 12, 13], [14, 15, 16, 17, 18, 19]]
LM_MASKS = {
    "wide tree": [_TRUNK] + [_TRUNK + leg for leg in _LEG] + [_TRUNK + _TORSO + a for a in _ARMS],
    "tall tree": [[0, 1, 2, 3], [0, 1, 4, 5], [0, 6, 7]],
    "non-tree": [[0, 2, 3], [1, 2, 4]],
}


@pytest.mark.parametrize("name", list(LM_MASKS))
def test_lm_damped_step_equals_the_dense_solve(name):
    """LM's step on J's non-zero pattern (JᵀJ on the ancestor pattern or J Jᵀ, each way)
    equals (JᵀJ + μI)⁻¹ Jᵀ r over the free columns by numpy, joints blocked or not."""
    from treeik.solvers import _newton_kernels as kernels

    chains = LM_MASKS[name]
    n = 1 + max(max(c) for c in chains)
    mask = np.zeros((len(chains), n))
    for g, c in enumerate(chains):
        mask[g, c] = 1.0
    pos_only = np.zeros(len(chains), dtype=bool)
    m = 6 * len(chains)
    pattern = kernels.sparsity(mask, pos_only)
    if name == "non-tree":
        assert list(pattern[5]) == [0, 0, 1, 0, 1, 2, 0, 1, 2, 3]  # every earlier joint
    rng = np.random.default_rng(7)
    worst = 0.0
    for k in range(12):
        J = rng.normal(size=(m, n)) * np.repeat(mask, 6, axis=0)
        r = rng.normal(size=m)
        mu = 10.0 ** -rng.uniform(0, 6)
        blocked = rng.random(n) < (0.3 if k % 2 else 0.0)
        free = ~blocked
        ref = np.zeros(n)
        Jf = J[:, free]
        ref[free] = np.linalg.solve(Jf.T @ Jf + mu * np.eye(free.sum()), Jf.T @ r)
        for tall in (True, False):
            size = n if tall else m
            G0, G = np.empty((size, size)), np.empty((size, size))
            kernels.gram(J, pattern, tall, np.zeros(n, dtype=bool), G0)
            d = np.full(n, np.nan)
            assert kernels.damped_solve(J, r, mu, blocked, G0, pattern, tall, G, np.empty(size), d)
            worst = max(worst, float(np.abs(d - ref).max() / max(1.0, np.abs(ref).max())))
    assert worst <= 1e-9, worst
    assert kernels.gram_is_tall(30, 20, kernels.sparsity(np.ones((5, 20)), np.zeros(5, bool)))
    chain = kernels.sparsity(np.ones((1, 60)), np.zeros(1, bool))  # one 60-joint chain
    assert not kernels.gram_is_tall(6, 60, chain)  # J Jᵀ is 6 × 6 there


# ------------------------------------------------------------------ equality constraints
EQUALITY_XML = Path(__file__).parent / "models" / "equality.xml"


def test_active_equality_constraints_are_refused_by_name():
    """A joint coupling and a closed loop (connect) are named; the inactive one is not."""
    model = load_model(str(EQUALITY_XML))
    assert model.mj.neq == 3
    for method in METHODS:
        with pytest.raises(SolverError) as err:
            PoeSolver(model, method)
        msg = str(err.value)
        assert "2 active equality constraint(s)" in msg
        assert "joint fingers (finger_joint1, finger_joint2)" in msg
        assert "connect #1 (rocker, world)" in msg
        assert "crank_joint" not in msg and "use the qp solver" in msg
    with pytest.raises(SolverError, match="fingers"):
        make_solver("poe", model)


def test_inactive_equality_constraints_are_no_obstacle():
    text = EQUALITY_XML.read_text()
    text = text.replace('joint2="finger_joint2"/>', 'joint2="finger_joint2" active="false"/>')
    text = text.replace('anchor="0 0 -0.3"/>', 'anchor="0 0 -0.3" active="false"/>')
    model = RobotModel(mujoco.MjModel.from_xml_string(text), "equality_off")
    res = PoeSolver(model).solve([make_target("left_tip", [-0.035, 0.061, 0.65])])
    assert res.converged, res.message


# ------------------------------------------------------------------ restart policy
def test_stall_detector_is_the_one_stall_rule():
    """StallDetector (plain-Python loops) and the compiled loop share stall_update: a cost that
    fell by less than stall_drop over the window stalls, a larger fall does not."""
    rng = np.random.default_rng(8)
    for window in (1, 3, 12):
        det = RestartPolicy(stall_window=window, stall_drop=0.01).detector()
        costs = np.cumprod(rng.uniform(0.985, 1.0, 200))
        flags = [det.update(float(c)) for c in costs]
        expected = [i >= window and costs[i] > 0.99 * costs[i - window] for i in range(200)]
        assert flags == expected
    det = StallDetector(0)
    assert not any(det.update(1.0) for _ in range(5))  # window 0: the test is off


def test_one_restart_policy_with_one_set_of_defaults(seed_tree):
    policy = RestartPolicy()
    assert (policy.restarts, policy.stall_window, policy.stall_drop, policy.seed) == (
        DEFAULT_RESTARTS,
        DEFAULT_STALL_WINDOW,
        0.01,
        0,
    )
    solver = PoeSolver(seed_tree)
    assert solver.policy == policy
    assert (solver.restarts, solver.stall_window, solver.seed) == (
        DEFAULT_RESTARTS,
        DEFAULT_STALL_WINDOW,
        0,
    )
    mixed = PoeSolver(seed_tree, policy=RestartPolicy(restarts=3, seed=4), stall_window=5)
    assert mixed.policy == RestartPolicy(restarts=3, stall_window=5, seed=4)
    for bad in ({"restarts": -1}, {"stall_window": 1.5}, {"stall_drop": 1.0}, {"seed": True}):
        with pytest.raises(SolverError):
            RestartPolicy(**bad)
    with pytest.raises(SolverError, match="policy"):
        PoeSolver(seed_tree, policy=(3, 8))  # type: ignore[arg-type]


def test_restarts_from_the_best_stall_solve_the_branchy_tree(deep_tree_solves):
    """The bench's 60-joint, 8-frame tree (6-7 joints per branch for its 6-D pose): from home,
    poe-lm with the default restarts solves >= 95 of the first 100 of the bench's problems,
    judged by MuJoCo FK. Measured 97; restarting from the last stall alone (the rule before
    every other restart came from the best one) solved 90. The solves are conftest's, shared
    with tests/test_search_tree.py (which reads 400 of them)."""
    solved = sum(deep_tree_solves.first(100))
    assert solved >= 95, solved


def test_a_solve_with_one_restart_says_restart_in_the_singular():
    """ "(1 restart)", "(2 restarts)" (issue 25, item 14: "(1 restarts)")."""
    m = load_model("seed_tree")
    lo, hi = m.mj.jnt_range[:, 0], m.mj.jnt_range[:, 1]
    rng = np.random.default_rng(0)
    solver = PoeSolver(m)
    seen = {}
    for _ in range(40):
        poses = m.fk(rng.uniform(lo, hi), ["E1", "E2", "E3"])
        res = solver.solve([Target(f, T) for f, T in poses.items()])
        seen.setdefault(min(res.restarts, 2), res.message)
    assert seen[1].endswith("(1 restart)"), seen[1]
    assert seen[2].endswith(" restarts)") and "(1 restarts)" not in seen[2], seen[2]
