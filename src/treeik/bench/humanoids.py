"""Section *humanoids*: a real CMU clip with jumps onto several humanoids, judged on each
robot's geometry (issue 23's targets), next to a GMR-style loop on stock mink.

The clip is the shipped ``cmu_131_03_hop.bvh`` (CMU 131_03, start, hop, stop: 9.2 s at
120 Hz; ``humanoids_clip_s`` keeps its first seconds). Rows: the bundled humanoid with its
bundled map and with the automatic map (:mod:`treeik.retarget.automap`), gymnasium's humanoid
(when ``gymnasium`` is installed; its bundled map, what ``treeik retarget`` picks), dm_control's
CMU humanoid (when ``dm-control`` is installed; the automatic map) and every ``--robot`` MJCF
(the automatic map). Each robot retargets with the self-collision limit off and, with
``humanoids_collision``, on. Each row's figures are those of :mod:`treeik.retarget.quality`
beside the keypoint RMS; its rates are the solve loop's (``frames_per_s``, first frame
included), the loop after the first frame (``track_frames_per_s``) and the whole
:func:`~treeik.retarget.retarget` call (end to end: scaling, contacts, targets, metrics),
each after a 0.25 s slice of the clip retargeted on the same row (the compiled kernels' first
load and the robot's one-time set-up: ``first_call_s``, that slice's wall clock).

The GMR-style peer (:class:`~treeik.bench.peers.GmrStyleLoop`) runs on each robot's
collision-off targets, from treeik's first frame, over the same later frames; the ratio is
treeik's ``track_frames_per_s`` over its frames/s (wall clock), and ``ratio_over_gmr_cpu``
the same over each one's CPU time (treeik's whole loop, first frame included: a shared host's
load apart). Runs are interleaved, ``humanoids_runs``
of each; rates are medians over runs, ratios the medians of each run's pair (the row over the
peer of the same run), quality figures those of the last run (deterministic).

Targets (issue 23 item 3) are judged on every row: non-penetration >= 99.5 %, non-floating
>= 99 %, non-skating >= 95 %, feasibility >= 99 %, self-penetration 0 frames (on the
collision-on rows only: keeping the geoms apart is the collision limit's job, so a
collision-off row's figure is shown unjudged), chatter <= 0.2 %, limb angle mean <= 8°, joint
limits never left; and item 4's speed: treeik with collision on >= 8x the GMR-style loop (a
timing: a miss carries the host's load).
"""

from __future__ import annotations

import os
import statistics
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from treeik.bench.config import BenchConfig
from treeik.bench.timing import advance
from treeik.model import RobotModel
from treeik.progress import tqdm

#: The clip (a shipped sample, :func:`treeik.retarget.samples.sample_clip`).
HUMANOIDS_CLIP = "cmu_131_03_hop.bvh"
W_ROW = 10  # progress units of one row's run (treeik, and the GMR-style loop on its targets)

#: Issue 23 item 3's targets: key → (metric, goal, bound, at least (True) or at most).
QUALITY_TARGETS: dict[str, tuple[str, str, float, bool]] = {
    "nonpenetration": ("nonpenetration_share", "non-penetration >= 99.5 %", 0.995, True),
    "nonfloating": ("nonfloating_share", "non-floating >= 99 %", 0.99, True),
    "nonskating": ("nonskating_share", "non-skating >= 95 %", 0.95, True),
    "feasibility": ("feasibility_share", "feasibility >= 99 %", 0.99, True),
    "self_penetration": ("self_penetration_frames", "self-penetration 0 frames", 0, False),
    "chatter": ("chatter_share", "chatter <= 0.2 % of frames", 0.002, False),
    "limb_angle": ("limb_angle_mean_deg", "limb angle mean <= 8°", 8.0, False),
    "limits": ("limit_violations", "joint limits never left", 0, False),
}


def fmt_figure(metric: str, value: float | None) -> str:
    """A target's figure as the report shows it: shares in %, angles in °, counts whole."""
    if value is None:
        return "—"
    if metric.endswith("_share"):
        return f"{100 * value:.1f} %"
    if metric.endswith("_deg"):
        return f"{value:.1f}°"
    if metric.startswith("ratio"):
        return f"{value:.3g}x"
    return f"{value:g}"


def meets(value: float, bound: float, at_least: bool) -> bool:
    """Whether ``value`` meets its bound."""
    return value >= bound if at_least else value <= bound


