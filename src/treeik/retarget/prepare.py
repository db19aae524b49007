"""A clip's targets, scaled, grounded and planted: steps 2-3 of :mod:`treeik.retarget.pipeline`.

:func:`prepare` scales and aligns the source to the robot (:mod:`treeik.retarget.align`), puts
it on the floor, detects and plants the foot contacts (:mod:`treeik.retarget.contacts`), and
builds the orientation targets and the position costs' factors the QP tracks
(:class:`~treeik.retarget.targets.TargetStream`). The result, :class:`Prepared`, is also a
streamed chunk's window (:mod:`treeik.retarget.stream_chunk`); the sole passes
(:func:`treeik.retarget.passes.refine`) replace its positions and targets.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from treeik.model import RobotModel
from treeik.retarget.align import Alignment, align, point_frames
from treeik.retarget.contacts import detect, ground_shift, plant, planted_heights, ramp
from treeik.retarget.mapping import RetargetMap
from treeik.retarget.motion import Motion
from treeik.retarget.planted_turn import planted_in_reach
from treeik.retarget.settings import RetargetSettings
from treeik.retarget.targets import (
    TargetStream,
    bend_knee,
    eased_factors,
    level_planted,
    rest_q,
    size_cost_factors,
)

__all__ = ["Prepared", "prepare"]


@dataclass
class Prepared:
    """A clip's targets, scaled, grounded and planted (steps 2-3 of the module docstring)."""

    q_rest: np.ndarray
    al: Alignment
    frames: list[str]
    positions: np.ndarray  # (T, K, 3) the targets, planted feet held
    scaled: np.ndarray  # (T, K, 3) before planting
    rotations: np.ndarray  # (T, K, 3, 3)
    oriented: np.ndarray  # (T, K) orientation weights
    flags: np.ndarray  # (T, K) contacts
    heights: np.ndarray  # (K,) planted heights
    is_contact: np.ndarray  # (K,)
    targets: TargetStream
    boost: np.ndarray  # (T, K) position cost factors
    lead: list[int]  # the first contact keypoint of each leg (an ankle)
    # A streamed chunk's: the whole clip's leg lengths by lead keypoint, keypoints it orients.
    lengths: dict[int, tuple[float, float]] = field(default_factory=dict)
    ever: np.ndarray | None = None


def prepare(
    motion: Motion,
    m: RetargetMap,
    robot: RobotModel,
    s: RetargetSettings,
    ground: Motion | None = None,
) -> Prepared:
    """Scale and align, ground, detect and plant contacts, and the orientation targets.

    ``ground``: the clip whose stances set the floor's height (None: ``motion``'s); a piece cut
    from a clip passes the whole clip, so every piece stands on its one floor (aligned frame by
    frame alike, a piece's frames are the whole clip's)."""
    contact = s.contacts
    assert contact is not None  # the settings' default
    q_rest = rest_q(robot, m)
    al = align(motion, m, robot, q_rest)
    frames = point_frames(m)
    K = len(frames)
    T = motion.n_frames
    fps = motion.fps
    is_contact = np.array([k.contact for k in m.keypoints])
    heights = np.zeros(K)
    positions = al.positions.copy()
    flags = np.zeros((T, K), dtype=bool)
    floor_of = positions if ground is None else align(ground, m, robot, q_rest).positions
    if is_contact.any():
        ci = np.flatnonzero(is_contact)
        heights[ci] = planted_heights(robot, [frames[i] for i in ci], al.rest_points[ci, 2], q_rest)
        # The ground from the first contact point of each leg (the ankle, not the toe after it:
        # foot shapes differ, while the leg chain above the ankle has the robot's lengths).
        lead = [i for i in ci if al.parents[i] < 0 or not is_contact[al.parents[i]]]
        positions[..., 2] += ground_shift(floor_of[:, lead, 2], heights[lead], contact.percentile)
        flags[:, ci] = detect(positions[:, ci], heights[ci], fps, contact, al.root_scale)
    else:
        # No feet mapped: put the lowest keypoint's lowest frame on the floor.
        positions[..., 2] -= float(floor_of[..., 2].min())
    scaled = positions.copy()
    if is_contact.any():
        positions[:, ci] = plant(positions[:, ci], flags[:, ci], heights[ci], fps, contact.blend_s)
        planted_in_reach(al.ankles, positions, flags, max(1, round(contact.blend_s * fps)))
        for c in lead:  # the knee above a moved ankle, back onto the robot's leg
            bend_knee(positions, scaled, al.parents, c)

    # Orientation targets: where the source's rotations are meaningful (determined by the
    # rest alignment) and on planted feet (level, turned to the heading of their points).
    rotations = np.tile(al.rest_rotations, (T, 1, 1, 1))
    oriented = np.zeros((T, K))  # weight of each keypoint's orientation cost, 0 to 1
    wants = np.array([k.orientation_cost > 0 for k in m.keypoints])
    if al.rotations is not None:
        use = wants & al.determined
        rotations[:, use] = al.rotations[:, use]
        oriented[:, use] = 1.0
    blend = max(1, round(contact.blend_s * fps))
    level_planted(
        m,
        positions,
        al.rest_points,
        al.rest_rotations,
        rotations,
        oriented,
        flags,
        wants,
        blend,
        al.ankles,
    )
    # The stance cost fades in and out with the contact, so the QP's balance does not jump.
    boost = np.ones((T, K))
    for i in np.flatnonzero(is_contact):
        boost[:, i] += (s.stance_cost - 1.0) * ramp(flags[:, i], blend)[0]
    # A robot smaller than the actor lags its arms' targets (its errors in metres are small
    # against the damping): their costs at part of the actor's scale.
    sizes = size_cost_factors(al.parents, is_contact, al.root_scale, s.size_cost_exponents)
    boost *= eased_factors(sizes, 0, T, blend)

    targets = TargetStream(robot, m, frames, positions, rotations, oriented, boost)
    lead = lead if is_contact.any() else []
    return Prepared(q_rest, al, frames, positions, scaled, rotations, oriented, flags, heights,
                     is_contact, targets, boost, lead)  # fmt: skip
