"""Section *peers*: the seed tree's E3 chain, treeik ``poe`` next to pip
``modern_robotics.IKinSpace`` on the same targets and starts; and pink (pinocchio building the
same MJCF), the tick peer of the step section's robot rows (:func:`pink_tick`)."""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import mujoco
import numpy as np

from treeik.bench.config import TOL_POS, TOL_ROT, BenchConfig
from treeik.bench.problems import make_bench_solver, solver_available, static_problems
from treeik.bench.timing import advance, paired_ratio, summary
from treeik.model import RobotModel, load_model
from treeik.progress import tqdm
from treeik.solvers.base import PoseTrack, Target, pose_errors, within_tolerance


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


# ---------------------------------------------------------------------- pink, a tick peer
@dataclass
class PinkTick:
    """One pink control tick on the same robot and targets, or why there is none."""

    tick: Callable[[], np.ndarray] | None
    missing: str | None = None
    version: str | None = None


def pink_tick(
    model: RobotModel,
    q: np.ndarray,
    targets: Sequence[Target],
    settings: dict[str, Any],
    dt: float,
    backend: str = "daqp",
) -> PinkTick:
    """pink's tick on the model pinocchio builds from the same MJCF (``buildModelFromMJCF``).

    The same problem in pink's terms: a ``FrameTask`` per target with the same costs, a
    ``PostureTask`` toward the same posture, pink's ``ConfigurationLimit`` (treeik's limit gain)
    and ``VelocityLimit`` (treeik's per-DoF speeds; on a floating base 1 m/s and π rad/s per
    axis, a box where treeik bounds the base-frame speed), the same damping and backend. A tick
    is ``configuration.update(q)`` → ``pink.solve_ik`` → ``integrate``. Its Δq is not treeik's
    (pink's posture task and limits differ in detail): only its time is compared. Refused with a
    reason when pink is not installed, the model has no file, or pinocchio's model does not
    reproduce MuJoCo's frame poses at ``q`` (1e-6 m / 1e-6 rad).
    """
    try:
        import pink
        import pinocchio as pin
    except ImportError as exc:
        return PinkTick(None, f"pink not installed ({exc}); pip install pin-pink")
    if model.path is None:
        return PinkTick(None, "the model has no MJCF file for pinocchio to read")
    try:
        pmodel = pin.buildModelFromMJCF(str(model.path))
    except Exception as exc:  # pinocchio's MJCF reader refuses some files
        return PinkTick(None, f"pinocchio cannot build this MJCF: {type(exc).__name__}: {exc}")
    if (pmodel.nq, pmodel.nv) != (model.nq, model.nv):
        return PinkTick(None, f"pinocchio's model has nq, nv = {pmodel.nq}, {pmodel.nv}")
    free = [j for j in model.joints if j.type == "free"]

    def to_pin(qm: np.ndarray) -> np.ndarray:
        """MuJoCo qpos → pinocchio q: a free joint's quaternion wxyz → xyzw."""
        qp = qm.copy()
        for j in free:
            a = j.qpos_adr
            qp[a + 3 : a + 7] = qm[[a + 4, a + 5, a + 6, a + 3]]
        return qp

    kinds = {"site": pin.FrameType.OP_FRAME, "body": pin.FrameType.BODY}
    names = []
    for t in targets:
        fr = model.frame(t.frame)
        if fr.kind not in kinds or not pmodel.existFrame(fr.name, kinds[fr.kind]):
            return PinkTick(None, f"pinocchio has no {fr.kind} frame {fr.name!r}")
        fid = pmodel.getFrameId(fr.name, kinds[fr.kind])
        # A site and its body often share a name; pink looks frames up by name alone.
        unique = f"{fr.kind}:{fr.name}"
        frame = pmodel.frames[fid]
        frame.name = unique
        pmodel.frames[fid] = frame
        names.append((unique, fid))
    pdata = pmodel.createData()
    q_pin = to_pin(q)
    pin.framesForwardKinematics(pmodel, pdata, q_pin)
    poses = model.fk(q, [t.frame for t in targets])
    for t, (name, fid) in zip(targets, names, strict=True):
        T = poses[t.frame]
        oMf = pdata.oMf[fid]
        off = max(
            float(np.abs(oMf.translation - T[:3, 3]).max()),
            float(np.abs(oMf.rotation - T[:3, :3]).max()),
        )
        if off > 1e-6:
            return PinkTick(None, f"pinocchio's frame {name!r} is {off:.3g} away from MuJoCo's")
    vel = np.full(pmodel.nv, math.pi)
    for j in model.joints:
        if j.type == "slide":
            vel[j.dof_adr] = 1.0
        elif j.type == "free":
            vel[j.dof_adr : j.dof_adr + 3] = 1.0
    pmodel.velocityLimit = vel
    lower, upper = pmodel.lowerPositionLimit.copy(), pmodel.upperPositionLimit.copy()
    for j in free:  # pinocchio bounds a free flyer's position; MuJoCo does not
        lower[j.qpos_adr : j.qpos_adr + 7] = -np.inf
        upper[j.qpos_adr : j.qpos_adr + 7] = np.inf
    pmodel.lowerPositionLimit, pmodel.upperPositionLimit = lower, upper
    configuration = pink.Configuration(pmodel, pdata, q_pin)
    tasks: list[Any] = []
    for t, (name, _) in zip(targets, names, strict=True):
        task = pink.tasks.FrameTask(
            name,
            position_cost=t.position_cost,
            orientation_cost=t.effective_orientation_cost,
            gain=settings["gain"],
            lm_damping=settings["lm_damping"],
        )
        task.set_target(pin.SE3(t.T_world_target[:3, :3].copy(), t.T_world_target[:3, 3].copy()))
        tasks.append(task)
    if settings["posture_cost"] > 0:
        posture = pink.tasks.PostureTask(cost=settings["posture_cost"], gain=settings["gain"])
        posture.set_target(to_pin(np.asarray(settings["q_posture"], dtype=float)))
        tasks.append(posture)
    limits = [
        pink.limits.ConfigurationLimit(pmodel, config_limit_gain=settings["limit_gain"]),
        pink.limits.VelocityLimit(pmodel),
    ]
    damping = settings.get("damping", 1e-12)

    def tick() -> np.ndarray:
        configuration.update(q_pin)
        v = pink.solve_ik(configuration, tasks, dt, solver=backend, damping=damping, limits=limits)
        return configuration.integrate(v, dt)

    try:
        tick()
    except Exception as exc:  # e.g. q outside pinocchio's limits, or no QP solution
        return PinkTick(None, f"pink's tick failed: {type(exc).__name__}: {exc}")
    return PinkTick(tick, version=getattr(pink, "__version__", None))


