"""The collision limit of a retarget: ``collision="self"`` read for a human motion.

Retargeting keeps the robot's geoms apart by default (:class:`~treeik.retarget.settings.
RetargetSettings` ``collision="self"``): every pair of the robot's collision geoms that the one
exclusion rule keeps (:func:`~treeik.solvers.collision_pairs.pair_exclusion`, which the
self-penetration figure shares), with a detection distance and a gain read per tick
(:func:`collision_settings`). A robot without collision geoms retargets without, saying so in
one line (:func:`resolve_collision`).
"""

from __future__ import annotations

import sys
from dataclasses import replace
from typing import Any

from treeik.model import RobotModel
from treeik.retarget.mapping import RetargetMap
from treeik.solvers.collision import CollisionSettings
from treeik.solvers.collision_pairs import robot_geoms

__all__ = [
    "COLLISION_DETECTION_M",
    "COLLISION_GAP_PER_TICK",
    "collision_settings",
    "resolve_collision",
]

#: [m]: detection distance of ``collision="self"`` (see :func:`collision_settings`).
COLLISION_DETECTION_M = 0.05
#: Share of a watched pair's remaining gap one tick may close with ``collision="self"``
#: (mink's default gain, read per tick; see :func:`collision_settings`).
COLLISION_GAP_PER_TICK = 0.85
#: Robots this process has said have no collision geoms.
_SAID: set[str] = set()


def collision_settings(collision: Any, robot: RobotModel, m: RetargetMap, dt: float) -> Any:
    """``"self"``: every ``"self"`` pair of ``robot``, a detection distance of
    :data:`COLLISION_DETECTION_M` and a gain read per tick of ``dt`` [s]; any other setting as
    given (``m``, the map, chooses nothing: a pair the rule keeps is kept apart).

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
    return CollisionSettings(
        detection_distance=COLLISION_DETECTION_M, gain=COLLISION_GAP_PER_TICK * min(dt, 1.0)
    )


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
