"""The collision limit's loops (issue 23 item 4; one implementation, compiled or plain Python):
the broad phase's bound stays under ``mj_geomDistance``, a distance kept between ticks never
hides a pair within the detection distance, the rows are the finite differences of the pairs'
distances, the narrow phase called from the compiled loop is MuJoCo's own to the bit, the
compiled and the plain-Python entries of the same kernels agree, and a solver's Δq with the
compiled limit equals the uncompiled one's to 1e-9. On the bundled humanoid, generated robots
with meshes, boxes, capsules and a floor plane, and a Unitree G1 when TREEIK_G1_MJCF names one
(CI has none)."""

from __future__ import annotations

import os
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import mujoco
import numpy as np
import pytest

from treeik.model import RobotModel, load_model
from treeik.solvers import _collision_kernels as ck
from treeik.solvers import collision_jit, make_solver, make_target
from treeik.solvers.collision import (
    CollisionSettings,
    WatchedLimit,
    collision_limit,
    pair_distances,
)
from treeik.solvers.jit import available

needs_numba = pytest.mark.skipif(not available(), reason="Numba unavailable")
#: The limit's loops uncompiled (plain Python) and compiled (when Numba runs here).
JIT_MODES = [False, pytest.param(True, marks=needs_numba)]


from real_robots import G1  # noqa: E402  (a Unitree G1 when TREEIK_G1_MJCF names one)

DET = 0.05


def _robots(tmp_path: Path) -> Iterator[tuple[RobotModel, CollisionSettings]]:
    from test_automap import generate
    from test_collision_robots import _fixed_torso_robot

    yield load_model("humanoid"), CollisionSettings(detection_distance=DET)
    robot, _ = _fixed_torso_robot(3)
    floor = robot.mj.geom(int(np.flatnonzero(robot.mj.geom_type == 0)[0])).name
    yield robot, CollisionSettings(detection_distance=DET, environment=[floor])
    for seed in (1, 7):
        xml = generate(seed, free=True).xml.replace(
            '<geom contype="0" conaffinity="0"/>', '<geom contype="1" conaffinity="1"/>'
        )
        path = tmp_path / f"gen{seed}.xml"
        path.write_text(xml, encoding="utf-8")
        yield load_model(str(path)), CollisionSettings(detection_distance=DET)
    if G1 is not None:
        yield load_model(str(G1)), CollisionSettings(detection_distance=DET)


def _random_q(robot: RobotModel, rng: np.random.Generator) -> np.ndarray:
    """A configuration inside the joint ranges; a free base turned and moved at random."""
    mj, q = robot.mj, robot.home_q().copy()
    for j in range(mj.njnt):
        adr = mj.jnt_qposadr[j]
        if mj.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE:
            q[adr : adr + 3] += rng.normal(0.0, 0.3, 3)
            quat = rng.normal(size=4)
            q[adr + 3 : adr + 7] = quat / np.linalg.norm(quat)
        elif mj.jnt_type[j] == mujoco.mjtJoint.mjJNT_HINGE and mj.jnt_limited[j]:
            q[adr] = rng.uniform(*mj.jnt_range[j])
    return q


def _walk(robot: RobotModel, rng: np.random.Generator, n: int) -> Iterator[mujoco.MjData]:
    """``n`` configurations: random ones, each followed by small steps from it (a control
    loop's, where kept distances are reused), kinematics and CoM quantities computed."""
    mj = robot.mj
    data = mujoco.MjData(mj)
    lo, hi = robot.lower_upper()
    q = _random_q(robot, rng)
    for i in range(n):
        if i % 10 == 0:
            q = _random_q(robot, rng)
        else:
            step = rng.normal(0.0, 0.005, mj.nv)  # [rad]: a 120 Hz tick's
            mujoco.mj_integratePos(mj, q, step, 1.0)
            q = np.clip(q, lo, hi)
        data.qpos[:] = q
        mujoco.mj_kinematics(mj, data)
        mujoco.mj_comPos(mj, data)
        yield data


