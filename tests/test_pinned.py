"""The pinned figures (treeik.retarget.quality): a hinge on the solver's narrowed bound counts as
pinned though feasibility, measured against the model's own range, still holds."""

from __future__ import annotations

import math
import random
import string

import mujoco
import numpy as np
import pytest

from test_automap import generate
from treeik.model import RobotModel, load_model
from treeik.retarget.pinned import PIN_BAND, pinned_figures
from treeik.retarget.quality import LIMIT_BAND, clip_kinematics, compute_quality

FPS = 100.0
MARGIN = 0.012  # the retarget's margin, as pipeline.LIMIT_MARGIN_SHARE


def _chain(seed: int) -> tuple[RobotModel, list[str]]:
    """A floating chain of three hinges with random names and ranges (one unlimited)."""
    rng = random.Random(seed)
    names = ["".join(rng.choices(string.ascii_lowercase, k=7)) for _ in range(3)]
    ranges = [(-rng.uniform(0.2, 1.5), rng.uniform(0.2, 1.5)) for _ in range(2)]
    xml = f"""<mujoco><worldbody><body name="b0" pos="0 0 1"><freejoint/>
      <geom type="capsule" fromto="0 0 0 0 0 -0.3" size="0.04"/>
      <body name="b1" pos="0 0 -0.3">
        <joint name="{names[0]}" axis="0 1 0" range="{ranges[0][0]} {ranges[0][1]}"/>
        <geom type="capsule" fromto="0 0 0 0 0 -0.3" size="0.03"/>
        <body name="b2" pos="0 0 -0.3">
          <joint name="{names[1]}" axis="1 0 0" range="{ranges[1][0]} {ranges[1][1]}"/>
          <geom type="box" size="0.08 0.04 0.02"/>
          <body name="b3" pos="0.1 0 0"><joint name="{names[2]}" axis="0 0 1" limited="false"/>
            <geom type="sphere" size="0.02"/></body></body></body></body>
    </worldbody></mujoco>"""
    return RobotModel(mujoco.MjModel.from_xml_string(xml), name=f"chain{seed}"), names


def _quality(robot: RobotModel, qpos: np.ndarray, margin: float) -> dict:
    T = qpos.shape[0]
    return compute_quality(robot, qpos, FPS, frames=[], names=[], is_contact=np.zeros(0, bool),
                           contacts=np.zeros((T, 0), bool), points=np.zeros((T, 0, 3)),
                           source=np.zeros((T, 0, 3)), limit_margin=margin)  # fmt: skip


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_a_hinge_on_the_narrowed_bound_is_pinned_while_feasible(seed: int) -> None:
    robot, names = _chain(seed)
    mj = robot.mj
    T = 100
    q = np.tile(robot.qpos0, (T, 1))
    ranges = {}
    for n in names[:2]:  # both limited hinges mid-range
        j = mj.joint(n)
        lo, hi = mj.jnt_range[j.id]
        ranges[n] = (j.qposadr[0], lo, hi)
        q[:, j.qposadr[0]] = 0.5 * (lo + hi)
    a, lo, hi = ranges[names[0]]
    span = hi - lo
    q[10:30, a] = lo + MARGIN * span  # on the solver's lower bound: pinned
    q[30:35, a] = lo + (MARGIN + 0.9 * PIN_BAND) * span  # inside the band above it: pinned
    q[35:45, a] = lo + (MARGIN + 2.0 * PIN_BAND) * span  # clear of the band: not
    b, lo2, hi2 = ranges[names[1]]
    q[40:52, b] = hi2 - MARGIN * (hi2 - lo2)  # the other hinge on its upper bound
    q[:, mj.joint(names[2]).qposadr[0]] = 1e3  # an unlimited hinge is never pinned
    m = _quality(robot, q, MARGIN)
    # Feasibility (within 98 % of the model's range) holds throughout: the margin is outside it.
    assert MARGIN > LIMIT_BAND and m["feasibility_share"] == 1.0
    assert m["pinned_share_each"] == {names[0]: pytest.approx(25 / T),
                                      names[1]: pytest.approx(12 / T)}  # fmt: skip
    assert m["pinned_frames"] == 25 + 12  # frames 10..34 and 40..51
    assert m["pinned_share"] == pytest.approx(37 / T)
    # No limb keypoints to ask the source with and a rest pose mid-range: forced where pinned.
    assert m["forced_share_each"] == m["pinned_share_each"]
    assert m["forced_frames"] == m["pinned_frames"]
    # Against the model's own range (no margin) none of these frames is pinned.
    m0 = _quality(robot, q, 0.0)
    assert m0["pinned_frames"] == 0 and m0["feasibility_share"] == 1.0
    # A hinge on the model's stop is pinned with or without the margin, and infeasible.
    q[60:63, a] = lo
    assert _quality(robot, q, 0.0)["pinned_frames"] == 3
    assert _quality(robot, q, MARGIN)["pinned_frames"] == 37 + 3


