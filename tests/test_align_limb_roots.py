"""Alignment of the limbs' roots (treeik.retarget.align): a hip or shoulder whose robot point
is not on its trunk body's rigid frame keeps the robot's own offset from the pelvis or chest,
swung only as the source's bone swings; the limbs below hang from where the robot's trunk
puts them (issue 23 item 3: limb angles, ankles off their stops)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from test_automap import generate
from treeik.model import load_model
from treeik.retarget.align import align
from treeik.retarget.automap import automatic_map
from treeik.retarget.motion import load_motion
from treeik.retarget.pipeline import _with_points
from treeik.retarget.samples import sample_clip
from treeik.retarget.targets import rest_q

HOP = sample_clip("cmu_131_03_hop.bvh")
ROOTS = ("LeftUpLeg", "RightUpLeg", "LeftArm", "RightArm")


def _angles_deg(seed: int, tmp_path: Path) -> dict[str, float]:
    """Per limb root: the median over the clip's first 2 s of the angle between its target's
    offset from its parent's target, in the parent's target frame, and the robot's own offset
    in the rest pose [deg]."""
    path = tmp_path / f"gen{seed}.xml"
    path.write_text(generate(seed, free=True).xml)
    model = load_model(path)
    m = automatic_map(model, "cmu")
    robot = _with_points(model, m, floating=True)
    al = align(load_motion(HOP).slice(0.0, 2.0), m, robot, rest_q(robot, m))
    names = [k.source for k in m.keypoints]
    out = {}
    for name in ROOTS:
        i = names.index(name)
        p = al.parents[i]
        rest = al.rest_rotations[p].T @ (al.rest_points[i] - al.rest_points[p])
        R = al.rotations[:, p] @ np.swapaxes(al.rest_rotations[p], 0, 1)[None]  # parent's turn
        now = np.einsum("tji,tj->ti", R, al.positions[:, i] - al.positions[:, p])
        now = np.einsum("ij,tj->ti", al.rest_rotations[p].T, now)
        cos = now @ rest / (np.linalg.norm(now, axis=-1) * np.linalg.norm(rest))
        out[name] = float(np.degrees(np.median(np.arccos(np.clip(cos, -1.0, 1.0)))))
    return out


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_hips_and_shoulders_keep_the_robots_own_offsets(seed: int, tmp_path: Path) -> None:
    """Within 3 degrees of the robot's own offsets (the source's shrugs and hip swings turn
    them a little); before: the source's bone direction at the robot's length, 23-42 degrees
    off on these humanoids (a G1's shoulder targets 6 cm above its shoulders)."""
    angles = _angles_deg(seed, tmp_path)
    assert max(angles.values()) < 3.0, angles