def _true_distances(limit, data: mujoco.MjData) -> np.ndarray:  # type: ignore[no-untyped-def]
    ft = np.zeros(6)
    return np.array(
        [mujoco.mj_geomDistance(limit.model, data, a, b, 10.0, ft) for a, b in limit.geom_id_pairs]
    )


def _sphere_bounds(limit, data: mujoco.MjData) -> np.ndarray:  # type: ignore[no-untyped-def]
    """The bounding spheres' bound alone, ``|x_2 − x_1| − r_1 − r_2``, per pair."""
    g1, g2 = limit._broad.pair_g1, limit._broad.pair_g2
    gap = np.linalg.norm(data.geom_xpos[g2] - data.geom_xpos[g1], axis=1)
    return gap - limit.model.geom_rbound[g1] - limit.model.geom_rbound[g2]


def test_broad_phase_bounds_the_distance_pair_by_pair(tmp_path: Path) -> None:
    """The broad phase's bound (the plain-Python kernel, and the compiled one where Numba runs:
    the same to 1e-12) is at most the pair's ``mj_geomDistance`` on random configurations, at
    least the bounding spheres' bound, and tighter than it on a share of the pairs."""
    fns = collision_jit.kernels(True) if available() else None
    rng = np.random.default_rng(0)
    checked = tighter = 0
    for robot, settings in _robots(tmp_path):
        limit, _ = collision_limit(robot, settings, robot.home_q())
        broad = limit._broad
        kinds = set(broad.kind.tolist())
        bounded = broad.kind == ck.BOUNDED
        for data in _walk(robot, rng, 30):
            true = _true_distances(limit, data)
            spheres = _sphere_bounds(limit, data)
            for within in (DET, 0.3, np.inf):
                got = broad.lower_bounds(data, within)
                assert (got <= true + 1e-9).all(), robot.name  # a lower bound
                assert (got[bounded] >= spheres[bounded] - 1e-12).all(), robot.name
                if fns is not None:
                    compiled = broad.lower_bounds(data, within, fns[0])
                    assert np.array_equal(np.isinf(got), np.isinf(compiled)), robot.name
                    finite = np.isfinite(got)
                    diff = np.abs(compiled[finite] - got[finite]).max(initial=0.0)
                    assert diff <= 1e-12, robot.name
            tighter += int((got[bounded] > spheres[bounded] + 1e-3).sum())
            checked += got.size
        if robot.name.startswith("fixed"):
            assert 0 in kinds and kinds & {1, 2}  # bounded pairs and the floor plane's
    assert checked > 5_000
    assert tighter > 0.2 * checked  # the boxes do work: ≥ 1 mm above the spheres


@pytest.mark.parametrize("jit", JIT_MODES, ids=["python", "compiled"])
def test_a_kept_distance_never_hides_a_pair_within_the_detection_distance(
    tmp_path: Path, jit: bool
) -> None:
    """Sampled configurations, each a random one then small steps (kept distances reused):
    every pair within the detection distance is measured, at its true distance, and the limit
    measures fewer pairs than the broad phase alone keeps (the reuse is not idle), compiled
    or as plain Python."""
    if jit:
        collision_jit.kernels(True)
    rng = np.random.default_rng(1)
    measured = broad_only = 0
    for robot, settings in _robots(tmp_path):
        limit, _ = collision_limit(robot, settings, robot.home_q())
        limit.jit = jit
        for data in _walk(robot, rng, 150):
            todo = limit.survivors(data)
            m = limit.measure(data)  # measures ``todo`` again, and keeps the distances
            true = _true_distances(limit, data)
            within = np.flatnonzero(true < DET - 1e-12)
            assert set(within.tolist()) <= set(todo.tolist()), robot.name
            assert sorted(m.idx.tolist()) == within.tolist(), robot.name
            np.testing.assert_allclose(m.dist, true[m.idx], atol=1e-9)
            measured += todo.size
            bounds = limit._broad.lower_bounds(data, within=DET)
            broad_only += int((bounds <= DET).sum())
            assert todo.size <= int((bounds <= DET).sum())
    assert measured < 0.9 * broad_only


