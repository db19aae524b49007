"""The arms' position costs of a robot smaller than the actor
(:func:`treeik.retarget.targets.size_cost_factors`, ``RetargetSettings.size_cost_exponents``)."""

from __future__ import annotations

import numpy as np
import pytest

from treeik.retarget.motion import Motion
from treeik.retarget.pipeline import retarget
from treeik.retarget.synth import make_clip
from treeik.retarget.targets import eased_factors, size_cost_factors

# A CMU map's keypoint tree: Hips; Spine1 (the chest: the head and both arms on it); Head;
# each leg's UpLeg, Leg, Foot (contact), Toe (contact); each arm's Arm, ForeArm, Hand.
NAMES = ["Hips", "Spine1", "Head", "LUpLeg", "LLeg", "LFoot", "LToe", "LArm", "LForeArm",
         "LHand", "RUpLeg", "RLeg", "RFoot", "RToe", "RArm", "RForeArm", "RHand"]  # fmt: skip
PARENTS = np.array([-1, 0, 1, 0, 3, 4, 5, 1, 7, 8, 0, 10, 11, 12, 1, 14, 15])
CONTACT = np.isin(np.arange(len(NAMES)), [5, 6, 12, 13])


def test_arms_and_legs_of_a_small_robot_get_their_own_factors() -> None:
    f = size_cost_factors(PARENTS, CONTACT, 0.25, (0.5, 0.25))
    by = dict(zip(NAMES, f, strict=True))
    for n in ("LArm", "LForeArm", "LHand", "RArm", "RForeArm", "RHand"):
        assert by[n] == pytest.approx(2.0)  # (1 / 0.25) ** 0.5
    for n in ("LUpLeg", "LLeg", "LFoot", "LToe", "RUpLeg", "RLeg", "RFoot", "RToe"):
        assert by[n] == pytest.approx(2.0**0.5)
    for n in ("Hips", "Spine1", "Head"):  # the trunk, and a lone leaf on it
        assert by[n] == 1.0


def test_a_robot_the_actors_size_or_larger_keeps_its_costs() -> None:
    assert (size_cost_factors(PARENTS, CONTACT, 1.0, (0.5, 0.5)) == 1.0).all()
    assert (size_cost_factors(PARENTS, CONTACT, 1.7, (1.0, 1.0)) == 1.0).all()
    assert (size_cost_factors(PARENTS, CONTACT, 0.3, (0.0, 0.0)) == 1.0).all()


def test_the_factors_ease_in_from_the_clips_first_frame() -> None:
    f = np.array([1.0, 2.0, 1.5])
    whole = eased_factors(f, 0, 30, 12)
    assert (whole[0] == 1.0).all()  # the first frame settles with the costs as they were
    assert np.allclose(whole[12:], f)
    assert (np.diff(whole[:13, 1]) > 0).all()
    assert np.allclose(eased_factors(f, 10, 5, 12), whole[10:15])  # a chunk: the same frames


def _arm_error_mm(k: float, **options: object) -> float:
    """Mean distance of the bundled humanoid's arm points from their targets [mm], the
    synthetic reach clip's actor scaled by ``k``."""
    mo = make_clip("reach", "cmu", duration=1.0).motion
    mo = Motion(mo.joint_names, mo.parents, mo.offsets * k, mo.positions * k, mo.rotations,
                mo.fps, mo.source)  # fmt: skip
    r = retarget(mo, "humanoid", **options)
    arm = [i for i, n in enumerate(r.source_names) if "Arm" in n or "Hand" in n]
    assert len(arm) == 6
    return 1000 * float(
        np.linalg.norm(r.robot_points[:, arm] - r.keypoints[:, arm], axis=-1).mean()
    )


def test_a_robot_smaller_than_the_actor_follows_its_arm_targets_closer() -> None:
    """The targets are scaled to the robot, so without the factors an actor 2.5 times as large
    is retargeted exactly as one half as large (4.0 mm both, measured); with them its arms'
    costs grow by (1 / 0.38) ** 0.5 and the arms' points follow closer (2.2 mm)."""
    large_actor = _arm_error_mm(2.5)
    small_actor = _arm_error_mm(0.5)  # root_scale ~1.9: no factor
    assert small_actor == pytest.approx(
        _arm_error_mm(2.5, size_cost_exponents=(0.0, 0.0)), rel=1e-6
    )
    assert large_actor < 0.7 * small_actor
