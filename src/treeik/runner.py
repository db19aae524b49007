"""Run a scenario headless: sample its trajectories, step a solver, record and measure.

Two modes (``Scenario.solver.resolved_mode``):

* **newton** — at each sample t_k the solver runs a static solve toward the targets at t_k,
  warm-started from q_{k-1}, with at most ``iterations`` iterations (the report's ``ct = 10``)
  and no feed-forward. This is how the report traced its 2R paths.
* **differential** — one :meth:`~treeik.solvers.base.Solver.step` of length dt = 1/rate per
  control tick, q_k = step(q_{k-1}, targets(t_{k-1}), dt): the targets are the trajectory at the
  start of the tick with its twist there as feed-forward (``Target.linear_velocity`` /
  ``angular_velocity``, world frame); the QP aims at the pose extrapolated to the tick's end.
  (The POE step ignores feed-forward, so in this mode it lags one tick; ``auto`` runs POE
  solvers in newton mode.)

Before the first sample, ``initial = "solve"`` runs a static solve from ``q_start`` to the
targets at t = 0 (up to :data:`INITIAL_MAX_ITER` iterations, by ``solver.initial_solver``,
default the damped ``poe-lm``), so tracking starts on the path; ``initial = "none"`` starts
tracking from ``q_start`` as it is. (The report seeded its 2R paths from the closed form, which
picks the elbow solution nearest the (15°, 15°) guess; from the ``home`` keyframe at
(15°, 15°) the damped solve lands on the same elbow-up solution.)

Errors at sample k compare MuJoCo FK of q_k with the targets at t_k: position distance [m] and
rotation angle ‖log(R_actualᵀ R_target)‖ [rad]. The log holds 0 for what a frame does not track
(rotation of a position-only frame, position of an orientation-only one, ``position_cost = 0``);
its metrics say ``None`` (``null`` in metrics.json, ``-`` in tables). The ``com`` frame is the
robot's centre of mass (``subtree_com[1]``), tracked by solvers with ``supports_com`` (the QP).

A scenario with obstacles or a ``collision`` setting has its pairs
(:meth:`~treeik.scenario.Scenario.collision_settings`, chosen at the home configuration)
measured at every sample with ``mj_geomDistance`` — also when avoidance is turned off, so
that runs with and without it compare: metrics ``collision`` (smallest signed distance per
pair, samples in penetration) and ``collision.png``.
"""

from __future__ import annotations

import errno
import math
import os
import shutil
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

from treeik import trajectories as tr
from treeik.atomic import make_temp_dir, merge_dir
from treeik.errors import ScenarioError
from treeik.jsonio import dumps
from treeik.model import COM_FRAME, com_position, frame_pose, is_com, rotation_to_wxyz
from treeik.npzio import save_npz
from treeik.progress import progress_bar
from treeik.scenario import Scenario, Tolerance, check_sample_count
from treeik.solvers.base import Solver, Target, pose_errors
from treeik.solvers.collision import CollisionPairs, pair_distances, select_pairs
from treeik.solvers.registry import make_solver

#: Iteration limit of the static solve to the first sample.
INITIAL_MAX_ITER = 500
#: Tolerances of that static solve [m], [rad]: far below any tracking tolerance.
INITIAL_TOL = 1e-10
#: Early-stop tolerances of each newton-mode sample [m], [rad].
NEWTON_TOL = 1e-12
#: The progress bar appears once a run has taken this long [s].
PROGRESS_AFTER_S = 2.0
#: A run with more samples than this gets a warning before it starts (at ~1 ms per QP tick,
#: over a minute and a half; the hard limit is :data:`treeik.scenario.MAX_SAMPLES`).
LONG_RUN_SAMPLES = 100_000

#: The plots :func:`treeik.plots.save_all` writes (collision.png when pairs were measured).
PLOT_FILES = ("path.png", "joints.png", "errors.png", "collision.png")
#: What :meth:`RunResult.save` writes into a run's folder (the PNGs with plots).
RUN_FILES = ("metrics.json", "log.npz", *PLOT_FILES)
#: Called after every sample with (t [s], q, targets at t); the viewer hooks in here.
TickCallback = Callable[[float, np.ndarray, Sequence[Target]], None]


