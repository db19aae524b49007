"""The limbs' direction costs of the retargeting QP (``RetargetSettings.limb_direction_costs``,
:func:`treeik.retarget.targets.limb_direction_term`; issue 23 item 3: limb angle mean)."""

from __future__ import annotations

import pytest

from test_automap import generate
from treeik.model import load_model
from treeik.retarget.automap import automatic_map
from treeik.retarget.pipeline import load_robot, retarget
from treeik.retarget.settings import RetargetSettings
from treeik.retarget.synth import make_clip
from treeik.retarget.targets import limb_direction_term


def test_the_term_points_the_arms_and_the_legs_of_a_cmu_map_at_their_costs() -> None:
    clip = make_clip("walk", "cmu", duration=0.2).motion
    r = retarget(clip, load_robot("humanoid"), sole_passes=0)
    term = limb_direction_term(r.model, r.map, (0.5, 0.2))
    assert term is not None and len(term.segments) == 8
    # LIMBS' order per side: thigh, shin (legs), upper arm, forearm (arms)
    assert term.costs.tolist() == [0.2, 0.2, 0.5, 0.5] * 2
    only_arms = limb_direction_term(r.model, r.map, (0.5, 0.0))
    assert only_arms is not None and len(only_arms.segments) == 4
    assert limb_direction_term(r.model, r.map, (0.0, 0.0)) is None  # 0 turns it off
    assert RetargetSettings().limb_direction_costs == (0.3, 0.15)  # on by default


@pytest.fixture(scope="module")
def small_robot(tmp_path_factory):
    """A generated humanoid (random names and proportions) and its automatic map."""
    path = tmp_path_factory.mktemp("robot") / "gen1.xml"
    path.write_text(generate(1, free=True).xml)
    model = load_model(path)
    return model, automatic_map(model, "cmu")


def test_the_costs_bring_the_limbs_nearer_the_sources_directions(small_robot) -> None:
    """On a generated humanoid's 2 s reach clip the limbs point nearer the source's with the
    costs than without them (measured: 10.4 -> 8.8 degrees at 0.3 on every limb), and the
    keypoints are followed as closely (within 10 %)."""
    model, m = small_robot
    clip = make_clip("reach", "cmu", duration=2.0).motion
    off = retarget(clip, model, m, limb_direction_costs=(0.0, 0.0)).metrics
    on = retarget(clip, model, m, limb_direction_costs=(0.3, 0.3)).metrics
    assert on["limb_angle_mean_deg"] < off["limb_angle_mean_deg"] - 1.0, (
        on["limb_angle_mean_deg"], off["limb_angle_mean_deg"])  # fmt: skip
    assert on["keypoint_rms_m"] < 1.1 * off["keypoint_rms_m"]
    assert on["limit_violations"] == 0 and on["failed_ticks"] == 0
