"""The sole passes' corrections (:mod:`treeik.retarget.feet`) on small real MuJoCo models whose
answers are known: a foot skimming the floor at lift-off, two feet in each other."""

from __future__ import annotations

from pathlib import Path

import mujoco
import numpy as np
import pytest

from test_retarget_quality_targets import _foot_model
from treeik.model import RobotModel, load_model
from treeik.retarget import feet
from treeik.retarget.feet import (
    BAND_HOLD_S,
    FAULT_REACH_S,
    FEET_GAP_M,
    FLOAT_TOL_M,
    HOLD_SPEED_MAX,
    LIFT_SMOOTH_S,
    SLIDE_GIVE_BACK,
    SLIDE_MAX_M,
    TOUCHDOWN_SPEED_MAX,
    FloorCache,
    feet_apart,
    near_faults,
    sole_slide,
)
from treeik.retarget.floor import floor_heights, lowest_points
from treeik.retarget.pipeline import load_robot
from treeik.retarget.quality import SKATING_SPEED
from treeik.trajectories import smoothstep


def test_a_sole_skimming_the_floor_at_touchdown_and_lift_off_is_held(tmp_path: Path) -> None:
    """Down from frame 10 to 39, sliding 0.2 m/s throughout, coming down and rising 4 mm a
    frame either side: the frames within the skating band (2 cm) up to BAND_HOLD_S before
    touchdown and after lift-off are held with the contact, the shift growing by the distance
    slid from the first of them (before: held from touchdown only and faded out from lift-off,
    the sole skating through the band at 0.2 m/s); a sole faster than TOUCHDOWN_SPEED_MAX (and
    HOLD_SPEED_MAX) is held inside the contact only."""
    model = _foot_model(tmp_path, visual_below=0.0)
    T, fps = 80, 120.0
    t = np.arange(T)
    q = np.tile(model.qpos0, (T, 1))
    q[:, 0] = 0.2 * t / fps
    h = 0.002 + 0.004 * (np.clip(10 - t, 0, None) + np.clip(t - 39, 0, None))  # the sole's
    q[:, 2] = 0.1 + 0.002 + h  # the toe ball's bottom at h
    contacts = np.zeros((T, 1), dtype=bool)
    contacts[10:40] = True
    out = sole_slide(model, q, fps, ["ankle"], np.array([True]), contacts)
    band = np.flatnonzero(h <= 0.02)  # frames 6 .. 43
    edge = round(BAND_HOLD_S * fps)  # 2
    first, last = max(int(band[0]), 10 - edge), min(int(band[-1]), 39 + edge)
    assert (first, last) == (8, 41)
    # held back by each frame's step, SLIDE_GIVE_BACK given back a frame, at most SLIDE_MAX_M
    give = SLIDE_GIVE_BACK / fps
    held = np.minimum((0.2 / fps - give) * np.arange(1, last - first + 2), SLIDE_MAX_M - give)
    assert out[first : last + 1, 0, 0] == pytest.approx(-held, abs=1e-9)
    assert np.abs(out[:first]).max() == 0.0  # above the band before: not moved
    assert abs(out[last + 1, 0, 0]) < abs(out[last, 0, 0])  # fading out above the band
    assert np.all(np.diff(out[last:, 0, 0]) >= -1e-12) and out[-1, 0, 0] == 0.0
    fast = 1.2 * max(TOUCHDOWN_SPEED_MAX, HOLD_SPEED_MAX)
    q[:, 0] = fast * t / fps  # skimming faster: held inside the contact only
    out = sole_slide(model, q, fps, ["ankle"], np.array([True]), contacts)
    assert np.abs(out[:10]).max() == 0.0
    assert out[40, 0, 0] == pytest.approx(out[39, 0, 0] * (1 - smoothstep(1 / 13)), abs=1e-12)


