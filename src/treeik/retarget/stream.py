"""Retarget a long BVH clip in chunks: bounded memory, resumable, judged as the whole clip.

:func:`retarget_stream` gives the keypoints and contacts of
:func:`~treeik.retarget.pipeline.retarget` on the same clip to the bit, and, solved once
(``sole_passes=0``), its ``qpos`` and robot points to the rounding of the QP's reductions
(~1e-12, the unchunked retarget's own run-to-run rounding; module tests), without holding the
clip: an hour at 120 Hz (432,000 frames) whole takes ~8 GB (the BVH text and its tokens, then
``(T, K, 3, 3)`` target rotations and the pose track), in 60 s chunks 0.5 GB (docs/scale.md).
With the sole passes and the chatter repair (the default, step 5) each chunk's are run on a
window around it: its figures are the whole clip's within the tolerance step 5 states.

How the clip-wide steps stay exact:

1. The BVH's channel rows are copied into ``frames.npy`` in the work folder, block by block
   (:meth:`~treeik.retarget.bvh.BVHStream.blocks`); every later pass reads its frames there.
2. A plan pass keeps, per frame, only what the clip-wide steps need: the joints' largest jump
   (the calibration pose), the scaled positions of the contact keypoints and of the hips and
   knees above them (the ground shift's percentile, contact detection with its hysteresis,
   planting, the legs' median lengths), each keypoint's lowest height, in ``plan_*.npy`` files
   of the work folder (:class:`~treeik.retarget.stream_plan.Columns`); the clip-wide steps then
   read them a block of frames at a time (:data:`~treeik.retarget.stream_plan.PLAN_BLOCK_FRAMES`:
   the hysteresis carried from block to block, the rest on windows cut where no contact's
   reach crosses) and write the contacts and planted targets there, which the chunks read back
   by frame ranges: the plan's memory does not grow with the clip but for the percentiles'
   and the legs' medians' series, read whole while each is taken: 8 bytes a frame a series,
   the ground shift's legs together (docs/scale.md).
3. Each chunk of N frames is aligned on a window reaching ``blend`` frames (the contact blend)
   beyond both its ends, so the fades into and out of planted phases
   (:func:`~treeik.retarget.contacts.ramp`) see every run they would see in the whole clip;
   its targets are those frames' rows of the whole clip's targets.
4. The QP solver carries on from the last chunk's last ``q``: its ticks depend on ``q`` and
   the frame's targets only, so ``follow`` over two chunks is ``follow`` over their union.
5. The sole passes and the chatter repair are the whole clip's
   (:func:`~treeik.retarget.passes.refine`), run on a window reaching
   :data:`~treeik.retarget.stream_chunk.MARGIN_S` (2 s) beyond both ends of the chunk, as many
   as the whole clip runs: the chunks are swept with the two that always run
   (:data:`~treeik.retarget.feet.MIN_SOLE_PASSES`), each counting what the verdict on another
   reads of its frames (:func:`~treeik.retarget.feet.settle_counts`: O(1) a chunk, in its
   journal line); summed, they are the whole clip's verdict
   (:func:`~treeik.retarget.feet.settled_by`), and while it is "not settled" the chunks are
   swept again with one pass more (up to ``sole_passes``), its late passes told the clip's
   verdict instead of judging its window. A later sweep starts each chunk from its window's
   passes in the sweep before (:class:`~treeik.retarget.passes.SoleState`, kept on disk in
   ``passesP_NNNNN.npz``, :func:`~treeik.retarget.stream_chunk.save_prior`: written after its
   passes, removed once the next sweep's journal line for that chunk is in) and runs only the
   new pass: memory as one sweep's; a Booster T1 hop clip that needs four passes, 2 s chunks,
   2.0x the CPU time of the whole clip (4.8x when every sweep solved every chunk afresh;
   docs/scale.md). The passes so kept are those an afresh sweep would run, but for daqp's warm
   starts (:mod:`treeik.solvers.qp_backends`: its answer within its tolerance of where it
   starts, amplified by the passes' thresholds: 1e-5 rad on T1; cold starts, the same bits).
   A window's first solve is step 4's (each frame solved first once: the last chunk's solve
   of the overlap is carried in). Each pass keeps the last chunk's result of the overlap's frames
   before the chunk, and on to where a re-solve from there is the whole clip's
   (:func:`~treeik.retarget.stream_chunk.kept_to`: a frame the pass left alone, or two inside
   one re-solve window); it re-solves from there on. The chunk keeps its own frames, its first
   :data:`~treeik.retarget.stream_chunk.SEAM_FRAMES` faded from the last chunk's result of them
   onto its own (no step jumps at a seam). The margin covers the passes' local reach (a lift's
   spread and fade, 12 frames at 120 Hz; a re-solve window's 2-frame lead and 24-frame blend;
   a chatter window's 8-frame pad and 3-frame reach), not all of it: a foot's slide is held
   from its touchdown and the feet's spread at its largest through a contact (a contact longer
   than the margin), and where a pass re-solves every frame past a seam (a re-solve carried on
   until it joins the last pass's trajectory, the tracker forgetting its start slowly) the
   chunk's pass starts from the last chunk's frame, not the whole clip's state. So the result
   is the whole clip's to rounding where neither happens, and otherwise bounded by measurement,
   not by construction (hop clip in 2 s chunks, walk in 10 s chunks: docs/scale.md; the tests
   hold every frame within the passes' own join tolerance,
   :data:`~treeik.retarget.sole_windows.JOIN_TOL`, 0.02, and the figures within
   ``tests/test_stream_passes.py``'s stated tolerance).

Resumable: each chunk's arrays go to ``chunk_NNNNN.npz`` (written whole, then renamed; in a
sweep that may be followed by another, its passes to ``passesP_NNNNN.npz`` too) and a
line in ``journal.txt`` (:func:`read_journal`: its sweep, its counts for the verdict); a rerun of
the same job (same file, size and modification time, robot, map and settings: ``job.json``)
continues after the last chunk in the journal, in its sweep (``streamed.sweeps``), with a new
solver, what that chunk carried into the next (its last ``q``, its first solve of the overlap,
its result of the next chunk's first frames, the open stances) and the counts of failed and
clipped ticks so far: the same bits as an uninterrupted run. The
outputs (``motion.npz``, ``motion.csv``, ``metrics.json``; no plots) are assembled from the
chunk files at the end, a chunk in memory at a time, through the unchunked clip's writers
(:mod:`treeik.retarget.formats.treeik`: the same bytes for the same motion, ``motion.npz``
uncompressed), into a temporary folder renamed into place, and the work folder
(``.OUT.stream`` beside ``OUT``) is removed.

Metrics of a streamed clip: those of :data:`STREAM_METRICS` combine exactly from per-chunk
figures (shares and counts by counts, maxima by max, RMS by sums of squares; speeds and jerk
take the previous chunk's last frames in; a stance open at a chunk's last frame carries its
touchdown and last point into the next, :func:`~treeik.retarget.metrics.stance_slides`, so the
stance slides, their 95th percentile over every stance foot-frame's slide, and the drift are
the whole clip's). The geometry figures (:mod:`treeik.retarget.quality`,
pinned and forced among them) and the collision pairs' minimum distance are the whole clip's
:func:`~treeik.retarget.metrics.compute_metrics` run on each chunk's frames and combined by
:data:`~treeik.retarget.stream_output.QUALITY_RULES` (shares weighted by the frames they
count), the chatter counted across the seams (the last :data:`~treeik.retarget.stream_chunk.TAIL`
q carried in), every frame's limb angles kept for their mean and 95th percentile. The series
of every frame (limb angles, slides) stay in the work folder while the chunks run, joined
there at the end and read back memory-mapped for NumPy's own figures
(:func:`~treeik.retarget.stream_output._spooled`: 8 bytes a value, ~28 MB for an hour's limb
angles, when the chunks' memory is freed). Equal to the unchunked clip's to rounding but for
non-skating: a chunk's first frame is judged against the frame after it (as a clip's first
frame is), at most one foot-frame per foot and seam. Left out (:data:`LEFT_OUT`): none.

The parts: :mod:`~treeik.retarget.stream_plan` (steps 1-3: the frames, the job, the plan, the
chunks' bounds), :mod:`~treeik.retarget.stream_chunk` (steps 4-5: a chunk's targets, solve,
passes and figures), :mod:`~treeik.retarget.stream_output` (the outputs and the combined
metrics); this module wires them.
"""

