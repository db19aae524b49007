"""Joints the solver's narrowed bounds hold (pinned), and which of them the source did not ask
for (forced).

The retarget keeps each hinge a share of its range (``margin``) clear of its stops, so
feasibility holds by that margin; a hinge within :data:`PIN_BAND` of its range of that
narrowed bound is **pinned** (``pinned_share``, ``pinned_frames``, ``pinned_share_each``).

Pinned says the stop holds the joint, not that the source asked for something else: a knee
whose rest pose is straight, at the end of its range, sits on its stop wherever the actor's
leg is straight too, and a finger resting on its stop is held there by the posture. A pinned
hinge is **forced** (``forced_share``, ``forced_frames``, ``forced_share_each``) unless it is
**at rest at its stop**, which the source's own limbs decide where they can:

* turned :data:`FORCE_TURN` off its bound into its range (about its world axis through its
  anchor, the keypoints' robot points beyond it carried along), the hinge moves some limb
  (thigh, shin, upper arm, forearm: the robot segment between two keypoints' points) by
  :data:`LIMB_MOVE` or more: at rest unless the turn brings the limbs it moves nearer the
  source's directions (the same joints' world positions; the sum of their angles falls).
  The source's limbs are then within about FORCE_TURN / 2 of the stop or past it (a straight
  knee under the actor's straight knee);
* it moves no limb but bends a joint between a limb and a keypoint beyond the limb's end (an
  ankle's pitch: the angle at the ankle point between the shin and the segment to the toe
  point) by FORCE_TURN / 2 or more: at rest unless the turn brings that angle nearer the
  source's (the same joints' positions). An ankle held at the robot's dorsiflexion stop under
  an actor's ankle bent past it (a generated walk's level feet under shins leaned 52.8° on
  the bundled humanoid's 28.7° stop) is the robot's range, not the retarget's doing. The
  angles are compared as they are, as the targets ask them (a swinging foot aims along the
  actor's foot), not from each one's rest: a source's rest need not be standing (LAFAN1's is
  not). Feet of other proportions differ by their rest angles there (shin to toe point: a
  G1's 112°, the CMU actors' 101-104°; from the rests, the G1's and T1's pitch frames on the
  hop clip read forced again);
* it moves no limb and bends no such joint (an ankle's roll, a wrist, a finger, a hip yaw
  under a straight leg): at rest only where the rest pose has it on that stop too (a finger,
  a toe), forced otherwise.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any

import mujoco
import numpy as np

from treeik.model import RobotModel
from treeik.rotations import rotate_vectors

__all__ = ["FORCE_TURN", "LIMB_MOVE", "PIN_BAND", "hinges", "pinned_figures"]

#: Share of a hinge's range within which a joint is on the solver's (narrowed) bound: pinned.
PIN_BAND = 0.003
#: [rad]: how far off its stop a pinned hinge is turned to ask the source (10°).
FORCE_TURN = math.radians(10.0)
#: [rad]: a limb whose direction that turn changes by less does not count as moved.
LIMB_MOVE = math.radians(0.5)


def hinges(robot: RobotModel) -> list[tuple[str, int, int]]:
    """(name, qpos address, joint id) of each hinge."""
    mj = robot.mj
    return [
        (mj.joint(j).name or f"joint{j}", int(mj.jnt_qposadr[j]), j)
        for j in range(mj.njnt)
        if mj.jnt_type[j] == mujoco.mjtJoint.mjJNT_HINGE
    ]


def pinned_figures(
    robot: RobotModel,
    qpos: np.ndarray,
    margin: float,
    frames: Sequence[str] = (),
    limbs: Sequence[tuple[int, int]] = (),
    points: np.ndarray | None = None,
    source: np.ndarray | None = None,
    q_rest: np.ndarray | None = None,
    joints: tuple[np.ndarray, np.ndarray] | None = None,
) -> dict[str, Any]:
    """The pinned and forced figures (module docstring) of ``qpos`` ``(T, nq)``.

    Args:
        robot: the robot.
        qpos: ``(T, nq)`` the retargeted configurations.
        margin: share of each hinge's range the solver kept clear at both ends.
        frames: ``(K,)`` robot frame of each keypoint.
        limbs: keypoint index pairs (start, end) of the limbs the source is asked with.
        points: ``(T, K, 3)`` the robot points of the keypoints [m].
        source: ``(T, K, 3)`` the source joints' world positions [m] (directions only).
        q_rest: the rest pose (default: the robot's home pose).
        joints: ``(T, njnt, 3)`` twice, each joint's world anchor [m] and axis at every frame
            (``mj_kinematics``' ``xanchor``, ``xaxis`` of ``qpos``; None: computed here, at
            the frames some hinge that moves a keypoint is pinned).
    """
    mj = robot.mj
    T = qpos.shape[0]
    lo_hi = robot.lower_upper()
    rest = np.clip(robot.home_q() if q_rest is None else q_rest, *lo_hi)
    bodies = _bodies(robot, frames)
    on_side = _sides(mj, bodies)
    bends = _bends(limbs, bodies, on_side)
    # Every limited hinge's flags at once (T, H); the limbs asked hinge by hinge below.
    limited = [(name, adr, j) for name, adr, j in hinges(robot) if mj.jnt_limited[j]]
    adrs = np.array([a for _, a, _ in limited], dtype=int)
    lo, hi = mj.jnt_range[np.array([j for _, _, j in limited], dtype=int)].reshape(-1, 2).T
    q, pin = qpos[:, adrs], (margin + PIN_BAND) * (hi - lo)
    low, high = q <= lo + pin, q >= hi - pin
    on = low | high
    # No limb to ask the source with: at rest where the rest pose is on that stop too.
    push = np.where(low, rest[adrs] > lo + pin, high & (rest[adrs] < hi - pin))
    # Each hinge's world anchor and axis: given (the metrics' one kinematics pass), else at the
    # frames some hinge that moves a keypoint is pinned (one kinematics pass each).
    anchor, axis = np.zeros((2, T, mj.njnt, 3)) if joints is None else joints
    done = np.zeros(T, dtype=bool) if joints is None else np.ones(T, dtype=bool)
    data = mujoco.MjData(mj) if joints is None else None
    asks = points is not None and source is not None
    for h, (_, _, j) in enumerate(limited):
        moved = on_side[mj.jnt_bodyid[j]]  # (K,) the keypoints this hinge carries
        if not (asks and moved.any() and on[:, h].any()):
            continue
        ts = np.flatnonzero(on[:, h])
        for t in ts[~done[ts]].tolist():
            data.qpos[:] = qpos[t]
            mujoco.mj_kinematics(mj, data)
            anchor[t], axis[t] = data.xanchor, data.xaxis
        done[ts] = True
        turn = np.where(low[ts, h], FORCE_TURN, -FORCE_TURN)
        at = (points[ts], source[ts])
        limb, nearer = _turned_limbs(*at, limbs, moved, anchor[ts, j], axis[ts, j], turn)
        bent, closer = _turned_bends(*at, bends, moved, anchor[ts, j], axis[ts, j], turn)
        push[ts, h] = np.where(limb, nearer, np.where(bent, closer, push[ts, h]))
    pinned, forced = on.any(axis=1), push.any(axis=1)
    pinned_each = {name: _share(on[:, h]) for h, (name, _, _) in enumerate(limited)}
    forced_each = {name: _share(push[:, h]) for h, (name, _, _) in enumerate(limited)}
    return {
        "pinned_share": _share(pinned), "pinned_frames": int(pinned.sum()),
        "pinned_share_each": pinned_each,
        "forced_share": _share(forced), "forced_frames": int(forced.sum()),
        "forced_share_each": forced_each,
    }  # fmt: skip


def _share(flags: np.ndarray) -> float:
    return float(np.mean(flags)) if flags.size else math.nan


def _bodies(robot: RobotModel, frames: Sequence[str]) -> np.ndarray:
    """``(K,)`` the body of each keypoint's robot frame."""
    out = np.zeros(len(frames), dtype=int)
    for k, name in enumerate(frames):
        f = robot.frame(name)
        if f.kind == "body":
            out[k] = f.id
        else:
            out[k] = int((robot.mj.site_bodyid if f.kind == "site" else robot.mj.geom_bodyid)[f.id])
    return out


def _sides(mj: mujoco.MjModel, bodies: np.ndarray) -> np.ndarray:
    """``(nbody, K)``: whether body b is an ancestor of (or is) keypoint k's body."""
    out = np.zeros((mj.nbody, bodies.size), dtype=bool)
    for k, b in enumerate(bodies.tolist()):
        while b > 0:
            out[b, k] = True
            b = int(mj.body_parentid[b])
    return out


def _bends(
    limbs: Sequence[tuple[int, int]], bodies: np.ndarray, on_side: np.ndarray
) -> list[tuple[int, int, int]]:
    """(i, j, k): a limb (i, j) and a keypoint k beyond its end (on j's body or below it)
    with no limb from j in between, the joint at j between them (a shin and the toe point
    beyond its ankle point; not a thigh and the toe, past the shin)."""
    out = []
    for i, j in limbs:
        nxt = [m for a, m in limbs if a == j]  # limbs that go on from j (a thigh's shin)
        for k in range(bodies.size):
            past = any(k == m or on_side[bodies[m], k] for m in nxt)
            if k not in (i, j) and on_side[bodies[j], k] and not past:
                out.append((i, j, k))
    return out


def _turn(anchor: np.ndarray, axis: np.ndarray, turn: np.ndarray) -> Callable[..., np.ndarray]:
    """Points ``(n, 3)`` turned by ``turn`` ``(n,)`` [rad] about each frame's ``axis`` through
    its ``anchor``."""
    return lambda p: anchor + rotate_vectors(p - anchor, axis, turn)


def _turned_limbs(
    points: np.ndarray,
    source: np.ndarray,
    limbs: Sequence[tuple[int, int]],
    moved: np.ndarray,
    anchor: np.ndarray,
    axis: np.ndarray,
    turn: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """``(n,)`` twice: whether turning a hinge by ``turn`` ``(n,)`` [rad] about ``axis``
    ``(n, 3)`` through ``anchor`` ``(n, 3)`` (the keypoints ``moved`` ``(K,)`` carried along)
    moves some limb by :data:`LIMB_MOVE`, and whether it brings the limbs it moves nearer
    ``source``'s."""
    turned = _turn(anchor, axis, turn)
    before, after = np.zeros((2, turn.size))
    any_moved = np.zeros(turn.size, dtype=bool)
    for i, j in limbs:
        if not (moved[i] or moved[j]):
            continue
        a = turned(points[:, i]) if moved[i] else points[:, i]
        b = turned(points[:, j]) if moved[j] else points[:, j]
        u0, u1, s = points[:, j] - points[:, i], b - a, source[:, j] - source[:, i]
        change = _angle(u0, u1)
        counts = change >= LIMB_MOVE
        any_moved |= counts
        before += np.where(counts, _angle(u0, s), 0.0)
        after += np.where(counts, _angle(u1, s), 0.0)
    return any_moved, after < before


def _turned_bends(
    points: np.ndarray,
    source: np.ndarray,
    bends: Sequence[tuple[int, int, int]],
    moved: np.ndarray,
    anchor: np.ndarray,
    axis: np.ndarray,
    turn: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """``(n,)`` twice, as :func:`_turned_limbs` for the joints ``bends`` (:func:`_bends`):
    whether the turn changes some joint's angle by FORCE_TURN / 2 or more, and whether it
    brings those angles nearer the source's (their summed differences fall)."""
    turned = _turn(anchor, axis, turn)
    before, after = np.zeros((2, turn.size))
    bent = np.zeros(turn.size, dtype=bool)
    for i, j, k in bends:
        if not moved[k]:
            continue
        p = [turned(points[:, n]) if moved[n] else points[:, n] for n in (i, j, k)]
        a0 = _angle(points[:, i] - points[:, j], points[:, k] - points[:, j])
        a1 = _angle(p[0] - p[1], p[2] - p[1])
        s = _angle(source[:, i] - source[:, j], source[:, k] - source[:, j])
        counts = np.abs(a1 - a0) >= 0.5 * FORCE_TURN
        bent |= counts
        before += np.where(counts, np.abs(a0 - s), 0.0)
        after += np.where(counts, np.abs(a1 - s), 0.0)
    return bent, after < before


def _angle(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``(n,)`` angles between rows of ``u`` and ``v`` [rad] (0 where either has no length)."""
    nu, nv = np.linalg.norm(u, axis=-1), np.linalg.norm(v, axis=-1)
    cos = np.einsum("ni,ni->n", u, v) / np.maximum(nu * nv, 1e-18)
    return np.where((nu > 1e-9) & (nv > 1e-9), np.arccos(np.clip(cos, -1.0, 1.0)), 0.0)
