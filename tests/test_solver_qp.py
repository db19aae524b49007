"""QPSolver: convergence, limits, compromises, backends, failures, floating base, fast path."""

from __future__ import annotations

import math

import mink
import mujoco
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from mink_oracle import mink_dq
from treeik.errors import ConfigurationError, SolverError
from treeik.model import RobotModel, load_model
from treeik.poe.core import log3
from treeik.solvers.base import Target, make_target
from treeik.solvers.qp import QPSolver
from treeik.solvers.registry import installed_backends, make_solver

FRAMES = ["E1", "E2", "E3"]

FLOATING_XML = """
<mujoco model="floating_two_arms">
  <compiler angle="radian" autolimits="true"/>
  <option gravity="0 0 0"/>
  <worldbody>
    <body name="base" pos="0 0 1">
      <freejoint name="root"/>
      <geom type="box" size="0.2 0.1 0.1"/>
      <body name="left1" pos="0 0.2 0">
        <joint name="l1" type="hinge" axis="1 0 0" range="-2 2"/>
        <geom type="capsule" fromto="0 0 0 0 0.5 0" size="0.04"/>
        <body name="left2" pos="0 0.5 0">
          <joint name="l2" type="hinge" axis="0 0 1" range="-2 2"/>
          <joint name="l3" type="hinge" axis="1 0 0" range="-2 2"/>
          <geom type="capsule" fromto="0 0 0 0 0.4 0" size="0.03"/>
          <site name="left_hand" pos="0 0.4 0"/>
        </body>
      </body>
      <body name="right1" pos="0 -0.2 0">
        <joint name="r1" type="hinge" axis="1 0 0" range="-2 2"/>
        <geom type="capsule" fromto="0 0 0 0 -0.5 0" size="0.04"/>
        <body name="right2" pos="0 -0.5 0">
          <joint name="r2" type="hinge" axis="0 0 1" range="-2 2"/>
          <joint name="r3" type="slide" axis="0 -1 0" range="0 0.3"/>
          <geom type="capsule" fromto="0 0 0 0 -0.4 0" size="0.03"/>
          <site name="right_hand" pos="0 -0.4 0"/>
        </body>
      </body>
    </body>
  </worldbody>
</mujoco>
"""


@pytest.fixture(scope="module")
def tree() -> RobotModel:
    return load_model("seed_tree")


@pytest.fixture(scope="module")
def floating() -> RobotModel:
    return RobotModel(mujoco.MjModel.from_xml_string(FLOATING_XML), name="floating")


def consistent_targets(model: RobotModel, rng: np.random.Generator, frames=FRAMES):
    """Targets from the FK of a random configuration inside the limits."""
    lo, hi = model.lower_upper()
    q = model.qpos0
    limited = np.isfinite(lo)
    q[limited] = rng.uniform(lo[limited], hi[limited])
    for j in model.joints:
        if j.type == "free":  # a random base pose
            q[j.qpos_adr : j.qpos_adr + 3] += rng.uniform(-0.5, 0.5, 3)
            quat = rng.standard_normal(4)
            q[j.qpos_adr + 3 : j.qpos_adr + 7] = quat / np.linalg.norm(quat)
    fk = model.fk(q, frames)
    return q, [Target(f, fk[f]) for f in frames]


def assert_in_limits(model: RobotModel, q: np.ndarray) -> None:
    assert np.all(np.isfinite(q))
    lo, hi = model.lower_upper()
    assert np.all(q >= lo) and np.all(q <= hi), (q, lo, hi)


def fk_errors(model: RobotModel, q: np.ndarray, targets: list[Target]) -> tuple[float, float]:
    fk = model.fk(q, [t.frame for t in targets])
    pos = max(float(np.linalg.norm(fk[t.frame][:3, 3] - t.position)) for t in targets)
    rot = max(
        float(np.linalg.norm(log3(fk[t.frame][:3, :3].T @ t.rotation)))
        for t in targets
        if not t.position_only
    )
    return pos, rot


