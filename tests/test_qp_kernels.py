"""The QP's one-pass assembly (plain loops, compiled or not), daqp's warm start, and the
imports a command line start pays for."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import mujoco
import numpy as np
import pytest

from treeik.bench.problems import random_q, step_problem, targets_at
from treeik.model import com_position, load_model
from treeik.solvers import _qp_kernels
from treeik.solvers.base import make_target
from treeik.solvers.jit import available as jit_available
from treeik.solvers.qp import QPSolver
from treeik.solvers.qp_backends import QPBackend

HUMANOID_FRAMES = ["pelvis", "left_foot", "right_foot", "left_hand", "right_hand"]


@pytest.mark.parametrize("name", ["humanoid", "seed_tree"])
def test_frame_jacobian_equals_mujocos(name: str) -> None:
    """Every site's, body's and geom's Jacobian from ``cdof`` equals mj_jacSite/Body/Geom."""
    model = load_model(name)
    mj = model.mj
    data = mujoco.MjData(mj)
    rng = np.random.default_rng(3)
    data.qpos[:] = random_q(model, rng)
    mujoco.mj_kinematics(mj, data)
    mujoco.mj_comPos(mj, data)
    chain = np.zeros(mj.nv, dtype=np.int64)
    cases = [(mujoco.mj_jacSite, data.site_xpos, mj.site_bodyid, i) for i in range(mj.nsite)]
    cases += [(mujoco.mj_jacBody, data.xpos, np.arange(mj.nbody), i) for i in range(mj.nbody)]
    cases += [(mujoco.mj_jacGeom, data.geom_xpos, mj.geom_bodyid, i) for i in range(mj.ngeom)]
    for fn, pos, body_of, i in cases:
        jp, jr = np.zeros((3, mj.nv)), np.zeros((3, mj.nv))
        fn(mj, data, jp, jr, i)
        jac = np.zeros((6, mj.nv))
        count = _qp_kernels.frame_jacobian(
            pos[i],
            int(body_of[i]),
            mj.nv,
            data.cdof,
            data.subtree_com,
            mj.body_rootid,
            mj.body_dofnum,
            mj.body_dofadr,
            mj.body_parentid,
            mj.dof_parentid,
            jac,
            chain,
        )
        assert np.abs(jac - np.vstack((jp, jr))).max() < 1e-12
        nonzero = np.flatnonzero(np.abs(np.vstack((jp, jr))).max(axis=0) > 0)
        assert set(nonzero) <= set(chain[:count])


@pytest.mark.parametrize("jit", [False, pytest.param(True, id="compiled")])
def test_humanoid_dq_equals_stock_mink(jit: bool) -> None:
    """Free base, 29 hinges, five frames, posture, CoM, limits: the Python and the compiled
    assembly both give stock mink.solve_ik's Δq to 1e-9, tick after tick."""
    if jit and not jit_available():
        pytest.skip("Numba unavailable")
    model = load_model("humanoid")
    rng = np.random.default_rng(5)
    q, targets = step_problem(model, rng, HUMANOID_FRAMES)
    data = mujoco.MjData(model.mj)
    data.qpos[:] = q
    mujoco.mj_kinematics(model.mj, data)
    com = com_position(model, data)
    targets = [*targets, make_target("com", com + np.array([0.02, 0.0, -0.01]), position_cost=0.5)]
    fast = QPSolver(model, jit=jit, lm_damping=1e-3)
    stock = QPSolver(model, fast=False, lm_damping=1e-3)
    for _ in range(5):
        dq_fast = fast.delta_q(q, targets)
        dq_stock = stock.delta_q(q, targets)
        assert np.abs(dq_fast - dq_stock).max() < 1e-9
        q = fast.step(q, targets)