def _fd_gradient(robot: RobotModel, q: np.ndarray, a: int, b: int, eps: float) -> np.ndarray:
    """Central differences of the pair's ``mj_geomDistance`` along each DoF [m/rad or 1]."""
    mj = robot.mj
    data = mujoco.MjData(mj)
    ft, grad = np.zeros(6), np.zeros(mj.nv)
    for d in range(mj.nv):
        for step in (eps, -eps):
            qd = q.copy()
            mujoco.mj_integratePos(mj, qd, step * np.eye(mj.nv)[d], 1.0)
            data.qpos[:] = qd
            mujoco.mj_kinematics(mj, data)
            grad[d] += np.sign(step) * mujoco.mj_geomDistance(mj, data, a, b, 10.0, ft)
    return grad / (2.0 * eps)


@pytest.mark.parametrize("jit", JIT_MODES, ids=["python", "compiled"])
def test_rows_are_the_finite_differences_of_the_pair_distances(tmp_path: Path, jit: bool) -> None:
    """Each row ``G Δq ≤ h`` of a pair within the detection distance is minus the gradient of
    its ``mj_geomDistance`` (central differences over every DoF; the pairs whose distance is
    smooth there: not touching), and ``h = max(d − minimum, 0) · gain / dt + relaxation`` of
    the pair's true distance d, compiled or as plain Python."""
    if jit:
        collision_jit.kernels(True)
    rng = np.random.default_rng(2)
    errors: list[float] = []
    dt = 0.01
    for robot, settings in _robots(tmp_path):
        limit, _ = collision_limit(robot, settings, robot.home_q())
        limit.jit = jit
        cfg = _Configuration(robot)
        for data in _walk(robot, rng, 20):
            cfg.set(data.qpos)
            c = limit.compute_qp_inequalities(cfg, dt)
            if c.G is None:
                continue
            m, true = limit.last, _true_distances(limit, cfg.data)
            gap = np.maximum(true[m.idx] - limit.pair_minimum[m.idx], 0.0)
            h = gap * limit.gain / dt + limit.bound_relaxation
            np.testing.assert_allclose(c.h, h, rtol=0, atol=1e-9)
            for i, k in enumerate(m.idx.tolist()):
                if abs(m.dist[i]) < 1e-4:
                    continue  # touching: no unique normal
                a, b = limit.geom_id_pairs[k]
                grad = _fd_gradient(robot, cfg.data.qpos.copy(), a, b, 1e-6)
                errors.append(float(np.abs(c.G[i] + grad).max() / max(1.0, np.abs(grad).max())))
    errors_ = np.array(errors)
    assert errors_.size > 100
    # Smooth almost everywhere: a feature switch within ±1e-6 rad spoils a few differences.
    median, q95 = np.median(errors_), np.quantile(errors_, 0.95)
    assert median < 1e-8 and q95 < 1e-5 and errors_.max() < 1e-2, (median, q95, errors_.max())


