"""The chatter repair (:mod:`treeik.retarget.chatter_repair`): reversals flattened where no
floor figure gets worse, left alone where every edit would cost one."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import mujoco
import numpy as np
import pytest

from test_automap import generate
from treeik.cli import build_parser
from treeik.cli.retarget import settings_from_args
from treeik.model import RobotModel, load_model
from treeik.retarget import chatter_repair
from treeik.retarget.automap import automatic_map
from treeik.retarget.chatter_repair import REPAIR_METRICS, chatter_windows, repair_chatter
from treeik.retarget.floor import floor_heights
from treeik.retarget.motion import load_motion
from treeik.retarget.pipeline import retarget
from treeik.retarget.quality import chatter_flags
from treeik.retarget.samples import sample_clip
from treeik.retarget.stream import retarget_stream

FPS = 120.0
THIGH = SHIN = 0.2  # [m]
SOLE = 0.03  # [m]: ankle joint to the bottom of the foot's box
LEGS = ("l", "r")


def _legs(tmp_path: Path) -> RobotModel:
    """A free pelvis on two planar legs (hip, knee and ankle pitch), box feet, capsule limbs."""
    legs = ""
    for side, y in zip(LEGS, (0.08, -0.08), strict=True):
        legs += f"""
      <body name="{side}thigh" pos="0 {y} 0">
        <joint name="{side}hip" axis="0 1 0" range="-2 2"/>
        <geom type="capsule" size="0.02" fromto="0 0 0 0 0 -{THIGH}"/>
        <body name="{side}shin" pos="0 0 -{THIGH}">
          <joint name="{side}knee" axis="0 1 0" range="0 2.5"/>
          <geom type="capsule" size="0.02" fromto="0 0 0 0 0 -{SHIN}"/>
          <body name="{side}foot" pos="0 0 -{SHIN}">
            <joint name="{side}ankle" axis="0 1 0" range="-1.5 1.5"/>
            <geom type="box" size="0.06 0.03 0.01" pos="0.02 0 -{SOLE - 0.01}"/>
          </body>
        </body>
      </body>"""
    xml = f"""<mujoco><compiler angle="radian"/><worldbody>
    <body name="pelvis" pos="0 0 0.4"><freejoint/>
      <geom type="box" size="0.05 0.1 0.03" pos="0 0 0.05"/>{legs}
    </body></worldbody></mujoco>"""
    path = tmp_path / "legs.xml"
    path.write_text(xml)
    return load_model(path)


def _stand(model: RobotModel, pelvis_z: np.ndarray) -> np.ndarray:
    """``(T, nq)``: the pelvis at ``pelvis_z`` over the origin, both feet flat on the floor below
    their hips (the knees bent to fit), the left foot lifted 8 cm by its own angles."""
    T = pelvis_z.size
    q = np.tile(model.qpos0, (T, 1))
    q[:, 2] = pelvis_z
    knee = 2.0 * np.arccos((pelvis_z - SOLE) / (THIGH + SHIN))  # the leg's length
    for side in LEGS:
        adr = {
            j: model.mj.jnt_qposadr[model.mj.joint(side + j).id] for j in ("hip", "knee", "ankle")
        }
        q[:, adr["hip"]], q[:, adr["knee"]], q[:, adr["ankle"]] = -knee / 2, knee, -knee / 2
    lift = 2.0 * np.arccos((pelvis_z - SOLE - 0.08) / (THIGH + SHIN))
    for j, v in (("hip", -lift / 2), ("knee", lift), ("ankle", -lift / 2)):
        q[:, model.mj.jnt_qposadr[model.mj.joint("l" + j).id]] = v
    return q


def _repair(model: RobotModel, q: np.ndarray) -> tuple[np.ndarray, int]:
    """The repaired clip, and how many windows were edited."""
    frames = ["lfoot", "rfoot"]
    contacts = np.zeros((q.shape[0], 2), dtype=bool)
    contacts[:, 1] = True  # the right foot down throughout, the left in the air
    speed = np.full(model.nv, 50.0)
    out, repair = repair_chatter(model, q, FPS, frames, np.array([True, True]), contacts, speed)
    return out, len(repair.windows)


def _hinges(model: RobotModel) -> np.ndarray:
    mj = model.mj
    return mj.jnt_qposadr[np.flatnonzero(mj.jnt_type == mujoco.mjtJoint.mjJNT_HINGE)]


def test_chatter_windows_widen_and_merge_runs() -> None:
    flags = np.zeros(30, dtype=bool)
    flags[[3, 4, 10, 12, 25]] = True
    assert chatter_windows(flags, 2) == [(1, 7), (8, 15), (23, 28)]
    assert chatter_windows(flags, 3) == [(1, 16), (22, 29)]


def test_a_swing_knee_reversing_is_flattened_and_nothing_else_moves(tmp_path: Path) -> None:
    """The lifted left foot's knee snaps up and back (+6, +6, -6, -6 rad/s): the repair removes
    the reversal, edits that knee in a few frames only, keeps its values within the range they
    had there and leaves the floor figures as they were."""
    model = _legs(tmp_path)
    q = _stand(model, np.full(40, 0.37))
    knee = model.mj.jnt_qposadr[model.mj.joint("lknee").id]
    q[20:24, knee] += np.array([0.05, 0.1, 0.05, 0.0])
    cols = _hinges(model)
    assert chatter_flags(q[:, cols], FPS).any(axis=1).sum() == 3  # frames 21-23
    out, windows = _repair(model, q)
    assert windows == 1
    assert not chatter_flags(out[:, cols], FPS).any()
    changed = np.flatnonzero(np.abs(out - q).max(axis=1) > 0)
    assert changed.size and changed.min() >= 15 and changed.max() <= 26
    assert np.flatnonzero(np.abs(out - q).max(axis=0) > 0).tolist() == [knee]
    assert out[15:27, knee].min() >= q[15:27, knee].min() - 1e-12
    assert out[15:27, knee].max() <= q[15:27, knee].max() + 1e-12
    fh0 = floor_heights(model, q, FPS, ["lfoot", "rfoot"], np.array([True, True]))
    fh1 = floor_heights(model, out, FPS, ["lfoot", "rfoot"], np.array([True, True]))
    assert fh1.foot_lowest[:, 1, 2] == pytest.approx(fh0.foot_lowest[:, 1, 2], abs=1e-12)
    assert fh1.foot_lowest[:, 0, 2].min() > 0.03  # the left foot stays well up


def test_a_stance_knee_reversing_under_a_dipping_pelvis_is_left_alone(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The pelvis dips 4 cm and back in 4 frames and the standing right leg bends to keep its
    foot flat on the floor (its knee reversing at ~17 rad/s): the edit that removes the
    reversal puts the planted foot into the floor, so the clip is returned unchanged."""
    model = _legs(tmp_path)
    z = np.full(40, 0.37)
    z[20:25] -= np.array([0.02, 0.04, 0.02, 0.0, 0.0])
    q = _stand(model, z)
    cols = _hinges(model)
    assert chatter_flags(q[:, cols], FPS).any(axis=1).sum() >= 3
    out, windows = _repair(model, q)
    assert windows == 0
    np.testing.assert_array_equal(out, q)
    # With the figures not consulted the reversal is removed: they are what refuses it.
    monkeypatch.setattr(chatter_repair._Judge, "__call__", lambda *_: np.zeros(6))
    out, windows = _repair(model, q)
    assert windows == 1 and not chatter_flags(out[:, cols], FPS).any()


