"""Planted feet turned within their hips' yaws (treeik.retarget.headings, issue 23 item 3:
joints off their limits): on synthetic targets with answers known by construction, and on a
generated humanoid with random link names and hip yaws of ±YAW, whose hip yaws the hop clip's
planted feet (turned out, held while the actor turns on them) used to pin."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from treeik.model import load_model
from treeik.retarget import pipeline
from treeik.retarget.align import align
from treeik.retarget.headings import YAW_CLEAR_SHARE, LegYaw, leg_yaws, reachable_headings
from treeik.retarget.motion import load_motion
from treeik.retarget.samples import sample_clip
from treeik.retarget.targets import rest_q

YAW = 0.3  # [rad]: the generated humanoid's hip yaw range, each way (an H1's is 0.43)


def _humanoid(seed: int, yaw: str = f'range="{-YAW} {YAW}"') -> str:
    """A 1.3 m humanoid MJCF with random link names, its hips a yaw (``yaw``: the hinge's
    range attribute), then roll and pitch hinges, box feet on ankle pitch and roll hinges."""
    rng = np.random.default_rng(seed)
    used: set[str] = set()

    def name() -> str:
        while True:
            n = f"B{int(rng.integers(1_000_000)):06d}"
            if n not in used:
                used.add(n)
                return n

    def hinge(axis: str, rng_attr: str) -> str:
        return f'<joint name="{name()}" axis="{axis}" {rng_attr}/>'

    def leg(y: float) -> str:
        return f"""
      <body name="{name()}" pos="0 {y} -0.05">
        {hinge("0 0 1", yaw)}{hinge("1 0 0", 'range="-0.9 0.9"')}
        {hinge("0 1 0", 'range="-1.6 1.0"')}
        <geom type="capsule" fromto="0 0 -0.04 0 0 -0.30" size="0.05"/>
        <body name="{name()}" pos="0 0 -0.34">
          {hinge("0 1 0", 'range="0 2.4"')}
          <geom type="capsule" fromto="0 0 -0.04 0 0 -0.30" size="0.04"/>
          <body name="{name()}" pos="0 0 -0.34">
            {hinge("0 1 0", 'range="-0.8 0.6"')}
            <geom type="sphere" size="0.025" contype="0" conaffinity="0"/>
            <body name="{name()}" pos="0 0 0">
              {hinge("1 0 0", 'range="-0.25 0.25"')}
              <geom type="box" pos="0.04 0 -0.04" size="0.11 0.045 0.02"/>
            </body>
          </body>
        </body>
      </body>"""

    def arm(y: float) -> str:
        out, inward = (1.5, 0.3) if y > 0 else (0.3, 1.5)
        return f"""
        <body name="{name()}" pos="0 {y} 0.30">
          {hinge("0 1 0", 'range="-2.5 2.5"')}{hinge("1 0 0", f'range="{-inward} {out}"')}
          {hinge("0 0 1", 'range="-1.5 1.5"')}
          <geom type="capsule" fromto="0 0 -0.03 0 0 -0.24" size="0.035"/>
          <body name="{name()}" pos="0 0 -0.27">
            {hinge("0 1 0", 'range="-2.4 0"')}
            <geom type="capsule" fromto="0 0 -0.03 0 0 -0.22" size="0.03"/>
            <body name="{name()}" pos="0 0 -0.25"><geom type="sphere" size="0.035"/></body>
          </body>
        </body>"""

    return f"""<mujoco model="hip_yaws_{seed}">
  <compiler angle="radian"/>
  <worldbody>
    <body name="{name()}" pos="0 0 0.80">
      <freejoint name="{name()}"/>
      <geom type="box" size="0.08 0.15 0.06"/>
      {leg(0.11)}{leg(-0.11)}
      <body name="{name()}" pos="0 0 0.08">
        {hinge("0 0 1", 'range="-0.8 0.8"')}
        <geom type="box" pos="0 0 0.18" size="0.08 0.14 0.16"/>
        {arm(0.19)}{arm(-0.19)}
        <body name="{name()}" pos="0 0 0.42"><geom type="sphere" pos="0 0 0.08" size="0.08"/></body>
      </body>
    </body>
  </worldbody>
