"""The first frame with the collision limit: reached in few ticks, the last of little damping.

:func:`~treeik.retarget.first_frame._collision_settle` ticks toward the first frame's targets
with the solver's damping until near, then with the damping lowered (the damping sets how fast
ticks converge, not where), and falls back to the solver's own damping where those ticks do
not come to rest. Counted in ticks, not time.
"""

from __future__ import annotations

import dataclasses
import itertools
from typing import Any

import mujoco
import numpy as np
import pytest

import treeik.retarget.first_frame as ff
import treeik.retarget.pipeline as pipeline
from treeik.retarget import load_motion, retarget
from treeik.retarget.samples import sample_clip
from treeik.solvers.collision_pairs import pair_distances
from treeik.solvers.qp import QPSolver
from treeik.solvers.terms.frames import FramesTerm

HOP = sample_clip("cmu_131_03_hop.bvh")
from real_robots import T1  # noqa: E402  (a Booster T1 when TREEIK_T1_MJCF names one)


@pytest.fixture(scope="module")
def hop() -> Any:
    return load_motion(HOP).slice(0.0, 0.1)


def _first_frame_ticks(monkeypatch: pytest.MonkeyPatch) -> list[dict[str, Any]]:
    """Each first-frame call of a retarget: its ticks, the damping of each, its q and solver."""
    calls: list[dict[str, Any]] = []
    step = QPSolver.step
    inner = pipeline.first_frame

    def first_frame(solver: QPSolver, *args: Any, **kwargs: Any) -> Any:
        call: dict[str, Any] = {"solver": solver, "damping": [], "targets": args[2], "args": args}
        frames = [t for t in solver.terms if isinstance(t, FramesTerm)]

        def counted(self: QPSolver, *a: Any, **k: Any) -> np.ndarray:
            call["damping"].append(frames[0].damping)
            return step(self, *a, **k)

        monkeypatch.setattr(QPSolver, "step", counted)
        try:
            call["q"], _ = inner(solver, *args, **kwargs)
        finally:
            monkeypatch.setattr(QPSolver, "step", step)
        calls.append(call)
        return call["q"], _

    monkeypatch.setattr(pipeline, "first_frame", first_frame)
    return calls


def test_the_collision_first_frame_comes_to_rest_in_few_ticks(monkeypatch, hop) -> None:
    calls = _first_frame_ticks(monkeypatch)
    result = retarget(hop, "humanoid", sole_passes=0)
    assert result.metrics["first_frame"]["result"] == "frame ticks"
    (call,) = calls
    solver = call["solver"]
    # The solver's damping alone took 139 ticks on this frame; here it brings the robot near
    # (a few ticks), little damping the rest of the way.
    damping = call["damping"]
    assert len(damping) <= 40, len(damping)
    near = damping.count(solver.damping)
    assert 0 < near < len(damping)
    fast = len(damping) - near
    assert damping == [solver.damping] * near + [ff.COLLISION_SETTLE_DAMPING] * fast
    # The solver's own damping is back, and a tick with it from the first frame barely moves:
    # the lowered damping changed how fast the ticks got there, not where.
    frames = [t for t in solver.terms if isinstance(t, FramesTerm)]
    assert [t.damping for t in frames] == [solver.damping]
    q = call["q"]
    q_next = solver.step(q, call["targets"], 1.0 / hop.fps)
    assert float(np.abs(q_next - q).max()) < ff.SETTLE_TOL


def test_ticks_that_do_not_come_to_rest_fall_back_to_the_solvers_damping(monkeypatch, hop) -> None:
    # Two ticks of little damping cannot reach the frame from home: the solver's damping
    # then goes on from where its own first ticks stopped.
    monkeypatch.setattr(ff, "COLLISION_NEAR_TICKS", 2)
    monkeypatch.setattr(ff, "COLLISION_FAST_TICKS", 2)
    starts: list[np.ndarray] = []
    settle = ff._collision_settle

    def collision_settle(solver: QPSolver, q: np.ndarray, *args: Any) -> np.ndarray:
        starts.append(q.copy())
        return settle(solver, q, *args)

    monkeypatch.setattr(ff, "_collision_settle", collision_settle)
    calls = _first_frame_ticks(monkeypatch)
    retarget(hop, "humanoid", sole_passes=0)
    (call,) = calls
    damping = call["damping"]
    solver = call["solver"]
    # Two ticks of the solver's damping (not yet near), two of little damping, then the rest.
    assert damping[:4] == [solver.damping] * 2 + [ff.COLLISION_SETTLE_DAMPING] * 2
    assert len(damping) > 4 and set(damping[4:]) == {solver.damping}
    assert len(damping) - 4 < ff.COLLISION_SETTLE_TICKS  # it came to rest
    # That solver's next first frame (a sole pass's) takes the solver's damping at once, from
    # its start: the same ticks as the fall-back's, which began with the first two of them.
    frames = [t for t in solver.terms if isinstance(t, FramesTerm)]
    seen: list[float] = []
    step = QPSolver.step

    def counted(self: QPSolver, *a: Any, **k: Any) -> np.ndarray:
        seen.append(frames[0].damping)
        return step(self, *a, **k)

    monkeypatch.setattr(QPSolver, "step", counted)
    q = settle(solver, starts[0], call["targets"], 1.0 / hop.fps)
    assert seen and set(seen) == {solver.damping}
    assert len(seen) == len(damping) - 2, (len(seen), len(damping))
    np.testing.assert_allclose(q, call["q"], atol=1e-9)


