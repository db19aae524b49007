"""Chatter repaired where it happens: each reversal of the solved clip flattened locally.

Chatter is a hinge reversing faster than 5 rad/s both ways within 3 frames
(:func:`treeik.retarget.quality.chatter_flags`, the figure's own definition). After the sole
passes what is left is a foot's quick step up and down (a ToddlerBot's knee, its swing foot
lifted 3 cm and set down again within 8 frames), a hinge turned fast about a straight leg (the
bundled humanoid's hip yaw) or the source's own snap (a Kuavo S45's hip); every lever that
lowered the sole passes' lift everywhere cost non-skating. So each run of chatter frames of
the final trajectory, widened by :data:`PADS` frames each side, has the hinges that reverse
there edited, nothing else (the other joints and the floating base keep their motion, so a
foot the other leg stands on stays put), else their limbs, or, as the last resort, the whole
robot slowed:

* **clipped**: the hinge's extreme values inside the window cut at a level, a share
  :data:`CLIP_STEPS` of the way from its extreme to the nearer of the values just outside
  (the turn becomes a short hold: no fast step within 3 frames of one the other way), the
  smallest share that works;
* else **retimed**: each step within 3 frames after a fast step the other way held just under
  the chatter speed, the rest carried on to the next steps (at most the hinge's speed limit a
  step; the turn's second half delayed), or the same backward in time (its first half
  advanced): a lowered speed limit where the reversal is, the motion caught up within the
  window (a ToddlerBot's ankle roll lifting its foot off the floor, where a clip or a
  smoothing skated the foot);
* else **smoothed**: a ``[1/4, 1/2, 1/4]`` pass over the window, the frames just outside held,
  repeated up to :data:`MAX_SMOOTHING` times;
* else **blended**: every hinge of the reversing hinges' limbs (a knee's leg from the hip
  down, :func:`_limb_masks`) moved a share :data:`CLIP_STEPS` of the way to the straight line
  between its values just outside the window, the smallest share that works: a foot's quick
  step up and down made lower with the hip, knee and ankle together, so the foot keeps its
  place under the hip (a Booster T1's knee with collision off, its foot lifted 36 mm and set
  down within 8 frames: a clip, retime or smoothing of the knee alone slid the foot sideways
  where it was near the floor, a skating frame);
* else **slowed**: the whole robot (every joint and the floating base) resampled along a
  time warp that dwells at the turn, its steps ``1 - dwell * exp(-((t - turn) / width)²)``
  frames (:data:`SLOW_DWELLS`, :data:`SLOW_WIDTHS`) scaled to end on the window's last frame:
  the poses the clip passes through, slower at the turn and faster around it (generated-1's
  knee in a push-off straightened and bent again as the toe leaves the floor, the source's
  own motion: a retime or a clip of the knee alone slid the toe along the floor).

An edit is kept only if the window then has no chatter (or, failing that, less), the floor
figures of its frames are no worse (frames below the floor, feet floating or skating, hinges
in the outer bands of their ranges, self-penetrating frames) and every step stays within the
DoFs' speed limits; a window no edit repairs is tried again twice as wide, up to 8 frames
each side (on the clip as the narrower windows left it: a clip that took a reversal to one
side can be retimed next), then as the run's own frames alone (T1's step: the frames where
the foot is up, its frames near the floor, 1 cm above it where the source has it down, kept
as they were). Every edited value lies between values the hinge takes in the window or just
outside it (a slowed frame between two consecutive frames), so the joint limits hold.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from typing import Any

import mujoco
import numpy as np

from treeik.model import RobotModel
from treeik.retarget.floor import floor_heights
from treeik.retarget.quality import (
    CHATTER_FRAMES,
    CHATTER_SPEED,
    chatter_flags,
    clip_kinematics,
    clip_poses,
    frame_faults,
    limit_band_flags,
)
from treeik.retarget.sole_windows import velocities
from treeik.rotations import slerp

__all__ = [
    "CLIP_STEPS",
    "MAX_SMOOTHING",
    "PADS",
    "REPAIR_METRICS",
    "SLOW_DWELLS",
    "SLOW_WIDTHS",
    "ChatterRepair",
    "chatter_windows",
    "repair_chatter",
    "repair_metrics",
]

#: Frames a chatter run is widened by, each side, in turn: a window no edit repairs is tried
#: again twice as wide, then as the run's own frames (0: a foot's quick step edited only in
#: the air, its frames near the floor kept).
PADS = (2, 4, 8, 0)
#: Shares of the way from a hinge's extreme to the values outside the window that the clip
#: tries, smallest first.
CLIP_STEPS = np.linspace(0.05, 1.0, 20)
#: Smoothing passes tried per window, at most.
MAX_SMOOTHING = 12
#: How much of a frame's step the slowed clip's step at the turn leaves out, tried in order.
SLOW_DWELLS = (0.5, 0.7, 0.85)
#: The widths [frames] of the slowed clip's dwell, tried in order for each dwell.
SLOW_WIDTHS = (1.0, 2.0, 3.0)
#: The metrics.json keys that say what the repair did (:func:`repair_metrics`).
REPAIR_METRICS = ("chatter_repaired_windows", "chatter_frames_unrepaired")


def chatter_windows(flags: np.ndarray, pad: int) -> list[tuple[int, int]]:
    """``[(a, b), ...]``: each run of True frames of ``flags`` ``(T,)`` widened by ``pad``
    frames each side within ``1 .. T - 1`` (frame 0 and the last frame held), runs that then
    overlap or touch merged."""
    T = flags.shape[0]
    out: list[tuple[int, int]] = []
    d = np.diff(np.concatenate([[0], flags.astype(np.int8), [0]]))
    for a, b in zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1), strict=True):
        a, b = max(1, int(a) - pad), min(T - 1, int(b) + pad)
        if a >= b:
            continue
        if out and a <= out[-1][1]:
            out[-1] = (out[-1][0], max(out[-1][1], b))
        else:
            out.append((a, b))
    return out


@dataclass(frozen=True)
class ChatterRepair:
    """What :func:`repair_chatter` did to a clip: the windows it edited, ``[(a, b), ...]``
    (frames ``a .. b - 1``, in the order edited: a window tried again wider counts again), and
    the chatter frames ``(T,)`` of the clip it was given (:func:`chatter_flags`, any hinge)."""

    windows: list[tuple[int, int]]
    unrepaired: np.ndarray

    def counts(self, a: int = 0, b: int | None = None) -> dict[str, int]:
        """The metrics of frames ``a .. b - 1`` (a streamed chunk's; default all):
        ``chatter_repaired_windows``, the edited windows starting there, and
        ``chatter_frames_unrepaired``, the chatter frames there before the repair."""
        b = self.unrepaired.shape[0] if b is None else b
        return {
            "chatter_repaired_windows": sum(a <= w[0] < b for w in self.windows),
            "chatter_frames_unrepaired": int(self.unrepaired[a:b].sum()),
        }


def repair_metrics(counts: Sequence[dict[str, int] | None], chatter_frames: int) -> dict[str, Any]:
    """metrics.json's ``chatter_repaired_windows`` and ``chatter_frames_unrepaired`` of a clip
    from its parts' :meth:`ChatterRepair.counts` (one for a whole clip, a streamed clip's
    chunks), None where the repair did not run (off, or no sole passes): then the windows are
    ``None`` (null) and the chatter before the repair is the clip's ``chatter_frames``."""
    if not counts or any(c is None for c in counts):
        return {"chatter_repaired_windows": None, "chatter_frames_unrepaired": chatter_frames}
    return {k: sum(c[k] for c in counts if c is not None) for k in REPAIR_METRICS}


