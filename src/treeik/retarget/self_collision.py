"""The collision limit of a retarget: ``collision="self"`` read for a human motion.

:func:`collision_settings` picks the pairs a retargeted human motion brings close, a detection
distance a frame's motion cannot jump over and a gain read per tick.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np

from treeik.model import RobotModel
from treeik.retarget.mapping import RetargetMap
from treeik.solvers.collision import CollisionSettings, select_pairs

__all__ = ["COLLISION_DETECTION_M", "COLLISION_GAP_PER_TICK", "collision_settings"]

#: [m]: detection distance of ``collision="self"`` (see :func:`collision_settings`).
COLLISION_DETECTION_M = 0.15
#: Share of a watched pair's remaining gap one tick may close with ``collision="self"``
#: (mink's default gain, read per tick; see :func:`collision_settings`).
COLLISION_GAP_PER_TICK = 0.85


def collision_settings(collision: Any, robot: RobotModel, m: RetargetMap, dt: float) -> Any:
    """``"self"``: the pairs a retargeted human motion brings close, with a detection distance
    that a frame's motion cannot jump over and a gain read per tick of ``dt`` [s]; any other
    setting as given.

    The pairs are those of ``"self"`` (:func:`~treeik.solvers.collision.select_pairs` at the
    home pose) between an arm below the elbow (the bodies of the keypoints on ``*ForeArm``
    and ``*Hand`` and their subtrees) and the trunk and thighs (the bodies of ``Hips``,
    ``Spine*`` and ``*UpLeg``, and the bodies between hips and spine), where hands pass
    closest to the body. Limbs against limbs of the other side and the feet are left out:
    on the walks measured they stay farther apart than the detection distance or slide past
    each other, and each watched pair costs its distance and Jacobian on every QP. A map
    without these joints gets every ``"self"`` pair.

    At 15 rad/s a 0.3 m forearm moves ~4 cm in a 120 Hz frame: a pair farther apart than the
    limit's detection distance at the start of a tick is not watched during it, so the
    distance must exceed a frame's motion (0.15 m here; mink's default is 0.05 m).

    mink's ``CollisionAvoidanceLimit`` (1.3) bounds a pair's approach by ``gain · gap / dt``
    on a row of the displacement Δq, so a gain g lets a tick close g/dt times the gap (102×
    at 120 Hz with mink's 0.85): the linearised limit then held only at contact, ticks ended
    up to 25 mm inside, and the step guard split a third of the frames into up to 8 QPs
    (3.5 QPs per frame measured on gymnasium's humanoid). A gain of 0.85 · dt makes each tick
    close at most 85% of the gap, as the gain means: no tick was split on the same walk.
    """
    if collision != "self":
        return collision
    settings = CollisionSettings(
        detection_distance=COLLISION_DETECTION_M, gain=COLLISION_GAP_PER_TICK * min(dt, 1.0)
    )
    mj = robot.mj
    arms, trunk = set(), set()
    for k in m.keypoints:
        body = _body(robot, k.frame)
        if k.source.endswith(("ForeArm", "Hand")):
            arms.add(body)
        elif k.source == "Hips" or k.source.startswith("Spine") or k.source.endswith("UpLeg"):
            trunk.add(body)
    hips = [_body(robot, k.frame) for k in m.keypoints if k.source == "Hips"]
    for k in m.keypoints:  # the bodies between the hips and each spine keypoint
        if k.source.startswith("Spine") and hips:
            trunk.update(_between(mj, hips[0], _body(robot, k.frame)))
    arm_geoms = {g for g in range(mj.ngeom) if _under(mj, int(mj.geom_bodyid[g]), arms)}
    trunk_geoms = {g for g in range(mj.ngeom) if int(mj.geom_bodyid[g]) in trunk}
    if not arm_geoms or not trunk_geoms:
        return settings
    home = np.clip(robot.home_q(), *robot.lower_upper())
    chosen = select_pairs(robot, settings, home)
    named = []
    for (a, b), names in zip(chosen.pairs, chosen.names, strict=True):
        crosses = (a in arm_geoms and b in trunk_geoms) or (b in arm_geoms and a in trunk_geoms)
        if crosses and mj.geom(a).name and mj.geom(b).name:
            named.append(names)
    if not named:
        return settings
    return replace(settings, pairs=named)


def _body(robot: RobotModel, spec: str) -> int:
    """The body a frame (site, body or geom) moves with."""
    fr, mj = robot.frame(spec), robot.mj
    if fr.kind == "body":
        return fr.id
    return int((mj.site_bodyid if fr.kind == "site" else mj.geom_bodyid)[fr.id])


def _under(mj: Any, body: int, roots: set[int]) -> bool:
    """``body`` is one of ``roots`` or below one of them."""
    while body > 0:
        if body in roots:
            return True
        body = int(mj.body_parentid[body])
    return False


def _between(mj: Any, a: int, b: int) -> set[int]:
    """The bodies on the tree path from body ``a`` to body ``b`` (both included)."""
    up_a, x = [a], a
    while x > 0:
        x = int(mj.body_parentid[x])
        up_a.append(x)
    path, x = {b}, b
    while x not in up_a:
        x = int(mj.body_parentid[x])
        path.add(x)
    path.update(up_a[: up_a.index(x) + 1])
    path.discard(0)
    return path