from __future__ import annotations

import ctypes
import json
import os
import shutil
from pathlib import Path
from typing import Any

import numpy as np

from treeik.errors import TreeikError
from treeik.model import RobotModel
from treeik.progress import progress_bar
from treeik.retarget.align import align, point_frames
from treeik.retarget.contacts import planted_heights
from treeik.retarget.feet import MIN_SOLE_PASSES, settled_by
from treeik.retarget.mapping import RetargetMap, robot_with_points
from treeik.retarget.pipeline import load_robot, new_solver, resolve_map
from treeik.retarget.self_collision import resolve_collision
from treeik.retarget.settings import (
    RetargetError,
    RetargetSettings,
    positive_setting,
    settings_from,
)
from treeik.retarget.sources import open_stream
from treeik.retarget.stream_chunk import MARGIN_S, Chunks, load_carry, prior_file, solve_chunk
from treeik.retarget.stream_output import LEFT_OUT, STREAM_METRICS, assemble
from treeik.retarget.stream_plan import (
    MIN_CHUNK_FRAMES,
    chunk_bounds,
    job_of,
    open_work,
    plan_clip,
)
from treeik.retarget.targets import dof_speed_limits, rest_q
from treeik.runner import PROGRESS_AFTER_S

__all__ = ["CHUNK_S", "LEFT_OUT", "MIN_CHUNK_FRAMES", "STREAM_METRICS", "retarget_stream",
           "work_dir"]  # fmt: skip

