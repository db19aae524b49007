"""The retargeting tick's acceleration term (``RetargetSettings.acceleration``, issue 23 item 3):
in the solver only when asked for, started for the tracking ticks alone, and on a real CMU
clip it calms the joints' tick-to-tick change of speed at a small cost in keypoint error."""

from __future__ import annotations

import numpy as np
import pytest

from treeik.retarget import load_motion, load_robot, retarget
from treeik.retarget.pipeline import acceleration_term, new_solver, resolve_map
from treeik.retarget.samples import sample_clip
from treeik.retarget.settings import RetargetSettings
from treeik.retarget.targets import rest_q
from treeik.solvers.terms.acceleration import AccelerationTerm


@pytest.fixture(scope="module")
def walk():
    return load_motion(sample_clip())  # CMU 12_01, 1 s at 120 Hz


def _hinge_change(result) -> np.ndarray:
    """``(T - 2,)`` the norm of the hinges' second difference per frame [rad]: their change of
    speed from one frame to the next."""
    hinges = [j.qpos_adr for j in result.model.joints if j.type == "hinge"]
    return np.linalg.norm(np.diff(result.qpos[:, hinges], n=2, axis=0), axis=1)


def test_the_term_is_in_the_solver_only_with_a_weight_and_off_until_the_ticks(walk):
    robot = load_robot("humanoid")
    m = resolve_map(None, robot, list(walk.joint_names), walk.source)
    q_rest = rest_q(robot, m)
    for weight, tpf in ((0.0, 1), (0.25, 2)):
        s = RetargetSettings(acceleration=weight, ticks_per_frame=tpf, collision=None)
        solver = new_solver(robot, m, walk.fps, q_rest, s)
        term = acceleration_term(solver)
        if weight == 0.0:
            assert term is None
            continue
        assert isinstance(term, AccelerationTerm) and term.weight == weight
        assert term.dt == pytest.approx(1.0 / (walk.fps * tpf), rel=1e-15)
        assert not term.active  # a first frame's static solve and settling ticks go without


def test_a_weight_calms_the_joints_speed_changes_on_a_real_clip(walk):
    """CMU walk on the bundled humanoid: with w = 0.3 the hinges' largest changes of speed (the
    99th percentile over frames; 46 -> 30 mrad measured) drop by more than a fifth and their
    RMS drops too, the keypoint RMS rises by less than 2 mm (0.4 measured), and the motion
    stays finite and inside the joint ranges."""
    plain = retarget(walk, "humanoid")
    calmed = retarget(walk, "humanoid", acceleration=0.3)
    before, after = _hinge_change(plain), _hinge_change(calmed)
    assert np.percentile(after, 99) < 0.8 * np.percentile(before, 99), (after, before)
    assert np.sqrt((after**2).mean()) < np.sqrt((before**2).mean())
    rms0, rms1 = plain.metrics["keypoint_rms_m"], calmed.metrics["keypoint_rms_m"]
    assert rms1 < rms0 + 2e-3, (rms1, rms0)
    assert np.isfinite(calmed.qpos).all() and calmed.metrics["limit_violations"] == 0
