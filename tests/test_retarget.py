"""Retargeting end to end: procedural clips onto both humanoids, figures with tolerances; the
rest-pose conventions of the source do not matter; the command; bad input."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from conftest import run_cli
from treeik.model import rotation_to_wxyz
from treeik.retarget import Motion, load_motion, load_robot, retarget, retarget_file, save_motion
from treeik.retarget.feet import SLIDE_MAX_M
from treeik.retarget.metrics import joint_speeds
from treeik.retarget.motion import quat_to_matrices
from treeik.retarget.pipeline import calibration_frames
from treeik.retarget.samples import sample_clip
from treeik.retarget.synth import make_clip

REAL_CMU = sample_clip()  # the shipped sample (treeik/retarget/clips)


@pytest.fixture(scope="module")
def walks() -> dict[str, Motion]:
    """2 s walks at 120 Hz in both dialects."""
    return {d: make_clip("walk", d, fps=120, duration=2.0).motion for d in ("cmu", "lafan1")}


@pytest.fixture(scope="module")
def robots() -> dict[str, object]:
    return {name: load_robot(name) for name in ("humanoid", "gymnasium_humanoid")}


@pytest.mark.parametrize("robot", ["humanoid", "gymnasium_humanoid"])
@pytest.mark.parametrize("dialect", ["cmu", "lafan1"])
def test_a_walk_retargets_with_feet_planted_inside_the_limits(walks, robots, robot, dialect):
    res = retarget(walks[dialect], robots[robot])
    m = res.metrics
    T = walks[dialect].n_frames
    assert res.qpos.shape == (T, robots[robot].nq) and np.isfinite(res.qpos).all()
    assert m["keypoints"] >= 6 and m["failed_ticks"] == 0
    # Measured on 2026-12-23 (2 s clips): RMS 19 mm (humanoid; 12 mm before its feet were lifted
    # off the floor's skin, its joints kept off their stops and its damping raised for issue 23's
    # figures) and 10 mm (gymnasium), drift < 1 mm.
    assert m["keypoint_rms_m"] < 0.025, m["keypoint_rms_each_m"]
    # 94 mm measured (66 mm without the sole passes): a swing foot lifted 29 mm clear of the
    # floor right after toe-off (treeik.retarget.feet) holds the pelvis 45 mm behind its target.
    assert m["keypoint_max_m"] < 0.11
    assert m["contact_phases"] >= 4 and m["stance_frames"] > T / 2
    # A held foot point may follow its sole (treeik.retarget.feet.sole_slide): gymnasium's ball
    # feet roll 62 mm while their shins turn, 1.3 mm a frame (the bundled humanoid: 2.9 mm,
    # 0.2 mm a frame); what skates is judged on the geoms: 98-99 % of the near-floor
    # foot-frames still (measured).
    assert m["stance_drift_max_m"] < SLIDE_MAX_M + 0.003 and m["stance_slide_p95_m"] < 0.002
    assert m["nonskating_share"] > 0.97
    # 7.5 mm measured: the sole passes move a held foot point off its planted height where the
    # foot's geoms are off the floor (treeik.retarget.feet); 6 mm before them.
    assert m["stance_height_max_m"] < 0.009 and m["penetration_max_m"] < 0.006
    assert m["limit_violations"] == 0 and m["speed_violations"] == 0
    assert m["speed_ratio_max"] <= 1.0 + 1e-6
    assert m["first_frames_speed_max"] < 6.0  # rad/s: no first-frame jump
    lo, hi = robots[robot].lower_upper()
    assert (res.qpos >= lo - 1e-9).all() and (res.qpos <= hi + 1e-9).all()


def _bones_along_x(m: Motion) -> Motion:
    """The same motion in another rest convention: every joint's frame turned so that its first
    child bone lies along +x (as LAFAN1's rest pose has it); world positions unchanged."""
    J = len(m.joint_names)
    C = np.tile(np.eye(3), (J, 1, 1))
    x = np.array([1.0, 0.0, 0.0])
    for j in range(J):
        kids = [c for c in m.children(j) if np.linalg.norm(m.offsets[c]) > 1e-9]
        if m.parents[j] < 0 or not kids:
            continue
        d = m.offsets[kids[0]] / np.linalg.norm(m.offsets[kids[0]])
        v, c = np.cross(x, d), float(x @ d)
        s = float(np.linalg.norm(v))
        if s < 1e-12:
            C[j] = np.eye(3) if c > 0 else np.diag([-1.0, 1.0, -1.0])
            continue
        K = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
        C[j] = np.eye(3) + K + K @ K * ((1 - c) / (s * s))  # Rodrigues: x onto d
    offsets = np.array([m.offsets[j] if p < 0 else C[p].T @ m.offsets[j]
                        for j, p in enumerate(m.parents)])  # fmt: skip
    R = quat_to_matrices(m.rotations) @ C[None]
    quats = np.array([[rotation_to_wxyz(r) for r in row] for row in R])
    return Motion(m.joint_names, m.parents, offsets, m.positions, quats, m.fps, "bones along x")


def test_the_sources_rest_convention_does_not_change_the_result(walks, robots):
    m = walks["lafan1"]
    other = _bones_along_x(m)
    assert np.abs(other.rest_positions() - m.rest_positions()).max() > 0.3  # another rest pose
    a = retarget(m, robots["humanoid"])
    b = retarget(other, robots["humanoid"])
    assert np.abs(a.qpos - b.qpos).max() < 1e-6
    assert a.metrics["orientation_targets"] == ["Hips", "Spine2", "LeftFoot", "RightFoot"]


def test_both_dialects_of_one_walk_give_one_robot_motion(walks, robots):
    a = retarget(walks["cmu"], robots["humanoid"])
    b = retarget(walks["lafan1"], robots["humanoid"])
    assert np.abs(a.qpos - b.qpos).max() < 1e-3  # same body, other names and spine joints


def test_a_real_cmu_clip_retargets_without_its_t_pose_frame(robots):
    """1 s of CMU 12_01: its T-pose frame 0 is detected and left out (as --start 0.01 did);
    figures measured, with margin."""
    motion = load_motion(REAL_CMU)
    res = retarget(motion, robots["humanoid"])
    m = res.metrics
    assert m["calibration_frames"] == 1 and res.qpos.shape[0] == motion.n_frames - 1
    sliced = retarget(motion.slice(float(motion.times[1]), None), robots["humanoid"])
    assert sliced.metrics["calibration_frames"] == 0
    assert np.abs(sliced.qpos - res.qpos).max() < 1e-12
    assert m["keypoint_rms_m"] < 0.03  # 19.8 mm measured
    assert m["limit_violations"] == 0 and m["speed_violations"] == 0
    assert m["contact_phases"] >= 2
    # 26 mm measured: a held point follows its sole as the foot rolls (feet.sole_slide; 3.0 mm
    # before, 18 mm before one-frame contact breaks were bridged, contacts.py).
    assert m["stance_drift_max_m"] < SLIDE_MAX_M + 0.005
    assert m["first_frames_speed_max"] < 6.0  # rad/s: no jump from a T-pose
    kept = retarget(motion, robots["humanoid"], keep_calibration=True).metrics
    assert kept["calibration_frames"] == 0 and kept["frames"] == motion.n_frames


def _with_t_pose(m: Motion, frames: int) -> Motion:
    """``m`` with ``frames`` frames of its rest pose (a T-pose) standing at its start."""
    rest = m.rest_positions() - m.rest_positions()[0] + m.positions[0, 0]
    P = np.concatenate([np.repeat(rest[None], frames, axis=0), m.positions])
    R = None
    if m.rotations is not None:
        eye = np.zeros((frames, *m.rotations.shape[1:]))
        eye[..., 0] = 1.0
        R = np.concatenate([eye, m.rotations])
    return Motion(m.joint_names, m.parents, m.offsets, P, R, m.fps, m.source)


@pytest.mark.parametrize("frames", [1, 3])
def test_a_leading_t_pose_is_left_out_and_a_clean_clip_kept_whole(walks, robots, frames):
    clip = walks["lafan1"].slice(0, 0.5)
    posed = _with_t_pose(clip, frames)
    assert calibration_frames(clip) == 0 and calibration_frames(posed) == frames
    a = retarget(clip, robots["gymnasium_humanoid"])
    b = retarget(posed, robots["gymnasium_humanoid"])
    assert b.metrics["calibration_frames"] == frames and b.qpos.shape == a.qpos.shape
    assert np.abs(a.qpos - b.qpos).max() < 1e-12  # the same clip once the T-pose is gone
    kept = retarget(posed, robots["gymnasium_humanoid"], keep_calibration=True)
    assert kept.qpos.shape[0] == posed.n_frames
    assert kept.metrics["first_frames_speed_max"] > 2 * a.metrics["first_frames_speed_max"]


def test_keypoint_files_retarget_without_rotations(tmp_path, walks, robots):
    w = walks["cmu"].slice(0, 1.0)
    w = Motion(w.joint_names, w.parents, w.offsets, w.positions, None, w.fps, "positions only")
    path = save_motion(w, tmp_path / "walk.npz")
    res = retarget(load_motion(path), robots["humanoid"])
    assert res.metrics["orientation_targets"] == ["LeftFoot", "RightFoot"]  # planted feet only
    assert res.metrics["keypoint_rms_m"] < 0.05
    assert res.metrics["limit_violations"] == 0 and res.metrics["speed_violations"] == 0


def test_self_collision_limit_on_gymnasiums_humanoid(walks, robots):
    res = retarget(walks["cmu"].slice(0, 0.5), robots["gymnasium_humanoid"], collision="self")
    m = res.metrics
    # The pipeline's pairs: every "self" pair the one exclusion rule keeps (107; 28 when only
    # forearms and hands against trunk and thighs were watched), less one joint stop (uwaist
    # and butt: the abdomen's ranges keep them 4.9 mm apart).
    assert m["collision_pairs"] == 106 and m["first_frame"]["static_solve"] is False
    assert ("torso1", "right_thigh1") in res.collision_pairs  # a pair not arm and trunk
    assert m["limit_violations"] == 0 and m["speed_violations"] == 0
    # With mink's gain read per tick (0.85 · dt, see self_collision.collision_settings) no pair
    # ends a frame inside: 9.7 mm measured at a 10 mm minimum distance (mink's gain 0.85
    # read per second let a hand sink 41 mm into a thigh, before the step guard).
    assert 0.009 < m["collision_min_distance_m"] < 0.1
    # The ball feet roll as their shins turn (feet.sole_slide): 58 mm measured.
    assert m["keypoint_rms_m"] < 0.02 and m["stance_drift_max_m"] < SLIDE_MAX_M + 0.003


def test_self_collision_limit_on_the_bundled_humanoid_keeps_the_walk(walks, robots):
    """The pairs are chosen at home; the map's rest pose (qpos0) has a forearm touching the
    pelvis, and starting there froze the robot for 20 frames, then it caught up at its speed
    limits (4 violations, ratio 1.069, RMS 59 mm on the 2 s walk)."""
    res = retarget(walks["cmu"].slice(0, 0.5), robots["humanoid"], collision="self")
    m = res.metrics
    assert m["collision_pairs"] == 99 and m["failed_ticks"] == 0  # every "self" pair (was 20)
    assert m["speed_violations"] == 0 and m["speed_ratio_max"] <= 1.0 + 1e-6
    assert m["limit_violations"] == 0
    # Measured on 2026-12-23: RMS 21 mm (as without the limit; 12 mm before issue 23's feet,
    # limit margin and damping), closest pair 9.6 mm apart.
    assert m["keypoint_rms_m"] < 0.025 and m["keypoint_max_m"] < 0.11  # as without the limit
    assert m["stance_drift_max_m"] < 0.003
    # rad/s: no first-frame jump. 6.6 measured: the right shoulder's yaw turns the forearm
    # along the body in frames 4-8 (3.5 without the limit).
    assert m["first_frames_speed_max"] < 8.0
    assert m["collision_min_distance_m"] > 0.005


def test_a_floating_bases_speed_is_measured_in_its_own_frame_as_its_limit_is(robots):
    """The QP bounds the base's linear speed per axis of the base frame; the metric does too."""
    robot = robots["humanoid"]
    q0 = robot.home_q()
    yaw = np.pi / 4
    q0[3:7] = [np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)]
    q1 = q0.copy()
    q1[:3] += np.array([4.0, 4.0, 0.0]) / 120.0  # 4 m/s along world x and y
    v = joint_speeds(robot, np.stack([q0, q1]), 120.0)
    assert np.allclose(v[0, :3], [4.0 * np.sqrt(2.0), 0.0, 0.0], atol=1e-9)
    assert np.allclose(v[0, 3:], 0.0, atol=1e-9)


