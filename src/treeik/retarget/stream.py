"""Retarget a long BVH clip in chunks: bounded memory, resumable, the result of one piece.

:func:`retarget_stream` gives the keypoints and contacts of
:func:`~treeik.retarget.pipeline.retarget` on the same clip to the bit, and its ``qpos`` and
robot points to the rounding of the QP's reductions, without holding the
clip: an hour at 120 Hz (432,000 frames) whole takes ~8 GB (the BVH text and its tokens, then
``(T, K, 3, 3)`` target rotations and the pose track), in 60 s chunks 0.5 GB (docs/scale.md).
``qpos`` agrees to ~1e-12, the unchunked retarget's own run-to-run rounding (module tests).

How the clip-wide steps stay exact:

1. The BVH's channel rows are copied into ``frames.npy`` in the work folder, block by block
   (:meth:`~treeik.retarget.bvh.BVHStream.blocks`); every later pass reads its frames there.
2. A plan pass keeps, per frame, only what the clip-wide steps need: the joints' largest jump
   (the calibration pose), the scaled positions of the contact keypoints and of the hips and
   knees above them (the ground shift's percentile, contact detection with its hysteresis,
   planting, the legs' median lengths), each keypoint's lowest height: a few hundred bytes a
   frame while it runs, ~125 B kept (45 MB an hour, measured; docs/scale.md).
3. Each chunk of N frames is aligned on a window reaching ``blend`` frames (the contact blend)
   beyond both its ends, so the fades into and out of planted phases
   (:func:`~treeik.retarget.contacts.ramp`) see every run they would see in the whole clip;
   its targets are those frames' rows of the whole clip's targets.
4. The QP solver carries on from the last chunk's last ``q``: its ticks depend on ``q`` and
   the frame's targets only, so ``follow`` over two chunks is ``follow`` over their union.

Resumable: each chunk's arrays go to ``chunk_NNNNN.npz`` (written whole, then renamed) and a
line in ``journal.txt``; a rerun of the same job (same file, size and modification time, robot,
map and settings: ``job.json``) continues after the last chunk in the journal, with a new
solver from that chunk's last ``q`` and the counts of failed and clipped ticks so far. The
outputs (``motion.npz``, ``motion.csv``, ``metrics.json``; no plots) are assembled from the
chunk files at the end, into a temporary folder renamed into place, and the work folder
(``.OUT.stream`` beside ``OUT``) is removed.

Metrics of a streamed clip are those that combine exactly from per-chunk figures (see
:data:`STREAM_METRICS`): shares and counts by counts, maxima by max, RMS by sums of squares;
speeds and jerk take the previous chunk's last frames in. Left out (:data:`LEFT_OUT`): the
stance slide's 95th percentile (a percentile of the whole clip), the stance slide and drift
maxima (contacts run across chunks), the geometry figures of :mod:`treeik.retarget.quality`
and the collision pairs' minimum distance. A streamed clip is solved once: no sole passes
(:mod:`treeik.retarget.feet`), which read the whole solved clip.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import shutil
import time
import zipfile
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from treeik.atomic import make_temp_dir, merge_dir
from treeik.errors import TreeikError
from treeik.jsonio import dumps
from treeik.model import RobotModel
from treeik.progress import progress_bar
from treeik.retarget.align import align, point_frames, robot_points
from treeik.retarget.bvh import BVHStream
from treeik.retarget.contacts import (
    ContactSettings,
    detect,
    ground_shift,
    plant,
    planted_heights,
    ramp,
)
from treeik.retarget.first_frame import first_frame, first_frame_info
from treeik.retarget.mapping import RetargetMap, robot_with_points
from treeik.retarget.metrics import LIMIT_TOL, SPEED_TOL, MetricTargets, joint_speeds
from treeik.retarget.pipeline import (
    _bend_knee,
    _leg_lengths,
    _level_planted,
    _new_solver,
    _rest_q,
    _speed_limits,
    _TargetStream,
    calibration_from_jumps,
    frame_jumps,
    load_robot,
    resolve_map,
)
from treeik.retarget.self_collision import resolve_collision
from treeik.retarget.settings import (
    RetargetError,
    RetargetSettings,
    positive_setting,
    settings_from,
)
from treeik.retarget.sources import open_stream
from treeik.runner import PROGRESS_AFTER_S

__all__ = ["CHUNK_S", "LEFT_OUT", "STREAM_METRICS", "retarget_stream", "work_dir"]

#: [s]: default chunk length.
CHUNK_S = 60.0
#: Fewest frames a chunk may have (the jerk of a chunk's first frames needs 3 before them).
MIN_CHUNK_FRAMES = 8
#: The metrics a streamed clip reports, combined exactly from its chunks.
STREAM_METRICS = (
    "keypoint_rms_m", "keypoint_max_m", "keypoint_rms_scaled_m", "keypoint_rms_each_m",
    "stance_frames", "contact_phases", "stance_height_max_m", "penetration_max_m",
    "limit_violations", "limit_excess_max", "speed_ratio_max", "speed_violations",
    "joint_speed_max", "first_frames_speed_max", "jerk_rms", "jerk_max",
)  # fmt: skip
#: The metrics of an unchunked retarget a streamed one leaves out (they do not combine).
LEFT_OUT = (
    "stance_slide_p95_m", "stance_slide_max_m", "stance_drift_max_m", "quality figures",
    "collision_min_distance_m",
)  # fmt: skip
_VERSION = 1  # of the work folder's layout


def work_dir(out_dir: str | Path) -> Path:
    """The work folder of a streamed retarget into ``out_dir``: ``.OUT.stream`` beside it."""
    out = Path(out_dir)
    return out.parent / f".{out.name}.stream"


@dataclass
class _Plan:
    """The clip-wide results of the plan pass (module docstring, step 2)."""

    skip: int
    T: int
    shift: float  # added to every keypoint's z (the ground shift, or minus the lowest z)
    flags: np.ndarray  # (T, K) contacts
    planted: np.ndarray  # (T, C, 3) planted contact keypoints
    lengths: dict[int, tuple[float, float]]  # leg lengths by lead contact keypoint
    ever: np.ndarray  # (K,) oriented somewhere in the clip


class _Clip:
    """The clip's frames in ``frames.npy``, read by frame ranges (bounded memory)."""

    def __init__(self, src: BVHStream, path: Path, block: int):
        self.src, self.path, self.block = src, path, block
        with open(path, "rb") as fh:
            np.lib.format.read_magic(fh)
            shape, _, _ = np.lib.format.read_array_header_1_0(fh)
            self.data_offset = fh.tell()
        self.n, self.C = shape

    def rows(self, lo: int, hi: int) -> np.ndarray:
        with open(self.path, "rb") as fh:
            fh.seek(self.data_offset + 8 * self.C * lo)
            return np.fromfile(fh, dtype="<f8", count=(hi - lo) * self.C).reshape(hi - lo, self.C)

    def motion(self, lo: int, hi: int) -> Any:
        return self.src.motion(self.rows(lo, hi), lo)

    def blocks(self, lo: int = 0) -> Iterator[tuple[int, Any]]:
        for a in range(lo, self.n, self.block):
            yield a, self.motion(a, min(self.n, a + self.block))


