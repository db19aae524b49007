"""Property tests: on random MJCF trees, solver steps stay finite and inside the joint limits.

Each example builds a new MJCF: a random tree of bodies with rotated frames and offsets, hinge
and slide joints along random axes with random (sometimes narrow, asymmetric or absent) ranges,
and a site per body. Then many steps toward random targets — near the robot, far outside its
workspace, full poses with random orientations or position-only, moving with a random
feed-forward velocity — from a random start that may lie outside the limits. After every step
q must be finite and inside the limits to 1e-9.

Default run: 240 examples × 50 QP steps = 12,000 QP step cases, and 60 examples × 3 POE
methods × 8 steps = 1,440 POE step cases. ``TREEIK_SLOW=1`` multiplies the examples by 10.

The second half covers solvers under faults with constructed cases: an infeasible QP (an empty
box) leaves q unchanged, singular configurations stay finite, unreachable targets give
``converged=False`` and a reason.
"""

from __future__ import annotations

import math
import os
import warnings

import mujoco
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from treeik.model import RobotModel, load_model
from treeik.solvers import make_solver, make_target
from treeik.solvers.base import Target
from treeik.solvers.qp import QPSolver

SCALE = 10 if os.environ.get("TREEIK_SLOW") == "1" else 1
LIMIT_TOL = 1e-9
QP_EXAMPLES = 240 * SCALE
QP_STEPS = 50
POE_EXAMPLES = 60 * SCALE
POE_STEPS = 8
POE_METHODS = ("poe", "poe-lm", "poe-damped")
#: Words of the reasons a solve that did not converge gives (QP and POE).
REASONS = ("stalled", "iteration limit", "no progress")
STEP_COUNT = {"qp": 0, "poe": 0}  # step cases actually run, checked at the end


def _fmt(v: np.ndarray) -> str:
    return " ".join(f"{x:.6g}" for x in np.atleast_1d(v))


def _unit(rng: np.random.Generator, n: int) -> np.ndarray:
    v = rng.normal(size=n)
    return v / np.linalg.norm(v)


def random_tree_mjcf(rng: np.random.Generator, n_bodies: int) -> str:
    """A random MJCF tree: ``n_bodies`` bodies (rotated, offset), 1-3 joints each, a site each.

    Ranges: hinges mostly limited (sometimes narrow, asymmetric, or not containing 0),
    ~15% unlimited; slides always limited, from 1 mm to 2 m wide.
    """
    parents = [int(rng.integers(-1, b)) if b else -1 for b in range(n_bodies)]
    children: dict[int, list[int]] = {b: [] for b in range(-1, n_bodies)}
    for b, p in enumerate(parents):
        children[p].append(b)

    def joint(b: int, j: int) -> str:
        slide = rng.random() < 0.35
        axis = _fmt(_unit(rng, 3))
        pos = _fmt(rng.uniform(-0.3, 0.3, 3))
        if slide:
            lo = rng.uniform(-1.0, 0.5)
            rng_attr = f' range="{lo:.6g} {lo + rng.uniform(1e-3, 2.0):.6g}"'
        elif rng.random() < 0.15:
            rng_attr = ' limited="false"'
        else:
            lo = rng.uniform(-3.0, 1.0)
            rng_attr = f' range="{lo:.6g} {min(lo + rng.uniform(1e-3, 3.0), 3.1):.6g}"'
        kind = "slide" if slide else "hinge"
        return f'<joint name="j{b}_{j}" type="{kind}" axis="{axis}" pos="{pos}"{rng_attr}/>'

    def body(b: int) -> str:
        parts = [
            f'<body name="b{b}" pos="{_fmt(rng.uniform(-0.6, 0.6, 3))}" '
            f'quat="{_fmt(_unit(rng, 4))}">',
            *(joint(b, j) for j in range(int(rng.integers(1, 4)))),
            '<geom type="sphere" size="0.05"/>',
            f'<site name="s{b}" pos="{_fmt(rng.uniform(-0.3, 0.3, 3))}" '
            f'quat="{_fmt(_unit(rng, 4))}"/>',
            *(body(c) for c in children[b]),
            "</body>",
        ]
        return "\n".join(parts)

    return (
        '<mujoco><compiler angle="radian" autolimits="true"/>'
        "<default><geom contype='0' conaffinity='0'/></default>"
        f"<worldbody>{''.join(body(c) for c in children[-1])}</worldbody></mujoco>"
    )


def random_model(rng: np.random.Generator, n_bodies: int) -> RobotModel:
    return RobotModel(mujoco.MjModel.from_xml_string(random_tree_mjcf(rng, n_bodies)), "random")


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    R = np.zeros(9)
    mujoco.mju_quat2Mat(R, _unit(rng, 4))
    return R.reshape(3, 3)


