"""Motion input and output: BVH (a real CMU clip and the procedural clips), keypoint npz files,
the procedural clips' ground truth, and bad input (one line naming file, line or key, reason)."""

from __future__ import annotations

import io
import re
import tempfile
import tracemalloc
import warnings
import zipfile
from pathlib import Path

import mujoco
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from conftest import assert_one_line_error
from treeik.errors import MotionError, TreeikError
from treeik.model import load_model
from treeik.retarget import Motion, load_motion, save_motion
from treeik.retarget.bvh import UNITS, read_bvh, write_bvh
from treeik.retarget.motion import quat_to_matrices
from treeik.retarget.robot_motion import robot_motion
from treeik.retarget.samples import sample_clip
from treeik.retarget.synth import main as synth_main
from treeik.retarget.synth import make_clip

CMU_CLIP = sample_clip()  # the shipped sample (treeik/retarget/clips)
C = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])  # Y-up → Z-up


def _axis_matrix(axis: str, deg: np.ndarray) -> np.ndarray:
    c, s = np.cos(np.radians(deg)), np.sin(np.radians(deg))
    one, zero = np.ones_like(c), np.zeros_like(c)
    rows = {
        "X": [[one, zero, zero], [zero, c, -s], [zero, s, c]],
        "Y": [[c, zero, s], [zero, one, zero], [-s, zero, c]],
        "Z": [[c, -s, zero], [s, c, zero], [zero, zero, one]],
    }[axis]
    return np.moveaxis(np.array(rows), (0, 1), (-2, -1))


def _reference_fk(path: Path) -> tuple[list[str], np.ndarray, np.ndarray]:
    """A second, plain reading of a BVH file: per-channel matrices multiplied in file order.

    Returns joint names, rest offsets (J, 3) and world positions (T, J, 3), in file units, Y up.
    """
    text = path.read_text().splitlines()
    names, parents, offsets, channels, stack = [], [], [], [], []
    k = 0
    while text[k].strip() != "MOTION":
        tok = text[k].split()
        if tok and tok[0] in ("ROOT", "JOINT"):
            names.append(tok[1])
            parents.append(stack[-1] if stack else -1)
        elif tok and tok[0] == "End":
            names.append(names[stack[-1]] + "_end")
            parents.append(stack[-1])
        elif tok and tok[0] == "{":
            stack.append(len(names) - 1)
            channels.append([])
        elif tok and tok[0] == "}":
            stack.pop()
        elif tok and tok[0] == "OFFSET":
            offsets.append([float(v) for v in tok[1:]])
        elif tok and tok[0] == "CHANNELS":
            channels[stack[-1]] = tok[2:]
        k += 1
    data = np.array([[float(v) for v in ln.split()] for ln in text[k + 3 :] if ln.strip()])
    T, J = len(data), len(names)
    pos, rot = np.zeros((T, J, 3)), np.zeros((T, J, 3, 3))
    col = 0
    for j in range(J):
        t_local = np.tile(offsets[j], (T, 1))
        R = np.tile(np.eye(3), (T, 1, 1))
        for ch in channels[j]:
            if ch.endswith("position"):
                t_local[:, "XYZ".index(ch[0])] = data[:, col]
            else:
                R = R @ _axis_matrix(ch[0], data[:, col])
            col += 1
        p = parents[j]
        if p < 0:
            pos[:, j], rot[:, j] = t_local, R
        else:
            pos[:, j] = pos[:, p] + np.einsum("tab,tb->ta", rot[:, p], t_local)
            rot[:, j] = rot[:, p] @ R
    return names, np.array(offsets), pos


def _rotation_matrices(m: Motion) -> np.ndarray:
    q = m.rotations.reshape(-1, 4)
    return (
        Rotation.from_quat(q, scalar_first=True).as_matrix().reshape(*m.rotations.shape[:2], 3, 3)
    )


def _assert_same_motion(a: Motion, b: Motion, tol: float = 1e-6) -> None:
    assert a.joint_names == b.joint_names and a.parents == b.parents
    assert abs(a.fps - b.fps) < tol * a.fps
    np.testing.assert_allclose(a.offsets, b.offsets, atol=tol)
    np.testing.assert_allclose(a.positions, b.positions, atol=tol)
    if a.rotations is not None and b.rotations is not None:
        dot = np.abs(np.sum(a.rotations * b.rotations, axis=-1))  # q and -q are one rotation
        assert np.all(dot > 1.0 - tol), float(1.0 - dot.min())


# ------------------------------------------------------------------------ the real CMU clip


