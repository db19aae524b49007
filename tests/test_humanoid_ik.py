"""Multi-task IK on the humanoid: scenarios with numbers, CoM over the support polygon, feet
planted, joint limits, the ``com`` target's API, POE on the arms, and a foreign humanoid MJCF."""

from __future__ import annotations

import json
import math
from pathlib import Path

import mujoco
import numpy as np
import pytest

from com_margins import support_margins  # scripts/com_margins.py prints the same margins
from mink_oracle import mink_dq
from treeik.cli import main
from treeik.errors import ModelError, ScenarioError, SolverError, TargetError
from treeik.model import RobotModel, com_body, com_position, load_model, rotation_to_wxyz
from treeik.poe.core import log3
from treeik.runner import RunResult, run, targets_at
from treeik.scenario import load_scenario
from treeik.solvers.base import Target, make_target
from treeik.solvers.base import pose_errors as target_errors
from treeik.solvers.newton import PoeSolver
from treeik.solvers.qp import QPSolver
from treeik.solvers.registry import make_solver

REPO = Path(__file__).resolve().parents[1]
SCENARIOS = REPO / "scenarios"
FOREIGN = REPO / "tests" / "models" / "foreign_humanoid.xml"
FEET = ("left_foot", "right_foot")


@pytest.fixture(scope="module")
def humanoid() -> RobotModel:
    return load_model("humanoid")


@pytest.fixture(scope="module")
def results() -> dict[str, RunResult]:
    """Each humanoid scenario, run once in full."""
    names = ("squat_circles", "reach", "walk")
    return {n: run(load_scenario(SCENARIOS / f"humanoid_{n}.toml")) for n in names}


# ---------------------------------------------------------------------- scenarios
@pytest.mark.parametrize("name", ["squat_circles", "reach", "walk"])
def test_scenario_meets_its_tolerance_within_limits(results, name: str) -> None:
    r = results[name]
    assert r.passed, r.failures()
    lo, hi = r.scenario.model.lower_upper()
    assert np.all(r.q >= lo) and np.all(r.q <= hi)
    assert np.allclose(np.linalg.norm(r.q[:, 3:7], axis=1), 1.0, atol=1e-9)
    assert r.min_limit_margin >= 0.0


@pytest.mark.parametrize("name", ["squat_circles", "reach"])
def test_feet_stay_within_1_mm_of_their_planted_poses(results, name: str) -> None:
    r = results[name]
    for foot in FEET:
        drift = np.linalg.norm(r.p_actual[foot] - r.p_actual[foot][0], axis=1)
        assert drift.max() <= 1e-3, (foot, drift.max())
        turn = [np.linalg.norm(log3(_rot(w0).T @ _rot(w))) for w0, w in _pairs(r, foot)]
        assert max(turn) <= 1e-3
    hands = [f for f in r.frames if f.endswith("_hand")]
    assert hands and all(r.frame_metrics[h].max_position <= 1e-3 for h in hands)


def test_squat_goes_down_0_12_m_and_hands_move_while_the_feet_hold(results) -> None:
    r = results["squat_circles"]
    z = r.p_actual["pelvis"][:, 2]
    assert z[0] - z.min() == pytest.approx(0.12, abs=1e-4)
    for h in ("left_hand", "right_hand"):  # a full 0.1 m circle: 0.2 m across
        span = np.ptp(r.p_actual[h], axis=0)
        assert span[1] == pytest.approx(0.2, abs=1e-3) and span[2] == pytest.approx(0.2, abs=1e-3)
        assert r.frame_metrics[h].max_position <= 1e-4
    assert max(r.frame_metrics[f].max_position for f in FEET) <= 1e-5