# ---------------------------------------------------------------------- static solves
@pytest.mark.parametrize("fast", [True, False])
def test_three_frame_targets_converge_and_reproduce_through_fk(tree, fast):
    solver = QPSolver(tree, fast=fast)
    rng = np.random.default_rng(7)
    for _ in range(5):
        _, targets = consistent_targets(tree, rng)
        res = solver.solve(targets)
        assert res.converged, res.message
        assert all(e.position <= 1e-6 and e.rotation <= 1e-6 for e in res.errors.values())
        pos, rot = fk_errors(tree, res.q, targets)
        assert pos <= 1e-6 and rot <= 1e-6
        assert_in_limits(tree, res.q)


def test_sweep_200_consistent_targets_from_home_all_converge(tree):
    # Measured: 200/200 (seeds 0, 1 and 2); median 10 iterations, about 15% need restarts.
    solver = QPSolver(tree)
    rng = np.random.default_rng(0)
    results = [solver.solve(consistent_targets(tree, rng)[1]) for _ in range(200)]
    failed = [r.message for r in results if not r.converged]
    assert not failed, failed
    assert np.median([r.iterations for r in results]) <= 20
    for r in results:
        assert max(max(e.position, e.rotation) for e in r.errors.values()) <= 1e-6
        assert_in_limits(tree, r.q)


def test_history_starts_at_q0_and_ends_at_answer(tree):
    _, targets = consistent_targets(tree, np.random.default_rng(3))
    res = QPSolver(tree).solve(targets, record_history=True)
    assert res.history is not None
    assert res.history.shape == (res.iterations + 1, tree.nq)
    np.testing.assert_allclose(res.history[0], tree.home_q())
    assert res.converged


def test_position_only_target_ignores_orientation(tree):
    # The quaternion given is far from any orientation E3 can take at that position.
    target = make_target("E3", [3.0, -9.0, 5.0])
    odd = Target("E3", target.T_world_target.copy(), position_only=True)
    odd.T_world_target[:3, :3] = np.diag([1.0, -1.0, -1.0])
    for t in (target, odd):
        res = QPSolver(tree).solve([t])
        assert res.converged, res.message
        assert res.errors["E3"].position <= 1e-6
        assert res.errors["E3"].rotation == 0.0
        p = tree.fk(res.q, ["E3"])["E3"][:3, 3]
        np.testing.assert_allclose(p, [3.0, -9.0, 5.0], atol=1e-6)


def test_registry_builds_qp(tree):
    solver = make_solver("qp", tree, backend="quadprog")
    assert isinstance(solver, QPSolver) and solver.backend == "quadprog"


# ---------------------------------------------------------------------- limits
def test_targets_far_outside_workspace_keep_q_in_limits(tree):
    solver = QPSolver(tree, max_iter=200)
    far = [make_target(f, [100.0, 100.0, 100.0]) for f in FRAMES]
    res = solver.solve(far)
    assert not res.converged and res.message.startswith("not converged")
    assert_in_limits(tree, res.q)
    q = tree.home_q()
    for _ in range(300):
        q = solver.step(q, far, 0.05)
        assert_in_limits(tree, q)
    # The QP ends on the joint limits it is pressed against, never past them.
    assert tree.limit_margin(q) >= 0.0


def test_random_far_targets_keep_q_in_limits(tree):
    rng = np.random.default_rng(11)
    solver = QPSolver(tree, max_iter=100)
    for _ in range(10):
        targets = []
        for f in FRAMES:
            d = rng.standard_normal(3)
            wxyz = rng.standard_normal(4)
            targets.append(make_target(f, 50.0 * d / np.linalg.norm(d), wxyz))
        res = solver.solve(targets, q0=rng.uniform(*tree.lower_upper()))
        assert not res.converged
        assert_in_limits(tree, res.q)
        q = res.q
        for _ in range(20):
            q = solver.step(q, targets, 0.1)
            assert_in_limits(tree, q)


