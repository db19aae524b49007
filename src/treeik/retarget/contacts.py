"""Foot contacts: the ground from the clip, stance detection with hysteresis, planted feet.

* **Ground.** The robot stands on z = 0. Each contact keypoint's robot point has a planted
  height ``h_k`` (its height above the lowest point of its foot's geoms in the robot's rest
  pose, e.g. 0.062 m for an ankle). The scaled clip is shifted vertically, once per clip, so
  that the lowest stance level of the first contact keypoint of each leg (an ankle: its
  5th-percentile height) lands on its planted height: the ground height comes from the clip,
  not from a constant.
* **Detection** on the shifted keypoints, per keypoint, with hysteresis: a keypoint enters
  contact when it is less than ``height_on`` above its planted height and slower than
  ``speed_on``; it leaves when it rises above ``height_off``, moves faster than ``speed_off``
  or strays ``drift_off`` from where it touched down. The speeds are at the actor's scale:
  multiplied by :func:`speed_factor` of the clip's scale (``ContactSettings.scale_speeds``).
  A break of at most ``bridge_frames`` between two contacts is bridged (one contact, its
  first touchdown kept), then contacts shorter than ``min_frames`` are dropped.
* **Planting.** During a contact the keypoint's target stays where it touched down
  (horizontally) at its planted height; around it, the target blends from and back to the clip
  over ``blend_s`` (a smoothstep), so nothing jumps. A frame whose contact keypoints are all
  down (heel and toe) is *planted*: it aims level (see ``treeik.retarget.pipeline``).
  Contact keypoints never aim below their planted height.
"""

from __future__ import annotations

import itertools
import math
import weakref
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np

from treeik.errors import TreeikError
from treeik.model import RobotModel, placement_stamp
from treeik.retarget.floor import floor_heights
from treeik.tomlio import MAX_MAGNITUDE, check_number
from treeik.trajectories import smoothstep

__all__ = [
    "ContactSettings",
    "clean_runs",
    "detect",
    "ground_shift",
    "hysteresis_blocks",
    "plant",
    "planted_heights",
    "quiet_windows",
    "ramp",
    "runs_of",
    "speed_factor",
]


@dataclass(frozen=True)
class ContactSettings:
    """Thresholds of the contact detection (robot scale) and the planting blend.

    Attributes:
        height_on: a keypoint closer than this to its planted height may enter contact [m].
        height_off: it leaves contact above this [m] (> height_on).
        speed_on: it may enter contact below this speed [m/s].
        speed_off: it leaves contact above this speed [m/s] (> speed_on).
        drift_off: it leaves contact once it is farther than this from where it touched down,
            horizontally [m] (a source foot rolling off its toe, slowly and low).
        min_frames: shorter contacts are ignored.
        bridge_frames: a break of at most this many frames between two contacts of a
            keypoint is bridged. Without it, a source heel that slid past ``drift_off`` and
            touched down again a frame later was planted anew, while the toe on the same
            rigid robot foot stayed held where it had landed: the two held points no longer
            fitted the foot, and the toe drifted 18 mm on CMU 12_01 (3 mm bridged).
        blend_s: blend from and back to the clip around a contact [s].
        percentile: the stance level of a keypoint is this percentile of its height [%].
        scale_speeds: ``speed_on`` and ``speed_off`` are at the actor's scale: :func:`detect`
            multiplies them by :func:`speed_factor` of the clip's scale (robot/actor leg
            length). The clip keeps the actor's timing, so a step scaled 0.33x is 0.33x as
            fast: unscaled, a small robot's feet stayed down longer than the actor's did.
            False: they are at the robot's scale, as set. Heights and ``drift_off`` are at the
            robot's scale always.
    """

    height_on: float = 0.03
    height_off: float = 0.05
    speed_on: float = 0.3
    speed_off: float = 0.6
    drift_off: float = 0.02
    min_frames: int = 3
    bridge_frames: int = 2
    blend_s: float = 0.1
    percentile: float = 5.0
    scale_speeds: bool = True

    def __post_init__(self) -> None:
        # blend_s sizes the blend window (blend_s * fps frames): at most 10 s.
        highs = {"height_on": MAX_MAGNITUDE, "height_off": MAX_MAGNITUDE,
                 "speed_on": MAX_MAGNITUDE, "speed_off": MAX_MAGNITUDE,
                 "drift_off": MAX_MAGNITUDE, "blend_s": 10.0, "percentile": 100.0}  # fmt: skip
        for name, high in highs.items():
            check_number(getattr(self, name), f"contact setting {name}", TreeikError, low=0.0,
                         high=high)  # fmt: skip
        if self.height_off <= self.height_on or self.speed_off <= self.speed_on:
            raise TreeikError(
                "contact settings: height_off must exceed height_on and speed_off speed_on "
                "(the hysteresis band)"
            )
        if not isinstance(self.min_frames, int) or self.min_frames < 1:
            raise TreeikError("contact setting min_frames must be an integer >= 1")
        if not isinstance(self.bridge_frames, int) or self.bridge_frames < 0:
            raise TreeikError("contact setting bridge_frames must be an integer >= 0")
        if not isinstance(self.scale_speeds, bool):
            raise TreeikError("contact setting scale_speeds must be true or false")


