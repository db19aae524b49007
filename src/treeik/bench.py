"""``treeik bench``: speed and success of treeik's solvers, side by side with peers, in one run.

Sections (each a flat function returning a plain dict, collected by :func:`run_bench`):

* :func:`bench_step` — one QP control tick on the seed tree (3 frame tasks, posture task,
  configuration and velocity limits): treeik's QP step per backend next to stock
  ``mink.solve_ik`` on the identical problem, and the stock tick split into FK update, QP
  assembly (``mink.build_ik``) and QP solve.
* :func:`bench_static` — static 3-frame IK to consistent random targets (FK of random in-limit
  configurations), from home and from random starts, for every treeik solver.
* :func:`bench_peers` — the E3 chain of the seed tree: treeik ``poe`` vs
  ``modern_robotics.IKinSpace`` on the same targets and starts.
* :func:`bench_scaling` — step and static-solve cost vs joints and frame tasks on generated trees.

Timing rules: every comparison runs its contestants interleaved (A B C, B C A, ... round by
round, or problem by problem), so machine load drifts hit all of them alike; ratios are taken
pair by pair (same round or same problem) and then summarised by their median. Times are wall
clock (``time.perf_counter``) in seconds in the JSON and in µs/ms in the report.
"""

from __future__ import annotations

import contextlib
import cProfile
import importlib
import importlib.metadata
import io
import itertools
import math
import os
import platform
import pstats
import subprocess
import sys
import time
import warnings
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

from treeik.model import RobotModel, load_model
from treeik.solvers.base import Target, pose_errors, validate_target, within_tolerance

TOL_POS = 1e-6  # [m] success tolerance of every static solve
TOL_ROT = 1e-6  # [rad]
DT = 0.01  # [s] control tick of the step benchmarks
SEED_FRAMES = ("E1", "E2", "E3")
STATIC_SOLVERS = ("qp", "poe", "poe-lm", "poe-broyden", "poe-damped")
REPORT_DAMPING = 0.01  # the seed report's damping λ, used for poe-damped
JUDGED_BACKEND = "daqp"  # treeik QPSolver's default backend

# Targets of issue 6.
TARGET_STEP_RATIO = 0.5  # treeik QP step time / stock mink.solve_ik time, at most
TARGET_SUCCESS = 0.999  # best solver's success rate on the seed tree, at least
TARGET_MEDIAN_S = 1e-3  # best solver's median static solve time [s], at most
TARGET_PEER_SPEEDUP = 20.0  # IKinSpace time / poe time, at least


# ---------------------------------------------------------------------- configuration
@dataclass
class BenchConfig:
    """How much work each section does (``quick`` shrinks everything to run in < 1 min)."""

    quick: bool = False
    seed: int = 0
    step_rounds: int = 41  # interleaved rounds of the step benchmark
    step_inner: int = 40  # calls per contestant per round (one sample = their mean)
    n_static: int = 1000  # problems per start kind
    n_static_damped: int = 100  # poe-damped (λ = 0.01) takes ~2,500 updates: first problems only
    n_peer: int = 1000  # E3-chain problems per start kind
    scaling_joints: tuple[int, ...] = (6, 12, 24, 36, 48, 60)
    scaling_frames: tuple[int, ...] = (1, 2, 4, 8)
    scaling_frames_joints: int = 60  # joints of the trees of the frame-count sweep
    scaling_joints_frames: int = 3  # frames of the trees of the joint-count sweep
    scaling_rounds: int = 15
    scaling_inner: int = 20
    n_scaling_static: int = 20  # static problems per generated tree
    profile_calls: int = 300

    @classmethod
    def make(cls, quick: bool, seed: int = 0) -> BenchConfig:
        if not quick:
            return cls(seed=seed)
        return cls(
            quick=True,
            seed=seed,
            step_rounds=9,
            step_inner=15,
            n_static=100,
            n_static_damped=10,
            n_peer=40,
            scaling_joints=(6, 24, 60),
            scaling_frames=(1, 8),
            scaling_rounds=5,
            scaling_inner=8,
            n_scaling_static=4,
            profile_calls=60,
        )


# ---------------------------------------------------------------------- progress and stats
# Progress-bar units per piece of work, roughly proportional to its time (peer problem = 1).
W_STEP = 3  # one interleaved round of one backend
W_STATIC = 2  # one seed-tree problem through every static solver


def w_scaling(cfg: BenchConfig) -> int:
    """Units of one generated tree (its step rounds and static problems)."""
    return 5 * cfg.n_scaling_static


class Progress:
    """A one-line progress bar on stderr: ``[#####.....]  50%  section: detail``."""

    def __init__(self, total: int, enabled: bool = True, width: int = 30):
        self.total = max(1, total)
        self.done = 0
        self.enabled = enabled
        self.width = width
        self._t0 = time.perf_counter()
        self._last = 0.0

    def advance(self, label: str, n: int = 1) -> None:
        self.done = min(self.total, self.done + n)
        now = time.perf_counter()
        # Redraw at most 10 times a second: drawing must not cost measurable time.
        if self.enabled and (now - self._last > 0.1 or self.done == self.total):
            self._last = now
            filled = int(self.width * self.done / self.total)
            bar = "#" * filled + "." * (self.width - filled)
            pct = 100 * self.done / self.total
            line = f"\r[{bar}] {pct:5.1f}%  {now - self._t0:6.1f} s  {label[:40]:<40}"
            sys.stderr.write(line)
            sys.stderr.flush()

    def close(self) -> None:
        if self.enabled:
            sys.stderr.write("\n")
            sys.stderr.flush()


def summary(samples: Sequence[float]) -> dict[str, float]:
    """Median, 95th percentile, mean, min and count of samples (NaN-free; empty → NaN)."""
    x = np.asarray([s for s in samples if math.isfinite(s)], dtype=float)
    if x.size == 0:
        return {"median": math.nan, "p95": math.nan, "mean": math.nan, "min": math.nan, "n": 0}
    return {
        "median": float(np.median(x)),
        "p95": float(np.percentile(x, 95)),
        "mean": float(np.mean(x)),
        "min": float(np.min(x)),
        "n": int(x.size),
    }


def interleaved_times(
    fns: dict[str, Callable[[], object]],
    rounds: int,
    inner: int,
    progress: Progress | None = None,
    label: str = "",
    weight: int = 1,
) -> dict[str, np.ndarray]:
    """Per-call wall time [s] of each function, one sample per round.

    In each round every function runs ``inner`` times back to back and its sample is the mean;
    the order rotates from round to round (A B C, B C A, C A B, ...), so drifts in machine load
    and cache state hit every contestant alike. One warm-up call each runs first.
    """
    names = list(fns)
    for name in names:
        fns[name]()
    out = {name: np.empty(rounds) for name in names}
    for r in range(rounds):
        k = r % len(names)
        for name in names[k:] + names[:k]:
            fn = fns[name]
            t0 = time.perf_counter()
            for _ in range(inner):
                fn()
            out[name][r] = (time.perf_counter() - t0) / inner
        if progress is not None:
            progress.advance(label, weight)
    return out


def paired_ratio(a: Sequence[float], b: Sequence[float]) -> dict[str, float]:
    """Summary of a[i] / b[i] over pairs measured together (same round or same problem)."""
    ra = np.asarray(a, dtype=float)
    rb = np.asarray(b, dtype=float)
    ok = np.isfinite(ra) & np.isfinite(rb) & (rb > 0)
    return summary((ra[ok] / rb[ok]).tolist())