def test_velocity_limits_bound_each_tick(tree):
    solver = QPSolver(tree, velocity_limits={"J1": 0.5})
    far = [make_target("E1", [0.0, 30.0, -20.0])]
    q0 = tree.home_q()
    q1 = solver.step(q0, far, 0.01)
    dq = np.abs(q1 - q0)
    assert dq[0] <= 0.5 * 0.01 + 1e-12
    assert np.all(dq[[1, 2, 3, 4, 6, 7]] <= math.pi * 0.01 + 1e-12)  # hinges: default π rad/s
    assert np.all(dq[[5, 8]] <= 1.0 * 0.01 + 1e-12)  # slides: default 1 m/s
    assert dq.max() > 1e-3  # it did move


def test_conflicting_targets_higher_cost_frame_ends_closer(tree):
    p1, p3 = [0.0, 8.0, 0.0], [0.0, -12.0, 0.0]
    alone = QPSolver(tree, max_iter=300)
    assert alone.solve([make_target("E1", p1)]).converged  # each is reachable on its own
    assert alone.solve([make_target("E3", p3)]).converged
    errs = {}
    for c1, c3 in ((10.0, 1.0), (1.0, 10.0)):
        targets = [
            make_target("E1", p1, position_cost=c1),
            make_target("E3", p3, position_cost=c3),
        ]
        res = alone.solve(targets)
        assert not res.converged
        assert_in_limits(tree, res.q)
        errs[c1] = (res.errors["E1"].position, res.errors["E3"].position)
    assert errs[10.0][0] < errs[10.0][1]
    assert errs[1.0][1] < errs[1.0][0]
    assert errs[10.0][0] < errs[1.0][0] and errs[1.0][1] < errs[10.0][1]


# ---------------------------------------------------------------------- step mode
def test_feed_forward_velocity_removes_tracking_lag(tree):
    solver = QPSolver(tree)
    q_start = solver.solve([make_target("E3", [3.0, -10.0, 6.0])]).q
    v = np.array([0.0, 0.5, 0.0])  # [m/s]
    dt = 0.01
    lags = {}
    for ff in (False, True):
        q = q_start.copy()
        for k in range(50):
            p = np.array([3.0, -10.0, 6.0]) + v * k * dt
            t = make_target("E3", p)
            if ff:
                t = Target("E3", t.T_world_target, True, linear_velocity=v)
            q = solver.step(q, [t], dt)
        reached = tree.fk(q, ["E3"])["E3"][:3, 3]
        lags[ff] = float(np.linalg.norm(reached - (np.array([3.0, -10.0, 6.0]) + v * 50 * dt)))
    assert lags[False] == pytest.approx(0.5 * dt, rel=0.05)  # one tick behind
    assert lags[True] < 1e-4


def test_no_solution_leaves_state_unchanged(tree):
    # At a joint limit, a 0.1 rad margin asks for a move back inward that a 1 ns tick cannot
    # make within the velocity limit: the QP is infeasible.
    q = tree.home_q()
    q[0] = tree.lower_upper()[1][0]
    targets = [make_target("E1", [0.0, 4.0, 6.0])]
    for fast in (True, False):
        solver = QPSolver(tree, fast=fast, min_distance_from_limits=0.1)
        out = solver.step(q, targets, 1e-9)
        np.testing.assert_array_equal(out, q)
        assert solver.last_status.startswith("no solution"), solver.last_status
        with pytest.raises(mink.NoSolutionFound):
            solver.delta_q(q, targets, 1e-9)
        # The next normal tick works from the same state.
        nxt = solver.step(q, targets, 0.1)
        assert solver.last_status == "ok"
        assert_in_limits(tree, nxt)


def test_unknown_backend_lists_installed(tree):
    with pytest.raises(SolverError) as exc:
        QPSolver(tree, backend="nope")
    for name in installed_backends():
        assert name in str(exc.value)


@pytest.mark.parametrize(
    "settings",
    [
        {"posture_cost": -1.0},
        {"dt": 0.0},
        {"gain": 1.5},
        {"min_distance_from_limits": 0.0},
        {"velocity_limits": -1.0},
        {"velocity_limits": {"J1": float("nan")}},
        {"max_iter": 0},
        {"fast": "yes"},
    ],
)
def test_bad_settings_raise_solver_error(tree, settings):
    with pytest.raises(SolverError):
        QPSolver(tree, **settings)


