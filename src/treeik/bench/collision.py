"""Section *collision*: one QP control tick on the humanoid with self-collision avoidance,
treeik's ``QPSolver.step`` next to stock ``mink.solve_ik`` with the same
``CollisionAvoidanceLimit`` on the same geom pairs, and both without collision (what the
limit adds, and its cost per pair)."""

from __future__ import annotations

import warnings
from typing import Any

import numpy as np

from treeik.bench.config import DT, JUDGED_BACKEND, W_STEP, BenchConfig
from treeik.bench.problems import qp_settings, stock_mink_problem, targets_at
from treeik.bench.timing import interleaved_times, paired_ratio, summary
from treeik.model import RobotModel, load_model
from treeik.progress import tqdm

#: The hand-sweep scenario's collision setting (scenarios/humanoid_hand_sweep.toml).
SETTING = {"pairs": "self", "minimum_distance": 0.02, "detection_distance": 0.08, "gain": 0.5}
FRAMES = ("left_hand", "right_hand", "left_foot", "right_foot", "pelvis")
#: [rad]: how far the targets' configuration is from the start (each hinge, normal spread).
SPREAD = 0.3


def collision_problem(model: RobotModel, rng: np.random.Generator, pairs, minimum: float):
    """A start near home with every pair 10 mm or more beyond ``minimum`` and targets
    ``SPREAD`` rad away (a start at the margin would make every call a guarded tick, which is
    the guard's cost, not the tick's)."""
    import mujoco

    from treeik.solvers.collision import pair_distances

    lo, hi = model.lower_upper()
    data = mujoco.MjData(model.mj)
    hinge = np.arange(model.nq) >= 7  # the humanoid's free joint comes first
    for _ in range(100):
        q = np.clip(model.home_q() + hinge * rng.normal(0.0, 0.15, model.nq), lo, hi)
        data.qpos[:] = q
        mujoco.mj_kinematics(model.mj, data)
        if pair_distances(model, data, pairs).min() > minimum + 0.01:
            break
    q_goal = np.clip(q + hinge * rng.normal(0.0, SPREAD, model.nq), lo, hi)
    return q, targets_at(model, q_goal, FRAMES)


def bench_collision(cfg: BenchConfig, progress: tqdm | None = None) -> dict[str, Any]:
    """Tick cost with self-collision on the humanoid, treeik vs stock mink (daqp)."""
    import mink
    import mujoco

    from treeik.solvers.collision import pair_distances
    from treeik.solvers.registry import make_solver

    model = load_model("humanoid")
    on = make_solver("qp", model, collision=SETTING)
    off = make_solver("qp", model)
    pairs = on.collision_pairs
    assert pairs is not None
    rng = np.random.default_rng([cfg.seed, 14])
    q, targets = collision_problem(model, rng, pairs.pairs, SETTING["minimum_distance"])
    data = mujoco.MjData(model.mj)
    data.qpos[:] = q
    mujoco.mj_kinematics(model.mj, data)
    dist = pair_distances(model, data, pairs.pairs)

    settings = qp_settings(on, model)
    prob = stock_mink_problem(model, q, targets, settings)
    base = [
        *prob.limits,
        mink.FreeJointVelocityLimit(
            model.mj,
            max_linear_velocity=on.free_linear_velocity,
            max_angular_velocity=on.free_angular_velocity,
        ),
    ]
    limit = mink.CollisionAvoidanceLimit(
        model.mj,
        [([a], [b]) for a, b in pairs.pairs],
        gain=SETTING["gain"],
        minimum_distance_from_collisions=SETTING["minimum_distance"],
        collision_detection_distance=SETTING["detection_distance"],
    )
    c = prob.configuration

    def stock(limits: list) -> tuple[np.ndarray, np.ndarray]:
        c.update(q)
        v = mink.solve_ik(
            c, prob.tasks, DT, JUDGED_BACKEND, damping=settings["damping"], limits=limits
        )
        return c.integrate(v, DT), v * DT

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        dq_stock = stock([*base, limit])[1]
        dq_stock_off = stock(base)[1]
    fns = {
        "stock": lambda: stock([*base, limit]),
        "stock_off": lambda: stock(base),
        "treeik": lambda: on.step(q, targets, DT),
        "treeik_off": lambda: off.step(q, targets, DT),
    }
    times = interleaved_times(
        fns, cfg.step_rounds, cfg.step_inner, progress, "collision: humanoid", W_STEP
    )
    n = len(pairs.pairs)
    t = {k: summary(v) for k, v in times.items()}
    return {
        "model": model.name,
        "nv": model.nv,
        "frames": list(FRAMES),
        "setting": dict(SETTING),
        "pairs": n,
        "dropped": len(pairs.dropped),
        "pairs_within_detection": int(np.sum(dist < SETTING["detection_distance"])),
        "closest_m": float(dist.min()),
        "dt_s": DT,
        "rounds": cfg.step_rounds,
        "calls_per_round": cfg.step_inner,
        "backend": JUDGED_BACKEND,
        "times": t,
        "ratio_treeik_over_stock": paired_ratio(times["treeik"], times["stock"]),
        "ratio_off_treeik_over_stock": paired_ratio(times["treeik_off"], times["stock_off"]),
        "per_pair_s": {
            "stock": (t["stock"]["median"] - t["stock_off"]["median"]) / n,
            "treeik": (t["treeik"]["median"] - t["treeik_off"]["median"]) / n,
        },
        "max_abs_dq_diff": float(np.max(np.abs(on.delta_q(q, targets, DT) - dq_stock))),
        "guarded_ticks": on.guarded_ticks,
        "max_abs_dq_diff_off": float(np.max(np.abs(off.delta_q(q, targets, DT) - dq_stock_off))),
    }


def collision_total_units(cfg: BenchConfig) -> int:
    return W_STEP * cfg.step_rounds