def test_the_retarget_reports_the_joints_its_margin_holds(tmp_path) -> None:
    """The hop clip on the bundled humanoid (no collision, no sole passes: the fast path): the
    metrics' pinned figures are those of its qpos against the ranges the QP kept (the model's
    less pipeline.LIMIT_MARGIN_SHARE at each end, plus PIN_BAND), and some joints are pinned
    (a planted ankle's pitch in the crouch) while feasibility still reads 100 %."""
    from treeik.retarget import pipeline
    from treeik.retarget.motion import load_motion
    from treeik.retarget.samples import sample_clip

    motion = load_motion(sample_clip("cmu_131_03_hop.bvh"))
    r = pipeline.retarget(motion, "humanoid", collision=None, sole_passes=0)
    mj, share = r.model.mj, pipeline.LIMIT_MARGIN_SHARE + PIN_BAND
    limited = [j for j in range(mj.njnt) if mj.jnt_type[j] == mujoco.mjtJoint.mjJNT_HINGE
               and mj.jnt_limited[j]]  # fmt: skip
    lo, hi = mj.jnt_range[limited, 0], mj.jnt_range[limited, 1]
    q = r.qpos[:, mj.jnt_qposadr[limited]]
    on = (q <= lo + share * (hi - lo)) | (q >= hi - share * (hi - lo))
    m = r.metrics
    assert m["pinned_frames"] == int(on.any(axis=1).sum()) > 0
    assert m["pinned_share"] == pytest.approx(on.any(axis=1).mean())
    each = m["pinned_share_each"]
    assert [each[mj.joint(j).name] for j in limited] == pytest.approx(list(on.mean(axis=0)))
    assert m["feasibility_share"] == 1.0


def _leg(seed: int) -> tuple[RobotModel, list[str]]:
    """A floating leg with random names: hip pitch, a knee whose range ends at 0 (its rest:
    straight), an ankle pitch, a toe whose range ends at its rest (as the generated humanoids'
    fingers); a site at the hip, knee and ankle."""
    rng = random.Random(seed)
    n = ["".join(rng.choices(string.ascii_lowercase, k=7)) for _ in range(7)]
    thigh, shin = rng.uniform(0.3, 0.45), rng.uniform(0.3, 0.45)
    xml = f"""<mujoco><compiler angle="radian"/>
      <worldbody><body name="{n[0]}" pos="0 0 1.2"><freejoint/>
      <geom type="box" size="0.1 0.15 0.05"/><site name="hip"/>
      <body name="{n[1]}"><joint name="{n[2]}" axis="0 1 0" range="-1.5 1.5"/>
        <geom type="capsule" fromto="0 0 0 0 0 -{thigh}" size="0.04"/>
        <body name="{n[3]}" pos="0 0 -{thigh}"><joint name="{n[4]}" axis="0 1 0" range="0 2.3"/>
          <geom type="capsule" fromto="0 0 0 0 0 -{shin}" size="0.03"/><site name="knee"/>
          <body name="foot" pos="0 0 -{shin}"><joint name="{n[5]}" axis="0 1 0" range="-0.5 0.5"/>
            <geom type="box" pos="0.05 0 -0.03" size="0.1 0.04 0.02"/><site name="ankle"/>
            <body pos="0.15 0 -0.03"><joint name="{n[6]}" axis="0 1 0" range="0 1"/>
              <geom type="box" pos="0.02 0 0" size="0.02 0.04 0.02"/></body>
          </body></body></body></body></worldbody></mujoco>"""
    robot = RobotModel(mujoco.MjModel.from_xml_string(xml), name=f"leg{seed}")
    return robot, [n[2], n[4], n[5], n[6]]


