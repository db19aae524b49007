"""The sole passes and the chatter repair after a clip's first solve: :func:`refine`.

Each pass corrects the foot targets from the feet's geoms as solved
(:func:`treeik.retarget.feet.sole_corrections`), puts the knees back onto the legs and the feet
within their ankles' reach, and solves again only the windows of frames the corrections move
(:func:`treeik.retarget.sole_windows.resolve`); passes after
:data:`~treeik.retarget.feet.MIN_SOLE_PASSES` run only while the soles are not settled, and
re-solve only the windows with a frame where a foot floats, skates or is in the floor by the
figures' measures (:func:`treeik.retarget.feet.fault_frames`): the others keep their targets
and configurations as they were (hop clip, the probe's ten robots: up to 10 % fewer frames
solved again, 16 % on a G1 that ran four passes, none fewer where two passes settle the soles,
every figure the same or better; docs/retargeting.md). Such a pass also corrects the targets
only near those frames (:func:`treeik.retarget.feet.near_faults`; a foot's shift through the
whole run of frames it spans that reaches one: cut off, the targets slid back): a Booster
T1's third pass then has 552 frames in its windows instead of 738, an H1's 294 instead of 303
(hop clip, every probe target met; docs/retargeting.md). With the collision limit, the clip's
first solve runs without it and the first pass solves every frame again with it (``rough``:
the first solve only starts the passes; hop clip, ~15 % less loop CPU on a G1 and a Booster T1,
~10 % on an H1, every probe figure within its target; docs/retargeting.md). Then
the chatter left is repaired where no figure worsens
(:func:`treeik.retarget.chatter_repair.repair_chatter`). A streamed chunk runs the same function
on its window (:mod:`treeik.retarget.stream_chunk`).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from functools import partial

import numpy as np

from treeik.model import RobotModel
from treeik.retarget import sole_windows
from treeik.retarget.chatter_repair import ChatterRepair, repair_chatter
from treeik.retarget.feet import MIN_SOLE_PASSES, FloorCache, near_faults, sole_corrections
from treeik.retarget.mapping import RetargetMap
from treeik.retarget.prepare import Prepared
from treeik.retarget.settings import RetargetSettings
from treeik.retarget.targets import TargetStream, bend_knee, reachable_feet

__all__ = ["SoleState", "Window", "refine", "rough_first_solve"]


def rough_first_solve(passes: int, collision: object | None) -> bool:
    """Whether a clip's (or chunk's) first solve runs without the collision limit: only where
    ``passes`` sole passes follow and a limit (``collision``, the solver's) is on, since the
    first pass then solves every frame again with it (:func:`refine`'s ``rough``)."""
    return passes > 0 and collision is not None


@dataclass
class SoleState:
    """Where a window's sole passes stand after ``passes`` of them: their result ``qpos``
    (before the chatter repair), the feet's lifts and slides so far, the targets each frame was
    last solved for, the corrected targets, and ``done``: a pass found nothing to correct (no
    later one runs). A streamed chunk's, saved for the next sweep to run only its new pass."""

    passes: int
    qpos: np.ndarray  # (T, nq)
    lift: np.ndarray  # (T, K) [m]
    slide: np.ndarray  # (T, K, 2) [m]
    solved_at: np.ndarray  # (T, K, 3) [m]
    positions: np.ndarray  # (T, K, 3) [m]
    rotations: np.ndarray  # (T, K, 3, 3)
    done: bool


@dataclass
class Window:
    """A streamed chunk's window in :func:`refine` (:mod:`treeik.retarget.stream_chunk`):
    ``given[k]`` ``(P, nq)`` is pass ``k + 1``'s result of the first ``P`` frames (the last
    chunk's of their overlap: kept, no re-solve before frame ``P``), ``out`` gets each pass's
    result, which frames it changed and the windows it re-solved
    (:func:`~treeik.retarget.sole_windows.resolve`), ``settled`` is the whole clip's verdict on
    the passes after two (:func:`~treeik.retarget.feet.sole_corrections`), not the window's, and
    ``state`` the passes run before (a later sweep's: it runs the rest), after: all of them."""

    given: Sequence[np.ndarray] = ()
    out: list[tuple[np.ndarray, np.ndarray, list[tuple[int, int]]]] = field(default_factory=list)
    settled: bool | None = None
    state: SoleState | None = None


def _runs_near(dxy: np.ndarray, near: np.ndarray) -> np.ndarray:
    """``(T, K)`` 1 on each run of frames where a keypoint's shift ``dxy`` ``(T, K, 2)`` is not
    zero that has a frame of ``near`` ``(T,)`` in it, else 0."""
    out = np.zeros(dxy.shape[:2])
    for k in range(dxy.shape[1]):
        nz = np.any(dxy[:, k] != 0.0, axis=1)
        d = np.diff(np.concatenate([[0], nz.astype(np.int8), [0]]))
        for a, b in zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1), strict=True):
            if near[a:b].any():
                out[a:b, k] = 1.0
    return out


