"""Knee targets solved on the robot's leg (treeik.retarget.align.leg_reach, steady_bend): an
ankle target past the leg's reach no longer snaps the knee onto the hip-ankle line, and a
straight source leg does not swing the knee sideways (issue 23 item 3: chatter, knees off
their stops)."""

from __future__ import annotations

import numpy as np

from treeik.retarget.align import KNEE_MIN_FLEX, leg_reach, steady_bend
from treeik.retarget.motion import load_motion
from treeik.retarget.pipeline import _with_points, load_robot, resolve_map
from treeik.retarget.prepare import prepare as _prepare
from treeik.retarget.samples import sample_clip
from treeik.retarget.settings import settings_from

L1, L2 = 0.42, 0.38  # [m]


def _knee_offset(d: np.ndarray) -> np.ndarray:
    """The knee's distance from the hip-ankle line for hip-ankle distances ``d`` [m]."""
    a = (L1 * L1 - L2 * L2 + d * d) / (2 * d)
    return np.sqrt(np.maximum(L1 * L1 - a * a, 0.0))


def test_the_reach_eases_toward_a_bent_knee_and_never_past_it() -> None:
    """Below the ease point the reach is the distance itself; above it, it rises smoothly
    (slope at most 1, no kink) to the reach of a knee bent KNEE_MIN_FLEX, never beyond; the
    knee's offset then changes at most ~3x as fast as the distance (straight-leg clipping:
    unbounded, and a straight knee on its stop)."""
    d = np.linspace(0.3, 1.2 * (L1 + L2), 20001)
    r = leg_reach(d, L1, L2)
    far = np.sqrt(L1 * L1 + L2 * L2 + 2 * L1 * L2 * np.cos(KNEE_MIN_FLEX))
    assert r.max() < far and np.all(np.diff(r) >= 0)
    slope = np.diff(r) / np.diff(d)
    assert slope.max() <= 1 + 1e-9 and np.abs(np.diff(slope)).max() < 1e-2  # C1
    assert np.array_equal(r[d < 0.6], d[d < 0.6])
    rate = np.abs(np.diff(_knee_offset(r)) / np.diff(d))
    assert rate.max() < 3.5, rate.max()
    clipped = np.clip(d, abs(L1 - L2) + 1e-9, L1 + L2 - 1e-9)  # the old rule
    assert np.abs(np.diff(_knee_offset(clipped)) / np.diff(d)).max() > 50


def test_a_vanishing_bend_turns_toward_the_foot() -> None:
    """The scaled knee's offset shrinking to noise (a straight source leg) is made up to the
    hold length along the foot's forward (normal to the leg); a clear offset is left alone
    (made normal to the leg); without a foot direction nothing is added."""
    T = 50
    u = np.tile([0.0, 0.0, -1.0], (T, 1))
    w = np.zeros((T, 3))
    w[:, 0] = np.linspace(0.1, 0.0, T)  # forward, shrinking to nothing
    w[30:, 1] = 1e-4 * np.sin(np.arange(T - 30) * 2.0)  # then sideways noise
    w[:, 2] = 0.05  # along the leg: removed
    forward = np.tile([0.2, 0.01, -0.03], (T, 1))  # ankle to toe
    out = steady_bend(w, u, L1, forward)
    hold = 0.1 * L1
    good = np.linalg.norm(w[:, :2], axis=-1) >= hold
    assert np.allclose(out[good], w[good] * [1, 1, 0], atol=1e-15)
    n = np.linalg.norm(out, axis=-1)
    assert n[~good].min() >= hold - 1e-4 and np.abs(out[:, 2]).max() < 1e-15
    assert (out[~good, 0] / n[~good]).min() > 0.99  # forward, not swung sideways
    assert np.allclose(steady_bend(w, u, L1, None), w * [1, 1, 0], atol=1e-15)


def test_the_bundled_humanoids_knee_targets_do_not_jump_on_the_hop_clip() -> None:
    """The knee targets' accelerations over the hop clip: at most 300 m/s² and 80 at the
    99th percentile (measured 249 and 64; before: 524 and 115, the knees snapping onto the
    hip-ankle line where a planted ankle was past the leg's reach; the hips' are 35)."""
    motion = load_motion(sample_clip("cmu_131_03_hop.bvh"))
    model = load_robot("humanoid")
    m = resolve_map(None, model, motion.joint_names, motion.source)
    robot = _with_points(model, m, floating=True)
    clip = _prepare(motion, m, robot, settings_from(None, {"collision": None}))
    names = [k.source for k in m.keypoints]
    knees = [names.index("LeftLeg"), names.index("RightLeg")]
    acc = np.linalg.norm(np.diff(clip.positions[:, knees], 2, axis=0), axis=-1) * motion.fps**2
    assert acc.max() < 300 and np.percentile(acc, 99) < 80, (acc.max(), np.percentile(acc, 99))
