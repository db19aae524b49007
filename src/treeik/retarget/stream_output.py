"""A streamed retarget's outputs: ``motion.npz`` and ``motion.csv`` from the chunk files
through the unchunked clip's writers, and the metrics that combine exactly from the chunks'
figures (:mod:`treeik.retarget.stream`)."""

from __future__ import annotations

import json
import math
import os
import shutil
from collections.abc import Iterator
from contextlib import ExitStack
from pathlib import Path
from typing import Any

import numpy as np

from treeik.atomic import make_temp_dir, merge_dir, stage_file
from treeik.jsonio import dumps
from treeik.model import RobotModel
from treeik.npzio import BlockArray
from treeik.retarget.chatter_repair import repair_metrics
from treeik.retarget.formats.treeik import write_motion_csv, write_motion_npz
from treeik.retarget.mapping import RetargetMap
from treeik.retarget.metrics import slide_figures
from treeik.retarget.output import OUTPUT_FILES, remove_stale
from treeik.retarget.quality import limb_angle_figures
from treeik.retarget.stream_plan import Plan

#: The metrics a streamed clip reports, combined exactly from its chunks.
STREAM_METRICS = (
    "keypoint_rms_m", "keypoint_max_m", "keypoint_rms_scaled_m", "keypoint_rms_each_m",
    "stance_frames", "contact_phases", "stance_slide_p95_m", "stance_slide_max_m",
    "stance_drift_max_m", "stance_height_max_m", "penetration_max_m",
    "limit_violations", "limit_excess_max", "speed_ratio_max", "speed_violations",
    "joint_speed_max", "first_frames_speed_max", "jerk_rms", "jerk_max",
)  # fmt: skip
#: The metrics of an unchunked retarget a streamed one leaves out: none (the stance slides and
#: drift carry the stances open at a seam into the next chunk,
#: :func:`~treeik.retarget.metrics.stance_slides`).
LEFT_OUT: tuple[str, ...] = ()
#: How each of the whole clip's figures (:func:`~treeik.retarget.metrics.compute_metrics`) of
#: a chunk's frames combines over the chunks: a share weighted by the chunk's frames (or by
#: the count it is a share of), a count summed, the least or largest, per-hinge shares
#: weighted by frames, pair counts summed, or the same in every chunk. The chatter (counted
#: across the seams, :func:`~treeik.retarget.stream_chunk.seam_chatter`) and the limb angles
#: (each frame's kept) are combined apart.
QUALITY_RULES: dict[str, tuple[str, str | None]] = {
    "nonpenetration_share": ("share", None), "nonpenetration_all_geoms_share": ("share", None),
    "feasibility_share": ("share", None), "pinned_share": ("share", None),
    "forced_share": ("share", None), "self_penetration_share": ("share", None),
    "nonfloating_share": ("share", "foot_down_frames"),
    "nonskating_share": ("share", "foot_near_floor_frames"),
    "foot_down_frames": ("sum", None), "foot_near_floor_frames": ("sum", None),
    "pinned_frames": ("sum", None), "forced_frames": ("sum", None),
    "self_penetration_frames": ("sum", None), "quality_s": ("sum", None),
    "lowest_geom_min_m": ("min", None), "lowest_all_geoms_min_m": ("min", None),
    "collision_min_distance_m": ("min", None), "self_penetration_max_m": ("max", None),
    "limit_near_share_each": ("each", None), "pinned_share_each": ("each", None),
    "forced_share_each": ("each", None), "self_penetration_pairs": ("pairs", None),
    "geometry_geoms": ("same", None), "geometry_geom_set": ("same", None),
    "self_penetration_excluded": ("same", None), "collision_pairs": ("same", None),
}  # fmt: skip