</mujoco>"""


def _legs(path: Path) -> tuple[LegYaw, ...]:
    robot = pipeline.load_robot(str(path))
    motion = load_motion(sample_clip("cmu_12_01_walk_1s.bvh"))
    m = pipeline.resolve_map(None, robot, motion.joint_names, motion.source)
    robot = pipeline._with_points(robot, m, floating=True)
    q = rest_q(robot, m)
    return leg_yaws(robot, m, align(motion, m, robot, q), q)


def test_each_leg_s_yaw_range_is_found_from_the_tree(tmp_path: Path) -> None:
    path = tmp_path / "robot.xml"
    path.write_text(_humanoid(5), encoding="utf-8")
    legs = _legs(path)
    assert len(legs) == 2
    for leg, rest in zip(legs, (-math.pi / 2, math.pi / 2), strict=True):  # left, then right
        assert (leg.low, leg.high) == pytest.approx((-YAW, YAW))
        assert leg.rest == pytest.approx(rest, abs=1e-6)  # the foot points ahead of the hips
        assert len(leg.foot) == 2  # ankle, toe
    # An unlimited hip yaw turns a foot anywhere: no leg to hold.
    path.write_text(_humanoid(5, yaw='limited="false"'), encoding="utf-8")
    assert _legs(path) == ()


def _stance(T: int = 200) -> tuple[np.ndarray, np.ndarray]:
    """Keypoints (ankle, toe, left hip, right hip): a left foot planted from frame 40 to 160,
    turned out 0.1 rad, while the hips turn from 0 to -0.8 rad about the ankle's vertical."""
    P = np.zeros((T, 4, 3))
    P[:, 0] = [0.0, 0.1, 0.05]
    P[:, 1] = P[:, 0] + 0.15 * np.array([math.cos(0.1), math.sin(0.1), 0.0])
    turn = -0.8 * np.clip((np.arange(T) - 60) / 80, 0.0, 1.0)
    P[:, 2, :2] = np.stack([-0.1 * np.sin(turn), 0.1 * np.cos(turn)], axis=-1)
    P[:, 3, :2] = -P[:, 2, :2]
    return P, turn


def _relative(P: np.ndarray) -> np.ndarray:
    foot, hips = P[:, 1] - P[:, 0], P[:, 2] - P[:, 3]
    return np.arctan2(foot[:, 1], foot[:, 0]) - np.arctan2(hips[:, 1], hips[:, 0]) + math.pi / 2


@pytest.mark.parametrize("down", ["both", "ankle", "toe"])
def test_a_planted_foot_pivots_only_as_far_as_the_hips_force_it(down: str) -> None:
    P, hips = _stance()
    T = P.shape[0]
    flags = np.zeros((T, 4), dtype=bool)
    if down in ("both", "ankle"):
        flags[40:160, 0] = True
    if down in ("both", "toe"):
        flags[40:160, 1] = True
    leg = LegYaw((0, 1), 2, 3, -YAW, YAW, -math.pi / 2)
    out = P.copy()
    reachable_headings((leg,), out, flags, blend=10)
    inner = YAW - YAW_CLEAR_SHARE * 2 * YAW
    rel = _relative(out)
    # Inside the range at every planted frame; exactly on its inner edge once forced there.
    assert np.all(np.abs(rel[40:160]) <= inner + 1e-9)
    forced = 0.1 - hips > inner  # frames whose source heading (0.1 - hips turn) leaves it
    assert forced[40:160].sum() > 40
    assert rel[40:160][forced[40:160]] == pytest.approx(inner)
    # Not turned before it is forced; eased back over 3 blends after the phase, monotonically.
    first = 40 + int(np.argmax(forced[40:160]))
    assert np.array_equal(out[:first], P[:first])
    back = (0.1 - hips) - rel  # how far the foot is still turned back
    assert np.all(np.diff(back[159:191]) <= 1e-12) and back[160] > 0.5 and back[189] > 0
    assert np.array_equal(out[190:], P[190:])
    # The ankle (the leg's end) never moves; the foot keeps its length; the hips are not the
    # feet's to move.
    assert np.array_equal(out[:, 0], P[:, 0])
    assert np.linalg.norm(out[:, 1] - out[:, 0], axis=-1) == pytest.approx(0.15)
    assert np.array_equal(out[:, 2:], P[:, 2:])