@pytest.mark.parametrize("seed", [4, 5, 6])
def test_a_knee_on_its_stop_is_forced_only_where_the_source_bends_it(seed: int) -> None:
    """The knee on its narrowed lower bound (straight) every frame: pinned throughout, forced
    only where the source's knee is bent 30° (turning it 10° off the stop brings the shin
    nearer the source's); at rest at its stop where the source's is straight (2°) or bent
    past the stop (-30°). The ankle and the toe move no limb: the ankle (rest mid-range) forced
    wherever pinned, the toe at rest on the stop its rest pose is on, forced on the other."""
    robot, (hip, knee, ankle, toe) = _leg(seed)
    mj = robot.mj
    T = 100
    q = np.tile(robot.qpos0, (T, 1))
    lo, hi = mj.jnt_range[mj.joint(knee).id]
    q[:, mj.joint(knee).qposadr[0]] = lo + MARGIN * (hi - lo)
    alo, ahi = mj.jnt_range[mj.joint(ankle).id]
    q[:20, mj.joint(ankle).qposadr[0]] = ahi - MARGIN * (ahi - alo)
    q[:, mj.joint(toe).qposadr[0]] = MARGIN  # on its narrowed lower bound (range 0..1)
    q[90:, mj.joint(toe).qposadr[0]] = 1.0 - MARGIN  # on its upper one
    data = mujoco.MjData(mj)
    points = np.empty((T, 3, 3))
    for t in range(T):
        data.qpos[:] = q[t]
        mujoco.mj_kinematics(mj, data)
        points[t] = data.site_xpos
    # The source: the robot's hip and knee, its ankle where the source's knee puts it (a
    # positive bend takes the shin back, -x, as the robot's knee hinge about +y does).
    bend = np.radians(np.r_[np.full(40, 2.0), np.full(30, 30.0), np.full(30, -30.0)])
    shin = np.linalg.norm(points[0, 2] - points[0, 1])
    source = points.copy()
    source[:, 2] = points[:, 1] + shin * np.stack(
        [-np.sin(bend), np.zeros(T), -np.cos(bend)], axis=-1
    )
    m = compute_quality(robot, q, FPS, frames=["hip", "knee", "ankle"],
                        names=["LeftUpLeg", "LeftLeg", "LeftFoot"], is_contact=np.zeros(3, bool),
                        contacts=np.zeros((T, 3), bool), points=points, source=source,
                        limit_margin=MARGIN)  # fmt: skip
    assert m["pinned_share_each"] == {hip: 0.0, knee: 1.0, ankle: pytest.approx(0.2), toe: 1.0}
    forced = {
        hip: 0.0,
        knee: pytest.approx(0.3),
        ankle: pytest.approx(0.2),
        toe: pytest.approx(0.1),
    }
    assert m["forced_share_each"] == forced
    assert m["pinned_frames"] == T and m["feasibility_share"] == 1.0
    # Frames 0..19 (the ankle), 40..69 (the knee), 90..99 (the toe off its rest's stop).
    assert m["forced_frames"] == 20 + 30 + 10
    assert m["forced_share"] == pytest.approx(0.6)


#: Forced share (at least, at most) per seed. Measured on the hop clip (2026-12-24, branch
#: forced): 52.4 %, 7.8 %, 2.4 % (pinned 100 % each: the fingers); 52.4, 24.1, 18.3 % before
#: ankles were judged by the angle they bend (their pitch on the stop the actor's ankle is
#: past). What is left is mostly an ankle roll (seed 6's ankle has only a roll: 49.4 %).
FORCED = {6: (0.45, 0.6), 8: (0.04, 0.12), 13: (0.01, 0.05)}


