"""The metrics' exact passes only where bounds cannot rule a frame out (issue 24 item 2): the
self-penetration collision pass and the collision pairs' minimum, counted by their MuJoCo
calls, with the same figures as the pass over every frame and pair."""

from __future__ import annotations

import itertools
from typing import Any

import mujoco
import numpy as np
import pytest

from treeik.bench.problems import random_q
from treeik.model import RobotModel, load_model
from treeik.retarget import metrics, pair_bounds
from treeik.retarget.floor import judged_geoms
from treeik.retarget.metrics import _NearPairs
from treeik.retarget.quality import SELF_DEPTH_M, clip_kinematics, clip_poses
from treeik.retarget.self_penetration import colliding_copy, self_pairs
from treeik.solvers import collision_jit
from treeik.solvers.collision import pair_distances

#: Two arms on hinges about a post, swept through it by the clip; a mesh link (random names).
ARMS = """
<mujoco>
  <compiler angle="radian"/>
  <asset><mesh name="qz_m" vertex="0 0 0  0.12 0 0  0 0.08 0  0 0 0.1  0.1 0.07 0.09"/></asset>
  <worldbody>
    <body name="qz_post"><geom name="qz_p" type="capsule" fromto="0 0 0 0 0 0.6" size="0.05"/>
      <body name="qz_a" pos="0 0 0.3"><joint name="qz_ja" type="hinge" axis="0 0 1"
          range="-3.1 3.1"/><inertial pos="0 0 0" mass="0.1" diaginertia="1e-3 1e-3 1e-3"/>
        <body name="qz_a2" pos="0.25 0 0"><joint name="qz_ja2" type="hinge" axis="0 1 0"
            range="-0.5 0.5"/>
          <geom name="qz_ga" type="capsule" fromto="0 0 0 0.3 0 0" size="0.03"/>
          <geom name="qz_gm" type="mesh" mesh="qz_m" pos="0.3 0 0"/>
        </body>
      </body>
      <body name="qz_b" pos="0 0 0.33"><joint name="qz_jb" type="hinge" axis="0 0 1"
          range="-3.1 3.1"/><inertial pos="0 0 0" mass="0.1" diaginertia="1e-3 1e-3 1e-3"/>
        <body name="qz_b2" pos="-0.2 0 0"><joint name="qz_jb2" type="hinge" axis="0 1 0"
            range="-0.5 0.5"/>
          <geom name="qz_gb" type="box" size="0.15 0.03 0.03" pos="-0.15 0 0"/>
        </body>
      </body>
    </body>
  </worldbody>
</mujoco>
"""


@pytest.fixture(scope="module")
def arms() -> RobotModel:
    return RobotModel(mujoco.MjModel.from_xml_string(ARMS), name="arms")


@pytest.fixture(params=["compiled", "python"])
def kernels(request: pytest.FixtureRequest, monkeypatch: pytest.MonkeyPatch) -> str:
    """The broad phase compiled, or its kernels unavailable (the spheres in NumPy)."""
    if request.param == "compiled":
        if not collision_jit.warm_up():
            pytest.skip("Numba unavailable")
    else:
        monkeypatch.setattr(pair_bounds.collision_jit, "kernels", lambda jit: None)
    return request.param


def _clip(robot: RobotModel, seed: int) -> np.ndarray:
    """Random paths through the joint ranges (the arms through each other and the post at some
    frames), 40 frames a leg (no frame repeated)."""
    rng = np.random.default_rng(seed)
    ends = [random_q(robot, rng) for _ in range(6)]
    legs = [np.linspace(a, b, 40, endpoint=False) for a, b in itertools.pairwise(ends)]
    return np.concatenate(legs)