def _two_feet(tmp_path: Path) -> RobotModel:
    """A free pelvis with two box feet 8 cm wide on y slides, 4 cm apart at q = 0."""
    foot = """<body name="{n}_foot" pos="0 {y} -0.49">
      <joint name="{n}_y" type="slide" axis="0 1 0"/>
      <geom name="{n}_sole" type="box" size="0.1 0.04 0.01"/>
      <site name="{n}_ankle" pos="0 0 0.02"/>
      </body>"""
    xml = f"""<mujoco><worldbody><body name="pelvis" pos="0 0 0.5"><freejoint/>
      <geom type="sphere" size="0.05" contype="0" conaffinity="0"/>
      {foot.format(n="left", y=0.06)}{foot.format(n="right", y=-0.06)}
      </body></worldbody></mujoco>"""
    path = tmp_path / "feet.xml"
    path.write_text(xml)
    return load_model(path)


def test_feet_in_each_other_are_moved_apart_and_held_while_down(tmp_path: Path) -> None:
    """Two feet whose boxes overlap by 2 cm in frames 20-29 (4 cm short of FEET_GAP_M): each is
    moved half of that apart along y, the largest shift held through a contact (no planted foot
    moved while down) and faded to 0 in the air; apart, nothing moves."""
    model = _two_feet(tmp_path)
    T, fps = 60, 120.0
    q = np.tile(model.qpos0, (T, 1))
    ly, ry = model.joint("left_y").qpos_adr, model.joint("right_y").qpos_adr
    q[20:30, ly], q[20:30, ry] = -0.03, 0.03  # centres 6 cm apart, boxes 8 cm wide
    frames, is_contact = ["left_ankle", "right_ankle"], np.array([True, True])
    fh = floor_heights(model, q, fps, frames, is_contact)
    down = np.zeros((T, 2), dtype=bool)
    down[15:35, 0] = True  # the left foot stands through the overlap; the right is in the air
    out = feet_apart(model, q, fps, fh, down)
    lack = FEET_GAP_M - (-0.02)
    assert out[20:30, 0] == pytest.approx(np.tile([0.0, lack / 2], (10, 1)), abs=1e-6)
    assert out[25, 1] == pytest.approx([0.0, -lack / 2], abs=1e-6)
    assert np.ptp(out[15:35, 0], axis=0).max() < 1e-12  # held while down
    assert np.abs(out[:3]).max() == 0.0 and np.abs(out[-3:]).max() == 0.0
    step = np.linalg.norm(np.diff(out[:, 1], axis=0), axis=-1)
    assert step.max() < 0.4 * lack / 2  # the foot in the air is moved smoothly
    q[:, ly], q[:, ry] = 0.01, -0.01  # 4 cm apart: nothing to do
    fh = floor_heights(model, q, fps, frames, is_contact)
    assert np.abs(feet_apart(model, q, fps, fh, down)).max() == 0.0


def test_feet_held_at_the_limits_margin_are_moved_apart_by_their_targets_overlap(
    tmp_path: Path,
) -> None:
    """Two feet 1 cm apart (a collision limit's margin holding them there) whose targets are
    3 cm closer together each: the lack counts the targets' overlap, 1 + 6 cm, half each
    (before: the 1 cm the gap lacks only, 5 mm a foot a pass, and the two feet of a Booster T1
    stood 45 frames at the margin, wobbling at 10-26 rad/s); targets farther apart than the
    feet add nothing."""
    model = _two_feet(tmp_path)
    T, fps = 40, 120.0
    q = np.tile(model.qpos0, (T, 1))
    ly, ry = model.joint("left_y").qpos_adr, model.joint("right_y").qpos_adr
    q[:, ly], q[:, ry] = -0.015, 0.015  # centres 9 cm apart, boxes 8 cm wide: 1 cm gap
    frames, is_contact = ["left_ankle", "right_ankle"], np.array([True, True])
    fh = floor_heights(model, q, fps, frames, is_contact)
    down = np.ones((T, 2), dtype=bool)
    at = np.tile([[0.0, 0.045, 0.03], [0.0, -0.045, 0.03]], (T, 1, 1))  # the ankle sites
    targets = at + np.array([[0.0, -0.03, 0.0], [0.0, 0.03, 0.0]])
    out = feet_apart(model, q, fps, fh, down, (frames, targets))
    half = (FEET_GAP_M - 0.01 + 0.06) / 2
    assert out[:, 0] == pytest.approx(np.tile([0.0, half], (T, 1)), abs=1e-6)
    assert out[:, 1] == pytest.approx(np.tile([0.0, -half], (T, 1)), abs=1e-6)
    without = feet_apart(model, q, fps, fh, down)
    assert without[:, 0] == pytest.approx(np.tile([0.0, (FEET_GAP_M - 0.01) / 2], (T, 1)), abs=1e-6)
    apart = feet_apart(model, q, fps, fh, down, (frames, at - targets + at))  # 3 cm farther each
    assert apart == pytest.approx(without, abs=1e-12)


