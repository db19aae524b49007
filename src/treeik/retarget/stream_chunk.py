"""A streamed retarget's chunk: its targets on a window around it, the solve carried on from
the last chunk's ``q``, the sole passes and chatter repair on the window, its figures, all into
``chunk_NNNNN.npz`` (steps 4-5 of :mod:`treeik.retarget.stream`)."""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

from treeik.errors import TreeikError
from treeik.model import RobotModel
from treeik.npzio import save_npz
from treeik.retarget.align import align
from treeik.retarget.contacts import ramp
from treeik.retarget.feet import settle_counts
from treeik.retarget.first_frame import first_frame, first_frame_info
from treeik.retarget.floor import floor_heights
from treeik.retarget.mapping import RetargetMap
from treeik.retarget.metrics import (
    LIMIT_TOL,
    SPEED_TOL,
    MetricTargets,
    OpenStance,
    compute_metrics,
    joint_speeds,
    stance_slides,
)
from treeik.retarget.passes import SoleState, Window, refine, rough_first_solve
from treeik.retarget.pinned import hinges
from treeik.retarget.pipeline import LIMIT_MARGIN_SHARE
from treeik.retarget.prepare import Prepared
from treeik.retarget.quality import CHATTER_FRAMES, chatter_flags, limb_angles
from treeik.retarget.settings import RetargetSettings
from treeik.retarget.sole_windows import BLEND_FRAMES, velocities
from treeik.retarget.stream_output import QUALITY_RULES
from treeik.retarget.stream_plan import Plan, WorkClip, orientations
from treeik.retarget.targets import TargetStream, bend_knee, eased_factors, size_cost_factors
from treeik.trajectories import smoothstep

#: q carried from a chunk into the next: the chatter's flags read 3 frames either side.
TAIL = 2 * CHATTER_FRAMES
#: [s]: frames either side of a chunk that its sole passes and chatter repair see (module
#: docstring of :mod:`treeik.retarget.stream`: what reaches a seam from beyond).
MARGIN_S = 2.0
#: Frames over which a chunk's first frames fade from the last chunk's final q onto its own.
SEAM_FRAMES = BLEND_FRAMES


@dataclass
class Chunks:
    """What every chunk's solve shares: the clip, its plan, the robot, the solver."""

    clip: WorkClip
    plan: Plan
    m: RetargetMap
    robot: RobotModel
    al0: Any
    q_rest: np.ndarray
    frames: list[str]
    wants: np.ndarray
    s: RetargetSettings
    blend: int
    fps: float
    solver: Any
    heights: np.ndarray
    is_contact: np.ndarray
    speed_limits: np.ndarray
    work: Path
    bar: Any
    margin: int  # frames: MARGIN_S, 0 without sole passes (the chunk is solved once)
    settle: bool = False  # count what the whole clip's verdict on another pass reads
    later: bool = False  # a sweep after the first: each chunk on from its last sweep's passes


@dataclass
class Carry:
    """What a chunk hands the next: its last :data:`TAIL` q (the figures across the seam), the
    stances open at its last frame, the first solve's q of frames ``base_from ..`` (the next
    window's, and the q it carries on from) and its own final q of the next chunk's first
    frames (:data:`SEAM_FRAMES`, faded from) and each sole pass's result of the next window's
    frames before the next chunk (kept by its passes)."""

    tail: np.ndarray
    stance: OpenStance
    base: np.ndarray
    base_from: int
    seam: np.ndarray
    passes: list[np.ndarray]  # each pass's result of the next window's frames before the chunk
    settle: tuple[float, ...] = ()  # this chunk's feet.settle_counts after its passes
    spent: tuple[float, float, int] = (0.0, 0.0, 0)  # solve [s], CPU [s], passes run


