"""A streamed retarget's plan: the clip's frames in the work folder, the job that a rerun
resumes, the clip-wide steps in one pass over the frames, and the chunks' bounds (steps 1-3
of :mod:`treeik.retarget.stream`)."""

from __future__ import annotations

import hashlib
import json
import os
import shutil
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from treeik.model import RobotModel
from treeik.retarget.align import align
from treeik.retarget.bvh import BVHStream
from treeik.retarget.contacts import (
    ContactSettings,
    clean_runs,
    ground_shift,
    hysteresis_blocks,
    plant,
    quiet_windows,
    runs_of,
)
from treeik.retarget.mapping import RetargetMap
from treeik.retarget.pipeline import calibration_from_jumps, frame_jumps
from treeik.retarget.planted_turn import planted_in_reach
from treeik.retarget.targets import level_planted

#: Fewest frames a chunk may have (the jerk of a chunk's first frames needs 3 before them).
MIN_CHUNK_FRAMES = 8
VERSION = 5  # of the work folder's layout (5: a chunk's passes kept for the next sweep)


@dataclass
class Plan:
    """The clip-wide results of the plan pass (module docstring, step 2); what every frame
    has is on disk in the work folder (:class:`Columns`), read back a window at a time."""

    skip: int
    T: int
    shift: float  # added to every keypoint's z (the ground shift, or minus the lowest z)
    flags: Columns  # (K, T) contacts; ``flags[lo:hi]`` gives ``(hi - lo, K)``
    planted: Columns  # (C, T, 3) planted contact keypoints; ``planted[lo:hi]``: (hi - lo, C, 3)
    lengths: dict[int, tuple[float, float]]  # leg lengths by lead contact keypoint
    ever: np.ndarray  # (K,) oriented somewhere in the clip
    stance_frames: int = 0  # contact frames, summed over the contact keypoints
    contact_phases: int = 0  # contacts (runs of contact frames), summed likewise


#: Frames the plan's contact steps read at a time (detection, planting, the planted turn; a
#: contact longer than this is read whole): its working set, ~100 bytes a frame.
PLAN_BLOCK_FRAMES = 16384


class Columns:
    """A ``(n, T, ...)`` array in a ``.npy`` file of the work folder, each of its ``n`` columns'
    frames contiguous, read and written by frame ranges. Never memory-mapped: the pages of a
    mapping read count in the process's resident memory until it is unmapped."""

    def __init__(self, path: Path, shape: tuple[int, ...], dtype: str):
        self.path, self.shape, self.dtype = path, shape, np.dtype(dtype)
        self.tail = shape[2:]
        self.frame = self.dtype.itemsize * int(np.prod(self.tail, dtype=int))  # bytes a frame
        with open(path, "wb") as fh:  # zeros, as a sparse file
            header = {"descr": self.dtype.str, "fortran_order": False, "shape": shape}
            np.lib.format.write_array_header_1_0(fh, header)
            self.offset = fh.tell()
            fh.truncate(self.offset + shape[0] * shape[1] * self.frame)

    def read(self, c: int, lo: int, hi: int) -> np.ndarray:
        """Column ``c``'s frames ``[lo, hi)``."""
        with open(self.path, "rb") as fh:
            fh.seek(self.offset + (c * self.shape[1] + lo) * self.frame)
            count = (hi - lo) * self.frame // self.dtype.itemsize
            return np.fromfile(fh, dtype=self.dtype, count=count).reshape(hi - lo, *self.tail)

    def write(self, c: int, lo: int, values: np.ndarray) -> None:
        """Column ``c``'s frames from ``lo`` on: ``values``."""
        with open(self.path, "r+b") as fh:
            fh.seek(self.offset + (c * self.shape[1] + lo) * self.frame)
            fh.write(np.ascontiguousarray(values, dtype=self.dtype).tobytes())

    def __getitem__(self, frames: slice) -> np.ndarray:
        """Every column's frames ``[lo, hi)``: ``(hi - lo, n, ...)``."""
        lo, hi, _ = frames.indices(self.shape[1])
        hi = max(lo, hi)
        out = np.empty((hi - lo, self.shape[0], *self.tail), dtype=self.dtype)
        for c in range(self.shape[0]):
            out[:, c] = self.read(c, lo, hi)
        return out