def planted_heights(
    model: RobotModel, frames: list[str], points_z: np.ndarray, q_rest: np.ndarray
) -> np.ndarray:
    """Height of each robot point above its foot's sole in the rest pose [m].

    The sole is the exact lowest point of the judged geoms (collision geoms, as
    :mod:`treeik.retarget.quality` judges the floor) of the foot: the frame's body and its
    descendants, from the highest body another of ``frames`` is on. Visual geoms and body
    origins do not count: a visual mesh 17 mm below a Unitree H1's collision spheres left
    its feet floating in every stance frame. A foot without judged geoms counts the lowest of
    the given points as the sole.
    """
    key = (tuple(frames), np.asarray(q_rest, float).tobytes(), placement_stamp(model.mj))
    memo = _SOLES.setdefault(model, {})
    if key not in memo:  # the robot's alone: once per robot and map (a batch's clips share it)
        fh = floor_heights(model, q_rest[None], 1.0, frames, np.ones(len(frames), dtype=bool))
        memo[key] = [(idx, float(fh.foot_lowest[0, f, 2])) for f, idx in
                     enumerate(fh.foot_keypoints)]  # fmt: skip
    out = points_z - float(points_z.min())
    for idx, sole in memo[key]:
        if math.isfinite(sole):
            out[idx] = points_z[idx] - sole
    return out


#: Per robot: (frames, rest pose, :func:`~treeik.model.placement_stamp`) → each foot's contact
#: keypoints and its sole's height in the rest pose [m] (:func:`planted_heights`).
_SOLES: weakref.WeakKeyDictionary[
    RobotModel, dict[tuple[Any, ...], list[tuple[list[int], float]]]
] = weakref.WeakKeyDictionary()


def ground_shift(z: np.ndarray, heights: np.ndarray, percentile: float) -> float:
    """Vertical shift [m] putting the lowest stance level of ``z`` ``(T, C)`` on ``heights``."""
    levels = np.percentile(z, percentile, axis=0)
    return float(np.max(heights - levels))


def detect(
    positions: np.ndarray,
    heights: np.ndarray,
    fps: float,
    s: ContactSettings,
    scale: float = 1.0,
) -> np.ndarray:
    """``(T, C)`` contact flags of keypoint trajectories ``(T, C, 3)`` (module docstring), at
    the robot's scale; ``scale``: the clip's (robot/actor), applied to the speeds when
    ``s.scale_speeds``."""
    T, C, _ = positions.shape
    enter, leave = _tests(positions, heights, fps, s, scale)
    on = np.zeros((T, C), dtype=bool)
    for c in range(C):
        _hysteresis(on[:, c], positions[:, c, :2], enter[:, c], leave[:, c], s.drift_off)
    for c in range(C):
        clean_runs(on[:, c], s)
    return on


