"""The QP tick's per-tick checks, made cheaper (issue 26 item 7), still hold: a step that is not
finite fails its tick and returns its input, the final clip keeps every limit, a target set is
checked once while it is unchanged and again as soon as it changes, check_q rejects what it did.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from treeik import load_model
from treeik.errors import ConfigurationError, FrameNotFoundError
from treeik.model import RobotModel
from treeik.solvers import make_target, qp_tick
from treeik.solvers.base import Target, pose_track
from treeik.solvers.qp import QPSolver

DT = 0.01

# A free base with two branches: an unlimited slide (the only coordinate a finite step can
# overflow; no frame rides on it, so a huge q does not overflow the QP itself) and a limited
# hinge with a site at its end.
RAIL = """
<mujoco model="rail_{tag}">
  <compiler angle="radian"/>
  <worldbody>
    <body name="base_{tag}" pos="0 0 1">
      <freejoint name="root_{tag}"/>
      <geom type="box" size="0.1 0.1 0.1" mass="1"/>
      <body name="carriage_{tag}">
        <joint name="rail_{tag}" type="slide" axis="1 0 0"/>
        <geom type="box" size="0.05 0.05 0.05" mass="0.5"/>
      </body>
      <body name="link_{tag}" pos="0 0 0.2">
        <joint name="elbow_{tag}" type="hinge" axis="0 1 0" range="-1 1"/>
        <geom type="capsule" fromto="0 0 0 0.3 0 0" size="0.02" mass="0.2"/>
        <site name="tip_{tag}" pos="0.3 0 0"/>
      </body>
    </body>
  </worldbody>
