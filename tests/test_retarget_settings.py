"""Retargeting settings as one checked type (issue 26 item 3): each bad field is one error
naming it, from the API and from the command (naming its flag); the settings object and the
keywords give the same motion to the bit; the object pickles and drives a 2-worker batch."""

from __future__ import annotations

import json
import math
import pickle
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from treeik.batch import make_executor
from treeik.batch.retarget import retarget_batch
from treeik.retarget import load_motion, load_robot, retarget, save_motion
from treeik.retarget.contacts import ContactSettings
from treeik.retarget.samples import sample_clip
from treeik.retarget.settings import RetargetError, RetargetSettings
from treeik.retarget.synth import make_clip

BAD = [
    ("ticks_per_frame", 0, "1 to 10"),
    ("ticks_per_frame", 11, "1 to 10"),
    ("ticks_per_frame", 1.5, "an integer"),
    ("ticks_per_frame", True, "an integer"),
    ("joint_speed", -1.0, "> 0"),
    ("joint_speed", math.nan, "got nan"),
    ("joint_speed", {1: 2.0}, "joint names"),
    ("base_speed", 0.0, "> 0"),
    ("base_angular_speed", math.inf, "got inf"),
    ("posture_cost", -1e-3, ">= 0"),
    ("posture_cost", 1e308, "<= 1e+06"),
    ("stance_cost", "10", "got '10'"),
    ("damping", math.nan, "got nan"),
    ("collision", "others", "'self' or a table"),
    ("collision", {"gain": 1.0, "colour": 1}, "unknown key 'colour'"),
    ("contacts", {"blend_s": 0.1}, "ContactSettings"),
    ("backend", "no_such_qp", "no_such_qp"),
    ("backend", 3, "a name"),
    ("keep_calibration", "yes", "true or false"),
    ("chatter_repair", 1, "true or false"),
    ("size_cost_exponents", (0.5,), "two numbers 0 to 1"),
    ("size_cost_exponents", (0.5, 1.5), "two numbers 0 to 1"),
    ("limb_direction_costs", (0.1, -0.1), ">= 0"),
    ("limb_direction_costs", 0.1, "two numbers"),
]


@pytest.fixture(scope="module")
def clip():
    return make_clip("walk", "cmu", duration=0.1).motion


@pytest.mark.parametrize(("field", "value", "words"), BAD)
def test_each_bad_field_is_one_error_naming_it(clip, field: str, value: object, words: str):
    """The one validator, reached alike by the settings object and by retarget()'s keywords
    (before any solve), one line naming the field, with the field kept for the CLI."""
    for make in (lambda: RetargetSettings(**{field: value}),
                 lambda: retarget(clip, "humanoid", **{field: value})):  # fmt: skip
        with pytest.raises(RetargetError) as info:
            make()
        msg = str(info.value)
        assert "\n" not in msg and f"retarget setting {field}" in msg and words in msg, msg
        assert info.value.field == field
        again = pickle.loads(pickle.dumps(info.value))  # crosses a worker's pipe as itself
        assert type(again) is RetargetError and again.field == field and str(again) == msg


def test_unknown_settings_and_a_wrong_settings_type_are_refused(clip):
    with pytest.raises(RetargetError, match="unknown retarget setting 'tick'; valid: ticks_per"):
        retarget(clip, "humanoid", tick=2)
    with pytest.raises(RetargetError, match="settings must be a RetargetSettings, got dict"):
        retarget(clip, "humanoid", None, {"ticks_per_frame": 2})


def test_the_settings_are_checked_once_and_stored_as_checked():
    s = RetargetSettings(joint_speed=12, base_speed=np.float32(2.5), collision={"gain": 0.5})
    assert type(s.joint_speed) is float and s.joint_speed == 12.0 and s.base_speed == 2.5
    assert s.contacts == ContactSettings() and s.collision.gain == 0.5
    table = {"hip": 3.0}
    t = RetargetSettings(joint_speed=table)
    table["hip"] = 99.0  # the caller's table changed later: the settings keep their copy
    assert t.joint_speed == {"hip": 3.0}
    with pytest.raises(AttributeError):
        s.ticks_per_frame = 3  # type: ignore[misc]


SETTINGS = {"ticks_per_frame": 2, "joint_speed": 12.0, "stance_cost": 5.0, "damping": 2e-3,
            "contacts": ContactSettings(blend_s=0.05)}  # fmt: skip


