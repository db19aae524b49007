"""What a batch worker's clips of one robot share instead of redoing per clip (issue 24 item
2), each giving what the per-clip computation gives."""

from __future__ import annotations

import mujoco
import pytest

from treeik.retarget import self_penetration
from treeik.retarget.quality import judged_geoms
from treeik.retarget.self_penetration import self_pairs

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


@pytest.fixture
def exclusions(monkeypatch: pytest.MonkeyPatch) -> list[int]:
    calls = [0]
    inner = self_penetration.pair_exclusion

    def counted(*args: object, **kw: object) -> str | None:
        calls[0] += 1
        return inner(*args, **kw)

    monkeypatch.setattr(self_penetration, "pair_exclusion", counted)
    return calls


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
