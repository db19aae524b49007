"""The limbs' directions under the automatic map: the shoulders, the upper arms' roots, are
targets of their own, not scaling points placed by the chest's pose (a Booster T1's trunk pose
put its shoulders 2-3 cm off and its upper arms 8.5 degrees off the source's on the hop clip)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

from test_automap import CLIP, _write, generate
from treeik import load_model
from treeik.retarget.automap import automatic_map
from treeik.retarget.mapping import RetargetMap


def _upper_arms(metrics: dict) -> float:
    each = metrics["limb_angle_mean_each_deg"]
    return 0.5 * (each["left_upper_arm"] + each["right_upper_arm"])


def _shoulders_as_scaling_points(m: RetargetMap) -> RetargetMap:
    """``m`` with the shoulders placed by the chest's pose alone (position cost 0)."""
    kps = tuple(
        dataclasses.replace(k, position_cost=0.0) if k.source in ("LeftArm", "RightArm") else k
        for k in m.keypoints
    )
    return dataclasses.replace(m, keypoints=kps)


@pytest.mark.parametrize("seed", range(4))
def test_shoulder_targets_keep_the_upper_arms_on_the_sources_direction(
    seed: int, tmp_path: Path
) -> None:
    """The CMU walk onto generated humanoids (random names and proportions, some with a trunk
    that cannot pitch, as a T1's): the upper arms follow the source's directions at least 10 %
    closer than with the shoulders as scaling points only (measured on seeds 0-7: 3.9-7.8
    against 4.8-8.9 degrees, 12-18 % closer), and the limbs as a whole follow closer too."""
    from treeik.retarget.motion import load_motion
    from treeik.retarget.pipeline import retarget

    model = load_model(_write(tmp_path, generate(seed, free=True, yaw=0.0)))
    m = automatic_map(model, "cmu")
    shoulders = [k for k in m.keypoints if k.source in ("LeftArm", "RightArm")]
    assert len(shoulders) == 2 and all(k.position_cost > 0 for k in shoulders)
    motion = load_motion(CLIP)
    auto = retarget(motion, model, m).metrics
    scaled_only = retarget(motion, model, _shoulders_as_scaling_points(m)).metrics
    assert _upper_arms(auto) <= 0.9 * _upper_arms(scaled_only), (auto, scaled_only)
    assert auto["limb_angle_mean_deg"] < scaled_only["limb_angle_mean_deg"]
    assert auto["limit_violations"] == 0
