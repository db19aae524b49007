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
from treeik.retarget.contacts import ContactSettings, detect, ground_shift, plant
from treeik.retarget.mapping import RetargetMap
from treeik.retarget.pipeline import calibration_from_jumps, frame_jumps
from treeik.retarget.planted_turn import planted_in_reach
from treeik.retarget.targets import leg_lengths, level_planted

#: Fewest frames a chunk may have (the jerk of a chunk's first frames needs 3 before them).
MIN_CHUNK_FRAMES = 8
VERSION = 5  # of the work folder's layout (5: a chunk's passes kept for the next sweep)


@dataclass
class Plan:
    """The clip-wide results of the plan pass (module docstring, step 2)."""

    skip: int
    T: int
    shift: float  # added to every keypoint's z (the ground shift, or minus the lowest z)
    flags: np.ndarray  # (T, K) contacts
    planted: np.ndarray  # (T, C, 3) planted contact keypoints
    lengths: dict[int, tuple[float, float]]  # leg lengths by lead contact keypoint
    ever: np.ndarray  # (K,) oriented somewhere in the clip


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
        flags[:, ci] = detect(pos[:, c_cols], heights[ci], fps, s, al0.root_scale)
        # pos stays the scaled keypoints (plant returns new targets): the legs' lengths on it.
        planted = plant(pos[:, c_cols], flags[:, ci], heights[ci], fps, s.blend_s)
        for c, (h, k) in legs.items():
            sub = pos[:, [col[h], col[k], col[c]]]
            lengths[c] = leg_lengths(sub, np.array([-1, 0, 1]), 2)
        # The feet turned into their legs' reach, as prepare turns them: in pos itself, its
        # scaled columns read no more (no second copy of the clip's columns).
        pos[:, c_cols] = planted
        planted_in_reach(al0.ankles, pos, flags[:, need], blend, columns=need)
        planted = pos[:, c_cols]
    else:
        shift = -float(lowest[skip:].min())
    del kept, pos
    plan = Plan(skip, T, shift, flags, planted, lengths, np.zeros(K, dtype=bool))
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