def test_walk_feet_planted_while_in_stance_and_steps_land(results) -> None:
    r = results["walk"]
    t = r.t
    stances = {"left_foot": [(0.0, 1.5), (3.5, 10.0)], "right_foot": [(0.0, 5.0), (7.0, 10.0)]}
    for foot, spans in stances.items():
        for a, b in spans:  # where it stood, then where it landed: within 1 mm all along
            p = r.p_actual[foot][(t >= a) & (t <= b)]
            assert np.linalg.norm(p - p[0], axis=1).max() <= 1e-3, (foot, a)
    step = r.p_actual["left_foot"][-1] - r.p_actual["left_foot"][0]
    assert step == pytest.approx([0.15, 0.0, 0.0], abs=1e-4)
    step = r.p_actual["right_foot"][-1] - r.p_actual["right_foot"][0]
    assert step == pytest.approx([0.3, 0.0, 0.0], abs=1e-4)
    assert r.p_actual["left_foot"][:, 2].max() == pytest.approx(0.05, abs=1e-4)


@pytest.mark.parametrize(
    ("name", "floor"),
    # Smallest CoM distance inside the support polygon over the run [m], measured, with room:
    # squat 0.057 (at the bottom, over the heels), reach 0.074 (the CoM is held), walk 0.035
    # (single stance on the left foot, near its heel edge).
    [("squat_circles", 0.045), ("reach", 0.06), ("walk", 0.025)],
)
def test_com_stays_inside_the_support_polygon(results, humanoid, name: str, floor: float) -> None:
    r = results[name]
    margins, contacts = support_margins(humanoid, r.q, FEET)
    assert contacts.min() >= 1  # never airborne
    assert margins.min() >= floor, margins.min()
    if name == "walk":
        assert contacts.min() == 1 and contacts.max() == 2  # single and double stance


def _rot(wxyz: np.ndarray) -> np.ndarray:
    R = np.zeros(9)
    mujoco.mju_quat2Mat(R, wxyz)
    return R.reshape(3, 3)


def _pairs(r: RunResult, frame: str):
    w = r.wxyz_actual[frame]
    return [(w[0], wk) for wk in w]


# ---------------------------------------------------------------------- API
def _standing_targets(model: RobotModel, q: np.ndarray) -> list[Target]:
    T = model.fk(q, ["left_foot", "right_foot", "pelvis"])
    feet = [
        make_target(f, T[f][:3, 3], rotation_to_wxyz(T[f][:3, :3]), position_cost=10.0)
        for f in FEET
    ]
    pelvis = Target("pelvis", T["pelvis"], position_cost=0.0)  # orientation only
    return [*feet, pelvis]


def test_static_solve_with_com_feet_hands_and_orientation_only_pelvis(humanoid) -> None:
    q0 = humanoid.home_q()
    data = mujoco.MjData(humanoid.mj)
    data.qpos[:] = q0
    mujoco.mj_kinematics(humanoid.mj, data)
    com0 = com_position(humanoid, data)
    T0 = humanoid.fk(q0, ["pelvis", "left_hand", "right_hand"])
    targets = [
        *_standing_targets(humanoid, q0),
        make_target("com", com0 + np.array([0.03, -0.04, -0.05])),
        make_target("left_hand", T0["left_hand"][:3, 3] + np.array([0.3, 0.0, 0.35])),
        make_target("right_hand", T0["right_hand"][:3, 3] + np.array([0.25, -0.1, 0.2])),
    ]
    res = QPSolver(humanoid).solve(targets, q0)
    assert res.converged, res.message
    assert max(e.position for e in res.errors.values()) <= 1e-6
    assert max(e.rotation for e in res.errors.values()) <= 1e-6
    data.qpos[:] = res.q
    mujoco.mj_kinematics(humanoid.mj, data)
    assert np.linalg.norm(com_position(humanoid, data) - targets[3].position) <= 1e-6
    # The pelvis kept its orientation but moved: its position was free.
    T = humanoid.fk(res.q, ["pelvis"])["pelvis"]
    assert np.linalg.norm(log3(T[:3, :3].T @ T0["pelvis"][:3, :3])) <= 1e-6
    assert np.linalg.norm(T[:3, 3] - T0["pelvis"][:3, 3]) > 0.02
    assert res.errors["pelvis"].position == 0.0  # not a goal, reported as 0
    lo, hi = humanoid.lower_upper()
    assert np.all(res.q >= lo) and np.all(res.q <= hi)