def refine(
    robot: RobotModel,
    m: RetargetMap,
    clip: Prepared,
    qpos: np.ndarray,
    follow: sole_windows.Follow,
    first_q: Callable[[np.ndarray | None], np.ndarray],
    fps: float,
    s: RetargetSettings,
    speed: np.ndarray,
    window: Window | None = None,
    *,
    rough: bool = False,
) -> tuple[np.ndarray, ChatterRepair | None]:
    """The solved ``qpos`` after up to ``s.sole_passes`` sole passes (the foot targets corrected
    from the feet's geoms, :mod:`treeik.retarget.feet`, after two only while they are not
    settled; the frames they move solved again, :mod:`treeik.retarget.sole_windows`, after two
    only in the windows a fault is in: module docstring) and the
    chatter repair, and what the repair did (None: it did not run); ``clip``'s positions and
    targets become the last pass's. Also a streamed chunk's, on its :class:`Window`.

    ``rough``: ``qpos`` was solved without the collision limit (:func:`~treeik.retarget.pipeline.
    _track`): the first pass then solves every frame again (no window joins back onto it), even
    with nothing to correct."""
    given, out, settled = (window.given, window.out, window.settled) if window else ((), None, None)
    passes = s.sole_passes if clip.is_contact.any() else 0
    planted = clip.positions
    lift = np.zeros(planted.shape[:2])  # the feet's lifts from their soles [m]
    slide = np.zeros((*planted.shape[:2], 2))  # their horizontal shifts under a held sole [m]
    feet = [f for f, c in zip(clip.frames, clip.is_contact, strict=True) if c]
    feet_in = (clip.frames, clip.is_contact, clip.flags)
    solved_at = clip.positions  # the targets each frame was last solved for
    k0, done = 0, False
    if window is not None and window.state is not None:  # on from the passes run before
        st = window.state
        k0, done, qpos, solved_at = st.passes, st.done, st.qpos, st.solved_at
        lift, slide = st.lift.copy(), st.slide.copy()
        clip.positions, clip.rotations = st.positions, st.rotations
    heights = FloorCache(robot, clip.frames, clip.is_contact)
    ran = k0
    for k in range(k0, k0 if done else passes):
        late = k >= MIN_SOLE_PASSES
        # faults: where a foot floats, skates or is in the floor in qpos
        more, dxy, faults = sole_corrections(robot, qpos, fps, *feet_in, targets=solved_at,
                                             scale=clip.al.root_scale, late=late,
                                             settled=settled, floor=heights)  # fmt: skip
        if late:  # corrected only near the frames a foot is still wrong in (module docstring)
            w = near_faults(faults, fps)
            more = more * w[:, None]
            dxy = dxy * _runs_near(dxy, w > 0)[..., None]
        whole = rough and k == 0  # every frame again: none of qpos is a guarded solve's
        if not more.any() and not whole:
            slide += dxy
            done = True
            break
        was = (lift.copy(), slide.copy(), clip.positions, clip.rotations.copy()) if late else ()
        lift += more
        slide += dxy
        clip.positions = planted.copy()
        clip.positions[..., 2] += lift
        clip.positions[..., :2] += slide
        for c in clip.lead:  # the knees above the lifted ankles, back onto the legs
            bend_knee(clip.positions, clip.scaled, clip.al.parents, c, clip.lengths.get(c))
        # the feet within their ankles' reach of the moved knees and ankles
        reachable_feet(clip.al.ankles, clip.positions, clip.rotations, clip.oriented)
        moved = np.linalg.norm(clip.positions - solved_at, axis=-1).max(axis=1)
        windows = sole_windows.changed_windows(moved > sole_windows.CHANGE_TOL_M)
        if whole:
            windows = [(0, qpos.shape[0])]
        if late:  # only the windows where a foot is still wrong (the others: as they were)
            windows, left = sole_windows.with_faults(windows, faults)
            for a, b in left:
                for now, then in zip((lift, slide, clip.positions, clip.rotations), was,
                                     strict=True):  # fmt: skip
                    now[a:b] = then[a:b]
        clip.targets = TargetStream(robot, m, clip.frames, clip.positions, clip.rotations,
                                     clip.oriented, clip.boost,
                                     ever_oriented=clip.ever)  # fmt: skip
        if k < len(given):  # the frames before P as given; the windows from P on
            P = given[k].shape[0]
            windows = [(max(a, P), b) for a, b in windows if b > P]
            qpos = qpos.copy()
            qpos[:P] = given[k]
        # frame 0 from the last pass's (treeik.retarget.first_frame.first_frame's seed)
        first = partial(first_q, qpos[0].copy())
        qpos, solved, changed = sole_windows.resolve(robot, qpos, windows, follow, first, speed,
                                                  fps, feet)  # fmt: skip
        if k < len(given):
            solved[:P] = True
        if out is not None:
            out.append((qpos, changed, windows))
        solved_at = np.where(solved[:, None, None], clip.positions, solved_at)
        ran += 1
    if window is not None:
        window.state = SoleState(ran, qpos, lift, slide, solved_at, clip.positions,
                                 clip.rotations, done)  # fmt: skip
    repair = None
    if passes and s.chatter_repair:  # the reversals left, flattened where no figure worsens
        qpos, repair = repair_chatter(robot, qpos, fps, *feet_in, speed)
    return qpos, repair