def test_a_hold_at_its_cap_is_given_back_and_holds_a_later_slide(tmp_path: Path) -> None:
    """A foot down from frame 10 to 149 whose sole slides 10 cm at 0.6 m/s after touchdown (the
    shift reaches SLIDE_MAX_M), stands still for 80 frames, then slides at 0.3 m/s: standing,
    the shift is given back at SLIDE_GIVE_BACK (a creep under the skating threshold), and the
    later slide is held back again (before: the shift stayed at the cap from the first slide on,
    and the sole's later slides were not held: a Unitree G1's toe turning 0.8 m/s on the hop
    clip)."""
    model = _foot_model(tmp_path, visual_below=0.0)
    T, fps = 170, 120.0
    v = np.zeros(T)  # [m/s] from the frame before to this one
    v[11:31], v[111:131] = 0.6, 0.3
    q = np.tile(model.qpos0, (T, 1))
    q[:, 0] = np.cumsum(v) / fps
    q[:, 2] = 0.1 + 0.002  # the toe ball's bottom on the floor
    contacts = np.zeros((T, 1), dtype=bool)
    contacts[10:150] = True
    x = sole_slide(model, q, fps, ["ankle"], np.array([True]), contacts)[:, 0, 0]
    give = SLIDE_GIVE_BACK / fps
    assert x[30] == pytest.approx(-(SLIDE_MAX_M - give), abs=1e-9)  # at the cap
    assert np.diff(x[30:111]) == pytest.approx(np.full(80, give), abs=1e-9)  # given back
    assert SLIDE_GIVE_BACK < 0.5 * SKATING_SPEED
    held = x[110] - (0.3 / fps - give) * np.arange(1, 5)  # held again, toward the cap
    assert x[111:115] == pytest.approx(held, abs=1e-9)
    assert np.abs(x).max() <= SLIDE_MAX_M


@pytest.mark.parametrize("off", [0.03, -0.03])
def test_feet_touching_with_a_foot_down_off_the_floor_are_moved_apart_by_that_too(
    tmp_path: Path, off: float
) -> None:
    """Two feet 1 cm apart, both down and standing 3 cm over the floor (or in it): one foot
    tilted by the other (a Booster T1's right foot on its left foot's raised toe, 2-3 cm up for
    44 frames of the hop clip) lacks that much apart as well, 1 + 3 cm, half each (before: the
    1 cm the gap lacks only). Feet in the air there, or within FLOAT_TOL_M, add nothing."""
    model = _two_feet(tmp_path)
    T, fps = 40, 120.0
    q = np.tile(model.qpos0, (T, 1))
    ly, ry = model.joint("left_y").qpos_adr, model.joint("right_y").qpos_adr
    q[:, ly], q[:, ry] = -0.015, 0.015  # a 1 cm gap
    q[:, 2] += off
    frames, is_contact = ["left_ankle", "right_ankle"], np.array([True, True])
    fh = floor_heights(model, q, fps, frames, is_contact)
    assert fh.foot_lowest[:, :, 2] == pytest.approx(np.full((T, 2), off), abs=1e-9)
    down = np.ones((T, 2), dtype=bool)
    out = feet_apart(model, q, fps, fh, down)
    half = (FEET_GAP_M - 0.01 + abs(off)) / 2
    assert out[:, 0] == pytest.approx(np.tile([0.0, half], (T, 1)), abs=1e-6)
    assert out[:, 1] == pytest.approx(np.tile([0.0, -half], (T, 1)), abs=1e-6)
    air = feet_apart(model, q, fps, fh, np.zeros((T, 2), dtype=bool))
    assert air[:, 0] == pytest.approx(np.tile([0.0, (FEET_GAP_M - 0.01) / 2], (T, 1)), abs=1e-6)
    q[:, 2] = model.qpos0[2] + FLOAT_TOL_M - 5e-4  # within the tolerance
    fh = floor_heights(model, q, fps, frames, is_contact)
    near = feet_apart(model, q, fps, fh, down)
    assert near[:, 0] == pytest.approx(np.tile([0.0, (FEET_GAP_M - 0.01) / 2], (T, 1)), abs=1e-6)