def test_free_joint_velocity_limit_bounds_the_base_on_the_humanoid(humanoid) -> None:
    solver = QPSolver(humanoid, free_linear_velocity=0.5, free_angular_velocity=1.0)
    q = humanoid.home_q()
    far = [make_target("com", [3.0, 0.0, 0.9]), make_target("pelvis", [3.0, 0.0, 0.9])]
    dt = 0.01
    for _ in range(10):
        q_next = solver.step(q, far, dt)
        v = _rot(q[3:7]).T @ (q_next[:3] - q[:3])  # base frame
        assert np.all(np.abs(v) <= 0.5 * dt + 1e-9)
        q = q_next


def test_com_target_errors_are_clear(humanoid) -> None:
    solver = QPSolver(humanoid)
    q = humanoid.home_q()
    with pytest.raises(TargetError, match="position-only"):
        solver.solve([make_target("com", [0, 0, 0.9], [1, 0, 0, 0])], q)
    with pytest.raises(TargetError, match="two targets"):
        solver.solve([make_target("com", [0, 0, 0.9]), make_target("com", [0, 0, 0.8])], q)
    # The POE model has no centre-of-mass frame: it rejects the name.
    with pytest.raises((SolverError, KeyError), match="com"):
        PoeSolver(humanoid).solve([make_target("com", [0, 0, 0.9])], q)


def test_com_needs_the_root_body_first_in_worldbody(humanoid) -> None:
    xml = FOREIGN.read_text()
    # A static body before the robot: body 1 is then not the robot's root.
    xml = xml.replace(
        '<body name="chest"',
        '<body name="table" pos="1 0 0.4"><geom type="box" size="0.3 0.3 0.02"/></body>\n'
        '    <body name="chest"',
        1,
    )
    spec = mujoco.MjSpec.from_string(xml)
    bad = RobotModel(spec.compile(), name="robot_second")
    with pytest.raises(ModelError, match=r"root body first in worldbody.*'chest'"):
        com_body(bad)
    q = bad.keyframe("stand")
    with pytest.raises(TargetError, match="subtree_com"):
        QPSolver(bad).solve([make_target("com", [0, 0, 0.8])], q)
    assert com_body(humanoid) == 1  # ours is fine
    # Frame targets still work on such a model.
    T = bad.fk(q, ["l_foot"])["l_foot"]
    assert QPSolver(bad).solve([make_target("l_foot", T[:3, 3] + 0.01)], q).converged


def test_fast_path_equals_mink_with_com_and_zero_position_cost(humanoid) -> None:
    fast, stock = QPSolver(humanoid), QPSolver(humanoid, fast=False)
    rng = np.random.default_rng(5)
    lo, hi = humanoid.lower_upper()
    worst = 0.0
    for _ in range(6):
        q = humanoid.home_q()
        q[:3] += rng.uniform(-0.2, 0.2, 3)
        limited = np.isfinite(lo)
        q[limited] = np.clip(q + rng.uniform(-0.3, 0.3, q.size), lo, hi)[limited]
        targets = _standing_targets(humanoid, humanoid.home_q())
        targets.append(make_target("com", [0.05, 0.02, 0.85], position_cost=3.0))
        targets.append(make_target("left_hand", [0.4, 0.2, 1.1]))
        # Independent reference: mink's own tasks (tests/mink_oracle.py).
        for dt in (0.01, 1.0):
            ref = mink_dq(humanoid, q, targets, dt)
            for s in (fast, stock):
                worst = max(worst, float(np.abs(s.delta_q(q, targets, dt) - ref).max()))
    assert worst <= 1e-9, worst