def hysteresis_blocks(
    read: Callable[[int, int], np.ndarray],
    T: int,
    height: float,
    fps: float,
    s: ContactSettings,
    scale: float,
    block: int,
) -> Iterator[tuple[int, np.ndarray]]:
    """:func:`detect`'s flags of one keypoint before :func:`clean_runs`, ``block`` frames at a
    time (bounded memory over a long clip): ``read(lo, hi)`` its ``(hi - lo, 3)`` trajectory;
    yields each block's first frame and flags. The same flags as the whole trajectory's: a
    block reads a frame more each side (the speeds' central differences) and a contact open
    at its last frame carries on from its touchdown point into the next."""
    held = None
    for lo in range(0, T, block):
        hi = min(T, lo + block)
        a = max(0, lo - 1)
        p = read(a, min(T, hi + 1))[:, None]
        enter, leave = _tests(p, np.array([height]), fps, s, scale)
        i = slice(lo - a, hi - a)
        on = np.zeros(hi - lo, dtype=bool)
        held = _hysteresis(on, p[i, 0, :2], enter[i, 0], leave[i, 0], s.drift_off, held)
        yield lo, on


def _tests(
    positions: np.ndarray, heights: np.ndarray, fps: float, s: ContactSettings, scale: float
) -> tuple[np.ndarray, np.ndarray]:
    """``(T, C)`` the frames that may enter contact and those that must leave it."""
    scale = check_number(scale, "contact scale", TreeikError, low=0.0, high=MAX_MAGNITUDE,
                         strict=True)  # fmt: skip
    k = speed_factor(scale) if s.scale_speeds else 1.0
    speed_on, speed_off = k * s.speed_on, k * s.speed_off
    T, C, _ = positions.shape
    if T > 1:
        vel = np.gradient(positions, 1.0 / fps, axis=0)
        speed = np.linalg.norm(vel, axis=-1)
    else:
        speed = np.zeros((T, C))
    above = positions[..., 2] - heights[None]
    # The height and speed tests of every frame at once; then per keypoint, contact by
    # contact: the first frame that may enter, then the first after it that leaves (those
    # tests, or the drift from the touchdown point). The same flags as a frame-by-frame
    # state machine, in a few array calls per contact instead of a dozen per frame (19 ms
    # for 4 keypoints over 1,201 frames).
    enter = (above < s.height_on) & (speed < speed_on)
    leave = (above > s.height_off) | (speed > speed_off)
    return enter, leave


def clean_runs(on: np.ndarray, s: ContactSettings) -> None:
    """Bridge the breaks of at most ``s.bridge_frames`` between the contacts ``on`` ``(T,)``
    (one keypoint's, in place), then drop those shorter than ``s.min_frames``. A stretch cut
    where ``on`` is False ``s.bridge_frames + 1`` frames each side (:func:`quiet_windows`) is
    cleaned as the whole."""
    runs = runs_of(on)
    for (_, end), (start, _) in itertools.pairwise(runs):
        if start - end <= s.bridge_frames:
            on[end:start] = True
    for a, b in runs_of(on):
        if b - a < s.min_frames:
            on[a:b] = False


def quiet_windows(
    read: Callable[[int, int], np.ndarray], T: int, size: int, reach: int
) -> Iterator[tuple[int, int]]:
    """``[lo, hi)`` windows tiling ``[0, T)``, each ``size`` frames or more (a long contact
    makes one longer; the last is what is left), cut only at a frame ``t`` with no True flag
    in ``[t - reach, t + reach)``: ``read(lo, hi)`` the ``(hi - lo,)`` flags. What reaches
    ``reach`` frames from a contact (its blends) stays inside its window, so a per-window
    :func:`plant` or :func:`clean_runs` is the whole clip's. A cut is looked for ``size``
    frames on, and no nearer than ``reach`` (what is read for it is after the last window: it
    may be cleaned in place before the next cut is looked for)."""
    lo, size = 0, max(size, reach)
    while lo < T:
        hi, t = T, lo + size
        while t < T:  # the first quiet frame from t on, size frames searched at a time
            a, b = max(0, t - reach), min(T, t + size + reach)
            n = np.concatenate([[0], np.cumsum(read(a, b))])
            ts = np.arange(t, min(T, t + size))
            quiet = n[np.minimum(ts + reach, T) - a] == n[np.maximum(ts - reach, 0) - a]
            if quiet.any():
                hi = int(ts[np.argmax(quiet)])
                break
            t += size
        yield lo, hi
        lo = hi