def combine_quality(
    parts: list[dict[str, Any]], n: list[int], chatter: list[dict[str, Any]],
    angles: dict[str, np.ndarray],
) -> dict[str, Any]:  # fmt: skip
    """The clip's geometry figures from its chunks' (``parts``, by :data:`QUALITY_RULES`),
    ``n`` frames each; ``chatter`` their seam counts; ``angles`` every frame's limb angles."""
    out: dict[str, Any] = {}
    for key, (rule, by) in QUALITY_RULES.items():
        got = [(p[key], w if by is None else p[by]) for p, w in zip(parts, n, strict=True)
               if key in p]  # fmt: skip
        if not got:
            continue
        vals = [v for v, _ in got]
        if rule == "share":
            den = sum(w for v, w in got if w > 0 and not math.isnan(v))
            num = sum(v * w for v, w in got if w > 0 and not math.isnan(v))
            out[key] = num / den if den else math.nan
        elif rule == "sum":
            out[key] = sum(vals)
        elif rule in ("min", "max"):
            finite = [v for v in vals if not math.isnan(v)]
            out[key] = (min if rule == "min" else max)(finite) if finite else math.nan
        elif rule == "each":
            out[key] = {h: sum(v[h] * w for v, w in got) / sum(n) for h in vals[0]}
        elif rule == "pairs":
            pairs: dict[str, int] = {}
            for v in vals:
                for name, c in v.items():
                    pairs[name] = pairs.get(name, 0) + c
            out[key] = dict(sorted(pairs.items(), key=lambda kv: -kv[1]))
        else:
            out[key] = vals[0]
    T = sum(n)
    frames = sum(c["frames"] for c in chatter)
    each = {h: sum(c["each"].get(h, 0) for c in chatter) for h in chatter[0]["each"]}
    out.update(chatter_share=frames / T if T else math.nan, chatter_frames=frames,
               chatter_each={h: c for h, c in each.items() if c})  # fmt: skip
    out.update(limb_angle_figures(angles))
    return out


def _spooled(work: Path, chunks: list[Path], keep: Any) -> dict[str, np.ndarray]:
    """The chunk files' 1-D arrays whose names ``keep`` accepts, each joined across the chunks
    in their order into a ``.npy`` file of the work folder (sized in a first read, then written
    a chunk's piece at a time), so no series is held in memory while the chunks run; each read
    back memory-mapped (``np.load(mmap_mode="r")``) for NumPy's own reductions at the end."""
    sizes: dict[str, int] = {}
    for c in chunks:
        with np.load(c) as z:
            for k in filter(keep, z.files):
                sizes[k] = sizes.get(k, 0) + z[k].shape[0]
    paths = {k: work / f"series_{k}.npy" for k in sizes}
    with ExitStack() as stack:
        files = {k: stack.enter_context(open(paths[k], "wb")) for k in sizes}
        for k, n in sizes.items():
            header = {"descr": "<f8", "fortran_order": False, "shape": (n,)}
            np.lib.format.write_array_header_1_0(files[k], header)
        for c in chunks:
            with np.load(c) as z:
                for k in filter(keep, z.files):
                    files[k].write(np.ascontiguousarray(z[k], dtype="<f8").tobytes())
    return {k: np.load(path, mmap_mode="r") for k, path in paths.items()}


def _stage(path: Path, write: Any) -> None:
    os.replace(stage_file(path, write), path)  # each file whole, as the unchunked outputs


def write_motion(
    folder: Path, chunks: list[Path], robot: RobotModel, m: RetargetMap, fps: float, T: int
) -> None:
    """``motion.npz`` and ``motion.csv`` of the ``T`` frames in the chunk files ``chunks``,
    through the writers of an unchunked clip (:mod:`treeik.retarget.formats.treeik`): the
    same bytes for the same motion, a chunk's arrays in memory at a time."""

    def rows(key: str) -> Iterator[np.ndarray]:
        for c in chunks:
            with np.load(c) as z:
                yield z[key]

    K = len(m.keypoints)
    frames = {
        key: BlockArray(shape, dtype, lambda key=key: rows(key))
        for key, shape, dtype in (
            ("qpos", (T, robot.nq), "<f8"),
            ("keypoints", (T, K, 3), "<f8"),
            ("robot_points", (T, K, 3), "<f8"),
            ("contacts", (T, K), "|b1"),
        )
    }
    names = [k.frame for k in m.keypoints], [k.source for k in m.keypoints]
    _stage(folder / "motion.npz", lambda fh: write_motion_npz(fh, robot, fps, *names, frames))
    _stage(folder / "motion.csv", lambda fh: write_motion_csv(fh, robot, fps, rows("qpos")))