def test_stall_below_the_qp_resolution_does_not_restart() -> None:
    """The squat's first sample at 1e-10: a 1.4e-10 rad foot rotation that mink reads as 0.

    The solve stops there instead of restarting from a random posture (which once "converged"
    with waist_roll on its limit). The fast path, which places and holds the floating base at
    the pelvis target first (treeik.solvers.search), now converges there (1.2e-13)."""
    sc = load_scenario(SCENARIOS / "humanoid_squat_circles.toml")
    targets = targets_at(sc, sc.trajectories(), 0.0, False)
    for fast in (False, True):
        settings = {**dict(sc.solver.settings), "fast": fast}
        res = make_solver("qp", sc.model, **settings).solve(
            targets, sc.q_start, tol_pos=1e-10, tol_rot=1e-10, max_iter=500
        )
        assert res.restarts == 0 and "restart" not in res.message, res.message
        assert "numerical resolution" in res.message if not fast else res.converged
        assert max(max(e.position, e.rotation) for e in res.errors.values()) <= 1e-8
        assert sc.model.limit_margin(res.q) > 0.03  # the waist stays near its posture


def test_posture_settings(humanoid) -> None:
    stiff = QPSolver(humanoid, posture_joint_costs={"waist_pitch": 1.0, "waist_roll": 1.0})
    loose = QPSolver(humanoid)
    q0 = humanoid.home_q()
    T = humanoid.fk(q0, ["left_hand"])["left_hand"]
    targets = [*_standing_targets(humanoid, q0), make_target("left_hand", T[:3, 3] + 0.4)]
    waist = [humanoid.joint(n).qpos_adr for n in ("waist_pitch", "waist_roll")]
    q_stiff, q_loose = q0.copy(), q0.copy()
    for _ in range(300):
        q_stiff = stiff.step(q_stiff, targets, 0.01)
        q_loose = loose.step(q_loose, targets, 0.01)
    assert np.abs(q_stiff[waist]).max() < 0.5 * np.abs(q_loose[waist]).max()
    assert target_errors(humanoid, q_stiff, targets)["left_hand"].position <= 1e-4
    crouch = humanoid.home_q()
    crouch[humanoid.joint("left_knee").qpos_adr] = 1.0
    assert np.array_equal(QPSolver(humanoid, posture=crouch).posture_task.target_q, crouch)
    for bad in ({"posture": "nosuch"}, {"posture": [0.0]}, {"posture_joint_costs": {"root": 1}}):
        with pytest.raises(SolverError):
            QPSolver(humanoid, **bad)


# ---------------------------------------------------------------------- scenarios with com
def test_scenario_com_rules(tmp_path: Path) -> None:
    base = (SCENARIOS / "humanoid_walk.toml").read_text()
    sc = load_scenario(SCENARIOS / "humanoid_walk.toml")
    assert sc.has_com and sc.solver.initial_solver == "same"
    with pytest.raises(ScenarioError, match="only the qp solver"):
        sc.with_overrides(solver="poe")
    with pytest.raises(ScenarioError, match="cannot track the centre of mass"):
        run(sc, solver=PoeSolver(sc.model))
    cases = {
        'name = "qp"': ('name = "poe-lm"', "solver.name: solver 'poe-lm' cannot track"),
        "[frames.com]\n": ("[frames.com]\nposition_only = false\n", "a point: position only"),
        "  { t = 1.5, position = [0.03, -0.08, -0.04] },": (
            "  { t = 1.5, position = [0.03, -0.08, -0.04], orientation = [1, 0, 0, 0] },",
            "waypoints\\[1\\].orientation: the centre of mass has no orientation",
        ),
    }
    for old, (new, message) in cases.items():
        assert old in base
        path = tmp_path / "bad.toml"
        path.write_text(base.replace(old, new, 1))
        with pytest.raises(ScenarioError, match=message):
            load_scenario(path)


