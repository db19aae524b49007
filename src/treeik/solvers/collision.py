"""Collision avoidance for the QP: which geom pairs mink's ``CollisionAvoidanceLimit`` watches.

mink's limit is the vocabulary (a velocity bound along each pair's contact normal, active
within the detection distance); :class:`WatchedLimit` assembles its rows batched and
:class:`StepGuard` checks each tick's end. treeik chooses the pairs:

* ``pairs = "self"``: every pair of the robot's geoms that can collide by contype/conaffinity,
  minus geoms of one body or weld, parent–child bodies, sibling bodies (children of one body,
  such as the two thighs at the pelvis), pairs out of reach (:class:`Reach`: never within the
  detection distance in any configuration), joint stops (pairs of robot geoms the joints'
  ranges alone keep from touching) and pairs that already touch in the home
  configuration (by design overlapping shapes), each reported in
  :attr:`CollisionPairs.dropped`;
* ``pairs = [(A, B), ...]``: each side a geom name, a body name (the geoms of its subtree, e.g.
  ``left_forearm``) or a list of names. A pair named this way that already penetrates in the
  start configuration is an error naming it: the limit can only stop it getting worse;
* ``environment``: geoms that are not part of the robot (the floor, obstacles), paired with
  every robot geom (``"self"``) or named in ``pairs``;
* ``exclude``: pairs (as in ``pairs``) left out.

Distances are signed [m] (negative: penetration), by MuJoCo's ``mj_geomDistance``.

One concern per module: :mod:`~treeik.solvers.collision_pairs` (the setting, which pairs and
the one exclusion rule), :mod:`~treeik.solvers.collision_reach` (pairs out of reach),
:mod:`~treeik.solvers.collision_limit` (broad phase, distances and rows) and
:mod:`~treeik.solvers.collision_guard` (the step guard); this module names them together.
"""

from __future__ import annotations

import numpy as np

from treeik.model import RobotModel
from treeik.solvers.collision_guard import GUARD_HALVINGS, GUARD_SPLITS, GUARD_TOLERANCE, StepGuard
from treeik.solvers.collision_limit import MINK_PRIVATE_MEMBERS, PairMeasure, WatchedLimit
from treeik.solvers.collision_pairs import (
    CollisionPairs,
    CollisionSettings,
    pair_distances,
    select_pairs,
)
from treeik.solvers.collision_reach import Reach

__all__ = [
    "GUARD_HALVINGS",
    "GUARD_SPLITS",
    "GUARD_TOLERANCE",
    "MINK_PRIVATE_MEMBERS",
    "CollisionPairs",
    "CollisionSettings",
    "PairMeasure",
    "Reach",
    "StepGuard",
    "WatchedLimit",
    "collision_limit",
    "pair_distances",
    "select_pairs",
]


def collision_limit(
    model: RobotModel, settings: CollisionSettings, q: np.ndarray
) -> tuple[WatchedLimit, CollisionPairs]:
    """The limit on the chosen pairs (one geom per side, so mink keeps exactly these)."""
    chosen = select_pairs(model, settings, q)
    limit = WatchedLimit(
        model.mj,
        [([a], [b]) for a, b in chosen.pairs],
        gain=settings.gain,
        minimum_distance_from_collisions=settings.minimum_distance,
        collision_detection_distance=settings.detection_distance,
    )
    limit.pair_minimum = np.array(chosen.minimum, dtype=float)
    return limit, chosen
