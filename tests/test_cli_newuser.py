"""What a new user met following README.md and docs/ from a fresh clone (24 Dec): input that
no clip of a batch can change, refused once before anything is written; a MOTION that does not
exist named as such; ``treeik map --out`` saying what it wrote; the training formats of a
humanoid fixed to the world by a jointless root (dm_control's CMU humanoid), which
retargeting gives a free joint."""

from __future__ import annotations

import pickle
import sys
from pathlib import Path

import mujoco
import numpy as np
import pytest

from conftest import run_cli
from test_automap import generate
from treeik.model import load_model
from treeik.retarget.automap import map_text
from treeik.retarget.samples import sample_clip

WALK = sample_clip()


def _one_line_exit_2(code: int, err: str, *words: str) -> None:
    assert code == 2, err
    assert err.count("\n") == 1 and err.startswith("treeik retarget: error: "), err
    for w in words:
        assert w in err, f"{w!r} not in {err!r}"


def _clips(folder: Path, n: int = 2) -> Path:
    folder.mkdir()
    for i in range(n):
        (folder / f"walk_{i}.bvh").write_bytes(WALK.read_bytes())
    return folder


@pytest.mark.parametrize("robot", ["planar_2r", "seed_tree"])
def test_a_batch_onto_a_robot_that_is_no_humanoid_is_one_line_and_writes_nothing(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], robot: str
) -> None:
    """Before: every clip failed alike (exit 1, one 'failed' line per clip), after a manifest
    and a dataset report were written into --out; one clip was already one line, exit 2."""
    clips, out = _clips(tmp_path / "clips"), tmp_path / "out"
    code, stdout, err = run_cli(
        capsys, ["retarget", str(clips), "--robot", robot, "--out", str(out), "--workers", "1"]
    )
    _one_line_exit_2(code, err, f"model {robot!r} is not a humanoid", "no two legs")
    assert stdout == "" and not out.exists()


def test_a_batch_with_a_map_that_does_not_fit_the_robot_is_one_line_and_writes_nothing(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A map of another robot (the bundled humanoid's automatic map onto the 2R arm)."""
    clips, out = _clips(tmp_path / "clips"), tmp_path / "out"
    other = tmp_path / "humanoid_map.toml"
    other.write_text(map_text(load_model("humanoid"), "cmu"))
    argv = ["retarget", str(clips), "--robot", "planar_2r", "--map", str(other), "--out", str(out)]
    code, stdout, err = run_cli(capsys, [*argv, "--workers", "1"])
    _one_line_exit_2(code, err, "humanoid_map.toml", "unknown frame", "planar_2r")
    assert stdout == "" and not out.exists()


def test_a_batch_onto_a_humanoid_still_runs(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """The check passes the robots that have a bundled map and those the automatic map fits
    (a model with neither is refused above)."""
    clips, out = _clips(tmp_path / "clips", 1), tmp_path / "out"
    code, stdout, err = run_cli(
        capsys,
        ["retarget", str(clips), "--robot", "humanoid", "--out", str(out), "--workers", "1",
         "--no-collision", "--sole-passes", "0"],
    )  # fmt: skip
    assert code == 0, err
    assert "1 done, 0 failed" in stdout and (out / "walk_0" / "metrics.json").is_file()


@pytest.mark.parametrize("motion", ["no_such_folder", "no_such_folder/", "clips/new"])
def test_a_motion_path_that_does_not_exist_says_so(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], motion: str
) -> None:
    """Before: ``no_such_folder/: unknown motion file type '' (expected .bvh or .npz)``."""
    out = tmp_path / "out"
    code, stdout, err = run_cli(
        capsys, ["retarget", str(tmp_path / motion), "--robot", "humanoid", "--out", str(out)]
    )
    _one_line_exit_2(code, err, "no such file or folder", "a folder, a glob or a .txt list")
    assert "unknown motion file type" not in err and stdout == "" and not out.exists()


def test_map_out_says_what_it_wrote(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Before: exit 0 and nothing on stdout or stderr, the file's name nowhere."""
    out = tmp_path / "robot_map.toml"
    code, stdout, err = run_cli(capsys, ["map", "humanoid", "--out", str(out)])
    assert code == 0 and err == "", err
    assert stdout.count("\n") == 1 and f"wrote {out}" in stdout
    assert "--robot humanoid --map" in stdout and out.read_text().startswith("# Automatic")


def test_a_humanoid_with_a_jointless_root_is_written_in_every_format(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A generated humanoid fixed to the world by a root body without joints, as dm_control's
    CMU humanoid comes (its walker code adds the free joint): retargeting gives it a free joint
    and solves, but ``--format csv|mjlab|gmr`` was refused before the solve ('needs a robot
    with one floating base ... has 0 free joints'). Read back as the consumers do, against
    MuJoCo's kinematics of the model with that free joint."""
    robot = tmp_path / "fixed.xml"
    robot.write_text(generate(5, free=False).xml)
    spec = mujoco.MjSpec.from_file(str(robot))
    raw = spec.compile()
    (root,) = [b for b in range(1, raw.nbody) if raw.body_parentid[b] == 0]
    assert raw.body_jntnum[root] == 0 and not any(t == 0 for t in raw.jnt_type)  # no free joint
    spec.body(raw.body(root).name).add_freejoint()
    floated = spec.compile()
    out = tmp_path / "out"
    argv = ["retarget", str(WALK), "--robot", str(robot), "--out", str(out), "--no-plots"]
    fmts = ["--format", "csv", "--format", "mjlab", "--format", "gmr", "--fps", "50"]
    code, _, err = run_cli(capsys, [*argv, *fmts, "--no-collision", "--sole-passes", "0"])
    assert code == 0, err
    rows = np.loadtxt(out / "motion_unitree.csv", delimiter=",")  # BeyondMimic's csv_to_npz
    mjlab = np.load(out / "motion_mjlab.npz")
    with open(out / "motion_gmr.pkl", "rb") as f:
        gmr = pickle.load(f)
    assert rows.shape == (50, floated.nq) and float(mjlab["fps"][0]) == 50.0 == gmr["fps"]
    assert mjlab["body_pos_w"].shape == (50, floated.nbody - 1, 3)
    d = mujoco.MjData(floated)
    for k in range(0, 50, 7):
        q = np.concatenate([rows[k, :3], rows[k, 3:7][[3, 0, 1, 2]], rows[k, 7:]])
        d.qpos[:] = q
        mujoco.mj_kinematics(floated, d)
        assert np.abs(d.xpos[1:] - mjlab["body_pos_w"][k]).max() < 1e-5  # float32
        wxyz = gmr["root_rot"][k][[3, 0, 1, 2]]
        assert np.allclose(np.concatenate([gmr["root_pos"][k], wxyz, gmr["dof_pos"][k]]), q)
    assert rows[:, 2].min() > 0.3  # the base moved with the clip: the pelvis stands above ground


def test_ray_not_installed_is_one_line_and_writes_nothing(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    """``make demo``'s venv has no Ray (an extra): before, ``--ray`` said so only after the
    batch had made --out and written its journal's first line."""
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray: ImportError
    clips, out = _clips(tmp_path / "clips", 1), tmp_path / "out"
    code, stdout, err = run_cli(
        capsys, ["retarget", str(clips), "--robot", "humanoid", "--out", str(out), "--ray"]
    )
    _one_line_exit_2(code, err, "--ray needs the optional dependency ray", "treeik[ray]")
    assert stdout == "" and not out.exists()