def profile_top(fn: Callable[[], object], calls: int, top: int = 8) -> dict[str, Any]:
    """cProfile ``calls`` runs of ``fn``; the ``top`` functions by own time (tottime).

    Returns the total profiled time [s] per call and, per entry, the function
    (``module:line(name)``), calls per run, own and cumulative time per run [s] and the share
    of own time in the total.
    """
    prof = cProfile.Profile()
    prof.enable()
    for _ in range(calls):
        fn()
    prof.disable()
    stats = pstats.Stats(prof, stream=io.StringIO())
    raw = stats.stats  # type: ignore[attr-defined]
    total = sum(v[2] for v in raw.values())
    rows = []
    for (path, line, name), (_cc, nc, tt, ct, _callers) in sorted(
        raw.items(), key=lambda kv: kv[1][2], reverse=True
    )[:top]:
        rows.append(
            {
                "function": f"{_short_path(path)}:{line}({name})",
                "calls_per_run": nc / calls,
                "tottime_s": tt / calls,
                "cumtime_s": ct / calls,
                "share": tt / total if total > 0 else math.nan,
            }
        )
    by_file: dict[str, float] = {}
    for (path, _line, _name), (_cc, _nc, tt, _ct, _callers) in raw.items():
        key = _short_path(path)
        by_file[key] = by_file.get(key, 0.0) + tt
    files = sorted(by_file.items(), key=lambda kv: kv[1], reverse=True)[:6]
    return {
        "per_call_s": total / calls,
        "top": rows,
        "by_file": [{"file": f, "share": tt / total if total > 0 else math.nan} for f, tt in files],
    }


def _short_path(path: str) -> str:
    """``.../site-packages/mink/tasks/task.py`` → ``mink/tasks/task.py``."""
    if path == "~":
        return "(built-ins)"
    p = path.replace("\\", "/")
    for marker in ("site-packages/", "/src/"):
        if marker in p:
            return p.split(marker, 1)[1]
    return p if len(p) < 60 else "…" + p[-57:]


# ---------------------------------------------------------------------- machine info
def machine_info() -> dict[str, Any]:
    """CPU model, cores, load, OS, Python and the versions of the libraries measured."""
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as fh:
            for line in fh:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    versions = {}
    for pkg in (
        "treeik",
        "numpy",
        "scipy",
        "mujoco",
        "mink",
        "qpsolvers",
        "daqp",
        "osqp",
        "quadprog",
        "clarabel",
        "numba",
        "modern_robotics",
    ):
        try:
            versions[pkg] = importlib.metadata.version(pkg)
        except importlib.metadata.PackageNotFoundError:
            versions[pkg] = None
    try:
        usable = len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        usable = os.cpu_count() or 1
    try:
        load = [round(x, 2) for x in os.getloadavg()]
    except OSError:
        load = []
    commit = None
    with contextlib.suppress(OSError, subprocess.SubprocessError):
        commit = (
            subprocess.run(
                ["git", "rev-parse", "--short", "HEAD"],
                cwd=Path(__file__).resolve().parent,
                capture_output=True,
                text=True,
                timeout=5,
                check=False,
            ).stdout.strip()
            or None
        )
    return {
        "cpu": cpu,
        "cores_logical": os.cpu_count(),
        "cores_usable": usable,
        "load_average_1_5_15": load,
        "os": f"{platform.system()} {platform.release()}",
        "python": platform.python_version(),
        "versions": versions,
        "commit": commit,
        "date_utc": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
    }


# ---------------------------------------------------------------------- problems
def random_q(model: RobotModel, rng: np.random.Generator, margin: float = 0.0) -> np.ndarray:
    """A random configuration inside the joint limits, ``margin`` [fraction of range] inside.

    Unlimited hinges are drawn in [-π, π]; free and ball joints stay at qpos0.
    """
    q = model.qpos0
    for j in model.joints:
        if j.type not in ("hinge", "slide"):
            continue
        lo, hi = j.range if j.range is not None else (-math.pi, math.pi)
        pad = margin * (hi - lo)
        q[j.qpos_adr] = rng.uniform(lo + pad, hi - pad)
    return q


def targets_at(model: RobotModel, q: np.ndarray, frames: Sequence[str]) -> list[Target]:
    """Full-pose targets equal to the frames' poses at ``q`` (consistent by construction)."""
    poses = model.fk(q, list(frames))
    return [validate_target(Target(f, poses[f])) for f in frames]


def velocity_limits(model: RobotModel) -> dict[str, float]:
    """Per-joint speed limits of the step problems: π rad/s for hinges, 1 m/s for slides."""
    return {
        j.name: (math.pi if j.type == "hinge" else 1.0)
        for j in model.joints
        if j.type in ("hinge", "slide")
    }