def solve_chunk(ch: Chunks, j: int, a: int, b: int, carry: Carry | None) -> Carry:
    """Targets, solve, passes and figures of frames ``[a, b)``; writes ``chunk_j.npz``
    (``carry``: the last chunk's, None for the first)."""
    plan, m, robot, blend, fps, solver, bar = (
        ch.plan,
        ch.m,
        ch.robot,
        ch.blend,
        ch.fps,
        ch.solver,
        ch.bar,
    )
    ticks, is_contact = ch.s.ticks_per_frame, ch.is_contact
    dt_tick = 1.0 / (fps * ticks)
    T, skip, M = plan.T, plan.skip, ch.margin
    w0, w1 = max(0, a - M), min(T, b + M)  # the window the passes see
    lo, hi = max(0, w0 - blend), min(T, w1 + blend)
    mo = ch.clip.motion(skip + lo, skip + hi)
    al = align(mo, m, robot, ch.q_rest)
    ci = np.flatnonzero(is_contact)
    positions = al.positions.copy()
    positions[..., 2] += plan.shift
    scaled = positions.copy()
    flags = plan.flags[lo:hi]
    if ci.size:
        positions[:, ci] = plan.planted[lo:hi]
        for c, L in plan.lengths.items():
            bend_knee(positions, scaled, al.parents, c, L)
    rotations, oriented = orientations(m, al, ch.wants, positions, al.rotations, flags, blend)
    boost = np.ones(positions.shape[:2])
    for i in ci:
        boost[:, i] += (ch.s.stance_cost - 1.0) * ramp(flags[:, i], blend)[0]
    # the arms of a robot smaller than the actor (retarget._prepare)
    sizes = size_cost_factors(al.parents, is_contact, ch.al0.root_scale, ch.s.size_cost_exponents)
    boost *= eased_factors(sizes, lo, hi - lo, blend)
    i0, i1 = w0 - lo, w1 - lo
    targets = TargetStream(robot, m, ch.frames, positions[i0:i1], rotations[i0:i1],
                           oriented[i0:i1], boost[i0:i1], ever_oriented=plan.ever)  # fmt: skip
    win = Prepared(ch.q_rest, al, ch.frames, positions[i0:i1], scaled[i0:i1], rotations[i0:i1],
                   oriented[i0:i1], plan.flags[w0:w1], ch.heights, is_contact, targets,
                   boost[i0:i1], list(plan.lengths), plan.lengths, plan.ever)  # fmt: skip
    # A later sweep starts from this window's passes in the last one (its file), not afresh.
    prior = load_prior(ch, j, positions[i0:i1], rotations[i0:i1]) if ch.later else None
    base = np.empty((w1 - w0, robot.nq)) if prior is None else prior.base0[None]
    t0, c0 = time.perf_counter(), time.process_time()
    ticks0 = solver.failed_ticks, solver.clipped_ticks
    first = None
    t_first = 0.0

    def first_q(seed: np.ndarray | None = None) -> np.ndarray:  # frame w0's: the clip's first
        nonlocal first  # frame solved (a sole pass's from ``seed``, the last's), else kept
        if w0:  # kept: the last pass's (a rough first solve's frame is no pass's result)
            return base[0] if seed is None else seed
        q, first = first_frame(solver, robot, al, win.targets.first(), win.positions[0],
                                win.rotations[0], win.oriented[0], ch.s.collision, fps,
                                seed=seed)  # fmt: skip
        return q

    def follow(a: int, b: int, q: np.ndarray) -> np.ndarray:  # window frames a..b-1 from q
        return solver.follow(win.targets.track[a:b], q, dt_tick, ticks_per_pose=ticks)

    if prior is not None:  # its solves' ticks counted as the last sweep counted them
        solver.failed_ticks += prior.ticks[0]
        solver.clipped_ticks += prior.ticks[1]
        t_first = prior.startup_s
        bar.update(w1 - (min(T, a + M) if j else 0))  # the frames the first solve had new
    elif carry is None:
        base[0] = first_q()
        t_first = time.perf_counter() - t0
        e, q = 1, base[0]
        bar.update(1)
    else:  # the frames the last chunk solved first, then on from its last
        known = carry.base[w0 - carry.base_from :]
        base[: known.shape[0]] = known
        e, q = known.shape[0], carry.base[-1]
    rows = 0 if prior is not None else w1 - w0 - e
    # without the collision limit where the passes solve every frame again (pipeline._track)
    rough = rough_first_solve(ch.s.sole_passes if ci.size else 0, solver.collision)
    if rows:
        (solver.without_collision() if rough else solver).follow(
            targets.track[e:], q, dt_tick, ticks_per_pose=ticks, out=base[e:],
            progress=bar.update)  # fmt: skip
        bar.update(rows - rows // 64 * 64)  # follow reported every 64 rows
    # The passes after two run in every chunk or none: the whole clip's verdict (stream.py).
    sweep = Window([] if carry is None else carry.passes, [], False,
                   None if prior is None else prior.state)  # fmt: skip
    final, repair = refine(robot, m, win, base if prior is None else prior.state.qpos, follow,
                           first_q, fps, ch.s, ch.speed_limits, sweep, rough=rough)  # fmt: skip
    each, state = sweep.out, sweep.state
    assert state is not None  # refine's, with a window
    settle = settle_counts_of(ch, state.qpos, a - w0, b - w0, plan.flags[a:b])
    qpos = final[a - w0 : b - w0].copy()
    if carry is not None:
        fade_in(robot, qpos, carry.seam)
    solve_s, cpu_s = time.perf_counter() - t0, time.process_time() - c0
    k0, k1 = a - lo, b - lo
    aims = MetricTargets(
        frames=ch.frames, names=[k.source for k in m.keypoints],
        targeted=np.array([k.position_cost > 0 for k in m.keypoints]),
        targets=win.positions[a - w0 : b - w0], scaled=scaled[k0:k1], contacts=plan.flags[a:b],
        is_contact=is_contact, heights=ch.heights,
        source=mo.positions[k0:k1][:, [mo.index(k.source) for k in m.keypoints]],
    )  # fmt: skip
    # The whole clip's metrics of this chunk's frames: those that combine by their frames
    # (QUALITY_RULES) are kept, the chatter counted across the seams, the limb angles kept.
    whole = compute_metrics(robot, qpos, fps, aims, ch.speed_limits, solver.collision_pairs,
                            limit_margin=LIMIT_MARGIN_SHARE)  # fmt: skip
    points = whole.pop("_points")
    tail = None if carry is None else carry.tail
    prev3 = None if tail is None else tail[-3:]
    stats = chunk_figures(robot, qpos, prev3, fps, aims, ch.speed_limits, j == 0, points)
    stats["quality"] = {k: whole[k] for k in QUALITY_RULES if k in whole}
    # The stances running on from the last chunk: their slides and drift as the whole clip's.
    stance = None if carry is None else carry.stance
    slides, stats["drift"], stance = stance_slides(points, plan.flags[a:b], is_contact, stance)
    stats["chatter"] = seam_chatter(robot, qpos, tail, fps, last=b == T)
    stats["repair"] = None if repair is None else repair.counts(a - w0, b - w0)  # its frames'
    angles = limb_angles(aims.names, points, aims.source)
    first_info = None if j else first_frame_info(first, t_first)
    if prior is not None:  # the first frame's solve was the first sweep's
        first_info = prior.first
    info = {
        "solve_s": solve_s, "solve_cpu_s": cpu_s, "startup_s": t_first,
        "keypoints": win.targets.count, "first": first_info,
        "margin_frames": M, "sole_passes": ch.s.sole_passes if ci.size else 0,
    }  # fmt: skip
    prev = tail if tail is not None else np.zeros((0, robot.nq))
    base_from = max(w0, b - M - 1)  # the next window's first solve, and the frame before it
    v0 = max(0, b - M) - w0  # the next window's first frame, in this one
    passes = [] if prior is None else prior.passes  # the passes run before, then this sweep's
    passes = passes + [q[v0 : kept_to(c, wins, b - w0, M)] for q, c, wins in each]
    nxt = Carry(np.concatenate([prev, qpos])[-TAIL:], stance,
                base[base_from - w0 :] if prior is None else base[:0], base_from,
                final[b - w0 : b - w0 + SEAM_FRAMES], passes, settle,
                (solve_s, cpu_s, state.passes))  # fmt: skip
    if ch.settle:  # another sweep may follow: it starts from these passes
        own = (solver.failed_ticks - ticks0[0], solver.clipped_ticks - ticks0[1])
        save_prior(ch, j, Prior(state, base[0], own, first_info, t_first, passes),
                   positions[i0:i1])  # fmt: skip
    save_npz(ch.work / f"chunk_{j:05d}.npz", dict(
        qpos=qpos, keypoints=win.positions[a - w0 : b - w0], robot_points=points,
        contacts=plan.flags[a:b], failed_ticks=solver.failed_ticks,
        clipped_ticks=solver.clipped_ticks, info=json.dumps(info),
        stats=json.dumps(stats, default=_plain),
        slides=slides, stance_start=stance.start, stance_last=stance.last,
        carry_tail=nxt.tail, carry_base=nxt.base, carry_base_from=base_from, carry_seam=nxt.seam,
        carry_passes=len(nxt.passes), **{f"carry_pass_{k}": q for k, q in enumerate(nxt.passes)},
        **{f"limb_{k}": v for k, v in angles.items()},
    ))  # fmt: skip
    return nxt


@dataclass
class Prior:
    """A chunk's window after a sweep's passes, what the next sweep starts from
    (:func:`save_prior`): the passes' :class:`~treeik.retarget.passes.SoleState`, the first
    solve of the window's first frame, the ticks its solves failed and clipped, chunk 0's
    first-frame info and time [s], and its :class:`Carry`'s passes."""

    state: SoleState
    base0: np.ndarray
    ticks: tuple[int, int]
    first: dict[str, Any] | None
    startup_s: float
    passes: list[np.ndarray]


def prior_file(work: Path, passes: int, j: int) -> Path:
    """Chunk ``j``'s :class:`Prior` after the sweep of ``passes`` sole passes."""
    return work / f"passes{passes}_{j:05d}.npz"


def _feet(ch: Chunks) -> list[int]:
    """The keypoints whose orientation targets the passes turn (the ankles' feet)."""
    return sorted({i for c in ch.al0.ankles for i in c.foot})


def save_prior(ch: Chunks, j: int, p: Prior, positions: np.ndarray) -> None:
    """``p`` to :func:`prior_file` (written whole, then renamed): on disk, not in memory. Of
    the targets, the keypoints the passes moved from the window's ``positions`` (the feet, the
    knees above them) and the feet's orientations (the passes turn no other)."""
    st = p.state
    zero = np.zeros(())
    parts = {"lift": (st.lift, zero), "slide": (st.slide, zero),
             "solved_at": (st.solved_at, positions),
             "positions": (st.positions, positions)}  # fmt: skip
    kept: dict[str, np.ndarray] = {}
    for key, (a, ref) in parts.items():  # the columns whose bits differ from ref's
        differ = a.view(np.uint64) != np.ascontiguousarray(ref).view(np.uint64)
        cols = np.flatnonzero(differ.reshape(a.shape[0], a.shape[1], -1).any(axis=(0, 2)))
        kept.update({key: a[:, cols], f"{key}_cols": cols})
    save_npz(prior_file(ch.work, ch.s.sole_passes, j), dict(
        passes=st.passes, done=st.done, qpos=st.qpos, rotations=st.rotations[:, _feet(ch)],
        **kept, base0=p.base0, ticks=np.array(p.ticks),
        info=json.dumps({"first": p.first, "startup_s": p.startup_s}),
        carry_passes=len(p.passes), **{f"carry_pass_{k}": q for k, q in enumerate(p.passes)},
    ))  # fmt: skip


def load_prior(ch: Chunks, j: int, positions: np.ndarray, rotations: np.ndarray) -> Prior:
    """Chunk ``j``'s :class:`Prior` of the sweep before this one (``positions``,
    ``rotations``: the window's targets before the passes)."""
    path = prior_file(ch.work, ch.s.sole_passes - 1, j)
    if not path.is_file():  # written before its journal line, removed after the next one's
        raise TreeikError(f"{path}: missing from the work folder; remove {ch.work} to restart")
    T, K = positions.shape[:2]
    with np.load(path) as z:

        def full(key: str, ref: np.ndarray) -> np.ndarray:
            a = ref.copy()
            a[:, z[f"{key}_cols"]] = z[key]
            return a

        turned = rotations.copy()
        turned[:, _feet(ch)] = z["rotations"]
        st = SoleState(int(z["passes"]), z["qpos"], full("lift", np.zeros((T, K))),
                       full("slide", np.zeros((T, K, 2))), full("solved_at", positions),
                       full("positions", positions), turned, bool(z["done"]))  # fmt: skip
        info = json.loads(str(z["info"]))
        passes = [z[f"carry_pass_{k}"] for k in range(int(z["carry_passes"]))]
        return Prior(st, z["base0"], (int(z["ticks"][0]), int(z["ticks"][1])), info["first"],
                     info["startup_s"], passes)  # fmt: skip


def settle_counts_of(
    ch: Chunks, qpos: np.ndarray, a: int, b: int, contacts: np.ndarray
) -> tuple[float, ...]:
    """:func:`~treeik.retarget.feet.settle_counts` of window frames ``[a, b)`` of ``qpos`` (a
    pass's result, before the chatter repair), each foot's speed at ``a`` read from ``a - 1``
    as in the whole clip; () when this sweep is not judged (``ch.settle``)."""
    if not ch.settle:
        return ()
    f0 = max(a - 1, 0)
    fh = floor_heights(ch.robot, qpos[f0:b], ch.fps, ch.frames, ch.is_contact)
    n = a - f0  # the frame read only for the speed at a
    fh = replace(fh, lowest=fh.lowest[n:], foot_lowest=fh.foot_lowest[n:],
                 foot_speed=fh.foot_speed[n:], foot_step=None)  # fmt: skip
    return settle_counts(fh, contacts)


def kept_to(changed: np.ndarray, windows: list[tuple[int, int]], t: int, M: int) -> int:
    """Where the next chunk's pass takes over from this one's (window frames): the first frame
    ``P >= t`` whose re-solve the next chunk's pass does as the whole clip's would (module
    docstring of :mod:`treeik.retarget.stream`): frame ``P - 1`` left as it was (``changed``
    ``(W,)`` False: no re-solve or blend runs across it), or ``P - 1`` and ``P`` in one of the
    pass's ``windows`` (the re-solve carries on from ``P - 1``); at most ``3 M / 4`` frames on
    (this window's own end is ``M`` away, and its passes read ~12 frames around each: the
    last ~3 dozen frames are its own), else ``t``."""
    inside = np.zeros(changed.shape[0] + 1, dtype=bool)
    for a, b in windows:
        inside[a:b] = True
    for P in range(t, min(t + 3 * M // 4, changed.shape[0])):
        if not changed[P - 1] or (inside[P - 1] and inside[P]):
            return P
    return t


def load_carry(path: Path) -> Carry:
    """The :class:`Carry` a chunk file hands on (a resumed run's)."""
    with np.load(path) as z:
        return Carry(z["carry_tail"].copy(), OpenStance(z["stance_start"], z["stance_last"]),
                     z["carry_base"].copy(), int(z["carry_base_from"]),
                     z["carry_seam"].copy(),
                     [z[f"carry_pass_{k}"].copy()
                      for k in range(int(z["carry_passes"]))])  # fmt: skip


def fade_in(robot: RobotModel, qpos: np.ndarray, seam: np.ndarray) -> None:
    """``qpos``'s first frames faded from the last chunk's own final q of them (``seam``,
    :data:`SEAM_FRAMES` at most) onto this chunk's by a smoothstep (in place): the two windows'
    passes differ by what each saw beyond the margin, and no step jumps at the seam. Each
    frame lies between the two configurations, so the joint limits hold."""
    n = min(seam.shape[0], qpos.shape[0])
    w = smoothstep(np.arange(1, n + 1) / (SEAM_FRAMES + 1))
    d = velocities(robot, seam[:n], qpos[:n], 1.0)
    for i in range(n):
        q = seam[i].copy()
        mujoco.mj_integratePos(robot.mj, q, d[i], w[i])
        qpos[i] = q


def _plain(x: Any) -> Any:
    """NumPy values as JSON's (NaN kept: a share of nothing, read back by the assembly)."""
    return x.tolist() if isinstance(x, np.ndarray | np.generic) else x


def seam_chatter(
    robot: RobotModel, qpos: np.ndarray, tail: np.ndarray | None, fps: float, last: bool
) -> dict[str, Any]:
    """Chatter frame counts of a chunk, exact across its seams: a frame's flag
    (:func:`~treeik.retarget.quality.chatter_flags`) reads the 3 frames either side, so the
    chunk counts its frames from 3 before its start (with the last chunk's tail) to 3 before
    its end (the next chunk counts those), the last chunk to its end."""
    hs = hinges(robot)
    ext = qpos if tail is None else np.concatenate([tail, qpos])
    start = 0 if tail is None else tail.shape[0] - CHATTER_FRAMES
    stop = ext.shape[0] if last else ext.shape[0] - CHATTER_FRAMES
    if ext.shape[0] < 3 or not hs:
        return {"frames": 0, "each": {}}
    flags = chatter_flags(ext[:, [h[1] for h in hs]], fps)[start:stop]
    counts = flags.sum(axis=0)
    return {"frames": int(flags.any(axis=1).sum()),
            "each": {h[0]: int(c) for h, c in zip(hs, counts, strict=True)}}  # fmt: skip


def chunk_figures(
    robot: RobotModel, qpos: np.ndarray, tail: np.ndarray | None, fps: float,
    aims: MetricTargets, speed_limits: np.ndarray, first: bool, points: np.ndarray,
) -> dict[str, Any]:  # fmt: skip
    """Sums, counts and maxima of one chunk (see :func:`combine`) from its robot ``points``;
    ``tail``: the last 3 q before the chunk (speeds and jerk across its start)."""
    targeted, targets, scaled = aims.targeted, aims.targets, aims.scaled
    flags, is_contact, heights = aims.contacts, aims.is_contact, aims.heights
    err = np.linalg.norm(points - targets, axis=-1)[:, targeted]
    err_s = np.linalg.norm(points - scaled, axis=-1)[:, targeted]
    ci = np.flatnonzero(is_contact)
    dev = np.abs(points[..., 2] - heights[None])[:, ci][flags[:, ci]]
    lo, hi = robot.lower_upper()
    over = np.maximum(qpos - hi[None], lo[None] - qpos)
    ext = qpos if tail is None else np.concatenate([tail, qpos])
    v = joint_speeds(robot, ext, fps)
    new_v = v if tail is None else v[tail.shape[0] - 1 :]
    hinge = np.array(
        [jt.dof_adr for jt in robot.joints if jt.type in ("hinge", "slide")], dtype=int
    )
    ratio = np.abs(new_v) / speed_limits[None]
    jerk = np.zeros((0, 1))
    if hinge.size and len(v) >= 3:
        jerk = np.diff(v[:, hinge], n=2, axis=0) * fps * fps
    vh = np.abs(new_v[:, hinge]) if hinge.size else np.zeros((0, 1))
    first_v = np.abs(v[:5, hinge]) if first and hinge.size else np.zeros((0, 1))
    return {
        "n_err": int(err.size), "sq_err": float((err**2).sum()),
        "max_err": float(err.max(initial=0.0)), "sq_err_scaled": float((err_s**2).sum()),
        "sq_each": (err**2).sum(axis=0).tolist(), "n_each": int(err.shape[0]),
        "height_max": float(dev.max(initial=0.0)),
        "pen": float((heights[ci][None] - points[:, ci, 2]).max(initial=0.0)) if ci.size else 0.0,
        "limit_violations": int((over > LIMIT_TOL).sum()),
        "limit_excess": float(max(0.0, over.max())),
        "ratio_max": float(ratio.max(initial=0.0)),
        "speed_violations": int((ratio > 1.0 + SPEED_TOL).sum()),
        "speed_max": float(vh.max(initial=0.0)), "first_speed": float(first_v.max(initial=0.0)),
        "n_jerk": int(jerk.size), "sq_jerk": float((jerk**2).sum()),
        "max_jerk": float(np.abs(jerk).max(initial=0.0)),
    }  # fmt: skip