def _copy_frames(src: BVHStream, path: Path, block: int) -> None:
    """The BVH's channel rows into ``path`` (a ``.npy``), block by block, then renamed."""
    tmp = path.with_suffix(".npy.part")
    with open(tmp, "wb") as fh:
        np.lib.format.write_array_header_1_0(
            fh, {"descr": "<f8", "fortran_order": False, "shape": (src.n_frames, src.n_channels)}
        )
        for rows in src.blocks(block):
            fh.write(np.ascontiguousarray(rows, dtype="<f8").tobytes())
    os.replace(tmp, path)


def _job(path: Path, robot: Any, mapping: Any, settings: dict[str, Any]) -> dict[str, Any]:
    """What identifies a streamed job: a rerun with the same job resumes."""
    st = path.stat()
    m = mapping
    if m is not None and not isinstance(m, RetargetMap):
        m = hashlib.sha256(Path(m).read_bytes()).hexdigest()
    elif isinstance(m, RetargetMap):
        m = repr(m)
    return {
        "version": _VERSION,
        "motion": str(path.resolve()),
        "size": st.st_size,
        "mtime_ns": st.st_mtime_ns,
        "robot": robot if isinstance(robot, str) else repr(robot),
        "map": m,
        "settings": settings,
    }


def retarget_stream(
    path: str | Path,
    model: RobotModel | str | Path,
    out_dir: str | Path,
    mapping: RetargetMap | str | Path | None = None,
    settings: RetargetSettings | None = None,
    *,
    chunk_s: float = CHUNK_S,
    unit: str | None = None,
    progress: bool = False,
    stop_after: int | None = None,
    **overrides: Any,
) -> dict[str, Any]:
    """Retarget the BVH clip ``path`` chunk by chunk into ``out_dir`` (module docstring).

    ``settings`` and ``overrides`` are :func:`~treeik.retarget.pipeline.retarget`'s;
    ``chunk_s`` [s] is the chunk length and ``unit`` the BVH unit (default: detected).
    ``stop_after``: return after that many chunks of this call without writing the outputs (a
    test's interrupted run). Returns the metrics, or None when stopped early.

    Raises:
        RetargetError: a bad setting; MotionError: a bad file (before anything is solved).
    """
    path, out = Path(path), Path(out_dir)
    if out.exists() and not out.is_dir():
        raise TreeikError(f"{out}: output path exists and is not a folder")
    chunk_s = positive_setting("chunk_s", chunk_s)
    s = settings_from(settings, overrides)
    # Solved once: the sole passes read the whole solved clip (metrics: streamed.sole_passes).
    s = s.with_overrides(sole_passes=0)
    contact = s.contacts
    assert contact is not None  # the settings' default
    src = open_stream(path, unit=unit)  # the format's block reader (retarget/sources)
    fps = src.fps
    N = max(MIN_CHUNK_FRAMES, round(chunk_s * fps))
    robot_in = load_robot(model)
    names = [j.name for j in src.joints]
    m = resolve_map(mapping, robot_in, names, str(path))
    robot = robot_with_points(robot_in, m, floating=any(k.contact for k in m.keypoints))
    s = resolve_collision(s, robot)

    job = _job(path, model, mapping, {"chunk_frames": N, "unit": unit, **s.to_dict()})
    work = work_dir(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    if (work / "job.json").is_file():
        try:
            same = json.loads((work / "job.json").read_text(encoding="utf-8")) == job
        except (OSError, ValueError):
            same = False
        if not same:  # another job's (or a damaged) folder: start afresh
            shutil.rmtree(work)
    elif work.exists():
        shutil.rmtree(work)
    work.mkdir(exist_ok=True)
    (work / "job.json").write_text(json.dumps(job), encoding="utf-8")
    frames_path = work / "frames.npy"
    if not frames_path.is_file():
        try:
            _copy_frames(src, frames_path, N)
        except BaseException:  # a bad file: nothing of it left behind
            shutil.rmtree(work, ignore_errors=True)
            raise
    clip = _Clip(src, frames_path, N)  # every pass holds a chunk's frames at most

    q_rest = _rest_q(robot, m)
    frames = point_frames(m)
    K = len(frames)
    is_contact = np.array([k.contact for k in m.keypoints])
    wants = np.array([k.orientation_cost > 0 for k in m.keypoints])
    blend = max(1, round(contact.blend_s * fps))
    al0 = align(clip.motion(0, 1), m, robot, q_rest)  # the clip-wide constants of the alignment
    if K > 1 and (al0.parents < 0).all():
        raise RetargetError(
            f"{path}: the mapped joints form no hierarchy: stream a BVH whose map follows it"
        )
    heights = np.zeros(K)
    ci = np.flatnonzero(is_contact)
    if ci.size:
        heights[ci] = planted_heights(
            robot, [frames[i] for i in ci], al0.rest_points[ci, 2], q_rest
        )
    plan = _plan(clip, m, robot, q_rest, al0, is_contact, wants, heights, contact, fps, blend,
                 s.keep_calibration)  # fmt: skip
    T = plan.T
    starts = list(range(0, T, N))
    if T - starts[-1] < MIN_CHUNK_FRAMES and len(starts) > 1:
        starts.pop()  # a short tail joins the chunk before it
    bounds = [(a, starts[i + 1] if i + 1 < len(starts) else T) for i, a in enumerate(starts)]

    journal = work / "journal.txt"
    done_n = len(journal.read_text(encoding="utf-8").split()) if journal.is_file() else 0
    solver = _new_solver(robot, m, fps, q_rest, s)
    speed_limits = _speed_limits(solver, robot)
    tail = None
    if done_n:
        with np.load(work / f"chunk_{done_n - 1:05d}.npz") as last:
            tail = last["qpos"][-3:].copy()
            solver.failed_ticks = int(last["failed_ticks"])
            solver.clipped_ticks = int(last["clipped_ticks"])
    bar = progress_bar(T, desc=f"retarget {path.name}", unit="frame", enabled=progress,
                       delay=PROGRESS_AFTER_S)  # fmt: skip
    bar.update(bounds[done_n][0] if done_n < len(bounds) else T)
    chunks = _Chunks(clip, plan, m, robot, al0, q_rest, frames, wants, s, blend, fps, solver,
                     heights, is_contact, speed_limits, work, bar)  # fmt: skip
    try:
        for j in range(done_n, len(bounds)):
            if stop_after is not None and j - done_n >= stop_after:
                return None  # type: ignore[return-value]
            tail = _solve_chunk(chunks, j, *bounds[j], tail)
            with open(journal, "a", encoding="utf-8") as fh:
                fh.write(f"{j}\n")
                fh.flush()
                os.fsync(fh.fileno())
    finally:
        bar.close()
    metrics = _assemble(work, out, bounds, m, robot, plan, fps, s.ticks_per_frame, al0, path,
                        done_n)  # fmt: skip
    shutil.rmtree(work, ignore_errors=True)
    return metrics


def _plan(
    clip: _Clip,
    m: RetargetMap,
    robot: RobotModel,
    q_rest: np.ndarray,
    al0: Any,
    is_contact: np.ndarray,
    wants: np.ndarray,
    heights: np.ndarray,
    s: ContactSettings,
    fps: float,
    blend: int,
    keep_calibration: bool,
) -> _Plan:
    """Step 2 of the module docstring: one pass over the frames, then the clip-wide steps."""
    parents = al0.parents
    ci = np.flatnonzero(is_contact)
    lead = [i for i in ci if parents[i] < 0 or not is_contact[parents[i]]]
    legs = {c: (parents[parents[c]], parents[c]) for c in lead
            if parents[c] >= 0 and parents[parents[c]] >= 0}  # fmt: skip
    need = sorted(set(ci) | {i for hk in legs.values() for i in hk})
    col = {k: i for i, k in enumerate(need)}
    n = clip.n
    jump, lowest = np.zeros(max(0, n - 1)), np.zeros(n)
    kept = np.empty((n, len(need), 3))  # filled in place: one copy of the clip's columns
    prev = np.zeros((0, 3))  # the last block's last frame
    for a, mo in clip.blocks():
        b = a + mo.n_frames
        P = mo.positions if a == 0 else np.concatenate([prev[None], mo.positions])
        jump[max(0, a - 1) : b - 1] = frame_jumps(P) if P.shape[0] > 1 else 0.0
        prev = mo.positions[-1]
        al = align(mo, m, robot, q_rest)
        kept[a:b] = al.positions[:, need]
        lowest[a:b] = al.positions[..., 2].min(axis=1)
    skip = 0 if keep_calibration else calibration_from_jumps(jump, fps)
    pos = kept[skip:]
    T = pos.shape[0]
    K = len(m.keypoints)
    flags = np.zeros((T, K), dtype=bool)
    planted = np.zeros((T, ci.size, 3))
    lengths: dict[int, tuple[float, float]] = {}
    if ci.size:
        c_cols = [col[i] for i in ci]
        l_cols = [col[i] for i in lead]
        shift = ground_shift(pos[:, l_cols, 2], heights[lead], s.percentile)
        pos[..., 2] += shift
        flags[:, ci] = detect(pos[:, c_cols], heights[ci], fps, s)
        # pos stays the scaled keypoints (plant returns new targets): the legs' lengths on it.
        planted = plant(pos[:, c_cols], flags[:, ci], heights[ci], fps, s.blend_s)
        for c, (h, k) in legs.items():
            sub = pos[:, [col[h], col[k], col[c]]]
            lengths[c] = _leg_lengths(sub, np.array([-1, 0, 1]), 2)
    else:
        shift = -float(lowest[skip:].min())
    del kept, pos
    plan = _Plan(skip, T, shift, flags, planted, lengths, np.zeros(K, dtype=bool))
    # Which keypoints the clip ever orients (the target rows of every chunk): the orientation
    # step of every window, on the contact keypoints only (the others' is the same each frame).
    for a in range(0, T, clip.block):
        b = min(T, a + clip.block)
        lo, hi = max(0, a - blend), min(T, b + blend)
        pos_w = np.zeros((hi - lo, K, 3))
        pos_w[:, ci] = planted[lo:hi]
        _, oriented = _orientations(m, al0, wants, pos_w, None, flags[lo:hi], blend)
        plan.ever |= oriented[a - lo : b - lo].any(axis=0)
    return plan


def _orientations(
    m: RetargetMap,
    al: Any,
    wants: np.ndarray,
    positions: np.ndarray,
    source_rotations: np.ndarray | None,
    flags: np.ndarray,
    blend: int,
) -> tuple[np.ndarray, np.ndarray]:
    """Orientation targets and their weights on a window, as the pipeline makes them."""
    W = positions.shape[0]
    rotations = np.tile(al.rest_rotations, (W, 1, 1, 1))
    oriented = np.zeros((W, len(m.keypoints)))
    use = wants & al.determined
    if al.rotations is not None:
        if source_rotations is not None:
            rotations[:, use] = source_rotations[:, use]
        oriented[:, use] = 1.0
    _level_planted(m, positions, al.rest_points, al.rest_rotations, rotations, oriented, flags,
                   wants, blend)  # fmt: skip
    return rotations, oriented


@dataclass
class _Chunks:
    """What every chunk's solve shares: the clip, its plan, the robot, the solver."""

    clip: _Clip
    plan: _Plan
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


def _solve_chunk(ch: _Chunks, j: int, a: int, b: int, tail: np.ndarray | None) -> np.ndarray:
    """Targets, solve and figures of frames ``[a, b)``; writes ``chunk_j.npz``; its last 3 q."""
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
    T, skip = plan.T, plan.skip
    lo, hi = max(0, a - blend), min(T, b + blend)
    al = align(ch.clip.motion(skip + lo, skip + hi), m, robot, ch.q_rest)
    ci = np.flatnonzero(is_contact)
    positions = al.positions.copy()
    positions[..., 2] += plan.shift
    scaled = positions.copy()
    flags = plan.flags[lo:hi]
    if ci.size:
        positions[:, ci] = plan.planted[lo:hi]
        for c, L in plan.lengths.items():
            _bend_knee(positions, scaled, al.parents, c, L)
    rotations, oriented = _orientations(m, al, ch.wants, positions, al.rotations, flags, blend)
    boost = np.ones(positions.shape[:2])
    for i in ci:
        boost[:, i] += (ch.s.stance_cost - 1.0) * ramp(flags[:, i], blend)[0]
    i0, i1 = a - lo, b - lo
    targets = _TargetStream(robot, m, ch.frames, positions[i0:i1], rotations[i0:i1],
                            oriented[i0:i1], boost[i0:i1], ever_oriented=plan.ever)  # fmt: skip
    qpos = np.empty((b - a, robot.nq))
    t0, c0 = time.perf_counter(), time.process_time()
    first = None
    t_first = 0.0
    if j == 0:
        q, first = first_frame(solver, robot, al, targets.first(), positions[i0], rotations[i0],
                                oriented[i0], ch.s.collision, fps)  # fmt: skip
        qpos[0] = q
        t_first = time.perf_counter() - t0
        solver.follow(targets.track[1:], q, dt_tick, ticks_per_pose=ticks, out=qpos[1:],
                      progress=bar.update)  # fmt: skip
    else:
        assert tail is not None
        solver.follow(targets.track, tail[-1], dt_tick, ticks_per_pose=ticks, out=qpos,
                      progress=bar.update)  # fmt: skip
    solve_s, cpu_s = time.perf_counter() - t0, time.process_time() - c0
    rows = (b - a) - (1 if j == 0 else 0)
    bar.update((b - a) - rows // 64 * 64)  # follow reported every 64 rows
    aims = MetricTargets(
        frames=ch.frames, names=[k.source for k in m.keypoints],
        targeted=np.array([k.position_cost > 0 for k in m.keypoints]),
        targets=positions[i0:i1], scaled=scaled[i0:i1], contacts=plan.flags[a:b],
        is_contact=is_contact, heights=ch.heights,
    )  # fmt: skip
    stats = _chunk_figures(robot, qpos, tail, fps, aims, ch.speed_limits, j == 0)
    info = {
        "solve_s": solve_s, "solve_cpu_s": cpu_s, "startup_s": t_first,
        "keypoints": targets.count, "first": None if j else first_frame_info(first, t_first),
    }  # fmt: skip
    tmp = ch.work / f".chunk_{j:05d}.npz"
    with open(tmp, "wb") as fh:
        np.savez(
            fh, qpos=qpos, keypoints=positions[i0:i1], robot_points=stats.pop("_points"),
            contacts=plan.flags[a:b], failed_ticks=solver.failed_ticks,
            clipped_ticks=solver.clipped_ticks, info=json.dumps(info), stats=json.dumps(stats),
        )  # fmt: skip
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, ch.work / f"chunk_{j:05d}.npz")
    prev = tail if tail is not None else np.zeros((0, robot.nq))
    return np.concatenate([prev, qpos])[-3:]


def _chunk_figures(
    robot: RobotModel, qpos: np.ndarray, tail: np.ndarray | None, fps: float,
    aims: MetricTargets, speed_limits: np.ndarray, first: bool,
) -> dict[str, Any]:  # fmt: skip
    """Sums, counts and maxima of one chunk (see :func:`_combine`), ``_points`` its robot points;
    ``tail``: the last q before the chunk (speeds and jerk across its start)."""
    frames, targeted, targets, scaled = aims.frames, aims.targeted, aims.targets, aims.scaled
    flags, is_contact, heights = aims.contacts, aims.is_contact, aims.heights
    import mujoco

    data = mujoco.MjData(robot.mj)
    points = np.array([robot_points(robot, frames, q, data)[0] for q in qpos])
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
        "_points": points,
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


def _runs_count(flags: np.ndarray) -> int:
    d = np.diff(np.concatenate([[0], flags.astype(np.int8), [0]]))
    return int((d == 1).sum())


def _assemble(
    work: Path, out: Path, bounds: list[tuple[int, int]], m: RetargetMap, robot: RobotModel,
    plan: _Plan, fps: float, ticks: int, al0: Any, path: Path, resumed: int,
) -> dict[str, Any]:  # fmt: skip
    """The outputs from the chunk files, into a temporary folder renamed to ``out``."""
    from treeik.retarget.formats.treeik import qpos_names

    names = qpos_names(robot)  # the columns of the treeik format's motion.csv
    chunks = [work / f"chunk_{j:05d}.npz" for j in range(len(bounds))]
    T = plan.T
    tmp = make_temp_dir(out)
    try:
        stats, infos = [], []
        with zipfile.ZipFile(tmp / "motion.npz", "w", zipfile.ZIP_DEFLATED) as zf:
            for key, shape, dtype in (
                ("qpos", (T, robot.nq), "<f8"),
                ("keypoints", (T, len(m.keypoints), 3), "<f8"),
                ("robot_points", (T, len(m.keypoints), 3), "<f8"),
                ("contacts", (T, len(m.keypoints)), "|b1"),
            ):
                with zf.open(f"{key}.npy", "w", force_zip64=True) as fh:
                    np.lib.format.write_array_header_2_0(
                        fh, {"descr": dtype, "fortran_order": False, "shape": shape}
                    )
                    for c in chunks:
                        with np.load(c) as z:
                            fh.write(np.ascontiguousarray(z[key]).tobytes())
            small = {
                "fps": np.float64(fps),
                "joint_names": np.array([j.name for j in robot.joints]),
                "qpos_names": np.array(names),
                "frame_names": np.array([k.frame for k in m.keypoints]),
                "source_names": np.array([k.source for k in m.keypoints]),
            }
            for key, value in small.items():
                with zf.open(f"{key}.npy", "w") as fh:
                    np.lib.format.write_array(fh, np.asanyarray(value), allow_pickle=False)
        with open(tmp / "motion.csv", "w", encoding="utf-8") as fh:
            fh.write(",".join(["time", *names]) + "\n")
            for c, (a, _) in zip(chunks, bounds, strict=True):
                with np.load(c) as z:
                    q = z["qpos"]
                    times = (a + np.arange(q.shape[0])) / fps
                    np.savetxt(fh, np.column_stack([times, q]), delimiter=",", fmt="%.9g")
                    stats.append(json.loads(str(z["stats"])))
                    infos.append(json.loads(str(z["info"])))
                    failed, clipped = int(z["failed_ticks"]), int(z["clipped_ticks"])
        metrics = _combine(stats, infos, m, plan, fps, ticks, al0, path, T, len(bounds),
                           bounds[0][1] - bounds[0][0])  # fmt: skip
        metrics.update(failed_ticks=failed, clipped_ticks=clipped)
        metrics["streamed"]["resumed_at_chunk"] = resumed  # chunks done by an earlier run
        (tmp / "metrics.json").write_text(dumps(metrics, indent=2) + "\n", encoding="utf-8")
        merge_dir(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return metrics


def _combine(
    stats: list[dict[str, Any]], infos: list[dict[str, Any]], m: RetargetMap, plan: _Plan,
    fps: float, ticks: int, al0: Any, path: Path, T: int, n_chunks: int, chunk_frames: int,
) -> dict[str, Any]:  # fmt: skip
    """The clip's metrics from its chunks' sums (module docstring)."""

    def total(k: str) -> float:
        return sum(s[k] for s in stats)

    def peak(k: str) -> float:
        return max(s[k] for s in stats)

    n_err = total("n_err")
    n_each = total("n_each")
    aimed = [k.source for k in m.keypoints if k.position_cost > 0]
    sq_each = np.sum([s["sq_each"] for s in stats], axis=0)
    n_jerk = total("n_jerk")
    ci = np.flatnonzero([k.contact for k in m.keypoints])
    solve_s = sum(i["solve_s"] for i in infos)
    cpu_s = sum(i["solve_cpu_s"] for i in infos)
    t_first = infos[0]["startup_s"]
    track = (T - 1) / (solve_s - t_first) if T > 1 and solve_s > t_first else None
    return {
        "keypoint_rms_m": math.sqrt(total("sq_err") / n_err) if n_err else 0.0,
        "keypoint_max_m": peak("max_err"),
        "keypoint_rms_scaled_m": math.sqrt(total("sq_err_scaled") / n_err) if n_err else 0.0,
        "keypoint_rms_each_m": {
            n: math.sqrt(float(v) / n_each) for n, v in zip(aimed, sq_each, strict=True)
        },
        "stance_frames": int(plan.flags[:, ci].sum()),
        "contact_phases": sum(_runs_count(plan.flags[:, c]) for c in ci),
        "stance_height_max_m": peak("height_max"),
        "penetration_max_m": max(0.0, peak("pen")),
        "limit_violations": int(total("limit_violations")),
        "limit_excess_max": peak("limit_excess"),
        "speed_ratio_max": peak("ratio_max"),
        "speed_violations": int(total("speed_violations")),
        "joint_speed_max": peak("speed_max"),
        "first_frames_speed_max": stats[0]["first_speed"],
        "jerk_rms": math.sqrt(total("sq_jerk") / n_jerk) if n_jerk else 0.0,
        "jerk_max": peak("max_jerk"),
        "frames": T, "calibration_frames": plan.skip, "fps": fps,
        "keypoints": infos[0]["keypoints"], "ticks_per_frame": ticks,
        "solve_s": solve_s, "frames_per_s": T / solve_s if solve_s > 0 else math.inf,
        "startup_s": t_first, "track_s": solve_s - t_first,
        "track_frames_per_s": track,
        "solve_cpu_s": cpu_s, "frames_per_cpu_s": T / cpu_s if cpu_s > 0 else math.inf,
        "first_frame": infos[0]["first"],
        "root_scale": al0.root_scale, "map": m.source, "source": str(path),
        "orientation_targets": [m.keypoints[i].source for i in np.flatnonzero(plan.ever)],
        "streamed": {"chunks": n_chunks, "chunk_frames": chunk_frames, "left_out": list(LEFT_OUT),
                     "sole_passes": 0},
    }  # fmt: skip
