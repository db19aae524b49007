"""The problem side of the POE Newton solvers: one target set's arrays on a joint tree, the
loop's outcome, and the descent that the shared static search (:mod:`treeik.solvers.search`)
restarts.

:class:`Problem` holds the fixed arguments of :func:`treeik.solvers._newton_kernels.loop` for
one set of frames (target poses updated in place) and runs one descent with a
:class:`LoopSettings`; :class:`PoeDescent` is that descent as the search's
:class:`~treeik.solvers.search.Descent`, restarts drawn in a :class:`Box`. :func:`place_bases`
puts a floating base where a full-pose target on it puts it and :func:`held_parts` splits the
targets into the groups that then share no joint (the held-base phase);
:func:`refuse_equality_constraints` names the MJCF couplings the POE model cannot honour.
:class:`~treeik.solvers.newton.PoeSolver` composes these.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any, NamedTuple

import mujoco
import numpy as np

from treeik.errors import SolverError
from treeik.model import RobotModel
from treeik.poe.kernels import screw_scales
from treeik.poe.tree import PoeTree
from treeik.solvers import _newton_kernels, newton_jit
from treeik.solvers.base import Target
from treeik.solvers.newton_consensus import Clouds, clouds, starts, trunk_end
from treeik.solvers.policy import RestartPolicy
from treeik.solvers.search import Attempt, Branch, TreeSearch, groups, tree_search, trunk_of

#: The loop's method code of each POE method.
METHOD_CODE = {
    "newton": newton_jit.NEWTON,
    "damped": newton_jit.NEWTON,
    "lm": newton_jit.LM,
    "broyden": newton_jit.BROYDEN,
}


class LoopSettings(NamedTuple):
    """The settings of one descent of the loop (those of the solver and of the call)."""

    step_size: float  # λ [-]
    max_iter: int
    tol_pos: float  # [m]
    tol_rot: float  # [rad]
    twist: bool  # Modern Robotics' convergence test on the error twist
    rcond: float  # [-]
    mu0: float  # [-]
    stall_window: int  # 0: no stall test
    stall_drop: float  # [-]
    record_history: bool


# ---------------------------------------------------------------------------------- problem
class Problem:
    """The fixed arrays of one target set on one joint tree (the loop's arguments), plus the
    targets' poses, which :meth:`set_targets` updates in place."""

    def __init__(
        self,
        S: np.ndarray,
        prev: np.ndarray,
        chains: list[tuple[int, ...]],
        M: np.ndarray,
        targets: list[Target],
        lower: np.ndarray,
        upper: np.ndarray,
        wrap_mask: np.ndarray,
        q_ref: np.ndarray,
        body: bool = False,
    ):
        n = S.shape[1]
        self.n = n
        self.S = np.ascontiguousarray(S, dtype=float)
        self.k = screw_scales(self.S)
        self.prev = np.ascontiguousarray(prev, dtype=np.int64)
        self.last = np.array([c[-1] if c else -1 for c in chains], dtype=np.int64)
        self.M = np.ascontiguousarray(M, dtype=float).reshape(-1, 4, 4)
        self.mask = np.zeros((len(chains), n))
        for g, c in enumerate(chains):
            self.mask[g, list(c)] = 1.0
        self.chained = self.mask > 0.0  # goal g depends on joint i
        self.moves = self.chained.any(axis=0)  # the joints some target depends on
        self.parts: dict[bytes, list[HeldPart]] = {}  # held_parts, by the held coordinates
        self.clouds: Clouds | bool | None = None  # newton_consensus.clouds (False: none)
        self.pos_only = np.array([t.position_only for t in targets], dtype=np.bool_)
        # position_cost = 0 on a full-pose target: its position error is neither weighted nor
        # judged (reported as 0), as in the QP solver.
        self.ori_only = np.array(
            [not t.position_only and t.position_cost == 0.0 for t in targets], dtype=np.bool_
        )
        weights: list[float] = []
        for t in targets:
            sp = math.sqrt(t.position_cost)
            so = math.sqrt(t.orientation_cost)
            weights += [sp] * 3 if t.position_only else [so] * 3 + [sp] * 3
        self.wrow = np.array(weights)
        #: Where J can be non-zero, and LM's Gram matrix form (see _newton_kernels.sparsity).
        self.pattern = _newton_kernels.sparsity(self.mask, self.pos_only)
        self.tall = bool(_newton_kernels.gram_is_tall(len(weights), n, self.pattern))
        self.body = body
        self.lower = np.ascontiguousarray(lower, dtype=float)
        self.upper = np.ascontiguousarray(upper, dtype=float)
        self.clamp = bool(np.any(np.isfinite(lower)) or np.any(np.isfinite(upper)))
        self.wrap_idx = np.flatnonzero(wrap_mask).astype(np.int64)
        self.wrap_ref = np.ascontiguousarray(q_ref[self.wrap_idx], dtype=float)
        self._no_history = np.empty((0, n))
        self._rings: dict[int, np.ndarray] = {}  # the loop's stall rings, by window
        self.Rd = np.empty((len(targets), 3, 3))
        self.pd = np.empty((len(targets), 3))
        self.set_targets(targets)

    def set_targets(self, targets: list[Target]) -> None:
        """New target poses for the same frames and settings."""
        for g, t in enumerate(targets):
            self.Rd[g] = t.rotation
            self.pd[g] = t.position

    def run(
        self,
        loop: Callable[..., Any],
        method: int,
        theta0: np.ndarray,
        settings: LoopSettings,
        bounds: tuple[np.ndarray, np.ndarray] | None = None,
    ) -> Outcome:
        """One descent from θ0 (inside the box) in ``loop`` (compiled or plain Python), inside
        ``bounds`` (lower, upper) instead of the joint box if given."""
        s = settings
        hist = np.empty((s.max_iter + 1, self.n)) if s.record_history else self._no_history
        ring = self._rings.get(s.stall_window)
        if ring is None:
            ring = self._rings[s.stall_window] = np.zeros(s.stall_window + 1)
        lower, upper, clamp = (
            (self.lower, self.upper, self.clamp) if bounds is None else (*bounds, True)
        )
        args = (
            method, self.S, self.k, self.prev, self.last, self.M, self.Rd, self.pd, self.mask,
            self.pos_only, self.ori_only, self.wrow, self.body, lower, upper,
            clamp, self.wrap_idx, self.wrap_ref, theta0, float(s.step_size), int(s.max_iter),
            float(s.tol_pos), float(s.tol_rot), bool(s.twist), float(s.rcond), float(s.mu0),
            ring, float(s.stall_drop), hist, *self.pattern, self.tall,
        )  # fmt: skip
        if not newton_jit.is_compiled(loop):
            # A target at 1e308 m overflows the error norm; the loop then stops (NOT_FINITE).
            # As plain Python it computes on NumPy scalars, which would warn on the way.
            with np.errstate(over="ignore", invalid="ignore"):
                theta, it, status, r, errs, nh = loop(*args)
        else:
            theta, it, status, r, errs, nh = loop(*args)
        return Outcome(
            theta, int(it), int(status), r, errs, list(hist[:nh]) if s.record_history else None
        )


class Outcome(NamedTuple):
    theta: np.ndarray
    iterations: int
    status: int  # newton_jit.CONVERGED, ...
    r: np.ndarray  # weighted residual at theta
    errs: np.ndarray  # per goal: position [m], rotation [rad], ‖ω‖, ‖v‖ of the error twist
    history: list[np.ndarray] | None

    @property
    def converged(self) -> bool:
        return self.status == newton_jit.CONVERGED


def outcome_message(out: Outcome, method: str, max_iter: int, policy: RestartPolicy) -> str:
    """Why a descent stopped, in words."""
    status = out.status
    if status == newton_jit.NO_PROGRESS and method == "lm":
        return "no progress: the step is zero (joints at limits or a stationary point)"
    return {
        newton_jit.CONVERGED: "converged",
        newton_jit.ITERATION_LIMIT: f"iteration limit ({max_iter}) reached",
        newton_jit.NO_PROGRESS: "no progress: the step is zero (joints at limits or singular)",
        newton_jit.STALLED: policy.stall_message(),
        newton_jit.NOT_FINITE: newton_jit.NOT_FINITE_MESSAGE,
        newton_jit.SATURATED: "LM damping saturated: no step lowers the error (local minimum)",
    }[status]


def _cost(out: Outcome) -> float:
    """‖r‖² of the final iterate; inf (without an overflow warning) past float range."""
    return sum(x * x for x in out.r.tolist())


class Box(NamedTuple):
    """Where restarts draw θ: the joint box, ±π for unlimited hinges and ±1 m for unlimited
    slides around the current θ; a free joint's coordinates (``free``) are not drawn."""

    lower: np.ndarray
    upper: np.ndarray
    limited_lower: np.ndarray
    limited_upper: np.ndarray
    span: np.ndarray
    free: np.ndarray

    @classmethod
    def of(cls, tree: PoeTree) -> Box:
        firsts = [tree.joint_names.index(f"{j.name}:x") for j in tree.free]
        free = [i for first in firsts for i in range(first, first + 6)]
        return cls(
            tree.theta_lower,
            tree.theta_upper,
            np.isfinite(tree.theta_lower),
            np.isfinite(tree.theta_upper),
            np.where(np.array(tree.joint_types) == "hinge", math.pi, 1.0),
            np.array(free, dtype=np.int64),
        )

    def subset(self, idx: np.ndarray) -> Box:
        """The box of the coordinates ``idx`` (in that order)."""
        return Box(
            self.lower[idx],
            self.upper[idx],
            self.limited_lower[idx],
            self.limited_upper[idx],
            self.span[idx],
            np.flatnonzero(np.isin(idx, self.free)).astype(np.int64),
        )


class HeldPart(NamedTuple):
    """A group of targets that shares no joint with the others but held ones: its goals (indices
    into the solve's targets), the tree's coordinates it depends on, its problem on those
    coordinates alone and their restart box."""

    goals: list[int]
    idx: np.ndarray
    problem: Problem
    box: Box


def _random_theta(rng: np.random.Generator, box: Box, around: np.ndarray) -> np.ndarray:
    """A uniform random θ inside the joint box (±π for unlimited hinges, ±1 m for slides); a
    free joint's coordinates stay at ``around``'s (a base thrown a metre away or upside down
    only lengthens the descent: the other joints' random pose is the restart)."""
    lo = np.where(box.limited_lower, box.lower, around - box.span)
    hi = np.where(box.limited_upper, box.upper, around + box.span)
    theta = lo + (hi - lo) * rng.random(lo.shape[0])
    theta[box.free] = around[box.free]
    return theta


class PoeDescent:
    """One POE descent for the shared search (:mod:`treeik.solvers.search`): the loop of
    ``loop_mode`` on ``problem`` inside ``bounds`` (default the joint box), restarts drawn in
    ``box``. The loop (compiled or plain Python) is chosen at the first descent and kept for
    the search: :func:`newton_jit.loop` may switch to the compiled one between searches."""

    def __init__(
        self,
        problem: Problem,
        box: Box,
        loop_mode: bool | None,
        method: int,
        settings: LoopSettings,
        bounds: tuple[np.ndarray, np.ndarray] | None = None,
    ):
        self.problem, self.box, self.loop_mode, self.method = problem, box, loop_mode, method
        self.settings, self.bounds = settings, bounds
        self.chained, self.moves = problem.chained, problem.moves
        self._loop: Callable[..., Any] | None = None

    def descend(self, x0: np.ndarray) -> Attempt:
        if self._loop is None:
            self._loop = newton_jit.loop(self.loop_mode)
        out = self.problem.run(self._loop, self.method, x0, self.settings, self.bounds)
        return as_attempt(out)

    def draw(self, rng: np.random.Generator, around: np.ndarray) -> np.ndarray:
        theta = _random_theta(rng, self.box, around)
        # Inside the bounds: a held coordinate (a branch's trunk) stays where it is held; the
        # loop only clamps its steps, so a drawn start off the bounds was evaluated there.
        return theta if self.bounds is None else np.clip(theta, *self.bounds)

    def settle(self, stalled: np.ndarray, x: np.ndarray) -> np.ndarray:
        return x


#: Loop statuses after which a restart cannot help.
_ENDED = (newton_jit.CONVERGED, newton_jit.ITERATION_LIMIT, newton_jit.NOT_FINITE)


def as_attempt(out: Outcome) -> Attempt:
    """A loop's outcome as the search's attempt (the outcome itself in ``detail``)."""
    return Attempt(
        out.theta,
        _cost(out),
        out.errs,
        out.iterations,
        out.converged,
        out.status in _ENDED,
        out.history,
        out,
    )


#: A free joint's Euler angle b [rad] past which the POE model is rebuilt at the new pose.
_REBASE_ANGLE = 1.0


def base_turned_far(tree: PoeTree, theta: np.ndarray) -> bool:
    """True if θ turns a free joint of ``tree`` by |b| > _REBASE_ANGLE from its reference."""
    for j in tree.free:
        if abs(theta[tree.joint_names.index(f"{j.name}:ry")]) > _REBASE_ANGLE:
            return True
    return False


def problem_on(
    tree: PoeTree, wrap: np.ndarray, targets: list[Target], idx: np.ndarray | None = None
) -> Problem:
    """The problem of ``targets`` on the tree's coordinates ``idx`` (ascending, every chain
    coordinate of the targets' frames among them; default all), renumbered 0.. in that order."""
    if idx is None:
        idx = np.arange(tree.n)
    pos = {int(i): k for k, i in enumerate(idx)}
    fcs = [tree.frame(t.frame) for t in targets]
    return Problem(
        tree.S[:, idx],
        np.array([pos[int(p)] if p >= 0 else -1 for p in tree.prev[idx]], dtype=np.int64),
        [tuple(pos[i] for i in fc.chain) for fc in fcs],
        np.array([fc.M for fc in fcs]),
        targets,
        tree.theta_lower[idx],
        tree.theta_upper[idx],
        wrap[idx],
        np.where(tree.qpos_adr >= 0, tree.q_ref[tree.qpos_adr], 0.0)[idx],
    )


def place_bases(
    tree: PoeTree, targets: list[Target], theta: np.ndarray
) -> tuple[np.ndarray, np.ndarray] | None:
    """θ with every floating base that carries a full-pose target put where the target puts
    it, and the indices of those bases' coordinates; None when no target fixes a base."""
    if not tree.free:
        return None
    theta = theta.copy()
    idx: list[int] = []
    for t in targets:
        if t.position_only or t.position_cost == 0.0 or t.orientation_cost == 0.0:
            continue
        placed = tree.base_coordinates(t.frame, t.T_world_target)
        if placed is not None and placed[0] not in idx:
            i, coords = placed
            theta[i : i + 6] = coords
            idx += range(i, i + 6)
    return (theta, np.array(idx, dtype=np.int64)) if idx else None


def held_parts(
    problem: Problem,
    targets: list[Target],
    held: np.ndarray,
    tree: PoeTree,
    wrap: np.ndarray,
    box: Box,
) -> list[HeldPart]:
    """The targets in groups that share no joint outside ``held``, each with a problem on
    the coordinates its frames depend on alone; targets whose chain is all held are left
    out (nothing moves them). Kept with ``problem`` (its frames do not change)."""
    key = held.tobytes()
    cached = problem.parts.get(key)
    if cached is not None:
        return cached
    parts = []
    for goals in groups(problem.chained, held):
        mine = [targets[g] for g in goals]
        # A frame depends on its chain only, and a chain holds every ancestor's coordinate:
        # the group's problem needs no other joint (FK and Jacobian over fewer joints).
        idx = np.array(sorted({i for t in mine for i in tree.frame(t.frame).chain}))
        part = problem_on(tree, wrap, mine, idx)
        parts.append(HeldPart(goals, idx, part, box.subset(idx)))
    problem.parts[key] = parts
    return parts


def tree_branches(
    problem: Problem,
    targets: list[Target],
    tree: PoeTree,
    wrap: np.ndarray,
    box: Box,
    descent: Callable[[Problem, Box, tuple[np.ndarray, np.ndarray]], PoeDescent],
) -> TreeSearch | None:
    """The two levels of the shared search (:class:`~treeik.solvers.search.TreeSearch`) on a
    tree with a trunk (:func:`trunk_of`) whose branches have at least as many joints of their
    own as their goals have rows; None otherwise, or when no branch has a joint to spare.
    ``descent(problem, box, bounds)`` makes a branch's descent and the trunk's."""
    trunk = trunk_of(problem.chained)
    if trunk is None:
        return None
    branches = []
    for part in held_parts(problem, targets, trunk, tree, wrap, box):
        at = np.isin(part.idx, trunk)
        part.problem.set_targets([targets[g] for g in part.goals])

        def held(x: np.ndarray, part: HeldPart = part, at: np.ndarray = at) -> PoeDescent:
            lower, upper = part.problem.lower.copy(), part.problem.upper.copy()
            lower[at] = upper[at] = x[at]
            return descent(part.problem, part.box, (lower, upper))

        branches.append((Branch(part.idx, ~at, held), int((~at).sum()) - part.problem.wrow.size))
    branch = ~np.isin(np.arange(problem.n), trunk)

    def trunk_alone(x: np.ndarray) -> PoeDescent:
        lower, upper = problem.lower.copy(), problem.upper.copy()
        lower[branch] = upper[branch] = x[branch]
        return descent(problem, box, (lower, upper))

    end = trunk_end(problem.chained, problem.prev, trunk)

    def consensus() -> list[np.ndarray]:
        if problem.clouds is None:
            zero = np.zeros(problem.n)
            made = None
            if end is not None:
                made = clouds(
                    tree, targets, problem.chained, trunk, end,
                    lambda rng: _random_theta(rng, box, zero),
                )  # fmt: skip
            problem.clouds = made if made is not None else False
        if problem.clouds is False:
            return []
        assert isinstance(problem.clouds, Clouds)
        return starts(problem.clouds, problem.Rd, problem.pd)

    return tree_search(branches, trunk_alone, consensus if end is not None else None)


def refuse_equality_constraints(model: RobotModel) -> None:
    """SolverError naming the MJCF equality constraints that are active at the start."""
    mj = model.mj
    active = [i for i in range(mj.neq) if mj.eq_active0[i]]
    if not active:
        return
    kinds = {
        int(mujoco.mjtEq.mjEQ_CONNECT): ("connect", mujoco.mjtObj.mjOBJ_BODY),
        int(mujoco.mjtEq.mjEQ_WELD): ("weld", mujoco.mjtObj.mjOBJ_BODY),
        int(mujoco.mjtEq.mjEQ_JOINT): ("joint", mujoco.mjtObj.mjOBJ_JOINT),
        int(mujoco.mjtEq.mjEQ_TENDON): ("tendon", mujoco.mjtObj.mjOBJ_TENDON),
    }
    names = []
    for i in active:
        kind, obj = kinds.get(int(mj.eq_type[i]), ("constraint", None))
        label = mujoco.mj_id2name(mj, mujoco.mjtObj.mjOBJ_EQUALITY, i)
        if not label:
            label = f"#{i}"
        if obj is not None:
            ends = [
                mujoco.mj_id2name(mj, obj, int(e)) or f"#{e}"
                for e in (mj.eq_obj1id[i], mj.eq_obj2id[i])
                if e >= 0
            ]
            label = f"{kind} {label} ({', '.join(ends)})"
        names.append(label)
    raise SolverError(
        f"model {model.name!r} has {len(active)} active equality constraint(s) that the POE "
        f"solvers cannot honour: {'; '.join(names)}; use the qp solver"
    )