# ---------------------------------------------------------------------- POE baseline
def test_poe_on_the_arms_with_the_pelvis_held_at_a_moved_base(humanoid) -> None:
    """With hold_base, PoeSolver rebuilds its POE model at q0's free-joint pose and keeps it."""
    solver = PoeSolver(humanoid, "lm", hold_base=True)
    rng = np.random.default_rng(3)
    arms = [j for j in humanoid.joints if any(k in j.name for k in ("shoulder", "elbow", "wrist"))]
    for k in range(6):
        q0 = humanoid.home_q()
        q0[:3] += rng.uniform(-0.5, 0.5, 3)
        yaw = rng.uniform(-math.pi, math.pi)
        q0[3:7] = [math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)]
        goal = q0.copy()
        for j in arms:
            a, b = j.range
            goal[j.qpos_adr] = np.clip(q0[j.qpos_adr] + rng.uniform(-0.4, 0.4), a, b)
        T = humanoid.fk(goal, ["left_hand", "right_hand"])
        targets = [make_target(f, T[f][:3, 3], rotation_to_wxyz(T[f][:3, :3])) for f in T]
        res = solver.solve(targets, q0)
        assert res.converged, (k, res.message)
        assert np.array_equal(res.q[:7], q0[:7])  # the base held where q0 put it
        assert np.allclose(solver.tree.q_ref[:7], q0[:7])
        errors = target_errors(humanoid, res.q, targets)
        assert max(e.position for e in errors.values()) <= 1e-6


@pytest.mark.parametrize("method", ["newton", "lm"])
def test_poe_moves_the_free_base_to_reach_full_poses_from_home(humanoid, method) -> None:
    """Pelvis, feet and hands at FK of random in-limit joint angles (the base at qpos0, not at
    home's pose): reachable only by moving the floating base, which the POE model now does."""
    frames = ["pelvis", "left_foot", "right_foot", "left_hand", "right_hand"]
    solver = PoeSolver(humanoid, method)
    rng = np.random.default_rng(17)
    home = humanoid.home_q()
    assert np.max(np.abs(home[:3] - humanoid.qpos0[:3])) > 5e-3  # the base must move
    lo, hi = humanoid.lower_upper()
    for _ in range(8):
        goal = humanoid.qpos0
        for j in humanoid.joints[1:]:
            goal[j.qpos_adr] = rng.uniform(*j.range)
        T = humanoid.fk(goal, frames)
        targets = [make_target(f, T[f][:3, 3], rotation_to_wxyz(T[f][:3, :3])) for f in frames]
        res = solver.solve(targets, home)
        errors = target_errors(humanoid, res.q, targets)  # MuJoCo FK of the returned q
        assert max(e.position for e in errors.values()) <= 1e-6, res.message
        assert max(e.rotation for e in errors.values()) <= 1e-6, res.message
        assert np.all(res.q[7:] >= lo[7:]) and np.all(res.q[7:] <= hi[7:])
        assert abs(np.linalg.norm(res.q[3:7]) - 1.0) < 1e-12


def _random_full_poses(humanoid, rng, frames, turn: float = 0.0) -> list:
    """Full-pose targets at FK of random in-limit joint angles, the base at qpos0 moved by
    up to 0.3 m and turned by ``turn`` rad about z."""
    goal = humanoid.qpos0
    for j in humanoid.joints[1:]:
        goal[j.qpos_adr] = rng.uniform(*j.range)
    goal[:3] += rng.uniform(-0.3, 0.3, 3)
    goal[3:7] = [math.cos(turn / 2), 0.0, 0.0, math.sin(turn / 2)]
    T = humanoid.fk(goal, frames)
    return [make_target(f, T[f][:3, 3], rotation_to_wxyz(T[f][:3, :3])) for f in frames]


