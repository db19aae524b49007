"""A tick leaves out of its measurement the pairs proved far from their minimum, and moves as
one that measures every pair (issue 23 item 4: collision-on speed).

The step guard measures every tick's end, and the next tick's rows are that measurement's
pairs within the detection distance. A pair a kept distance proves farther than its minimum
plus :data:`~treeik.solvers.collision_limit.LEAVE_OUT_MARGIN` cannot end the tick too close,
and its row binds only if the step closes most of that gap: it is left out, and the tick
checks its step against the row at any distance the bound allows
(:func:`~treeik.solvers._collision_kernels.unsure`), solving again with the rows it cannot
rule out. Each tick's Δq is then the QP's with every row.
"""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from treeik.model import load_model
from treeik.solvers import _collision_kernels as ck
from treeik.solvers import collision_limit, make_solver, make_target
from treeik.solvers.jit import available

DT = 0.02
#: As the retarget sets it (treeik.retarget.self_collision): 85 % of a gap closed per tick.
SETTING = {"minimum_distance": 0.01, "detection_distance": 0.05, "gain": 0.85 * DT}
#: The posture's cost: a QP without flat directions, whose solution the backend's tolerance
#: pins down (with 1e-3, steps 20 mrad apart were within 1e-9 of the same objective).
POSTURE = 0.1
JIT_MODES = [
    False,
    pytest.param(True, marks=pytest.mark.skipif(not available(), reason="Numba unavailable")),
]


def _hands(k: int, speed: float) -> list:
    """The right hand across the chest and back, ``speed`` times as fast."""
    t = k * DT
    right = [0.2 + 0.1 * np.sin(3 * speed * t), -0.15 + 0.3 * np.sin(2 * speed * t), 1.15]
    return [make_target("right_hand", right)]


def _run(monkeypatch: pytest.MonkeyPatch, margin: float, jit: bool, speed: float, ticks: int):
    """The configurations of ``ticks`` ticks, the distances measured, and the rows the ticks'
    checks added (``margin``: LEAVE_OUT_MARGIN; inf measures every pair)."""
    monkeypatch.setattr(collision_limit, "LEAVE_OUT_MARGIN", margin, raising=False)
    model = load_model("humanoid")
    solver = make_solver("qp", model, collision=SETTING, jit=jit, posture_cost=POSTURE)
    limit = solver._guard.limit
    counts = {"distances": 0, "added": 0}
    distance = ck.geom_distance  # plain Python: the loops call it once per distance

    def counted(*args: object) -> float:
        counts["distances"] += 1
        return distance(*args)  # type: ignore[arg-type]

    monkeypatch.setattr(ck, "geom_distance", counted)
    unsure = getattr(type(limit), "unsure_rows", None)  # (None before the check existed)

    def added(self, dq: np.ndarray, data: mujoco.MjData):  # type: ignore[no-untyped-def]
        rows = unsure(self, dq, data)
        counts["added"] += 0 if rows is None else len(rows[1])
        return rows

    if unsure is not None:
        monkeypatch.setattr(type(limit), "unsure_rows", added)
    q, out = model.home_q(), []
    for k in range(ticks):
        q = solver.step(q, _hands(k, speed), DT)
        out.append(q)
    assert solver.failed_ticks == 0 and solver.scaled_ticks == 0
    monkeypatch.undo()
    return np.array(out), counts