def random_targets(
    model: RobotModel, rng: np.random.Generator, reach: float, far: bool
) -> list[Target]:
    """Targets for a random subset of the sites: near or far, pose or position-only, moving."""
    sites = model.site_names()
    chosen = rng.choice(sites, size=int(rng.integers(1, len(sites) + 1)), replace=False)
    out = []
    for s in chosen:
        T = np.eye(4)
        T[:3, :3] = random_rotation(rng)
        T[:3, 3] = rng.normal(size=3) * reach * (rng.uniform(3, 100) if far else 0.7)
        pos_only = bool(rng.random() < 0.4)
        out.append(
            Target(
                str(s),
                T,
                position_only=pos_only,
                position_cost=float(rng.choice([1.0, 0.1, 10.0])),
                orientation_cost=0.0 if pos_only else float(rng.choice([1.0, 0.2, 0.0])),
                linear_velocity=rng.normal(size=3) * (10.0 if far else 0.5)
                if rng.random() < 0.5
                else None,
                angular_velocity=rng.normal(size=3) if rng.random() < 0.3 else None,
            )
        )
    return out


def random_start(model: RobotModel, rng: np.random.Generator) -> np.ndarray:
    """A start inside the limits, or (one time in four) up to 1 unit outside them."""
    lo, hi = model.lower_upper()
    lo_f = np.where(np.isfinite(lo), lo, -math.pi)
    hi_f = np.where(np.isfinite(hi), hi, math.pi)
    q = rng.uniform(lo_f, hi_f)
    if rng.random() < 0.25:
        q += rng.normal(size=q.size)
    return q


def assert_finite_in_limits(model: RobotModel, q: np.ndarray) -> None:
    lo, hi = model.lower_upper()
    assert q.shape == (model.nq,)
    assert np.all(np.isfinite(q)), q
    assert np.all(q >= lo - LIMIT_TOL), (q - lo).min()
    assert np.all(q <= hi + LIMIT_TOL), (hi - q).min()


@settings(
    max_examples=QP_EXAMPLES,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow],
    derandomize=True,
)
@given(
    seed=st.integers(0, 2**32 - 1),
    n_bodies=st.integers(1, 8),
    dt=st.sampled_from([1e-3, 0.01, 0.05, 1.0]),
    velocity=st.sampled_from([None, 1e-3, 0.5, 50.0]),
    backend=st.sampled_from(["daqp", "daqp", "daqp", "quadprog"]),
)
def test_qp_steps_stay_finite_and_in_limits(seed, n_bodies, dt, velocity, backend):
    rng = np.random.default_rng(seed)
    model = random_model(rng, n_bodies)
    solver = QPSolver(model, backend=backend, velocity_limits=velocity, dt=dt)
    reach = 0.6 * n_bodies + 0.3
    q = random_start(model, rng)
    targets = random_targets(model, rng, reach, far=bool(rng.random() < 0.4))
    for k in range(QP_STEPS):
        if k % 10 == 0 and k:
            targets = random_targets(model, rng, reach, far=bool(rng.random() < 0.4))
        q_next = solver.step(q, targets)
        assert_finite_in_limits(model, q_next)
        if solver.last_status != "ok":  # a failed tick returns the clipped input unchanged
            lo, hi = model.lower_upper()
            np.testing.assert_array_equal(q_next, np.clip(q, lo, hi))
        q = q_next
        STEP_COUNT["qp"] += 1


@settings(
    max_examples=POE_EXAMPLES,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow],
    derandomize=True,
)
@given(seed=st.integers(0, 2**32 - 1), n_bodies=st.integers(1, 6))
def test_poe_steps_clamp_to_limits(seed, n_bodies):
    rng = np.random.default_rng(seed)
    model = random_model(rng, n_bodies)
    reach = 0.6 * n_bodies + 0.3
    for method in POE_METHODS:
        solver = make_solver(method, model)
        q = random_start(model, rng)
        for k in range(POE_STEPS):
            targets = random_targets(model, rng, reach, far=k % 2 == 1)
            q = solver.step(q, targets, 0.01)
            assert_finite_in_limits(model, q)
            STEP_COUNT["poe"] += 1