@pytest.mark.parametrize("method", ["newton", "lm", "broyden"])
def test_poe_puts_the_base_at_its_pelvis_target_and_holds_it_there(humanoid, method) -> None:
    """A full-pose pelvis target fixes the floating base: the solve starts with the base at
    that pose and holds it while the limbs descend. Solved there, the pelvis error is the
    rounding of the placement (<= 1e-12), not a descent's residual (up to the 1e-6 tolerance),
    also for a base turned by 2 rad (the POE model is rebuilt near it)."""
    frames = ["pelvis", "left_foot", "right_foot", "left_hand", "right_hand"]
    solver = PoeSolver(humanoid, method)
    rng = np.random.default_rng(23)
    for k in range(6):
        targets = _random_full_poses(humanoid, rng, frames, turn=2.0 if k % 2 else 0.3)
        res = solver.solve(targets, humanoid.home_q())
        assert res.converged, (k, res.message)
        errors = target_errors(humanoid, res.q, targets)  # MuJoCo FK of the returned q
        assert errors["pelvis"].position <= 1e-12 and errors["pelvis"].rotation <= 1e-12, k
        assert max(e.position for e in errors.values()) <= 1e-6
        assert max(e.rotation for e in errors.values()) <= 1e-6


def test_results_count_their_restarts(humanoid) -> None:
    """``IKResult.restarts``: 0 when the first descent solves, the number made otherwise (the
    QP's and POE's alike), as the message says."""
    q0 = humanoid.home_q()
    poses = humanoid.fk(q0, ["pelvis", "left_hand"])
    P, T = poses["pelvis"], poses["left_hand"]
    pelvis = make_target("pelvis", P[:3, 3], rotation_to_wxyz(P[:3, :3]))  # the base held
    near = make_target("left_hand", T[:3, 3] + [0.02, 0.0, 0.0], rotation_to_wxyz(T[:3, :3]))
    far = make_target("left_hand", T[:3, 3] + [3.0, 0.0, 0.0], rotation_to_wxyz(T[:3, :3]))
    for solver in (QPSolver(humanoid, restarts=2), PoeSolver(humanoid, "lm", restarts=2)):
        assert solver.solve([pelvis, near], q0).restarts == 0
        res = solver.solve([pelvis, far], q0, max_iter=300)
        assert not res.converged and res.restarts == 2, res.message
        assert "2 restart" in res.message


def test_poe_restarts_leave_the_joints_no_target_depends_on_alone(humanoid) -> None:
    """The pelvis held at home and an out-of-reach left-hand target: every restart redraws
    joints, but only those on the hand's chain; the legs and the right arm stay exactly at q0."""
    solver = PoeSolver(humanoid, "lm", restarts=12)
    q0 = humanoid.home_q()
    T = humanoid.fk(q0, ["pelvis", "left_hand"])
    pelvis = make_target("pelvis", T["pelvis"][:3, 3], rotation_to_wxyz(T["pelvis"][:3, :3]))
    hand = T["left_hand"]
    target = make_target("left_hand", hand[:3, 3] + [3.0, 0.0, 0.0], rotation_to_wxyz(hand[:3, :3]))
    res = solver.solve([pelvis, target], q0)
    assert not res.converged and "12 restarts" in res.message and res.restarts == 12
    assert res.to_dict()["restarts"] == 12
    chain = set(solver.tree.chain_names("left_hand"))
    off = [j for j in humanoid.joints if j.type == "hinge" and j.name not in chain]
    assert len(off) >= 12  # legs, right arm
    assert all(res.q[j.qpos_adr] == q0[j.qpos_adr] for j in off)
    moved = [j for j in humanoid.joints if j.type == "hinge" and j.name in chain]
    assert any(res.q[j.qpos_adr] != q0[j.qpos_adr] for j in moved)