def test_the_settings_object_and_the_keywords_give_the_same_motion_to_the_bit():
    motion = load_motion(sample_clip())
    robot = load_robot("humanoid")
    # A process's first retarget differs from the next ones by ~1e-13 (the compiled kernels'
    # first call); from the second on, equal settings give equal bits.
    default = retarget(motion, robot)
    by_object = retarget(motion, robot, None, RetargetSettings(**SETTINGS))
    by_keywords = retarget(motion, robot, **SETTINGS)
    mixed = retarget(motion, robot, None, RetargetSettings(ticks_per_frame=2), joint_speed=12.0,
                     stance_cost=5.0, damping=2e-3,
                     contacts=ContactSettings(blend_s=0.05))  # fmt: skip
    assert by_object.metrics["ticks_per_frame"] == 2
    for other in (by_keywords, mixed):
        assert np.array_equal(by_object.qpos, other.qpos)
        assert np.array_equal(by_object.robot_points, other.robot_points)
    assert not np.array_equal(default.qpos, by_object.qpos)  # the settings took effect


def test_settings_pickle_and_drive_a_two_worker_batch(tmp_path: Path):
    s = RetargetSettings(**SETTINGS)
    assert pickle.loads(pickle.dumps(s)) == s
    clips = tmp_path / "clips"
    clips.mkdir()
    for i in range(2):
        save_motion(make_clip("walk", "cmu", fps=60, duration=0.5 + 0.25 * i).motion,
                    clips / f"walk_{i}.bvh")  # fmt: skip
    out = tmp_path / "out"
    summary = retarget_batch(str(clips), "humanoid", out, executor=make_executor(2), settings=s,
                             progress=False, report=False)  # fmt: skip
    assert summary.done == 2 and not summary.failed, summary.failures
    robot = load_robot("humanoid")
    for i in range(2):
        with np.load(out / f"walk_{i}" / "motion.npz") as z:
            qpos = z["qpos"]
        serial = retarget(load_motion(clips / f"walk_{i}.bvh"), robot, None, s)
        np.testing.assert_allclose(qpos, serial.qpos, rtol=0, atol=1e-12)
        metrics = json.loads((out / f"walk_{i}" / "metrics.json").read_text(encoding="utf-8"))
        assert metrics["ticks_per_frame"] == 2
    head = json.loads((out / "manifest.jsonl").read_text(encoding="utf-8").splitlines()[0])
    assert json.dumps(head).count('"ticks_per_frame": 2') == 1, head  # the job's settings


def _cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "treeik", *args], capture_output=True, text=True, timeout=300
    )


@pytest.mark.parametrize(
    ("flags", "words"),
    [(["--ticks", "0"], ["--ticks", "ticks_per_frame", "1 to 10", "got 0"]),
     (["--ticks", "11", "--workers", "1"], ["--ticks", "1 to 10", "got 11"]),
     (["--joint-speed", "nan"], ["--joint-speed", "got nan"]),
     (["--joint-speed", "-2", "--chunk-s", "1"], ["--joint-speed", "> 0", "got -2"]),
     (["--joint-speed", "1e300", "--workers", "1"], ["--joint-speed", "<= 1e+06"]),
     (["--sole-passes", "9"], ["--sole-passes", "sole_passes", "0 to 5", "got 9"]),
     (["--sole-passes", "-1", "--workers", "1"], ["--sole-passes", "0 to 5", "got -1"])],
)  # fmt: skip
def test_a_bad_flag_is_exit_2_and_one_line_naming_it(tmp_path: Path, flags, words):
    """One line from the same validator, for one clip, a batch and a streamed clip alike, and
    nothing written."""
    out = tmp_path / "out"
    proc = _cli("retarget", str(sample_clip()), "--robot", "humanoid", "--out", str(out), *flags)
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.count("\n") == 1, proc.stderr
    assert proc.stderr.startswith("treeik retarget: error: ") and "Traceback" not in proc.stderr
    for w in words:
        assert w in proc.stderr, proc.stderr
    assert not out.exists() and not list(tmp_path.glob(".out*"))


def test_sole_passes_flag_is_the_setting(tmp_path: Path) -> None:
    """``--sole-passes 0`` gives the motion of ``retarget(..., sole_passes=0)`` (one solve, no
    sole corrections), which differs from the default two passes'."""
    out = tmp_path / "out"
    proc = _cli("retarget", str(sample_clip()), "--robot", "humanoid", "--out", str(out),
                "--sole-passes", "0", "--no-plots", "--no-collision")  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    with np.load(out / "motion.npz") as z:
        qpos = z["qpos"]
    motion = load_motion(sample_clip())
    none = retarget(motion, "humanoid", None, sole_passes=0, collision=None)
    default = retarget(motion, "humanoid", None, collision=None)
    np.testing.assert_allclose(qpos, none.qpos, rtol=0, atol=1e-9)
    assert np.abs(default.qpos - none.qpos).max() > 1e-4