def test_cmu_clip_offsets_positions_and_frame_match_a_plain_reading() -> None:
    m = read_bvh(CMU_CLIP)
    names, offsets, pos = _reference_fk(CMU_CLIP)
    s = UNITS["cmu"]
    assert list(m.joint_names) == names and m.n_frames == 121 and abs(m.fps - 120.0) < 1e-3
    np.testing.assert_allclose(m.offsets, s * offsets @ C.T, rtol=0, atol=1e-12)
    np.testing.assert_allclose(m.positions, s * pos @ C.T, rtol=0, atol=1e-9)
    # Z up, metres: the subject stands on the floor and walks along +X (BVH's +Z)
    head, toes = m.positions[:, m.index("Head"), 2], m.positions[:, m.index("LeftToeBase"), 2]
    assert 1.2 < head.min() < head.max() < 1.45
    assert -0.01 < toes.min() < 0.04
    hips = m.positions[:, 0]
    assert hips[-1, 0] - hips[0, 0] > 0.8 and abs(hips[-1, 1] - hips[0, 1]) < 0.1


@pytest.mark.parametrize("order", ["ZXY", "XYZ", "YXZ"])
def test_written_files_match_a_plain_reading_in_other_orders(order: str, tmp_path: Path) -> None:
    m = make_clip("reach", "lafan1", fps=30, duration=1.0, rest="bones-x").motion
    path = write_bvh(m, tmp_path / "r.bvh", order=order, unit="cm")
    names, offsets, pos = _reference_fk(path)
    assert list(m.joint_names) == names
    np.testing.assert_allclose(m.offsets, 0.01 * offsets @ C.T, rtol=0, atol=1e-9)
    np.testing.assert_allclose(read_bvh(path).positions, 0.01 * pos @ C.T, rtol=0, atol=1e-12)
    np.testing.assert_allclose(m.positions, 0.01 * pos @ C.T, rtol=0, atol=1e-6)


def test_rotations_and_offsets_reproduce_the_positions() -> None:
    """p_child = p_parent + R_parent @ offset_child for every joint and frame (incl. End Sites)."""
    for m in (read_bvh(CMU_CLIP), make_clip("squat", "lafan1", fps=30, duration=1.0).motion):
        R = _rotation_matrices(m)
        for j, p in enumerate(m.parents):
            if p >= 0:
                pred = m.positions[:, p] + R[:, p] @ m.offsets[j]
                np.testing.assert_allclose(m.positions[:, j], pred, atol=1e-12)


def test_units_are_detected_and_can_be_given() -> None:
    auto, cm, scaled = (read_bvh(CMU_CLIP, unit=u) for u in (None, "cm", None))
    np.testing.assert_allclose(cm.positions * UNITS["cmu"] / UNITS["cm"], auto.positions)
    half = read_bvh(CMU_CLIP, scale=UNITS["cmu"] / 2)
    np.testing.assert_allclose(2 * half.positions, scaled.positions, atol=1e-12)
    for unit in UNITS:  # written in any unit, read back without being told
        for dialect in ("cmu", "lafan1"):
            clip = make_clip("walk", dialect, fps=30, duration=0.5).motion
            assert_round_trip(clip, unit=unit)


def assert_round_trip(m: Motion, **options) -> None:
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "m.bvh"
        write_bvh(m, path, **options)
        _assert_same_motion(m, read_bvh(path, up=options.get("up", "y")))


# ------------------------------------------------------------------------ writing


@pytest.mark.parametrize("order", ["ZYX", "ZXY", "XYZ", "YZX", "XZY", "YXZ"])
@pytest.mark.parametrize("dialect", ["cmu", "lafan1"])
def test_bvh_round_trip_in_every_rotation_order(dialect: str, order: str, tmp_path: Path) -> None:
    m = make_clip("reach", dialect, fps=30, duration=2.0).motion
    path = write_bvh(m, tmp_path / "reach.bvh", order=order, unit="cm")
    text = path.read_text()
    assert f"CHANNELS 3 {' '.join(a + 'rotation' for a in order)}" in text
    assert "End Site" in text and "_end" not in text
    _assert_same_motion(m, read_bvh(path))


def test_bvh_round_trip_of_a_real_file_and_z_up(tmp_path: Path) -> None:
    m = read_bvh(CMU_CLIP)
    _assert_same_motion(m, read_bvh(write_bvh(m, tmp_path / "a.bvh", unit="cmu")))
    _assert_same_motion(m, read_bvh(write_bvh(m, tmp_path / "z.bvh", up="z"), up="z", unit="m"))
    # a rotation near gimbal lock (the middle angle at 90°) is written without a warning
    clip = make_clip("walk", "cmu", fps=30, duration=0.2).motion
    q = clip.rotations.copy()
    q[:, clip.index("LeftForeArm")] = Rotation.from_euler(
        "ZYX", [10, 90, 20], degrees=True
    ).as_quat(scalar_first=True)
    odd = Motion(clip.joint_names, clip.parents, clip.offsets, _fk(clip, q), q, clip.fps, "odd")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        _assert_same_motion(odd, read_bvh(write_bvh(odd, tmp_path / "g.bvh"), unit="m"))


