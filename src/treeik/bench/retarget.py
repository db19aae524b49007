"""Section *retarget*: a full procedural walking clip onto each humanoid, single process.

Each row retargets the same clip (``treeik.retarget.synth``'s walk, 120 Hz,
``retarget_clip_s`` seconds, CMU or LAFAN1 naming) onto one robot with its bundled map, one
QP tick per frame: the bundled humanoid and gymnasium's humanoid (when ``gymnasium`` is
installed), the latter also with its self-collision limit on. Rows run interleaved,
``retarget_runs`` times each; the rate is the median over runs of frames / time of the solve
loop (the first frame's static solve included), and ``end_to_end_fps`` that of the whole
:func:`~treeik.retarget.pipeline` call (scaling, contacts, metrics). Quality figures (keypoint
RMS, foot slide, limits, speeds, jerk) are those of the last run (the solve is deterministic).

Targets (issue 15 item 6) are judged here: >= 2,000 frames/s on each robot, >= 1,000 with
self-collision, stance drift <= 5 mm, keypoint RMS <= 3 cm, no joint-limit violation, no joint
faster than its limit. A missed stance drift says why (:func:`stance_roll`): gymnasium's
humanoid's feet are balls rigid on its shins, and rolling without skidding carries a ball's
centre by radius × the shin's turn over the stance (~60 mm on this walk); held in place, the
ball skids instead.
"""

from __future__ import annotations

import statistics
import time
from typing import Any

import numpy as np

from treeik.bench.config import BenchConfig
from treeik.bench.timing import advance
from treeik.progress import tqdm

TARGET_FPS = 2000.0  # frames/s, single process, at least
TARGET_FPS_COLLISION = 1000.0
TARGET_DRIFT_M = 0.005  # stance drift, at most
TARGET_RMS_M = 0.03  # keypoint RMS after scaling, at most
W_RETARGET = 10  # progress units of one retargeted clip

_KEEP = (
    "keypoints",
    "frames",
    "fps",
    "keypoint_rms_m",
    "keypoint_max_m",
    "stance_slide_p95_m",
    "stance_drift_max_m",
    "stance_height_max_m",
    "penetration_max_m",
    "contact_phases",
    "limit_violations",
    "speed_violations",
    "speed_ratio_max",
    "first_frames_speed_max",
    "jerk_rms",
    "failed_ticks",
    "collision_pairs",
    "collision_min_distance_m",
    "stance_roll",
)


def retarget_rows() -> list[tuple[str, str, bool]]:
    """(robot, dialect, collision) of each row; gymnasium's humanoid only when installed."""
    rows = [("humanoid", "cmu", False), ("humanoid", "lafan1", False)]
    try:
        import gymnasium  # noqa: F401
    except ImportError:
        return rows
    gym = [("gymnasium_humanoid", d, False) for d in ("cmu", "lafan1")]
    return [*rows, *gym, ("gymnasium_humanoid", "cmu", True)]


def retarget_units(cfg: BenchConfig) -> int:
    """Progress units of the section."""
    return len(retarget_rows()) * cfg.retarget_runs * W_RETARGET if cfg.retarget else 0


def bench_retarget(cfg: BenchConfig, bar: tqdm | None = None) -> dict[str, Any]:
    """Run the section (see the module docstring); ``{"skipped": ...}`` when switched off."""
    if not cfg.retarget:
        return {"skipped": "retarget section switched off (BenchConfig.retarget)"}
    from treeik.retarget.pipeline import load_robot, retarget
    from treeik.retarget.synth import make_clip

    rows = retarget_rows()
    clips = {
        d: make_clip("walk", d, fps=120, duration=cfg.retarget_clip_s).motion
        for d in ("cmu", "lafan1")
    }
    robots = {r: load_robot(r) for r, _, _ in rows}
    loop: dict[int, list[float]] = {i: [] for i in range(len(rows))}
    whole: dict[int, list[float]] = {i: [] for i in range(len(rows))}
    cpu: dict[int, list[float]] = {i: [] for i in range(len(rows))}
    last: dict[int, dict[str, Any]] = {}
    for run in range(cfg.retarget_runs):
        order = list(range(len(rows)))
        order = order[run % len(order) :] + order[: run % len(order)]  # rotate: drift hits all
        for i in order:
            robot, dialect, collision = rows[i]
            t0 = time.perf_counter()
            res = retarget(clips[dialect], robots[robot], collision="self" if collision else None)
            whole[i].append(clips[dialect].n_frames / (time.perf_counter() - t0))
            loop[i].append(res.metrics["frames_per_s"])
            cpu[i].append(res.metrics["frames_per_cpu_s"])
            last[i] = {**res.metrics, "stance_roll": stance_roll(res)}
            advance(bar, f"retarget {robot} {dialect}", W_RETARGET)
    out_rows = []
    for i, (robot, dialect, collision) in enumerate(rows):
        m = last[i]
        out_rows.append(
            {
                "robot": robot,
                "dialect": dialect,
                "collision": collision,
                "loop_fps": statistics.median(loop[i]),
                "end_to_end_fps": statistics.median(whole[i]),
                "loop_cpu_fps": statistics.median(cpu[i]),
                **{k: m.get(k) for k in _KEEP},
            }
        )
    return {"clip_s": cfg.retarget_clip_s, "runs": cfg.retarget_runs, "rows": out_rows,
            "targets": judge_retarget(out_rows)}  # fmt: skip


