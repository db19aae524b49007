"""Feet kept within their ankles' reach (issue 23 item 3: ankles off their limits, without the
QP's limit margin): :func:`~treeik.retarget.targets.reachable_feet` turns a foot's orientation
target into what its ankle hinges can reach given the leg's targets, and
:func:`~treeik.retarget.targets.swinging_feet` gives a swinging foot the roll its ankle has at
rest. On a generated humanoid with hips wider than the source's and ankle rolls of ±0.2 rad,
whose ankles the targets used to pin to their stops."""

from __future__ import annotations

import math
from pathlib import Path

import mujoco
import numpy as np
import pytest

import treeik.retarget.pipeline as pipeline
from _humanoids import Names, humanoid_xml, rolled_box_ankle
from treeik.model import RobotModel
from treeik.retarget.align import point_frames, robot_points
from treeik.retarget.motion import load_motion
from treeik.retarget.samples import sample_clip

ROLL = 0.2  # [rad]: the ankle roll's range, each way (a G1's is 0.26)


def _humanoid(seed: int, roll: float = ROLL) -> str:
    """A 1.3 m humanoid MJCF with random link names, hips 0.3 m apart (a CMU actor's scaled to
    it: ~0.2 m), box feet on ankle pitch then roll hinges of ±``roll``."""
    names = Names(np.random.default_rng(seed), "L")
    ankle = rolled_box_ankle(names, roll)

    def forearm() -> str:
        return f"""
            <geom type="capsule" fromto="0 0 -0.03 0 0 -0.22" size="0.03"/>
            <body name="{names()}" pos="0 0 -0.25">
              <geom type="sphere" size="0.035"/>
            </body>"""

    return humanoid_xml(f"wide_hips_{seed}", names, hip_y=0.15, pelvis_half_width=0.19,
                        ankle=ankle, forearm=forearm)  # fmt: skip


def _roll_at_stop_frames(robot: RobotModel, qpos: np.ndarray) -> int:
    """Frames where an ankle roll (a hinge of range 2·ROLL) is within 2 % of a stop."""
    mj = robot.mj
    bad = np.zeros(qpos.shape[0], dtype=bool)
    for j in range(mj.njnt):
        lo, hi = mj.jnt_range[j]
        if mj.jnt_type[j] == mujoco.mjtJoint.mjJNT_HINGE and np.isclose(hi - lo, 2 * ROLL):
            x = qpos[:, mj.jnt_qposadr[j]]
            band = 0.02 * (hi - lo)
            bad |= (x < lo + band) | (x > hi - band)
    return int(bad.sum())


def test_narrow_ankle_rolls_leave_their_stops_without_the_limit_margin(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    """The hop clip (1,102 frames at 120 Hz) with the QP's limit margin at 0: the ankle rolls
    within 2 % of a stop in at most 30 % of the frames (measured 230 frames, 21 %; before: 597,
    54 %: the level planted foot under the source's leaned shin, the swinging foot's free
    roll)."""
    monkeypatch.setattr(pipeline, "LIMIT_MARGIN_SHARE", 0.0)
    path = tmp_path / "wide.xml"
    path.write_text(_humanoid(3), encoding="utf-8")
    motion = load_motion(sample_clip("cmu_131_03_hop.bvh"))
    res = pipeline.retarget(motion, str(path), collision=None)
    frames = _roll_at_stop_frames(res.model, res.qpos)
    assert frames <= 0.3 * res.qpos.shape[0], frames


def _azimuth(knee: np.ndarray, ankle: np.ndarray, toe: np.ndarray, n: np.ndarray) -> np.ndarray:
    """``(T,)`` the toe's turn about the shin (ankle → knee) off the plane of the shin and
    the knee's axis ``n`` ``(T, 3)`` [rad]."""
    u = knee - ankle
    u /= np.linalg.norm(u, axis=-1, keepdims=True)
    n = n / np.linalg.norm(n, axis=-1, keepdims=True)
    d = toe - ankle
    return np.arctan2(np.einsum("ti,ti->t", d, n), np.einsum("ti,ti->t", d, np.cross(n, u)))


def test_a_swinging_toe_target_stays_within_what_its_ankle_roll_reaches(tmp_path: Path) -> None:
    """The hop clip onto the generated humanoid with ±15° ankle rolls (an H1-2's): in the
    frames a foot swings, clear of its contacts' blends and with its knee bent 15° or more,
    the toe target turns off the knee's plane (about the shin) by at most what the foot
    rolled to a stop turns its toe point (5.8°), 1° allowed for the sole passes' shifts, in
    95 % of them (measured 4.6 / 4.7°; before: 22.3 / 31.5°, the actor's foot turned out of
    its knee's plane), and the rolls are within 2 % of a stop in at most 1 % of those frames
    (measured 0 / 0 of 153 / 481; before: 0 / 7)."""
    roll = math.radians(15.0)
    path = tmp_path / "narrow.xml"
    path.write_text(_humanoid(3, roll), encoding="utf-8")
    motion = load_motion(sample_clip("cmu_131_03_hop.bvh"))
    res = pipeline.retarget(motion, str(path), collision=None)
    mj, src = res.model.mj, list(res.source_names)
    frames = point_frames(res.map)
    rolls = [j for j in range(mj.njnt) if np.isclose(np.ptp(mj.jnt_range[j]), 2 * roll)]
    assert len(rolls) == 2
    blend = round(0.1 * res.fps)  # the contacts' default blend, 0.1 s
    for side in ("Left", "Right"):
        h, k, a, t = (src.index(f"{side}{n}") for n in ("UpLeg", "Leg", "Foot", "ToeBase"))
        # The toe point's turn about the rest shin (the rest leg straight, facing +x) with the
        # foot rolled to either stop.
        j = next(j for j in rolls if res.model.frame_body(frames[a]) == mj.jnt_bodyid[j])
        q = res.model.qpos0.copy()
        at = []
        for x in (0.0, *mj.jnt_range[j]):
            q[mj.jnt_qposadr[j]] = x
            at.append(robot_points(res.model, frames, q)[0][[k, a, t]])
        rest = _azimuth(*np.array(at).transpose(1, 0, 2), np.array([[0.0, 1.0, 0.0]]))
        stop = float(np.abs(rest[1:] - rest[0]).max())
        down = res.contacts[:, [a, t]].any(axis=1)
        near = np.convolve(down, np.ones(2 * blend + 1), mode="same") > 0
        P = res.keypoints
        axis = np.cross(P[:, k] - P[:, h], P[:, a] - P[:, k])  # the knee's
        psi = _azimuth(P[:, k], P[:, a], P[:, t], axis)
        thigh, shin = (np.linalg.norm(P[:, x] - P[:, y], axis=-1) for x, y in ((k, h), (a, k)))
        bend = np.linalg.norm(axis, axis=-1) / (thigh * shin)  # the knee bend's sine
        swing = ~near & (bend >= math.sin(math.radians(15.0)))
        assert swing.sum() > 100, swing.sum()
        p95 = float(np.percentile(np.abs(psi[swing] - rest[0]), 95))
        assert p95 <= stop + math.radians(1.0), (math.degrees(p95), math.degrees(stop))
        x, (lo, hi) = res.qpos[:, mj.jnt_qposadr[j]], mj.jnt_range[j]
        on_stop = (x < lo + 0.02 * (hi - lo)) | (x > hi - 0.02 * (hi - lo))
        assert (on_stop & swing).sum() <= 0.01 * swing.sum(), (on_stop & swing).sum()
