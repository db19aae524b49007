"""The collision limit of a retarget: ``collision="self"`` read for a human motion.

Retargeting keeps the robot's geoms apart by default (:class:`~treeik.retarget.settings.
RetargetSettings` ``collision="self"``): every pair of the robot's collision geoms that the one
exclusion rule keeps (:func:`~treeik.solvers.collision_pairs.pair_exclusion`, which the
self-penetration figure shares), with a detection distance and a gain read per tick
(:func:`collision_settings`). A robot without collision geoms retargets without, saying so in
one line (:func:`resolve_collision`). The first frame's ticks start on the way to the pose the
first frame takes without the limit, as far along it as every pair stays clear
(:func:`clear_start`).
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from dataclasses import replace
from typing import Any

import mujoco
import numpy as np

from treeik.errors import TreeikError
from treeik.model import RobotModel
from treeik.retarget.align import point_frames, robot_points
from treeik.retarget.mapping import RetargetMap
from treeik.solvers.base import Target
from treeik.solvers.collision import CollisionSettings
from treeik.solvers.collision_pairs import pair_distances, robot_geoms
from treeik.solvers.qp import QPSolver

__all__ = [
    "CLEAR_START_ITERATIONS",
    "CLEAR_START_STEPS",
    "COLLISION_DETECTION_M",
    "COLLISION_GAP_PER_TICK",
    "COLLISION_MINIMUM_M",
    "HUMAN_LEG_M",
    "LEGS_MINIMUM_M",
    "clear_start",
    "collision_settings",
    "leg_length",
    "minimum_distance",
    "resolve_collision",
]

#: [m]: detection distance of ``collision="self"`` (see :func:`collision_settings`).
COLLISION_DETECTION_M = 0.05
#: [m]: distance ``collision="self"`` keeps between two geoms of a robot of human size
#: (:func:`minimum_distance`: less on a smaller robot).
COLLISION_MINIMUM_M = 0.01
#: [m]: hip-to-ankle length of a robot of human size, the size :data:`COLLISION_MINIMUM_M`
#: is kept at (a Unitree H1's 0.80 m, a 1.8 m robot; the bundled humanoid's 0.79 m).
HUMAN_LEG_M = 0.8
#: [m]: distance ``collision="self"`` keeps between a geom of one leg and one of the other
#: (the subtrees of the feet's bodies below their lowest common ancestor), instead of the
#: setting's 1 cm: kept 1 cm apart, a Kuavo S45's two hip-pitch cylinders (9.5 mm apart at
#: rest) held its right foot 1-2 cm over the floor while the actor stood on it (hop clip,
#: non-floating 97.4 %). Hop clip, 10 robots, 0 frames of self-penetration throughout (on
#: main at 317f506): 3 mm, Kuavo 99.1 %, ToddlerBot's chatter 0 -> 4 frames (its left ankle
#: roll at frame 1008; 4 at 5 and 7 mm too, 0 at 9.9 mm), the rest up or level; 5 mm:
#: Kuavo 99.0 %; 7 mm: 98.2 %. Before main's chatter repair: 5 mm everywhere (mink's
#: default), Kuavo 99.0 %, but gymnasium's hand pressed 5 mm into its pelvis's margin
#: chattered 3 frames; 2 mm between the legs, Kuavo 99.6 %, ToddlerBot 13 frames (8 at 1 cm).
LEGS_MINIMUM_M = 0.003
#: Share of a watched pair's remaining gap one tick may close with ``collision="self"``
#: (mink's default gain, read per tick; see :func:`collision_settings`).
COLLISION_GAP_PER_TICK = 0.85
#: Points tried on the way from home to the first frame's pose without the limit
#: (:func:`clear_start`): that pose, then 1 - 1/n, 1 - 2/n ... of the way.
CLEAR_START_STEPS = 5
#: Iterations of the static solve of that pose: its basin, not its last millimetre (the
#: ticks on the limit settle it; dm_control's CMU humanoid starts the same from 10 as from
#: the 103 it takes to stall).
CLEAR_START_ITERATIONS = 30
#: Robots this process has said have no collision geoms.
_SAID: set[str] = set()


def collision_settings(collision: Any, robot: RobotModel, m: RetargetMap | None, dt: float) -> Any:
    """``"self"``: every ``"self"`` pair of ``robot`` kept :func:`minimum_distance` apart, a
    detection distance of :data:`COLLISION_DETECTION_M`, a gain read per tick of ``dt`` [s],
    and the two legs (read from ``m``'s contact keypoints: :func:`legs`) kept
    :data:`LEGS_MINIMUM_M` apart; any other setting as given (``m`` chooses no pair: a pair the
    rule keeps is kept apart).

    Each watched pair costs a distance and a row on every tick it is within the detection
    distance, so that distance is short: 0.05 m (on a Unitree G1's hop clip: ~22 of 559 pairs
    within it, the loop at 464 frames/s; 0.15 m: ~92, 206 frames/s, the same 0 frames of
    self-penetration). A pair farther away at a tick's start that ends it too close is caught
    by the step guard, which measures every tick's end.

    mink's ``CollisionAvoidanceLimit`` (1.3) bounds a pair's approach by ``gain · gap / dt``
    on a row of the displacement Δq, so a gain g lets a tick close g/dt times the gap (102×
    at 120 Hz with mink's 0.85): the linearised limit then held only at contact, ticks ended
    up to 25 mm inside, and the step guard split a third of the frames into up to 8 QPs
    (3.5 QPs per frame measured on gymnasium's humanoid). A gain of 0.85 · dt makes each tick
    close at most 85% of the gap, as the gain means: no tick was split on the same walk.
    """
    if collision != "self":
        return collision
    two = legs(robot, m)
    return CollisionSettings(
        minimum_distance=minimum_distance(robot, m),
        detection_distance=COLLISION_DETECTION_M,
        gain=COLLISION_GAP_PER_TICK * min(dt, 1.0),
        closer=[(*two, LEGS_MINIMUM_M)] if two else [],
    )


def minimum_distance(robot: RobotModel, m: RetargetMap | None) -> float:
    """[m]: the distance ``collision="self"`` keeps between two geoms: :data:`COLLISION_MINIMUM_M`
    times the robot's :func:`leg_length` over :data:`HUMAN_LEG_M`, at most 1 (the whole margin
    without a leg in ``m``).

    A margin is a share of what it keeps apart: a ToddlerBot (legs 0.23 m) kept 1 cm between
    its 31 mm servo spheres, 50-74 mm hand boxes and its 14 cm torso held its arms off the
    source's where the actor's hands pass by the hips (hop clip: upper arms 5.3 / 10.1 degrees
    off the source's, 1.3 / 2.0 with the limit off, the hands then inside its waist in 671
    frames); at its 2.9 mm 3.2 / 6.4 degrees, the limb angle mean 9.13 -> 7.98 degrees with 0
    frames of self-penetration and chatter (docs/retargeting.md).
    """
    leg = leg_length(robot, m)
    share = min(1.0, leg / HUMAN_LEG_M) if leg > 0 else 1.0
    return COLLISION_MINIMUM_M * share


def leg_length(robot: RobotModel, m: RetargetMap | None) -> float:
    """[m]: the mean over ``m``'s feet of hip → knee → ankle: each foot's first contact keypoint
    and the two mapped points above it on its body's path to the root (the bones between
    them; joints between them turn, not stretch them: measured at ``qpos0``); 0 without a foot
    with two mapped points above it."""
    if m is None:
        return 0.0
    mj = robot.mj
    frames = point_frames(m)
    try:
        bodies = [robot.frame_body(f) for f in frames]
        points, _ = robot_points(robot, frames, robot.qpos0)
    except TreeikError:
        return 0.0
    lengths = []
    for i, k in enumerate(m.keypoints):
        if not k.contact or any(m.keypoints[j].contact and bodies[j] == bodies[i]
                                for j in range(i)):  # fmt: skip
            continue  # a foot's first contact keypoint only (its ankle)
        path = [int(bodies[i])]
        while path[-1] > 0:
            path.append(int(mj.body_parentid[path[-1]]))
        above = sorted((j for j in range(len(frames)) if bodies[j] in path[1:]),
                       key=lambda j: path.index(bodies[j]))  # fmt: skip
        if len(above) >= 2:
            knee, hip = above[0], above[1]
            lengths.append(float(np.linalg.norm(points[i] - points[knee])
                                 + np.linalg.norm(points[knee] - points[hip])))  # fmt: skip
    return float(np.mean(lengths)) if lengths else 0.0


def legs(robot: RobotModel, m: RetargetMap | None) -> tuple[str, str] | None:
    """The bodies atop the two legs: below the lowest common ancestor of the bodies of ``m``'s
    contact keypoints (the feet), the two on their paths; None unless exactly two (named)."""
    mj = robot.mj
    feet = set()
    for k in m.keypoints if m is not None else ():
        if k.contact:
            try:
                feet.add(robot.frame_body(k.frame))
            except TreeikError:
                return None
    paths = []
    for b in sorted(feet):
        path = [b]
        while path[-1] > 0:
            path.append(int(mj.body_parentid[path[-1]]))
        paths.append(path[::-1])
    if len(paths) < 2:
        return None
    depth = 0
    while all(len(p) > depth + 1 and p[depth] == paths[0][depth] for p in paths):
        depth += 1
    tops = sorted({p[depth] for p in paths})
    names = [mj.body(b).name for b in tops]
    if len(tops) != 2 or not all(names):
        return None
    return f"body:{names[0]}", f"body:{names[1]}"


def resolve_collision(s: Any, robot: RobotModel) -> Any:
    """The retarget settings ``s`` for ``robot``: with ``collision="self"`` and no collision
    geom on the robot (every geom's contype and conaffinity 0), collision off, said in one
    line on stderr (once per robot and process)."""
    if s.collision != "self":
        return s
    mj = robot.mj
    if sum(bool(mj.geom_contype[g] or mj.geom_conaffinity[g]) for g in robot_geoms(mj)) >= 2:
        return s
    if robot.name in _SAID:  # a batch's worker says it once, as it does the automatic map
        return replace(s, collision=None)
    _SAID.add(robot.name)
    print(
        f"{robot.name}: no collision geoms (contype/conaffinity 0 on every geom): "
        "retargeting without the collision limit",
        file=sys.stderr,
        flush=True,
    )
    return replace(s, collision=None)


def clear_start(
    solver: QPSolver,
    q_home: np.ndarray,
    q_start: np.ndarray,
    targets: Sequence[Target],
    tol: float,
) -> np.ndarray:
    """Where the first frame's ticks with the collision limit start: its pose solved without
    the limit (a static solve of ``targets`` from ``q_start`` to ``tol`` [m], [rad], at most
    CLEAR_START_ITERATIONS, with the same solver's settings and terms but no ``collision``), or,
    where that pose brings a watched pair closer than the distance it keeps, the farthest point on
    the way to it from ``q_home`` (the home pose, where the pairs were chosen clear; in steps
    of 1 / CLEAR_START_STEPS, integrated on the configuration space, so a floating base's
    quaternion stays one) at which every pair keeps its distance; ``q_home`` if none does.

    From home alone, ticks on the limit follow the nearest descent, which need not lead to the
    first frame's pose: dm_control's CMU humanoid stands in a T-pose at home; its left elbow
    swung onto its stop on the first ticks (the arm hanging straight, the upper arm twisted
    1.46 rad) and stayed there for the whole hop clip, that arm 26-28 degrees off the source's
    (5-7 without the limit). Ticks started from the pose without the limit left 139 frames of
    self-penetration (a tick may not bring a pair already too close closer, nor need it part
    it); 0.8 of the way there is clear, and the ticks from it settle in the static solve's
    basin (limb angle mean 13.0 -> 7.6 degrees, 0 frames of self-penetration).
    """
    # With the solver's terms (the limbs' directions): without them the hop clip cut at 2.5 s
    # started dm_control's CMU humanoid's raised right elbow on the other side, the arm 27-39
    # degrees off the source's for 1.5 s (limb angle mean 11.0 -> 5.1).
    free = solver.without_collision()
    target = free.solve(
        targets, q_start, tol_pos=tol, tol_rot=tol, max_iter=CLEAR_START_ITERATIONS
    ).q
    pairs = solver.collision_pairs
    if pairs is None or not pairs.pairs:
        return target
    mj = solver.model.mj
    keep = np.asarray(pairs.minimum, dtype=float)
    way = np.zeros(mj.nv)
    mujoco.mj_differentiatePos(mj, way, 1.0, q_home, target)
    data = mujoco.MjData(mj)
    for k in range(CLEAR_START_STEPS, 0, -1):
        q = q_home.copy()
        mujoco.mj_integratePos(mj, q, way, k / CLEAR_START_STEPS)
        data.qpos[:] = q
        mujoco.mj_kinematics(mj, data)
        if (pair_distances(solver.model, data, pairs.pairs) >= keep).all():
            return q
    return q_home.copy()