</mujoco>
"""


@pytest.fixture(scope="module")
def rail(tmp_path_factory) -> RobotModel:
    tag = "r7q"
    path = tmp_path_factory.mktemp("rail") / "rail.xml"
    path.write_text(RAIL.format(tag=tag))
    return load_model(str(path))


@pytest.fixture(scope="module")
def humanoid() -> RobotModel:
    return load_model("humanoid")


def _with_step(solver: QPSolver, dq: np.ndarray) -> None:
    """The solver's one solve answers every QP with ``dq`` (a backend's wrong answer)."""
    solver._solve_qp = lambda qp: dq.copy()  # type: ignore[method-assign]


def test_a_step_that_overflows_fails_its_tick_and_returns_its_input(rail: RobotModel) -> None:
    solver = QPSolver(rail, jit=False)
    q = rail.home_q()
    slide = rail.joint("rail_r7q").qpos_adr
    q[slide] = 1e308  # finite, and the slide has no range
    tip = make_target("tip_r7q", [0.4, 0.0, 1.2])
    dq = np.zeros(rail.nv)
    dq[rail.joint("rail_r7q").dof_adr] = 1e308  # finite, but q ⊕ Δq is +inf
    _with_step(solver, dq)
    out = solver.step(q, [tip], DT)
    assert np.all(np.isfinite(out)), out
    np.testing.assert_array_equal(out, q)
    assert solver.failed_ticks == 1
    assert solver.last_status == "backend daqp returned a non-finite step"
    assert solver.last_dq is None


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
@pytest.mark.parametrize("where", ["root", "rail", "elbow"])
def test_a_non_finite_step_fails_its_tick_on_every_kind_of_joint(
    rail: RobotModel, bad: float, where: str
) -> None:
    solver = QPSolver(rail, jit=False)
    q = rail.home_q()
    joint = rail.joint(f"{where}_r7q")
    dq = np.zeros(rail.nv)
    dq[joint.dof_adr + (4 if where == "root" else 0)] = bad  # the base: an angular DoF
    _with_step(solver, dq)
    out = solver.step(q, [make_target("tip_r7q", [0.4, 0.0, 1.2])], DT)
    np.testing.assert_array_equal(out, q)
    assert solver.last_status == "backend daqp returned a non-finite step"
    assert solver.failed_ticks == 1


@pytest.mark.parametrize("over", [1e-12, 1e-6])
def test_a_step_past_a_limit_is_clipped_and_counted_beyond_rounding(
    rail: RobotModel, over: float
) -> None:
    solver = QPSolver(rail, jit=False)
    q = rail.home_q()
    elbow = rail.joint("elbow_r7q")
    dq = np.zeros(rail.nv)
    dq[elbow.dof_adr] = 1.0 + over  # from 0 to just past the upper limit of 1 rad
    _with_step(solver, dq)
    out = solver.step(q, [make_target("tip_r7q", [0.4, 0.0, 1.2])], DT)
    assert out[elbow.qpos_adr] == 1.0
    assert solver.last_status == "ok"
    assert solver.clipped_ticks == (1 if over > qp_tick.CLIP_ROUNDING else 0)


def _counted(monkeypatch) -> list[int]:
    """Count the calls of check_targets made by the QP tick."""
    calls = [0]
    real = qp_tick.check_targets

    def counting(*args, **kwargs):
        calls[0] += 1
        return real(*args, **kwargs)

    monkeypatch.setattr(qp_tick, "check_targets", counting)
    return calls


def _targets(model: RobotModel, q: np.ndarray, dz: float = 0.0) -> list[Target]:
    poses = model.fk(q, ["left_hand", "right_foot"])
    hand = make_target("left_hand", poses["left_hand"][:3, 3] + [0.05, 0.03, dz])
    return [hand, make_target("right_foot", poses["right_foot"][:3, 3] + [0.0, 0.02, 0.0])]


def test_an_unchanged_target_set_is_checked_once_and_a_changed_one_again(
    humanoid: RobotModel, monkeypatch
) -> None:
    calls = _counted(monkeypatch)
    solver, fresh = QPSolver(humanoid, jit=False), QPSolver(humanoid, jit=False)
    q = humanoid.home_q()
    targets = _targets(humanoid, q)
    for _ in range(4):
        q = solver.step(q, targets, DT)
    assert calls[0] == 1
    # The same list changed in place: checked again, and the tick aims at the new target.
    targets[0] = _targets(humanoid, q, dz=-0.1)[0]
    q_new = solver.step(q, targets, DT)
    assert calls[0] == 2
    np.testing.assert_allclose(q_new, fresh.step(q, targets, DT), atol=1e-12)
    targets[1] = make_target("no_such_frame", [0.0, 0.0, 1.0])
    with pytest.raises(FrameNotFoundError):
        solver.step(q, targets, DT)
    # Targets built directly (not validated) or in a mapping are checked on every call.
    plain = [Target(t.frame, np.array(t.T_world_target)) for t in targets[:1]]
    before = calls[0]
    for _ in range(3):
        solver.step(q, plain, DT)
        solver.step(q, {"left_hand": targets[0]}, DT)
    assert calls[0] == before + 6


def test_a_cached_target_set_is_aimed_again_after_follow(humanoid: RobotModel) -> None:
    solver, fresh = QPSolver(humanoid, jit=False), QPSolver(humanoid, jit=False)
    q = humanoid.home_q()
    targets = _targets(humanoid, q)
    solver.step(q, targets, DT)
    # follow() re-aims the same frames' buffers from arrays; the next step must aim them back.
    far = np.array([[[1.0, 0, 0, 0, 0.3, 0.3, 1.0], [1.0, 0, 0, 0, 0.0, -0.2, 0.1]]])
    solver.follow(pose_track(humanoid, ["left_hand", "right_foot"], far), q, DT)
    np.testing.assert_allclose(solver.step(q, targets, DT), fresh.step(q, targets, DT), atol=1e-12)


def test_check_q_rejects_what_it_did_and_accepts_huge_finite_values(rail: RobotModel) -> None:
    q = rail.home_q()
    slide = rail.joint("rail_r7q").qpos_adr
    huge = q.copy()
    huge[slide], huge[0] = 1.7e308, 1.7e308  # the sum overflows; every value is finite
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no RuntimeWarning for a valid q (NumPy's sum warned)
        np.testing.assert_array_equal(rail.check_q(huge), huge)
    np.testing.assert_array_equal(rail.check_q(q.reshape(1, -1)), q)  # flattened
    for bad in (np.nan, np.inf):
        wrong = q.copy()
        wrong[slide] = bad
        with pytest.raises(ConfigurationError, match=rf"non-finite values at indices \[{slide}\]"):
            rail.check_q(wrong)
    zero = q.copy()
    zero[3:7] = 0.0
    with pytest.raises(ConfigurationError, match="zero norm"):
        rail.check_q(zero)
    with pytest.raises(ConfigurationError, match="has 3 values"):
        rail.check_q([0.0, 0.0, 0.0])
    out = rail.check_q(q)
    assert out is not q and out.dtype == float  # a copy
