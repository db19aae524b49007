"""``joint_speeds`` with every frame's floating-base turn applied at once (issue 24 item 2):
MuJoCo's tangent per frame step, the free joint's linear part in the base frame at the earlier
frame, as one frame at a time computes it."""

from __future__ import annotations

import mujoco
import numpy as np

from treeik.bench.problems import random_q
from treeik.model import wxyz_to_rotation
from treeik.retarget import load_robot
from treeik.retarget.metrics import joint_speeds


def test_joint_speeds_equal_one_frame_at_a_time() -> None:
    robot = load_robot("humanoid")
    rng = np.random.default_rng(2)
    qpos = np.array([random_q(robot, rng) for _ in range(50)])
    fps = 120.0
    free = next(j for j in robot.joints if j.type == "free")
    qa, da = free.qpos_adr, free.dof_adr
    qpos[:, qa : qa + 3] = np.cumsum(rng.normal(scale=0.01, size=(50, 3)), axis=0)
    quat = np.array([1.0, 0.0, 0.0, 0.0]) + np.cumsum(rng.normal(scale=0.05, size=(50, 4)), axis=0)
    qpos[:, qa + 3 : qa + 7] = quat / np.linalg.norm(quat, axis=1, keepdims=True)
    want = np.zeros((49, robot.nv))
    for t in range(49):
        mujoco.mj_differentiatePos(robot.mj, want[t], 1.0 / fps, qpos[t], qpos[t + 1])
        want[t, da : da + 3] = wxyz_to_rotation(qpos[t, qa + 3 : qa + 7]).T @ want[t, da : da + 3]
    got = joint_speeds(robot, qpos, fps)
    assert np.abs(got - want).max() <= 1e-12 * np.abs(want).max()
    assert (
        np.abs(got[:, da : da + 3] - (qpos[1:, qa : qa + 3] - qpos[:-1, qa : qa + 3]) * fps).max()
        > 1.0
    )
    assert joint_speeds(robot, qpos[:1], fps).shape == (0, robot.nv)