HOP = sample_clip("cmu_131_03_hop.bvh")


@pytest.fixture(scope="module")
def gen2(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Generated humanoid 2's MJCF: 4 chatter frames (a knee) on the hop clip unrepaired."""
    path = tmp_path_factory.mktemp("gen2") / "gen2.xml"
    path.write_text(generate(2, free=True).xml)
    return path


@pytest.fixture(scope="module")
def hop_on_off(gen2: Path) -> tuple[dict, dict]:
    """The hop clip's metrics on generated humanoid 2 (automatic map), repair on and off."""
    robot = load_model(gen2)
    motion, m = load_motion(HOP), automatic_map(robot, "cmu")
    on = retarget(motion, robot, m).metrics
    off = retarget(motion, robot, m, chatter_repair=False).metrics
    return on, off


def test_the_hop_clip_loses_its_chatter_and_no_floor_figure(hop_on_off) -> None:
    """Hop clip, generated humanoid 2 (automatic map): 4 chatter frames with the repair off (a
    knee), at most 2 with it on (0 measured), every floor figure and the limits as good. (The
    bundled humanoid's 3 frames, its left hip yaw at 762, went with the sole passes' and the
    feet's changes since: 0 with the repair off too, 24 Dec.)"""
    on, off = hop_on_off
    assert off["chatter_frames"] >= 3
    assert on["chatter_frames"] <= 2
    for figure in ("nonpenetration_share", "nonfloating_share", "nonskating_share",
                   "feasibility_share"):  # fmt: skip
        assert on[figure] >= off[figure], figure
    assert on["self_penetration_frames"] <= off["self_penetration_frames"]
    assert on["limit_violations"] == 0
    assert math.isclose(on["keypoint_rms_m"], off["keypoint_rms_m"], rel_tol=0.01)


def test_the_metrics_say_what_the_repair_did(hop_on_off) -> None:
    """The windows it edited and the chatter before it: the clip's chatter with the repair
    off (the repair is the last step: the same clip before it); off, no windows (null)."""
    on, off = hop_on_off
    assert on["chatter_frames_unrepaired"] == off["chatter_frames"] >= 3
    assert 1 <= on["chatter_repaired_windows"] <= on["chatter_frames_unrepaired"]
    assert off["chatter_repaired_windows"] is None
    assert off["chatter_frames_unrepaired"] == off["chatter_frames"]


def test_a_streamed_clip_says_what_the_repair_did_as_the_whole_clip(
    gen2: Path, hop_on_off, tmp_path: Path
) -> None:
    """2 s chunks (5): each chunk counts the windows starting in its own frames, though its
    passes' window (2 s either side) repairs the same reversal as its neighbour's."""
    on, _ = hop_on_off
    robot = load_model(gen2)
    streamed = retarget_stream(HOP, robot, tmp_path / "on", chunk_s=2.0)
    assert streamed["streamed"]["chunks"] == 5
    for key in REPAIR_METRICS:
        assert streamed[key] == on[key], key
    streamed = retarget_stream(HOP, robot, tmp_path / "off", chunk_s=2.0, chatter_repair=False)
    assert streamed["chatter_repaired_windows"] is None
    assert streamed["chatter_frames_unrepaired"] == streamed["chatter_frames"] >= 3


def test_the_no_chatter_repair_flag_is_the_setting_in_one_clip_and_a_batch(
    gen2: Path, hop_on_off, tmp_path: Path
) -> None:
    """``--no-chatter-repair`` gives ``retarget(..., chatter_repair=False)``'s figures, for
    one clip and for a batch (the command's settings)."""
    on, off = hop_on_off
    flags = ["--robot", str(gen2), "--no-plots", "--no-chatter-repair"]
    proc = _cli("retarget", str(HOP), "--out", str(tmp_path / "one"), *flags)
    assert proc.returncode == 0, proc.stderr
    clips = tmp_path / "clips"
    clips.mkdir()
    (clips / "hop.bvh").write_bytes(HOP.read_bytes())
    proc = _cli("retarget", str(clips), "--out", str(tmp_path / "many"), "--workers", "1", *flags)
    assert proc.returncode == 0, proc.stderr
    for folder in (tmp_path / "one", tmp_path / "many" / "hop"):
        got = json.loads((folder / "metrics.json").read_text(encoding="utf-8"))
        for key in ("chatter_frames", *REPAIR_METRICS):
            assert got[key] == off[key], (folder, key)
    assert off["chatter_frames"] != on["chatter_frames"]


def test_the_no_chatter_repair_flag_is_in_the_help(capsys: pytest.CaptureFixture[str]) -> None:
    parser = build_parser(["retarget"], every=False)
    args = parser.parse_args(["retarget", "x.bvh", "--robot", "humanoid", "--no-chatter-repair"])
    assert settings_from_args(args).chatter_repair is False
    args = parser.parse_args(["retarget", "x.bvh", "--robot", "humanoid"])
    assert settings_from_args(args).chatter_repair is True
    with pytest.raises(SystemExit):
        parser.parse_args(["retarget", "--help"])
    assert "--no-chatter-repair" in capsys.readouterr().out


def _cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "treeik", *args], capture_output=True, text=True, timeout=600
    )