class WorkClip:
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


def copy_frames(src: BVHStream, path: Path, block: int) -> None:
    """The BVH's channel rows into ``path`` (a ``.npy``), block by block, then renamed."""
    tmp = path.with_suffix(".npy.part")
    with open(tmp, "wb") as fh:
        np.lib.format.write_array_header_1_0(
            fh, {"descr": "<f8", "fortran_order": False, "shape": (src.n_frames, src.n_channels)}
        )
        for rows in src.blocks(block):
            fh.write(np.ascontiguousarray(rows, dtype="<f8").tobytes())
    os.replace(tmp, path)


def job_of(path: Path, robot: Any, mapping: Any, settings: dict[str, Any]) -> dict[str, Any]:
    """What identifies a streamed job: a rerun with the same job resumes."""
    st = path.stat()
    m = mapping
    if m is not None and not isinstance(m, RetargetMap):
        m = hashlib.sha256(Path(m).read_bytes()).hexdigest()
    elif isinstance(m, RetargetMap):
        m = repr(m)
    return {
        "version": VERSION,
        "motion": str(path.resolve()),
        "size": st.st_size,
        "mtime_ns": st.st_mtime_ns,
        "robot": robot if isinstance(robot, str) else repr(robot),
        "map": m,
        "settings": settings,
    }


def plan_clip(
    clip: WorkClip,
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
) -> Plan:
    """Step 2 of the module docstring: one pass over the frames, then the clip-wide steps, a
    block of frames at a time (:data:`PLAN_BLOCK_FRAMES`): what they make for every frame goes
    to the work folder, so the plan's memory does not grow with the clip."""
    parents = al0.parents
    ci = np.flatnonzero(is_contact)
    lead = [i for i in ci if parents[i] < 0 or not is_contact[parents[i]]]
    legs = {c: (parents[parents[c]], parents[c]) for c in lead
            if parents[c] >= 0 and parents[parents[c]] >= 0}  # fmt: skip
    need = sorted(set(ci) | {i for hk in legs.values() for i in hk})
    work, n, K = clip.path.parent, clip.n, len(m.keypoints)
    kept = Columns(work / "plan_kept.npy", (len(need), n, 3), "<f8")  # the scaled columns
    series = Columns(work / "plan_series.npy", (2, n), "<f8")  # each frame's jump, lowest z
    _frame_pass(clip, m, robot, q_rest, need, kept, series)
    # The calibration's and the ground shift's percentiles read a series whole (8 bytes a frame:
    # 3.5 MB an hour), one at a time.
    skip = 0 if keep_calibration else calibration_from_jumps(series.read(0, 0, n - 1), fps)
    T = n - skip
    flags = Columns(work / "plan_flags.npy", (K, T), "|b1")
    planted = Columns(work / "plan_planted.npy", (ci.size, T, 3), "<f8")
    plan = Plan(skip, T, 0.0, flags, planted, {}, np.zeros(K, dtype=bool))
    if ci.size:
        z = np.stack([kept.read(need.index(i), skip, n)[:, 2] for i in lead], axis=1)
        plan.shift = ground_shift(z, heights[lead], s.percentile)
        del z
        cols = _Scaled(kept, need, skip, plan.shift)
        _contacts(plan, cols, ci, heights, fps, s, al0.root_scale, blend)
        for c, (h, k) in legs.items():
            plan.lengths[c] = _leg_lengths(cols, (h, k, c), T, series)
        _turn(plan, cols, al0.ankles, is_contact, blend)
    else:
        plan.shift = -min(float(series.read(1, a, min(n, a + clip.block)).min())
                          for a in range(skip, n, clip.block))  # fmt: skip
    # Which keypoints the clip ever orients (the target rows of every chunk): the orientation
    # step of every window, on the contact keypoints only (the others' is the same each frame).
    for a in range(0, T, clip.block):
        b = min(T, a + clip.block)
        lo, hi = max(0, a - blend), min(T, b + blend)
        pos_w = np.zeros((hi - lo, K, 3))
        pos_w[:, ci] = planted[lo:hi]
        _, oriented = orientations(m, al0, wants, pos_w, None, flags[lo:hi], blend)
        plan.ever |= oriented[a - lo : b - lo].any(axis=0)
    return plan


