"""A BVH clip's frames are checked once (issue 24 item 2): the forward kinematics' reader
bounds the positions itself and hands its fresh arrays to :meth:`Motion.of_checked`, which
keeps them as they are instead of copying and checking them again; the Motion is the one the
checking constructor gives, bit for bit, and a reader's wrong array is still refused. Every
Motion holds C-contiguous float64 arrays: read, strided, transposed, sliced or resampled."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from treeik.errors import MotionError
from treeik.model import load_model
from treeik.retarget import bvh, load_motion, motion
from treeik.retarget.bvh_stream import open_bvh_stream
from treeik.retarget.motion import Motion
from treeik.retarget.robot_clip import resample
from treeik.retarget.robot_motion import robot_motion
from treeik.retarget.synth import make_clip

HOP = Path(bvh.__file__).parent / "clips" / "cmu_131_03_hop.bvh"


def test_a_bvh_clip_s_frames_are_not_copied_and_checked_again(monkeypatch):
    checked: list[str] = []
    original = motion._array

    def spy(value, shape, what, where):
        checked.append(what)
        return original(value, shape, what, where)

    monkeypatch.setattr(motion, "_array", spy)
    load_motion(HOP)
    assert checked == ["offsets"]  # the (J, 3) skeleton only


def test_the_bvh_motion_is_the_checking_constructor_s(tmp_path):
    from treeik.retarget import save_motion

    walk = tmp_path / "walk.bvh"
    save_motion(make_clip("walk", "cmu", fps=120, duration=1.0).motion, walk)
    for path in (HOP, walk):
        m = load_motion(path)
        again = Motion(m.joint_names, m.parents, m.offsets, m.positions, m.rotations, m.fps,
                       m.source)  # fmt: skip
        for name in ("offsets", "positions", "rotations"):
            a, b = getattr(m, name), getattr(again, name)
            assert a.dtype == b.dtype == np.float64
            assert a.tobytes() == b.tobytes() and a.strides == b.strides
            assert not a.flags.writeable
        assert (m.joint_names, m.parents, m.fps) == (again.joint_names, again.parents, again.fps)


def _fields(T: int = 3, J: int = 2) -> dict:
    return {
        "joint_names": ("a", "b"),
        "parents": (-1, 0),
        "offsets": np.zeros((J, 3)),
        "positions": np.zeros((T, J, 3)),
        "rotations": np.tile([1.0, 0.0, 0.0, 0.0], (T, J, 1)),
        "fps": 30.0,
        "source": "gen.bvh",
    }


@pytest.mark.parametrize(
    ("field", "value", "message"),
    [
        ("positions", np.zeros((3, 2, 4)), "positions has shape"),
        ("positions", np.zeros((3, 2, 3), dtype=np.float32), "positions has shape"),
        ("positions", np.zeros((0, 2, 3)), "rotations has shape"),
        ("rotations", np.zeros((4, 2, 4)), "rotations has shape"),
        ("positions", [[[0.0] * 3] * 2] * 3, "positions has shape"),
        ("parents", (-1, 1), "parent index 1"),
        ("fps", 0.0, "fps must be positive"),
        ("offsets", np.full((2, 3), 1e5), "an offset is beyond"),
        ("positions", np.zeros((2, 3, 3)).transpose(1, 0, 2), "float64, C-contiguous"),
    ],
)
def test_of_checked_refuses_what_the_constructor_refuses(field, value, message):
    fields = _fields()
    fields[field] = value
    with pytest.raises(MotionError, match=message):
        Motion.of_checked(**fields)


def test_of_checked_keeps_its_arrays_read_only_and_empty_clips_out():
    fields = _fields()
    m = Motion.of_checked(**fields)
    assert m.positions is fields["positions"] and not m.positions.flags.writeable
    fields = {**_fields(T=0), "rotations": None}
    with pytest.raises(MotionError, match="empty clip"):
        Motion.of_checked(**fields)


def _c_float64(m: Motion) -> bool:
    arrays = (m.offsets, m.positions, m.rotations)
    return all(a.flags.c_contiguous and a.dtype == np.float64 for a in arrays)


def test_a_motion_holds_c_contiguous_float64_arrays_however_it_was_made():
    hop = load_motion(HOP)
    assert _c_float64(hop)  # the reader's (J, T)-major forward kinematics, stored (T, J)
    stream = open_bvh_stream(HOP)
    block = stream.motion(next(stream.blocks(100)), 0)
    assert _c_float64(block) and block.positions.tobytes() == hop.positions[:100].tobytes()
    p, r = hop.positions, hop.rotations
    kept = (hop.joint_names, hop.parents, hop.offsets)
    every_other = Motion(*kept, p[::2], r[::2], hop.fps / 2, "hop at 60 Hz")  # strided views
    turned = Motion(*kept, np.asfortranarray(p), np.asfortranarray(r), hop.fps, "hop")
    cut = hop.slice(50 / hop.fps, 110 / hop.fps)  # frames 50 to 110
    assert not np.asfortranarray(p).flags.c_contiguous and not p[::2].flags.c_contiguous
    for m, want in ((every_other, p[::2]), (turned, p), (cut, p[50:111])):
        assert _c_float64(m) and not m.positions.flags.writeable
        np.testing.assert_array_equal(m.positions, want)
    model = load_model("humanoid")
    q = np.tile(model.home_q(), (20, 1))
    q[:, 0] += np.linspace(0.0, 0.5, 20)  # the free base walks off along x
    robot = robot_motion(model, resample(model, q, 40.0, 30.0), fps=30.0)
    assert robot.n_frames == 15 and _c_float64(robot) and _c_float64(robot.slice(0.1, 0.3))