def test_a_short_swing_between_two_turned_contacts_keeps_the_turn() -> None:
    """Two planted phases 10 frames apart (shorter than two fades), both forced to the range's
    edge: the foot stays turned across the swing instead of unwinding and turning again."""
    P, _ = _stance()
    flags = np.zeros((P.shape[0], 4), dtype=bool)
    flags[40:150, :2] = flags[160:200, :2] = True
    leg = LegYaw((0, 1), 2, 3, -YAW, YAW, -math.pi / 2)
    out = P.copy()
    reachable_headings((leg,), out, flags, blend=10)
    inner = YAW - YAW_CLEAR_SHARE * 2 * YAW
    assert _relative(out)[140:200] == pytest.approx(np.full(60, inner))


def test_a_turned_out_foot_under_turning_hips_leaves_the_hip_yaws_stops(tmp_path: Path) -> None:
    """The hop clip (1,102 frames at 120 Hz, collision off): the generated humanoid's hip yaws
    pinned (within 0.3 % of range of the QP's bounds) in at most 35 % of the frames each
    (measured 29.3 and 23.9 %; before the planted feet were turned, 55.7 and 37.5 %)."""
    path = tmp_path / "robot.xml"
    path.write_text(_humanoid(7), encoding="utf-8")
    motion = load_motion(sample_clip("cmu_131_03_hop.bvh"))
    r = pipeline.retarget(motion, str(path), collision=None)
    mj = load_model(str(path)).mj
    yaws = [mj.joint(j).name for j in range(mj.njnt) if np.allclose(mj.jnt_range[j], (-YAW, YAW))]
    assert len(yaws) == 2
    each = r.metrics["pinned_share_each"]
    assert max(each[n] for n in yaws) <= 0.35, {n: each[n] for n in yaws}
    assert r.metrics["feasibility_share"] == 1.0 and r.metrics["limit_violations"] == 0


def test_a_streamed_clip_pivots_its_feet_as_the_unchunked_retarget(monkeypatch, tmp_path):
    """The hop clip on the bundled humanoid (hip yaws -0.70..0.80 rad), streamed in 2 s chunks:
    the plan pivots the planted feet as the whole clip's targets do (by up to 66 mm here), and
    the motion is the unchunked one's."""
    from treeik.retarget.bvh import read_bvh
    from treeik.retarget.stream import retarget_stream

    moved: list[float] = []

    def spy(legs, positions, flags, blend) -> None:
        before = positions.copy()
        reachable_headings(legs, positions, flags, blend)
        moved.append(float(np.abs(positions - before).max()))

    monkeypatch.setattr(pipeline, "reachable_headings", spy)
    clip = sample_clip("cmu_131_03_hop.bvh")
    robot = pipeline.load_robot("humanoid")
    whole = pipeline.retarget(read_bvh(clip), robot, sole_passes=0)  # a stream solves once
    assert moved and moved[0] > 0.02
    retarget_stream(clip, robot, tmp_path / "out", chunk_s=2.0)
    csv = np.loadtxt(tmp_path / "out" / "motion.csv", delimiter=",", skiprows=1)
    assert np.allclose(csv[:, 1:], whole.qpos, rtol=1e-8, atol=1e-12)  # 9 significant digits