def _frame_pass(
    clip: WorkClip, m: RetargetMap, robot: RobotModel, q_rest: np.ndarray, need: list[int],
    kept: Columns, series: Columns,
) -> None:  # fmt: skip
    """The one pass over the clip's frames: each frame's largest joint jump to the next (the
    calibration pose), its keypoints' lowest height, the scaled columns ``need``."""
    prev = np.zeros((0, 3))  # the last block's last frame
    for a, mo in clip.blocks():
        P = mo.positions if a == 0 else np.concatenate([prev[None], mo.positions])
        series.write(0, max(0, a - 1), frame_jumps(P) if P.shape[0] > 1 else np.zeros(0))
        prev = mo.positions[-1]
        al = align(mo, m, robot, q_rest)
        for j, i in enumerate(need):
            kept.write(j, a, al.positions[:, i])
        series.write(1, a, al.positions[..., 2].min(axis=1))


class _Scaled:
    """The plan's scaled columns of the frames after the calibration, shifted onto the
    ground (``pos`` of the whole clip's steps), read from ``kept`` a window at a time."""

    def __init__(self, kept: Columns, need: list[int], skip: int, shift: float):
        self.kept, self.need, self.skip, self.shift = kept, need, skip, shift
        self.col = {k: i for i, k in enumerate(need)}

    def read(self, k: int, lo: int, hi: int) -> np.ndarray:
        """Keypoint ``k``'s ``(hi - lo, 3)`` frames ``[lo, hi)``."""
        p = self.kept.read(self.col[k], self.skip + lo, self.skip + hi)
        p[:, 2] += self.shift
        return p


def _contacts(
    plan: Plan, cols: _Scaled, ci: np.ndarray, heights: np.ndarray, fps: float,
    s: ContactSettings, scale: float, blend: int,
) -> None:  # fmt: skip
    """Each contact keypoint's flags (:func:`~treeik.retarget.contacts.detect`) and planted
    targets (:func:`~treeik.retarget.contacts.plant`) into the plan's files, a window at a
    time: the hysteresis carried from block to block, the cleaning and the planting on
    windows cut where no contact's reach crosses (:func:`quiet_windows`)."""
    T, B = plan.T, PLAN_BLOCK_FRAMES
    for j, c in enumerate(ci):

        def flags(lo: int, hi: int, c: int = c) -> np.ndarray:
            return plan.flags.read(c, lo, hi)

        def pos(lo: int, hi: int, c: int = c) -> np.ndarray:
            return cols.read(c, lo, hi)

        for lo, on in hysteresis_blocks(pos, T, heights[c], fps, s, scale, B):
            plan.flags.write(c, lo, on)
        for lo, hi in quiet_windows(flags, T, B, s.bridge_frames + 1):
            on = flags(lo, hi)
            clean_runs(on, s)
            plan.flags.write(c, lo, on)
            plan.stance_frames += int(on.sum())
            plan.contact_phases += len(runs_of(on))
        for lo, hi in quiet_windows(flags, T, B, blend):
            out = plant(pos(lo, hi)[:, None], flags(lo, hi)[:, None], heights[[c]], fps, s.blend_s)
            plan.planted.write(j, lo, out[:, 0])