def test_a_retimed_turn_holds_its_steps_under_the_chatter_speed_and_catches_up() -> None:
    """The turn's second half delayed: the steps within 3 frames of the last fast step the
    other way held just under 5 rad/s, the rest carried on within the speed limit (15 rad/s),
    ending where the original ends; a carry the window cannot use up is refused (NaN)."""
    v = np.array([0.0, 6.3, 6.4, -3.0, -10.0, -10.9, -7.7, -3.2, -1.6, -1.4])  # [rad]/[s]
    x = np.concatenate([[0.0], np.cumsum(v)]) / FPS
    cap, top = 0.999 * 5.0 / FPS, 15.0 / FPS
    assert chatter_flags(x[:, None], FPS).any()
    y = chatter_repair._retimed(x, cap, top)
    assert not chatter_flags(y[:, None], FPS).any()
    assert y[-1] == pytest.approx(x[-1], abs=1e-12) and np.all(np.abs(np.diff(y)) <= top + 1e-12)
    np.testing.assert_array_equal(y[:4], x[:4])  # before the turn: as it was
    assert np.isnan(chatter_repair._retimed(x[:6], cap, top)).all()  # no room to catch up


def test_a_turn_is_retimed_from_the_window_as_given_not_from_the_clips_last_cut() -> None:
    """A toe-off knee (T1's right knee on the hop clip with a limb-direction cost: extending at
    -5.1 rad/s while its foot still stands, flexing at +6.4 rad/s two frames after lift-off):
    the retime candidates are that window retimed (the stance steps kept, the swing's held
    under 5 rad/s), not the last clip candidate's flat hold retimed (which froze the stance
    knee and skated the foot it stood on)."""
    v = np.array([-3.1, -3.6, -4.0, -4.4, -4.3, -5.1, 1.7, 4.7, 6.4, 7.7, 8.3, 8.7, 5.4, 4.8])
    x = np.concatenate([[0.0], np.cumsum(v)]) / FPS  # [rad]
    cap, top = 0.999 * 5.0 / FPS, np.array([23.0 / FPS])
    i, j = 4, 12  # the window (rows i .. j - 1), as _repaired passes it
    trial = x[:, None].copy()
    retimed = [trial[:, 0].copy() for kind in chatter_repair._edits(trial, i, j,
               np.array([0]), cap, top) if kind == "retime"]  # fmt: skip
    assert len(retimed) == 2
    late = retimed[0]
    np.testing.assert_array_equal(late[:9], x[:9])  # up to the +6.4 step: as it was
    assert not chatter_flags(late[:, None], FPS).any()
    assert late[j:] == pytest.approx(x[j:], abs=1e-12)  # caught up within the window