def test_bad_joint_and_q0_raise(tree):
    with pytest.raises(ConfigurationError, match="J1"):
        QPSolver(tree, velocity_limits={"J99": 1.0})
    with pytest.raises(ConfigurationError):
        QPSolver(tree).solve([make_target("E1", [0, 4, 6])], q0=[0.0, 1.0])


# ---------------------------------------------------------------------- backends
def random_problems(model: RobotModel, n: int, seed: int):
    """Configurations (some pressed onto limits) with consistent and far targets."""
    rng = np.random.default_rng(seed)
    lo, hi = model.lower_upper()
    limited = np.isfinite(lo)
    for k in range(n):
        _, targets = consistent_targets(model, rng, [f for f in FRAMES if f in model.site_names()])
        q = model.qpos0
        q[limited] = rng.uniform(lo[limited], hi[limited])
        if k % 3 == 0:  # near the limits, so that limit rows are active
            q[limited] = np.clip(q[limited] + rng.choice([-3.0, 3.0], limited.sum()), lo, hi)[
                limited
            ]
        if k % 4 == 1:
            targets[0] = make_target(targets[0].frame, [0.0, 40.0, 0.0])
        yield q, targets


@pytest.mark.parametrize("backend", [b for b in installed_backends() if b != "daqp"])
def test_every_backend_step_agrees_with_daqp(tree, backend):
    ref = QPSolver(tree)
    other = QPSolver(tree, backend=backend)
    stock = QPSolver(tree, backend=backend, fast=False)
    worst = 0.0
    for q, targets in random_problems(tree, 12, seed=5):
        for dt in (0.01, 1.0):
            a = ref.delta_q(q, targets, dt)
            worst = max(worst, float(np.abs(other.delta_q(q, targets, dt) - a).max()))
            worst = max(worst, float(np.abs(stock.delta_q(q, targets, dt) - a).max()))
    assert worst <= 1e-6, worst


# ---------------------------------------------------------------------- fast path vs mink
@pytest.mark.parametrize("model_name", ["tree", "floating"])
def test_fast_step_equals_mink_solve_ik(model_name, request):
    model = request.getfixturevalue(model_name)
    fast = QPSolver(model)
    stock = QPSolver(model, fast=False)
    assert fast.fast and not stock.fast
    frames = ["E1", "E2", "E3"] if model_name == "tree" else ["left_hand", "right_hand"]
    rng = np.random.default_rng(2)
    worst = 0.0
    for k in range(25):
        _, targets = consistent_targets(model, rng, frames)
        q, _ = consistent_targets(model, rng, frames)
        if k % 3 == 0:
            lo, hi = model.lower_upper()
            q = np.clip(q + rng.choice([-3.0, 3.0], model.nq) * np.isfinite(lo), lo, hi)
        if k % 4 == 1:
            targets[0] = Target(targets[0].frame, targets[0].T_world_target.copy())
            targets[0].T_world_target[:3, 3] += 20.0
        for dt in (0.01, 1.0):
            ref = mink_dq(model, q, targets, dt, posture_cost=fast.posture_cost)
            worst = max(worst, float(np.abs(fast.delta_q(q, targets, dt) - ref).max()))
            worst = max(worst, float(np.abs(stock.delta_q(q, targets, dt) - ref).max()))
    assert worst <= 1e-9, worst


# ---------------------------------------------------------------------- floating base
def test_floating_base_uses_free_joint_limit_and_converges(floating):
    solver = QPSolver(floating)
    assert any(isinstance(lim, mink.FreeJointVelocityLimit) for lim in solver.limits)
    rng = np.random.default_rng(4)
    frames = ["left_hand", "right_hand"]
    for _ in range(5):
        _, targets = consistent_targets(floating, rng, frames)
        res = solver.solve(targets)
        assert res.converged, res.message
        pos, rot = fk_errors(floating, res.q, targets)
        assert pos <= 1e-6 and rot <= 1e-6
        assert abs(np.linalg.norm(res.q[3:7]) - 1.0) < 1e-9
        assert_in_limits(floating, res.q)