@pytest.mark.parametrize("seed", sorted(FORCED))
def test_fingers_resting_on_their_stops_are_pinned_not_forced(seed: int, tmp_path) -> None:
    """Generated humanoids with jointed fingers (range 0..1.5 rad, rest 0: on a stop), the hop
    clip, the automatic map: the fingers are on the QP's stop every frame (pinned 100 %), where
    the posture holds them at their rest; forced counts none of their frames, and every
    hinge's forced frames are some of its pinned ones."""
    from treeik.retarget.automap import automatic_map
    from treeik.retarget.motion import load_motion
    from treeik.retarget.pipeline import retarget
    from treeik.retarget.samples import sample_clip

    gen = generate(seed, free=True)
    assert "fingers" in gen.features
    path = tmp_path / f"gen{seed}.xml"
    path.write_text(gen.xml)
    model = load_model(path)
    m = retarget(load_motion(sample_clip("cmu_131_03_hop.bvh")), model,
                 automatic_map(model, "cmu")).metrics  # fmt: skip
    mj = model.mj
    fingers = [mj.joint(j).name for j in range(mj.njnt)
               if np.allclose(mj.jnt_range[j], (0.0, 1.5))]  # fmt: skip
    assert len(fingers) >= 4
    pinned, forced = m["pinned_share_each"], m["forced_share_each"]
    assert all(pinned[f] == 1.0 and forced[f] == 0.0 for f in fingers)
    assert m["pinned_share"] == 1.0
    low, high = FORCED[seed]
    assert low < m["forced_share"] <= high
    assert m["forced_frames"] == round(m["forced_share"] * m["frames"])
    assert all(forced[j] <= pinned[j] for j in pinned)
    assert m["limit_violations"] == 0


@pytest.mark.parametrize("seed", [7, 8])
def test_the_metrics_kinematics_pass_serves_the_pinned_figures(seed: int, monkeypatch) -> None:
    """The metrics' one kinematics pass (clip_kinematics) carries each joint's world anchor and
    axis; the pinned figures read them (no kinematics of their own) and come out equal to
    those computed from scratch: the knee on its stop, the source's knee bent or straight."""
    robot, (_, knee, _, _) = _leg(seed)
    mj = robot.mj
    rng = np.random.default_rng(seed)
    T = 60
    q = np.tile(robot.qpos0, (T, 1))
    lo, hi = mj.jnt_range[mj.joint(knee).id]
    q[:, mj.joint(knee).qposadr[0]] = lo + MARGIN * (hi - lo)
    q[:, 3:7] = [np.cos(0.2), 0.0, np.sin(0.2), 0.0]  # the pelvis leaned: axes off the world's
    q[:, mj.joint(knee).qposadr[0] - 1] = rng.uniform(-1.0, 1.0, T)  # the hip swings
    kin = clip_kinematics(robot, q)
    points = kin.site_xpos.copy()
    bend = np.radians(np.where(np.arange(T) % 2, 30.0, 2.0))
    source = points.copy()
    shin = points[:, 2] - points[:, 1]
    source[:, 2] = (
        points[:, 1]
        + shin * np.cos(bend)[:, None]
        + np.cross(kin.joint_xaxis[:, mj.joint(knee).id], shin) * np.sin(bend)[:, None]
    )
    args = (robot, q, MARGIN, ["hip", "knee", "ankle"], [(0, 1), (1, 2)], points, source)
    fresh = pinned_figures(*args)
    assert 0 < fresh["forced_frames"] < T  # the figures depend on the anchors and axes
    assert kin.joint_xanchor.shape == kin.joint_xaxis.shape == (T, mj.njnt, 3)

    def no_kinematics(*_: object) -> None:
        raise AssertionError("the pinned figures ran kinematics of their own")

    monkeypatch.setattr(mujoco, "mj_kinematics", no_kinematics)
    assert pinned_figures(*args, joints=(kin.joint_xanchor, kin.joint_xaxis)) == fresh