@settings(max_examples=30 * SCALE, deadline=None, derandomize=True)
@given(seed=st.integers(0, 2**32 - 1), n_bodies=st.integers(1, 5))
def test_static_solves_finite_in_limits_with_reason(seed, n_bodies):
    """Static solves toward random (often unreachable) targets: in limits, a message if not."""
    rng = np.random.default_rng(seed)
    model = random_model(rng, n_bodies)
    targets = random_targets(model, rng, 0.6 * n_bodies + 0.3, far=bool(rng.random() < 0.5))
    for name in ("qp", "poe-lm"):
        res = make_solver(name, model).solve(targets, random_start(model, rng), max_iter=60)
        assert_finite_in_limits(model, res.q)
        assert all(math.isfinite(e.position) and math.isfinite(e.rotation)
                   for e in res.errors.values())  # fmt: skip
        if not res.converged:  # the reason: QP "not converged: ...", POE "stalled ..." etc.
            assert res.message and "converged in" not in res.message, res.message


def test_step_case_counts() -> None:
    """The suite ran at least 10,000 QP step cases (run after the property tests above)."""
    if STEP_COUNT["qp"] == 0:
        pytest.skip("run together with test_qp_steps_stay_finite_and_in_limits")
    assert STEP_COUNT["qp"] >= 10_000, STEP_COUNT
    assert STEP_COUNT["poe"] >= 1_000, STEP_COUNT


# ---------------------------------------------------------------------- solvers under faults
NARROW = """<mujoco><compiler angle="radian"/><worldbody>
<body name="a"><joint name="j1" type="hinge" axis="0 0 1" range="-1 1"/><geom size="0.1"/>
<body name="b" pos="1 0 0"><joint name="j2" type="hinge" axis="0 0 1" range="0 1e-7"/>
<geom size="0.1"/><site name="tip" pos="1 0 0"/></body></body></worldbody></mujoco>"""


@pytest.mark.parametrize("fast", [True, False])
def test_infeasible_qp_keeps_q(fast: bool) -> None:
    """An empty box — j2's range narrower than twice the 1e-6 margin kept from each limit.
    Every backend and path either reports no solution (then the step returns q unchanged) or
    returns a step that the final clip keeps in limits; a static solve (which restarts on a
    failed tick) ends in limits, not converged, with the reason."""
    statuses = []
    for narrow in ("0 1e-7", "0.2 0.2000015"):
        xml = NARROW.replace('range="0 1e-7"', f'range="{narrow}"')
        model = RobotModel(mujoco.MjModel.from_xml_string(xml), "narrow")
        lo, hi = model.lower_upper()
        q = np.clip(np.array([0.3, 5e-8]), lo, hi)
        target = make_target("tip", [0.0, 2.0, 0.0])
        for backend in ("daqp", "quadprog"):
            solver = QPSolver(model, fast=fast, backend=backend)
            q_next = solver.step(q, [target])
            assert_finite_in_limits(model, q_next)
            statuses.append(solver.last_status)
            if solver.last_status != "ok":
                assert solver.last_status.startswith("no solution"), solver.last_status
                np.testing.assert_array_equal(q_next, q)
            res = solver.solve([target], q, max_iter=50)
            assert_finite_in_limits(model, res.q)
            assert not res.converged and res.message.startswith("not converged: "), res.message
    assert sum(s.startswith("no solution") for s in statuses) >= 2, statuses


@pytest.mark.parametrize("fast", [True, False])
@pytest.mark.parametrize("backend", ["daqp", "quadprog", "osqp", "clarabel"])
def test_crossed_bounds_at_limit(seed_tree, fast: bool, backend: str) -> None:
    """q on a limit (inside the 1e-6 margin) with velocity limits too small to leave the margin
    in one tick: the configuration limit asks Δq ≥ 0.95e-6 rad, the velocity limit allows
    ≤ 1e-11. Every backend reports no solution and q stays unchanged (daqp too, at its primal
    tolerance of 1e-10: at its default, 1e-6, it took the 0.95e-6 violation for feasible)."""
    solver = QPSolver(seed_tree, backend=backend, velocity_limits=1e-9, fast=fast)
    lo, _ = seed_tree.lower_upper()
    q = seed_tree.home_q()
    q[0] = lo[0]
    T = seed_tree.fk(q, ["E1"])["E1"]
    T[:3, 3] += [0.0, 0.5, 0.5]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # osqp / clarabel warn about their exit status
        q_next = solver.step(q, [Target("E1", T, position_only=True)])
    assert_finite_in_limits(seed_tree, q_next)
    assert solver.last_status.startswith("no solution"), solver.last_status
    np.testing.assert_array_equal(q_next, q)


