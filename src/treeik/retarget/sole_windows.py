"""Sole passes that re-solve only the frames they change.

A sole pass (:mod:`treeik.retarget.feet`) moves the foot targets around some frames only: the
clip is re-solved in windows around the frames whose targets moved by more than
:data:`CHANGE_TOL_M` since they were last solved, each from the last pass's configuration
:data:`LEAD_FRAMES` before its first changed frame. After a window the new trajectory is
followed on (:data:`CHUNK_FRAMES` at a time) until it is close to the old one: every DoF within
:data:`JOIN_TOL` and the feet's keypoints within :data:`FOOT_JOIN_M` (a tracker started
elsewhere comes back slowly, and the frames outside the windows keep target moves below
:data:`CHANGE_TOL_M`). From there the offset fades out onto the old trajectory over
:data:`BLEND_FRAMES` (a smoothstep), each step checked against the DoFs' speed limits: no step
where the two join. Every frame outside the windows and their blends keeps its configuration
exactly. A late pass (:mod:`treeik.retarget.passes`) keeps only the windows with a fault in
them (:func:`with_faults`).
"""

from __future__ import annotations

from collections.abc import Callable

import mujoco
import numpy as np

from treeik.model import RobotModel, frame_pose
from treeik.trajectories import smoothstep

__all__ = [
    "BLEND_FRAMES",
    "CHANGE_TOL_M",
    "CHUNK_FRAMES",
    "FOOT_JOIN_M",
    "JOIN_TOL",
    "LEAD_FRAMES",
    "changed_windows",
    "resolve",
    "velocities",
    "with_faults",
]

#: [m]: a frame is re-solved when one of its targets moved more than this since it was solved
#: (2 mm gave up 1 of the 300 near-floor foot-frames of a synthetic walk on gymnasium's humanoid).
CHANGE_TOL_M = 0.001
# A coarser tolerance saves little: on the hop clip the first pass moves the targets of 914 of
# 1,102 frames by over 1 cm on a Unitree G1 (its passes re-solve 1,023 and 991 frames; a Booster
# T1 1,027 and 1,017); 3 mm would still flag 996 and 722 of the G1's frames, and it lost
# non-skating on 4 of the probe's 10 robots (gymnasium's humanoid 94.68 -> 94.60 %, H1
# 95.14 -> 95.03, H1-2 95.29 -> 95.21, Hi 95.96 -> 95.88; one run each, 2026-12-24).
#: Frames re-solved before a window's first changed frame (from the old configuration there).
LEAD_FRAMES = 2
#: [rad] or [m] per DoF: the largest offset from the old trajectory that is blended out.
JOIN_TOL = 0.02
#: [m]: the largest offset of a foot keypoint that is blended out (over BLEND_FRAMES at
#: 120 Hz a planted foot then moves at most 2.2 cm/s: the skating figure counts 10 cm/s).
FOOT_JOIN_M = 0.003
#: Frames over which the offset from the old trajectory fades out.
BLEND_FRAMES = 24
#: Frames a window is followed on by, per call, while the trajectories are still apart (the
#: frames past the join found in them are dropped: at 24, up to 23 solved for nothing per
#: window; hop clip: an H1's late pass followed 449 frames at 24, 402 at 8).
CHUNK_FRAMES = 8

#: ``follow(a, b, q)``: frames ``a`` to ``b - 1`` solved from ``q`` (frame ``a - 1``'s).
Follow = Callable[[int, int, np.ndarray], np.ndarray]

# Not done: re-solving a pass with the upper limbs held on the last pass's trajectory (a pass
# changes only the feet's and knees' targets), the pairs only they move apart then not measured
# (branch legs, 4db6bac, reverted; hop clip, 2026-12-25 11:00-11:22 UTC, load 4-8). Few pairs
# go: per measurement 2.4 of the 5.4 pairs within the detection distance on a Unitree G1, 1.4 of
# 5.6 on an H1, 1.1 of 3.2 on a Booster T1 (the kept distances alone skip none of them: a held
# limb still moves from frame to frame, and a pair within the detection distance is measured
# every tick), and equal bounds made daqp's held-bounds start run on 1,976 of 2,120 solves
# without sparing the full solves (+0.23 s of the G1's passes, profiled). A held hand is beside
# a hip for most of the clip and the legs had to give way: held every tick, ToddlerBot's chatter
# 0 -> 11 frames, limb angle 7.98 -> 9.01 deg, non-skating 96.00 -> 94.07 %. Released in ticks
# with a hand-vs-leg pair within 1 cm of its minimum (2,601 of the T1's 3,094 ticks, ~2/3 of
# the G1's), every probe target held, but the loop's CPU rose (medians of 3 interleaved runs:
# G1 1.36 -> 1.74 s, H1 1.66 -> 2.40, T1 1.87 -> 2.45).


def changed_windows(moved: np.ndarray, lead: int = LEAD_FRAMES) -> list[tuple[int, int]]:
    """``[(a, b), ...]`` the frames to re-solve: each run of True frames of ``moved`` ``(T,)``,
    started ``lead`` frames earlier (not before frame 0), runs that then overlap merged."""
    out: list[tuple[int, int]] = []
    d = np.diff(np.concatenate([[0], moved.astype(np.int8), [0]]))
    for a, b in zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1), strict=True):
        a = max(0, int(a) - lead)
        if out and a <= out[-1][1]:
            out[-1] = (out[-1][0], int(b))
        else:
            out.append((a, int(b)))
    return out