#: [s]: default chunk length.
CHUNK_S = 60.0
#: [bytes]: glibc's mmap threshold while a clip is streamed (:func:`fixed_mmap_threshold`).
MMAP_THRESHOLD = 256 * 1024
_M_MMAP_THRESHOLD = -3  # glibc's mallopt parameter


def fixed_mmap_threshold() -> bool:
    """Fix glibc's mmap threshold at :data:`MMAP_THRESHOLD` for the rest of the process, unless
    ``MALLOC_MMAP_THRESHOLD_`` is set; False off glibc. Its default threshold rises to the
    largest block freed (up to 32 MB), so the chunks' large temporaries come from the heap,
    whose freed holes stay resident and whose extent grew the peak ~1 MB a 60 s chunk; fixed,
    they are mapped and unmapped: the peak stays flat over the chunks, at ~4 % more CPU time
    (docs/scale.md). ``treeik retarget --chunk-s`` calls it; :func:`retarget_stream` does not
    (a library does not change its caller's allocator): call it first, or set the variable."""
    if "MALLOC_MMAP_THRESHOLD_" in os.environ:
        return False
    try:
        mallopt = ctypes.CDLL(None).mallopt
    except (OSError, AttributeError, TypeError):  # not glibc (macOS, Windows, musl's lacks it)
        return False
    return bool(mallopt(_M_MMAP_THRESHOLD, MMAP_THRESHOLD))


def read_journal(journal: Path) -> list[dict[str, Any]]:
    """The chunks a streamed job has solved, one JSON line each: its sweep's pass count
    (``passes``), ``chunk``, ``settle`` (:func:`~treeik.retarget.feet.settle_counts` after its
    passes), its ``solve_s`` and ``solve_cpu_s`` [s], and how many passes its window ``ran``."""
    if not journal.is_file():
        return []
    return [json.loads(line) for line in journal.read_text(encoding="utf-8").splitlines() if line]


def another_pass(P: int, rows: list[dict[str, Any]], most: int) -> bool:
    """Whether the whole clip, after ``P`` sole passes (its chunks' journal ``rows``), runs one
    more (at most ``most``): as :func:`~treeik.retarget.passes.refine`, past
    :data:`~treeik.retarget.feet.MIN_SOLE_PASSES` while the soles are not settled (the chunks'
    counts summed, their lowest heights' minimum), unless no window had anything to correct."""
    if not MIN_SOLE_PASSES <= P < most or max(r["ran"] for r in rows) < P:
        return False
    c = np.array([r["settle"] for r in rows], dtype=float)
    counts = c.sum(axis=0)
    counts[1] = c[:, 1].min()
    return not settled_by(counts.tolist())