LOWEST = lowest_points  # the real one, counted below


def test_near_faults_weighs_the_frames_within_the_reach_of_a_fault() -> None:
    """1 within FAULT_REACH_S of a fault frame, falling linearly to 0 over LIFT_SMOOTH_S beyond
    it (120 Hz: 6 frames, then 6), 0 without a fault."""
    faults = np.zeros(80, dtype=bool)
    faults[[30, 31, 70]] = True
    w = near_faults(faults, 120.0)
    reach, fade = round(FAULT_REACH_S * 120), round(LIFT_SMOOTH_S * 120)
    assert (reach, fade) == (6, 6)
    assert np.all(w[30 - reach : 31 + reach + 1] == 1.0)
    assert np.all(w[70 - reach : 70 + reach + 1] == 1.0)
    assert w[30 - reach - 3] == pytest.approx(0.5) and w[31 + reach + 3] == pytest.approx(0.5)
    assert np.all(w[: 30 - reach - fade + 1] == 0.0) and w[31 + reach + fade] == 0.0
    assert np.all(np.diff(w[: 30 - reach + 1]) >= 0.0)
    assert not near_faults(np.zeros(80, dtype=bool), 120.0).any()


def test_the_floor_cache_reads_the_same_heights_as_afresh(monkeypatch) -> None:
    """The passes' FloorCache, after some frames' configuration changed, returns exactly the
    heights floor_heights reads from the whole clip, reading the lowest points of those frames
    only (bundled humanoid, 40 random frames; then frames 10-19 moved; then nothing moved)."""
    rows: list[int] = []

    def counted(mj, geoms, xpos, xmat, groups=None):
        rows.append(xpos.shape[0])
        return LOWEST(mj, geoms, xpos, xmat, groups)

    monkeypatch.setattr(feet, "lowest_points", counted)
    robot = load_robot("humanoid")
    rng = np.random.default_rng(3)
    T, fps = 40, 120.0
    q = np.tile(robot.home_q(), (T, 1))
    for t in range(T):
        mujoco.mj_integratePos(robot.mj, q[t], rng.normal(0.0, 0.3, robot.nv), 1.0)
    frames, is_contact = ["left_foot", "right_foot", "head"], np.array([True, True, False])
    cache = FloorCache(robot, frames, is_contact)
    moved = q.copy()
    for t in range(10, 20):
        mujoco.mj_integratePos(robot.mj, moved[t], rng.normal(0.0, 0.3, robot.nv), 1.0)
    for qpos in (q, moved, moved):
        got, want = cache(qpos, fps), floor_heights(robot, qpos, fps, frames, is_contact)
        for name in ("lowest", "foot_lowest", "foot_speed", "foot_step"):
            assert np.array_equal(getattr(got, name), getattr(want, name)), name
    assert rows == [40, 10]  # the whole clip, then the frames moved; none when nothing moved
    assert not np.array_equal(cache(q, fps).lowest, cache(moved, fps).lowest)