def judge_retarget(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Hit or miss of issue 15's targets over the rows (the worst row decides)."""

    def worst(key: str, pick: Any, where: Any = lambda r: True) -> float | None:
        vals = [r[key] for r in rows if where(r) and r.get(key) is not None]
        return pick(vals) if vals else None

    drifted = max(rows, key=lambda r: r.get("stance_drift_max_m") or 0.0, default=None)
    plain = worst("loop_fps", min, lambda r: not r["collision"])
    coll = worst("loop_fps", min, lambda r: r["collision"])
    drift = worst("stance_drift_max_m", max)
    rms = worst("keypoint_rms_m", max)
    limits = worst("limit_violations", max)
    speeds = worst("speed_violations", max)

    def judged(goal: str, value: float | None, ok: Any) -> dict[str, Any]:
        return {"goal": goal, "value": value, "hit": None if value is None else bool(ok(value))}

    return {
        "fps": judged(f">= {TARGET_FPS:,.0f} frames/s", plain, lambda v: v >= TARGET_FPS),
        "fps_collision": judged(
            f">= {TARGET_FPS_COLLISION:,.0f} frames/s with self-collision",
            coll,
            lambda v: v >= TARGET_FPS_COLLISION,
        ),
        "stance_drift": {
            **judged(
                f"stance drift <= {TARGET_DRIFT_M * 1000:g} mm",
                drift,
                lambda v: v <= TARGET_DRIFT_M,
            ),
            "why": None if drift is None or drift <= TARGET_DRIFT_M else _why_drift(drifted),
        },
        "keypoint_rms": judged(
            f"keypoint RMS <= {TARGET_RMS_M * 100:g} cm", rms, lambda v: v <= TARGET_RMS_M
        ),
        "limit_violations": judged("0 joint-limit violations", limits, lambda v: v == 0),
        "speed_violations": judged("no joint above its speed limit", speeds, lambda v: v == 0),
    }


def stance_roll(res: Any) -> dict[str, Any] | None:
    """The stance of ``res`` (a :class:`~treeik.retarget.pipeline.RetargetResult`) whose
    contact point strays farthest from where it touched down, and how far its foot's turn
    carries that point: ``roll_m`` = the point's height above the floor at touchdown [m] times
    the angle its frame has turned by at the farthest frame [rad], the arc a foot rolling on
    the floor without skidding carries it along (a ball foot's centre). None: no stance."""
    points, contacts = res.robot_points, res.contacts
    best: tuple[float, int, int, int] | None = None
    for c in np.flatnonzero(res.contact_keypoints):
        on = np.diff(np.concatenate([[0], contacts[:, c].astype(np.int8), [0]]))
        for a, b in zip(np.flatnonzero(on == 1), np.flatnonzero(on == -1), strict=True):
            away = np.linalg.norm(points[a:b, c, :2] - points[a, c, :2], axis=-1)
            t = int(np.argmax(away))
            if best is None or away[t] > best[0]:
                best = (float(away[t]), int(c), int(a), int(a + t))
    if best is None:
        return None
    drift, c, a, t = best
    frame = res.frame_names[c]
    R0, R1 = (res.model.fk(res.qpos[i], [frame])[frame][:3, :3] for i in (a, t))
    turn = float(np.arccos(np.clip((np.trace(R0.T @ R1) - 1.0) / 2.0, -1.0, 1.0)))
    height = float(points[a, c, 2])
    return {"frame": frame, "drift_m": drift, "turn_rad": turn, "height_m": height,
            "roll_m": height * turn, "frames": [a, t]}  # fmt: skip


def _why_drift(row: dict[str, Any] | None) -> str | None:
    """Why the stance drift missed, from the worst row's :func:`stance_roll`."""
    roll = None if row is None else row.get("stance_roll")
    if not roll:
        return None
    where = f"{row['robot']} {row['dialect']}{' with self-collision' if row['collision'] else ''}"
    return (
        f"{where}: the {roll['frame']} point strayed {roll['drift_m'] * 1000:.2f} mm from its "
        f"touchdown while its foot turned {roll['turn_rad']:.2f} rad, the point "
        f"{roll['height_m'] * 1000:.0f} mm above the floor: rolling without skidding carries "
        f"it {roll['roll_m'] * 1000:.1f} mm ({roll['roll_m'] / roll['drift_m']:.0%} of the "
        "drift); a foot that turns in stance (a ball rigid on the shin) cannot keep the point "
        "still without its sole skidding"
    )
