"""Output formats (issue 24 item 1): each written for the shipped CMU clip on the bundled
humanoid and on gymnasium's, and read back the way its consumer reads it:

* ``csv``: BeyondMimic's and mjlab's ``csv_to_npz``: ``np.loadtxt(path, delimiter=",")``, then
  ``[:, :3]`` base position, ``[:, 3:7][:, [3, 0, 1, 2]]`` base quaternion to wxyz, ``[:, 7:]``
  joints;
* ``mjlab``: mjlab's and BeyondMimic's ``MotionLoader``: ``np.load`` and the seven keys, as
  float32 tensors;
* ``gmr``: GMR's ``load_robot_motion``: ``pickle.load``, the six keys, ``root_rot[:, [3, 0, 1,
  2]]`` to wxyz.

Values are checked against MuJoCo run here (a fresh ``MjData`` per check), resampling against
the source frames it must pass through, velocities against finite differences of the poses.
"""

from __future__ import annotations

import pickle
import shutil
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import mujoco
import numpy as np
import pytest

from treeik.errors import MotionError
from treeik.model import RobotModel
from treeik.retarget import formats, load_motion, load_robot, retarget
from treeik.retarget.output import OutputSpec, output_spec, write_outputs
from treeik.retarget.robot_clip import RobotClip, joint_order, resample, velocities
from treeik.retarget.samples import sample_clip

ROBOTS = ("humanoid", "gymnasium_humanoid")
TREEIK = [sys.executable, "-m", "treeik"]


@pytest.fixture(scope="module")
def results() -> dict[str, object]:
    """The shipped 1 s CMU walk retargeted onto both humanoids, at 120 Hz exactly (its BVH says
    ``Frame Time: 0.008333``, 120.0005 Hz), so that frames of other rates fall on its frames."""
    motion = load_motion(sample_clip())
    return {
        name: replace(retarget(motion, load_robot(name), progress=False), fps=120.0)
        for name in ROBOTS
    }


@pytest.fixture(scope="module")
def written(results, tmp_path_factory) -> dict[str, Path]:
    """Every format of each robot's clip, written by :func:`write_outputs` at its defaults."""
    out = {}
    for name, res in results.items():
        spec = output_spec(["treeik", "csv", "mjlab", "gmr"], model=res.model)
        out[name] = write_outputs(
            res, tmp_path_factory.mktemp(name) / "clip", plots=False, spec=spec
        )
    return out


def _fk(model: RobotModel, q: np.ndarray) -> mujoco.MjData:
    data = mujoco.MjData(model.mj)
    data.qpos[:] = q
    mujoco.mj_kinematics(model.mj, data)
    return data


def _robot_bodies(model: RobotModel) -> list[int]:
    return [b for b in range(1, model.mj.nbody) if model.mj.body_rootid[b] == 1]


def test_the_registry_lists_one_module_per_format_and_names_unknown_ones():
    assert formats.names() == ["csv", "gmr", "mjlab", "treeik"]
    files = {n: formats.get(n).files for n in formats.names()}
    assert files == {
        "csv": ("motion_unitree.csv",),
        "gmr": ("motion_gmr.pkl",),
        "mjlab": ("motion_mjlab.npz",),
        "treeik": ("motion.npz", "motion.csv"),
    }
    assert [f.name for f in formats.check_formats(None)] == ["treeik"]
    assert [f.name for f in formats.check_formats(["gmr", "csv", "gmr"])] == ["gmr", "csv"]
    with pytest.raises(MotionError, match=r"^unknown output format 'bvh'; formats: csv, gmr") as e:
        formats.get("bvh")
    assert "\n" not in str(e.value)


ROOT_TRACK = """
import numpy as np

from treeik.retarget.formats import Format


def write(clip, file, fh):
    np.savetxt(fh, clip.qpos[:, :3], delimiter=" ")  # the base's path only


FORMAT = Format(name="root_track", files=("root.txt",), doc="the base path", write=write, fps=10.0)
"""