def _leg_lengths(
    cols: _Scaled, leg: tuple[int, int, int], T: int, series: Columns
) -> tuple[float, float]:
    """:func:`~treeik.retarget.targets.leg_lengths` of the hip, knee and contact keypoints
    ``leg`` on the scaled frames: the medians of each frame's thigh and shin, each frame's
    lengths kept in ``series`` (its two rows reused) a block at a time, each row then read
    whole for its median (8 bytes a frame, as the calibration's percentile)."""
    h, k, c = leg
    for lo in range(0, T, PLAN_BLOCK_FRAMES):
        hi = min(T, lo + PLAN_BLOCK_FRAMES)
        sub = np.stack([cols.read(i, lo, hi) for i in (h, k, c)], axis=1)
        series.write(0, lo, np.linalg.norm(sub[:, 1] - sub[:, 0], axis=-1))
        series.write(1, lo, np.linalg.norm(sub[:, 2] - sub[:, 1], axis=-1))
    return float(np.median(series.read(0, 0, T))), float(np.median(series.read(1, 0, T)))


def _turn(plan: Plan, cols: _Scaled, ankles: Any, is_contact: np.ndarray, blend: int) -> None:
    """The planted feet turned into their legs' reach
    (:func:`~treeik.retarget.planted_turn.planted_in_reach`), one leg at a time on windows
    cut where its foot is up twice the blend each side (as far as a block of the turn reads)."""
    need, ci = cols.need, list(np.flatnonzero(is_contact))
    for chain in ankles:
        if not {chain.ankle, chain.knee, chain.hip, *chain.foot} <= set(need):
            continue  # not turned (planted_in_reach's own test)

        def down(lo: int, hi: int, foot: tuple[int, ...] = chain.foot) -> np.ndarray:
            return np.any([plan.flags.read(i, lo, hi) for i in foot], axis=0)

        for lo, hi in quiet_windows(down, plan.T, PLAN_BLOCK_FRAMES, 2 * max(1, blend)):
            pos = np.stack([plan.planted.read(ci.index(i), lo, hi) if is_contact[i]
                            else cols.read(i, lo, hi) for i in need], axis=1)  # fmt: skip
            flags = np.stack([plan.flags.read(i, lo, hi) for i in need], axis=1)
            planted_in_reach([chain], pos, flags, blend, columns=need)
            for i in chain.foot:
                if i != chain.ankle and is_contact[i]:
                    plan.planted.write(ci.index(i), lo, pos[:, need.index(i)])


def orientations(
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
    level_planted(m, positions, al.rest_points, al.rest_rotations, rotations, oriented, flags,
                  wants, blend, al.ankles)  # fmt: skip
    return rotations, oriented


def open_work(work: Path, job: dict[str, Any], src: BVHStream, block: int) -> WorkClip:
    """The work folder of ``job``: kept when a rerun's job is the same (it resumes), else
    started afresh; its ``frames.npy`` copied from ``src`` once (nothing left on a bad file)."""
    if (work / "job.json").is_file():
        try:
            # as JSON reads it back (a setting's tuple is a list there)
            same = json.loads((work / "job.json").read_text(encoding="utf-8")) == json.loads(
                json.dumps(job)
            )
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
            copy_frames(src, frames_path, block)
        except BaseException:  # a bad file: nothing of it left behind
            shutil.rmtree(work, ignore_errors=True)
            raise
    return WorkClip(src, frames_path, block)  # every pass holds a chunk's frames at most


def chunk_bounds(T: int, N: int) -> list[tuple[int, int]]:
    """Frames ``[a, b)`` of each chunk of ``N`` frames; a tail shorter than
    :data:`MIN_CHUNK_FRAMES` joins the chunk before it."""
    starts = list(range(0, T, N))
    if T - starts[-1] < MIN_CHUNK_FRAMES and len(starts) > 1:
        starts.pop()
    return [(a, starts[i + 1] if i + 1 < len(starts) else T) for i, a in enumerate(starts)]
