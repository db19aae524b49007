"""Soles on the floor: foot targets corrected from the robot's real foot geometry.

Foot keypoints are points (an ankle, a ball of the foot); the floor is met by the foot's
geoms. A foot pitched at toe-off or heel-strike digs the tip or the heel's edge into the floor
while its points sit at their planted heights, and a source foot shuffling 2-3 cm above the
floor drags the robot's sole along it. So the clip is solved, each foot's lowest point (over
its judged geoms, :func:`treeik.retarget.floor.floor_heights`, the figures' own measure) is
read back per frame, and the foot's keypoint targets are lifted where it went wrong, then the
clip is solved again (twice, then while the soles are not settled, :func:`soles_settled`, up
to ``RetargetSettings.sole_passes`` times, 4 by default):

* **below the floor** (any frame): lifted by the depth, so the foot rolls about its sole's
  edge instead of digging in;
* **above the floor while down** (a foot the source has down, lowest point above
  :data:`FLOAT_TOL_M`: a toe joint flexed, a foot not quite level): lowered by
  :data:`LOWER_SHARE` of the height, :data:`LOWER_PITCHED_SHARE` on its heel or toe only (a
  pitched foot the drop levels falls further);
* **moving near the floor** outside its contacts (lowest point below
  :data:`SWING_CLEARANCE_M` and faster than :data:`SWING_SPEED`): lifted to that clearance, a
  swing foot clears the floor instead of skating over it.

And inside each contact of a foot, its targets move back horizontally by the distance its
lowest point has slid since the contact began (:func:`sole_slide`): the sole's own point is
held, not the keypoint above it, so a foot rolling onto its toe or turning on it pivots about
the floor instead of sweeping it (hop clip, bundled humanoid: non-skating 79.7 -> 94.7 %). The
hold is given back at :data:`SLIDE_GIVE_BACK` (a creep well under the skating threshold), so
a shift at its cap after a turning touchdown still holds the contact's later slides.
The hold starts up to :data:`BAND_HOLD_S` before touchdown and ends up to as long after
lift-off while the sole is within the skating band and slower than
:data:`TOUCHDOWN_SPEED_MAX` before (:data:`HOLD_SPEED_MAX` after a shuffle,
:data:`TOUCHDOWN_GAP`) or :data:`HOLD_SPEED_MAX` after (both at the actor's scale, as the
contact speeds): a sole skimming the floor there skates as much as one sliding while
down. A break of at most :data:`BRIDGE_S` between two contacts of a foot (its
heel's, then its toe's), the sole within the band throughout, is one hold: begun again from
0, the targets jumped back by what the sole had slid (the bundled humanoid's sole at 0.7 m/s
in such a one-frame break). Two feet whose geoms come closer than :data:`FEET_GAP_M` are
moved apart (:func:`feet_apart`), by what their geoms lack of it plus how much closer
together their targets are than the feet and how far a foot down is off the floor, each held
at its shift through its contacts: with the collision limit on, the limit would push a planted
foot along the floor instead, or stand it on the other.

A lift is spread over :data:`LIFT_SMOOTH_S` either side (a running maximum, then a running mean
of the same width, so every frame keeps at least its own lift) and faded to 0 toward the
foot's contacts, where it stands on the floor: nothing jumps, and planted feet stay planted.
A lowering fades the same way from a contact's edges inward, except on a frame still floating
by the figures' measure (above :data:`~treeik.retarget.quality.FLOATING_M`), lowered by its
whole share in each pass. A break of at most :data:`BRIDGE_S` in a foot's contact is down for
the lift, lowered with it and not lifted, wherever the sole is (left up, the targets stepped
2-3 cm up and down within 3 frames: a T1's and an H1-2's knees reversed there, hop clip).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import mujoco
import numpy as np

from treeik.model import RobotModel, frame_pose
from treeik.retarget.contacts import speed_factor
from treeik.retarget.floor import (
    FloorHeights,
    floor_heights,
    foot_columns,
    foot_groups,
    judged_geoms,
    lowest_points,
)
from treeik.retarget.quality import (
    FLOATING_M,
    PENETRATION_M,
    SKATING_HEIGHT_M,
    SKATING_SPEED,
    clip_kinematics,
    foot_faults,
)
from treeik.solvers.collision_reach import in_subtree
from treeik.trajectories import smoothstep

__all__ = [
    "BAND_HOLD_S",
    "BRIDGE_S",
    "FAULT_REACH_S",
    "FEET_GAP_M",
    "HOLD_SPEED_MAX",
    "LIFT_SMOOTH_S",
    "LOWER_PITCHED_SHARE",
    "MIN_SOLE_PASSES",
    "SETTLED_FLOATING",
    "SETTLED_SKATING",
    "SWING_CLEARANCE_M",
    "SWING_SPEED",
    "TOUCHDOWN_GAP",
    "TOUCHDOWN_SPEED_MAX",
    "FloorCache",
    "fault_frames",
    "feet_apart",
    "near_faults",
    "settle_counts",
    "settled_by",
    "sole_corrections",
    "sole_lift",
    "sole_slide",
    "soles_settled",
]

#: [m]: a swing foot moving near the floor is lifted to this height of its lowest point
#: (5 mm above the skating band of the figures, :data:`~treeik.retarget.quality.SKATING_HEIGHT_M`).
SWING_CLEARANCE_M = SKATING_HEIGHT_M + 0.005
#: [m]/[s]: horizontal speed of the lowest point above which a foot near the floor is lifted
#: (half the skating threshold, :data:`~treeik.retarget.quality.SKATING_SPEED`).
SWING_SPEED = 0.5 * SKATING_SPEED
#: [m]: depth of the lowest point below the floor that is lifted (the figures allow 1 cm).
DEPTH_TOL_M = 0.002
#: [m]: height of a foot's lowest point above the floor at which a foot down is lowered (the
#: figures allow 1 cm).
FLOAT_TOL_M = 0.004
#: Share of that height a foot down is lowered by. Lowered by all of it, feet dug in: where the
#: drop unpins a pitched foot its lowest point falls by up to 1.5 times the drop (a Booster T1's
#: heel, 10 cm behind its ankle, its ankle at its pitch stop: 34 mm lower targets took it 51 mm
#: down, 17 mm into the floor); where it falls 1:1, a quarter of the height is left (under 1 cm
#: up to 4 cm). Hop clip, 10 robots (main at 5a192ce): non-penetration T1 97.6 -> 99.7 %,
#: ToddlerBot 99.1 -> 99.8 %, Kuavo S45 99.1 and H1 99.5 -> 100 %; the trade: non-floating
#: Kuavo 98.6 -> 97.3 %, T1 94.3 -> 93.6 %, the others within 0.3 points (the tests' generated
#: humanoids 0.1-0.6 lower); 0.65 gave up more of it, 0.85 kept less non-penetration.
LOWER_SHARE = 0.75
#: The same for a foot on its heel or toe only (some of its contact keypoints down, not all:
#: pitched, the drop unpinning it falls further). Hop clip, 10 robots, with the feet moved
#: apart by how far a foot down is off the floor (:func:`feet_apart`): 0.75 left T1's and
#: Kuavo S45's heels 1.0-1.3 cm in the floor (non-penetration 99.3 %, 97.6 %), 0.6 none;
#: 0.5 gave up 2 points of T1's non-floating, 0.7 kept Kuavo's heel in the floor.
LOWER_PITCHED_SHARE = 0.6
#: A contact's slide shift fades out over this many times :data:`LIFT_SMOOTH_S` after it
#: (one: chatter 1.0 % on dm_control's CMU humanoid, two: 0.27 %).
SLIDE_FADE = 2
#: [m]: the farthest a contact's targets move back under its sole in one pass (the passes'
#: shifts add up; capping their sum at 0.12 m gave up 1-4 points of non-skating and still
#: floated the generated humanoid below). A foot whose sole slid
#: further, turning on a long contact, stood up to 6 % of its stance frames off the floor
#: uncapped on a generated humanoid; 0.08 m kept it on the floor, 0.03 m gave up a third of
#: the gain in non-skating).
SLIDE_MAX_M = 0.08
#: [m]/[s]: a contact's shift is given back at this speed, every frame of the contact (a
#: sole held still creeps back at it, well under the skating threshold): a shift that grew to
#: :data:`SLIDE_MAX_M` at a turning touchdown was spent for the rest of the contact, and the
#: sole's later slides were not held (a Unitree G1's toe turning at 6 rad/s slid 0.8 m/s on
#: the hop clip, its shift at the cap since touchdown). Hop clip, with the feet moved apart by
#: their targets' overlap and a contact's shift carried on from the one before: non-skating
#: 92.8 -> 95.3 % (bundled humanoid), 94.1 -> 95.1 % (gymnasium's), 94.8 -> 95.2 % (G1),
#: 92.7 -> 95.6 % (H1-2), 86.8 -> 89.2 % (T1). Without the carry, 3 cm/s gave more on the
#: bundled humanoid (96.0 %) and less on gymnasium's (93.9 %), ToddlerBot (94.9 %) and T1.
SLIDE_GIVE_BACK = 0.015
#: [m]/[s], at the actor's scale (times :func:`~treeik.retarget.contacts.speed_factor` of the
#: clip's scale, as the contact speeds): a sole in the band after lift-off faster than this is
#: not held (a foot pulled back from that speed swings its leg back and forth: at the robot's
#: scale 0.6 m/s gave ToddlerBot (0.33x) 3 more frames of chatter on the hop clip, 0.8 m/s at
#: the actor's scale gymnasium's humanoid and ToddlerBot 3 more). Most skating foot-frames left
#: with the collision limit off were the 1-2 frames after lift-off and before touchdown, the
#: sole crossing the band at 0.3-1.5 m/s. Hop clip, 10 robots, 24 Dec 2026, 0.25 m/s -> 0.6 m/s
#: at the actor's scale: non-skating +0.1 to +1.4 points on each (T1 89.1 -> 90.5 %, Kuavo S45
#: 91.6 -> 92.2 %, gymnasium's 94.7 -> 95.4 %), chatter and penetration unchanged, floating
#: unchanged or better (two generated humanoids one frame worse; docs/retargeting.md).
HOLD_SPEED_MAX = 0.6
#: [m]/[s], at the actor's scale like :data:`HOLD_SPEED_MAX`: the same before touchdown: a sole
#: coming down into the band slower than this is held from there (0.8 m/s at the robot's scale:
#: the bundled humanoid's chatter 7 -> 11 frames on the hop clip, 1.0 m/s T1's 0 -> 3; 0.6 m/s
#: at the actor's scale gave T1 0.8 points less non-skating than 0.5).
TOUCHDOWN_SPEED_MAX = 0.5
#: A contact that follows the foot's last one within this many times :data:`LIFT_SMOOTH_S`
#: (a shuffle) is held from before touchdown below :data:`HOLD_SPEED_MAX` instead (0.25 m/s
#: then: holding a 7-frame shuffle's landing below 0.5 m/s reversed dm_control's CMU humanoid's
#: knee, 4 frames of chatter; at 0.6 m/s at the actor's scale it has none on the hop clip).
TOUCHDOWN_GAP = 2
#: [s]: a contact's hold reaches this far into the frames before touchdown and after lift-off
#: where the sole is within the skating band (2 frames at 120 Hz, the skims of the hop clip;
#: 6 frames raised the bundled humanoid's hip chatter from 18 to 26 frames).
BAND_HOLD_S = 0.02
#: [m]: the gap kept between the two feet's geoms: where the source's feet come closer than
#: the robot's can, the collision limit pushes a planted foot along the floor instead (the
#: bundled humanoid's hop landings, feet together: 60 skating foot-frames).
FEET_GAP_M = 0.02
#: [m]: feet whose lowest points are farther apart than this horizontally are not measured.
FEET_NEAR_M = 0.3
#: [s]: half-width of the spread of a lift over neighbouring frames.
LIFT_SMOOTH_S = 0.05
#: Sole passes that always run; further ones (up to ``RetargetSettings.sole_passes``) only while
#: the soles are not settled (:func:`soles_settled`). Hop clip, Booster T1 and Kuavo S45: each
#: pass after the second still halves the foot-frames that skate (T1 125 -> 45 of 1,300 near
#: the floor at the third) and that float, where a Unitree G1's are settled after two.
MIN_SOLE_PASSES = 2
#: [s]: a late pass corrects the frames this near a fault frame in full (:func:`near_faults`):
#: a lift's running maximum. Hop clip, a generated humanoid of the tests (four passes): the
#: fault frames alone, faded over LIFT_SMOOTH_S, left a foot in the floor (non-penetration
#: 100 -> 99.37 %); 2 * LIFT_SMOOTH_S solved more frames for the same figures (T1, H1).
FAULT_REACH_S = LIFT_SMOOTH_S
#: Settled: at most this share of the foot-frames near the floor skate, of the frames with a
#: foot down this share float, and no foot-frame is below the floor by more than the figures
#: allow (their own measures, :mod:`treeik.retarget.quality`; their targets 5 %, 1 %, 0.5 %).
#: At 3 % ToddlerBot (3.7 % after two) ran a third pass: 10 chatter frames instead of 4.
#: Not done: 4.5 %, which settles an H1 after two passes (4.07 % there, hop clip; the bundled
#: humanoid 4.03 %, H1-2 4.26 %) and saves its third pass (~15 % of its loop, what it lacks of
#: 8x the GMR-style loop), at 95.93 % non-skating instead of 98.51 % (branch latepass, 25 Dec).
SETTLED_SKATING = 0.04
SETTLED_FLOATING = 0.008
#: [s]: a break between two contacts of a foot at most this long, its sole within the skating
#: band throughout, is one contact for the hold (:func:`sole_slide`).
BRIDGE_S = 0.025


def _spread(x: np.ndarray, n: int) -> np.ndarray:
    """Running maximum over ±n frames, then running mean over ±n: ≥ ``x`` everywhere."""
    if n < 1 or not x.any():
        return x.copy()
    T = x.shape[0]
    pad = np.pad(x, n, mode="edge")
    win = np.lib.stride_tricks.sliding_window_view(pad, 2 * n + 1)
    peak = win.max(axis=1)
    pad = np.pad(peak, n, mode="edge")
    return np.lib.stride_tricks.sliding_window_view(pad, 2 * n + 1).mean(axis=1)[:T]


def _frames_to(flags: np.ndarray) -> np.ndarray:
    """``(T,)`` each frame's distance [frames] to the nearest True frame of ``flags`` (at
    least one)."""
    idx = np.flatnonzero(flags)
    t = np.arange(flags.shape[0])
    pos = np.searchsorted(idx, t)
    before = np.abs(t - idx[np.clip(pos - 1, 0, idx.size - 1)])
    after = np.abs(idx[np.clip(pos, 0, idx.size - 1)] - t)
    return np.minimum(before, after)


def _fade_from(flags: np.ndarray, n: int) -> np.ndarray:
    """``(T,)`` 0 on the True frames of ``flags``, rising linearly to 1 ``n`` frames away."""
    if not flags.any():
        return np.ones(flags.shape[0])
    return np.clip(_frames_to(flags) / max(n, 1), 0.0, 1.0)


def _foot_down(contacts: np.ndarray, kp: list[int], band: np.ndarray, fps: float) -> np.ndarray:
    """``(T,)`` frames where one of a foot's keypoints ``kp`` is down in ``contacts``, with
    breaks of at most :data:`BRIDGE_S` whose frames all keep the sole in ``band`` bridged."""
    down = contacts[:, kp].any(axis=1)
    m = round(BRIDGE_S * fps)
    d = np.diff(np.concatenate([[0], down.astype(np.int8), [0]]))
    starts, ends = np.flatnonzero(d == 1), np.flatnonzero(d == -1)
    for b, a in zip(ends[:-1], starts[1:], strict=True):
        if a - b <= m and band[b:a].all():
            down[b:a] = True
    return down


def sole_lift(
    robot: RobotModel,
    qpos: np.ndarray,
    fps: float,
    frames: Sequence[str],
    is_contact: np.ndarray,
    contacts: np.ndarray,
    fh: FloorHeights | None = None,
    capped: bool = False,
) -> np.ndarray:
    """``(T, K)`` how much to lift each keypoint's target [m] (module docstring; 0 for keypoints
    that are not contact keypoints).

    Args:
        robot: the robot the clip was solved on.
        qpos: ``(T, nq)`` the solved clip.
        fps: frames per second.
        frames: ``(K,)`` robot frame of each keypoint.
        is_contact: ``(K,)`` contact (foot) keypoints.
        contacts: ``(T, K)`` the detected contacts.
        fh: the clip's :func:`~treeik.retarget.floor.floor_heights`, if already read.
        capped: no frame lowered by more than its own height, nor lifted past the swing
            clearance (the passes after :data:`MIN_SOLE_PASSES`).
    """
    T, K = qpos.shape[0], len(frames)
    out = np.zeros((T, K))
    fh = floor_heights(robot, qpos, fps, frames, is_contact) if fh is None else fh
    n = max(1, round(LIFT_SMOOTH_S * fps))
    for f, kp in enumerate(fh.foot_keypoints):
        h = fh.foot_lowest[:, f, 2]
        if not np.isfinite(h).all():
            continue  # a foot without judged geoms: nothing to read
        speed = fh.foot_speed[:, f]
        # A break of at most BRIDGE_S is down for the lift: its frames lowered, not lifted, so
        # the foot does not step up and down within 3 frames (a Booster T1's knee, hop clip).
        down = _foot_down(contacts, kp, np.ones(T, dtype=bool), fps)
        swing = ~down & (h < SWING_CLEARANCE_M) & (speed > SWING_SPEED)
        need = np.where(h < -DEPTH_TOL_M, -h, 0.0)
        # The clearance from the floor up: ``need`` already lifts a foot that is below it. With
        # the depth counted in both, a swing foot's target overshot by its depth and dropped back
        # within short swings, reversing the knee (most of the chatter on real robots).
        clear = np.where(swing, SWING_CLEARANCE_M - np.maximum(h, 0.0), 0.0)
        # Down and above the floor (a toe joint flexed, a foot not quite level): lowered by
        # LOWER_SHARE of the height, from the contact's edges inward, so a held foot does not
        # step down at its touchdown.
        share = np.where(contacts[:, kp].all(axis=1), LOWER_SHARE, LOWER_PITCHED_SHARE)
        high = np.where(down & (h > FLOAT_TOL_M), share * h, 0.0)
        # The fade keeps a held foot from stepping down at its touchdown, but a foot still
        # floating by the figures' measure there (the first or last frames of a contact, coming
        # down or lifting off) was lowered by 1/6-1/3 of its share a pass: 1-3 mm of 1-2.6 cm,
        # and a Booster T1 ran a fourth pass for them (hop clip). Such a frame is lowered by at
        # least its own share; the spread onto its neighbours stays faded.
        edge = np.where(h > FLOATING_M, high, 0.0)
        lower = np.maximum(edge, _spread(high, n) * _fade_from(~down, n))
        if capped:  # spread from a floating frame onto one at or in the floor, or onto a
            # pitched foot that falls faster than its drop, a late pass's lowering left the foot
            # in the floor for no pass to lift (hop clip: Kuavo S45's and T1's heels 1.2-1.5 cm
            # in after a third). In the first two the cap cost ToddlerBot 4 chatter frames.
            lower = np.minimum(lower, np.maximum(h, 0.0))
        lifted = _spread(clear, n) * _fade_from(down, n)
        if capped:  # a late pass lifts a frame to the clearance at most: spread from a short
            # swing's frames near the floor onto its middle, already clear, with the fade
            # toward its contacts keeping those frames near the floor, each pass lifted the
            # middle again (Menagerie's Booster T1, hop clip: a 9-frame swing 10 mm a pass, 55
            # mm up, its knee reversing at 15 rad/s, 3 chatter frames -> 0). Capped in every
            # pass, the first two's lifts changed a landing's: t1_mocap's chatter 0 -> 6.
            lifted = np.minimum(lifted, np.maximum(SWING_CLEARANCE_M - np.maximum(h, 0.0), 0.0))
        lift = _spread(need, n) + lifted - lower
        out[:, kp] = lift[:, None]
    return out


def sole_slide(
    robot: RobotModel,
    qpos: np.ndarray,
    fps: float,
    frames: Sequence[str],
    is_contact: np.ndarray,
    contacts: np.ndarray,
    fh: FloorHeights | None = None,
    scale: float = 1.0,
) -> np.ndarray:
    """``(T, K, 2)`` how far to move each contact keypoint's target horizontally [m]: inside
    each contact of its foot, back by the distance the foot's lowest point has slid since the
    contact began (carried by its geom, while within the skating band of the floor; at most
    :data:`SLIDE_MAX_M`, :data:`SLIDE_GIVE_BACK` given back every frame), so the sole's own
    point stays where it is while the foot rolls or turns about it; after the contact the
    shift fades out over :data:`SLIDE_FADE` times
    :data:`LIFT_SMOOTH_S` (a smoothstep); ``fh`` as for :func:`sole_lift`; ``scale`` the clip's
    (robot/actor), which the hold's speeds (:data:`HOLD_SPEED_MAX`,
    :data:`TOUCHDOWN_SPEED_MAX`) are multiplied by the
    :func:`~treeik.retarget.contacts.speed_factor` of."""
    T, K = qpos.shape[0], len(frames)
    out = np.zeros((T, K, 2))
    fh = floor_heights(robot, qpos, fps, frames, is_contact) if fh is None else fh
    if fh.foot_step is None:
        return out
    n = max(1, round(LIFT_SMOOTH_S * fps))
    edge = round(BAND_HOLD_S * fps)
    # The hold's speeds are at the actor's scale, as the contact detection's: the clip keeps the
    # actor's timing, so a robot a third of its size moves its feet a third as fast.
    k = speed_factor(scale)
    hold_speed, touchdown_speed = k * HOLD_SPEED_MAX, k * TOUCHDOWN_SPEED_MAX
    for f, kp in enumerate(fh.foot_keypoints):
        h = fh.foot_lowest[:, f, 2]
        if not np.isfinite(h).all():
            continue
        band = h <= SKATING_HEIGHT_M
        down = _foot_down(contacts, kp, band, fps)
        held = band & (fh.foot_speed[:, f] < hold_speed)  # after lift-off
        landing = band & (fh.foot_speed[:, f] < touchdown_speed)  # before touchdown
        step = np.where(band[:, None], fh.foot_step[:, f], 0.0)
        shift = np.zeros((T, 2))
        d = np.diff(np.concatenate([[0], down.astype(np.int8), [0]]))
        starts, ends = np.flatnonzero(d == 1), np.flatnonzero(d == -1)
        for i, (a, b) in enumerate(zip(starts, ends, strict=True)):
            # Held from the frames in the band before touchdown to those after lift-off (at
            # most BAND_HOLD_S each side, not into the next contact): a sole skimming the
            # floor there skates as much as one sliding while down.
            nxt = starts[i + 1] - 1 if i + 1 < len(starts) else T - 1
            come = landing if not i or a - ends[i - 1] >= TOUCHDOWN_GAP * n else held
            a = _band_edge(come, a, -1, max(a - edge, ends[i - 1] if i else 0))
            b = _band_edge(held, b - 1, 1, min(b - 1 + edge, nxt)) + 1
            # From where the last contact's fade-out has got to (0 after a long break): a
            # contact within the fade of the one before began afresh, its targets jumping back
            # by up to SLIDE_MAX_M in one frame (a Unitree G1's knee reversing in a 5-frame hop).
            carried = shift[a - 1].copy() if a else np.zeros(2)
            shift[a:b] = _held_back(step[a:b], SLIDE_GIVE_BACK / fps, carried)
            hi = min(T, b + SLIDE_FADE * n)
            fade = 1.0 - smoothstep(np.arange(1, hi - b + 1) / (SLIDE_FADE * n + 1))
            shift[b:hi] = shift[b - 1] * fade[:, None]
        out[:, kp] = shift[:, None]
    return out


def _held_back(step: np.ndarray, give: float, start: np.ndarray) -> np.ndarray:
    """``(n, 2)`` the shift holding a sole against its slide, ``step`` ``(n, 2)`` [m] a frame,
    from ``start`` ``(2,)``: each frame back by that frame's step, at most :data:`SLIDE_MAX_M`,
    then ``give`` [m] given back toward 0."""
    out = []
    x, y = float(start[0]), float(start[1])
    for dx, dy in step.tolist():  # plain floats: a frame's arithmetic in Python's own
        x, y = x - dx, y - dy
        size = math.hypot(x, y)
        keep = max(0.0, min(size, SLIDE_MAX_M) - give) / size if size > 0 else 0.0
        x, y = x * keep, y * keep
        out.append((x, y))
    return np.array(out).reshape(-1, 2)


def _band_edge(band: np.ndarray, t: int, direction: int, stop: int) -> int:
    """From frame ``t`` on in ``direction`` (±1), the last frame up to ``stop`` reached through
    frames in the band (``t`` itself if the next one is not)."""
    while t != stop and band[t + direction]:
        t += direction
    return t


class FloorCache:
    """A clip's :func:`~treeik.retarget.floor.floor_heights` over its sole passes: the judged
    geoms' poses and lowest points read again only at the frames whose configuration changed
    since the last call (each frame's are its own: the same heights as read afresh)."""

    def __init__(self, robot: RobotModel, frames: Sequence[str], is_contact: np.ndarray):
        self.robot, self.frames, self.is_contact = robot, frames, is_contact
        self.geoms = judged_geoms(robot.mj)[0]
        feet = foot_groups(robot, frames, is_contact)
        self.groups = [np.arange(self.geoms.size), *foot_columns(robot.mj, self.geoms, feet)]
        self.q: np.ndarray | None = None
        self.xpos = self.xmat = self.low = np.empty(0)

    def __call__(self, qpos: np.ndarray, fps: float) -> FloorHeights:
        """The floor heights of ``qpos`` ``(T, nq)`` (``fps`` frames per second)."""
        mj, G = self.robot.mj, self.geoms.size
        if self.q is None or self.q.shape != qpos.shape:
            T = qpos.shape[0]
            self.xpos, self.xmat, self.low = (
                np.empty((T, G, 3)),
                np.empty((T, G, 3, 3)),
                np.empty((T, G, 3)),
            )
            rows = np.arange(T)
        else:
            rows = np.flatnonzero((qpos != self.q).any(axis=1))
        if rows.size:
            poses = clip_kinematics(self.robot, qpos[rows])
            xpos = poses.geom_xpos[:, self.geoms]
            xmat = poses.geom_xmat[:, self.geoms].reshape(rows.size, G, 3, 3)
            self.xpos[rows], self.xmat[rows] = xpos, xmat
            self.low[rows] = lowest_points(mj, self.geoms, xpos, xmat, self.groups)
        self.q = qpos.copy()
        return floor_heights(self.robot, qpos, fps, self.frames, self.is_contact,
                             poses=(self.xpos, self.xmat), low=self.low)  # fmt: skip


def sole_corrections(
    robot: RobotModel,
    qpos: np.ndarray,
    fps: float,
    frames: Sequence[str],
    is_contact: np.ndarray,
    contacts: np.ndarray,
    targets: np.ndarray | None = None,
    scale: float = 1.0,
    late: bool = False,
    settled: bool | None = None,
    floor: FloorCache | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`sole_lift`, and :func:`sole_slide` plus :func:`feet_apart`, of a solved clip, its
    floor heights read once (arguments as theirs; ``targets`` ``(T, K, 3)`` the keypoint
    targets ``qpos`` was solved for, for :func:`feet_apart`; ``scale`` for :func:`sole_slide`).
    ``late``: a pass after :data:`MIN_SOLE_PASSES`: none (zeros) where :func:`soles_settled`,
    the lowering capped (:func:`sole_lift`). ``settled``: the whole clip's verdict, given (a
    streamed chunk's pass, :mod:`treeik.retarget.stream`), not judged on ``qpos``. Also returns
    ``(T,)`` :func:`fault_frames` of ``qpos``. ``floor``: the passes' :class:`FloorCache` (the
    floor heights then read again only where ``qpos`` changed since its last call)."""
    fh = floor_heights(robot, qpos, fps, frames, is_contact) if floor is None else floor(qpos, fps)
    faults = fault_frames(fh, contacts)
    T, K = qpos.shape[0], len(frames)
    if late and (soles_settled(fh, contacts) if settled is None else settled):
        return np.zeros((T, K)), np.zeros((T, K, 2)), faults
    args = (robot, qpos, fps, frames, is_contact, contacts)
    shift = sole_slide(*args, fh=fh, scale=scale)
    down = np.stack([contacts[:, kp].any(axis=1) for kp in fh.foot_keypoints], axis=1)
    aims = None if targets is None else (frames, targets)
    spread = feet_apart(robot, qpos, fps, fh, down.reshape(T, -1), aims)
    for f, kp in enumerate(fh.foot_keypoints):
        shift[:, kp] += spread[:, f, None]
    return sole_lift(*args, fh=fh, capped=late), shift, faults


def fault_frames(fh: FloorHeights, contacts: np.ndarray) -> np.ndarray:
    """``(T,)`` the frames where a foot floats or skates, or the robot is in the floor, by the
    figures' own measures (:func:`~treeik.retarget.quality.frame_faults`' flags)."""
    _, floating, _, skating = foot_faults(fh, contacts)
    return (floating | skating).any(axis=1) | (fh.lowest < PENETRATION_M)


def near_faults(faults: np.ndarray, fps: float) -> np.ndarray:
    """``(T,)`` the weights of a late pass's corrections (:mod:`treeik.retarget.passes`): 1
    within :data:`FAULT_REACH_S` of a frame of ``faults`` ``(T,)``, then falling linearly to 0
    over :data:`LIFT_SMOOTH_S`; all 0 without a fault."""
    if not faults.any():
        return np.zeros(faults.shape[0])
    far = _frames_to(faults)
    return np.clip(1.0 - (far - FAULT_REACH_S * fps) / max(LIFT_SMOOTH_S * fps, 1.0), 0.0, 1.0)


def soles_settled(fh: FloorHeights, contacts: np.ndarray) -> bool:
    """Whether a solved clip's feet (its floor heights ``fh``, ``contacts`` ``(T, K)``) need no
    further sole pass (:data:`SETTLED_SKATING`, :data:`SETTLED_FLOATING`)."""
    return settled_by(settle_counts(fh, contacts))


def settle_counts(fh: FloorHeights, contacts: np.ndarray) -> tuple[float, ...]:
    """What :func:`soles_settled` reads of ``fh``, as sums that add over frames (a streamed
    clip's chunks add theirs, :mod:`treeik.retarget.stream`): the foot-frames without judged
    geoms, the lowest foot height [m] (a minimum), the foot-frames near the floor and those of
    them skating, the frames with a foot down and those of them floating."""
    down, floating, near, skating = foot_faults(fh, contacts)  # the figures' own flags
    floating = floating.any(axis=1)[down.any(axis=1)]  # per frame with a foot down
    h = fh.foot_lowest[..., 2]
    seen = np.isfinite(h)
    return (int((~seen).sum()), float(np.min(h[seen], initial=np.inf)), int(near.sum()),
            int(skating.sum()), int(floating.size), int(floating.sum()))  # fmt: skip


def settled_by(counts: Sequence[float]) -> bool:
    """:func:`soles_settled` from :func:`settle_counts` (summed, the lowest heights' minimum)."""
    blind, lowest, near, skating, down, floating = counts
    if blind:
        return True  # a foot without judged geoms: no pass corrects it
    return bool(
        lowest >= PENETRATION_M
        and (skating / near if near else 0.0) <= SETTLED_SKATING
        and (floating / down if down else 0.0) <= SETTLED_FLOATING
    )


def feet_apart(
    robot: RobotModel,
    qpos: np.ndarray,
    fps: float,
    fh: FloorHeights,
    down: np.ndarray,
    aims: tuple[Sequence[str], np.ndarray] | None = None,
) -> np.ndarray:
    """``(T, F, 2)`` how far to move each of two feet horizontally [m]: apart, each by half of
    what their geoms lack of :data:`FEET_GAP_M` (read from ``qpos`` ``(T, nq)``), along the line
    between the feet's top bodies, spread over :data:`LIFT_SMOOTH_S` like a lift. With ``aims``
    (each keypoint's robot frame and ``(T, K, 3)`` targets ``qpos`` was solved for), the lack
    also counts how much closer together the feet's targets are than the feet (:func:`_squeeze`):
    a collision limit holding the feet at its margin leaves a gap that says nothing of how far
    their targets overlap, and a pass moved them apart by at most half the margin. It also counts
    how far a foot down (``down``) stands off the floor, either way, beyond :data:`FLOAT_TOL_M`:
    one foot tilted by the other (a Booster T1's right foot on its left foot's toe, raised while
    that stood on its heel, 2-3 cm over the floor for 44 frames). Inside each
    contact of a foot (``down`` ``(T, F)``) its shift is held at its largest there, blended to
    and from it over :data:`SLIDE_FADE` times :data:`LIFT_SMOOTH_S` in the air: a planted foot
    is moved before its touchdown, not while it stands. Zeros for a robot without exactly two
    feet with geoms, or judged on all its geoms (none collide: no collision limit pushes its
    feet; on the generated humanoids moving them added 3 frames of chatter)."""
    T, F = qpos.shape[0], len(fh.feet)
    out = np.zeros((T, F, 2))
    mj = robot.mj
    tops = [mj.body(name).id for name in fh.feet]
    geoms = [[int(g) for g in fh.geoms if in_subtree(mj, int(mj.geom_bodyid[g]), t)] for t in tops]
    if F != 2 or not all(geoms) or fh.geom_set != "collision":
        return out  # geoms that cannot collide: no limit pushes them apart
    d = mujoco.MjData(mj)
    lack = np.zeros(T)
    off = np.abs(fh.foot_lowest[..., 2])
    tilted = np.where(down & (off > FLOAT_TOL_M), off, 0.0).max(axis=1)
    apart = np.linalg.norm(fh.foot_lowest[:, 0, :2] - fh.foot_lowest[:, 1, :2], axis=-1)
    for t in np.flatnonzero(apart < FEET_NEAR_M):
        d.qpos[:] = qpos[t]
        mujoco.mj_kinematics(mj, d)
        gap = min(
            mujoco.mj_geomDistance(mj, d, a, b, FEET_GAP_M, None)
            for a in geoms[0]
            for b in geoms[1]
        )
        if gap < FEET_GAP_M:
            lack[t] = FEET_GAP_M - gap + _squeeze(robot, d, fh, tops, aims, t) + tilted[t]
    half = _spread(0.5 * lack, max(1, round(LIFT_SMOOTH_S * fps)))
    for t in np.flatnonzero(half > 0):
        d.qpos[:] = qpos[t]
        mujoco.mj_kinematics(mj, d)
        u = d.xpos[tops[1], :2] - d.xpos[tops[0], :2]
        u /= max(float(np.linalg.norm(u)), 1e-9)
        out[t, 0], out[t, 1] = -half[t] * u, half[t] * u
    m = SLIDE_FADE * max(1, round(LIFT_SMOOTH_S * fps))
    for f in range(F):
        _held_in_contacts(out[:, f], down[:, f], m)
    return out


def _squeeze(
    robot: RobotModel,
    d: mujoco.MjData,
    fh: FloorHeights,
    tops: list[int],
    aims: tuple[Sequence[str], np.ndarray] | None,
    t: int,
) -> float:
    """How much closer together [m] the two feet's targets are than the feet at frame ``t``
    (``d`` at its kinematics), along the line between their top bodies: the mean horizontal
    error of each foot's contact keypoints, the second's minus the first's (0 without ``aims``
    or when the targets are farther apart)."""
    if aims is None:
        return 0.0
    frames, targets = aims
    err = []
    for kp in fh.foot_keypoints:
        at = np.array([frame_pose(d, robot.frame(frames[k]))[:2, 3] for k in kp])
        err.append((targets[t, kp, :2] - at).mean(axis=0))
    u = d.xpos[tops[1], :2] - d.xpos[tops[0], :2]
    u /= max(float(np.linalg.norm(u)), 1e-9)
    return max(0.0, -float((err[1] - err[0]) @ u))


def _held_in_contacts(v: np.ndarray, down: np.ndarray, m: int) -> None:
    """``v`` ``(T, 2)`` held inside each run of ``down`` at its largest there, blended to and
    from that over ``m`` frames either side (in place)."""
    T = v.shape[0]
    d = np.diff(np.concatenate([[0], down.astype(np.int8), [0]]))
    w = smoothstep(np.arange(1, m + 1) / (m + 1))  # 0 -> 1 toward the contact
    for a, b in zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1), strict=True):
        size = np.linalg.norm(v[a:b], axis=-1)
        if not size.any():
            continue
        c = v[a + int(np.argmax(size))].copy()
        v[a:b] = c
        lo, hi = max(0, a - m), min(T, b + m)
        v[lo:a] += (c - v[lo:a]) * w[m - (a - lo) :, None]
        v[b:hi] += (c - v[b:hi]) * w[::-1][: hi - b, None]