def test_ticks_creeping_to_rest_go_on_past_the_fast_ticks(monkeypatch, hop) -> None:
    # A creep (every tick below COLLISION_NEAR_TOL) that outlasts COLLISION_FAST_TICKS goes on
    # to rest with little damping instead of starting over with the solver's damping: a
    # ToddlerBot's hands wedged between its hips and waist by the hop clip's first frame came
    # to rest after 193 such ticks, where 150 fell back to 568 damped ones (not at rest either).
    # Here the bundled humanoid's 6 fast ticks (the third moving 0.7 mrad) outlast a limit of 3.
    monkeypatch.setattr(ff, "COLLISION_FAST_TICKS", 3)
    calls = _first_frame_ticks(monkeypatch)
    retarget(hop, "humanoid", sole_passes=0)
    (call,) = calls
    solver, damping = call["solver"], call["damping"]
    near = damping.count(solver.damping)
    fast = len(damping) - near
    assert fast > 3, damping
    assert damping == [solver.damping] * near + [ff.COLLISION_SETTLE_DAMPING] * fast
    assert ff.NOT_FAST not in solver.marks
    q = call["q"]
    q_next = solver.step(q, call["targets"], 1.0 / hop.fps)
    assert float(np.abs(q_next - q).max()) < ff.SETTLE_TOL


def test_a_seeded_first_frame_lands_where_the_cold_one_does_in_fewer_ticks(monkeypatch, hop):
    # A sole pass's frame 0: its targets a few millimetres off the last pass's, solved from the
    # last pass's frame 0 instead of from home (no static solve without the limit, no way out of
    # home): the same still pose, to well under a degree, in fewer ticks.
    calls = _first_frame_ticks(monkeypatch)
    retarget(hop, "humanoid", sole_passes=0)
    (call,) = calls
    solver, args, q0 = call["solver"], call["args"], call["q"]
    targets = list(call["targets"])
    low = np.argsort([t.position[2] for t in targets])[:2]  # the feet's: lifted 5 mm
    for i in low:
        T = targets[i].T_world_target.copy()
        T[2, 3] += 0.005
        targets[i] = dataclasses.replace(targets[i], T_world_target=T)
    moved = (*args[:2], targets, *args[3:])
    ticks: list[int] = []
    step = QPSolver.step

    def counted(self: QPSolver, *a: Any, **k: Any) -> np.ndarray:
        ticks[-1] += 1
        return step(self, *a, **k)

    monkeypatch.setattr(QPSolver, "step", counted)
    out = {}
    for name, seed in (("cold", None), ("seeded", q0)):
        ticks.append(0)
        out[name], first = ff.first_frame(solver, *moved, seed=seed)
        assert first is None  # with the collision limit: frame ticks, no static solve
    monkeypatch.setattr(QPSolver, "step", step)
    cold, seeded = out["cold"], out["seeded"]
    assert float(np.abs(seeded - q0).max()) > 1e-3  # the lifted feet moved it
    assert float(np.abs(seeded - cold).max()) < 2e-3, np.abs(seeded - cold).max()
    assert ticks[1] < ticks[0], ticks
    model = solver.model
    lo, hi = model.lower_upper()
    assert np.all(seeded >= lo - 1e-9) and np.all(seeded <= hi + 1e-9)
    pairs = solver.collision_pairs
    assert pairs is not None and pairs.pairs
    data = mujoco.MjData(model.mj)
    data.qpos[:] = seeded
    mujoco.mj_kinematics(model.mj, data)
    kept = pair_distances(model, data, pairs.pairs) - np.asarray(pairs.minimum)
    assert kept.min() > -1e-3, kept.min()  # every pair outside its margin (a linearised limit)
    q_next = solver.step(seeded, targets, 1.0 / hop.fps)
    assert float(np.abs(q_next - seeded).max()) < ff.SETTLE_TOL  # at rest


def test_a_sole_pass_seeds_frame_0_with_the_last_pass_frame_0(monkeypatch) -> None:
    # Frame 0 changes only in first_q: each later call is seeded with the value the last returned.
    if T1 is None:
        pytest.skip("TREEIK_T1_MJCF names no Booster T1 MJCF")
    calls: list[tuple[np.ndarray | None, np.ndarray]] = []
    inner = pipeline.first_frame

    def first_frame(*args: Any, seed: np.ndarray | None = None, **kwargs: Any) -> Any:
        q, first = inner(*args, seed=seed, **kwargs)
        calls.append((None if seed is None else seed.copy(), q.copy()))
        return q, first

    monkeypatch.setattr(pipeline, "first_frame", first_frame)
    result = retarget(load_motion(HOP), T1)  # its second pass re-solves frame 0 (hop clip)
    assert len(calls) >= 2, len(calls)
    assert calls[0][0] is None
    for (_, before), (seed, _) in itertools.pairwise(calls):
        assert seed is not None
        np.testing.assert_array_equal(seed, before)
    np.testing.assert_array_equal(result.qpos[0], calls[-1][1])
