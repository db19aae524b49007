"""A heading-only orientation target (a map keypoint's ``heading = true``,
treeik.retarget.targets.heading_only): the target keeps the source joint's turn about the
vertical and the rest pose's pitch and roll, so a pelvis with no waist pitch joint above it
faces the way the source's hips do without being pulled between the hips and the upper spine."""

from __future__ import annotations

from pathlib import Path

import mujoco
import numpy as np
import pytest
import tomllib

from conftest import assert_one_line_error
from test_automap import _write, generate
from treeik import load_model
from treeik.retarget.automap import map_text
from treeik.retarget.mapping import MapError, parse_map
from treeik.retarget.motion import load_motion
from treeik.retarget.pipeline import retarget
from treeik.retarget.samples import sample_clip
from treeik.retarget.targets import heading_only
from treeik.rotations import axis_angle_to_matrix

HOP = sample_clip("cmu_131_03_hop.bvh")  # 9.2 s at 120 Hz, turns and hops


def _about(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    return axis_angle_to_matrix(np.broadcast_to(axis, (angle.size, 3)), angle)


def test_heading_only_keeps_the_turn_about_the_vertical_and_the_rest_tilt() -> None:
    """A rest orientation tilted about a horizontal axis after a turn ψ about z: the target is
    the rest one turned by ψ, whatever the tilt (to rounding)."""
    rng = np.random.default_rng(3)
    T = 200
    rest = _about(rng.normal(size=3), rng.uniform(-np.pi, np.pi, 1))[0]
    psi = rng.uniform(-np.pi + 1e-3, np.pi - 1e-3, T)
    horizontal = np.c_[rng.normal(size=(T, 2)), np.zeros(T)]
    tilt = axis_angle_to_matrix(horizontal, rng.uniform(-1.2, 1.2, T))
    turned = _about(np.array([0.0, 0.0, 1.0]), psi)
    out = heading_only(tilt @ turned @ rest, rest)
    np.testing.assert_allclose(out, turned @ rest, atol=1e-12)
    np.testing.assert_allclose(heading_only(turned @ rest, rest), turned @ rest, atol=1e-12)


def test_a_heading_that_is_not_a_boolean_is_one_clear_error() -> None:
    row = {"frame": "torso", "source": "Hips", "orientation_cost": 0.3, "heading": "yes"}
    assert_one_line_error(
        MapError, lambda: parse_map({"keypoints": [row]}, "m.toml"), "keypoints[0].heading",
        "true or false",
    )  # fmt: skip


def test_a_heading_without_orientation_cost_is_one_clear_error() -> None:
    """``heading = true`` on a position-only keypoint would do nothing: refused."""
    row = {"frame": "torso", "source": "Hips", "heading": True}
    assert_one_line_error(
        MapError, lambda: parse_map({"keypoints": [row]}, "m.toml"), "keypoints[0].heading",
        "orientation_cost > 0",
    )  # fmt: skip


def _hip_line_error_deg(r) -> np.ndarray:
    """Per frame, the robot's hip line's heading off the scaled source's [deg]."""
    names = list(r.source_names)
    a, b = names.index("LeftUpLeg"), names.index("RightUpLeg")

    def heading(P: np.ndarray) -> np.ndarray:
        d = P[:, a, :2] - P[:, b, :2]
        return np.arctan2(d[:, 1], d[:, 0])

    return np.degrees(
        np.abs(np.angle(np.exp(1j * (heading(r.robot_points) - heading(r.keypoints)))))
    )


@pytest.mark.parametrize("seed", [6, 10, 13])
def test_a_pelvis_without_waist_pitch_follows_the_hips_heading(seed: int, tmp_path: Path) -> None:
    """A generated humanoid whose waist has no pitch hinge: the automatic map gives its pelvis
    a position target only, and on the hop clip its hip line turned off the source's by
    7.5-24.6° on average (seeds 6, 10, 13); with the pelvis's heading at 0.3 [cost]/[rad]
    4.3-5.5°, within the joint limits."""
    gen = generate(seed, free=True)
    torso = mujoco.MjSpec.from_string(gen.xml).body(gen.expected["chest"][0])
    assert not any(abs(float(np.asarray(j.axis) @ [0.0, 1.0, 0.0])) > 0.99 for j in torso.joints)
    model = load_model(str(_write(tmp_path, gen, f"g{seed}")))
    data = tomllib.loads(map_text(model, "cmu"))
    pelvis = data["keypoints"][0]
    assert pelvis["source"] == "Hips" and "orientation_cost" not in pelvis
    free = parse_map(data, "automatic map")
    pelvis.update(orientation_cost=0.3, heading=True)
    headed = parse_map(data, "heading map")
    motion = load_motion(HOP)
    before = _hip_line_error_deg(retarget(motion, model, free))
    done = retarget(motion, model, headed)
    after = _hip_line_error_deg(done)
    assert done.metrics["limit_violations"] == 0
    assert after.mean() < 0.8 * before.mean() and after.mean() < 7.0, (before.mean(), after.mean())