def test_a_new_format_is_one_file(results, tmp_path, monkeypatch):
    """A module dropped into the package's folder is a format: named by ``--format``, written
    at its own rate (here a folder added to the package's path stands for that folder)."""
    (tmp_path / "pkg").mkdir()
    (tmp_path / "pkg" / "root_track.py").write_text(ROOT_TRACK, encoding="utf-8")
    monkeypatch.setattr(formats, "__path__", [*formats.__path__, str(tmp_path / "pkg")])
    formats._names.cache_clear()
    try:
        assert "root_track" in formats.names()
        res = results["humanoid"]
        spec = output_spec(["root_track"], model=res.model)
        out = write_outputs(res, tmp_path / "o", plots=False, spec=spec)
        track = np.loadtxt(out / "root.txt")
        np.testing.assert_allclose(track, res.qpos[::12, :3], atol=1e-12)  # 120 Hz -> 10 Hz
    finally:
        formats._names.cache_clear()  # recomputed from the restored path on next use
        sys.modules.pop("treeik.retarget.formats.root_track", None)


# ---- csv: Unitree / BeyondMimic rows -------------------------------------------------------


@pytest.mark.parametrize("robot", ROBOTS)
def test_csv_reads_back_as_beyondmimic_reads_it(results, written, robot):
    res = results[robot]
    motion = np.loadtxt(written[robot] / "motion_unitree.csv", delimiter=",")  # csv_to_npz
    base_pos, base_rot = motion[:, :3], motion[:, 3:7][:, [3, 0, 1, 2]]  # xyzw -> wxyz
    dof = motion[:, 7:]
    # 30 Hz from 120 Hz: output frame k is source frame 4k, which resampling passes through.
    T = res.qpos.shape[0]
    assert motion.shape == ((T - 1) // 4 + 1, res.model.nq)
    src = res.qpos[::4]
    np.testing.assert_allclose(base_pos, src[:, :3], atol=1e-8)
    np.testing.assert_allclose(base_rot, src[:, 3:7], atol=1e-8)
    np.testing.assert_allclose(dof, src[:, 7:], atol=1e-8)  # the model's qpos order
    np.testing.assert_allclose(np.linalg.norm(base_rot, axis=1), 1.0, atol=1e-8)


# ---- mjlab .npz -----------------------------------------------------------------------------


def _mjlab(path: Path) -> dict[str, np.ndarray]:
    """mjlab's MotionLoader: np.load, its keys, as float32 arrays (its torch tensors)."""
    data = np.load(path)
    keys = ("joint_pos", "joint_vel", "body_pos_w", "body_quat_w", "body_lin_vel_w",
            "body_ang_vel_w")  # fmt: skip
    out = {k: np.asarray(data[k], dtype=np.float32) for k in keys}
    out["fps"] = data["fps"]
    return out


def _world_ang_vel(quats: np.ndarray, dt: float) -> np.ndarray:
    """Central-difference angular velocity [rad/s] of ``(T, B, 4)`` wxyz world orientations,
    world axes (interior frames): ``log(q[t+1] q[t-1]^-1) / 2dt``."""
    T, B, _ = quats.shape
    w = np.zeros((T - 2, B, 3))
    for t in range(1, T - 1):
        for b in range(B):
            rel, neg = np.zeros(4), np.zeros(4)
            mujoco.mju_negQuat(neg, quats[t - 1, b])
            mujoco.mju_mulQuat(rel, quats[t + 1, b], neg)
            mujoco.mju_quat2Vel(w[t - 1, b], rel, 2 * dt)
    return w


@pytest.mark.parametrize("robot", ROBOTS)
def test_mjlab_reads_back_with_mujocos_poses(results, written, robot):
    res = results[robot]
    model = res.model
    d = _mjlab(written[robot] / "motion_mjlab.npz")
    assert d["fps"].shape == (1,) and d["fps"][0] == 50.0
    T = res.qpos.shape[0]
    n = int(np.floor((T - 1) / 120 * 50 + 1e-9)) + 1
    bodies = _robot_bodies(model)
    B = len(bodies)
    assert d["joint_pos"].shape == (n, model.nq - 7) and d["joint_vel"].shape == (n, model.nv - 6)
    for k in ("body_pos_w", "body_lin_vel_w", "body_ang_vel_w"):
        assert d[k].shape == (n, B, 3)
    assert d["body_quat_w"].shape == (n, B, 4)
    names = np.load(written[robot] / "motion_mjlab.npz")["body_names"]
    assert list(names) == [model.mj.body(b).name for b in bodies]
    # every 5th frame at 50 Hz (0.1 s) is a source frame (every 12th at 120 Hz): MuJoCo's pose
    for k in range(0, n, 5):
        data = _fk(model, res.qpos[12 * k // 5])
        np.testing.assert_allclose(d["body_pos_w"][k], data.xpos[bodies], atol=2e-6)
        np.testing.assert_allclose(d["body_quat_w"][k], data.xquat[bodies], atol=2e-6)
        np.testing.assert_allclose(d["joint_pos"][k], res.qpos[12 * k // 5, 7:], atol=2e-6)
    np.testing.assert_allclose(d["body_pos_w"][:, 0], d["body_pos_w"][:, 0])  # base is body 0
    assert bodies[0] == 1


@pytest.mark.parametrize("robot", ROBOTS)
def test_mjlab_velocities_are_the_derivatives_of_its_poses(results, written, robot):
    """Joint velocities are the central differences of the joint positions (float32 apart).
    Body velocities, MuJoCo's J(q) qdot, agree with the central differences of the body poses
    to second order in the frame time. Measured 2026-12-23 (interior frames, 50 and 120 Hz):
    medians 1.4e-4 to 4.2e-4 m/s and 0.7e-3 to 1.8e-3 rad/s, 95th percentiles up to 9.7e-3 m/s
    and 2.2e-2 rad/s, at median speeds 0.15 m/s and 0.4 rad/s; a forward difference (half a
    frame off) would be 2.4e-2 m/s at the median."""
    d = _mjlab(written[robot] / "motion_mjlab.npz")
    dt = 1 / 50
    np.testing.assert_allclose(d["joint_vel"], np.gradient(d["joint_pos"], dt, axis=0), atol=2e-5)
    res = results[robot]
    for rate in (50.0, 120.0):
        q = resample(res.model, res.qpos, 120.0, rate)
        s = RobotClip(res, q, rate, joint_order(res.model)).body_states
        if rate == 50.0:  # what the file holds
            np.testing.assert_allclose(d["body_lin_vel_w"], s.lin_vel, atol=1e-5)
            np.testing.assert_allclose(d["body_ang_vel_w"], s.ang_vel, atol=1e-5)
        h = 1 / rate
        lin = np.abs(np.gradient(s.pos, h, axis=0)[1:-1] - s.lin_vel[1:-1])
        ang = np.abs(_world_ang_vel(s.quat, h) - s.ang_vel[1:-1])
        assert np.median(lin) < 1e-3 and np.percentile(lin, 95) < 2e-2
        assert np.median(ang) < 5e-3 and np.percentile(ang, 95) < 5e-2


# ---- gmr .pkl -------------------------------------------------------------------------------


@pytest.mark.parametrize("robot", ROBOTS)
def test_gmr_reads_back_as_load_robot_motion_reads_it(results, written, robot):
    res = results[robot]
    model = res.model
    with open(written[robot] / "motion_gmr.pkl", "rb") as f:  # GMR's load_robot_motion
        motion_data = pickle.load(f)
        fps = motion_data["fps"]
        root_pos = motion_data["root_pos"]
        root_rot = motion_data["root_rot"][:, [3, 0, 1, 2]]  # from xyzw to wxyz
        dof_pos = motion_data["dof_pos"]
        local_body_pos = motion_data["local_body_pos"]
        link_body_list = motion_data["link_body_list"]
    assert fps == 120.0  # the clip's own rate by default
    np.testing.assert_array_equal(root_pos, res.qpos[:, :3])
    np.testing.assert_array_equal(root_rot, res.qpos[:, 3:7])
    np.testing.assert_array_equal(dof_pos, res.qpos[:, 7:])  # GMR sets qpos[7:] = dof_pos
    bodies = _robot_bodies(model)
    assert link_body_list == [model.mj.body(b).name for b in bodies]
    T = res.qpos.shape[0]
    assert local_body_pos.shape == (T, len(bodies), 3)
    for t in range(0, T, 17):  # GMR's FK at an identity root: MuJoCo with the base at the origin
        q = res.qpos[t].copy()
        q[:7] = [0, 0, 0, 1, 0, 0, 0]
        np.testing.assert_allclose(local_body_pos[t], _fk(model, q).xpos[bodies], atol=1e-12)


# ---- treeik (the default) -------------------------------------------------------------------


def test_the_default_is_treeiks_own_files(results, tmp_path):
    res = results["humanoid"]
    out = write_outputs(res, tmp_path / "o", plots=False)
    assert sorted(p.name for p in out.iterdir()) == ["metrics.json", "motion.csv", "motion.npz"]
    z = np.load(out / "motion.npz")
    np.testing.assert_array_equal(z["qpos"], res.qpos)
    assert float(z["fps"]) == 120.0
    table = np.loadtxt(out / "motion.csv", delimiter=",", skiprows=1)
    np.testing.assert_allclose(table[:, 1:], res.qpos, atol=1e-8)


# ---- --fps resampling -----------------------------------------------------------------------


def test_resampling_passes_through_the_source_frames_and_stays_between_them(results):
    res = results["humanoid"]
    model, q = res.model, res.qpos
    np.testing.assert_array_equal(resample(model, q, 120.0, 120.0), q)
    half = resample(model, q, 120.0, 60.0)
    np.testing.assert_allclose(half, q[::2], atol=1e-12)
    up = resample(model, q, 120.0, 480.0)  # 4 frames per source frame
    assert up.shape == (4 * (q.shape[0] - 1) + 1, model.nq)
    np.testing.assert_allclose(up[::4], q, atol=1e-12)
    # the base quaternion: unit, and slerp's midpoint is as far from both ends
    quat = up[:, 3:7]
    np.testing.assert_allclose(np.linalg.norm(quat, axis=1), 1.0, atol=1e-12)
    a, b, mid = q[:-1, 3:7], q[1:, 3:7], up[2::4, 3:7]
    da, db = np.abs(np.sum(a * mid, axis=1)), np.abs(np.sum(b * mid, axis=1))
    np.testing.assert_allclose(da, db, atol=1e-12)
    # PCHIP: every in-between joint value lies between its two source frames (no overshoot)
    lo = np.minimum(q[:-1], q[1:]).repeat(4, axis=0)
    hi = np.maximum(q[:-1], q[1:]).repeat(4, axis=0)
    j = np.r_[0:3, 7 : model.nq]
    assert (up[:-1, j] >= lo[:, j] - 1e-12).all() and (up[:-1, j] <= hi[:, j] + 1e-12).all()


def test_fps_sets_the_rate_of_the_formats_that_resample(results, tmp_path):
    res = results["gymnasium_humanoid"]
    spec = output_spec(["treeik", "csv", "mjlab", "gmr"], 60.0, model=res.model)
    out = write_outputs(res, tmp_path / "o", plots=False, spec=spec)
    T60 = (res.qpos.shape[0] - 1) // 2 + 1
    assert np.loadtxt(out / "motion_unitree.csv", delimiter=",").shape[0] == T60
    assert _mjlab(out / "motion_mjlab.npz")["joint_pos"].shape[0] == T60
    with open(out / "motion_gmr.pkl", "rb") as f:
        g = pickle.load(f)
    assert g["fps"] == 60.0 and g["dof_pos"].shape[0] == T60
    np.testing.assert_allclose(g["dof_pos"], res.qpos[::2, 7:], atol=1e-12)
    assert np.load(out / "motion.npz")["qpos"].shape[0] == res.qpos.shape[0]  # its own frames


BALL_ROBOT = """<mujoco><worldbody><body name="base"><freejoint name="root"/>
  <geom type="sphere" size="0.1"/>
  <body name="arm" pos="0 0 0.2"><joint name="shoulder" type="ball"/>
    <geom type="sphere" size="0.05"/>
    <body name="hand" pos="0 0 0.2"><joint name="elbow" axis="0 1 0"/>
      <geom type="sphere" size="0.05"/>
</body></body></body></worldbody></mujoco>"""


def _ball_robot() -> RobotModel:
    return RobotModel(mujoco.MjModel.from_xml_string(BALL_ROBOT), "ball_robot")


def test_a_ball_joint_is_slerped_and_differentiated_on_the_sphere():
    model = _ball_robot()
    T = 31
    t = np.arange(T) / 30.0
    q = np.tile(model.mj.qpos0, (T, 1))
    q[:, 0] = 0.5 * t  # base moves along x at 0.5 m/s
    ang = 2.0 * t  # the shoulder turns about z at 2 rad/s
    q[:, 7:11] = np.column_stack([np.cos(ang / 2), 0 * t, 0 * t, np.sin(ang / 2)])
    q[:, 11] = 0.3 * np.sin(t)
    up = resample(model, q, 30.0, 90.0)
    tt = np.arange(up.shape[0]) / 90.0
    exact = np.column_stack([np.cos(tt), 0 * tt, 0 * tt, np.sin(tt)])
    np.testing.assert_allclose(up[:, 7:11], exact, atol=1e-12)  # slerp: constant rate exactly
    v = velocities(model, up, 90.0)
    np.testing.assert_allclose(v[:, 0], 0.5, atol=1e-12)
    np.testing.assert_allclose(v[:, 6:9], np.tile([0.0, 0.0, 2.0], (len(tt), 1)), atol=1e-9)


def test_csv_refuses_a_ball_joint_and_writes_nothing(results, tmp_path):
    model = _ball_robot()
    res = replace(results["humanoid"], qpos=np.tile(model.mj.qpos0, (5, 1)), model=model)
    with pytest.raises(MotionError, match=r"^format csv has one column per joint; .*'shoulder'"):
        write_outputs(res, tmp_path / "o", plots=False, spec=OutputSpec(("mjlab", "csv")))
    assert not tmp_path.joinpath("o").exists() and list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("fmt", ["csv", "mjlab", "gmr"])
def test_a_robot_without_a_floating_base_is_refused_before_any_file(results, tmp_path, fmt):
    from treeik.model import load_model

    arm = load_model("planar_2r")
    res = replace(results["humanoid"], qpos=np.zeros((5, arm.nq)), model=arm)
    with pytest.raises(MotionError, match=rf"^format {fmt} needs a robot with one floating base"):
        output_spec(["treeik", fmt], model=arm)
    with pytest.raises(MotionError, match=rf"^format {fmt} needs a robot with one floating base"):
        write_outputs(res, tmp_path / "o", plots=False, spec=OutputSpec(("treeik", fmt)))
    assert list(tmp_path.iterdir()) == []


# ---- --joint-order --------------------------------------------------------------------------


def test_joint_order_from_a_file_orders_csv_and_mjlab_columns(results, tmp_path):
    res = results["humanoid"]
    model = res.model
    names = [j.name for j in model.joints if j.type != "free"][::-1]
    order_file = tmp_path / "order.txt"
    order_file.write_text("# reversed\n" + "\n".join(names) + "\n\n", encoding="utf-8")
    spec = output_spec(["csv", "mjlab"], joint_order_spec=order_file, model=model)
    out = write_outputs(res, tmp_path / "o", plots=False, spec=spec)
    cols = [model.joint(n).qpos_adr for n in names]
    csv = np.loadtxt(out / "motion_unitree.csv", delimiter=",")
    np.testing.assert_allclose(csv[:, 7:], res.qpos[::4][:, cols], atol=1e-8)
    z = np.load(out / "motion_mjlab.npz")
    assert list(z["joint_names"]) == names
    np.testing.assert_allclose(z["joint_pos"][0], res.qpos[0, cols], atol=1e-6)


def test_joint_order_actuators_is_the_actuator_order(results):
    model = results["gymnasium_humanoid"].model
    order = joint_order(model, "actuators")
    mj = model.mj
    assert order.names == tuple(mj.joint(int(mj.actuator_trnid[a, 0])).name for a in range(mj.nu))
    assert order.names[:2] == ("abdomen_y", "abdomen_z")  # qpos order has abdomen_z first
    assert list(order.qpos_cols) == [model.joint(n).qpos_adr for n in order.names]
    with pytest.raises(MotionError, match=r"^humanoid has no actuators, so no actuator order"):
        joint_order(results["humanoid"].model, "actuators")


@pytest.mark.parametrize(
    ("lines", "message"),
    [
        (
            ["left_hip_pitch", "left_hip_pich"],
            r"order.txt:2: humanoid has no joint 'left_hip_pich'",
        ),
        (["left_knee", "left_knee"], r"order.txt:2: joint 'left_knee' is listed twice"),
        (["left_knee"], r"order.txt: 28 of humanoid's 29 joints missing: left_hip_pitch"),
        (["root"], r"order.txt:1: 'root' is the floating base"),
        (["# nothing"], r"joint order .*order.txt: no joint names in it"),
    ],
)
def test_a_bad_joint_order_file_is_one_line(results, tmp_path, lines, message):
    path = tmp_path / "order.txt"
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    with pytest.raises(MotionError, match=message) as e:
        joint_order(results["humanoid"].model, path)
    assert "\n" not in str(e.value)


# ---- the command: one clip, a batch, bad options --------------------------------------------


def _run(*args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run([*TREEIK, *args], cwd=cwd, capture_output=True, text=True,
                          timeout=600, check=False)  # fmt: skip


def test_one_clip_in_every_format_from_the_command(tmp_path):
    out = tmp_path / "out"
    p = _run("retarget", str(sample_clip()), "--robot", "gymnasium_humanoid", "--out", str(out),
             "--format", "treeik", "--format", "csv", "--format", "mjlab", "--format", "gmr",
             "--fps", "40", "--joint-order", "actuators", "--no-plots", cwd=tmp_path)  # fmt: skip
    assert p.returncode == 0 and p.stderr == "", p.stderr
    files = "motion.npz, motion.csv, motion_unitree.csv, motion_mjlab.npz, motion_gmr.pkl"
    assert f"wrote {out}/: {files}, metrics.json" in p.stdout
    model = load_robot("gymnasium_humanoid")
    order = joint_order(model, "actuators")
    z = np.load(out / "motion.npz")
    qpos = z["qpos"]
    csv = np.loadtxt(out / "motion_unitree.csv", delimiter=",")
    assert csv.shape == ((qpos.shape[0] - 1) // 3 + 1, model.nq)  # 120 Hz -> 40 Hz
    q40 = resample(model, qpos, float(z["fps"]), 40.0)  # the clip is at 120.0005 Hz
    np.testing.assert_allclose(csv[:, 7:], q40[:, order.qpos_cols], atol=1e-8)
    np.testing.assert_allclose(csv[:, 7:], qpos[::3][:, order.qpos_cols], atol=1e-3)
    assert _mjlab(out / "motion_mjlab.npz")["fps"][0] == 40.0
    with open(out / "motion_gmr.pkl", "rb") as f:
        assert pickle.load(f)["fps"] == 40.0


def test_a_batch_folder_writes_each_clip_in_the_chosen_formats(tmp_path):
    clips = tmp_path / "clips"
    (clips / "sub").mkdir(parents=True)
    for name in ("a.bvh", "b.bvh", "sub/c.bvh"):
        shutil.copy(sample_clip(), clips / name)
    out = tmp_path / "out"
    args = ("retarget", str(clips), "--robot", "humanoid", "--out", str(out), "--format", "csv",
            "--format", "mjlab", "--format", "gmr", "--workers", "1", "--no-plots")  # fmt: skip
    p = _run(*args, cwd=tmp_path)
    assert p.returncode == 0 and p.stderr == "", p.stderr
    for key in ("a", "b", "sub/c"):
        folder = out / key
        assert sorted(f.name for f in folder.iterdir()) == [
            "metrics.json", "motion_gmr.pkl", "motion_mjlab.npz", "motion_unitree.csv"
        ]  # fmt: skip
        assert np.loadtxt(folder / "motion_unitree.csv", delimiter=",").shape[1] == 36
        assert _mjlab(folder / "motion_mjlab.npz")["body_pos_w"].shape[1:] == (15, 3)
        with open(folder / "motion_gmr.pkl", "rb") as f:
            assert pickle.load(f)["dof_pos"].shape[1] == 29
    a = np.loadtxt(out / "a" / "motion_unitree.csv", delimiter=",")
    np.testing.assert_array_equal(
        a, np.loadtxt(out / "sub/c" / "motion_unitree.csv", delimiter=",")
    )
    again = _run(*args, cwd=tmp_path)  # every format's files there: every clip skipped
    assert again.returncode == 0 and "3 skipped" in again.stdout, again.stdout
    (out / "b" / "motion_mjlab.npz").unlink()  # one format's file missing: that clip redone
    third = _run(*args, cwd=tmp_path)
    assert third.returncode == 0 and "2 skipped" in third.stdout, third.stdout
    assert (out / "b" / "motion_mjlab.npz").is_file()


def test_workers_on_other_machines_send_every_format_back(tmp_path):
    """A Ray worker without the shared file system writes the formats in its own folder and
    sends the files: the same bytes as a local worker's (joint order read once, sent along)."""
    from treeik.batch import make_executor
    from treeik.batch.pool import PoolExecutor
    from treeik.batch.retarget import retarget_batch

    class RemotePool(PoolExecutor):
        local = False  # as if on other machines: clip bytes out, output files back

    order = tmp_path / "order.txt"
    model = load_robot("gymnasium_humanoid")
    order.write_text("\n".join(joint_order(model, "actuators").names), encoding="utf-8")
    shutil.copy(sample_clip(), tmp_path / "walk.bvh")
    opts = {"formats": ["csv", "mjlab", "gmr"], "fps": 25.0, "joint_order": str(order)}
    for name, executor in (("remote", RemotePool(1)), ("local", make_executor(1))):
        s = retarget_batch(str(tmp_path / "walk.bvh"), "gymnasium_humanoid", tmp_path / name,
                           executor=executor, plots=False, progress=False, **opts)  # fmt: skip
        assert (s.done, s.failed) == (1, 0)
    for f in ("motion_unitree.csv", "motion_mjlab.npz", "motion_gmr.pkl"):
        remote = (tmp_path / "remote" / "walk" / f).read_bytes()
        assert remote == (tmp_path / "local" / "walk" / f).read_bytes(), f
    rows = np.loadtxt(tmp_path / "remote" / "walk" / "motion_unitree.csv", delimiter=",")
    assert rows.shape == (25, model.nq)  # 1 s at 25 Hz
    assert not (tmp_path / "remote" / "walk" / "motion.npz").exists()


#: Bad output options and what the one line says; each for one clip and for a batch.
BAD_OPTIONS = [
    (["--format", "bvh"], "unknown output format 'bvh'; formats: csv, gmr, mjlab, treeik"),
    (["--format", "csv", "--fps", "0"], "--fps: 0 frames per second is outside 1 to 10,000 Hz"),
    (["--format", "mjlab", "--fps", "nan"], "--fps: nan frames per second is outside"),
    (["--format", "csv", "--fps", "20000"], "--fps: 2e+04 frames per second is outside"),
    (["--fps", "50"], "--fps resamples the formats csv, gmr, mjlab; treeik keeps"),
    (["--format", "gmr", "--joint-order", "actuators"], "--joint-order orders the joint"),
    (["--format", "csv", "--joint-order", "actuators"], "humanoid has no actuators"),
    (["--format", "csv", "--joint-order", "nofile.txt"], "joint order nofile.txt: cannot read"),
]


@pytest.mark.parametrize(
    ("extra", "message", "batch"),
    [(e, m, b) for e, m in BAD_OPTIONS for b in (False, True)]
    + [(["--format", "csv", "--viz"], "--viz shows motion.npz: add --format treeik", False)],
)
def test_bad_output_options_are_one_line_exit_2_and_write_nothing(tmp_path, extra, message, batch):
    clip = str(sample_clip()) if not batch else str(Path(sample_clip()).parent)
    more = ["--workers", "1"] if batch else []
    p = _run("retarget", clip, "--robot", "humanoid", "--out", str(tmp_path / "out"), *extra,
             *more, cwd=tmp_path)  # fmt: skip
    assert p.returncode == 2, p.stderr
    assert p.stderr.count("\n") == 1 and p.stderr.startswith("treeik retarget: error: ")
    assert message in p.stderr, p.stderr
    assert not (tmp_path / "out").exists()