def with_faults(
    windows: list[tuple[int, int]], faults: np.ndarray
) -> tuple[list[tuple[int, int]], list[tuple[int, int]]]:
    """``windows`` split into those with a frame of ``faults`` ``(T,)`` in them and the others."""
    kept: list[tuple[int, int]] = []
    left: list[tuple[int, int]] = []
    for a, b in windows:
        (kept if faults[a:b].any() else left).append((a, b))
    return kept, left


def velocities(robot: RobotModel, q0: np.ndarray, q1: np.ndarray, dt: float) -> np.ndarray:
    """``(N, nv)`` the tangent velocity from each row of ``q0`` to ``q1`` over ``dt`` [s]."""
    out = np.empty((q0.shape[0], robot.nv))
    for i in range(q0.shape[0]):
        mujoco.mj_differentiatePos(robot.mj, out[i], dt, q0[i], q1[i])
    return out


def resolve(
    robot: RobotModel,
    old: np.ndarray,
    windows: list[tuple[int, int]],
    follow: Follow,
    first: Callable[[], np.ndarray],
    speed: np.ndarray,
    fps: float,
    feet: list[str],
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The clip ``old`` ``(T, nq)`` re-solved in ``windows`` (module docstring).

    Args:
        robot: the robot solved.
        old: the last pass's configurations.
        windows: from :func:`changed_windows`.
        follow: the tracker over a range of frames.
        first: frame 0's configuration (its static solve), for a window at the clip's start.
        speed: ``(nv,)`` each DoF's speed limit [rad]/[s] or [m]/[s].
        fps: frames per second.
        feet: the robot frames of the feet's keypoints.

    Returns:
        The new ``(T, nq)`` configurations, ``(T,)`` which frames were solved, and ``(T,)``
        which were changed (solved or blended).
    """
    T = old.shape[0]
    new = old.copy()
    solved = np.zeros(T, dtype=bool)
    changed = np.zeros(T, dtype=bool)
    fk = _Feet(robot, feet)
    k = 0
    while k < len(windows):
        a, end = windows[k]
        if a == 0:
            new[0] = first()
            solved[0] = True
            a = 1
        e, scan = a, end - 1  # solved up to e; the join is looked for from frame scan on
        while True:
            if e < end:
                new[e:end] = follow(e, end, new[e - 1])
                solved[e:end] = True
                e = end
            while k + 1 < len(windows) and windows[k + 1][0] <= e + BLEND_FRAMES:
                k += 1  # the next window starts inside the frames solved or blended: one window
                end = max(end, windows[k][1])
                scan = end - 1
            if e < end:
                continue
            t = _join(robot, new, old, scan, e, speed, fps, fk)
            if t is not None:  # from t on: the blend, then the old frames
                new[t + 1 : e] = old[t + 1 : e]
                solved[t + 1 : e] = False
                _blend(robot, new, old, t)
                changed[t + 1 : t + 1 + BLEND_FRAMES] = True
                break
            if e >= T:
                break
            scan, end = e, min(T, e + CHUNK_FRAMES)
        k += 1
    changed |= solved
    return new, solved, changed


class _Feet:
    """World positions of the feet's keypoints at many configurations (one MjData)."""

    def __init__(self, robot: RobotModel, feet: list[str]):
        self.mj, self.data = robot.mj, mujoco.MjData(robot.mj)
        self.frames = [robot.frame(f) for f in feet]

    def __call__(self, Q: np.ndarray) -> np.ndarray:
        out = np.zeros((Q.shape[0], len(self.frames), 3))
        for i, q in enumerate(Q):
            self.data.qpos[:] = q
            mujoco.mj_kinematics(self.mj, self.data)
            for j, f in enumerate(self.frames):
                out[i, j] = frame_pose(self.data, f)[:3, 3]
        return out


def _join(
    robot: RobotModel, new: np.ndarray, old: np.ndarray, scan: int, e: int, speed: np.ndarray,
    fps: float, fk: _Feet,
) -> int | None:  # fmt: skip
    """The first frame ``t`` in ``scan .. e - 1`` close enough to the old trajectory to blend
    onto it within the speed limits (module docstring), or None."""
    hi = min(e, new.shape[0] - 1 - BLEND_FRAMES)  # a blend needs its frames and one old after
    if hi <= scan:
        return None
    off = np.abs(velocities(robot, new[scan:hi], old[scan:hi], 1.0)).max(axis=1)
    ok = np.flatnonzero(off <= JOIN_TOL)
    if not ok.size:
        return None
    rows = scan + ok
    foot = np.linalg.norm(fk(new[rows]) - fk(old[rows]), axis=-1).max(axis=1)
    for t in rows[foot <= FOOT_JOIN_M]:
        trial = old[t : t + BLEND_FRAMES + 2].copy()  # t, its blend, the first old frame
        trial[0] = new[t]
        _blend(robot, trial, old[t : t + BLEND_FRAMES + 2], 0)
        step = velocities(robot, trial[:-1], trial[1:], 1.0 / fps)
        if np.all(np.abs(step) <= speed * (1.0 + 1e-9)):
            return int(t)
    return None


def _blend(robot: RobotModel, new: np.ndarray, old: np.ndarray, t: int) -> None:
    """Frames ``t + 1 .. t + BLEND_FRAMES`` of ``new``: the old ones plus frame ``t``'s offset
    from the old trajectory, faded out by a smoothstep (in place)."""
    d = velocities(robot, old[t : t + 1], new[t : t + 1], 1.0)[0]
    w = 1.0 - smoothstep(np.arange(1, BLEND_FRAMES + 1) / (BLEND_FRAMES + 1))
    for i, wi in enumerate(w, start=t + 1):
        q = old[i].copy()
        mujoco.mj_integratePos(robot.mj, q, d, wi)
        new[i] = q
