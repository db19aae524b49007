"""The planted feet turned into their legs' reach (:func:`planted_in_reach`): each contact's
toe targets turned about the vertical through the ankle's by one angle, so the toe's azimuth
off the knee's plane comes within what the ankle's rolls reach; a block of whole contacts at a
time (bounded memory on a streamed clip's plan). Used by :mod:`treeik.retarget.prepare` and
:mod:`treeik.retarget.stream_plan`; :func:`knee_azimuth` and :func:`toe_azimuth` also by
:mod:`treeik.retarget.targets` (the swinging feet)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import replace

import numpy as np

from treeik.retarget.align import AnkleChain
from treeik.retarget.ankle_fit import ANKLE_CLEAR_SHARE, ANKLE_EASE_SHARE, rolls
from treeik.retarget.contacts import ramp, runs_of
from treeik.rotations import axis_angle_to_matrix

__all__ = ["KNEE_PLANE_BEND", "knee_azimuth", "planted_in_reach", "toe_azimuth"]


#: [rad]: a knee bent less than this (hip, knee and ankle targets) fixes its leg's plane only
#: in part (:func:`knee_azimuth`; the swinging feet's toes too): a straight leg turns about
#: itself at the hip.
KNEE_PLANE_BEND = math.radians(15.0)


def knee_azimuth(
    c: AnkleChain, positions: np.ndarray, toe: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``(T,)`` the toe target's azimuth about the shin (ankle → knee target) off the leg's
    plane (hip, knee, ankle targets) [rad], how far the knee's bend fixes that plane (0 to 1:
    its sine over :data:`KNEE_PLANE_BEND`'s), ``(T, 3)`` the shin's unit direction, and
    ``(T,)`` whether the toe is ahead of the shin (the azimuth means something)."""
    a, k, h = positions[:, c.ankle], positions[:, c.knee], positions[:, c.hip]
    shin, thigh = k - a, k - h
    ls, lt = np.linalg.norm(shin, axis=-1), np.linalg.norm(thigh, axis=-1)
    u = shin / np.maximum(ls, 1e-12)[:, None]
    n = _cross(thigh, a - k)  # the knee's axis, |n| = |thigh| |shin| sin(bend)
    ln = np.linalg.norm(n, axis=-1)  # once for both
    sin_bend = ln / np.maximum(ls * lt, 1e-12)
    n /= np.maximum(ln, 1e-12)[:, None]
    e = _cross(n, u)  # forward in the leg's plane (a knee bent forward)
    d = positions[:, toe] - a
    forward = np.einsum("ti,ti->t", d, e)
    psi = np.arctan2(np.einsum("ti,ti->t", d, n), forward)
    return psi, np.minimum(1.0, sin_bend / math.sin(KNEE_PLANE_BEND)), u, forward > 0


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``np.cross`` of ``(n, 3)`` rows: its products and differences in its order (the same
    bits), without its axis moves and copies (~3x its time on a contact's ~60 frames)."""
    out = np.empty(a.shape)
    for k, i, j in ((0, 1, 2), (1, 2, 0), (2, 0, 1)):
        np.multiply(a[:, i], b[:, j], out=out[:, k])
        out[:, k] -= a[:, j] * b[:, i]
    return out


def planted_in_reach(
    ankles: Sequence[AnkleChain],
    positions: np.ndarray,
    flags: np.ndarray,
    blend: int,
    columns: Sequence[int] | None = None,
) -> None:
    """Turn each planted foot's points but the ankle about the vertical through the ankle's
    target where all are first down in the contact (the frames any is down, faded in and out
    over ``blend`` frames), by one angle per stretch its toes are down (:func:`_toe_turns`),
    so the toe target's median azimuth off the knee's plane (:func:`knee_azimuth`), if out of
    what the ankle's rolls reach (:func:`toe_azimuth`), comes onto it (:func:`_contact_turn`).

    ``positions`` ``(T, K, 3)``: the contact keypoints planted, the others scaled (before
    :func:`~treeik.retarget.targets.bend_knee`, which then bends the knees toward the turned
    toes): the whole clip's, so a streamed chunk's contacts are turned as the whole clip's
    are, a block of whole contacts at a time (:data:`REACH_BLOCK_FRAMES`). ``columns``: the
    keypoints ``positions`` and ``flags`` ``(T, K)`` hold, in their order (None: all).

    The robot's foot lies in its knee's plane but for its rolls' small turn of the toe; the
    actor's planted foot turns out of it by 10-15° (median; an H1-2's ±15° rolls reach ~4°),
    and the planted toe held the rolls on their stops through most of each stance. A planted
    point stays still while down (non-skating): a toe down while its heel lifts too.
    """
    if columns is not None:
        at = {k: i for i, k in enumerate(columns)}
        ankles = [
            replace(c, ankle=at[c.ankle], knee=at[c.knee], hip=at[c.hip],
                    foot=tuple(at[i] for i in c.foot))
            for c in ankles if {c.ankle, c.knee, c.hip, *c.foot} <= at.keys()
        ]  # fmt: skip
    for c in ankles:
        toes = [i for i in c.foot if i != c.ankle]
        # A foot without a roll has its heading from the hip's yaw alone: the toe onto the
        # source's knee plane asked more of it (an H1's right hip yaw on its stop 23 -> 26 %).
        if c.hip < 0 or not toes or np.linalg.norm(c.toe) < 1e-9 or not rolls(c).any():
            continue
        down = flags[:, list(c.foot)].any(axis=1)
        contacts = runs_of(down)
        aim = toe_azimuth(c)  # the chain's own: once, not per contact
        first = 0
        for i, (_, b) in enumerate(contacts):
            if i + 1 == len(contacts) or b - contacts[first][0] >= REACH_BLOCK_FRAMES:
                _turn_block(c, positions, flags, down, contacts[first : i + 1], blend, aim)
                first = i + 1


#: Frames of whole contacts :func:`planted_in_reach` turns at a time (its working set, with
#: their blends' frames; a longer contact is a block of its own): on the whole clip's columns
#: the call held a copy of every turned frame (229 MB of the streamed hour's plan).
REACH_BLOCK_FRAMES = 4096


def _turn_block(
    c: AnkleChain,
    positions: np.ndarray,
    flags: np.ndarray,
    down: np.ndarray,
    runs: list[tuple[int, int]],
    blend: int,
    aim: tuple[float, float],
) -> None:
    """Turn the contacts ``runs`` (``[start, end)`` of the runs of ``down`` ``(T,)``: a foot
    point down) and the frames their blends reach, in place (:func:`planted_in_reach`;
    ``aim``: :func:`toe_azimuth` of ``c``).

    A contact's turn reads its own frames only, and a frame is moved by the one contact its
    blend weight comes from, so blocks of whole contacts give the whole clip's result: a frame
    between two blocks is left to the block of its contact, and the ramp, read on ``n`` frames
    more each side, is the whole clip's on the frames a block moves."""
    toes = [i for i in c.foot if i != c.ankle]
    T, n = positions.shape[0], max(1, blend)  # n: the frames a ramp reaches past its run
    a0, b0 = runs[0][0], runs[-1][1]
    lo, hi, r = max(0, a0 - n), min(T, b0 + n), max(0, a0 - 2 * n)
    weight, source = ramp(down[r : min(T, hi + n)], blend)
    weight, source = weight[lo - r : hi - r], source[lo - r : hi - r] + r
    p = positions[a0:b0]
    _, share, _, ahead = knee_azimuth(c, p, toes[-1])
    all_down = flags[a0:b0, list(c.foot)].all(axis=1) & ahead & (share > 0)
    turn, anchor = np.zeros(b0 - a0), p[:, c.ankle].copy()
    for a, b in ((a - a0, b - a0) for a, b in runs):
        ts = np.arange(a, b)[all_down[a:b]]
        anchor[a:b] = p[ts[0] if ts.size else a, c.ankle]
        on = np.stack([all_down[a:b], flags[a0 + a : a0 + b, toes].any(axis=1)])
        turn[a:b] = _toe_turns(c, p[a:b], toes[-1], share[a:b], on, blend, anchor[a:b], aim)
    t = np.flatnonzero((weight > 0) & (source >= a0) & (source < b0))  # this block's frames
    s = source[t] - a0
    turned = positions[lo + t]
    _turn_about_z(turned, c, weight[t] * turn[s], anchor[s])
    positions[lo + t] = turned


def _toe_turns(
    c: AnkleChain, p: np.ndarray, toe: int, share: np.ndarray, on: np.ndarray, least: int,
    anchor: np.ndarray, aim: tuple[float, float],
) -> np.ndarray:  # fmt: skip
    """``(n,)`` a contact's turns [rad] about ``anchor`` ``(n, 3)`` (:func:`_contact_turn` to
    ``aim``, :func:`toe_azimuth`'s (psi0, reach), by
    the knee's mean ``share`` of fixing the plane: a straight leg turns its foot with the
    hip's yaw; :func:`_foot_length_kept`): one per stretch its toes are down (``on[1]``) with
    ``least`` frames all down (``on[0]``), eased between while they are up (else one from all
    its frames all down). A toe landing again with its heel held lands where the actor's foot
    turned to (T1's left: 34° round); a few frames do not fix a heading (a T1's toe pivot, 6:
    its right hip yaw chattered 3 frames, hop clip)."""
    psi0, reach = aim
    runs = np.flatnonzero(np.diff(np.concatenate([[0], on[1].astype(int), [0]])))
    ok = [(a, b) for a, b in zip(runs[::2], runs[1::2], strict=True) if on[0, a:b].sum() >= least]
    at: list[int] = []
    value: list[float] = []
    for a, b in ok or [(0, p.shape[0])]:
        ts = np.arange(a, b)[on[0, a:b]]
        x = 0.0
        if ts.size:
            x = _contact_turn(c, p[ts], toe, share[ts], psi0, reach) * share[ts].mean()
            if x != 0.0:  # no turn keeps the foot's length (most of a walk's contacts)
                x = _foot_length_kept(c, p[ts], toe, anchor[ts], x)
        at, value = [*at, a, b - 1], [*value, x, x]
    return np.interp(np.arange(p.shape[0]), at, value)


#: Iterations of :func:`_contact_turn`: a turn about the vertical turns the toe about the
#: leaned shin by not quite as much (the 30°-bent leg of the tests: 1.1° off after one).
CONTACT_TURN_STEPS = 3


def _contact_turn(
    c: AnkleChain, positions: np.ndarray, toe: int, share: np.ndarray, psi0: float, reach: float
) -> float:
    """The one turn about the vertical [rad] of frames ``positions`` ``(n, K, 3)``: 0 while
    the toe target's median azimuth off the knee's plane (weighed by ``share``) is within the
    rolls' ``reach`` of ``psi0``, else the turn that brings that median onto ``psi0``, where
    the rolls have their whole reach either side for the plane's sway over the stance (the
    edge of the reach instead left the H1-2's forced share 0.5 points higher and its
    non-skating 2.1 points lower on the hop clip)."""
    turn = 0.0
    for step in range(CONTACT_TURN_STEPS):
        p = positions.copy()
        _turn_about_z(p, c, np.full(p.shape[0], turn), p[:, c.ankle])
        off = _weighted_median(knee_azimuth(c, p, toe)[0] - psi0, share)
        if step == 0 and abs(off) <= reach:
            return 0.0
        turn -= off
    return turn


#: [m]: a planted toe's turn changes its target's distance from the ankle's by at most this
#: on the frames its foot is all down (:func:`_foot_length_kept`).
PLANTED_STRETCH_M = 0.005


def _foot_length_kept(
    c: AnkleChain, p: np.ndarray, toe: int, anchor: np.ndarray, turn: float
) -> float:
    """``turn`` [rad] of the toe's target about the vertical through ``anchor`` ``(n, 3)``, or
    less, so its distance from the ankle's changes by at most :data:`PLANTED_STRETCH_M` on
    the frames ``p`` ``(n, K, 3)`` (a stretch's all down; scaled down, at most
    :data:`CONTACT_TURN_STEPS` times).
    The robot's foot does not stretch: where the heel moves while the toe is held (a pivot on
    the toe) a turn about one point changes that distance, and the QP split the difference by
    pressing the toe into the floor and sliding it (a Unitree G1's left foot, hop clip frames
    184-254: the heel 18 cm round, turned -10.9°, the toe 19 mm farther; 17.5 mm into the
    floor and 4.2 % skating after two sole passes, four passes; now -2.9°, two)."""
    length = np.linalg.norm(p[:, toe] - p[:, c.ankle], axis=1)
    for _ in range(CONTACT_TURN_STEPS):
        q = p.copy()
        _turn_about_z(q, c, np.full(p.shape[0], turn), anchor)
        most = np.abs(np.linalg.norm(q[:, toe] - q[:, c.ankle], axis=1) - length).max(initial=0)
        if most <= PLANTED_STRETCH_M:
            break
        turn *= PLANTED_STRETCH_M / most
    return turn


def _turn_about_z(
    positions: np.ndarray, c: AnkleChain, angle: np.ndarray, anchor: np.ndarray
) -> None:
    """Turn the foot's points but the ankle in ``positions`` ``(n, K, 3)`` about the vertical
    through ``anchor`` ``(n, 3)`` by ``angle`` ``(n,)`` [rad]."""
    if not angle.any():  # no turn (most contacts of a walk): the same numbers, no matrices
        # Rodrigues' matrix at 0 is the identity exactly, and its product with d is d exactly
        # (its other terms are zeros), so each point is anchor + (point - anchor), as below.
        for i in c.foot:
            if i != c.ankle:
                positions[:, i] = anchor + (positions[:, i] - anchor)
        return
    R = axis_angle_to_matrix(np.array([0.0, 0.0, 1.0]), angle)
    for i in c.foot:
        if i != c.ankle:
            positions[:, i] = anchor + np.einsum("tij,tj->ti", R, positions[:, i] - anchor)


def _weighted_median(x: np.ndarray, w: np.ndarray) -> float:
    """The median of ``x`` ``(n,)`` with weights ``w`` ``(n,)`` (> 0)."""
    order = np.argsort(x)
    cum = np.cumsum(w[order])
    return float(x[order][np.searchsorted(cum, 0.5 * cum[-1])])


def toe_azimuth(c: AnkleChain) -> tuple[float, float]:
    """The rest toe's azimuth about the shin off the plane of the ankle's first hinge that is
    neither a roll nor a turn about the shin (a pitch: the knee's plane) [rad], and how far
    the rolls turn it from there (their range less the clearance and ease of
    :func:`~treeik.retarget.ankle_fit.reach_turn`, on the toe's lever below their axes) [rad]."""
    t = c.rest_rotation @ c.toe
    roll = rolls(c)
    pitch = c.unit_axes[~roll & (np.abs(c.unit_axes @ c.shin) < math.sqrt(0.5))]
    psi0 = 0.0
    if pitch.shape[0]:
        n = pitch[0]
        e = np.cross(n, c.shin)
        n, e = (n, e) if e @ t >= 0 else (-n, -e)
        psi0 = math.atan2(float(n @ t), float(e @ t))
    along = t - c.shin * float(c.shin @ t)
    reach = 0.0
    for axis, lo, hi in zip(c.axes[roll], c.low[roll], c.high[roll], strict=True):
        k = axis / np.linalg.norm(axis)
        span = hi - lo if np.isfinite(hi - lo) else 0.0
        keep = (ANKLE_CLEAR_SHARE + ANKLE_EASE_SHARE) * span
        turn = min(-lo, hi) - keep if span > 0 else 0.5 * math.pi
        lever = float(np.linalg.norm(t - k * float(k @ t)))
        side = lever * math.sin(min(max(turn, 0.0), 0.5 * math.pi))
        reach = max(reach, math.atan2(side, float(np.linalg.norm(along))))
    return psi0, reach
