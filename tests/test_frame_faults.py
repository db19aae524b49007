"""The per-frame fault flags the figures count (:func:`treeik.retarget.quality.frame_faults`):
on hand-made clips each fault is flagged at the frames it was put in and nowhere else, the
figures are shares of those flags, and the chatter repair's judge counts the same flags on a
window."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from treeik.model import RobotModel, load_model
from treeik.retarget.chatter_repair import _Judge
from treeik.retarget.floor import floor_heights
from treeik.retarget.quality import compute_quality, frame_faults, limit_band_flags

FPS = 100.0
T = 40
FEET = ["lfoot", "rfoot"]
SOLE = 0.01  # [m]: half the foot box's height


def _feet(tmp_path: Path) -> RobotModel:
    """A free pelvis over two feet, each on its own x and z slides (moved one foot at a time),
    and a limited hinge (the waist) that moves nothing near the floor."""
    feet = ""
    for side, y in (("l", 0.1), ("r", -0.1)):
        feet += f"""
      <body name="{side}leg" pos="0 {y} -0.5">
        <joint name="{side}x" type="slide" axis="1 0 0" range="-1 1"/>
        <joint name="{side}z" type="slide" axis="0 0 1" range="-1 1"/>
        <body name="{side}foot">
          <geom type="box" size="0.08 0.04 {SOLE}"/>
        </body>
      </body>"""
    xml = f"""<mujoco><compiler angle="radian"/><worldbody>
    <body name="pelvis" pos="0 0 {0.5 + SOLE}"><freejoint/>
      <geom type="box" size="0.05 0.15 0.03"/>
      <body name="chest" pos="0 0 0.1">
        <joint name="waist" axis="0 1 0" range="-1 1"/>
        <geom type="sphere" size="0.05" pos="0 0 0.1"/>
      </body>{feet}
    </body></worldbody></mujoco>"""
    path = tmp_path / "feet.xml"
    path.write_text(xml)
    return load_model(path)


def _adr(robot: RobotModel, joint: str) -> int:
    return int(robot.mj.jnt_qposadr[robot.mj.joint(joint).id])


def _clip(robot: RobotModel) -> tuple[np.ndarray, np.ndarray]:
    """``(qpos, contacts)``: both soles flat on the floor, both feet down, except: the left foot
    2 cm into the floor at frames 3-5; the right foot 1.5 cm up at 10-12 (down: floating), 5 cm
    up at 30-33 and also up in the source (not floating); the left foot sliding 3 mm a frame
    (0.3 m/s) at frames 20-22, and the right one at 31-32 while 5 cm up (not skating); the
    waist at 99.5 % of its range at 25-26 (at 98.5 % at 27: inside the 98 %)."""
    q = np.tile(robot.qpos0, (T, 1))
    contacts = np.ones((T, 2), dtype=bool)
    q[3:6, _adr(robot, "lz")] = -0.02
    q[10:13, _adr(robot, "rz")] = 0.015
    q[30:34, _adr(robot, "rz")] = 0.05
    contacts[30:34, 1] = False
    q[20:, _adr(robot, "lx")] = 0.003 * np.minimum(np.arange(1, T - 19), 3)
    q[31:, _adr(robot, "rx")] = 0.003 * np.minimum(np.arange(1, T - 30), 2)
    q[25:27, _adr(robot, "waist")] = 0.99
    q[27, _adr(robot, "waist")] = -0.97
    return q, contacts


def _faults(robot: RobotModel, q: np.ndarray, contacts: np.ndarray):
    fh = floor_heights(robot, q, FPS, FEET, np.array([True, True]))
    return fh, frame_faults(robot, q, fh, contacts)


def test_each_fault_is_flagged_where_it_was_put_and_nowhere_else(tmp_path: Path) -> None:
    robot = _feet(tmp_path)
    q, contacts = _clip(robot)
    fh, f = _faults(robot, q, contacts)
    assert fh.feet == FEET
    assert np.flatnonzero(f.penetrating).tolist() == [3, 4, 5]
    assert np.flatnonzero(f.floating[:, 1]).tolist() == [10, 11, 12]
    assert not f.floating[:, 0].any()
    down = np.ones((T, 2), dtype=bool)
    down[30:34, 1] = False
    np.testing.assert_array_equal(f.down, down)
    # near: all but the right foot's 5 cm lift (1.5 cm is within the 2 cm band)
    assert np.flatnonzero(~f.near[:, 1]).tolist() == [30, 31, 32, 33] and f.near[:, 0].all()
    assert np.flatnonzero(f.skating[:, 0]).tolist() == [20, 21, 22]
    assert not f.skating[:, 1].any()  # its slide is 5 cm up
    assert f.limit_band.shape == (T, 1)  # the waist: the one limited hinge
    assert np.flatnonzero(f.limit_band[:, 0]).tolist() == [25, 26]
    np.testing.assert_array_equal(f.limit_band, limit_band_flags(robot, q))


def test_the_figures_are_the_shares_of_the_flags(tmp_path: Path) -> None:
    robot = _feet(tmp_path)
    q, contacts = _clip(robot)
    K = len(FEET)
    m = compute_quality(robot, q, FPS, frames=FEET, names=["LeftFoot", "RightFoot"],
                        is_contact=np.array([True, True]), contacts=contacts,
                        points=np.zeros((T, K, 3)), source=np.zeros((T, K, 3)))  # fmt: skip
    assert m["nonpenetration_share"] == pytest.approx(1 - 3 / T)
    assert m["foot_down_frames"] == T
    assert m["nonfloating_share"] == pytest.approx(1 - 3 / T)
    assert m["foot_near_floor_frames"] == 2 * T - 4
    assert m["nonskating_share"] == pytest.approx(1 - 3 / (2 * T - 4))
    assert m["feasibility_share"] == pytest.approx(1 - 2 / T)
    assert m["limit_near_share_each"] == {"waist": pytest.approx(2 / T)}


@pytest.mark.parametrize(("a", "b"), [(2, 7), (9, 14), (19, 24), (24, 28), (1, T - 1), (14, 19)])
def test_the_chatter_repair_counts_the_same_flags_on_its_window(tmp_path: Path, a, b) -> None:
    """The repair's judge on frames ``a - 1 .. b`` (the first only the start of the speeds)
    counts the whole clip's flags of frames ``a .. b``."""
    robot = _feet(tmp_path)
    q, contacts = _clip(robot)
    _, f = _faults(robot, q, contacts)
    judge = _Judge(robot, FPS, FEET, np.array([True, True]), contacts, np.full(robot.nv, 1e3))
    got = judge(q[a - 1 : b + 1], a - 1)
    w = slice(a, b + 1)
    want = [f.penetrating[w].sum(), f.floating[w].sum(), f.skating[w].sum(),
            f.limit_band[w].any(axis=1).sum(), 0, 0]  # fmt: skip
    assert got.tolist() == want
    assert sum(want) or (a, b) == (14, 19)  # each window but the last holds some fault