def _every_frame(robot: RobotModel, qpos: np.ndarray) -> tuple[np.ndarray, float]:
    """Self-penetration frames and depth from MuJoCo's collision at every frame."""
    mj = robot.mj
    geoms, _ = judged_geoms(mj)
    allowed, _ = self_pairs(mj, geoms, robot.home_q())
    col = colliding_copy(mj, geoms)
    data = mujoco.MjData(col)
    frames, deepest = np.zeros(qpos.shape[0], dtype=bool), 0.0
    for t, q in enumerate(qpos):
        data.qpos[:] = q
        mujoco.mj_kinematics(col, data)
        mujoco.mj_collision(col, data)
        for c in data.contact[: data.ncon]:
            if c.dist < -SELF_DEPTH_M and allowed[c.geom[0], c.geom[1]]:
                frames[t] = True
                deepest = max(deepest, -float(c.dist))
    return frames, deepest


def _counting(monkeypatch: pytest.MonkeyPatch, module: object, name: str) -> list[bytes]:
    """The calls of ``module.name`` from now on: each its MjData's configuration."""
    calls: list[bytes] = []
    real = getattr(module, name)

    def counted(*args: Any) -> object:
        calls.append(args[1].qpos.tobytes())
        return real(*args)

    monkeypatch.setattr(module, name, counted)
    return calls