def test_a_tick_measures_fewer_distances_and_moves_the_same(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """The right hand sweeping across the chest for 240 ticks (plain-Python loops, which count
    each distance): leaving pairs out measures under 30 % of the distances (measured: 7 %)
    and gives the configurations of measuring every pair within 1e-9."""
    every, c_every = _run(monkeypatch, np.inf, False, 1.0, 240)
    fewer, c_fewer = _run(monkeypatch, 0.015, False, 1.0, 240)
    assert c_every["added"] == 0
    assert c_fewer["distances"] < 0.3 * c_every["distances"], (c_fewer, c_every)
    np.testing.assert_allclose(fewer, every, rtol=0.0, atol=1e-9)


def _optimum(qp) -> np.ndarray:  # type: ignore[no-untyped-def]
    """The QP's minimiser by quadprog from scratch (no warm start; the backend's own
    warm-started answer is within its tolerance, ~1e-8 here)."""
    import qpsolvers

    rows = ~qp.equality
    G = np.vstack((qp.G[rows], -qp.G[rows]))
    h = np.concatenate((qp.hi[rows], -qp.lo[rows]))
    bounded = np.abs(h) < 1e19
    eq = qp.equality.any()
    lb, ub = np.where(qp.lb < -1e19, -np.inf, qp.lb), np.where(qp.ub > 1e19, np.inf, qp.ub)
    return qpsolvers.solve_qp(
        qp.H, qp.c, G[bounded], h[bounded], qp.G[qp.equality] if eq else None,
        qp.hi[qp.equality] if eq else None, lb, ub, solver="quadprog",
    )  # fmt: skip


@pytest.mark.parametrize("jit", JIT_MODES, ids=["python", "compiled"])
def test_a_fast_step_gets_the_rows_it_might_break(
    monkeypatch: pytest.MonkeyPatch, jit: bool
) -> None:
    """The right hand sweeping 12 times as fast, both solvers ticking from the same
    configurations: some ticks' steps might break a left-out pair's row; those rows are
    measured and the QP solved again, and that QP's minimiser is the one with every pair's
    row within 1e-9 (both solved from scratch), the ticks' Δq within the backend's tolerance."""
    pytest.importorskip("quadprog")
    model = load_model("humanoid")
    every, fewer = (
        make_solver("qp", model, collision=SETTING, jit=jit, posture_cost=POSTURE) for _ in range(2)
    )
    added = []
    unsure = type(fewer._guard.limit).unsure_rows

    def spy(self, dq: np.ndarray, data: mujoco.MjData):  # type: ignore[no-untyped-def]
        rows = unsure(self, dq, data)
        added.append(0 if rows is None else len(rows[1]))
        return rows

    monkeypatch.setattr(type(fewer._guard.limit), "unsure_rows", spy)
    q, checked = model.home_q(), 0
    for k in range(150):
        monkeypatch.setattr(collision_limit, "LEAVE_OUT_MARGIN", np.inf)
        q_every = every.step(q, _hands(k, 12.0), DT)
        monkeypatch.setattr(collision_limit, "LEAVE_OUT_MARGIN", 0.015)
        added.clear()
        fewer.step(q, _hands(k, 12.0), DT)
        assert every.guarded_ticks == fewer.guarded_ticks
        # daqp, warm-started, ends within its tolerance of the minimiser (measured: up to
        # 8.5e-6 here, on either side)
        np.testing.assert_allclose(fewer.last_dq, every.last_dq, rtol=0.0, atol=1e-4)
        if sum(added) and every.guarded_ticks == 0:
            checked += 1
            x_every, x_fewer = _optimum(every._qp), _optimum(fewer._qp)
            np.testing.assert_allclose(x_fewer, x_every, rtol=0.0, atol=1e-9)
        q = q_every
    assert checked >= 3, checked  # ticks whose check added rows


def test_a_step_the_check_passes_keeps_every_row_it_checked() -> None:
    """Random configurations of the humanoid and random steps up to 0.05 rad a DoF: for every
    pair within the detection distance, left out with its exact distance as the bound, a pair
    :func:`~treeik.solvers._collision_kernels.unsure` does not return has ``G Δq ≤ h`` (its row
    from the exact measurement), and it does return some."""
    model = load_model("humanoid")
    solver = make_solver("qp", model, collision=SETTING, jit=False)
    limit = solver._guard.limit
    mj, data = model.mj, mujoco.MjData(model.mj)
    lo, hi = model.lower_upper()
    rng = np.random.default_rng(4)
    sure = unsure = 0
    for _ in range(60):
        q = model.home_q().copy()
        j = np.isfinite(lo) & np.isfinite(hi)
        q[j] = rng.uniform(lo[j], hi[j])
        data.qpos[:] = q
        mujoco.mj_kinematics(mj, data)
        mujoco.mj_comPos(mj, data)
        limit._kept.fill(-np.inf)
        m = limit.measure(data)
        if not m.idx.size:
            continue
        G, h = limit._rows(ck.rows, m, data, DT)
        apart = m.dist > 0.0
        left = m.idx[apart]
        for scale in (0.005, 0.05):
            dq = rng.uniform(-scale, scale, model.nv)
            out = np.empty(m.idx.size, dtype=np.int64)
            args = (data.cdof, data.subtree_com, data.geom_xpos, limit.g1, limit.g2)
            args += (limit._ends, limit._chain, limit._rbound, left, m.dist[apart])
            args += (limit.pair_minimum, limit._coef, SETTING["detection_distance"], out)
            n = ck.unsure(dq, *args)
            flagged = set(out[:n].tolist())
            for i, row in enumerate(np.flatnonzero(apart)):
                if i in flagged:
                    unsure += 1
                else:
                    sure += 1
                    assert G[row] @ dq <= h[row] + 1e-12
    assert sure > 50 and unsure > 50, (sure, unsure)


#: A fixed trunk, an arm the target swings, and a flap two hinges from the trunk resting 11 mm
#: above it (1 mm beyond the minimum): the flap's hinges are in no target's chain, so it hardly
#: moves while the arm sweeps.
FLAP = """<mujoco><worldbody><body name="trunk" pos="0 0 1">
  <geom name="trunk" type="box" size="0.1 0.1 0.2"/>
  <body name="arm" pos="0 0.15 0.1"><joint name="shoulder" axis="1 0 0" range="-2 2"/>
    <joint name="shoulder2" axis="0 1 0" range="-2 2"/>
    <geom name="arm" type="capsule" fromto="0 0 0 0 0 -0.3" size="0.02"/>
    <site name="hand" pos="0 0 -0.3"/></body>
  <body name="flap1" pos="-0.05 0 0.25"><joint name="f1" axis="0 1 0" range="-1 1"/>
    <geom type="sphere" size="0.005" contype="0" conaffinity="0"/>
    <body name="flap2" pos="0.1 0 0"><joint name="f2" axis="0 1 0" range="-1 1"/>
      <geom name="flap" type="box" size="0.03 0.03 0.01" pos="0 0 -0.029"/></body></body>
</body></worldbody></mujoco>"""


def _flap_run(monkeypatch: pytest.MonkeyPatch, margin: float, ticks: int):
    """The configurations of ``ticks`` ticks of the arm's sweep and how often the flap's pair
    was measured (``margin``: LEAVE_OUT_MARGIN; inf measures every pair each tick)."""
    from treeik.model import RobotModel

    monkeypatch.setattr(collision_limit, "LEAVE_OUT_MARGIN", margin)
    model = RobotModel(mujoco.MjModel.from_xml_string(FLAP), name="flap")
    setting = {**SETTING, "pairs": [("trunk", "flap"), ("arm", "flap")]}
    solver = make_solver("qp", model, collision=setting, jit=False, posture_cost=POSTURE)
    flap, trunk = model.mj.geom("flap").id, model.mj.geom("trunk").id
    counts = {"flap": 0}
    distance = ck.geom_distance

    def counted(*args):  # type: ignore[no-untyped-def]
        counts["flap"] += {args[3], args[4]} == {flap, trunk}
        return distance(*args)

    monkeypatch.setattr(ck, "geom_distance", counted)
    q, out = model.home_q(), []
    for k in range(ticks):
        t = k * DT
        hand = [0.1 * np.sin(3 * t), 0.15 + 0.1 * np.cos(2 * t), 0.75 + 0.05 * np.sin(4 * t)]
        q = solver.step(q, [make_target("hand", hand)], DT)
        out.append(q)
    assert solver.failed_ticks == 0 and solver.scaled_ticks == 0
    monkeypatch.undo()
    return np.array(out), counts["flap"]


def test_a_pair_resting_near_its_minimum_that_hardly_moves_is_left_out(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """The flap 1 mm beyond its minimum, its hinges still: measured every tick when every pair
    is (measured: 240 of 240), in under 10 % of the ticks when left out (its kept distance less
    how little it moved proves it beyond the lower floor, and each step's check keeps its row;
    measured: 1), with the configurations of measuring every pair within 1e-9."""
    every, n_every = _flap_run(monkeypatch, np.inf, 240)
    fewer, n_fewer = _flap_run(monkeypatch, 0.015, 240)
    assert n_every >= 240, n_every
    assert n_fewer < 24, n_fewer
    np.testing.assert_allclose(fewer, every, rtol=0.0, atol=1e-9)


def test_rows_the_step_already_keeps_are_added_without_solving_again(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """The right hand sweeping 12 times as fast: where the check measures left-out pairs whose
    rows the step already keeps, the step is the minimiser with them too (a constraint its
    minimiser meets changes no convex QP's minimiser), so the tick adds them without solving
    again (measured: 31 of the 31 checks that added rows; before, each was solved again; the
    step guard's own re-solves follow its rows, told apart here). That the ticks' Δq stays the
    minimiser with every row is test_a_fast_step_gets_the_rows_it_might_break's."""
    model = load_model("humanoid")
    solver = make_solver("qp", model, collision=SETTING, jit=False, posture_cost=POSTURE)
    limit_type = type(solver._guard.limit)
    unsure, solve = limit_type.unsure_rows, type(solver)._solve
    log: list[tuple[str, bool]] = []

    def spy(self, dq: np.ndarray, data: mujoco.MjData):  # type: ignore[no-untyped-def]
        rows = unsure(self, dq, data)
        if rows is not None:
            log.append(("rows", bool(np.all(rows[0] @ dq <= rows[1]))))
        return rows

    def solved(self, *args, **kwargs):  # type: ignore[no-untyped-def]
        log.append(("solve", False))
        return solve(self, *args, **kwargs)

    guard_rows = type(solver._guard).rows

    def resolving(self, *args):  # type: ignore[no-untyped-def]
        log.append(("guard", False))  # the guard's re-solve follows: not the check's
        return guard_rows(self, *args)

    monkeypatch.setattr(limit_type, "unsure_rows", spy)
    monkeypatch.setattr(type(solver), "_solve", solved)
    monkeypatch.setattr(type(solver._guard), "rows", resolving)
    q = model.home_q()
    for k in range(150):
        q = solver.step(q, _hands(k, 12.0), DT)
    after = [(kept, log[i + 1][0] if i + 1 < len(log) else "") for i, (what, kept) in
             enumerate(log) if what == "rows"]  # fmt: skip
    assert sum(kept for kept, _ in after) >= 3, after
    assert all(nxt != "solve" for kept, nxt in after if kept), after