@pytest.mark.parametrize("jit", [False, pytest.param(True, id="compiled")])
def test_daqp_warm_start_keeps_the_answer(jit: bool) -> None:
    """Solves started from another problem's active set (many bounds active, then none), and
    the held-bounds shortcut (compiled only), give the cold solve's Δq."""
    if jit and not jit_available():
        pytest.skip("Numba unavailable")
    model = load_model("humanoid")
    rng = np.random.default_rng(7)
    q, far = step_problem(model, rng, HUMANOID_FRAMES)  # targets 0.3 rad away: bounds active
    near = targets_at(model, q, HUMANOID_FRAMES)
    solver = QPSolver(model, jit=jit)
    backend = solver._backend
    held = 0
    for targets in (far, near, far, far, far):
        fs = solver._assembly.frame_set(solver._prepare(targets, 0.01)[0])
        qp = solver._assembly.build(q, fs, 0.01, solver.gain)
        cold = QPBackend("daqp").solve(qp)
        key = next(iter(backend._warm), None)
        if key is not None:
            shortcut = backend._reduced(qp, backend._warm[key], backend._sense[key], key)
            if shortcut is not None:
                held += 1
                assert np.abs(shortcut - cold).max() < 1e-12
        warm = backend.solve(qp)
        assert np.abs(warm - cold).max() < 1e-12
    assert held >= (2 if jit else 0)  # the repeated far problem takes the shortcut


def test_cli_start_imports_no_solver_library() -> None:
    """``treeik --version`` and ``--help`` import neither MuJoCo, mink, qpsolvers, SciPy nor
    Numba, and a QP solve with no mink object in it imports no mink (the cold start)."""
    code = (
        "import sys, treeik, treeik.cli\n"
        "heavy = {'mujoco', 'mink', 'qpsolvers', 'scipy', 'numba', 'viser', 'matplotlib'}\n"
        "print(sorted(heavy & set(sys.modules)))\n"
        "from treeik.model import load_model\n"
        "from treeik.solvers import make_solver, make_target\n"
        "qp = make_solver('qp', load_model('seed_tree'))\n"
        "res = qp.solve([make_target('E1', [-0.395, 3.376, 6.883])])\n"
        "print(res.converged, sorted(heavy & set(sys.modules)))\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=120
    )
    assert out.stdout.split("\n")[:2] == ["[]", "True ['mujoco']"]