def test_floating_base_speed_is_limited(floating):
    """Both halves of the floating base's speed limit hold, each at its own bound."""
    solver = QPSolver(floating, free_linear_velocity=0.2, free_angular_velocity=0.3)
    # Far and twisted: the base wants to travel and to turn.
    R_far = Rotation.from_euler("zyx", [2.5, 0.4, -0.3]).as_quat(scalar_first=True)
    far = [make_target("left_hand", [50.0, 0.0, 1.0], R_far), make_target("right_hand", [50, 0, 1])]
    q = floating.qpos0
    dt = 0.01
    top_lin = top_ang = 0.0
    for _ in range(20):
        q_next = solver.step(q, far, dt)
        R = np.zeros(9)
        mujoco.mju_quat2Mat(R, q[3:7])
        v_base = R.reshape(3, 3).T @ (q_next[:3] - q[:3])  # base frame
        w = Rotation.from_quat(q[3:7], scalar_first=True).inv() * Rotation.from_quat(
            q_next[3:7], scalar_first=True
        )
        w_base = w.as_rotvec()  # base-frame rotation over the tick
        assert np.all(np.abs(v_base) <= 0.2 * dt + 1e-9)
        assert np.all(np.abs(w_base) <= 0.3 * dt + 1e-9)
        top_lin = max(top_lin, float(np.abs(v_base).max()))
        top_ang = max(top_ang, float(np.abs(w_base).max()))
        q = q_next
    # Both limits are active (the base moves at them), so the checks above could fail.
    assert top_lin == pytest.approx(0.2 * dt, rel=1e-6)
    assert top_ang == pytest.approx(0.3 * dt, rel=1e-6)


UNNAMED_JOINTS = """
<mujoco>
  <compiler angle="radian"/>
  <worldbody>
    <body>
      <joint type="hinge" axis="0 0 1" range="-2 2"/>
      <geom type="capsule" fromto="0 0 0 1 0 0" size="0.05"/>
      <body pos="1 0 0">
        <joint type="hinge" axis="0 1 0" range="-2 2"/>
        <geom type="capsule" fromto="0 0 0 1 0 0" size="0.05"/>
        <site name="tip" pos="1 0 0"/>
      </body>
    </body>
  </worldbody>
</mujoco>
"""


@pytest.mark.parametrize("fast", [True, False])
def test_unnamed_joints_get_velocity_limits(fast):
    model = RobotModel(mujoco.MjModel.from_xml_string(UNNAMED_JOINTS), "unnamed")
    solver = QPSolver(model, fast=fast, hinge_velocity=0.5)
    q = model.qpos0
    far = make_target("tip", [-1.0, 1.0, 0.5])
    q1 = solver.step(q, [far], 0.01)
    assert np.all(np.abs(q1 - q) <= 0.5 * 0.01 + 1e-12)  # the velocity limit holds
    assert np.any(np.abs(q1 - q) > 0.004)


