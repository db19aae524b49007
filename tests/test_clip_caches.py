"""What a batch worker's clips of one robot share instead of redoing per clip (issue 24 item
2), each giving what the per-clip computation gives."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from treeik.model import RobotModel
from treeik.retarget import load_motion, load_robot, retarget, self_penetration
from treeik.retarget.floor import judged_geoms
from treeik.retarget.samples import sample_clip
from treeik.retarget.self_penetration import self_pairs
from treeik.solvers import collision_pairs
from treeik.solvers.collision import CollisionSettings

#: A post and two hinged arms (random names), one arm touching the post at qpos0.
XML = """
<mujoco>
  <worldbody>
    <body name="kv_post"><geom name="kv_p" type="capsule" fromto="0 0 0 0 0 0.6" size="0.05"/>
      <body name="kv_a" pos="0 0 0.3"><joint name="kv_ja" type="hinge" axis="0 0 1"/>
        <inertial pos="0 0 0" mass="0.1" diaginertia="1e-3 1e-3 1e-3"/>
        <body name="kv_a2" pos="0.25 0 0"><joint name="kv_ja2" type="hinge" axis="0 1 0"/>
          <geom name="kv_ga" type="capsule" fromto="0 0 0 0.3 0 0" size="0.03"/>
        </body>
      </body>
      <body name="kv_b" pos="0 0 0.33"><joint name="kv_jb" type="hinge" axis="0 0 1"/>
        <inertial pos="0 0 0" mass="0.1" diaginertia="1e-3 1e-3 1e-3"/>
        <body name="kv_b2" pos="-0.2 0 0"><joint name="kv_jb2" type="hinge" axis="0 1 0"/>
          <geom name="kv_gb" type="box" size="0.15 0.03 0.03" pos="0.1 0 0"/>
        </body>
      </body>
    </body>
  </worldbody>
</mujoco>
"""


def _count_exclusions(monkeypatch: pytest.MonkeyPatch, module: object) -> list[int]:
    """``[n]``: how many times ``module``'s ``pair_exclusion`` (one rest-pose pair distance)
    runs from now on."""
    calls = [0]
    inner = module.pair_exclusion  # type: ignore[attr-defined]

    def counted(*args: object, **kw: object) -> str | None:
        calls[0] += 1
        return inner(*args, **kw)

    monkeypatch.setattr(module, "pair_exclusion", counted)
    return calls


@pytest.fixture
def exclusions(monkeypatch: pytest.MonkeyPatch) -> list[int]:
    return _count_exclusions(monkeypatch, self_penetration)


def test_a_model_s_self_penetration_pairs_are_measured_once(exclusions: list[int]) -> None:
    """The rest-pose pair distances the figure's mask comes from: once per model and rest
    pose; the same mask and exclusions again, the caller's own copy each time."""
    mj = mujoco.MjModel.from_xml_string(XML)
    geoms = judged_geoms(mj)[0]
    allowed, excluded = self_pairs(mj, geoms, mj.qpos0)
    first = exclusions[0]
    assert first == 3  # the three pairs of judged geoms
    assert any("touching at the rest pose" in r for _, _, r in excluded)
    allowed[:] = False  # the caller's copy
    again, excluded_again = self_pairs(mj, geoms, mj.qpos0)
    assert exclusions[0] == first  # nothing measured again
    assert again.sum() == 2 * (3 - len(excluded)) and excluded_again == excluded
    # Another rest pose (the touching arm flipped away) is measured, and counts that pair.
    turned = mj.qpos0.copy()
    turned[3] = 3.0
    moved, out = self_pairs(mj, geoms, turned)
    assert exclusions[0] == first + 3
    assert moved.sum() == again.sum() + 2 and len(out) == len(excluded) - 1


def test_a_worker_s_clips_choose_their_collision_pairs_once(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """Two clips onto one robot: the collision pairs (the exclusion rule's rest-pose distance
    of every candidate pair) chosen for the first clip's solver only; the second clip solved
    to the same bits as the first (same clip), with the same pairs."""
    calls = _count_exclusions(monkeypatch, collision_pairs)
    robot = load_robot("humanoid")  # a new model: no cache has met it
    motion = load_motion(sample_clip()).slice(0.0, 0.2)
    first = retarget(motion, robot)
    chosen = calls[0]
    assert chosen > 50  # the humanoid's candidate pairs
    second = retarget(motion, robot)
    assert calls[0] == chosen
    assert np.array_equal(first.qpos, second.qpos)
    assert first.collision_pairs == second.collision_pairs and len(first.collision_pairs) > 10


def test_the_kept_pair_choice_is_the_caller_s_own_copy() -> None:
    model = RobotModel(mujoco.MjModel.from_xml_string(XML), name="kv")
    settings = CollisionSettings(detection_distance=0.5)
    a = collision_pairs.select_pairs(model, settings, model.mj.qpos0)
    a.pairs.clear()
    a.dropped.append(("x", "y", "z"))
    b = collision_pairs.select_pairs(model, settings, model.mj.qpos0)
    assert b.pairs and ("x", "y", "z") not in b.dropped
    turned = model.mj.qpos0.copy()
    turned[3] = 3.0  # the box arm flipped away from the post: that pair watched too
    other = collision_pairs.select_pairs(model, settings, turned)
    assert ("kv_p", "kv_gb") in other.names and ("kv_p", "kv_gb") not in b.names


def test_a_model_changed_in_place_is_not_served_its_old_choice() -> None:
    """The caches are keyed by the model object and its placement stamp: a geom grown in place
    after the first choice (domain randomisation) is measured again, not served the pairs and
    penetration mask of the model as it was."""
    robot = load_robot("humanoid")
    settings = CollisionSettings()
    q = robot.home_q()
    before = collision_pairs.select_pairs(robot, settings, q)
    mask_before = self_pairs(robot.mj, judged_geoms(robot.mj)[0], robot.mj.qpos0)[0]
    # Every geom 60 % larger: pairs that were apart at rest now touch, so the rule drops them.
    robot.mj.geom_size[:] *= 1.6
    after = collision_pairs.select_pairs(robot, settings, q)
    mask_after = self_pairs(robot.mj, judged_geoms(robot.mj)[0], robot.mj.qpos0)[0]
    assert len(after.pairs) < len(before.pairs)
    assert mask_after.sum() < mask_before.sum()