@dataclass(frozen=True)
class FrameMetrics:
    """Tracking error of one frame over a run: position [m], rotation [rad].

    ``None`` where the frame does not track that part: the rotation of a position-only frame,
    the position of an orientation-only one (``position_cost = 0``).
    """

    max_position: float | None
    rms_position: float | None
    max_rotation: float | None
    rms_rotation: float | None

    def to_dict(self) -> dict[str, float | None]:
        return {
            "max_position_error_m": self.max_position,
            "rms_position_error_m": self.rms_position,
            "max_rotation_error_rad": self.max_rotation,
            "rms_rotation_error_rad": self.rms_rotation,
        }


@dataclass
class RunResult:
    """Everything one run recorded. Arrays have one row per sample.

    Attributes:
        scenario: the scenario as run (overrides applied).
        solver: solver name; mode: ``newton`` or ``differential``.
        t: sample times [s], shape (n,).
        q: configurations, (n, nq).
        p_target, p_actual: per frame, (n, 3) [m].
        wxyz_target, wxyz_actual: per frame, (n, 4).
        position_error: per frame, (n,) [m]; rotation_error: per frame, (n,) [rad].
        limit_margin: (n,) smallest distance to a joint limit [rad | m].
        step_time: wall time of each solver call after the first sample, (n-1,) [s].
        wall_time: wall time of the whole sampling loop [s].
        initial: the static solve to the first sample (``None`` if ``initial = "none"``).
        failed_ticks: control ticks whose QP failed (the solver returned its input unchanged).
        last_failure: the solver's status on the last failed tick (``None`` if none failed).
        collision_pairs: the measured geom pairs (``None`` without obstacles or a setting).
        collision_distance: their signed distances [m], (n, pairs); negative: penetration.
        collision_on: the solver avoided them (its ``collision`` setting was on).
    """

    scenario: Scenario
    solver: str
    mode: str
    t: np.ndarray
    q: np.ndarray
    p_target: dict[str, np.ndarray]
    p_actual: dict[str, np.ndarray]
    wxyz_target: dict[str, np.ndarray]
    wxyz_actual: dict[str, np.ndarray]
    position_error: dict[str, np.ndarray]
    rotation_error: dict[str, np.ndarray]
    limit_margin: np.ndarray
    step_time: np.ndarray
    wall_time: float
    initial: dict[str, Any] | None = None
    failed_ticks: int = 0
    last_failure: str | None = None
    collision_pairs: CollisionPairs | None = None
    collision_distance: np.ndarray | None = None
    collision_on: bool = False
    frame_metrics: dict[str, FrameMetrics] = field(init=False)

    def __post_init__(self) -> None:
        self.frame_metrics = {}
        for spec in self.scenario.frames:
            e_pos, e_rot = self.position_error[spec.frame], self.rotation_error[spec.frame]
            pos = None if spec.position_cost == 0 else (float(np.max(e_pos)), _rms(e_pos))
            rot = None if spec.position_only else (float(np.max(e_rot)), _rms(e_rot))
            self.frame_metrics[spec.frame] = FrameMetrics(
                *(pos or (None, None)), *(rot or (None, None))
            )

    @property
    def frames(self) -> list[str]:
        return list(self.position_error)

    @property
    def tolerance(self) -> Tolerance:
        return self.scenario.tolerance_for(self.solver)

    def failures(self) -> list[str]:
        """Tolerance violations, one readable line each; empty when the run passes."""
        out = []
        for f, m in self.frame_metrics.items():
            tol = self.scenario.tolerance_for(self.solver, f)
            for key, value in (
                ("max_position", m.max_position),
                ("rms_position", m.rms_position),
                ("max_rotation", m.max_rotation),
                ("rms_rotation", m.rms_rotation),
            ):
                bound = getattr(tol, key)
                if bound is not None and value is not None and not value <= bound:
                    unit = "m" if key.endswith("position") else "rad"
                    where = self._tolerance_key(f, key)
                    out.append(f"{f}: {key} {value:.3g} {unit} > {bound:.3g} {unit} ({where})")
        bound = self.tolerance.min_limit_margin
        margin = self.min_limit_margin
        if bound is not None and not margin >= bound:
            out.append(f"min_limit_margin {margin:.3g} < {bound:.3g}")
        bound = self.tolerance.min_collision_distance
        if bound is not None and self.collision_distance is not None:
            d = self.min_collision_distance
            if not d >= bound:
                out.append(
                    f"min_collision_distance {d:.3g} m < {bound:.3g} m ({self.closest_pair()})"
                )
        return out

    @property
    def min_collision_distance(self) -> float:
        """Smallest signed distance of the measured pairs over the run [m] (inf if none)."""
        d = self.collision_distance
        return float(np.min(d)) if d is not None and d.size else math.inf

    def closest_pair(self) -> str | None:
        """``geom_a–geom_b``: the measured pair that came closest."""
        d = self.collision_distance
        if d is None or not d.size or self.collision_pairs is None:
            return None
        a, b = self.collision_pairs.names[int(np.argmin(np.min(d, axis=0)))]
        return f"{a}–{b}"

    def collision_metrics(self) -> dict[str, Any] | None:
        """Distances of the measured pairs: overall, per pair that came within the detection
        distance, and the samples in penetration (< 0) and under ``minimum_distance``."""
        d, pairs = self.collision_distance, self.collision_pairs
        settings = self.scenario.collision_settings()
        if d is None or pairs is None or settings is None:
            return None
        worst = np.min(d, axis=0)
        per_sample = np.min(d, axis=1)
        near = np.flatnonzero(worst < settings.detection_distance)
        return {
            "avoidance": self.collision_on,
            "pairs": len(pairs.pairs),
            "minimum_distance_m": settings.minimum_distance,
            "detection_distance_m": settings.detection_distance,
            "min_distance_m": float(np.min(worst)),
            "closest_pair": self.closest_pair(),
            "ticks_in_penetration": int(np.sum(per_sample < 0.0)),
            "ticks_under_minimum": int(np.sum(per_sample < settings.minimum_distance)),
            "min_distance_by_pair_m": {
                f"{pairs.names[i][0]}–{pairs.names[i][1]}": float(worst[i]) for i in near
            },
        }

    def _tolerance_key(self, frame: str, key: str) -> str:
        """The scenario key that set the bound ``key`` of ``frame``'s tolerance."""
        spec = next(f for f in self.scenario.frames if f.frame == frame)
        if key in spec.tolerance:
            return f"frames.{frame}.tolerance.{key}"
        if key in self.scenario.tolerance_by_solver.get(self.solver, {}):
            return f"tolerance.{self.solver}.{key}"
        return f"tolerance.{key}"

    @property
    def passed(self) -> bool:
        return not self.failures()

    @property
    def min_limit_margin(self) -> float:
        return float(np.min(self.limit_margin))

    def closest_joint(self) -> str | None:
        """The joint that came closest to a limit during the run."""
        lo, hi = self.scenario.model.lower_upper()
        finite = np.isfinite(lo)
        if not np.any(finite):
            return None
        gap = np.minimum(self.q - lo, hi - self.q)[:, finite]
        idx = np.flatnonzero(finite)[int(np.argmin(np.min(gap, axis=0)))]
        for j in self.scenario.model.joints:
            if j.qpos_adr == idx:
                return j.name
        return None  # pragma: no cover

    def metrics(self) -> dict[str, Any]:
        """The ``metrics.json`` content."""
        st = self.step_time
        sim = float(self.t[-1] - self.t[0])
        return {
            "scenario": self.scenario.name,
            "model": self.scenario.model.name,
            "solver": self.solver,
            "mode": self.mode,
            "settings": dict(self.scenario.solver.settings),
            "rate_hz": self.scenario.rate,
            "duration_s": sim,
            "samples": len(self.t),
            "frames": {
                f: {**m.to_dict(), "position_only": _position_only(self.scenario, f)}
                for f, m in self.frame_metrics.items()
            },
            "min_limit_margin": self.min_limit_margin,
            "min_limit_margin_joint": self.closest_joint(),
            "step_time_median_s": float(np.median(st)) if len(st) else 0.0,
            "step_time_p95_s": float(np.percentile(st, 95)) if len(st) else 0.0,
            "step_time_max_s": float(np.max(st)) if len(st) else 0.0,
            "solve_time_total_s": float(np.sum(st)),
            "wall_time_s": self.wall_time,
            # Simulated seconds per wall-clock second of the sampling loop (> 1: faster than
            # real time).
            "real_time_factor": sim / self.wall_time if self.wall_time > 0 else math.inf,
            "initial_solve": self.initial,
            "failed_ticks": self.failed_ticks,
            "last_failure": self.last_failure,
            "collision": self.collision_metrics(),
            "tolerance": self.tolerance.to_dict(),
            "passed": self.passed,
            "failures": self.failures(),
        }

    def save(self, out_dir: str | Path, plots: bool = True) -> list[Path]:
        """Write ``metrics.json``, ``log.npz`` and (optionally) PNG plots; returns the paths.

        As a retarget's outputs: written into a temporary folder beside ``out_dir`` and moved
        in whole (:func:`treeik.atomic.merge_dir`), so a save that fails or is killed midway
        leaves the folder as it was (its temporary folder removed, or found by
        :func:`treeik.atomic.remove_leftovers`); then the plots of an earlier run that this
        save does not write are removed. The folder's other files stay.
        """
        out = Path(out_dir)
        taken = next((out / n for n in RUN_FILES if (out / n).is_dir()), None)
        if taken is not None:  # refused before anything is written
            raise IsADirectoryError(errno.EISDIR, os.strerror(errno.EISDIR), str(taken))
        try:
            out.parent.mkdir(parents=True, exist_ok=True)
            if out.exists() and not out.is_dir():
                raise NotADirectoryError(errno.ENOTDIR, "it exists and is not a folder")
            tmp = make_temp_dir(out)
        except OSError as exc:
            raise ScenarioError(f"cannot create output folder {out}: {exc}") from None
        try:
            names = self._write_into(tmp, plots)
            merge_dir(tmp, out)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        for stale in set(RUN_FILES) - set(names):
            (out / stale).unlink(missing_ok=True)
        return [out / n for n in names]

    def _write_into(self, folder: Path, plots: bool) -> list[str]:
        """The run's files written into ``folder``; their names."""
        (folder / "metrics.json").write_text(dumps(self.metrics(), indent=2) + "\n")
        arrays: dict[str, Any] = {
            "t": self.t,
            "q": self.q,
            "joint_names": np.array(self.scenario.model.joint_names()),
            "frames": np.array(self.frames),
            "limit_margin": self.limit_margin,
            "step_time": self.step_time,
        }
        for f in self.frames:
            arrays[f"{f}/p_target"] = self.p_target[f]
            arrays[f"{f}/p_actual"] = self.p_actual[f]
            arrays[f"{f}/wxyz_target"] = self.wxyz_target[f]
            arrays[f"{f}/wxyz_actual"] = self.wxyz_actual[f]
            arrays[f"{f}/position_error"] = self.position_error[f]
            arrays[f"{f}/rotation_error"] = self.rotation_error[f]
        if self.collision_pairs is not None and self.collision_distance is not None:
            arrays["collision/pairs"] = np.array(self.collision_pairs.names)
            arrays["collision/distance"] = self.collision_distance
        save_npz(folder / "log.npz", arrays)
        names = ["metrics.json", "log.npz"]
        if plots:
            from treeik import plots as plotting

            names += [p.name for p in plotting.save_all(self, folder)]
        return names


