"""The distance retargeting's collision limit keeps between two geoms is at the robot's size
(:func:`~treeik.retarget.self_collision.minimum_distance`): 1 cm on a robot of human size, a
share of it on a smaller one, so a toddler-sized robot's arm passes its torso as closely as the
source's does (a ToddlerBot's upper arms 5.3 / 10.1 degrees off the source's on the hop clip
with 1 cm, 3.2 / 6.4 with its 2.9 mm)."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from treeik.model import RobotModel
from treeik.retarget.mapping import Keypoint, RetargetMap
from treeik.retarget.self_collision import (
    COLLISION_MINIMUM_M,
    HUMAN_LEG_M,
    collision_settings,
    leg_length,
    minimum_distance,
)
from treeik.solvers import make_solver, make_target
from treeik.solvers.collision import CollisionSettings, pair_distances

#: Of a robot of size 1 [m]: the torso's half width, the shoulder's distance from the middle,
#: the upper arm and the hand ball's radius, the thigh and the shin (legs 0.8 m: human size).
TORSO_Y, SHOULDER_Y, ARM, HAND, THIGH, SHIN = 0.05, 0.11, 0.1, 0.015, 0.4, 0.4
#: [m] (at any size): the gap between hand and torso the arm's target asks for.
ASKED_GAP = 0.004


def _robot(seed: int, size: float) -> tuple[RobotModel, RetargetMap, dict[str, str]]:
    """A humanoid's torso, legs and left arm ``size`` times the numbers above, under random
    names: a pelvis fixed to the world with two legs (hip, knee, ankle hinges, a site at each),
    a torso on a waist hinge, and an arm (shoulder pitch, then roll) whose hand ball hangs
    ``(SHOULDER_Y - TORSO_Y - HAND) * size`` beside the torso's box at rest. Returns the
    robot, its map (the ankles the feet) and role → name."""
    rng = np.random.default_rng(seed)
    pool = iter("".join(rng.choice(list("bcdfghjkmnpqrstvwxz"), 8)) for _ in range(40))
    n = {r: next(pool) for r in ("torso", "hand", "tip", "shoulder", "roll")}
    s = size
    legs = ""
    sites = []
    for sign in (1.0, -1.0):
        names = [next(pool) for _ in range(6)]
        sites.append(names[3:])
        legs += f"""
      <body name="{names[0]}" pos="0 {sign * 0.04 * s} 0">
        <joint axis="0 1 0" range="-1 1"/><site name="{names[3]}"/>
        <geom type="capsule" size="{0.01 * s}" fromto="0 0 {-0.02 * s} 0 0 {-0.9 * THIGH * s}"/>
        <body name="{names[1]}" pos="0 0 {-THIGH * s}">
          <joint axis="0 1 0" range="0 2"/><site name="{names[4]}"/>
          <geom type="capsule" size="{0.01 * s}"
                fromto="0 0 {-0.1 * SHIN * s} 0 0 {-0.9 * SHIN * s}"/>
          <body name="{names[2]}" pos="0 0 {-SHIN * s}">
            <joint axis="0 1 0" range="-0.5 0.5"/><site name="{names[5]}"/>
            <geom type="box" size="{0.04 * s} {0.02 * s} {0.005 * s}"
                  pos="{0.02 * s} 0 {-0.03 * s}"/>
          </body>
        </body>
      </body>"""
    xml = f"""<mujoco><compiler angle="radian"/>
      <worldbody><body name="{next(pool)}" pos="0 0 {(THIGH + SHIN + 0.05) * s}">{legs}
        <body name="{next(pool)}" pos="0 0 {0.05 * s}">
          <joint axis="0 0 1" range="-0.3 0.3"/>
          <geom name="{n["torso"]}" type="box" size="{0.04 * s} {TORSO_Y * s} {0.1 * s}"
                pos="0 0 {0.1 * s}"/>
          <body name="{n["shoulder"]}" pos="0 {SHOULDER_Y * s} {0.18 * s}">
            <joint axis="0 1 0" range="-0.5 0.5"/>
            <inertial pos="0 0 0" mass="0.01" diaginertia="1e-6 1e-6 1e-6"/>
            <body name="{n["roll"]}">
              <joint axis="1 0 0" range="-1.5 1.5"/>
              <geom type="capsule" size="{0.005 * s}" fromto="0 0 0 0 0 {-0.8 * ARM * s}"/>
              <geom name="{n["hand"]}" type="sphere" size="{HAND * s}" pos="0 0 {-ARM * s}"/>
              <site name="{n["tip"]}" pos="0 0 {-ARM * s}"/>
            </body>
          </body>
        </body>
      </body></worldbody></mujoco>"""
    model = RobotModel(mujoco.MjModel.from_xml_string(xml), next(pool))
    points = [Keypoint(hip, f"hip{i}") for i, (hip, _, _) in enumerate(sites)]
    points += [Keypoint(knee, f"knee{i}") for i, (_, knee, _) in enumerate(sites)]
    points += [Keypoint(ankle, f"ankle{i}", contact=True) for i, (_, _, ankle) in enumerate(sites)]
    points.append(Keypoint(n["tip"], "hand"))
    return model, RetargetMap(tuple(points)), n


@pytest.mark.parametrize("size", [0.29, 1.0, 1.3])
def test_the_margin_is_a_centimetre_at_human_size_and_a_share_of_it_below(size: float) -> None:
    """Legs of ``size`` x 0.8 m: the margin is 1 cm times ``size``, at most 1 cm; without a
    foot in the map the whole centimetre."""
    model, m, _ = _robot(1, size)
    assert leg_length(model, m) == pytest.approx((THIGH + SHIN) * size, rel=1e-9)
    want = COLLISION_MINIMUM_M * min(1.0, (THIGH + SHIN) * size / HUMAN_LEG_M)
    assert minimum_distance(model, m) == pytest.approx(want, rel=1e-9)
    settings = collision_settings("self", model, m, 1 / 120)
    assert settings.minimum_distance == pytest.approx(want, rel=1e-9)
    feetless = RetargetMap(tuple(k for k in m.keypoints if not k.contact))
    assert minimum_distance(model, feetless) == COLLISION_MINIMUM_M


def _arm_angle(size: float, settings: object, seed: int) -> tuple[float, float]:
    """The upper arm's angle [deg] off a target that brings its hand ball ASKED_GAP from the
    torso, after 240 ticks with ``settings`` (None: :func:`collision_settings`'s), and the
    hand's least distance from the torso on the way [m]."""
    model, m, n = _robot(seed, size)
    mj, data = model.mj, mujoco.MjData(model.mj)
    roll = int(mj.jnt_qposadr[mj.body(n["roll"]).jntadr[0]])
    gap0 = (SHOULDER_Y - TORSO_Y - HAND) * size
    angle = np.arcsin((gap0 - ASKED_GAP) / (ARM * size))  # the roll that asks for the gap
    q = model.home_q()
    for sign in (1.0, -1.0):  # the roll's sign that swings the hand in
        data.qpos[:] = q
        data.qpos[roll] = sign * angle
        mujoco.mj_kinematics(mj, data)
        if data.site(n["tip"]).xpos[1] < SHOULDER_Y * size:
            break
    goal = data.site(n["tip"]).xpos.copy()
    shoulder = data.body(n["roll"]).xpos.copy()
    dt = 1 / 120
    settings = collision_settings("self", model, m, dt) if settings is None else settings
    solver = make_solver("qp", model, collision=settings)
    pair = [(mj.geom(n["torso"]).id, mj.geom(n["hand"]).id)]
    closest = np.inf
    for _ in range(240):
        q = solver.step(q, [make_target(n["tip"], goal)], dt)
        data.qpos[:] = q
        mujoco.mj_kinematics(mj, data)
        closest = min(closest, float(pair_distances(model, data, pair)[0]))
    a, b = data.site(n["tip"]).xpos - shoulder, goal - shoulder
    cos = a @ b / np.linalg.norm(a) / np.linalg.norm(b)
    return float(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))), closest


@pytest.mark.parametrize("seed", [2, 3])
def test_a_small_robots_arm_passes_its_torso_as_closely_as_asked(seed: int) -> None:
    """A robot at 0.29 of human size (a ToddlerBot's legs), its hand asked 4 mm from its
    torso: with its margin (2.9 mm) the arm reaches the target's direction (0.02 degrees off),
    the ball never nearer the torso than that margin less 0.5 mm; held 1 cm off, as before, the
    ball stopped 6 mm short, the arm 12.1 degrees off on its 29 mm upper arm."""
    size = 0.29
    model, m, _ = _robot(seed, size)
    margin = minimum_distance(model, m)
    assert margin == pytest.approx(0.0029, abs=1e-4)
    angle, closest = _arm_angle(size, None, seed)
    assert angle < 0.3, angle
    assert margin - 5e-4 <= closest
    old = CollisionSettings(minimum_distance=0.01, detection_distance=0.05, gain=0.85 / 120)
    held, closest_old = _arm_angle(size, old, seed)
    assert held > 10.0, held  # the same arm with the human-size centimetre
    assert closest_old > 0.0095