def _ankle(seed: int) -> tuple[RobotModel, list[str]]:
    """A floating leg with random names and lengths: hip pitch, knee, an ankle pitch (its
    lower bound toe-up: dorsiflexed) and below it an ankle roll; sites at the hip, knee, ankle
    (on the ankle pitch's body) and the ball of the foot (on the roll's)."""
    rng = random.Random(seed)
    n = ["".join(rng.choices(string.ascii_lowercase, k=7)) for _ in range(8)]
    thigh, shin = rng.uniform(0.3, 0.45), rng.uniform(0.3, 0.45)
    toe, drop = rng.uniform(0.1, 0.16), rng.uniform(0.02, 0.06)
    xml = f"""<mujoco><compiler angle="radian"/>
      <worldbody><body name="{n[0]}" pos="0 0 1.2"><freejoint/>
      <geom type="box" size="0.1 0.15 0.05"/><site name="hip"/>
      <body name="{n[1]}"><joint name="{n[2]}" axis="0 1 0" range="-1.5 1.5"/>
        <geom type="capsule" fromto="0 0 0 0 0 -{thigh}" size="0.04"/>
        <body name="{n[3]}" pos="0 0 -{thigh}"><joint name="{n[4]}" axis="0 1 0" range="0 2.3"/>
          <geom type="capsule" fromto="0 0 0 0 0 -{shin}" size="0.03"/><site name="knee"/>
          <body name="{n[5]}" pos="0 0 -{shin}"><joint name="{n[6]}" axis="0 1 0" range="-0.6 0.8"/>
            <geom type="sphere" size="0.03"/><site name="ankle"/>
            <body><joint name="{n[7]}" axis="1 0 0" range="-0.3 0.3"/>
              <geom type="box" pos="0.04 0 -{drop}" size="0.1 0.04 0.01"/>
              <site name="toe" pos="{toe} 0 -{drop}"/></body>
          </body></body></body></body></worldbody></mujoco>"""
    robot = RobotModel(mujoco.MjModel.from_xml_string(xml), name=f"ankle{seed}")
    return robot, [n[2], n[4], n[6], n[7]]


@pytest.mark.parametrize("seed", [9, 10, 11])
def test_an_ankle_held_at_its_stop_under_the_sources_ankle_bent_past_it_is_not_forced(
    seed: int,
) -> None:
    """The ankle pitch on its narrowed dorsiflexion bound every frame, the knee bent 0.5 rad:
    the source's foot (its toe point) turned about the robot's ankle 15° further up than the
    robot's (the actor's ankle bent past the stop), 2° and 3° either side of it (at the
    stop), or 15° down (within the range): forced only there, where turning the ankle off its
    stop brings the shin-to-toe angle nearer the source's. The roll below it bends no joint a
    keypoint shows: forced wherever it is on its stop (its rest mid-range). Before, an ankle
    moved no limb and was forced wherever pinned (the pitch 100 %)."""
    robot, (hip, knee, pitch, roll) = _ankle(seed)
    mj = robot.mj
    T = 100
    q = np.tile(robot.qpos0, (T, 1))
    q[:, mj.joint(knee).qposadr[0]] = 0.5
    lo, hi = mj.jnt_range[mj.joint(pitch).id]
    q[:, mj.joint(pitch).qposadr[0]] = lo + MARGIN * (hi - lo)
    rlo, rhi = mj.jnt_range[mj.joint(roll).id]
    q[90:, mj.joint(roll).qposadr[0]] = rhi - MARGIN * (rhi - rlo)
    data = mujoco.MjData(mj)
    points = np.empty((T, 4, 3))
    axis = np.empty((T, 3))
    for t in range(T):
        data.qpos[:] = q[t]
        mujoco.mj_kinematics(mj, data)
        points[t] = data.site_xpos
        axis[t] = data.xaxis[mj.joint(pitch).id]
    # +y turns the toe down (plantarflexion): -15° is further up than the stop lets the robot.
    delta = np.radians(np.r_[np.full(30, -15.0), np.full(30, 15.0), np.full(20, -2.0),
                             np.full(20, 3.0)])  # fmt: skip
    source = points.copy()
    for t in range(T):
        v, k = points[t, 3] - points[t, 2], axis[t]
        c, s = math.cos(delta[t]), math.sin(delta[t])
        source[t, 3] = points[t, 2] + v * c + np.cross(k, v) * s + k * (k @ v) * (1 - c)
    m = compute_quality(robot, q, FPS, frames=["hip", "knee", "ankle", "toe"],
                        names=["LeftUpLeg", "LeftLeg", "LeftFoot", "LeftToeBase"],
                        is_contact=np.zeros(4, bool), contacts=np.zeros((T, 4), bool),
                        points=points, source=source, limit_margin=MARGIN)  # fmt: skip
    assert m["pinned_share_each"] == {hip: 0.0, knee: 0.0, pitch: 1.0, roll: pytest.approx(0.1)}
    assert m["forced_share_each"] == {hip: 0.0, knee: 0.0, pitch: pytest.approx(0.3),
                                      roll: pytest.approx(0.1)}  # fmt: skip
    # Frames 30..59 (the source's ankle within the range) and 90..99 (the roll).
    assert m["forced_frames"] == 30 + 10
    assert m["feasibility_share"] == 1.0