def speed_factor(scale: float) -> float:
    """What :func:`detect` multiplies the speed thresholds by at the clip's ``scale``:
    ``min(1, sqrt(scale))``. Froude similarity (v ~ sqrt(g L)): the same gait on legs ``scale``
    as long is ``sqrt(scale)`` as fast. On the hop clip over 10 robots, ``scale`` itself kept
    ToddlerBot's (0.33x) feet up too long (non-floating 96.3 %, non-skating 91.1 %); on robots
    larger than the actor (H1 1.16x, H1-2 1.12x) a factor above 1 planted faster feet
    (non-skating 95.3 -> 94.6 % on H1-2). Measured 24 Dec 2026, docs/retargeting.md."""
    return min(1.0, math.sqrt(scale))


def _hysteresis(
    on: np.ndarray,
    xy: np.ndarray,
    enter: np.ndarray,
    leave: np.ndarray,
    drift_off: float,
    held: np.ndarray | None = None,
) -> np.ndarray | None:
    """Set ``on`` ``(T,)`` over each contact of one keypoint: from a frame that may ``enter``
    to the first after it that must ``leave`` or strays ``drift_off`` [m] from the touchdown
    point ``xy`` ``(T, 2)``; that frame is out of contact and cannot enter. ``held``: the
    touchdown point of a contact open before the first frame (a block of a longer clip);
    returns that of one still open at the last frame (else None)."""
    T, t = on.shape[0], 0
    # The first frame at or after each frame that may enter, and that must leave (T: none).
    next_enter, next_leave = _next_true(enter).tolist(), _next_true(leave).tolist()
    if held is not None:  # the open contact carries on to its first frame out
        t = _first(lambda lo, hi: np.linalg.norm(xy[lo:hi] - held, axis=-1) > drift_off, 0,
                   next_leave[0])  # fmt: skip
        on[:t] = True
        if t == T:
            return held
        t += 1
    while t < T:
        a = next_enter[t]  # touchdown: held from here
        if a == T:
            return None
        # The first frame out of contact: the next that must leave, or an earlier one that
        # strays (its drift looked for before that frame only).
        b = _first(
            lambda lo, hi, a=a: np.linalg.norm(xy[lo:hi] - xy[a], axis=-1) > drift_off,
            a + 1,
            next_leave[a + 1],
        )
        on[a:b] = True
        if b == T:
            return xy[a].copy()
        t = b + 1
    return None


def _next_true(flags: np.ndarray) -> np.ndarray:
    """``(T + 1,)``: the first index at or after each of ``flags`` ``(T,)`` that is True (T where
    none is, and at T)."""
    T = flags.shape[0]
    at = np.where(flags, np.arange(T), T)
    return np.append(np.minimum.accumulate(at[::-1])[::-1], T)


def _first(test: Callable[[int, int], np.ndarray], start: int, stop: int) -> int:
    """The first frame in ``[start, stop)`` where ``test(lo, hi)`` (flags of frames ``lo`` to
    ``hi``) holds, else ``stop``. Windows double from 64 frames: a search costs about the
    frames it passes, so an hour's clip stays linear."""
    lo, n = start, 64
    while lo < stop:
        hi = min(stop, lo + n)
        hit = np.flatnonzero(test(lo, hi))
        if hit.size:
            return lo + int(hit[0])
        lo, n = hi, 2 * n
    return stop