#: Targets judged on the collision-on rows only (a collision-off row's figure is shown unjudged).
COLLISION_ON_ONLY = frozenset({"self_penetration"})

#: Issue 23 item 4: treeik with collision on, at least this many times the GMR-style loop.
TARGET_GMR_RATIO = 8.0
#: The section's targets judged on timings (a miss gets the load note).
HUMANOIDS_TIMED = ("gmr_speed",)

#: Metrics kept in each row (besides the rates).
_KEEP = (
    "frames",
    "keypoints",
    "keypoint_rms_m",
    "keypoint_max_m",
    *(t[0] for t in QUALITY_TARGETS.values()),
    "lowest_geom_min_m",
    "self_penetration_max_m",
    "limb_angle_p95_deg",
    "foot_down_frames",
    "foot_near_floor_frames",
    "geometry_geom_set",
    "collision_pairs",
    "collision_min_distance_m",
    "calibration_frames",
)


@dataclass(frozen=True)
class HumanoidRow:
    """One robot and map: ``label`` names it in the report, ``spec`` loads it
    (:func:`~treeik.retarget.load_robot`), ``map`` is ``"bundled"`` (what ``treeik retarget``
    picks: the bundled map where one fits) or ``"automatic"``."""

    label: str
    spec: str
    map: str


def dm_control_cmu_path() -> Path | None:
    """dm_control's CMU humanoid inside the installed package, or None (not vendored here)."""
    try:
        import dm_control
    except ImportError:
        return None
    path = Path(dm_control.__file__).parent / "locomotion/walkers/assets/humanoid_CMU_V2020.xml"
    return path if path.is_file() else None


def humanoid_rows(robots: Sequence[str] = ()) -> list[HumanoidRow]:
    """The section's robots and maps (see the module docstring), then ``robots``."""
    rows = [HumanoidRow("humanoid", "humanoid", "bundled")]
    rows.append(HumanoidRow("humanoid", "humanoid", "automatic"))
    try:
        import gymnasium  # noqa: F401
    except ImportError:
        pass
    else:
        rows.append(HumanoidRow("gymnasium_humanoid", "gymnasium_humanoid", "bundled"))
    cmu = dm_control_cmu_path()
    if cmu is not None:
        rows.append(HumanoidRow("dm_control CMU humanoid", str(cmu), "automatic"))
    rows += [HumanoidRow(Path(r).name, r, "automatic") for r in robots]
    return rows


def check_robot(spec: str) -> None:
    """Refuse at once (before minutes of measuring) a ``--robot`` that cannot be loaded or is
    not a humanoid: one :class:`~treeik.errors.TreeikError` naming what is missing."""
    from treeik.retarget.automap import automatic_map
    from treeik.retarget.pipeline import load_robot

    automatic_map(load_robot(spec))


def humanoids_units(cfg: BenchConfig, robots: Sequence[str] = ()) -> int:
    """Progress units of the section."""
    if not cfg.humanoids:
        return 0
    per = 2 if cfg.humanoids_collision else 1
    return len(humanoid_rows(robots)) * per * cfg.humanoids_runs * W_ROW


def load_clip(cfg: BenchConfig) -> Any:
    """The section's clip, cut to ``humanoids_clip_s`` seconds when set."""
    from treeik.retarget import load_motion
    from treeik.retarget.samples import sample_clip

    motion = load_motion(sample_clip(HUMANOIDS_CLIP))
    if cfg.humanoids_clip_s is not None:
        motion = motion.slice(0.0, cfg.humanoids_clip_s)
    return motion


def target_rms(robot: RobotModel, result: Any, qpos: np.ndarray, start: int = 1) -> float:
    """RMS distance [m] of the track's position-targeted frames from their targets, frames
    ``start``.. of ``qpos`` (row 0 is frame ``start``): one yardstick for treeik and the peer."""
    import mujoco

    track = result.track
    cols = [j for j in range(len(track.frames)) if track.position_cost[:, j].max() > 0]
    frames = [robot.frame(track.frames[j]) for j in cols]
    mj = robot.mj
    data = mujoco.MjData(mj)
    sq = []
    for i, q in enumerate(qpos):
        data.qpos[:] = q
        mujoco.mj_kinematics(mj, data)
        pos = np.array([_position(data, f) for f in frames])
        sq.append(((pos - track.wxyz_xyz[start + i, cols, 4:]) ** 2).sum(axis=1))
    return float(np.sqrt(np.mean(sq))) if sq else float("nan")