def repair_chatter(
    robot: RobotModel,
    qpos: np.ndarray,
    fps: float,
    frames: Sequence[str],
    is_contact: np.ndarray,
    contacts: np.ndarray,
    speed: np.ndarray,
) -> tuple[np.ndarray, ChatterRepair]:
    """``qpos`` ``(T, nq)`` with its chatter smoothed out where that costs no figure (module
    docstring), and what was changed (:class:`ChatterRepair`).

    Args:
        robot: the robot the clip was solved on.
        qpos: ``(T, nq)`` the solved clip.
        fps: frames per second.
        frames: ``(K,)`` robot frame of each keypoint.
        is_contact: ``(K,)`` contact (foot) keypoints.
        contacts: ``(T, K)`` the detected contacts the floor figures read.
        speed: ``(nv,)`` each DoF's speed limit [rad]/[s] or [m]/[s].
    """
    mj = robot.mj
    hinge = np.flatnonzero(mj.jnt_type == mujoco.mjtJoint.mjJNT_HINGE)
    if qpos.shape[0] < 3 or not hinge.size:
        return qpos, ChatterRepair([], np.zeros(qpos.shape[0], dtype=bool))
    cols = mj.jnt_qposadr[hinge]
    judge = _Judge(robot, fps, frames, is_contact, contacts, speed)
    out, done = qpos.copy(), []
    flags = unrepaired = chatter_flags(qpos[:, cols], fps).any(axis=1)
    for pad in PADS:
        if not flags.any():
            break
        for a, b in chatter_windows(flags, pad):
            trial = _repaired(out, a, b, cols, judge)
            if trial is not None:
                out[a:b] = trial
                done.append((a, b))
        flags = chatter_flags(out[:, cols], fps).any(axis=1)
    return out, ChatterRepair(done, unrepaired)


