"""The retargeting loop's fast path: a clip's targets as one checked array track
(:func:`~treeik.solvers.base.pose_track`) fed to :meth:`QPSolver.follow`, which must tick
exactly as :meth:`QPSolver.step` does with the same targets as objects; bad tracks refused."""

from __future__ import annotations

import json
import re
import subprocess
import sys

import mujoco
import numpy as np
import pytest

from treeik.errors import FrameNotFoundError, SolverError, TargetError
from treeik.model import load_model, wxyz_to_rotation
from treeik.retarget.samples import sample_clip
from treeik.solvers.base import Target, pose_track
from treeik.solvers.qp import QPSolver

FRAMES = ("left_hand", "right_hand", "left_foot", "right_foot", "torso")


@pytest.fixture(scope="module")
def robot():
    return load_model("humanoid")


def _track_rows(robot, T: int = 24) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Poses of FRAMES along a smooth random joint path, costs mixing every case: oriented,
    position-only (orientation cost 0) and a column with both costs 0 on some ticks."""
    rng = np.random.default_rng(7)
    lo, hi = robot.lower_upper()
    q0 = np.clip(robot.home_q(), lo, hi)
    data = mujoco.MjData(robot.mj)
    poses = np.zeros((T, len(FRAMES), 7))
    drift = rng.normal(0.0, 0.02, robot.nq)
    drift[:7] = 0.0
    for t in range(T):
        data.qpos[:] = np.clip(q0 + drift * t, lo, hi)
        mujoco.mj_kinematics(robot.mj, data)
        for i, f in enumerate(FRAMES):
            fr = robot.frame(f)
            xmat = data.site_xmat[fr.id] if fr.kind == "site" else data.xmat[fr.id]
            xpos = data.site_xpos[fr.id] if fr.kind == "site" else data.xpos[fr.id]
            mujoco.mju_mat2Quat(poses[t, i, :4], xmat)
            poses[t, i, 4:] = xpos + 0.01
    pc = np.tile([1.0, 1.0, 2.0, 2.0, 0.5], (T, 1))
    oc = np.tile([0.3, 0.0, 0.5, 0.5, 0.2], (T, 1))
    oc[::3, 2] = 0.0  # a foot position-only on some ticks
    pc[5:9, 4], oc[5:9, 4] = 0.0, 0.0  # the torso without any cost for a while
    return poses, pc, oc


def test_follow_ticks_exactly_as_step_with_target_objects(robot):
    poses, pc, oc = _track_rows(robot)
    q0 = np.clip(robot.home_q(), *robot.lower_upper())
    solver = QPSolver(robot, dt=1 / 120, velocity_limits=15.0, posture_cost=1e-2, damping=1e-3)
    track = pose_track(robot, FRAMES, poses, pc, oc)
    fast = solver.follow(track, q0, 1 / 240, ticks_per_pose=2)

    ref_solver = QPSolver(robot, dt=1 / 120, velocity_limits=15.0, posture_cost=1e-2, damping=1e-3)
    q, ref = q0.copy(), np.empty_like(fast)
    for t in range(len(track)):
        targets = []
        for i, f in enumerate(FRAMES):
            if pc[t, i] == 0 and oc[t, i] == 0:
                continue
            H = np.eye(4)
            H[:3, :3], H[:3, 3] = wxyz_to_rotation(poses[t, i, :4]), poses[t, i, 4:]
            targets.append(Target(f, H, oc[t, i] == 0, pc[t, i], oc[t, i]))
        for _ in range(2):
            q = ref_solver.step(q, targets, 1 / 240)
        ref[t] = q
    assert np.isfinite(fast).all()
    assert np.abs(fast - ref).max() < 1e-9
    assert np.abs(fast[-1] - q0).max() > 0.05  # it moved: the comparison is not of two rests
    # Slices are checked tracks too, and a slice continues where the whole left off.
    assert len(track[3:]) == len(track) - 3
    again = QPSolver(robot, dt=1 / 120, velocity_limits=15.0, posture_cost=1e-2, damping=1e-3)
    head = again.follow(track[:10], q0, 1 / 240, ticks_per_pose=2)
    tail = again.follow(track[10:], head[-1], 1 / 240, ticks_per_pose=2)
    assert np.abs(np.vstack([head, tail]) - fast).max() < 1e-9


def _bad(robot, case: str):
    poses, pc, oc = _track_rows(robot, 4)
    frames = list(FRAMES)
    if case == "nan":
        poses[2, 1, 5] = np.nan
    elif case == "quat":
        poses[1, 0, :4] *= 1.1
    elif case == "cost":
        pc[3, 2] = -1.0
    elif case == "shape":
        poses = poses[:, :3]
    elif case == "twice":
        frames[1] = frames[0]
    elif case == "com":
        frames[4] = "com"
    elif case == "frame":
        frames[4] = "left_ankle"
    return frames, poses, pc, oc


@pytest.mark.parametrize(
    ("case", "error", "says"),
    [
        ("nan", TargetError, "'right_hand' at tick 2: has non-finite values"),
        ("quat", TargetError, "'left_hand' at tick 1: quaternion is not unit"),
        ("cost", TargetError, "position_cost of frame 'left_foot' at tick 3"),
        ("shape", TargetError, "must be (T >= 1, 5, 7)"),
        ("twice", TargetError, "frame 'left_hand' has two columns"),
        ("com", TargetError, "no 'com' column"),
        ("frame", FrameNotFoundError, "left_ankle"),
    ],
)
def test_a_bad_track_is_refused_by_name(robot, case, error, says):
    frames, poses, pc, oc = _bad(robot, case)
    with pytest.raises(error) as info:
        pose_track(robot, frames, poses, pc, oc)
    assert says in str(info.value)


def test_follow_refuses_what_is_not_a_checked_track(robot):
    solver = QPSolver(robot)
    poses, pc, oc = _track_rows(robot, 3)
    with pytest.raises(SolverError, match="needs a PoseTrack"):
        solver.follow(poses, robot.home_q())  # type: ignore[arg-type]
    track = pose_track(robot, FRAMES, poses, pc, oc)
    with pytest.raises(SolverError, match=r"out must be \(3, "):
        solver.follow(track, robot.home_q(), out=np.zeros((2, robot.nq)))
    assert not track.wxyz_xyz.flags.writeable and not track.position_cost.flags.writeable


def test_retarget_reports_the_loop_rate_apart_from_its_start_up(tmp_path):
    """`treeik retarget` in a new process: the printed rate is the loop's after its first
    frame, the first frame (static solve, compiled kernels' load) reported apart as start-up;
    metrics.json has both (issue 25, item 12: 505 frames/s printed, the load counted in)."""
    clip = sample_clip()
    out = tmp_path / "walk"
    # Collision off: with it the first frame is reached by frame ticks, not the static solve
    # whose message this test reads.
    argv = ["retarget", str(clip), "--robot", "humanoid", "--out", str(out), "--no-plots",
            "--no-collision"]  # fmt: skip
    proc = subprocess.run(
        [sys.executable, "-m", "treeik", *argv],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr
    head = proc.stdout.splitlines()[0]
    found = re.search(
        r": solved (\d+) frames in ([\d.e-]+) s \(([\d,]+) frames/s\) after ([\d.e-]+) s "
        r"start-up \(first-frame solve \+ compile load\)$",
        head,
    )
    assert found, head
    m = json.loads((out / "metrics.json").read_text())
    assert int(found[1]) == m["frames"] - 1 == 119
    assert m["startup_s"] + m["track_s"] == pytest.approx(m["solve_s"], abs=1e-12)
    assert m["startup_s"] == m["first_frame"]["time_s"]
    assert m["track_frames_per_s"] == pytest.approx((m["frames"] - 1) / m["track_s"])
    assert int(found[3].replace(",", "")) == round(m["track_frames_per_s"])
    assert float(found[2]) == pytest.approx(m["track_s"], rel=1e-2)
    assert float(found[4]) == pytest.approx(m["startup_s"], rel=1e-2)
    # The first frame's stall is its usual end, said as such (issue 25, item 14: it read as
    # "converged false, stalled").
    first = m["first_frame"]
    assert first["result"] == "best fit" and first["converged"] is False
    assert first["message"].startswith("best fit (the usual start:"), first["message"]
    # The start-up is not in the printed rate: a frame after the first is far cheaper.
    # (per frame, with a 100x margin: the host is shared, so no total time is compared)
    assert m["track_s"] / (m["frames"] - 1) < m["startup_s"]
    assert m["track_frames_per_s"] > m["frames_per_s"]