# ---------------------------------------------------------------------- the command
@pytest.fixture(scope="module")
def walk_bvh(tmp_path_factory, walks) -> Path:
    path = tmp_path_factory.mktemp("clips") / "walk.bvh"
    save_motion(walks["lafan1"].slice(0, 1.0), path, order="ZXY", unit="cm")
    return path


def test_the_command_writes_every_output(capsys, tmp_path, walk_bvh):
    out = tmp_path / "out"
    code, stdout, err = run_cli(
        capsys, ["retarget", str(walk_bvh), "--robot", "humanoid", "--out", str(out), "--json"]
    )
    assert code == 0, err
    metrics = json.loads(stdout)
    assert metrics["out"] == str(out) and metrics["frames"] == 121
    names = {"motion.npz", "motion.csv", "metrics.json", "keypoint_errors.png", "feet.png",
             "joint_speeds.png", "geometry.png"}  # fmt: skip
    assert {p.name for p in out.iterdir()} == names
    data = np.load(out / "motion.npz")
    assert data["qpos"].shape == (121, 36) and float(data["fps"]) == pytest.approx(120.0)
    assert data["keypoints"].shape == (121, 17, 3) and list(data["qpos_names"][:3]) == [
        "root_x", "root_y", "root_z"]  # fmt: skip
    csv = np.loadtxt(out / "motion.csv", delimiter=",", skiprows=1)
    assert np.abs(csv[:, 1:] - data["qpos"]).max() < 1e-8
    assert json.loads((out / "metrics.json").read_text())["keypoint_rms_m"] == pytest.approx(
        metrics["keypoint_rms_m"]
    )
    # --start/--end keep a part of the clip.
    code, stdout, _ = run_cli(capsys, ["retarget", str(walk_bvh), "--robot", "humanoid", "--out",
                                       str(tmp_path / "part"), "--start", "0.25", "--end", "0.5",
                                       "--json", "--no-plots"])  # fmt: skip
    assert code == 0 and json.loads(stdout)["frames"] == 31