def _limb_masks(robot: RobotModel) -> np.ndarray:
    """``(H, H)``: row ``h`` marks the hinges (in joint order) of hinge ``h``'s limb: every hinge
    below the body where its chain leaves the robot's trunk (the highest body on its way up
    whose parent is the world, carries a free joint or has more than one child with hinges
    below it), so a knee's limb is its leg from the hip down, an elbow's its arm."""
    mj = robot.mj
    hinge = np.flatnonzero(mj.jnt_type == mujoco.mjtJoint.mjJNT_HINGE)
    parent = mj.body_parentid
    below = np.zeros(mj.nbody, dtype=int)  # hinges in each body's subtree
    np.add.at(below, mj.jnt_bodyid[hinge], 1)
    for b in range(mj.nbody - 1, 0, -1):  # a parent's index is below its children's
        below[parent[b]] += below[b]
    free = np.zeros(mj.nbody, dtype=bool)
    free[mj.jnt_bodyid[mj.jnt_type == mujoco.mjtJoint.mjJNT_FREE]] = True
    branches = np.zeros(mj.nbody, dtype=int)  # children with hinges below them
    np.add.at(branches, parent[1:], below[1:] > 0)
    top = np.arange(mj.nbody)
    for b in range(1, mj.nbody):  # parents first: a child's top is its parent's, or itself
        p = parent[b]
        top[b] = top[p] if p and not free[p] and branches[p] == 1 else b
    root = top[mj.jnt_bodyid[hinge]]  # each hinge's limb root
    inside = np.zeros((hinge.size, hinge.size), dtype=bool)
    for h, body in enumerate(mj.jnt_bodyid[hinge]):
        while body:  # hinge h is in the limb of each hinge whose root is above or at its body
            inside[:, h] |= root == body
            body = parent[body]
    return inside