def assemble(
    work: Path, out: Path, bounds: list[tuple[int, int]], m: RetargetMap, robot: RobotModel,
    plan: Plan, fps: float, ticks: int, al0: Any, path: Path, run: dict[str, Any],
    spent: tuple[float, float] = (0.0, 0.0),
) -> dict[str, Any]:  # fmt: skip
    """The outputs from the chunk files, into a temporary folder merged into ``out``; a
    previous run's output files that this one does not write are removed. ``run`` goes into
    ``streamed`` (the chunks an earlier run solved, the sweeps); ``spent``: the solve's wall and
    CPU time [s] in the sweeps before the last (the chunk files hold the last one's)."""
    chunks = [work / f"chunk_{j:05d}.npz" for j in range(len(bounds))]
    T = plan.T
    tmp = make_temp_dir(out)
    try:
        write_motion(tmp, chunks, robot, m, fps, T)
        stats, infos = [], []
        for c in chunks:
            with np.load(c) as z:
                stats.append(json.loads(str(z["stats"])))
                infos.append(json.loads(str(z["info"])))
                failed, clipped = int(z["failed_ticks"]), int(z["clipped_ticks"])
        # every stance foot-frame's slide, every frame's limb angles: on disk until here, then
        # mapped whole (8 bytes a value; NumPy's percentile a transient copy of each)
        whole = _spooled(work, chunks, lambda k: k == "slides" or k.startswith("limb_"))
        slides = whole.pop("slides")
        infos[0]["solve_s"] += spent[0]  # every sweep's solve in the rates
        infos[0]["solve_cpu_s"] += spent[1]
        metrics = combine(stats, infos, m, plan, fps, ticks, al0, path, T, len(bounds),
                          bounds[0][1] - bounds[0][0], slides)  # fmt: skip
        del slides
        lengths = [b - a for a, b in bounds]
        parts, chatter = [s["quality"] for s in stats], [s["chatter"] for s in stats]
        whole = {k[5:]: v for k, v in whole.items()}
        metrics.update(combine_quality(parts, lengths, chatter, whole))
        del whole  # the mappings
        repairs = [s.get("repair") for s in stats]  # each chunk's frames' (None: not run)
        metrics.update(repair_metrics(repairs, metrics["chatter_frames"]))
        metrics.update(failed_ticks=failed, clipped_ticks=clipped)
        metrics["streamed"].update(run)  # chunks solved by an earlier run, the sweeps
        text = (dumps(metrics, indent=2) + "\n").encode("utf-8")
        _stage(tmp / "metrics.json", lambda fh: fh.write(text))
        merge_dir(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    remove_stale(out, OUTPUT_FILES)  # a whole-clip run's other formats and plots
    return metrics


def combine(
    stats: list[dict[str, Any]], infos: list[dict[str, Any]], m: RetargetMap, plan: Plan,
    fps: float, ticks: int, al0: Any, path: Path, T: int, n_chunks: int, chunk_frames: int,
    slides: np.ndarray,
) -> dict[str, Any]:  # fmt: skip
    """The clip's metrics from its chunks' sums (:mod:`treeik.retarget.stream`); ``slides``
    the chunks' stance slides (:func:`~treeik.retarget.metrics.stance_slides`)."""

    def total(k: str) -> float:
        return sum(s[k] for s in stats)

    def peak(k: str) -> float:
        return max(s[k] for s in stats)

    n_err = total("n_err")
    n_each = total("n_each")
    aimed = [k.source for k in m.keypoints if k.position_cost > 0]
    sq_each = np.sum([s["sq_each"] for s in stats], axis=0)
    n_jerk = total("n_jerk")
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
        "stance_frames": plan.stance_frames,
        "contact_phases": plan.contact_phases,
        **slide_figures(slides, peak("drift")),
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
                     "sole_passes": infos[0]["sole_passes"],
                     "margin_frames": infos[0]["margin_frames"]},
    }  # fmt: skip