def _rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(x))))


def _position_only(scenario: Scenario, frame: str) -> bool:
    return next(f.position_only for f in scenario.frames if f.frame == frame)


def targets_at(
    scenario: Scenario,
    trajectories: dict[str, tr.Trajectory],
    t: float,
    feed_forward: bool,
) -> list[Target]:
    """The scenario's targets at time ``t`` [s], with the trajectory twist if ``feed_forward``."""
    out = []
    for f in scenario.frames:
        s = trajectories[f.frame].sample(t)
        out.append(
            Target(
                frame=f.frame,
                T_world_target=s.T_world_target,
                position_only=f.position_only,
                position_cost=f.position_cost,
                orientation_cost=0.0 if f.position_only else f.orientation_cost,
                linear_velocity=s.linear_velocity if feed_forward else None,
                angular_velocity=s.angular_velocity if feed_forward else None,
            )
        )
    return out


def run(
    scenario: Scenario,
    solver: str | Solver | None = None,
    backend: str | None = None,
    duration: float | None = None,
    rate: float | None = None,
    *,
    on_tick: TickCallback | None = None,
    progress: bool = False,
    warn: Callable[[str], None] | None = None,
    collision: bool | None = None,
) -> RunResult:
    """Run ``scenario`` headless and return what it recorded.

    Args:
        scenario: a loaded scenario.
        solver: a solver name (overrides the file's, with default settings) or a ready
            :class:`~treeik.solvers.base.Solver` on the scenario's model; default: the file's.
        backend: QP backend override (``daqp``, ``osqp``, ...), passed as the ``backend`` setting.
        duration: override [s]; rate: override [Hz].
        on_tick: called after every sample with (t, q, targets).
        progress: show a progress bar on stderr for runs longer than a couple of seconds.
        warn: called with one line before a run of more than :data:`LONG_RUN_SAMPLES` samples.
        collision: turn collision avoidance on (True) or off (False); None: as the file says.
    """
    instance = solver if isinstance(solver, Solver) else None
    name = instance.name if instance is not None else solver
    scenario = scenario.with_overrides(
        solver=name, backend=backend, duration=duration, rate=rate, collision=collision
    )
    spec = scenario.solver
    if instance is None:
        instance = make_solver(
            spec.name, scenario.model, **dict(spec.settings), **scenario.task_settings()
        )
    if scenario.has_com and not getattr(instance, "supports_com", False):
        raise ScenarioError(
            f"solver {instance.name!r} cannot track the centre of mass ({COM_FRAME!r} in "
            f"scenario {scenario.name!r}); use qp"
        )
    mode = spec.resolved_mode
    model = scenario.model
    trajectories = scenario.trajectories()
    n_samples = check_sample_count(scenario.duration, scenario.rate)  # before allocating
    if warn is not None and n_samples > LONG_RUN_SAMPLES:
        warn(
            f"{n_samples:,} samples ({scenario.duration:g} s at {scenario.rate:g} Hz): a long run, "
            f"minutes at ~1 ms per step (more than {LONG_RUN_SAMPLES:,}; Ctrl-C stops it)"
        )
    times = tr.sample_times(scenario.duration, scenario.rate)
    dt = 1.0 / scenario.rate
    feed_forward = mode == "differential"
    frames = [f.frame for f in scenario.frames]
    resolved = [None if is_com(f) else model.frame(f) for f in frames]
    n = len(times)
    nf = len(frames)

    q = np.zeros((n, model.nq))
    p_target = np.zeros((nf, n, 3))
    p_actual = np.zeros((nf, n, 3))
    w_target = np.zeros((nf, n, 4))
    w_actual = np.zeros((nf, n, 4))
    e_pos = np.zeros((nf, n))
    e_rot = np.zeros((nf, n))
    margin = np.zeros(n)
    step_time = np.zeros(max(n - 1, 0))
    data = mujoco.MjData(model.mj)
    watched = _watched_pairs(scenario)
    distance = np.zeros((n, len(watched.pairs))) if watched is not None else None

    q_k = scenario.q_start.copy()
    initial = None
    targets = targets_at(scenario, trajectories, float(times[0]), feed_forward)
    if scenario.initial == "solve":
        first = instance
        if spec.initial_solver not in ("same", spec.name):
            first = make_solver(spec.initial_solver, model)
        res = first.solve(
            targets, q_k, tol_pos=INITIAL_TOL, tol_rot=INITIAL_TOL, max_iter=INITIAL_MAX_ITER
        )
        q_k = np.asarray(res.q, dtype=float).copy()
        initial = {
            "solver": first.name,
            "converged": bool(res.converged),
            "iterations": int(res.iterations),
            "time_s": float(res.time_s),
            "message": res.message,
        }

    bar = progress_bar(
        n,
        desc=f"{scenario.name} [{spec.name}]",
        unit="sample",
        enabled=progress,
        delay=PROGRESS_AFTER_S,  # short runs show no bar at all
    )
    loop_start = time.perf_counter()
    failed_ticks, last_failure = 0, None
    try:
        for k, t in enumerate(times):
            t = float(t)
            if k > 0:
                if mode == "differential":
                    ticks = targets_at(scenario, trajectories, float(times[k - 1]), True)
                targets = targets_at(scenario, trajectories, t, feed_forward)
                t0 = time.perf_counter()
                if mode == "newton":
                    res = instance.solve(
                        targets,
                        q_k,
                        tol_pos=NEWTON_TOL,
                        tol_rot=NEWTON_TOL,
                        max_iter=spec.iterations,
                        restarts=0,  # warm-started tracking: a restart would jump elsewhere
                    )
                    q_k = np.asarray(res.q, dtype=float)
                else:
                    q_k = np.asarray(instance.step(q_k, ticks, dt), dtype=float)
                    status = getattr(instance, "last_status", "ok")
                    if status != "ok":  # the tick returned its input: count it, keep why
                        failed_ticks, last_failure = failed_ticks + 1, status
                step_time[k - 1] = time.perf_counter() - t0
            q[k] = q_k
            errors = pose_errors(model, q_k, targets, data)  # the one rule; kinematics at q_k
            for i, (fr, tg) in enumerate(zip(resolved, targets, strict=True)):
                if fr is None:  # centre of mass
                    T = np.eye(4)
                    T[:3, 3] = com_position(model, data)
                else:
                    T = frame_pose(data, fr)
                p_target[i, k] = tg.position
                p_actual[i, k] = T[:3, 3]
                w_target[i, k] = rotation_to_wxyz(tg.rotation)
                w_actual[i, k] = rotation_to_wxyz(T[:3, :3])
                e_pos[i, k], e_rot[i, k] = errors[tg.frame].position, errors[tg.frame].rotation
            margin[k] = model.limit_margin(q_k)
            if watched is not None and distance is not None:
                distance[k] = pair_distances(model, data, watched.pairs)
            if on_tick is not None:
                on_tick(t, q_k.copy(), targets)
            bar.update(1)
    finally:
        bar.close()
    wall = time.perf_counter() - loop_start

    return RunResult(
        scenario=scenario,
        solver=spec.name,
        mode=mode,
        t=times,
        q=q,
        p_target={f: p_target[i] for i, f in enumerate(frames)},
        p_actual={f: p_actual[i] for i, f in enumerate(frames)},
        wxyz_target={f: w_target[i] for i, f in enumerate(frames)},
        wxyz_actual={f: w_actual[i] for i, f in enumerate(frames)},
        position_error={f: e_pos[i] for i, f in enumerate(frames)},
        rotation_error={f: e_rot[i] for i, f in enumerate(frames)},
        limit_margin=margin,
        step_time=step_time,
        wall_time=wall,
        initial=initial,
        failed_ticks=failed_ticks,
        last_failure=last_failure,
        collision_pairs=watched,
        collision_distance=distance,
        collision_on=getattr(instance, "collision_pairs", None) is not None,
    )


def _watched_pairs(scenario: Scenario) -> CollisionPairs | None:
    """The pairs a run measures (see the module docstring), or None."""
    settings = scenario.collision_settings()
    if settings is None:
        return None
    return select_pairs(scenario.model, settings, scenario.model.home_q())


def compare(
    scenario: Scenario,
    solvers: Sequence[str] = ("qp", "poe"),
    *,
    duration: float | None = None,
    rate: float | None = None,
    progress: bool = False,
    warn: Callable[[str], None] | None = None,
) -> list[RunResult]:
    """Run the same scenario with each solver in its own mode (qp: differential, poe: newton).

    The file's solver keeps its settings; the others run with default settings.
    """
    for s in solvers:  # every solver's overrides and frames are checked before the first run
        scenario.with_overrides(solver=s, duration=duration, rate=rate)
    return [
        run(
            scenario,
            solver=s,
            duration=duration,
            rate=rate,
            progress=progress,
            warn=warn if i == 0 else None,  # one warning for the whole comparison
        )
        for i, s in enumerate(solvers)
    ]