def _position(data: Any, f: Any) -> np.ndarray:
    return {"site": data.site_xpos, "body": data.xpos, "geom": data.geom_xpos}[f.kind][f.id]


def _mapping(row: HumanoidRow, robot: RobotModel) -> Any:
    if row.map == "bundled":
        return None  # what the command picks: the bundled map if one fits, else the automatic
    from treeik.retarget.automap import automatic_map

    return automatic_map(robot, "cmu")


def bench_humanoids(
    cfg: BenchConfig, robots: Sequence[str] = (), bar: tqdm | None = None
) -> dict[str, Any]:
    """Run the section (see the module docstring); ``{"skipped": ...}`` when switched off."""
    if not cfg.humanoids:
        return {"skipped": "humanoids section switched off (BenchConfig.humanoids)"}
    from treeik.bench.peers import GmrStyleLoop
    from treeik.retarget.pipeline import load_robot, retarget

    try:
        load_start: float | None = round(os.getloadavg()[0], 2)
    except OSError:
        load_start = None
    motion = load_clip(cfg)
    rows = humanoid_rows(robots)
    models = {r.spec: load_robot(r.spec) for r in rows}
    maps = {i: _mapping(r, models[r.spec]) for i, r in enumerate(rows)}
    runs = [(i, c) for i in range(len(rows)) for c in (False, True)[: 1 + cfg.humanoids_collision]]
    # Unmeasured: the compiled kernels' first load and each robot's one-time set-up (its model
    # compiled with the keypoint sites, its collision pairs chosen: once a robot a process)
    # land in no row's rates; a clip's slice retargeted on every row first, its wall kept.
    warm = motion.slice(0.0, min(0.25, motion.n_frames / motion.fps))
    first_call: dict[Any, float] = {}
    for key in runs:
        t0 = time.perf_counter()
        retarget(
            warm, models[rows[key[0]].spec], maps[key[0]], collision="self" if key[1] else None
        )
        first_call[key] = time.perf_counter() - t0
    loop: dict[Any, list[float]] = {k: [] for k in runs}
    track: dict[Any, list[float]] = {k: [] for k in runs}
    whole: dict[Any, list[float]] = {k: [] for k in runs}
    cpu: dict[Any, list[float]] = {k: [] for k in runs}
    gmr: dict[int, list[float]] = {i: [] for i in range(len(rows))}
    gmr_cpu: dict[int, list[float]] = {i: [] for i in range(len(rows))}
    last: dict[Any, Any] = {}
    gmr_last: dict[int, dict[str, Any]] = {}
    for run in range(cfg.humanoids_runs):
        order = runs[run % len(runs) :] + runs[: run % len(runs)]  # rotate: drift hits all
        for key in order:
            i, collision = key
            row = rows[i]
            t0 = time.perf_counter()
            res = retarget(
                motion, models[row.spec], maps[i], collision="self" if collision else None
            )
            whole[key].append(motion.n_frames / (time.perf_counter() - t0))
            loop[key].append(res.metrics["frames_per_s"])
            track[key].append(res.metrics["track_frames_per_s"] or float("nan"))
            cpu[key].append(res.metrics["frames_per_cpu_s"])
            last[key] = res
            if not collision:  # the peer, on the same targets, from treeik's first frame
                peer = GmrStyleLoop(
                    res.model, res.track, res.contact_keypoints[res.track_keypoints]
                )
                t1, c1 = time.perf_counter(), time.process_time()
                qpos = peer.run(res.qpos[0])
                gmr[i].append(qpos.shape[0] / (time.perf_counter() - t1))
                gmr_cpu[i].append(qpos.shape[0] / max(1e-9, time.process_time() - c1))
                gmr_last[i] = {
                    "solves_per_frame": peer.solves / max(1, qpos.shape[0]),
                    "target_rms_m": target_rms(res.model, res, qpos),
                    "treeik_target_rms_m": target_rms(res.model, res, res.qpos[1:]),
                }
            advance(bar, f"humanoids {row.label} ({row.map} map)", W_ROW)
    out_rows = []
    for key in runs:
        i, collision = key
        row, res = rows[i], last[key]
        m = res.metrics
        g = statistics.median(gmr[i])
        t = statistics.median(track[key])
        g_cpu, t_cpu = statistics.median(gmr_cpu[i]), statistics.median(cpu[key])
        # Ratios pair by pair: run r's treeik row over run r's peer (the same stretch of load).
        paired = [a / b for a, b in zip(track[key], gmr[i], strict=True) if b > 0]
        paired_cpu = [a / b for a, b in zip(cpu[key], gmr_cpu[i], strict=True) if b > 0]
        out = {
            "robot": row.label,
            "model": row.spec,
            "map": row.map,
            "map_source": m.get("map"),
            "collision": collision,
            "joints": len([j for j in res.model.joints if j.type != "free"]),
            "loop_fps": statistics.median(loop[key]),
            "track_fps": t,
            "end_to_end_fps": statistics.median(whole[key]),
            "first_call_s": first_call[key],
            "gmr_fps": g,
            "track_fps_runs": track[key],
            "gmr_fps_runs": gmr[i],
            "ratio_over_gmr": statistics.median(paired) if paired else None,
            # Over the process's CPU time (a shared host's load apart): treeik's whole loop,
            # first frame included, against the peer's.
            "loop_cpu_fps": t_cpu,
            "gmr_cpu_fps": g_cpu,
            "ratio_over_gmr_cpu": statistics.median(paired_cpu) if paired_cpu else None,
            **gmr_last[i],
            **{k: m.get(k) for k in _KEEP},
        }
        out["hits"] = judge_row(out)
        out_rows.append(out)
    targets = judge_humanoids(out_rows)
    from treeik.bench.targets import note_load

    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    note_load(
        targets,
        {"machine": {"load_average_1_5_15": [load_start], "cores_usable": cores}},
        keys=HUMANOIDS_TIMED,
    )
    return {
        "clip": HUMANOIDS_CLIP,
        "clip_s": motion.n_frames / motion.fps,
        "fps": motion.fps,
        "runs": cfg.humanoids_runs,
        "rows": out_rows,
        "targets": targets,
    }


