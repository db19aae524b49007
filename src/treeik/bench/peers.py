"""Section *peers*: the seed tree's E3 chain, treeik ``poe`` next to pip
``modern_robotics.IKinSpace`` on the same targets and starts."""

from __future__ import annotations

import math
import time
from typing import Any

import mujoco
import numpy as np
from tqdm import tqdm

from treeik.bench.config import TOL_POS, TOL_ROT, BenchConfig
from treeik.bench.problems import make_bench_solver, solver_available, static_problems
from treeik.bench.timing import advance, paired_ratio, summary
from treeik.model import load_model
from treeik.solvers.base import Target, pose_errors, within_tolerance


def bench_peers(cfg: BenchConfig, progress: tqdm | None = None) -> dict[str, Any]:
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
        advance(progress, "peers: skipped", 2 * cfg.n_peer)
        return out
    why = solver_available("poe")
    if why is not None:
        out["missing"] = f"treeik poe unavailable: {why}"
        advance(progress, "peers: skipped", 2 * cfg.n_peer)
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
            advance(progress, f"peers: {starts}")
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