def _fk(m: Motion, q: np.ndarray) -> np.ndarray:
    R = (
        Rotation.from_quat(q.reshape(-1, 4), scalar_first=True)
        .as_matrix()
        .reshape(*q.shape[:2], 3, 3)
    )
    P = np.zeros(m.positions.shape)
    for j, p in enumerate(m.parents):
        P[:, j] = m.positions[:, j] if p < 0 else P[:, p] + R[:, p] @ m.offsets[j]
    return P


def test_positions_only_motion_is_written_as_a_rigid_skeleton(tmp_path: Path) -> None:
    m = make_clip("walk", "cmu", fps=30, duration=1.0).motion
    keypoints = Motion(m.joint_names, m.parents, m.offsets, m.positions, None, m.fps, "kp")
    back = read_bvh(write_bvh(keypoints, tmp_path / "kp.bvh"), unit="m")
    np.testing.assert_allclose(back.positions, m.positions, atol=1e-6)


def test_a_robot_motion_exports_to_bvh_and_back(tmp_path: Path) -> None:
    model = load_model("humanoid")
    T = 40
    t = np.linspace(0.0, 1.0, T)
    q = np.tile(model.home_q(), (T, 1))
    q[:, 0] += 0.6 * t  # the free base walks off along x
    for k, j in enumerate(jt for jt in model.joints if jt.type == "hinge" and jt.range):
        lo, hi = j.range
        q[:, j.qpos_adr] = 0.5 * (lo + hi) + 0.3 * (hi - lo) * np.sin(2 * np.pi * t + k)
    m = robot_motion(model, q, fps=40.0)
    assert m.joint_names[0] == model.mj.body(1).name and len(m.joint_names) == model.mj.nbody - 1
    data = mujoco.MjData(model.mj)
    for i in (0, T // 2, T - 1):  # each body at its first joint's anchor, as MuJoCo puts it
        data.qpos[:] = q[i]
        mujoco.mj_kinematics(model.mj, data)
        for j, name in enumerate(m.joint_names):
            body = model.mj.body(name)
            want = data.xanchor[body.jntadr[0]] if body.jntnum[0] else data.xpos[body.id]
            np.testing.assert_allclose(m.positions[i, j], want, atol=1e-12)
    back = read_bvh(write_bvh(m, tmp_path / "robot.bvh", unit="cm"))
    leaves = [n for n in back.joint_names if n.endswith("_end")]  # End Sites for leaf bodies
    assert len(leaves) == sum(not m.children(j) for j in range(len(m.joint_names)))
    kept = [back.index(n) for n in m.joint_names]
    np.testing.assert_allclose(back.positions[:, kept], m.positions, atol=1e-6)
    assert_one_line_error(MotionError, lambda: robot_motion(model, q[:, :3], 40.0), "shape")


# ------------------------------------------------------------------------ keypoint files


def test_keypoints_round_trip_with_and_without_orientations(tmp_path: Path) -> None:
    m = make_clip("squat", "lafan1", fps=30, duration=1.0).motion
    back = load_motion(save_motion(m, tmp_path / "k.npz"))
    _assert_same_motion(m, back, tol=1e-12)
    plain = {n: m.positions[:, j] for j, n in enumerate(m.joint_names)}
    np.savez(tmp_path / "p.npz", fps=30.0, **plain)
    kp = load_motion(tmp_path / "p.npz")
    assert kp.rotations is None and set(kp.parents) == {-1}
    np.testing.assert_allclose(kp.positions, m.positions)
    np.testing.assert_allclose(kp.offsets, m.positions[0])


def test_synth_command_writes_bvh_and_npz(tmp_path: Path, capsys) -> None:
    assert (
        synth_main(
            [
                "--dialect",
                "lafan1",
                "--motion",
                "squat",
                "--duration",
                "0.5",
                "--order",
                "ZXY",
                "--out",
                str(tmp_path / "s.bvh"),
            ]
        )
        == 0
    )
    text = (tmp_path / "s.bvh").read_text()
    assert "Zrotation Xrotation Yrotation" in text and "Frame Time: 0.03333333333" in text
    m = load_motion(tmp_path / "s.bvh")  # centimetres, detected
    assert m.n_frames == 16 and 1.4 < m.positions[0, m.index("Head"), 2] < 1.7
    assert (
        synth_main(["--motion", "walk", "--duration", "0.5", "--out", str(tmp_path / "w.npz")]) == 0
    )
    assert load_motion(tmp_path / "w.npz").n_frames == 61
    assert synth_main(["--order", "ABC", "--out", str(tmp_path / "x.bvh")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "rotation order" in err
    assert not (tmp_path / "x.bvh").exists()


# ------------------------------------------------------------------------ procedural clips


@pytest.mark.parametrize(
    ("args", "words"),
    [
        (["--fps", "1e12"], "outside 1 to 10,000 Hz"),  # was an allocation of ~10 TB
        (["--fps", "120", "--duration", "1e9"], "over the 1,000,000"),
    ],
)
def test_synth_bounds_its_size_before_allocating(
    args: list[str], words: str, tmp_path: Path, capsys
) -> None:
    assert synth_main([*args, "--out", str(tmp_path / "x.bvh")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and words in err, err
    assert not (tmp_path / "x.bvh").exists()


@pytest.mark.parametrize("motion", ["walk", "turn", "reach", "squat"])
@pytest.mark.parametrize("dialect", ["cmu", "lafan1"])
def test_synth_feet_are_planted_and_on_the_ground(
    dialect: str, motion: str, tmp_path: Path
) -> None:
    clip = make_clip(motion, dialect, fps=120, duration=2.0)
    # also through a BVH file in the dialect's own unit
    unit = {"cmu": "cmu", "lafan1": "cm"}[dialect]
    read = read_bvh(write_bvh(clip.motion, tmp_path / "c.bvh", unit=unit))
    for m, tol in ((clip.motion, 1e-12), (read, 1e-6)):
        P = m.positions
        for side in ("Left", "Right"):
            on = clip.contacts[f"{side}Foot"]
            toe = next(
                n for n in m.joint_names if n.startswith(f"{side}Toe") and n.endswith("_end")
            )
            ankle = P[:, m.index(f"{side}Foot")]
            steps = np.linalg.norm(np.diff(ankle, axis=0), axis=1)[on[1:] & on[:-1]]
            assert steps.max() < tol  # no slide while planted
            R = quat_to_matrices(m.rotations[:, m.index(f"{side}Foot")])
            turns = np.abs(np.diff(R, axis=0)).max(axis=(1, 2))[on[1:] & on[:-1]]
            assert turns.max() < tol  # nor turn
            assert np.abs(P[on, m.index(toe), 2]).max() < tol  # toe tip on the ground
            assert P[:, :, 2].min() > -tol  # nothing below it
    frac = {side: on.mean() for side, on in clip.contacts.items()}
    if motion in ("walk", "turn"):
        assert all(0.55 < f < 0.65 for f in frac.values())  # 60 % stance
        for side in ("Left", "Right"):  # and the swing foot lifts and moves forward
            swing = ~clip.contacts[f"{side}Foot"]
            a = clip.motion.positions[:, clip.motion.index(f"{side}Foot")]
            assert a[swing, 2].max() > 0.12 and a[-1, 0] - a[0, 0] > 1.0
    else:
        assert all(f == 1.0 for f in frac.values())


def test_synth_rest_pose_with_bones_along_x_keeps_the_world_motion(tmp_path: Path) -> None:
    tpose = make_clip("squat", "lafan1", fps=30, duration=1.0).motion
    clip = make_clip("squat", "lafan1", fps=30, duration=1.0, rest="bones-x").motion
    np.testing.assert_allclose(clip.positions, tpose.positions, atol=1e-12)
    for name in ("LeftLeg", "LeftFoot", "Spine1", "Spine2", "LeftForeArm", "RightHand"):
        offset = clip.offsets[clip.index(name)]  # along the parent's local +X, as in LAFAN1
        assert offset[0] > 0.1 and np.abs(offset[1:]).max() < 1e-12, (name, offset)
    rest = clip.rest_positions()  # the file's rest pose lies along +X, not a T-pose
    assert np.ptp(rest[:, 0]) > 1.0 and np.ptp(rest[:, 2]) < 0.2
    _assert_same_motion(clip, read_bvh(write_bvh(clip, tmp_path / "x.bvh", unit="cm")))


def test_synth_names_follow_the_dialects() -> None:
    cmu = make_clip("walk", "cmu", duration=0.1).motion
    lafan = make_clip("walk", "lafan1", duration=0.1).motion
    for n in (
        "Hips",
        "LHipJoint",
        "LeftUpLeg",
        "LeftLeg",
        "LeftFoot",
        "LeftToeBase",
        "LowerBack",
        "Spine",
        "Spine1",
        "Neck",
        "Neck1",
        "Head",
        "LeftShoulder",
        "LeftArm",
        "LeftForeArm",
        "LeftHand",
        "LeftFingerBase",
        "LeftHandIndex1",
        "LThumb",
        "RThumb",
        "RightToeBase",
    ):
        cmu.index(n)
    for n in (
        "Hips",
        "LeftUpLeg",
        "LeftLeg",
        "LeftFoot",
        "LeftToe",
        "RightToe",
        "Spine",
        "Spine1",
        "Spine2",
        "Neck",
        "Head",
        "LeftShoulder",
        "LeftArm",
        "LeftForeArm",
        "LeftHand",
        "RightHand",
    ):
        lafan.index(n)
    assert cmu.fps == 120.0 and lafan.fps == 30.0
    assert "LeftToeBase" not in lafan.joint_names and "Spine2" not in cmu.joint_names


# ------------------------------------------------------------------------ slicing


def test_slice_keeps_the_frames_in_the_interval() -> None:
    m = make_clip("walk", "lafan1", fps=30, duration=2.0).motion
    s = m.slice(0.5, 1.0)
    assert s.n_frames == 16 and np.array_equal(s.positions, m.positions[15:31])
    assert m.slice(None, None).n_frames == m.n_frames and m.slice(1.9).n_frames == 4
    assert_one_line_error(MotionError, lambda: m.slice(1.0, 0.5), "start 1 s is after end 0.5 s")
    assert_one_line_error(MotionError, lambda: m.slice(5.0), "no frame between")
    assert_one_line_error(MotionError, lambda: m.index("LeftToeBase"), "no joint", "LeftToe")


# ------------------------------------------------------------------------ bad input

GOOD = """HIERARCHY
ROOT Hips
{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Yrotation Xrotation
  JOINT Chest
  {
    OFFSET 0 10 0
    CHANNELS 3 Zrotation Yrotation Xrotation
    End Site
    {
      OFFSET 0 5 0
    }
  }
}
MOTION
Frames: 2
Frame Time: 0.0333333
0 90 0 0 0 0 0 0 0
0 90 1 0 0 10 0 5 0
"""

BAD_BVH = {
    "no MOTION": (GOOD.split("MOTION")[0], r":15: no MOTION section"),
    "short line": (
        GOOD.replace("0 90 1 0 0 10 0 5 0", "0 90 1 0 0 10 0 5"),
        r":20: 8 values, expected 9",
    ),
    "NaN": (GOOD.replace("0 90 1 0 0 10", "0 90 nan 0 0 10"), r":20: a value is not finite"),
    "fewer frames": (
        GOOD.replace("Frames: 2", "Frames: 3"),
        r":20: 2 frames, fewer than the 3 declared",
    ),
    "empty clip": (
        GOOD.replace("Frames: 2", "Frames: 0").rsplit("0.0333333", 1)[0],
        r":17: empty clip",
    ),
    "unknown channel": (
        GOOD.replace("Zrotation Yrotation Xrotation\n  J", "Zrotation Yrotation Wrotation\n  J"),
        r":5: unknown channel 'Wrotation'",
    ),
    "missing Frame Time": (
        GOOD.replace("Frame Time: 0.0333333\n", ""),
        r":18: missing 'Frame Time",
    ),
    "zero frame time": (
        GOOD.replace("Frame Time: 0.0333333", "Frame Time: 0"),
        r":18: Frame Time must be positive",
    ),
    "negative frame time": (
        GOOD.replace("Frame Time: 0.0333333", "Frame Time: -0.1"),
        r":18: Frame Time must be positive",
    ),
    "channel count": (GOOD.replace("CHANNELS 3 Z", "CHANNELS 4 Z"), r":9: CHANNELS 4 lists 3"),
    "bad offset": (GOOD.replace("OFFSET 0 10 0", "OFFSET 0 ten 0"), r":8: OFFSET is not a number"),
    "unclosed": (
        GOOD.replace("    }\n  }\n}\n", "    }\n  }\n"),
        r":15: MOTION inside an open joint block",
    ),
    "extra lines": (GOOD + "0 0 0 0 0 0 0 0 0\n", r":21: 1 lines after the 2 declared frames"),
    "empty file": ("", r": empty file"),
    "not a number": (GOOD.replace("0 90 1 0 0 10", "0 90 one 0 0 10"), r":20: not a number: 'one'"),
    "no ROOT": (GOOD.replace("ROOT Hips", "JOINT Hips"), r":2: JOINT outside a joint block"),
    "Frames not whole": (GOOD.replace("Frames: 2", "Frames: 2.5"), r":17: Frames is not a whole"),
    "huge Frames": (  # the count is checked against the lines present before any allocation
        GOOD.replace("Frames: 2", "Frames: 1000000000000"),
        r":20: 2 frames, fewer than the 1000000000000 declared",
    ),
    # Python's float() and int() read "1_0" as 10; no BVH writer writes it (issue 25, 14).
    "underscore value": (
        GOOD.replace("0 90 1 0 0 10", "0 90 1_0 0 0 10"),
        r":20: not a number: '1_0'",
    ),
    "underscore offset": (
        GOOD.replace("OFFSET 0 10 0", "OFFSET 0 1_0 0"),
        r":8: OFFSET is not a number",
    ),
    "underscore frames": (GOOD.replace("Frames: 2", "Frames: 0_2"), r":17: Frames is not a whole"),
    "underscore frame time": (
        GOOD.replace("0.0333333", "0.033_3"),
        r":18: Frame Time is not a number",
    ),
    # A frame rate sizes arrays (the contact blend window): 1e12 Hz allocated 745 GiB.
    "tiny frame time": (
        GOOD.replace("Frame Time: 0.0333333", "Frame Time: 1e-12"),
        r":18: Frame Time 1e-12 s is 1e\+12 frames per second, outside 1 to 10,000 Hz",
    ),
    "long frame time": (
        GOOD.replace("Frame Time: 0.0333333", "Frame Time: 2"),
        r":18: Frame Time 2 s is 0.5 frames per second, outside 1 to 10,000 Hz",
    ),
    # Finite but absurd: before, every QP tick failed and the run exited 0.
    "huge position": (
        GOOD.replace("0 90 1 0 0 10", "1e308 90 1 0 0 10"),
        r":20: a joint is beyond 10000 m of the origin \(at 0.01 m per unit\)",
    ),
    "huge offset": (
        GOOD.replace("OFFSET 0 10 0", "OFFSET 0 1e307 0"),
        r":8: OFFSET beyond 10000 m \(at 0.01 m per unit\)",
    ),
}


@pytest.mark.parametrize("case", list(BAD_BVH), ids=lambda c: c.replace(" ", "-"))
def test_bad_bvh_is_one_line_naming_file_line_and_reason(case: str, tmp_path: Path) -> None:
    text, pattern = BAD_BVH[case]
    path = tmp_path / "bad.bvh"
    path.write_text(text)
    with pytest.raises(MotionError) as info, warnings.catch_warnings():
        warnings.simplefilter("error")  # no overflow warning before the error
        load_motion(path, unit="cm")
    msg = str(info.value)
    assert "\n" not in msg and isinstance(info.value, TreeikError)
    assert re.search(re.escape(str(path)) + pattern, msg), msg


def test_the_good_file_reads(tmp_path: Path) -> None:
    path = tmp_path / "good.bvh"
    path.write_text(GOOD)
    m = load_motion(path, unit="cm")
    assert m.joint_names == ("Hips", "Chest", "Chest_end") and m.parents == (-1, 0, 1)
    # frame 1: hips at (0, 90, 1) cm, turned 10° about BVH's X (MuJoCo's Y)
    np.testing.assert_allclose(m.positions[1, 0], [0.01, 0.0, 0.9], atol=1e-12)
    R = Rotation.from_euler("y", 10, degrees=True).as_matrix()
    np.testing.assert_allclose(m.positions[1, 1], m.positions[1, 0] + R @ [0, 0, 0.1], atol=1e-12)
    # Windows line ends and a byte-order mark read the same
    path.write_bytes(b"\xef\xbb\xbf" + GOOD.replace("\n", "\r\n").encode())
    np.testing.assert_array_equal(load_motion(path, unit="cm").positions, m.positions)


def _npz(tmp_path: Path, **arrays) -> Path:
    path = tmp_path / "bad.npz"
    np.savez(path, **arrays)
    return path


T3 = np.zeros((5, 3))
BAD_NPZ = {
    "missing fps": ({"Hips": T3}, "missing key 'fps'"),
    "mismatched T": (
        {"fps": 30.0, "Hips": T3, "Head": np.zeros((4, 3))},
        "key 'Head' has 4 frames",
    ),
    "bad shape": (
        {"fps": 30.0, "Hips": np.zeros((5, 2))},
        "key 'Hips' has shape (5, 2), expected (T, 3)",
    ),
    "NaN": ({"fps": 30.0, "Hips": np.full((5, 3), np.nan)}, "key 'Hips' frame 0 is not finite"),
    "bad fps": ({"fps": -1.0, "Hips": T3}, "key 'fps' must be positive"),
    "zero fps": ({"fps": 0, "Hips": T3}, "key 'fps' must be positive"),
    "huge fps": (
        {"fps": 1e12, "Hips": T3},
        "key 'fps': 1e+12 frames per second is outside 1 to 10,000 Hz",
    ),
    "slow fps": ({"fps": 0.5, "Hips": T3}, "0.5 frames per second is outside 1 to 10,000 Hz"),
    "huge position": (
        {"fps": 30.0, "Hips": T3, "Head": np.full((5, 3), 1e300)},
        "key 'Head' frame 0 is beyond 10000 m",
    ),
    "huge offset": (
        {"fps": 30.0, "Hips": T3, "offsets": np.array([[0.0, 0.0, 1e5]])},
        "key 'offsets' has an offset beyond 10000 m",
    ),
    "object array": ({"fps": 30.0, "Hips": np.array([None] * 3, dtype=object)}, "pickles"),
    "bad quat shape": (
        {"fps": 30.0, "Hips": T3, "Hips_quat": np.zeros((5, 3))},
        "key 'Hips_quat' has shape (5, 3)",
    ),
    "not unit quat": (
        {"fps": 30.0, "Hips": T3, "Hips_quat": np.zeros((5, 4))},
        "not a unit quaternion",
    ),
    "orphan quat": (
        {"fps": 30.0, "Hips": T3, "Head_quat": np.tile([1.0, 0, 0, 0], (5, 1))},
        "no keypoint 'Head'",
    ),
    "empty clip": ({"fps": 30.0, "Hips": np.zeros((0, 3))}, "empty clip"),
    "no keypoints": ({"fps": 30.0}, "no keypoints"),
    "bad parents": (
        {"fps": 30.0, "Hips": T3, "Head": T3, "parents": np.array([1, -1])},
        "keypoint 'Hips' has parent 1",
    ),
}


@pytest.mark.parametrize("case", list(BAD_NPZ), ids=lambda c: c.replace(" ", "-"))
def test_bad_keypoints_are_one_line_naming_file_key_and_reason(case: str, tmp_path: Path) -> None:
    arrays, words = BAD_NPZ[case]
    path = _npz(tmp_path, **arrays)
    assert_one_line_error(MotionError, lambda: load_motion(path), str(path), words)


def _npy(shape: tuple[int, ...], data: bytes) -> bytes:
    """A ``.npy`` member of float64 with the header ``shape`` and the bytes ``data``."""
    buf = io.BytesIO()
    np.lib.format.write_array_header_1_0(
        buf, {"descr": "<f8", "fortran_order": False, "shape": shape}
    )
    return buf.getvalue() + data


def _zip(path: Path, members: dict[str, bytes], method: int = zipfile.ZIP_STORED) -> Path:
    fps = io.BytesIO()
    np.save(fps, np.array(30.0))
    with zipfile.ZipFile(path, "w", method) as z:
        z.writestr("fps.npy", fps.getvalue())
        for name, data in members.items():
            z.writestr(name, data)
    return path


def _corrupt(path: Path, member: bytes, at: int, data: bytes) -> Path:
    """``path`` with ``data`` written ``at`` bytes past the local header naming ``member``."""
    raw = bytearray(path.read_bytes())
    i = raw.index(member) + at
    raw[i : i + len(data)] = data
    path.write_bytes(bytes(raw))
    return path


def _lying_central_size(path: Path, member: bytes, claimed: int) -> Path:
    """The central directory (and local header) of ``member`` claiming ``claimed`` bytes."""
    raw = bytearray(path.read_bytes())
    for sig, at in ((b"PK\x01\x02", 24), (b"PK\x03\x04", 22)):  # uncompressed-size field
        i = raw.index(member)
        j = (
            raw.rindex(sig, 0, i)
            if sig == b"PK\x03\x04"
            else raw.rindex(sig, 0, raw.rindex(member))
        )
        raw[j + at : j + at + 4] = claimed.to_bytes(4, "little")
    path.write_bytes(bytes(raw))
    return path


def _bad_archives(tmp: Path) -> dict[str, tuple[Path, str]]:
    """Damaged or lying keypoint archives (issue 25, 5) and the words their error must say."""
    good = {"Hips.npy": _npy((40, 3), np.zeros(120).tobytes())}
    out = {
        # 10^6 rows claimed over 240 bytes: np.load allocated 24 MB, then failed
        "lying header": (_zip(tmp / "lie6.npz", {"Hips.npy": _npy((10**6, 3), bytes(240))}),
                         "key 'Hips': its header claims shape (1000000, 3) (24,000,000 bytes) "
                         "but it holds 240 bytes"),
        # 10^12 rows: MemoryError (21.8 TiB)
        "lying header 1e12": (_zip(tmp / "lie12.npz", {"Hips.npy": _npy((10**12, 3), bytes(240))}),
                              "(24,000,000,000,000 bytes) but it holds 240 bytes"),
        "bad crc": (_corrupt(_zip(tmp / "crc.npz", good), b"Hips.npy", 300, b"\xff\xff"),
                    "Bad CRC-32 for file 'Hips.npy'"),
        # zlib.error from the deflate stream
        "corrupt deflate": (
            _corrupt(_zip(tmp / "zlib.npz", {"Hips.npy": _npy((400, 3), np.ones(1200).tobytes())},
                          zipfile.ZIP_DEFLATED), b"Hips.npy", 40, b"\xff" * 40),
            "key 'Hips' is not readable (Error -3 while decompressing data",
        ),
        "zip size lies": (
            _lying_central_size(_zip(tmp / "size.npz", good), b"Hips.npy", 2**32 - 1),
            "key 'Hips': the zip claims 4,294,967,295 bytes",
        ),
        "not npy member": (_zip(tmp / "txt.npz", {"notes.txt": b"hello"}),
                           "member 'notes.txt' is not a .npy array"),
        "truncated zip": (tmp / "trunc.npz", "not a readable .npz file"),
    }  # fmt: skip
    raw = _zip(tmp / "full.npz", good).read_bytes()
    (tmp / "trunc.npz").write_bytes(raw[: len(raw) // 2])
    return out


BAD_ARCHIVES = ["lying header", "lying header 1e12", "bad crc", "corrupt deflate",
                "zip size lies", "not npy member", "truncated zip"]  # fmt: skip


@pytest.mark.parametrize("case", BAD_ARCHIVES, ids=lambda c: c.replace(" ", "-"))
def test_damaged_keypoint_archives_are_one_line_and_allocate_nothing(
    case: str, tmp_path: Path
) -> None:
    """A header is checked against the bytes its member holds before anything is allocated:
    at most the file's size is read (peak under 1 MB for archives of a few kB)."""
    path, words = _bad_archives(tmp_path)[case]
    assert path.stat().st_size < 20_000
    tracemalloc.start()
    try:
        assert_one_line_error(MotionError, lambda: load_motion(path), str(path), words)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 1_000_000, peak


def test_a_batch_orders_damaged_keypoint_files_without_crashing(tmp_path: Path) -> None:
    """The batch reads clip lengths before any worker starts: a damaged file counts 0 s (its
    worker then reports it) instead of crashing the whole batch (ZeroDivisionError, zlib)."""
    from treeik.batch.retarget import clip_seconds

    archives = {k: p for k, (p, _) in _bad_archives(tmp_path).items()}
    seconds = {k: clip_seconds(p) for k, p in archives.items()}  # none raises
    seconds["zero fps"] = clip_seconds(_npz(tmp_path, fps=0.0, Hips=T3))
    # a header claiming more rows than its member holds is refused by the header reader too
    unreadable = ("corrupt deflate", "not npy member", "truncated zip", "zero fps", "lying header")
    assert [seconds[k] for k in unreadable] == [0.0] * 5
    good = tmp_path / "good.npz"
    np.savez(good, fps=30.0, Hips=np.zeros((61, 3)))
    assert clip_seconds(good) == pytest.approx(61 / 30)


@pytest.mark.parametrize("suffix", [".bvh", ".npz"])
def test_a_device_named_like_a_clip_is_refused(suffix: str, tmp_path: Path) -> None:
    """Before, ``z.bvh -> /dev/zero`` was read until the memory ran out."""
    link = tmp_path / f"z{suffix}"
    link.symlink_to("/dev/zero")
    assert_one_line_error(MotionError, lambda: load_motion(link), str(link), "not a regular file")


def test_bad_files_and_arguments(tmp_path: Path) -> None:
    assert_one_line_error(MotionError, lambda: load_motion(tmp_path / "x.bvh"), "cannot read")
    assert_one_line_error(MotionError, lambda: load_motion(tmp_path / "x.npz"), "no such file")
    (tmp_path / "x.csv").write_text("1,2")
    assert_one_line_error(
        MotionError, lambda: load_motion(tmp_path / "x.csv"), "unknown motion file"
    )
    (tmp_path / "junk.npz").write_text("not a zip")
    assert_one_line_error(MotionError, lambda: load_motion(tmp_path / "junk.npz"), "not a readable")
    assert_one_line_error(MotionError, lambda: read_bvh(CMU_CLIP, unit="furlong"), "unknown unit")
    assert_one_line_error(MotionError, lambda: read_bvh(CMU_CLIP, scale=-1.0), "scale must be")
    assert_one_line_error(MotionError, lambda: read_bvh(CMU_CLIP, up="x"), "up axis")
    m = make_clip("walk", "cmu", duration=0.1).motion
    assert_one_line_error(
        MotionError, lambda: write_bvh(m, tmp_path / "o.bvh", order="XXY"), "order"
    )
    assert not (tmp_path / "o.bvh").exists()
    spaced = Motion(("a b",), (-1,), np.zeros((1, 3)), np.zeros((2, 1, 3)), None, 30.0, "s")
    assert_one_line_error(MotionError, lambda: write_bvh(spaced, tmp_path / "o.bvh"), "'a b'")
    reserved = Motion(("fps",), (-1,), np.zeros((1, 3)), np.zeros((2, 1, 3)), None, 30.0, "s")
    assert_one_line_error(MotionError, lambda: save_motion(reserved, tmp_path / "o.npz"), "'fps'")
    assert not (tmp_path / "o.bvh").exists() and not (tmp_path / "o.npz").exists()
    assert list(tmp_path.glob(".*.tmp")) == []  # no temp file left behind
    bad = dict(joint_names=("a",), parents=(-1,), offsets=np.zeros((1, 3)), fps=30.0, source="s")
    assert_one_line_error(
        MotionError,
        lambda: Motion(**bad, positions=np.zeros((0, 1, 3)), rotations=None),
        "empty clip",
    )
    assert_one_line_error(
        MotionError,
        lambda: Motion(**bad, positions=np.full((2, 1, 3), np.nan), rotations=None),
        "non-finite",
    )
    assert_one_line_error(
        MotionError,
        lambda: Motion(**bad, positions=np.zeros((2, 2, 3)), rotations=None),
        "shape (2, 2, 3)",
    )
    assert_one_line_error(
        MotionError,
        lambda: Motion(**{**bad, "fps": 0.0}, positions=np.zeros((2, 1, 3)), rotations=None),
        "fps",
    )