def test_retarget_file_returns_the_metrics_and_writes(tmp_path, walk_bvh):
    m = retarget_file(walk_bvh, "humanoid", out_dir=tmp_path / "o", end=0.2, plots=False)
    assert m["frames"] == 25 and (tmp_path / "o" / "motion.npz").is_file()


def _bad_map(tmp_path: Path) -> Path:
    p = tmp_path / "bad.toml"
    p.write_text('[[keypoints]]\nframe = "left_ankle"\nsource = "LeftFoot"\n')
    return p


@pytest.mark.parametrize(
    ("extra", "words"),
    [
        (["--start", "0.8", "--end", "0.2"], ["start 0.8 s is after end 0.2 s"]),
        (["--start", "5"], ["no frame between 5"]),
        (["--map", "BAD"], ["keypoints[0].frame", "left_ankle"]),
        (["--map", "MISSING.toml"], ["MISSING.toml", "cannot read map"]),
        (["--ticks", "0"], ["ticks_per_frame", "1 to 10"]),
        (["--robot", "nonexistent"], ["unknown model", "nonexistent"]),
    ],
)
def test_bad_input_is_one_line_and_writes_nothing(capsys, tmp_path, walk_bvh, extra, words):
    out = tmp_path / "out"
    extra = [str(_bad_map(tmp_path)) if a == "BAD" else a for a in extra]
    extra = [str(tmp_path / a) if a == "MISSING.toml" else a for a in extra]
    argv = ["retarget", str(walk_bvh), "--robot", "humanoid", "--out", str(out), *extra]
    if "--robot" in extra:
        argv = ["retarget", str(walk_bvh), "--out", str(out), *extra]
    code, _, err = run_cli(capsys, argv)
    assert code == 2 and "Traceback" not in err
    assert err.count("\n") == 1 and err.startswith("treeik retarget: error: "), err
    for w in words:
        assert w in err, err
    assert not out.exists() and not list(tmp_path.glob(".out.*"))