def test_the_collision_pass_runs_only_at_frames_where_a_pair_may_touch(
    arms: RobotModel, kernels: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The same self-penetration frames and depth as colliding every frame, from
    ``mj_collision`` at fewer than half of the frames; none once every pair is known apart."""
    seen = 0
    for seed in range(3):
        qpos = _clip(arms, seed)
        frames, deepest = _every_frame(arms, qpos)
        calls = _counting(monkeypatch, mujoco, "mj_collision")
        p = clip_poses(arms, qpos)
        monkeypatch.undo()
        assert np.array_equal(p.self_frames, frames)
        assert p.deepest == deepest
        assert len(calls) < 0.5 * qpos.shape[0], (seed, len(calls))
        seen += int(frames.sum())
    assert seen > 0  # the arms did pass through each other
    qpos = _clip(arms, 0)
    allowed, _ = self_pairs(arms.mj, judged_geoms(arms.mj)[0], arms.home_q())
    a, b = np.nonzero(np.triu(allowed))
    calls = _counting(monkeypatch, mujoco, "mj_collision")
    kin = clip_kinematics(arms, qpos)
    p = clip_poses(arms, qpos, kinematics=kin, apart=list(zip(a.tolist(), b.tolist(), strict=True)))
    assert not calls and not p.self_frames.any() and p.deepest == 0.0


@pytest.mark.parametrize("name", ["arms", "humanoid"])
def test_the_pairs_minimum_measures_each_frame_in_one_call(
    name: str, arms: RobotModel, kernels: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Every pair of geoms on different bodies: the minimum over the clip bit for bit as every
    pair measured at every frame, from one ``pair_distances`` call a frame measured (the
    first, of one pair, may be repeated); on the arms and the bundled humanoid."""
    robot = arms if name == "arms" else load_model("humanoid")
    mj = robot.mj
    pairs = [(a, b) for a in range(mj.ngeom) for b in range(a + 1, mj.ngeom)
             if mj.geom_bodyid[a] != mj.geom_bodyid[b]]  # fmt: skip
    data = mujoco.MjData(mj)
    for seed in range(3):
        qpos = _clip(robot, 10 + seed)
        every = np.inf
        for q in qpos:
            data.qpos[:] = q
            mujoco.mj_kinematics(mj, data)
            every = min(every, float(pair_distances(robot, data, pairs).min()))
        calls = _counting(monkeypatch, metrics, "pair_distances")
        got = _NearPairs(mj, pairs).minimum(robot, qpos, clip_kinematics(robot, qpos))
        monkeypatch.undo()
        assert got == every
        assert len(calls) <= len(set(calls)) + 1, (seed, len(calls), len(set(calls)))


def _collision_fields(mj: mujoco.MjModel) -> list[bytes]:
    names = ("geom_contype", "geom_conaffinity", "body_contype", "body_conaffinity",
             "geom_margin", "geom_gap", "pair_margin")  # fmt: skip
    return [getattr(mj, f).tobytes() for f in names] + [bytes([int(mj.opt.disableflags)])]


def test_the_collision_pass_copies_no_model_and_leaves_it_as_it_was(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """The self-penetration pass makes no copy of the model (a G1's, meshes and all, 74 MB and
    ~45 ms; a ToddlerBot's 128 MB and ~80 ms): it runs on the model with every judged pair
    switched on, then put back field for field, also when the pass fails; the figures are
    MuJoCo's collision on the colliding copy at every frame, and follow a model changed in
    place."""
    from treeik.retarget import self_penetration

    robot = RobotModel(mujoco.MjModel.from_xml_string(ARMS), name="arms_copy")
    mj = robot.mj
    mj.geom_margin[:] = 0.01  # margins and a contact-less option the pass must not keep
    mj.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_CONTACT)
    fields = _collision_fields(mj)
    copies: list[int] = []
    real = self_penetration.copy.deepcopy

    def counted(x: Any, *args: Any) -> Any:
        copies.append(isinstance(x, mujoco.MjModel))
        return real(x, *args)

    monkeypatch.setattr(self_penetration.copy, "deepcopy", counted)
    qpos = _clip(robot, 1)
    first = clip_poses(robot, qpos)
    assert not any(copies)
    assert _collision_fields(mj) == fields
    frames, deepest = _every_frame(robot, qpos)  # (on the colliding copy)
    assert first.self_frames.any()
    assert np.array_equal(first.self_frames, frames) and first.deepest == deepest
    g = mj.geom("qz_gb").id
    mj.geom_size[g] *= 1.6  # a thicker box: deeper in the post at more frames
    copies.clear()
    thick = clip_poses(robot, qpos)
    assert not any(copies)
    frames, deepest = _every_frame(robot, qpos)
    assert np.array_equal(thick.self_frames, frames) and thick.deepest == deepest
    assert thick.deepest > first.deepest
    p = clip_kinematics(robot, qpos)
    allowed, _ = self_pairs(mj, p.geoms, robot.home_q())
    with pytest.raises(ValueError):  # poses one coordinate short: fails inside the pass
        self_penetration.self_penetrations(
            mj, qpos[:, :-1], p.geoms, allowed, (p.geom_xpos, p.geom_xmat), SELF_DEPTH_M
        )
    assert _collision_fields(mj) == fields


def test_the_judged_geoms_wait_for_a_collision_pass_on_the_same_model() -> None:
    """A batch worker's writer thread plots the last clip (``--plots``: ``judged_geoms``) on the
    model the next clip's self-penetration pass switches: on a robot without collision geoms
    (judged on all of them, "all") a read inside the pass would see its switched fields and
    say "collision". The read waits for the pass and sees the model's own fields."""
    import threading

    from treeik.retarget import self_penetration
    from treeik.retarget.floor import judged_geoms

    xml = """<mujoco><worldbody><body name="a"><freejoint/>
      <geom type="box" size=".1 .1 .1" contype="0" conaffinity="0"/>
      <body name="b" pos="0 0 .3"><joint type="hinge"/>
        <geom type="sphere" size=".05" contype="0" conaffinity="0"/></body>
    </body></worldbody></mujoco>"""
    mj = mujoco.MjModel.from_xml_string(xml)
    geoms, kind = judged_geoms(mj)
    assert kind == "all" and geoms.size == 2
    seen: list[str] = []
    reader = threading.Thread(target=lambda: seen.append(judged_geoms(mj)[1]))
    with self_penetration._colliding(mj, geoms):
        assert judged_geoms(mj)[1] == "collision"  # the pass's own thread sees its fields
        reader.start()
        reader.join(timeout=0.5)  # without the lock the read ends here, inside the pass
    reader.join(timeout=10)
    assert seen == ["all"]