@pytest.mark.parametrize("jit", [False, pytest.param(True, id="compiled")])
def test_direction_kernel_aims_between_two_target_positions(jit: bool) -> None:
    """The segment-direction kernel normalises the direction between each segment's start and
    end target positions itself: H = w² J_uᵀ J_u and c = w² α J_uᵀ (u − û) to 1e-12 with
    û = (t_end − t_start) / ‖t_end − t_start‖ and J_u from mj_jacBody, the same for targets
    moved and spread 7 times as far (only their direction counts)."""
    if jit and not jit_available():
        pytest.skip("Numba unavailable")
    from treeik.solvers import _qp_kernels_directions, qp_jit

    model = load_model("humanoid")
    mj = model.mj
    data = mujoco.MjData(mj)
    rng = np.random.default_rng(8)
    data.qpos[:] = random_q(model, rng)
    mujoco.mj_kinematics(mj, data)
    mujoco.mj_comPos(mj, data)
    names = ["left_thigh", "left_shin", "right_upper_arm", "right_forearm"]
    bodies = np.array([model.frame(f"body:{n}").id for n in names], dtype=np.int64)
    pairs = np.array([[0, 1], [2, 3]], dtype=np.int64)
    poses = rng.normal(size=(5, 7))  # five targets; the segments aim from row 3 to 0, 1 to 4
    ends = np.array([[3, 0], [1, 4]], dtype=np.int64)
    costs, gain = np.array([0.7, 1.3]), 0.5
    kernel = qp_jit.directions(True) if jit else _qp_kernels_directions.direction_objective
    views = (data.site_xpos, data.xpos, data.geom_xpos, data.cdof, data.subtree_com)
    topology = (mj.body_rootid, mj.body_dofnum, mj.body_dofadr, mj.body_parentid, mj.dof_parentid)
    shared = (*views, *topology)
    kind = np.full(4, _qp_kernels.BODY, dtype=np.int64)

    def objective(p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        H, c = np.zeros((mj.nv, mj.nv)), np.zeros(mj.nv)
        kernel(kind, bodies, bodies, pairs, p, ends, costs, gain, *shared, H, c)
        return H, c

    H_want, c_want = np.zeros((mj.nv, mj.nv)), np.zeros(mj.nv)
    for (a, b), (s, e), w in zip(pairs, ends, costs, strict=True):
        jac = []
        for k in (a, b):
            jp = np.zeros((3, mj.nv))
            mujoco.mj_jacBody(mj, data, jp, None, int(bodies[k]))
            jac.append(jp)
        d = data.xpos[bodies[b]] - data.xpos[bodies[a]]
        n = np.linalg.norm(d)
        J_u = (np.eye(3) - np.outer(d, d) / n**2) @ (jac[1] - jac[0]) / n
        aim = poses[e, 4:] - poses[s, 4:]
        H_want += w * w * J_u.T @ J_u
        c_want += w * w * gain * J_u.T @ (d / n - aim / np.linalg.norm(aim))
    H, c = objective(poses)
    assert np.abs(H_want).max() > 0.1 and np.abs(c_want).max() > 0.01
    assert np.abs(H - H_want).max() < 1e-12 and np.abs(c - c_want).max() < 1e-12
    spread = poses.copy()
    spread[:, 4:] = 7.0 * poses[:, 4:] + np.array([1.0, -2.0, 0.5])
    H7, c7 = objective(spread)
    assert np.abs(H7 - H).max() < 1e-12 and np.abs(c7 - c).max() < 1e-12


def _random_named_arm(tmp_path: Path, rng: np.random.Generator) -> Path:
    """A free base and five hinge links with random names and axes, a site at the tip."""
    names = [f"n{rng.integers(10**6)}_{k}" for k in range(6)]
    body = '<site name="tip" pos="0 0 0.25"/>'
    for k in range(5, 0, -1):
        axis = " ".join(f"{a:.3f}" for a in rng.normal(size=3))
        body = (
            f'<body name="{names[k]}" pos="0 0 0.25"><joint name="j_{names[k]}" axis="{axis}" '
            f'range="-2 2"/><geom type="capsule" fromto="0 0 0 0 0 0.25" size="0.03"/>{body}'
            "</body>"
        )
    path = tmp_path / "arm.xml"
    path.write_text(
        f'<mujoco><worldbody><body name="{names[0]}" pos="0 0 1"><freejoint/>'
        f'<geom type="box" size="0.1 0.1 0.1"/>{body}</body></worldbody></mujoco>'
    )
    return path


def test_weightless_rows_keep_the_compiled_and_python_objectives_identical(
    tmp_path: Path,
) -> None:
    """The frames kernel leaves a frame's rows of weight 0 out of H and c (a position-only
    target's orientation, an orientation-only one's position): on a generated arm with random
    link names, the compiled and the Python kernel fill the same bits, and Δq is stock mink's
    to 1e-9, tick after tick."""
    if not jit_available():
        pytest.skip("Numba unavailable")
    rng = np.random.default_rng(11)
    model = load_model(_random_named_arm(tmp_path, rng))
    mid = model.mj.body(3).name
    targets = [
        make_target("tip", [0.4, -0.3, 1.9]),  # position only
        make_target(mid, [0.1, 0.1, 1.6], [0.9, 0.1, -0.3, 0.2], orientation_cost=0.4),
        make_target(model.mj.body(1).name, [0, 0, 1], [1, 0.2, 0, 0], position_cost=0.0),
    ]
    compiled, python = QPSolver(model, jit=True), QPSolver(model, jit=False)
    stock = QPSolver(model, fast=False)
    q = model.home_q()
    for _ in range(4):
        a, b = compiled.build_qp(q, targets), python.build_qp(q, targets)
        assert np.array_equal(a.H, b.H) and np.array_equal(a.c, b.c)
        assert np.abs(compiled.delta_q(q, targets) - stock.delta_q(q, targets)).max() < 1e-9
        q = compiled.step(q, targets)