def test_a_truncated_bvh_or_an_empty_clip_is_refused_by_file_and_line(capsys, tmp_path, walk_bvh):
    text = walk_bvh.read_text().splitlines()
    cut = tmp_path / "cut.bvh"
    cut.write_text("\n".join(text[: text.index("MOTION")]) + "\n")  # no MOTION section
    code, _, err = run_cli(capsys, ["retarget", str(cut), "--robot", "humanoid", "--out",
                                    str(tmp_path / "o")])  # fmt: skip
    assert code == 2 and "cut.bvh" in err and err.count("\n") == 1
    empty = tmp_path / "empty.npz"
    np.savez(empty, fps=30.0, Hips=np.zeros((0, 3)))
    code, _, err = run_cli(capsys, ["retarget", str(empty), "--robot", "humanoid", "--out",
                                    str(tmp_path / "o")])  # fmt: skip
    assert code == 2 and "empty.npz" in err and err.count("\n") == 1
    assert not (tmp_path / "o").exists()


def test_a_robot_that_never_moved_exits_1(capsys, tmp_path: Path) -> None:
    """Every QP tick failing (an empty joint box: the knee's range narrower than the QP's
    margins) leaves the robot where its first frame put it: the run says so and exits 1
    instead of passing it for a retargeted motion (exit 0 before)."""
    from treeik.resources import bundled_model

    xml = bundled_model("humanoid").read_text(encoding="utf-8")
    knee = 'name="left_knee" axis="0 1 0" range="0 2.35"'
    assert knee in xml
    robot = tmp_path / "humanoid.xml"
    robot.write_text(xml.replace(knee, knee.replace("0 2.35", "0 1e-7")), encoding="utf-8")
    out = tmp_path / "out"
    argv = ["retarget", str(sample_clip()), "--robot", str(robot), "--no-plots", "--out", str(out)]
    code, _, err = run_cli(capsys, argv)  # no bundled map fits the copy: the automatic one
    assert code == 1, err
    assert err.strip().splitlines()[-1].startswith("treeik retarget: error: ")
    assert "never moved" in err and (out / "metrics.json").is_file()
    assert json.loads((out / "metrics.json").read_text())["failed_ticks"] > 100
    # With --json too (exit 0 before, which a script reading the figures took for a motion;
    # Menagerie's ToddlerBot 2xc): the figures on stdout, the one line on stderr.
    code, printed, err = run_cli(capsys, [*argv, "--json"])
    assert code == 1 and json.loads(printed)["failed_ticks"] > 100
    assert err.strip().splitlines()[-1].startswith("treeik retarget: error: ")
    assert "never moved" in err


def test_the_summary_shows_the_geometry_figures(capsys, tmp_path: Path) -> None:
    """The console summary carries the figures judged on the robot's geoms, as metrics.json."""
    import re

    out = tmp_path / "out"
    argv = ["retarget", str(sample_clip()), "--robot", "humanoid", "--no-plots", "--out", str(out)]
    code, stdout, _ = run_cli(capsys, argv)
    assert code == 0
    line = next(s for s in stdout.splitlines() if s.startswith("geometry: "))
    m = json.loads((out / "metrics.json").read_text())
    shown = dict(re.findall(r"([a-z-]+) ([\d.]+)%", line))
    for name, key in (
        ("non-penetration", "nonpenetration_share"),
        ("non-floating", "nonfloating_share"),
        ("non-skating", "nonskating_share"),
        ("feasibility", "feasibility_share"),
        ("pinned", "pinned_share"),
        ("forced", "forced_share"),
        ("chatter", "chatter_share"),
    ):
        assert float(shown[name]) == pytest.approx(100 * m[key], abs=0.05), name
    assert f"self-penetration {m['self_penetration_frames']} frames" in line
    assert f"limb angle mean {m['limb_angle_mean_deg']:.1f} deg" in line