def runs_of(flags: np.ndarray) -> list[tuple[int, int]]:
    """``[start, end)`` of each run of True."""
    d = np.diff(np.concatenate([[0], flags.astype(np.int8), [0]]))
    return list(zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1), strict=False))


def _smoothstep(n: int) -> np.ndarray:
    return smoothstep(np.arange(1, n + 1) / (n + 1))


def plant(
    positions: np.ndarray,
    contacts: np.ndarray,
    heights: np.ndarray,
    fps: float,
    blend_s: float,
) -> np.ndarray:
    """Contact keypoints' targets ``(T, C, 3)``: held during contact, blended around it."""
    T = positions.shape[0]
    out = positions.copy()
    n = max(1, round(blend_s * fps))
    w = _smoothstep(n)  # 0 → 1
    for c in range(positions.shape[1]):
        offset = np.zeros((T, 3))
        weight = np.zeros(T)
        runs = runs_of(contacts[:, c])
        for a, b in runs:
            held = np.array([positions[a, c, 0], positions[a, c, 1], heights[c]])
            offset[a:b] = held - positions[a:b, c]
            weight[a:b] = 1.0
            # Into the contact: blend toward the touchdown offset; out of it, away from the
            # lift-off offset. Overlapping blends keep the stronger weight.
            # (each blend's frames at once: the same assignments as frame by frame)
            lo = max(0, a - n)
            _stronger(offset[lo:a], weight[lo:a], w[n - (a - lo) :], held - positions[a, c])
            hi = min(T, b + n)
            _stronger(offset[b:hi], weight[b:hi], w[::-1][: hi - b], held - positions[b - 1, c])
        # Two contacts closer than both blends: the offset goes from the first's lift-off one
        # to the second's touchdown one across the gap, fully applied. Switching to the
        # stronger blend's offset moved the target 56 mm in one frame (a generated humanoid's
        # ankle, two contacts 4 frames apart), and its knee reversed at 12.8 rad/s.
        for (_, b), (a, _) in itertools.pairwise(runs):
            if a - b >= 2 * n:
                continue
            x = smoothstep(np.arange(1, a - b + 1) / (a - b + 1))[:, None]
            off_b, off_a = offset[b - 1], offset[a]
            offset[b:a] = (1.0 - x) * off_b + x * off_a
            weight[b:a] = 1.0
        out[:, c] += weight[:, None] * offset * (weight[:, None] > 0)
        # During contact the offset is exact (held - position): no weight blur there.
        out[:, c, 2] = np.maximum(out[:, c, 2], heights[c])
    return out


def ramp(flags: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Weights ``(T,)``: 1 on the True runs of ``flags``, a smoothstep over ``n`` frames into and
    out of each run, 0 elsewhere; and ``(T,)`` the index of the run frame each weight comes from
    (the run's first frame before it, its last after it; -1 where the weight is 0)."""
    T = flags.shape[0]
    weight = np.zeros(T)
    source = np.full(T, -1, dtype=int)
    w = _smoothstep(max(1, n))
    down = w[::-1]
    for a, b in runs_of(flags):
        weight[a:b] = 1.0
        source[a:b] = np.arange(a, b)
        # Into the run (frames a - 1, a - 2, ...) and out of it: each side's frames at once.
        lo = max(0, a - len(w))
        _stronger(source[lo:a], weight[lo:a], down[: a - lo][::-1], a)
        hi = min(T, b + len(w))
        _stronger(source[b:hi], weight[b:hi], down[: hi - b], b - 1)
    return weight, source


def _stronger(value: np.ndarray, weight: np.ndarray, w: np.ndarray, v: np.ndarray | int) -> None:
    """Where ``w`` exceeds ``weight`` (views of a blend's frames), ``weight`` becomes ``w`` and
    ``value`` becomes ``v``: overlapping blends keep the stronger."""
    up = w > weight
    weight[up] = w[up]
    value[up] = v