@needs_numba
def test_compiled_and_plain_python_loops_agree_and_the_narrow_phase_is_mujocos(
    tmp_path: Path,
) -> None:
    """The compiled loop's ``mj_geomDistance`` is MuJoCo's, bit for bit (the limit's and
    :func:`pair_distances`'s); the compiled and the plain-Python entries of the same kernels
    measure the same pairs (bit for bit) and give the same rows (1e-12)."""
    collision_jit.kernels(True)
    rng = np.random.default_rng(2)
    rows = 0
    for robot, settings in _robots(tmp_path):
        compiled, _ = collision_limit(robot, settings, robot.home_q())
        python, _ = collision_limit(robot, settings, robot.home_q())
        compiled.jit, python.jit = True, False
        cfg_c, cfg_p = _Configuration(robot), _Configuration(robot)
        for data in _walk(robot, rng, 40):
            # The metrics' distances of every pair, through the compiled loop: MuJoCo's own.
            every = pair_distances(robot, data, compiled.geom_id_pairs)
            assert np.array_equal(every, _true_distances(compiled, data)), robot.name
            mc, mp = compiled.measure(data), python.measure(data)
            assert np.array_equal(mc.idx, mp.idx), robot.name
            assert np.array_equal(mc.dist, mp.dist) and np.array_equal(mc.fromto, mp.fromto)
            cfg_c.set(data.qpos)
            cfg_p.set(data.qpos)
            gc = compiled.compute_qp_inequalities(cfg_c, 0.01)
            gp = python.compute_qp_inequalities(cfg_p, 0.01)
            if gp.G is None:
                assert gc.G is None
                continue
            np.testing.assert_allclose(gc.G, gp.G, rtol=0, atol=1e-12)
            np.testing.assert_allclose(gc.h, gp.h, rtol=0, atol=1e-12)
            rows += gp.G.shape[0]
    assert rows > 100


class _Configuration:
    """What the limit reads of a ``mink.Configuration``: its data at a configuration."""

    def __init__(self, robot: RobotModel):
        self.model = robot.mj
        self.data = mujoco.MjData(robot.mj)

    def set(self, q: np.ndarray) -> None:
        self.data.qpos[:] = q
        mujoco.mj_kinematics(self.model, self.data)
        mujoco.mj_comPos(self.model, self.data)


@needs_numba
def test_solver_step_with_collision_equals_the_uncompiled_limit() -> None:
    """Δq of ``QPSolver.step`` with collision on, the limit compiled (loops, the narrow phase
    from the loop) against the same solver with the limit's loops as plain Python, each tick
    from the same configuration, on the humanoid with a hand driven into the torso: equal to
    1e-9."""
    model = load_model("humanoid")
    settings = {"pairs": "self", "minimum_distance": 0.02, "detection_distance": 0.08}
    on = make_solver("qp", model, collision=settings, jit=True)
    off = make_solver("qp", model, collision=settings, jit=True)
    limit_on, limit_off = (
        next(lim for lim in s.user_limits if isinstance(lim, WatchedLimit)) for s in (on, off)
    )
    limit_off.jit = False
    rng = np.random.default_rng(3)
    hand = make_target("right_hand", [0.12, 0.0, 1.15])
    targets = [hand, make_target("left_foot", [0.06, 0.085, 0.0])]
    worst, watched = 0.0, 0
    for _ in range(6):
        q = model.home_q()
        mujoco.mj_integratePos(model.mj, q, rng.normal(0.0, 0.1, model.mj.nv), 1.0)
        for _ in range(30):
            q_next = on.step(q, targets, 0.02)
            worst = max(worst, float(np.abs(off.step(q, targets, 0.02) - q_next).max()))
            watched += int(limit_on.last.idx.size)
            q = q_next
    assert worst <= 1e-9
    assert watched > 50  # pairs within the detection distance took part
    assert limit_off.last is not None and on.guarded_ticks == off.guarded_ticks


def test_a_one_off_solve_with_collision_loads_no_numba() -> None:
    """Auto mode: the limit follows the QP's assembly, which runs as Python in a short process,
    so a one-off solve with collision on never imports Numba (0.2-0.3 s of load) for it."""
    code = (
        "import sys\n"
        "from treeik.model import load_model\n"
        "from treeik.solvers import make_solver, make_target\n"
        "m = load_model('humanoid')\n"
        "qp = make_solver('qp', m, collision='self')\n"
        "q = qp.step(m.home_q(), [make_target('right_hand', [0.12, 0.0, 1.15])], 0.02)\n"
        "print(len(qp.collision_pairs.pairs), 'numba' in sys.modules)\n"
    )
    env = {k: v for k, v in os.environ.items() if k not in ("TREEIK_NO_JIT", "TREEIK_NO_AOT")}
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=300
    )
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["99", "False"], out.stdout
