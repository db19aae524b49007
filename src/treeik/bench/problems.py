"""The problems every section solves: random configurations and consistent targets, the
generated scaling trees, stock mink's version of a step problem and the treeik solvers under test.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import mujoco
import numpy as np

from treeik.bench.config import REPORT_DAMPING
from treeik.model import RobotModel, rotation_to_wxyz
from treeik.npzio import save_npz
from treeik.solvers.base import Target, validate_target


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


def write_targets_file(
    model: RobotModel, frames: Sequence[str], n: int, rng: np.random.Generator, path: Any
) -> None:
    """A ``treeik solve-batch`` targets file: ``n`` consistent problems (each frame's full
    pose at a random in-limit configuration) with random start configurations ``q0``."""
    goals = [random_q(model, rng) for _ in range(n)]
    starts = np.array([random_q(model, rng) for _ in range(n)])
    rows: dict[str, list[np.ndarray]] = {f: [] for f in frames}
    for q in goals:
        T = model.fk(q, list(frames))
        for f in frames:
            rows[f].append(np.r_[T[f][:3, 3], rotation_to_wxyz(T[f][:3, :3])])
    save_npz(path, {"q0": starts, **{f: np.array(v) for f, v in rows.items()}})  # whole or absent


def velocity_limits(model: RobotModel) -> dict[str, float]:
    """Per-joint speed limits of the step problems: π rad/s for hinges, 1 m/s for slides."""
    return {
        j.name: (math.pi if j.type == "hinge" else 1.0)
        for j in model.joints
        if j.type in ("hinge", "slide")
    }


def scaling_tree_split(n_joints: int, n_frames: int) -> tuple[int, list[int]]:
    """Joints of a generated tree's trunk and of each of its branches: the trunk takes
    ``n_joints // (n_frames + 1)``, the branches share the rest evenly (the first ones one more).
    """
    n_trunk = n_joints // (n_frames + 1)
    rest = n_joints - n_trunk
    return n_trunk, [rest // n_frames + (1 if b < rest % n_frames else 0) for b in range(n_frames)]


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
    n_trunk, per_branch = scaling_tree_split(n_joints, n_frames)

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


# ---------------------------------------------------------------------- treeik solvers under test
def solver_available(name: str) -> str | None:
    """``None`` if the solver's module imports, else the reason it does not."""
    from treeik.solvers.registry import solver_class

    try:
        solver_class(name)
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


# ---------------------------------------------------------------------- step and static problems
def step_problem(model: RobotModel, rng: np.random.Generator, frames: Sequence[str]):
    """A start configuration and moving-target set for a step benchmark.

    The start is random in-limit (10 % of each range inside); targets are the frames' poses at
    a configuration 0.3 rad/m away, so every tick has real work and some limits are active.
    """
    q = random_q(model, rng, margin=0.1)
    lo, hi = model.lower_upper()
    q_goal = np.clip(q + rng.normal(0.0, 0.3, q.shape), lo, hi)
    return q, targets_at(model, q_goal, frames)


def static_problems(
    model: RobotModel, n: int, rng: np.random.Generator, frames: Sequence[str]
) -> list[tuple[list[Target], np.ndarray]]:
    """``n`` (targets, random start) pairs: targets are FK of a random in-limit configuration,
    the start another independent random in-limit configuration."""
    out = []
    for _ in range(n):
        out.append((targets_at(model, random_q(model, rng), frames), random_q(model, rng)))
    return out