def test_fast_step_equals_mink_while_targets_change_between_ticks(tree):
    # One solver over a sequence of ticks: the same target objects for a few ticks (the fast
    # path reuses what it converted), then new poses, costs and feed-forward velocities, with
    # lm_damping and gain < 1. Every tick is compared with mink built from scratch.
    gain, lm = 0.5, 0.1
    fast = QPSolver(tree, gain=gain, lm_damping=lm)
    rng = np.random.default_rng(11)
    lo, hi = tree.lower_upper()
    q = np.clip(tree.home_q() + rng.uniform(-0.5, 0.5, tree.nq), lo, hi)
    dt = 0.02
    worst, ticks = 0.0, 0
    for block in range(6):
        _, poses = consistent_targets(tree, rng)
        targets = [
            Target(
                p.frame,
                p.T_world_target,
                position_only=(block % 3 == 1 and i == 0),
                position_cost=float(rng.uniform(0.2, 3.0)),
                orientation_cost=float(rng.uniform(0.2, 3.0)),
                linear_velocity=rng.normal(0, 0.2, 3) if block % 2 else None,
                angular_velocity=rng.normal(0, 0.2, 3) if block % 2 else None,
            )
            for i, p in enumerate(poses)
        ]
        for _ in range(4):
            aimed = []
            for t in targets:
                # The aim dt ahead, written out here (not Target.extrapolated, the code under
                # test): p + v dt, and the world-frame rotation exp([ω dt]) applied on the left.
                T = np.array(t.T_world_target)
                if t.linear_velocity is not None:
                    T[:3, 3] += dt * np.asarray(t.linear_velocity)
                if t.angular_velocity is not None:
                    turn = Rotation.from_rotvec(dt * np.asarray(t.angular_velocity)).as_matrix()
                    T[:3, :3] = turn @ T[:3, :3]
                aimed.append(
                    Target(
                        t.frame,
                        T,
                        position_only=t.position_only,
                        position_cost=t.position_cost,
                        orientation_cost=t.orientation_cost,
                    )
                )
            ref = mink_dq(
                tree, q, aimed, dt, posture_cost=fast.posture_cost, gain=gain, lm_damping=lm
            )
            dq = fast.delta_q(q, targets, dt)
            worst = max(worst, float(np.abs(dq - ref).max()))
            q = fast.step(q, targets, dt)
            ticks += 1
    assert ticks == 24
    assert worst <= 1e-9, worst


# ------------------------------------------------------------- restarts respect the constraints
def test_restarts_keep_a_frozen_dof_where_it_is(tree):
    """A DofFreezingTask held as a constraint holds through solve's random restarts too: a
    restart draws only the coordinates the constraints leave free (issue 25, item 7: DoF 3
    moved 0.59 rad and the solve said "converged")."""
    dof = 3
    joint = next(j for j in tree.joints if j.dof_adr == dof)
    freeze = mink.DofFreezingTask(tree.mj, dof_indices=[dof])
    solver = QPSolver(tree, constraints=[freeze])
    home = tree.home_q()
    rng = np.random.default_rng(3)
    restarted = 0
    for _ in range(40):
        _, targets = consistent_targets(tree, rng)  # hard: the frozen joint may be needed
        res = solver.solve(targets, home, max_iter=300)
        restarted += res.restarts > 0
        assert abs(res.q[joint.qpos_adr] - home[joint.qpos_adr]) <= 1e-9, res.message
    assert restarted >= 10  # the case under test: solves that restarted, many times


def test_restarts_keep_a_joint_coupling(chain):
    """An MJCF joint coupling (finger2 = finger1) holds at every iterate of a solve that
    restarts, the restart draws included: a draw moves only along the constraints."""
    names = [j.name for j in chain.joints]
    i1, i2 = names.index("finger1"), names.index("finger2")
    solver = QPSolver(chain)
    out_of_reach = [make_target("finger_l_site", [2.5, 0.5, 0.0])]
    res = solver.solve(out_of_reach, max_iter=300, record_history=True)
    assert res.restarts >= 5 and res.history is not None
    spread = res.history[:, i1].max() - res.history[:, i1].min()
    assert spread > 0.01  # the restarts moved the fingers
    assert np.abs(res.history[:, i1] - res.history[:, i2]).max() <= 1e-9


def test_a_solve_with_one_restart_says_restart_in_the_singular(tree):
    """ "after 1 restart", "after 2 restarts" (issue 25, item 14: "restart(s)")."""
    rng = np.random.default_rng(0)
    solver = QPSolver(tree)
    seen = {}
    for _ in range(120):
        res = solver.solve(consistent_targets(tree, rng)[1])
        seen.setdefault(min(res.restarts, 2), res.message)
        if len(seen) == 3:
            break
    assert seen[1].endswith("after 1 restart"), seen[1]
    assert " restarts" in seen[2], seen[2]
    assert not any("restart(s)" in msg for msg in seen.values())