def scaling_tree_xml(n_joints: int, n_frames: int, seed: int = 0) -> str:
    """MJCF of a generated tree: a trunk, then ``n_frames`` branches, one site at each tip.

    The trunk holds ``n_joints // (n_frames + 1)`` joints and the rest are shared out evenly
    over the branches, one hinge per body. Links are 0.3 m in random directions; hinge axes
    are random unit vectors; ranges [-π/2, π/2] rad. Tip sites ``tip0..`` have random
    orientations. The same arguments always give the same MJCF.
    """
    if n_frames < 1 or n_joints < n_frames:
        raise ValueError(f"need n_joints >= n_frames >= 1, got {n_joints}, {n_frames}")
    rng = np.random.default_rng([seed, n_joints, n_frames])
    n_trunk = n_joints // (n_frames + 1)
    rest = n_joints - n_trunk
    per_branch = [rest // n_frames + (1 if b < rest % n_frames else 0) for b in range(n_frames)]

    def vec(v: np.ndarray) -> str:
        return " ".join(f"{x:.6f}" for x in v)

    def unit() -> np.ndarray:
        v = rng.normal(size=3)
        return v / np.linalg.norm(v)

    counter = iter(range(n_joints))

    def link(inner: str) -> str:
        i = next(counter)
        offset = 0.3 * unit()
        return (
            f'<body name="b{i}" pos="{vec(offset)}">'
            f'<joint name="q{i}" type="hinge" axis="{vec(unit())}" range="-1.5708 1.5708"/>'
            f'<geom type="capsule" size="0.03" fromto="0 0 0 {vec(-offset)}"/>{inner}</body>'
        )

    # Build the branches first (innermost out) so that every joint gets a distinct name.
    branches = []
    for b, count in enumerate(per_branch):
        quat = rng.normal(size=4)
        quat /= np.linalg.norm(quat)
        xml = f'<site name="tip{b}" pos="{vec(0.1 * unit())}" quat="{vec(quat)}"/>'
        for _ in range(count):
            xml = link(xml)
        branches.append(xml)
    tree = "".join(branches)
    for _ in range(n_trunk):
        tree = link(tree)
    return (
        f'<mujoco model="scaling_{n_joints}j_{n_frames}f">'
        '<compiler angle="radian" autolimits="true"/><option gravity="0 0 0"/>'
        "<default><geom contype='0' conaffinity='0' density='100'/></default>"
        f"<worldbody>{tree}</worldbody></mujoco>"
    )


def scaling_tree(n_joints: int, n_frames: int, seed: int = 0) -> RobotModel:
    """The compiled :func:`scaling_tree_xml` model."""
    mj = mujoco.MjModel.from_xml_string(scaling_tree_xml(n_joints, n_frames, seed))
    return RobotModel(mj, name=f"tree_{n_joints}j_{n_frames}f")


# ---------------------------------------------------------------------- stock mink
@dataclass
class MinkProblem:
    """Stock mink objects of one step problem: configuration, tasks and limits."""

    configuration: Any
    tasks: list[Any]
    limits: list[Any]
    frame_tasks: list[Any] = field(default_factory=list)


def stock_mink_problem(
    model: RobotModel,
    q: np.ndarray,
    targets: Sequence[Target],
    settings: dict[str, Any],
) -> MinkProblem:
    """The step problem in stock mink: one FrameTask per target, a PostureTask at ``q_posture``,
    ConfigurationLimit and VelocityLimit.

    ``settings`` holds the numbers the treeik QP solver uses (see :func:`qp_settings`), so the
    two sides solve the identical QP.
    """
    import mink

    cfg = mink.Configuration(model.mj, q.copy())
    frame_tasks = []
    for t in targets:
        fr = model.frame(t.frame)
        task = mink.FrameTask(
            fr.name,
            fr.kind,
            position_cost=t.position_cost,
            orientation_cost=t.effective_orientation_cost,
            gain=settings["gain"],
            lm_damping=settings["lm_damping"],
        )
        task.set_target(mink.SE3.from_matrix(t.T_world_target))
        frame_tasks.append(task)
    tasks = list(frame_tasks)
    if settings["posture_cost"] > 0:
        posture = mink.PostureTask(model.mj, cost=settings["posture_cost"], gain=settings["gain"])
        posture.set_target(np.asarray(settings["q_posture"], dtype=float))
        tasks.append(posture)
    limits = [
        mink.ConfigurationLimit(
            model.mj, gain=settings["limit_gain"], min_distance_from_limits=settings["limit_margin"]
        )
    ]
    if settings["velocity_limits"]:
        limits.append(mink.VelocityLimit(model.mj, settings["velocity_limits"]))
    return MinkProblem(cfg, tasks, limits, frame_tasks)


def default_qp_settings(model: RobotModel) -> dict[str, Any]:
    """Step-problem numbers used when the treeik QP solver does not report its own."""
    return {
        "gain": 1.0,
        "lm_damping": 0.0,
        "posture_cost": 1e-3,
        "q_posture": model.home_q(),
        "limit_gain": 0.95,
        "limit_margin": 0.0,
        "velocity_limits": velocity_limits(model),
        "damping": 1e-12,
        "backend_options": {},
    }


# ---------------------------------------------------------------------- treeik solvers
def solver_available(name: str) -> str | None:
    """``None`` if the solver's module imports, else the reason it does not."""
    from treeik.solvers.registry import SOLVERS

    try:
        importlib.import_module(SOLVERS[name][0])
    except Exception as exc:  # a half-written solver module must not stop the benchmark
        return f"{type(exc).__name__}: {exc}"
    return None


def make_bench_solver(name: str, model: RobotModel, **settings: Any) -> Any:
    """A treeik solver by registry name; poe-damped gets the report's step factor λ = 0.01."""
    from treeik.solvers.registry import make_solver

    if name == "poe-damped":
        settings.setdefault("step_size", REPORT_DAMPING)
    return make_solver(name, model, **settings)


def qp_settings(solver: Any, model: RobotModel) -> dict[str, Any]:
    """The QP numbers of a treeik QPSolver, read from its public settings, so that the stock
    mink problem built from them is the identical QP (missing ones keep the defaults)."""
    out = default_qp_settings(model)
    for key, attr in (
        ("gain", "gain"),
        ("lm_damping", "lm_damping"),
        ("posture_cost", "posture_cost"),
        ("limit_gain", "limit_gain"),
        ("limit_margin", "min_distance_from_limits"),
        ("velocity_limits", "velocity"),
        ("damping", "damping"),
        ("backend_options", "backend_options"),
    ):
        if hasattr(solver, attr):
            out[key] = getattr(solver, attr)
    return out


# ---------------------------------------------------------------------- section: step
def step_problem(model: RobotModel, rng: np.random.Generator, frames: Sequence[str]):
    """A start configuration and moving-target set for a step benchmark.

    The start is random in-limit (10 % of each range inside); targets are the frames' poses at
    a configuration 0.3 rad/m away, so every tick has real work and some limits are active.
    """
    q = random_q(model, rng, margin=0.1)
    lo, hi = model.lower_upper()
    q_goal = np.clip(q + rng.normal(0.0, 0.3, q.shape), lo, hi)
    return q, targets_at(model, q_goal, frames)


def bench_step(
    cfg: BenchConfig,
    progress: Progress | None = None,
    model: RobotModel | None = None,
    frames: Sequence[str] = SEED_FRAMES,
    backends: Sequence[str] | None = None,
) -> dict[str, Any]:
    """Step latency: treeik QP step per backend vs stock mink on the identical problem.

    A stock tick is ``configuration.update(q)`` → ``mink.solve_ik`` → ``integrate``; treeik's
    tick is ``QPSolver.step(q, targets, dt)``, which does the same work. Δq of the two are
    compared on the benchmark's own problem (the equality test proper lives in the QP tests).
    """
    import mink
    import qpsolvers

    from treeik.solvers.registry import installed_backends

    model = model or load_model("seed_tree")
    rng = np.random.default_rng([cfg.seed, 1])
    q, targets = step_problem(model, rng, frames)
    backends = list(backends or installed_backends())
    qp_missing = solver_available("qp")
    out: dict[str, Any] = {
        "model": model.name,
        "nv": model.nv,
        "frames": list(frames),
        "dt_s": DT,
        "rounds": cfg.step_rounds,
        "calls_per_round": cfg.step_inner,
        "backends": {},
        "treeik_available": qp_missing is None,
        "treeik_missing_reason": qp_missing,
    }
    for backend in backends:
        entry: dict[str, Any] = {}
        solver = None
        settings = default_qp_settings(model)
        if qp_missing is None:
            try:
                solver = make_bench_solver("qp", model, backend=backend)
                settings = qp_settings(solver, model)
            except Exception as exc:
                entry["treeik_error"] = f"{type(exc).__name__}: {exc}"
        prob = stock_mink_problem(model, q, targets, settings)
        c = prob.configuration
        damping = settings.get("damping", 1e-12)

        opts = dict(settings.get("backend_options") or {})
        entry["backend_options"] = opts

        def stock_tick(c=c, prob=prob, backend=backend, damping=damping, opts=opts) -> np.ndarray:
            c.update(q)
            v = mink.solve_ik(
                c, prob.tasks, DT, solver=backend, damping=damping, limits=prob.limits, **opts
            )
            return c.integrate(v, DT)

        def fk_only(c=c) -> None:
            c.update(q)

        def assemble(c=c, prob=prob, damping=damping):
            return mink.build_ik(c, prob.tasks, DT, damping=damping, limits=prob.limits)

        problem = assemble()

        def qp_only(problem=problem, backend=backend, opts=opts):
            return qpsolvers.solve_problem(problem, solver=backend, **opts)

        try:
            q_stock = stock_tick()
        except Exception as exc:  # e.g. a backend that cannot solve this QP
            entry["stock_error"] = f"{type(exc).__name__}: {exc}"
            out["backends"][backend] = entry
            continue
        fns: dict[str, Callable[[], object]] = {
            "stock": stock_tick,
            "fk": fk_only,
            "assembly": assemble,
            "solve": qp_only,
        }
        if solver is not None:
            try:
                q_tree = solver.step(q, targets, DT)
                entry["max_abs_dq_diff"] = float(np.max(np.abs((q_tree - q) - (q_stock - q))))
                fns["treeik"] = lambda solver=solver: solver.step(q, targets, DT)
                # A control loop makes new targets every tick: then nothing converted for the
                # last tick can be reused. Checked copies of the same poses, a new set per call.
                pool = [
                    [validate_target(replace(t)) for t in targets]
                    for _ in range(max(2, cfg.step_inner))
                ]
                turn = itertools.cycle(pool)
                fns["treeik_new_targets"] = lambda solver=solver, turn=turn: solver.step(
                    q, next(turn), DT
                )
            except Exception as exc:
                entry["treeik_error"] = f"{type(exc).__name__}: {exc}"
        times = interleaved_times(
            fns, cfg.step_rounds, cfg.step_inner, progress, f"step: {backend}", W_STEP
        )
        entry["times"] = {k: summary(v) for k, v in times.items()}
        entry["split_share_of_stock"] = {
            k: paired_ratio(times[k], times["stock"])["median"] for k in ("fk", "assembly", "solve")
        }
        if "treeik" in times:
            entry["ratio_treeik_over_stock"] = paired_ratio(times["treeik"], times["stock"])
            entry["ratio_new_targets_over_stock"] = paired_ratio(
                times["treeik_new_targets"], times["stock"]
            )
        out["backends"][backend] = entry
    ratios = {
        b: e["ratio_treeik_over_stock"]["median"]
        for b, e in out["backends"].items()
        if "ratio_treeik_over_stock" in e
    }
    # The target is judged on treeik's default backend (daqp): picking whichever backend
    # happens to give the lowest ratio would reward a slow stock baseline, not a fast step.
    judged = JUDGED_BACKEND if JUDGED_BACKEND in ratios else next(iter(ratios), None)
    out["judged_backend"] = judged
    out["judged_ratio"] = ratios.get(judged) if judged else None
    return out


def step_total_units(cfg: BenchConfig) -> int:
    from treeik.solvers.registry import installed_backends

    return W_STEP * cfg.step_rounds * len(installed_backends())


# ---------------------------------------------------------------------- section: static
def static_problems(
    model: RobotModel, n: int, rng: np.random.Generator, frames: Sequence[str]
) -> list[tuple[list[Target], np.ndarray]]:
    """``n`` (targets, random start) pairs: targets are FK of a random in-limit configuration,
    the start another independent random in-limit configuration."""
    out = []
    for _ in range(n):
        out.append((targets_at(model, random_q(model, rng), frames), random_q(model, rng)))
    return out


def run_static(
    model: RobotModel,
    solvers: dict[str, Any],
    problems: Sequence[tuple[list[Target], np.ndarray]],
    starts: str,
    progress: Progress | None = None,
    label: str = "",
    limit: dict[str, int] | None = None,
) -> dict[str, dict[str, list[float]]]:
    """Solve every problem with every solver, interleaved problem by problem.

    ``starts`` is ``"home"`` (the model's home configuration) or ``"random"`` (each problem's
    own random start). Success is judged here, by MuJoCo FK of the returned q, at
    :data:`TOL_POS` and :data:`TOL_ROT`, not by the solver's own flag. ``limit`` caps the
    number of problems of slow solvers (they run on the first problems only).
    """
    limit = limit or {}
    data = mujoco.MjData(model.mj)
    home = model.home_q()
    raw: dict[str, dict[str, list[float]]] = {
        name: {"time_s": [], "success": [], "iterations": [], "flag_agrees": [], "crashed": []}
        for name in solvers
    }
    names = list(solvers)
    for i, (targets, q_rand) in enumerate(problems):
        q0 = home if starts == "home" else q_rand
        k = i % len(names)
        for name in names[k:] + names[:k]:
            if i >= limit.get(name, len(problems)):
                continue
            rec = raw[name]
            t0 = time.perf_counter()
            try:
                res = solvers[name].solve(targets, q0.copy(), tol_pos=TOL_POS, tol_rot=TOL_ROT)
            except Exception:  # a crash is a failed solve, counted and reported
                rec["time_s"].append(time.perf_counter() - t0)
                rec["success"].append(0.0)
                rec["iterations"].append(math.nan)
                rec["flag_agrees"].append(math.nan)
                rec["crashed"].append(1.0)
                continue
            elapsed = time.perf_counter() - t0
            ok = within_tolerance(pose_errors(model, res.q, targets, data), TOL_POS, TOL_ROT)
            rec["time_s"].append(elapsed)
            rec["success"].append(1.0 if ok else 0.0)
            rec["iterations"].append(float(res.iterations))
            rec["flag_agrees"].append(1.0 if bool(res.converged) == ok else 0.0)
            rec["crashed"].append(0.0)
        if progress is not None:
            progress.advance(label, W_STATIC)
    return raw


def summarize_static(raw: dict[str, dict[str, list[float]]]) -> dict[str, Any]:
    """Success rate, time and iteration statistics per solver."""
    out = {}
    for name, rec in raw.items():
        succ = np.asarray(rec["success"])
        t = np.asarray(rec["time_s"])
        it = np.asarray(rec["iterations"])
        out[name] = {
            "n": int(succ.size),
            "success_rate": float(succ.mean()) if succ.size else math.nan,
            "time_s": summary(t.tolist()),
            "time_s_successful": summary(t[succ > 0].tolist()),
            "iterations_median": float(np.nanmedian(it)) if np.any(np.isfinite(it)) else math.nan,
            # Cost of one update [s]: separates the kernel's cost from how many updates it takes.
            "per_iteration_s": summary((t[it > 0] / it[it > 0]).tolist())["median"],
            "flag_agreement": float(np.nanmean(rec["flag_agrees"]))
            if np.any(np.isfinite(rec["flag_agrees"]))
            else math.nan,
            "crashes": int(np.sum(rec["crashed"])),
        }
    return out


def bench_static(cfg: BenchConfig, progress: Progress | None = None) -> dict[str, Any]:
    """Static 3-frame IK on the seed tree for every available treeik solver."""
    model = load_model("seed_tree")
    rng = np.random.default_rng([cfg.seed, 2])
    problems = static_problems(model, cfg.n_static, rng, SEED_FRAMES)
    solvers, missing = {}, {}
    for name in STATIC_SOLVERS:
        why = solver_available(name)
        if why is None:
            try:
                solvers[name] = make_bench_solver(name, model)
            except Exception as exc:
                why = f"{type(exc).__name__}: {exc}"
        if why is not None:
            missing[name] = why
    out: dict[str, Any] = {
        "model": model.name,
        "frames": list(SEED_FRAMES),
        "n": cfg.n_static,
        "tol_pos_m": TOL_POS,
        "tol_rot_rad": TOL_ROT,
        "poe_damped_lambda": REPORT_DAMPING,
        "missing": missing,
        "solvers": {name: _describe(sv) for name, sv in solvers.items()},
        "starts": {},
    }
    for starts in ("home", "random"):
        if not solvers:
            if progress is not None:
                progress.advance("static: no solvers", W_STATIC * cfg.n_static)
            continue
        raw = run_static(
            model,
            solvers,
            problems,
            starts,
            progress,
            f"static: {starts}",
            limit={"poe-damped": cfg.n_static_damped},
        )
        out["starts"][starts] = summarize_static(raw)
    out["best"] = best_static(out)
    return out


def _describe(solver: Any) -> str:
    """``repr`` of a solver plus its iteration budget (and restarts, if it makes any)."""
    extra = [
        f"{attr}={getattr(solver, attr)}"
        for attr in ("max_iter", "restarts")
        if isinstance(getattr(solver, attr, None), int)
    ]
    return f"{solver!r}" + (f" [{', '.join(extra)}]" if extra else "")


def best_static(static: dict[str, Any]) -> dict[str, Any] | None:
    """The solver with the highest success (ties: lowest median time) over both start kinds."""
    rows = []
    names = {n for s in static["starts"].values() for n in s}
    for name in names:
        per = [static["starts"][k][name] for k in static["starts"] if name in static["starts"][k]]
        succ = min(p["success_rate"] for p in per)
        med = max(p["time_s"]["median"] for p in per)
        rows.append((-succ, med, name))
    if not rows:
        return None
    rows.sort()
    _, med, name = rows[0]
    return {"solver": name, "min_success_rate": -rows[0][0], "max_median_time_s": med}


# ---------------------------------------------------------------------- section: peers
def bench_peers(cfg: BenchConfig, progress: Progress | None = None) -> dict[str, Any]:
    """E3 chain of the seed tree: treeik ``poe`` vs ``modern_robotics.IKinSpace``.

    Both get the same targets (FK of random in-limit configurations) and the same starts
    (home, random). IKinSpace stops when ‖ω_s‖ ≤ eomg and ‖v_s‖ ≤ ev, where V_s = [ω_s; v_s] =
    [Ad_Tsb] log(Tsb⁻¹ T) is the error twist expressed in the space frame: ‖ω_s‖ is the
    rotation error angle [rad], but v_s mixes the position error with p × ω_s, so it is not a
    distance. Both solvers are therefore given 1e-6 / 1e-6 and both results are judged by the
    same external check: MuJoCo FK position error ≤ 1e-6 m and rotation angle ≤ 1e-6 rad.
    IKinSpace's own flag is reported too. IKinSpace has no joint limits and a hard-coded 20
    iterations; treeik poe keeps joints inside their limits and uses its own iteration cap.
    """
    model = load_model("seed_tree")
    frame = "E3"
    out: dict[str, Any] = {"model": model.name, "frame": frame, "n": cfg.n_peer, "starts": {}}
    try:
        import modern_robotics as mr
    except ImportError as exc:
        out["missing"] = f"modern_robotics not installed ({exc}); pip install modern_robotics"
        if progress is not None:
            progress.advance("peers: skipped", 2 * cfg.n_peer)
        return out
    why = solver_available("poe")
    if why is not None:
        out["missing"] = f"treeik poe unavailable: {why}"
        if progress is not None:
            progress.advance("peers: skipped", 2 * cfg.n_peer)
        return out
    from treeik.poe import PoeTree

    tree = PoeTree(model)
    fc = tree.frame(frame)
    chain = list(fc.chain)
    Slist = tree.S[:, chain]
    M = fc.M
    poe = make_bench_solver("poe", model)
    data = mujoco.MjData(model.mj)
    rng = np.random.default_rng([cfg.seed, 3])
    problems = static_problems(model, cfg.n_peer, rng, [frame])
    home = model.home_q()
    lo, hi = model.lower_upper()
    out["chain_joints"] = [tree.joint_names[i] for i in chain]

    def in_limits(q: np.ndarray) -> bool:
        return bool(np.all(q >= lo - 1e-9) and np.all(q <= hi + 1e-9))

    try:
        from treeik.solvers.newton import ik_space as treeik_ik_space
    except ImportError:
        treeik_ik_space = None

    def chain_q(q0: np.ndarray, theta: np.ndarray) -> np.ndarray:
        th_full = tree.theta(q0)
        th_full[chain] = theta
        return tree.qpos(th_full)

    def run_one(
        who: str, targets: list[Target], q0: np.ndarray
    ) -> tuple[float, np.ndarray, float, bool]:
        """(elapsed [s], q, iterations, own flag); only the solver call itself is timed."""
        T = targets[0].T_world_target
        if who == "poe":
            t0 = time.perf_counter()
            res = poe.solve(targets, q0, tol_pos=TOL_POS, tol_rot=TOL_ROT)
            elapsed = time.perf_counter() - t0
            return elapsed, res.q, float(res.iterations), bool(res.converged)
        theta0 = tree.theta(q0)[chain]
        if who == "IKinSpace":
            t0 = time.perf_counter()
            theta, flag = mr.IKinSpace(Slist, M, T, theta0, TOL_ROT, TOL_POS)
            elapsed = time.perf_counter() - t0
            return elapsed, chain_q(q0, theta), math.nan, bool(flag)
        t0 = time.perf_counter()
        theta, flag, iters = treeik_ik_space(Slist, M, T, theta0, TOL_ROT, TOL_POS)
        elapsed = time.perf_counter() - t0
        return elapsed, chain_q(q0, theta), float(iters), bool(flag)

    names = ["poe", "IKinSpace"] + (["ik_space"] if treeik_ik_space is not None else [])
    out["contestants"] = names
    for starts in ("home", "random"):
        rec: dict[str, dict[str, list[float]]] = {
            s: {"time_s": [], "success": [], "success_in_limits": [], "iterations": [], "flag": []}
            for s in names
        }
        for i, (targets, q_rand) in enumerate(problems):
            q0 = home if starts == "home" else q_rand
            k = i % len(names)
            for who in names[k:] + names[:k]:
                elapsed, q_out, iters, flag = run_one(who, targets, q0.copy())
                ok = within_tolerance(pose_errors(model, q_out, targets, data), TOL_POS, TOL_ROT)
                rec[who]["time_s"].append(elapsed)
                rec[who]["success"].append(1.0 if ok else 0.0)
                rec[who]["success_in_limits"].append(1.0 if ok and in_limits(q_out) else 0.0)
                rec[who]["iterations"].append(iters)
                rec[who]["flag"].append(1.0 if flag else 0.0)
            if progress is not None:
                progress.advance(f"peers: {starts}")
        t_poe = np.asarray(rec["poe"]["time_s"])
        t_mr = np.asarray(rec["IKinSpace"]["time_s"])
        both = (np.asarray(rec["poe"]["success"]) > 0) & (
            np.asarray(rec["IKinSpace"]["success"]) > 0
        )
        entry: dict[str, Any] = {}
        for who in rec:
            it = np.asarray(rec[who]["iterations"])
            entry[who] = {
                "success_rate": float(np.mean(rec[who]["success"])),
                "success_in_limits_rate": float(np.mean(rec[who]["success_in_limits"])),
                "own_flag_success_rate": float(np.mean(rec[who]["flag"])),
                "time_s": summary(rec[who]["time_s"]),
                "iterations_median": float(np.nanmedian(it))
                if np.any(np.isfinite(it))
                else math.nan,
            }
        entry["speedup_all"] = paired_ratio(t_mr, t_poe)
        entry["speedup_both_solved"] = paired_ratio(t_mr[both], t_poe[both])
        entry["n_both_solved"] = int(both.sum())
        if "ik_space" in rec:
            entry["speedup_ik_space"] = paired_ratio(t_mr, np.asarray(rec["ik_space"]["time_s"]))
        out["starts"][starts] = entry
    return out


# ---------------------------------------------------------------------- section: scaling
def scaling_sizes(cfg: BenchConfig) -> list[tuple[int, int]]:
    """(joints, frames) of the generated trees: the joint sweep, then the frame sweep."""
    sizes = [(n, cfg.scaling_joints_frames) for n in cfg.scaling_joints]
    sizes += [
        (cfg.scaling_frames_joints, k)
        for k in cfg.scaling_frames
        if (cfg.scaling_frames_joints, k) not in sizes
    ]
    return sizes


def bench_scaling(cfg: BenchConfig, progress: Progress | None = None) -> dict[str, Any]:
    """Step and static-solve cost vs joints (3 frames) and vs frames (60 joints)."""
    import mink

    from treeik.solvers.registry import installed_backends

    backend = installed_backends()[0]
    sizes = scaling_sizes(cfg)
    qp_ok = solver_available("qp") is None
    static_names = [n for n in ("poe", "poe-lm", "qp") if solver_available(n) is None]
    rows = []
    for n_joints, n_frames in sizes:
        model = scaling_tree(n_joints, n_frames, cfg.seed)
        frames = [f"tip{b}" for b in range(n_frames)]
        rng = np.random.default_rng([cfg.seed, 4, n_joints, n_frames])
        q, targets = step_problem(model, rng, frames)
        row: dict[str, Any] = {"joints": n_joints, "frames": n_frames, "backend": backend}
        solver = None
        settings = default_qp_settings(model)
        if qp_ok:
            solver = make_bench_solver("qp", model, backend=backend)
            settings = qp_settings(solver, model)
        prob = stock_mink_problem(model, q, targets, settings)
        c = prob.configuration
        damping = settings.get("damping", 1e-12)

        opts = dict(settings.get("backend_options") or {})

        def stock_tick(c=c, prob=prob, damping=damping, q=q, opts=opts) -> np.ndarray:
            c.update(q)
            v = mink.solve_ik(
                c, prob.tasks, DT, solver=backend, damping=damping, limits=prob.limits, **opts
            )
            return c.integrate(v, DT)

        fns: dict[str, Callable[[], object]] = {"stock": stock_tick}
        if solver is not None:
            fns["treeik"] = lambda solver=solver, q=q, targets=targets: solver.step(q, targets, DT)
        times = interleaved_times(fns, cfg.scaling_rounds, cfg.scaling_inner)
        row["step_s"] = {k: summary(v) for k, v in times.items()}
        if "treeik" in times:
            row["step_ratio"] = paired_ratio(times["treeik"], times["stock"])["median"]
        solvers = {n: make_bench_solver(n, model) for n in static_names}
        if solvers:
            problems = static_problems(model, cfg.n_scaling_static, rng, frames)
            raw = run_static(model, solvers, problems, "home")
            row["static"] = summarize_static(raw)
        rows.append(row)
        if progress is not None:
            progress.advance(f"scaling: {n_joints} joints, {n_frames} frames", w_scaling(cfg))
    return {"backend": backend, "rows": rows, "static_solvers": static_names}


def plot_scaling(scaling: dict[str, Any], path: Path, cfg: BenchConfig) -> None:
    """2×2 panels: step time (top) and static solve time (bottom) vs joints and vs frames."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 2, figsize=(11, 7.5), constrained_layout=True)
    sweeps = [
        ("joints", lambda r: r["frames"] == cfg.scaling_joints_frames, "joints", 0),
        ("frames", lambda r: r["joints"] == cfg.scaling_frames_joints, "frame tasks", 1),
    ]
    for key, keep, xlabel, col in sweeps:
        rows = sorted((r for r in scaling["rows"] if keep(r)), key=lambda r: r[key])
        x = [r[key] for r in rows]
        fixed = (
            f"{cfg.scaling_joints_frames} frames"
            if key == "joints"
            else f"{cfg.scaling_frames_joints} joints"
        )
        ax = axes[0, col]
        for name, style, label in (
            ("stock", "o--", "stock mink.solve_ik"),
            ("treeik", "o-", "treeik qp step"),
        ):
            y = [r["step_s"].get(name, {}).get("median", math.nan) * 1e6 for r in rows]
            if any(math.isfinite(v) for v in y):
                ax.plot(x, y, style, label=label)
        ax.set_ylabel("one control tick, median [µs]")
        ax.set_title(f"step vs {xlabel} ({fixed})")
        ax = axes[1, col]
        for name in scaling["static_solvers"]:
            st = [r.get("static", {}).get(name, {}) for r in rows]
            y = [s.get("time_s", {}).get("median", math.nan) * 1e3 for s in st]
            ax.plot(x, y, "s-", label=f"{name} (labels: success)")
            for xi, yi, s in zip(x, y, st, strict=True):
                if s and math.isfinite(yi):
                    ax.annotate(
                        f"{100 * s['success_rate']:.0f}%",
                        (xi, yi),
                        fontsize=7,
                        textcoords="offset points",
                        xytext=(3, 3),
                    )
        ax.set_ylabel("static solve from home, median [ms]")
        ax.set_title(f"static solve vs {xlabel} ({fixed})")
        for ax in axes[:, col]:
            ax.set_yscale("log")
            ax.set_xlabel(xlabel)
            ax.grid(True, which="both", alpha=0.3)
            ax.legend(fontsize=8)
    fig.suptitle("treeik bench: generated trees (one run)", fontsize=10)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)


# ---------------------------------------------------------------------- profiles of misses
def profile_misses(results: dict[str, Any], cfg: BenchConfig) -> dict[str, Any]:
    """cProfile the hot path of every missed target; returns the top entries per miss."""
    out: dict[str, Any] = {}
    targets = results["targets"]
    model = load_model("seed_tree")
    rng = np.random.default_rng([cfg.seed, 5])
    if targets["step_ratio"]["hit"] is False:
        backend = results["step"]["judged_backend"]
        solver = make_bench_solver("qp", model, backend=backend)
        q, tg = step_problem(model, rng, SEED_FRAMES)
        out["step"] = {
            "what": f"treeik QPSolver.step ({backend}), seed tree",
            **profile_top(lambda: solver.step(q, tg, DT), cfg.profile_calls),
        }
    best = results["static"].get("best")
    for key in ("static_success", "static_median"):
        if targets[key]["hit"] is False and best is not None and "static" not in out:
            solver = make_bench_solver(best["solver"], model)
            probs = static_problems(model, max(10, cfg.profile_calls // 10), rng, SEED_FRAMES)
            it = iter(range(10**9))

            def solve_next(solver=solver, probs=probs, it=it) -> None:
                tg, q0 = probs[next(it) % len(probs)]
                solver.solve(tg, q0, tol_pos=TOL_POS, tol_rot=TOL_ROT)

            out["static"] = {
                "what": f"treeik {best['solver']}.solve, seed tree, random starts",
                **profile_top(solve_next, len(probs)),
            }
    if targets["peer_speedup"]["hit"] is False and solver_available("poe") is None:
        solver = make_bench_solver("poe", model)
        probs = static_problems(model, max(10, cfg.profile_calls // 10), rng, ["E3"])
        it2 = iter(range(10**9))

        def poe_next(solver=solver, probs=probs, it=it2) -> None:
            tg, q0 = probs[next(it) % len(probs)]
            solver.solve(tg, q0, tol_pos=TOL_POS, tol_rot=TOL_ROT)

        out["peers"] = {
            "what": "treeik poe.solve, E3 chain, random starts",
            **profile_top(poe_next, len(probs)),
        }
    return out


# ---------------------------------------------------------------------- targets
def judge_targets(results: dict[str, Any]) -> dict[str, Any]:
    """Hit / miss of issue 6's targets, with the figures they were judged on."""
    step = results["step"]
    ratio = step.get("judged_ratio")
    diffs = [e["max_abs_dq_diff"] for e in step["backends"].values() if "max_abs_dq_diff" in e]
    t: dict[str, Any] = {
        "step_ratio": {
            "goal": f"treeik QP step <= {TARGET_STEP_RATIO}x stock mink.solve_ik",
            "value": ratio,
            "backend": step.get("judged_backend"),
            "hit": None if ratio is None else bool(ratio <= TARGET_STEP_RATIO),
            "max_abs_dq_diff": max(diffs) if diffs else None,
        }
    }
    best = results["static"].get("best")
    t["static_success"] = {
        "goal": f"best solver >= {100 * TARGET_SUCCESS:.1f}% success (home and random starts)",
        "value": None if best is None else best["min_success_rate"],
        "solver": None if best is None else best["solver"],
        "hit": None if best is None else bool(best["min_success_rate"] >= TARGET_SUCCESS),
    }
    t["static_median"] = {
        "goal": f"best solver median <= {TARGET_MEDIAN_S * 1e3:g} ms",
        "value": None if best is None else best["max_median_time_s"],
        "solver": None if best is None else best["solver"],
        "hit": None if best is None else bool(best["max_median_time_s"] <= TARGET_MEDIAN_S),
    }
    peers = results["peers"]
    if peers.get("starts"):
        speed = min(
            min(e["speedup_all"]["median"], e["speedup_both_solved"]["median"])
            for e in peers["starts"].values()
        )
        # A pose reached outside the joint limits is no solution for the robot, so success is
        # compared on in-limit solutions; the raw pose-only comparison is reported beside it.
        succ_ok = all(
            e["poe"]["success_in_limits_rate"] >= e["IKinSpace"]["success_in_limits_rate"]
            for e in peers["starts"].values()
        )
        raw_ok = all(
            e["poe"]["success_rate"] >= e["IKinSpace"]["success_rate"]
            for e in peers["starts"].values()
        )
        t["peer_speedup"] = {
            "goal": f"poe >= {TARGET_PEER_SPEEDUP:g}x faster than IKinSpace, success >= its",
            "value": speed,
            "success_equal_or_better": succ_ok,
            "raw_success_equal_or_better": raw_ok,
            "hit": bool(speed >= TARGET_PEER_SPEEDUP and succ_ok),
        }
    else:
        t["peer_speedup"] = {
            "goal": f"poe >= {TARGET_PEER_SPEEDUP:g}x faster than IKinSpace",
            "value": None,
            "hit": None,
        }
    return t


# ---------------------------------------------------------------------- report
def _us(x: float | None) -> str:
    return "—" if x is None or not math.isfinite(x) else f"{x * 1e6:,.1f}"


def _ms(x: float | None) -> str:
    return "—" if x is None or not math.isfinite(x) else f"{x * 1e3:,.3f}"


def _pct(x: float | None) -> str:
    return "—" if x is None or not math.isfinite(x) else f"{100 * x:.1f}%"


def _gap(value: float | None, goal: float, lower_is_better: bool) -> str:
    """How far a figure is from its goal, as a factor (``—`` when met or not measured)."""
    if value is None or not math.isfinite(value) or value <= 0:
        return "—"
    factor = value / goal if lower_is_better else goal / value
    return "—" if factor <= 1 else f"{factor:.1f}x off"


def _hit(h: bool | None) -> str:
    return "not measured" if h is None else ("**hit**" if h else "**miss**")


def render_markdown(results: dict[str, Any], image: str | None) -> str:
    """The report as Markdown (``docs/benchmarks.md``)."""
    m = results["machine"]
    cfg = results["config"]
    v = m["versions"]
    lines = [
        "# Benchmarks",
        "",
        "Generated by `treeik bench"
        + (" --quick" if cfg["quick"] else "")
        + f" --seed {cfg['seed']} --out docs/benchmarks.md` — rerun that command to regenerate "
        "this page (and `--json FILE` for the raw figures). All figures below come from **one "
        "run**; times are wall clock, medians and 95th percentiles over interleaved rounds, "
        "ratios taken pair by pair within the run.",
        "",
        f"- Machine: {m['cpu']}, {m['cores_logical']} logical cores "
        f"({m['cores_usable']} usable), load average at start "
        f"{', '.join(str(x) for x in m['load_average_1_5_15'])}; {m['os']}",
        f"- Python {m['python']}; "
        + ", ".join(f"{k} {val}" for k, val in v.items() if val is not None),
        f"- Run: {m['date_utc']}, commit {m['commit'] or 'unknown'}, "
        f"{results['elapsed_s']:.0f} s in total",
    ]
    if results.get("note"):
        lines += ["", results["note"]]
    t = results["targets"]
    lines += [
        "",
        "## Targets",
        "",
        "| target | measured | result | gap |",
        "| --- | --- | --- | --- |",
    ]
    sr = t["step_ratio"]
    diff = sr.get("max_abs_dq_diff")
    lines.append(
        f"| {sr['goal']} | {'—' if sr['value'] is None else format(sr['value'], '.2f') + 'x'} "
        f"({sr.get('backend') or '—'}; max abs Δq difference "
        f"{'—' if diff is None else f'{diff:.1e}'}) "
        f"| {_hit(sr['hit'])} | {_gap(sr['value'], TARGET_STEP_RATIO, lower_is_better=True)} |"
    )
    ss = t["static_success"]
    lines.append(
        f"| {ss['goal']} | {_pct(ss['value'])} ({ss['solver'] or '—'}) | {_hit(ss['hit'])} | "
        + (
            "—"
            if ss["value"] is None or ss["hit"]
            else f"{100 * (TARGET_SUCCESS - ss['value']):.1f} points short"
        )
        + " |"
    )
    sm = t["static_median"]
    lines.append(
        f"| {sm['goal']} | {_ms(sm['value'])} ms ({sm['solver'] or '—'}, slower start kind) "
        f"| {_hit(sm['hit'])} | {_gap(sm['value'], TARGET_MEDIAN_S, lower_is_better=True)} |"
    )
    ps = t["peer_speedup"]
    val = "—" if ps["value"] is None else f"{ps['value']:.1f}x"
    extra = ""
    if "success_equal_or_better" in ps:
        extra = (
            "; in-limit success equal or better"
            if ps["success_equal_or_better"]
            else "; in-limit success lower"
        )
        extra += (
            ", pose-only success equal or better"
            if ps["raw_success_equal_or_better"]
            else ", pose-only success lower (IKinSpace ignores limits)"
        )
    gap = _gap(ps["value"], TARGET_PEER_SPEEDUP, lower_is_better=False)
    lines.append(f"| {ps['goal']} | {val}{extra} | {_hit(ps['hit'])} | {gap} |")
    lines += [
        "",
        "The step ratio is the median over rounds of (treeik step time / stock tick time) on "
        "treeik's default backend, daqp (the other backends are in the step table). The peer "
        "speed-up is the smaller of the medians over all "
        "problems and over problems both solvers solved, and the worse of the two start kinds.",
    ]
    lines += _render_step(results["step"])
    lines += _render_static(results["static"])
    lines += _render_peers(results["peers"])
    lines += _render_scaling(results["scaling"], image)
    lines += _render_profiles(results.get("profiles", {}))
    return "\n".join(lines) + "\n"


def _render_step(step: dict[str, Any]) -> list[str]:
    lines = [
        "",
        "## Step latency (one QP control tick)",
        "",
        f"Seed tree (nv = {step['nv']}), frame tasks on {', '.join(step['frames'])} (full pose), "
        f"a PostureTask, ConfigurationLimit and VelocityLimit; dt = {step['dt_s'] * 1e3:g} ms. "
        f"{step['rounds']} interleaved rounds of {step['calls_per_round']} calls each. A stock "
        "tick is `configuration.update(q)` + `mink.solve_ik(...)` + `configuration.integrate`; "
        "the split times FK update, `mink.build_ik` and `qpsolvers.solve_problem` alone on the "
        "same problem. The backend options treeik sets are passed to both sides"
        + (
            " ("
            + "; ".join(
                f"{b}: " + ", ".join(f"{k}={v}" for k, v in e.get("backend_options", {}).items())
                for b, e in step["backends"].items()
                if e.get("backend_options")
            )
            + ")"
            if any(e.get("backend_options") for e in step["backends"].values())
            else ""
        )
        + ". Times in µs.",
        "",
        "treeik's step does the same work as the stock tick, assembled differently: a target "
        "from `make_target` is checked once and read-only, so each tick only looks up its "
        "frame; the frame tasks' Jacobians and errors are weighted in one batched product; the "
        "box bounds and the posture Hessian are cached; daqp is called directly. As stock "
        "mink's tasks keep their targets between ticks, the *treeik* columns reuse one target "
        "set; *new targets* gives every call a new set (checked copies of the same poses), "
        "as a control loop that makes new targets each tick does.",
        "",
    ]
    if not step["treeik_available"]:
        lines += [f"treeik QP solver not available: {step['treeik_missing_reason']}", ""]
    lines += [
        "| backend | stock median | stock p95 | FK | assembly | QP solve | treeik median | "
        "treeik p95 | treeik / stock | new targets median | new targets / stock | "
        "max abs Δq diff |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for b, e in step["backends"].items():
        if "times" not in e:
            lines.append(f"| {b} | {e.get('stock_error', 'error')} | | | | | | | | | | |")
            continue
        tm = e["times"]
        tr = tm.get("treeik", {})
        tn = tm.get("treeik_new_targets", {})
        ratio = e.get("ratio_treeik_over_stock", {}).get("median")
        ratio_new = e.get("ratio_new_targets_over_stock", {}).get("median")
        d = e.get("max_abs_dq_diff")
        lines.append(
            f"| {b} | {_us(tm['stock']['median'])} | {_us(tm['stock']['p95'])} | "
            f"{_us(tm['fk']['median'])} | {_us(tm['assembly']['median'])} | "
            f"{_us(tm['solve']['median'])} | {_us(tr.get('median'))} | {_us(tr.get('p95'))} | "
            f"{'—' if ratio is None else f'{ratio:.2f}'} | {_us(tn.get('median'))} | "
            f"{'—' if ratio_new is None else f'{ratio_new:.2f}'} | "
            f"{'—' if d is None else f'{d:.1e}'} |"
        )
    errs = [f"{b}: {e['treeik_error']}" for b, e in step["backends"].items() if "treeik_error" in e]
    if errs:
        lines += ["", "treeik step errors: " + "; ".join(errs)]
    return lines


def _render_static(static: dict[str, Any]) -> list[str]:
    lines = [
        "",
        "## Static IK (seed tree, 3 frames)",
        "",
        f"{static['n']} consistent targets (E1, E2, E3 full poses = FK of random in-limit "
        "configurations), solved from the home configuration and from an independent random "
        f"in-limit start. Success: every frame within {static['tol_pos_m']:g} m and "
        f"{static['tol_rot_rad']:g} rad by MuJoCo FK of the returned q (checked by the harness, "
        f"not the solver's flag). `poe-damped` runs at the report's λ = "
        f"{static['poe_damped_lambda']:g}. Problems interleave the solvers (rotating order). "
        "`poe` and `poe-damped` run the Numba-compiled Newton loop (`loop='compiled'`: a few "
        "µs per update); `poe-lm` and `poe-broyden` run the NumPy loop, where an update of "
        "this size costs about 100 µs of NumPy call overhead.",
        "",
    ]
    if static.get("solvers"):
        lines += [
            "Solvers as configured: " + "; ".join(f"`{d}`" for d in static["solvers"].values()),
            "",
        ]
    if static["missing"]:
        lines += [
            "Not measured: " + "; ".join(f"`{k}` ({why})" for k, why in static["missing"].items()),
            "",
        ]
    for starts, rows in static["starts"].items():
        lines += [
            f"**From {starts} starts**",
            "",
            "| solver | success | median [ms] | p95 [ms] | median of successful [ms] | "
            "median iterations | crashes |",
            "| --- | --- | --- | --- | --- | --- | --- |",
        ]
        for name, r in rows.items():
            lines.append(
                f"| `{name}` | {_pct(r['success_rate'])} | {_ms(r['time_s']['median'])} | "
                f"{_ms(r['time_s']['p95'])} | {_ms(r['time_s_successful']['median'])} | "
                f"{r['iterations_median']:.0f} | {r['crashes']} |"
            )
        lines.append("")
    return lines


def _render_peers(peers: dict[str, Any]) -> list[str]:
    lines = ["", "## Peers on identical problems (E3 chain)", ""]
    if "missing" in peers:
        return [*lines, f"Not measured: {peers['missing']}"]
    lines += [
        f"The seed tree's E3 chain ({', '.join(peers['chain_joints'])}; 8 joints, full 6-D pose): "
        f"{peers['n']} targets = FK of random in-limit configurations, the same starts (home, "
        "random in-limit) for both. treeik `poe` solves the E3 target on the seed tree; pip "
        "`modern_robotics.IKinSpace` gets the chain's space screws and home pose taken from "
        "the same MJCF (`PoeTree`), eomg = ev = 1e-6.",
        "",
        "How the tolerances compare: IKinSpace stops when ‖ω_s‖ ≤ eomg and ‖v_s‖ ≤ ev with "
        "V_s = [Ad_Tsb] log(Tsb⁻¹T), the error twist in the space frame. ‖ω_s‖ is exactly the "
        "rotation error angle, but v_s = (position error) + p × ω_s (to first order) is not a "
        "distance. So both solvers' final q are judged by the same check as the static section "
        "(MuJoCo FK: ≤ 1e-6 m, ≤ 1e-6 rad); IKinSpace's own flag is shown beside it. "
        "IKinSpace has no joint limits and stops after its hard-coded 20 iterations; treeik "
        "keeps joints in their limits.",
        "",
        "Success columns: *pose* = the FK check alone; *in limits* = the FK check and every "
        "joint inside its MJCF range (a pose reached outside the limits is no solution for the "
        "robot); *own flag* = the solver's own converged flag. Speed-up = IKinSpace time / "
        "this solver's time on the same problem, median over problems. treeik `ik_space` is "
        "treeik's flat chain function running MR's algorithm (undamped Newton, 20 iterations, "
        "no limits) in treeik's NumPy loop, shown to separate algorithm from implementation; "
        "treeik `poe` runs the compiled loop.",
        "",
        "| starts | solver | pose success | in limits | own flag | median [ms] | p95 [ms] | "
        "median iterations | IKinSpace time / this, median (both solved) |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    labels = {
        "poe": "treeik `poe`",
        "IKinSpace": "`modern_robotics.IKinSpace`",
        "ik_space": "treeik `ik_space` (MR's algorithm)",
    }
    for starts, e in peers["starts"].items():
        for who in peers.get("contestants", ["poe", "IKinSpace"]):
            r = e[who]
            if who == "poe":
                speed = (
                    f"{e['speedup_all']['median']:.1f}x "
                    f"({e['speedup_both_solved']['median']:.1f}x, n = {e['n_both_solved']})"
                )
            elif who == "ik_space" and "speedup_ik_space" in e:
                speed = f"{e['speedup_ik_space']['median']:.1f}x"
            else:
                speed = "1"
            it = r["iterations_median"]
            lines.append(
                f"| {starts} | {labels.get(who, who)} | {_pct(r['success_rate'])} | "
                f"{_pct(r['success_in_limits_rate'])} | {_pct(r['own_flag_success_rate'])} | "
                f"{_ms(r['time_s']['median'])} | {_ms(r['time_s']['p95'])} | "
                f"{'—' if not math.isfinite(it) else f'{it:.0f}'} | {speed} |"
            )
    return lines


def _render_scaling(scaling: dict[str, Any], image: str | None) -> list[str]:
    lines = [
        "",
        "## Scaling (generated trees)",
        "",
        "Trees from `treeik.bench.scaling_tree(joints, frames)`: a trunk, then one branch per "
        "frame, one random-axis hinge per 0.3 m link, a full-pose frame task at each tip. Step: "
        f"same task set as above, backend {scaling['backend']}, medians in µs. Static: "
        "consistent targets (FK of random in-limit configurations) from the home configuration: "
        "median solve time in ms, success at 1e-6 m / 1e-6 rad, and the median time per "
        "update (solve time / iterations), which separates an update's cost from the number "
        "of updates. Failed solves run to their iteration cap, so total times mix both.",
        "",
    ]
    names = scaling["static_solvers"]
    head = "| joints | frames | stock step | treeik step | ratio | " + " | ".join(
        f"`{n}` static [ms] (success; per iteration)" for n in names
    )
    lines += [head + " |", "| " + " | ".join(["---"] * (5 + len(names))) + " |"]
    for r in scaling["rows"]:
        st = r["step_s"]
        ratio = r.get("step_ratio")
        cells = [
            str(r["joints"]),
            str(r["frames"]),
            _us(st["stock"]["median"]),
            _us(st.get("treeik", {}).get("median")),
            "—" if ratio is None else f"{ratio:.2f}",
        ]
        for n in names:
            s = r.get("static", {}).get(n)
            cells.append(
                "—"
                if s is None
                else f"{_ms(s['time_s']['median'])} ({_pct(s['success_rate'])}; "
                f"{_us(s['per_iteration_s'])} µs/it)"
            )
        lines.append("| " + " | ".join(cells) + " |")
    if image:
        lines += ["", f"![cost vs joints and frames]({image})"]
    return lines


def _render_profiles(profiles: dict[str, Any]) -> list[str]:
    if not profiles:
        return []
    lines = [
        "",
        "## Where the time goes (missed targets)",
        "",
        "cProfile of the hot path of each missed target, top entries by own time per call "
        "(profiling inflates Python-call-heavy code, so shares matter more than totals).",
    ]
    for key, p in profiles.items():
        lines += [
            "",
            f"**{key}: {p['what']}** — {_ms(p['per_call_s'])} ms per call under the profiler. "
            "Own time by file: "
            + ", ".join(f"`{f['file']}` {_pct(f['share'])}" for f in p.get("by_file", [])),
            "",
            "Top own time: "
            + "; ".join(
                f"`{r['function']}` {_pct(r['share'])} ({r['calls_per_run']:.0f} calls per run)"
                for r in p["top"][:3]
            )
            + ".",
            "",
            "| function | calls per run | own [µs] | cumulative [µs] | share of own time |",
            "| --- | --- | --- | --- | --- |",
        ]
        for row in p["top"]:
            lines.append(
                f"| `{row['function']}` | {row['calls_per_run']:.1f} | {_us(row['tottime_s'])} | "
                f"{_us(row['cumtime_s'])} | {_pct(row['share'])} |"
            )
    return lines


# ---------------------------------------------------------------------- driver
def run_bench(
    quick: bool = False,
    out: str | os.PathLike[str] | None = None,
    json_path: str | os.PathLike[str] | None = None,
    progress: bool = True,
    seed: int = 0,
    note: str | None = None,
) -> dict[str, Any]:
    """Run every section; write the Markdown report to ``out`` and the raw figures to
    ``json_path`` (either may be ``None``). Returns the results dict."""
    import json

    from treeik.cli._common import to_jsonable

    cfg = BenchConfig.make(quick, seed)
    n_sizes = len(scaling_sizes(cfg))
    total = (
        step_total_units(cfg)
        + 2 * W_STATIC * cfg.n_static
        + 2 * cfg.n_peer
        + n_sizes * w_scaling(cfg)
    )
    bar = Progress(total, enabled=progress)
    t0 = time.perf_counter()
    results: dict[str, Any] = {"machine": machine_info(), "config": asdict(cfg), "note": note}
    with warnings.catch_warnings():
        # qpsolvers warns on every dense→sparse conversion (osqp, clarabel): that conversion is
        # part of what stock mink costs with those backends; thousands of warnings bury the bar.
        warnings.filterwarnings("ignore", message="Converted matrix")
        try:
            results["step"] = bench_step(cfg, bar)
            results["static"] = bench_static(cfg, bar)
            results["peers"] = bench_peers(cfg, bar)
            results["scaling"] = bench_scaling(cfg, bar)
        finally:
            bar.close()
        results["targets"] = judge_targets(results)
        results["profiles"] = profile_misses(results, cfg)
    results["elapsed_s"] = time.perf_counter() - t0
    image = None
    if out is not None:
        out_path = Path(out)
        img_path = out_path.parent / "img" / "bench_scaling.png"
        plot_scaling(results["scaling"], img_path, cfg)
        image = os.path.relpath(img_path, out_path.parent)
        out_path.parent.mkdir(parents=True, exist_ok=True)
        out_path.write_text(render_markdown(results, image), encoding="utf-8")
    if json_path is not None:
        jp = Path(json_path)
        jp.parent.mkdir(parents=True, exist_ok=True)
        jp.write_text(json.dumps(to_jsonable(results), indent=1), encoding="utf-8")
    return results