def judge_row(row: dict[str, Any]) -> dict[str, bool | None]:
    """Each quality target's hit (True), miss (False) or nothing to judge (None) on one row."""
    hits: dict[str, bool | None] = {}
    for key, (metric, _, bound, at_least) in QUALITY_TARGETS.items():
        v = row.get(metric)
        hits[key] = None if v is None or not is_judged(key, row) else meets(v, bound, at_least)
    return hits


def is_judged(key: str, row: dict[str, Any]) -> bool:
    """Whether target ``key`` is judged on ``row`` (:data:`COLLISION_ON_ONLY`)."""
    return key not in COLLISION_ON_ONLY or bool(row.get("collision"))


def judge_humanoids(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Issue 23's targets over the rows: each hit only if every row judged with a figure hits
    (self-penetration: the collision-on rows); the worst figure and the rows that miss
    (``misses``: "robot (map map, collision): figure")."""
    out: dict[str, Any] = {}
    for key, (metric, goal, bound, at_least) in QUALITY_TARGETS.items():
        vals = [(r[metric], r) for r in rows if r.get(metric) is not None and is_judged(key, r)]
        worst = (min if at_least else max)((v for v, _ in vals), default=None)
        miss = [(v, r) for v, r in vals if not meets(v, bound, at_least)]
        out[key] = {
            "goal": goal,
            "value": worst,
            "hit": None if not vals else not miss,
            "metric": metric,
            "misses": [f"{_row_name(r)}: {fmt_figure(metric, v)}" for v, r in miss],
        }
    coll = [r for r in rows if r["collision"] and r.get("ratio_over_gmr") is not None]
    ratio = min((r["ratio_over_gmr"] for r in coll), default=None)
    out["gmr_speed"] = {
        "goal": f"treeik with collision on >= {TARGET_GMR_RATIO:g}x the GMR-style loop",
        "value": ratio,
        "hit": None if ratio is None else bool(ratio >= TARGET_GMR_RATIO),
        "metric": "ratio_over_gmr",
        "misses": [
            f"{_row_name(r)}: {fmt_figure('ratio_over_gmr', r['ratio_over_gmr'])}"
            for r in coll
            if r["ratio_over_gmr"] < TARGET_GMR_RATIO
        ],
    }
    return out


def _row_name(r: dict[str, Any]) -> str:
    return f"{r['robot']} ({r['map']} map, collision {'on' if r['collision'] else 'off'})"