def _edits(
    trial: np.ndarray,
    i: int,
    j: int,
    cols: np.ndarray,
    cap: float,
    top: np.ndarray,
    slow: _Slow | None = None,
    limb: np.ndarray | None = None,
) -> Iterator[str]:
    """Edit rows ``i .. j - 1`` of ``trial`` in place, columns ``cols``, one candidate per
    step, named by its kind (module docstring: clipped at each share, a maximum's then a
    minimum's, retimed, smoothed more each time, then blended: the columns ``limb``, if
    given, then slowed: every column, by ``slow``, if given);
    ``cap`` [rad] a step below chatter, ``top`` ``(len(cols),)`` each column's largest step."""
    x0, rows = trial[i:j, cols].copy(), trial[i - 1 : j + 1].copy()
    for share in CLIP_STEPS:
        for sign in (1.0, -1.0):  # a maximum cut down, a minimum raised
            x = sign * x0
            edge = np.maximum(sign * trial[i - 1, cols], sign * trial[j, cols])
            peak = x.max(axis=0)
            level = np.where(peak > edge, peak - share * (peak - edge), peak)
            trial[i:j, cols] = sign * np.minimum(x, level)
            yield f"clip{sign:+.0f}"
    trial[i:j, cols] = x0  # retimed from the window as given, not from the clip's last cut
    span = trial[i - 1 : j + 1, cols]
    lo, hi = span.min(axis=0), span.max(axis=0)
    for late in (True, False):  # the turn's second half delayed, or its first half advanced
        x = span if late else span[::-1]
        moved = np.stack([_retimed(x[:, c], cap, top[c]) for c in range(len(cols))], axis=1)
        moved = moved if late else moved[::-1]
        if np.isfinite(moved).all() and (moved >= lo - 1e-12).all() and (moved <= hi + 1e-12).all():
            trial[i:j, cols] = moved[1:-1]
            yield "retime"
    trial[i:j, cols] = x0
    for _ in range(MAX_SMOOTHING):
        x = trial[i - 1 : j + 1, cols]
        trial[i:j, cols] = 0.25 * x[:-2] + 0.5 * x[1:-1] + 0.25 * x[2:]
        yield "smooth"
    trial[i:j, cols] = x0
    if limb is not None and limb.size:
        x1 = trial[i:j, limb].copy()
        ramp = (np.arange(1, j - i + 1) / (j - i + 1))[:, None]  # the line between the edges
        line = (1.0 - ramp) * trial[i - 1, limb] + ramp * trial[j, limb]
        for share in CLIP_STEPS:
            trial[i:j, limb] = x1 + share * (line - x1)
            yield "blend"
        trial[i:j, limb] = x1
    for dwell in SLOW_DWELLS if slow is not None else ():
        for width in SLOW_WIDTHS:
            trial[i:j] = slow(rows, dwell, width)
            yield "slow"


class _Slow:
    """A run of frames resampled along a time warp (module docstring, **slowed**): hinges,
    slides and positions interpolated between consecutive frames, quaternions (free and ball
    joints) slerped."""

    def __init__(self, robot: RobotModel, turn: float):
        mj = robot.mj
        free, ball = int(mujoco.mjtJoint.mjJNT_FREE), int(mujoco.mjtJoint.mjJNT_BALL)
        kinds = [int(k) for k in mj.jnt_type]  # (a NumPy int is not `in` a tuple of enums)
        self.quats = [int(mj.jnt_qposadr[k]) + (3 if kind == free else 0)
                      for k, kind in enumerate(kinds) if kind in (free, ball)]  # fmt: skip
        self.turn = turn  # the turn's frame, counted from the run's first

    def __call__(self, rows: np.ndarray, dwell: float, width: float) -> np.ndarray:
        """``rows`` ``(n, nq)`` (the first and last held) with frames ``1 .. n - 2``
        resampled: ``(n - 2, nq)``."""
        n = rows.shape[0]
        mid = np.arange(n - 1) + 0.5  # each step's middle
        step = 1.0 - dwell * np.exp(-(((mid - self.turn) / width) ** 2))
        s = np.cumsum(step * (n - 1) / step.sum())[:-1]  # the resampled frames' times
        f = np.minimum(np.floor(s).astype(int), n - 2)
        u = s - f
        out = (1.0 - u)[:, None] * rows[f] + u[:, None] * rows[f + 1]
        for c in self.quats:
            out[:, c : c + 4] = slerp(rows[f, c : c + 4], rows[f + 1, c : c + 4], u)
        return out


def _retimed(x: np.ndarray, cap: float, top: float) -> np.ndarray:
    """``x`` ``(n,)`` with each step that follows a step faster than ``cap`` the other way
    within :data:`CHATTER_FRAMES` held to ``cap``, the rest carried on to the next steps (at
    most ``top`` each); NaN where the carry is not used up by the last step."""
    out, carry, last, lastsign = x.copy(), 0.0, -CHATTER_FRAMES - 1, 0.0
    for t in range(1, x.size):
        z = x[t] - x[t - 1] + carry
        lim = cap if t - last <= CHATTER_FRAMES and np.sign(z) == -lastsign else top
        step = float(np.clip(z, -lim, lim))
        carry = z - step
        out[t] = out[t - 1] + step
        if abs(step) > cap:
            last, lastsign = t, np.sign(step)
    return out if abs(carry) <= 1e-12 else np.full_like(x, np.nan)