def test_a_slowed_turn_dwells_there_on_the_clips_own_poses(tmp_path: Path) -> None:
    """generated-1's push-off knee on the hop clip (straightening at 6.1 rad/s, bending at 7-10
    rad/s as the toe leaves the floor; a clip or retime of the knee alone slid the toe): the
    whole robot slowed at the turn and sped up around it. Each resampled frame lies between
    two consecutive frames of the clip, joint by joint (a leg standing still stays still), the
    pelvis quaternion unit, the window's ends held, and the knee no longer chatters."""
    model = _legs(tmp_path)
    v = np.array([-2.5, -2.7, -3.0, -3.4, -3.8, -4.3, -4.8, -6.1, 2.2, 7.2, 10.1, 9.8, 8.4, 6.8])
    knee = 1.0 + np.concatenate([[0.0], np.cumsum(v)]) / FPS  # [rad]
    n = knee.size
    q = _stand(model, np.full(n, 0.36))
    jnt = model.mj.joint("lknee").qposadr[0]
    q[:, jnt] = knee
    yaw = np.linspace(0.0, 0.3, n)  # the pelvis turning about z
    q[:, 3:7] = np.stack([np.cos(yaw / 2), 0 * yaw, 0 * yaw, np.sin(yaw / 2)], axis=1)
    assert chatter_flags(knee[:, None], FPS).any()
    flags = chatter_flags(knee[:, None], FPS)[:, 0]
    turn = float(np.flatnonzero(flags).mean())
    slow = chatter_repair._Slow(model, turn)
    fixed = 0
    for dwell in chatter_repair.SLOW_DWELLS:
        for width in chatter_repair.SLOW_WIDTHS:
            out = np.vstack([q[:1], slow(q, dwell, width), q[-1:]])
            assert out.shape == q.shape and np.all(np.isfinite(out))
            np.testing.assert_allclose(np.linalg.norm(out[:, 3:7], axis=1), 1.0, atol=1e-12)
            lo, hi = np.minimum(q[:-1], q[1:]) - 1e-9, np.maximum(q[:-1], q[1:]) + 1e-9
            between = (out[:, None] >= lo[None]) & (out[:, None] <= hi[None])  # (n, n - 1, nq)
            assert between.all(axis=2).any(axis=1).all()  # each frame: between two of the clip's
            still = [c for c in range(7, q.shape[1]) if np.ptp(q[:, c]) == 0.0]
            assert still
            np.testing.assert_allclose(out[:, still], q[:, still], rtol=0, atol=1e-12)
            assert np.all(np.diff(out[:, 3]) <= 1e-12)  # the yaw still turns one way
            fixed += not chatter_flags(out[:, [jnt]], FPS).any()
    assert fixed >= 1