# ---------------------------------------------------------------------- GMR's loop, stock mink
# GMR's settings (github.com/YanjieZe/GMR, general_motion_retargeting/motion_retarget.py,
# GeneralMotionRetargeting): read from its code, not copied.
GMR_SOLVER = "daqp"
GMR_DAMPING = 0.5  # mink.solve_ik's damping [cost]²
GMR_LM_DAMPING = 1.0  # every FrameTask's lm_damping
GMR_MAX_ITER = 10  # solves after a stage's first, at most
GMR_STOP = 1e-3  # a stage goes on while one solve lowered its error by more than this


class GmrStyleLoop:
    """GMR's per-frame retargeting loop on stock mink, aimed at treeik's frame targets.

    GMR (``GeneralMotionRetargeting.retarget``) solves each frame in two stages, each a run of
    ``mink.solve_ik`` calls on one ``FrameTask`` per mapped body (``lm_damping`` 1, damping
    0.5, daqp, ``dt`` the model's timestep, mink's default limits: its ``ConfigurationLimit``)
    integrated one by one into the configuration: one solve, then more while the last one
    lowered the stage's error (the norm of its tasks' errors) by more than 1e-3, at most 10
    more. Its stage 1 weighs the feet's positions and the orientations, stage 2 every
    position and orientation. Here both stages aim at treeik's targets for the frame
    (:attr:`~treeik.retarget.pipeline.RetargetResult.track`: the same poses and costs, the
    stance factor included): stage 1 with the contact keypoints' position costs and every
    orientation cost, stage 2 with every cost. The stop rule's error leaves out what has no
    cost at that frame (a position-only target has no orientation to err from).
    """

    def __init__(self, model: RobotModel, track: PoseTrack, contact: Sequence[bool]) -> None:
        import mink

        self._mink = mink
        self.track = track
        self.contact = np.asarray(contact, dtype=bool)
        if self.contact.shape != (len(track.frames),):
            raise ValueError(f"contact: one flag per track column, got {self.contact.shape}")
        self.configuration = mink.Configuration(model.mj)
        self.dt = float(model.mj.opt.timestep)
        frames = [model.frame(f) for f in track.frames]
        self.stages = [
            [
                mink.FrameTask(f.name, f.kind, position_cost=0.0, orientation_cost=0.0,
                               lm_damping=GMR_LM_DAMPING)
                for f in frames
            ]
            for _ in range(2)
        ]  # fmt: skip
        self.solves = 0  # mink.solve_ik calls so far

    def aim(self, t: int) -> list[tuple[list[Any], np.ndarray]]:
        """Set both stages' targets and costs to frame ``t``; per stage its tasks with a cost
        and, per task, which of its 6 error components count (position, orientation)."""
        pose = self.track.wxyz_xyz[t]
        pc, oc = self.track.position_cost[t], self.track.orientation_cost[t]
        out = []
        for s, tasks in enumerate(self.stages):
            pcs = pc if s == 1 else np.where(self.contact, pc, 0.0)
            active, masks = [], []
            for j, task in enumerate(tasks):
                if pcs[j] == 0.0 and oc[j] == 0.0:
                    continue
                task.set_target(self._mink.SE3(np.array(pose[j])))
                task.set_position_cost(pcs[j])
                task.set_orientation_cost(oc[j])
                active.append(task)
                masks.append(np.repeat([pcs[j] > 0.0, oc[j] > 0.0], 3))
            out.append((active, np.concatenate(masks) if masks else np.zeros(0, bool)))
        return out

    def _error(self, tasks: list[Any], mask: np.ndarray) -> float:
        e = np.concatenate([task.compute_error(self.configuration) for task in tasks])
        return float(np.linalg.norm(e[mask]))

    def solve_once(self, tasks: list[Any]) -> np.ndarray:
        """One stock ``mink.solve_ik`` of ``tasks``, integrated in place; its velocity."""
        v = self._mink.solve_ik(self.configuration, tasks, self.dt, GMR_SOLVER, GMR_DAMPING)
        self.configuration.integrate_inplace(v, self.dt)
        self.solves += 1
        return v

    def frame(self, t: int) -> np.ndarray:
        """Solve frame ``t`` from the current configuration; its qpos."""
        for tasks, mask in self.aim(t):
            if not tasks:
                continue
            now = self._error(tasks, mask)
            self.solve_once(tasks)
            after = self._error(tasks, mask)
            n = 0
            while now - after > GMR_STOP and n < GMR_MAX_ITER:
                now = after
                self.solve_once(tasks)
                after = self._error(tasks, mask)
                n += 1
        return self.configuration.data.qpos.copy()

    def run(self, q0: np.ndarray, start: int = 1) -> np.ndarray:
        """Frames ``start`` .. T-1 from ``q0`` (``(T - start, nq)`` qpos)."""
        self.configuration.update(np.array(q0, dtype=float))
        return np.array([self.frame(t) for t in range(start, len(self.track))])