def _repaired(q: np.ndarray, a: int, b: int, cols: np.ndarray, judge: _Judge) -> np.ndarray | None:
    """Frames ``a .. b - 1`` of ``q`` with their reversing hinges (of the columns ``cols``)
    edited (module docstring), or None if no edit has fewer chatter frames with no figure
    worse."""
    T, fps = q.shape[0], judge.fps
    lo, hi = max(0, a - CHATTER_FRAMES - 1), min(T, b + CHATTER_FRAMES + 1)  # the reversals seen
    flags = chatter_flags(q[lo:hi, cols], fps)
    before = int(flags.any(axis=1).sum())
    faults = judge(q[a - 1 : b + 1], a - 1)
    trial = q[lo:hi].copy()
    i, j = a - lo, b - lo  # the window in trial
    best: tuple[int, np.ndarray] | None = None
    edit = cols[flags.any(axis=0)]
    cap, top = 0.999 * CHATTER_SPEED / fps, judge.top[np.searchsorted(cols, edit)] / fps
    turn = float(np.flatnonzero(flags.any(axis=1)).mean()) - (i - 1)  # in rows i - 1 .. j
    given_up: set[str] = set()  # kinds whose edits only grow from one that costs a figure
    limb = cols[judge.limbs[flags.any(axis=0)].any(axis=0)]
    for kind in _edits(trial, i, j, edit, cap, top, _Slow(judge.robot, turn), limb):
        if kind in given_up:
            continue
        n = int(chatter_flags(trial[:, cols], fps).any(axis=1).sum())
        if n >= (before if best is None else best[0]):
            continue
        if np.all(judge(trial[i - 1 : j + 1], a - 1, faults) <= faults):
            best = (n, trial[i:j].copy())
            if n == 0:
                break
        elif n == 0 and kind in ("clip+1", "clip-1", "smooth", "blend"):  # larger: changes more
            given_up.add(kind)
    return None if best is None else best[1]


class _Judge:
    """The faults of a run of frames that the figures count (the first frame only the start
    of the second's speeds): ``(6,)`` frames below the floor, foot-frames floating, skating,
    frames with a hinge in its outer band (:func:`~treeik.retarget.quality.frame_faults`),
    self-penetrating frames (:func:`~treeik.retarget.quality.clip_poses`), steps over a speed
    limit."""

    def __init__(
        self,
        robot: RobotModel,
        fps: float,
        frames: Sequence[str],
        is_contact: np.ndarray,
        contacts: np.ndarray,
        speed: np.ndarray,
    ):
        self.robot, self.fps, self.frames, self.is_contact = robot, fps, frames, is_contact
        self.contacts, self.speed = contacts, speed
        mj = robot.mj
        hinge = np.flatnonzero(mj.jnt_type == mujoco.mjtJoint.mjJNT_HINGE)
        self.top = speed[mj.jnt_dofadr[hinge]]  # each hinge's speed limit, in qpos order
        self.limbs = _limb_masks(robot)

    def __call__(self, q: np.ndarray, t: int, base: np.ndarray | None = None) -> np.ndarray:
        """The faults of ``q`` ``(n, nq)``, frames ``t .. t + n - 1`` of the clip; with
        ``base``, as soon as one is above ``base``'s (the rest then unread: 0)."""
        out = np.zeros(6, dtype=int)
        step = velocities(self.robot, q[:-1], q[1:], 1.0 / self.fps)
        out[5] = (np.abs(step) > self.speed * (1.0 + 1e-9)).any(axis=1).sum()
        band = limit_band_flags(self.robot, q)  # before the kinematics: no pose needed
        out[3] = band[1:].any(axis=1).sum()
        if base is not None and (out > base).any():
            return out
        p = clip_kinematics(self.robot, q)  # one kinematics pass for the floor and the pairs
        n = p.geoms.size
        poses = (p.geom_xpos[:, p.geoms], p.geom_xmat[:, p.geoms].reshape(q.shape[0], n, 3, 3))
        fh = floor_heights(self.robot, q, self.fps, self.frames, self.is_contact, poses=poses)
        f = frame_faults(self.robot, q, fh, self.contacts[t : t + q.shape[0]], band)
        out[0] = f.penetrating[1:].sum()
        out[1] = f.floating[1:].sum()
        out[2] = f.skating[1:].sum()
        if base is not None and (out > base).any():
            return out
        out[4] = clip_poses(self.robot, q, kinematics=p).self_frames[1:].sum()
        return out