def work_dir(out_dir: str | Path) -> Path:
    """The work folder of a streamed retarget into ``out_dir``: ``.OUT.stream`` beside it."""
    out = Path(out_dir)
    return out.parent / f".{out.name}.stream"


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

    job = job_of(path, model, mapping, {"chunk_frames": N, "unit": unit, **s.to_dict()})
    work = work_dir(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    clip = open_work(work, job, src, N)

    q_rest = rest_q(robot, m)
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
    plan = plan_clip(clip, m, robot, q_rest, al0, is_contact, wants, heights, contact, fps,
                     blend, s.keep_calibration)  # fmt: skip
    T = plan.T
    bounds = chunk_bounds(T, N)

    journal = work / "journal.txt"
    done = read_journal(journal)
    resumed = len(done)
    solver = new_solver(robot, m, fps, q_rest, s)
    speed_limits = dof_speed_limits(solver, robot)
    # Step 5's sweeps: the passes that always run, then one more while the whole clip's soles
    # are not settled (feet.soles_settled on every chunk's counts, summed).
    P = min(s.sole_passes, MIN_SOLE_PASSES) if is_contact.any() else 0
    solved = 0
    while True:
        rows = [r for r in done if r["passes"] == P]
        if len(rows) == len(bounds):
            if not another_pass(P, rows, s.sole_passes):
                break
            P += 1
            continue
        carry = None
        solver.failed_ticks = solver.clipped_ticks = 0
        if rows:
            last = work / f"chunk_{len(rows) - 1:05d}.npz"
            carry = load_carry(last)
            with np.load(last) as z:
                solver.failed_ticks = int(z["failed_ticks"])
                solver.clipped_ticks = int(z["clipped_ticks"])
        desc = f"retarget {path.name}" + (f" ({P} sole passes)" if P > MIN_SOLE_PASSES else "")
        bar = progress_bar(T, desc=desc, unit="frame", enabled=progress,
                           delay=PROGRESS_AFTER_S)  # fmt: skip
        bar.update(bounds[len(rows)][0])
        # The passes' windows reach MARGIN_S beyond the chunk (none: solved once, no margin).
        margin = round(MARGIN_S * fps) if P else 0
        judge = MIN_SOLE_PASSES <= P < s.sole_passes  # the verdict on one more pass is read
        chunks = Chunks(clip, plan, m, robot, al0, q_rest, frames, wants,
                        s.with_overrides(sole_passes=P), blend, fps, solver, heights,
                        is_contact, speed_limits, work, bar, margin, judge,
                        later=P > MIN_SOLE_PASSES)  # fmt: skip
        try:
            for j in range(len(rows), len(bounds)):
                if stop_after is not None and solved >= stop_after:
                    return None  # type: ignore[return-value]
                carry = solve_chunk(chunks, j, *bounds[j], carry)
                row = {"passes": P, "chunk": j, "settle": list(carry.settle),
                       "solve_s": carry.spent[0], "solve_cpu_s": carry.spent[1],
                       "ran": carry.spent[2]}  # fmt: skip
                with open(journal, "a", encoding="utf-8") as fh:
                    fh.write(json.dumps(row, separators=(",", ":")) + "\n")  # a token a line
                    fh.flush()
                    os.fsync(fh.fileno())
                done.append(row)
                solved += 1
                prior_file(work, P - 1, j).unlink(missing_ok=True)  # the last sweep's, read
        finally:
            bar.close()
    earlier = [r for r in done if r["passes"] != P]  # the sweeps before the last one's
    spent = (sum(r["solve_s"] for r in earlier), sum(r["solve_cpu_s"] for r in earlier))
    run = {"resumed_at_chunk": resumed, "sweeps": len({r["passes"] for r in done}) or 1}
    metrics = assemble(work, out, bounds, m, robot, plan, fps, s.ticks_per_frame, al0, path,
                       run, spent)  # fmt: skip
    shutil.rmtree(work, ignore_errors=True)
    return metrics