# ---------------------------------------------------------------------- a foreign humanoid
FOREIGN_SCENARIO = """
name = "foreign_shift_and_wave"
model = "{model}"
start = "stand"              # the file's keyframe (it has no "home")
duration = 4.0
rate = 100.0

[solver]
name = "qp"
settings = {{ posture = "stand" }}

[tolerance]                  # measured: max 1.2e-5 m (palm), 1.8e-6 rad (chest)
max_position = 1e-4
max_rotation = 1e-4
min_limit_margin = 0.0

[frames.l_foot]              # a body (no sites at the feet)
position_cost = 10.0
orientation_cost = 10.0
trajectory = {{ type = "hold" }}

[frames."body:r_foot"]       # the same, with an explicit kind
position_cost = 10.0
orientation_cost = 10.0
trajectory = {{ type = "hold" }}

[frames.com]
[frames.com.trajectory]
type = "via"
relative = true
waypoints = [
  {{ t = 0.0, position = [0.0, 0.0, 0.0] }},
  {{ t = 2.0, position = [0.0, 0.06, -0.03] }},
  {{ t = 4.0, position = [0.0, 0.0, 0.0] }},
]

[frames.chest]               # orientation only: upright, position free
position_cost = 0.0
trajectory = {{ type = "hold" }}

[frames."geom:r_palm"]       # a geom as the hand frame; the initial solve brings it up front
position_only = true
[frames."geom:r_palm".trajectory]
type = "circle"
center = [0.3, -0.22, 0.95]
radius = 0.08
period = 4.0
normal = [1.0, 0.0, 0.0]
"""


def _exit_code(argv: list[str]) -> int:
    try:
        return main(argv)
    except SystemExit as exc:
        return int(exc.code or 0)


def test_foreign_humanoid_loads_in_radians_with_offset_joints() -> None:
    m = load_model(FOREIGN)
    assert m.joints[0].type == "free" and m.mj.body(1).name == "chest" and com_body(m) == 1
    assert m.joint("l_knee").range == pytest.approx((-150 * math.pi / 180, 0.0))
    assert np.linalg.norm(m.mj.jnt_pos[m.joint("l_hip_y").id]) == pytest.approx(0.18)
    q = m.keyframe("stand")
    T = m.fk(q, ["l_foot", "r_foot"])
    for f in ("l_foot", "r_foot"):
        assert T[f][2, 3] == pytest.approx(0.0, abs=1e-6)
        assert np.allclose(T[f][:3, :3], np.eye(3), atol=1e-6)
    assert m.site_names() == ["imu"]  # hands and feet are bodies and geoms only


def test_foreign_humanoid_treeik_run_with_a_scenario_file(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "foreign.toml"
    path.write_text(FOREIGN_SCENARIO.format(model=FOREIGN.as_posix()))
    out = tmp_path / "out"
    code = _exit_code(["run", str(path), "--out", str(out), "--json", "--no-plots"])
    payload = json.loads(capsys.readouterr().out)
    assert code == 0, payload["failures"]
    frames = payload["frames"]
    assert set(frames) == {"l_foot", "body:r_foot", "com", "chest", "geom:r_palm"}
    assert frames["chest"]["max_position_error_m"] is None  # orientation only: not measured
    assert max(f["max_position_error_m"] or 0.0 for f in frames.values()) <= 1e-4
    assert payload["initial_solve"]["converged"]  # the palm brought to the circle first
    model = load_model(FOREIGN)
    log = np.load(out / "log.npz")
    margins, contacts = support_margins(model, log["q"], ("l_sole", "r_sole"))
    assert contacts.min() == 2 and margins.min() > 0.0


def test_foreign_humanoid_treeik_solve_multi_frame_with_com(
    capsys: pytest.CaptureFixture[str],
) -> None:
    argv = ["solve", str(FOREIGN), "--json", "--target", "com=0.03,0.04,0.78"]
    argv += [
        "--target",
        "l_foot=0.05,0.09,0,1,0,0,0",
        "--target",
        "body:r_foot=0.05,-0.09,0,1,0,0,0",
    ]
    argv += ["--target", "geom:l_palm=0.35,0.2,1.0", "--target", "r_hand=0.3,-0.25,0.9"]
    code = _exit_code(argv)
    payload = json.loads(capsys.readouterr().out)
    assert code == 0 and payload["converged"]
    assert max(e["position"] for e in payload["errors"].values()) <= 1e-6
    assert set(payload["errors"]) == {"com", "l_foot", "body:r_foot", "geom:l_palm", "r_hand"}