def test_a_quick_step_straight_up_is_blended_over_the_leg_not_slid(tmp_path: Path) -> None:
    """Booster T1's right foot on the hop clip with collision off (frames 536-544): lifted
    36 mm and set down again within 8 frames, straight up (hip, knee and ankle together keep
    the foot under the hip), the knee flexing and extending at 5-15 rad/s. A clip, retime or
    smoothing of the knee alone moves the foot sideways where it is near the floor (a skating
    frame), the whole robot slowed lifts it where the source has it down (floating): on main
    3 of its 5 chatter frames stayed. The leg's hinges blended towards the line between the
    window's edges keep the foot under the hip and remove them, no floor figure worse, only
    that leg's hinges edited, their values between what they took there."""
    model = _legs(tmp_path)
    T, mj = 40, model.mj
    lift = np.zeros(T)
    lift[16:25] = [0.004, 0.010, 0.025, 0.036, 0.030, 0.016, 0.0097, 0.002, 0.0]  # [m]
    q = _stand(model, np.full(T, 0.37))
    knee = 2.0 * np.arccos((0.37 - SOLE - lift) / (THIGH + SHIN))
    leg = [mj.jnt_qposadr[mj.joint("l" + j).id] for j in ("hip", "knee", "ankle")]
    q[:, leg] = np.stack([-knee / 2, knee, -knee / 2], axis=1)
    contacts = np.ones((T, 2), dtype=bool)
    contacts[18:21, 0] = False  # the source's left foot up at the top of the step only
    feet, is_contact, speed = ["lfoot", "rfoot"], np.array([True, True]), np.full(model.nv, 50.0)
    cols = _hinges(model)
    assert chatter_flags(q[:, cols], FPS).any(axis=1).sum() == 5  # frames 17-21
    out, repair = repair_chatter(model, q, FPS, feet, is_contact, contacts, speed)
    assert not chatter_flags(out[:, cols], FPS).any()
    judge = chatter_repair._Judge(model, FPS, feet, is_contact, contacts, speed)
    assert np.all(judge(out, 0) <= judge(q, 0))
    assert sorted(np.flatnonzero(np.abs(out - q).max(axis=0) > 0).tolist()) == sorted(leg)
    assert all(b - a <= 12 for a, b in repair.windows)
    for c in leg:
        assert out[:, c].min() >= q[:, c].min() - 1e-12 and out[:, c].max() <= q[:, c].max() + 1e-12
    fh0 = floor_heights(model, q, FPS, feet, is_contact)
    fh1 = floor_heights(model, out, FPS, feet, is_contact)
    assert fh1.foot_lowest[:, 1] == pytest.approx(fh0.foot_lowest[:, 1], abs=1e-12)  # right
    data = mujoco.MjData(mj)
    ankle = []
    for (
        qt
    ) in out:  # the left foot stays under its hip: < 1 mm off in x (7.1 mm on main: the knee alone)
        data.qpos[:] = qt
        mujoco.mj_kinematics(mj, data)
        ankle.append(data.xpos[mj.body("lfoot").id].copy())
    assert np.abs(np.array(ankle)[:, 0] - q[0, 0]).max() < 1e-3


def test_a_hinges_limb_is_its_chain_from_where_it_leaves_the_trunk(tmp_path: Path) -> None:
    """The blend's columns: a knee's limb is its own leg from the hip down (not the other leg,
    the arms or the waist), an elbow's its arm from the shoulder, the bundled humanoid's
    waist its whole upper body (the torso carries the neck and both arms)."""
    model = _legs(tmp_path)
    names = [model.mj.joint(j).name for j in np.flatnonzero(model.mj.jnt_type == 3)]
    masks = chatter_repair._limb_masks(model)
    for i, n in enumerate(names):
        assert [names[k] for k in np.flatnonzero(masks[i])] == [
            n[0] + j for j in ("hip", "knee", "ankle")
        ]
    model = load_model("humanoid")
    names = [model.mj.joint(j).name for j in np.flatnonzero(model.mj.jnt_type == 3)]
    masks = chatter_repair._limb_masks(model)

    def limb(name: str) -> set[str]:
        return {names[k] for k in np.flatnonzero(masks[names.index(name)])}

    assert limb("left_knee") == {
        n for n in names if n.startswith(("left_hip", "left_knee", "left_ankle"))
    }
    arm = ("right_shoulder", "right_elbow", "right_wrist")
    assert (
        limb("right_elbow")
        == limb("right_shoulder_roll")
        == {n for n in names if n.startswith(arm)}
    )
    upper = {
        n
        for n in names
        if n.startswith(("waist", "neck")) or "shoulder" in n or "elbow" in n or "wrist" in n
    }
    assert limb("waist_yaw") == upper