@pytest.mark.parametrize("solver_name", ["qp", "poe", "poe-damped", "poe-lm", "poe-broyden"])
def test_singular_start_stays_finite(planar_2r, solver_name: str) -> None:
    """The 2R arm stretched straight (q = 0, rank-1 Jacobian) toward targets beyond its reach,
    on the boundary and folded behind: finite, in limits, a reason when not converged."""
    solver = make_solver(solver_name, planar_2r)
    frame = planar_2r.default_frames()[0]
    for goal in ([5.0, 0.0, 0.0], [50.0, 0.0, 0.0], [0.0, 5.0, 0.0], [-1.0, 0.0, 0.0]):
        target = make_target(frame, goal)
        res = solver.solve([target], np.zeros(planar_2r.nq), max_iter=200)
        assert_finite_in_limits(planar_2r, res.q)
        assert res.converged or any(r in res.message for r in REASONS)
        q = np.zeros(planar_2r.nq)
        for _ in range(50):
            q = solver.step(q, [target], 0.01)
            assert_finite_in_limits(planar_2r, q)


def test_unreachable_best_effort(seed_tree) -> None:
    """Targets 100 m away: best effort (the frames end nearer than they started), a reason."""
    far = [make_target(f, [100.0, 100.0 * i, 100.0]) for i, f in enumerate(["E1", "E2", "E3"])]
    for name in ("qp", "poe", "poe-lm"):
        solver = make_solver(name, seed_tree)
        res = solver.solve(far, max_iter=300)
        assert not res.converged
        assert any(r in res.message for r in REASONS), res.message
        assert_finite_in_limits(seed_tree, res.q)
        start = solver.solve(far, max_iter=0)
        total = sum(e.position for e in res.errors.values())
        assert total < sum(e.position for e in start.errors.values())


def test_qp_step_at_exact_target_and_far_outside(seed_tree) -> None:
    """Zero error (a log at the identity) and an error of 1e6 m give finite steps."""
    solver = make_solver("qp", seed_tree)
    q = seed_tree.home_q()
    T = seed_tree.fk(q, ["E1"])["E1"]
    q1 = solver.step(q, [Target("E1", T)], 0.01)
    np.testing.assert_allclose(q1, q, atol=1e-9)
    T_far = T.copy()
    T_far[:3, 3] = [1e6, -1e6, 1e6]
    T_far[:3, :3] = np.diag([1.0, -1.0, -1.0])  # a 180° turn: SE(3) log at θ = π
    for _ in range(20):
        q = solver.step(q, [Target("E1", T_far)], 0.01)
        assert_finite_in_limits(seed_tree, q)


def test_floating_base_steps_finite_in_limits() -> None:
    """The humanoid (free joint, 30 hinges) with its centre of mass and five frames pulled
    toward random targets up to ~100 m away: q finite, in limits, base quaternion unit."""
    model = load_model("humanoid")
    solver = QPSolver(model)
    rng = np.random.default_rng(7)
    frames = model.site_names()[:5]
    q = model.home_q()
    free = next(j for j in model.joints if j.type == "free").qpos_adr
    for k in range(400):
        if k % 50 == 0:
            targets = random_targets(model, rng, 1.0, far=k % 100 == 50)
            targets = [t for t in targets if t.frame in frames] or targets[:1]
            targets.append(Target("com", np.eye(4), position_only=True))
        q = solver.step(q, targets)
        assert_finite_in_limits(model, q)
        assert abs(np.linalg.norm(q[free + 3 : free + 7]) - 1.0) < 1e-9


@pytest.mark.parametrize("solver_name", ["qp", "poe", "poe-lm", "poe-broyden"])
@pytest.mark.parametrize("far", [1e150, 1e200, 1e308])
@pytest.mark.parametrize("full_pose", [True, False])
def test_targets_near_float_range_give_finite_answers_without_warnings(
    seed_tree: RobotModel, solver_name: str, far: float, full_pose: bool
) -> None:
    """A finite target so far away that squared errors overflow: finite q in limits over a
    few ticks, a reason, and no RuntimeWarning (the viewer forwards such a gizmo pose)."""
    home = seed_tree.home_q()
    poses = seed_tree.fk(home, ["E2", "E3"])
    wxyz = [1.0, 0.0, 0.0, 0.0] if full_pose else None
    targets = [make_target("E1", [far, -far, far], wxyz)]
    targets += [make_target(f, poses[f][:3, 3]) for f in ("E2", "E3")]
    solver = make_solver(solver_name, seed_tree)
    lo, hi = seed_tree.lower_upper()
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        q = home
        for _ in range(3):
            q = solver.step(q, targets, 0.01)
            assert np.all(np.isfinite(q)) and np.all(q >= lo) and np.all(q <= hi)
        res = solver.solve(targets, max_iter=50)
    assert np.all(np.isfinite(res.q)) and np.all(res.q >= lo) and np.all(res.q <= hi)
    assert not res.converged and res.message
