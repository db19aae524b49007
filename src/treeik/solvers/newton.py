"""The POE Newton–Raphson baseline: the seed report's algorithm, corrected, for several frames.

One Newton update on the space Jacobian of each frame's chain (radians and metres throughout):

    θ ← θ + λ · J_s(θ)⁺ · V_s,    V_s = [Ad_{T_sb}] log6(T_sb⁻¹ T_sd) = log6(T_sd T_sb⁻¹)

Several frames are solved **at once** by stacking their rows: a full-pose target contributes its
space Jacobian (columns off its chain zero) and the space twist V_s = [ω_s; v_s], the ω rows
weighted by √orientation_cost and the v rows by √position_cost; a position-only target
contributes the linear Jacobian of the frame *point* p_b (v + ω × p_b per column) and the error
p_target − p_b, weighted by √position_cost. The stacked system is solved in the least-squares,
minimum-norm sense (``lstsq`` with the ``rcond`` cut-off, so a singular Jacobian gives a finite
step, never NaN).

Methods (``method=``):

* ``newton`` — λ = 1, Modern Robotics' ``IKinSpace`` update;
* ``damped`` — a fixed step factor λ = ``step_size`` (the report used 1, 0.1 and 0.01);
* ``lm`` — Levenberg–Marquardt: Δθ = (JᵀJ + μI)⁻¹ Jᵀe, a trial step is accepted only if the
  weighted cost ½‖e‖² falls; μ adapts by the gain ratio ρ (actual / predicted decrease):
  accepted → μ·max(1/3, 1 − (2ρ − 1)³), rejected → μ·ν with ν doubling (Nielsen's rule);
* ``broyden`` — Broyden's "good" quasi-Newton method: the true Jacobian at the start, rank-one
  secant updates B ← B + (y − Bs)sᵀ/(sᵀs) after each step; whenever a step fails to lower the
  weighted error norm, B is recomputed from the true Jacobian at the current θ.

Joint limits: after every step θ is clamped into the joint range; hinge joints without a range
wrap into (−π, π]. Joints that a step would push further past the limit they sit on are dropped
from that step's least-squares solve (a small active set), so the free joints make up for them.
A free joint (a floating base) moves by six POE coordinates — slides along the world axes
and XYZ Euler angles from its pose at ``q0`` (:class:`~treeik.poe.tree.PoeTree` with
``free_base=True``), as the QP solver moves it; ``hold_base=True`` holds it where ``q0`` puts
it instead. Ball joints are held at the pose they have in ``q0``.

Measured on the seed tree (3 full-pose targets, FK of random in-limit configurations): from
near starts every method converges. From home, without restarts, ``poe`` converges on 149 of
200; the rest stall with a slide (J6) at its limit, a local minimum of the boxed problem. With
the default restart policy (:class:`~treeik.solvers.policy.RestartPolicy`: up to 200 random
restarts, a stall = the cost fell by < 1% over 8 iterations), ``poe``, ``poe-lm`` and
``poe-broyden`` converge on 200 of 200, from home and from random starts (median 9, 11 and 19
iterations from home). Next to a singularity the pseudo-inverse step is huge
(``newton``/``damped`` may end pinned at limits); ``lm`` is the robust choice there.

A floating base with a full-pose target on a frame fixed to it (a pelvis target) is put at the
pose that target gives it (:meth:`~treeik.poe.tree.PoeTree.base_coordinates`, closed form) and
held there for the first descents of a static solve: the groups of targets that share no joint
but the base's (two legs, the arms with the torso) then descend and restart one group at a
time, on their own frames, and a limb in a local minimum can no longer drag the base and every
other frame with it. Only if a group fails is the base freed for a last descent from there.
Restarts redraw only joints some target depends on. The restarts and the held base are the
static search every solver shares (:mod:`treeik.solvers.search`); this module supplies its
descent (``_PoeDescent``). Measured on Menagerie's Unitree G1 (29
hinges and a free base; pelvis, feet and wrist targets at FK of random in-limit angles, 300
problems from home, ``lm`` with μ0 = 1e-3): 300 of 300 either way, median 2.6 -> 1.1 ms, mean
5.5 -> 1.4 ms; on the bundled humanoid median 0.73 -> 0.56 ms, mean 1.4 -> 0.84 ms.

Every method runs in one loop, :func:`treeik.solvers._newton_kernels.loop`, on the tree FK,
Jacobian and log6 of :mod:`treeik.poe.kernels` (the code :class:`~treeik.poe.tree.PoeTree`
runs): compiled by Numba (:mod:`treeik.solvers.newton_jit`), or the same function as plain
Python (``PoeSolver(..., jit=False)``, ``TREEIK_NO_JIT=1``, and the first quarter second of a
process, see ``jit``). LM's step (JᵀJ + μI)⁻¹Jᵀe comes from a Cholesky factorisation of the
Gram matrix built once per Jacobian on J's non-zero pattern (each frame's rows are zero off its
chain; JᵀJ is eliminated leaves first, which on a tree creates no new non-zeros), or, where
that fails, from the least-squares solution of [J; √μ I] Δθ ≈ [e; 0] by the loop's one
least-squares routine.

The flat functions :func:`ik_space` and :func:`ik_body` run the same iterations on a Modern
Robotics ``Slist``/``Blist`` chain, with MR's stopping test (‖ω‖ ≤ eomg, ‖v‖ ≤ ev on the error
twist) and no joint limits, so they reproduce ``IKinSpace`` / ``IKinBody``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from typing import Any, ClassVar, NamedTuple

import mujoco
import numpy as np

from treeik.errors import SolverError, UnsupportedJointError
from treeik.model import RobotModel
from treeik.poe.core import adjoint
from treeik.poe.kernels import screw_scales
from treeik.poe.tree import PoeTree
from treeik.solvers import _newton_kernels, newton_jit
from treeik.solvers.base import (
    COM_FRAME,
    DEFAULT_TOL_POS,
    DEFAULT_TOL_ROT,
    MAX_ITERATIONS,
    FrameError,
    IKResult,
    Solver,
    Stopwatch,
    Target,
    check_targets,
    target_items,
)
from treeik.solvers.policy import PolicyOwner, RestartPolicy
from treeik.solvers.search import Attempt, Part, held_then_free
from treeik.tomlio import MAX_COST, check_number

METHODS = ("newton", "damped", "lm", "broyden")
CONVERGENCE = ("pose", "twist")
_METHOD_CODE = {
    "newton": newton_jit.NEWTON,
    "damped": newton_jit.NEWTON,
    "lm": newton_jit.LM,
    "broyden": newton_jit.BROYDEN,
}

_LOOP_NAMES = {True: "compiled", False: "python", None: "auto"}

DEFAULT_STEP_SIZE = 0.01  # λ of ``damped``: the report's final setting [-]
DEFAULT_RCOND = 1e-10  # singular values below rcond·σ_max are dropped [-]
# Initial LM damping, relative to max diag(JᵀJ) [-]. 0.1 rather than 1e-3: poe-lm from home,
# 24-joint 3-frame tree (6 joints per branch for its pose), 1,000 targets: 999 -> 1,000 solved,
# median 61.5 -> 29.5 iterations (1.1 -> 0.5 ms); the cost is 10-35% more iterations where the
# first steps were already good (bundled humanoid 34 -> 45.5, seed tree 11 -> 12, G1 80.5 -> 100).
DEFAULT_MU0 = 0.1
DEFAULT_ITERATIONS_PER_STEP = 10  # the report's ct = 10 Newton updates per trajectory sample
_DEFAULT_MAX_ITER = {"newton": 100, "lm": 200, "broyden": 200}


def _default_max_iter(method: str, step_size: float) -> int:
    if method == "damped":
        # e shrinks by (1 − λ) per update: 1e6 reduction needs ≈ 14/λ; margin for larger starts.
        return max(50, math.ceil(25.0 / step_size))
    return _DEFAULT_MAX_ITER[method]


# ---------------------------------------------------------------------------------- problem
class _Problem:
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
        self.parts: dict[bytes, list[_Part]] = {}  # PoeSolver._parts, by the held coordinates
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
        *,
        step_size: float,
        max_iter: int,
        tol_pos: float,
        tol_rot: float,
        convergence: str,
        rcond: float,
        mu0: float,
        stall_window: int,
        stall_drop: float,
        record_history: bool,
        bounds: tuple[np.ndarray, np.ndarray] | None = None,
    ) -> _Outcome:
        """One descent from θ0 (inside the box) in ``loop`` (compiled or plain Python), inside
        ``bounds`` (lower, upper) instead of the joint box if given."""
        hist = np.empty((max_iter + 1, self.n)) if record_history else self._no_history
        ring = self._rings.get(stall_window)
        if ring is None:
            ring = self._rings[stall_window] = np.zeros(stall_window + 1)
        lower, upper, clamp = (
            (self.lower, self.upper, self.clamp) if bounds is None else (*bounds, True)
        )
        args = (
            method, self.S, self.k, self.prev, self.last, self.M, self.Rd, self.pd, self.mask,
            self.pos_only, self.ori_only, self.wrow, self.body, lower, upper,
            clamp, self.wrap_idx, self.wrap_ref, theta0, float(step_size), int(max_iter),
            float(tol_pos), float(tol_rot), convergence == "twist", float(rcond), float(mu0),
            ring, float(stall_drop), hist, *self.pattern, self.tall,
        )  # fmt: skip
        if not newton_jit.is_compiled(loop):
            # A target at 1e308 m overflows the error norm; the loop then stops (NOT_FINITE).
            # As plain Python it computes on NumPy scalars, which would warn on the way.
            with np.errstate(over="ignore", invalid="ignore"):
                theta, it, status, r, errs, nh = loop(*args)
        else:
            theta, it, status, r, errs, nh = loop(*args)
        return _Outcome(
            theta, int(it), int(status), r, errs, list(hist[:nh]) if record_history else None
        )


class _Outcome(NamedTuple):
    theta: np.ndarray
    iterations: int
    status: int  # newton_jit.CONVERGED, ...
    r: np.ndarray  # weighted residual at theta
    errs: np.ndarray  # per goal: position [m], rotation [rad], ‖ω‖, ‖v‖ of the error twist
    history: list[np.ndarray] | None

    @property
    def converged(self) -> bool:
        return self.status == newton_jit.CONVERGED


def _message(out: _Outcome, method: str, max_iter: int, policy: RestartPolicy) -> str:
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


def _cost(out: _Outcome) -> float:
    """‖r‖² of the final iterate; inf (without an overflow warning) past float range."""
    return sum(x * x for x in out.r.tolist())


class _Box(NamedTuple):
    """Where restarts draw θ: the joint box, ±π for unlimited hinges and ±1 m for unlimited
    slides around the current θ; a free joint's coordinates (``free``) are not drawn."""

    lower: np.ndarray
    upper: np.ndarray
    limited_lower: np.ndarray
    limited_upper: np.ndarray
    span: np.ndarray
    free: np.ndarray

    @classmethod
    def of(cls, tree: PoeTree) -> _Box:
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

    def subset(self, idx: np.ndarray) -> _Box:
        """The box of the coordinates ``idx`` (in that order)."""
        return _Box(
            self.lower[idx],
            self.upper[idx],
            self.limited_lower[idx],
            self.limited_upper[idx],
            self.span[idx],
            np.flatnonzero(np.isin(idx, self.free)).astype(np.int64),
        )


class _Part(NamedTuple):
    """A group of targets that shares no joint with the others but held ones: its goals (indices
    into the solve's targets), the tree's coordinates it depends on, its problem on those
    coordinates alone and their restart box."""

    goals: list[int]
    idx: np.ndarray
    problem: _Problem
    box: _Box


def _random_theta(rng: np.random.Generator, box: _Box, around: np.ndarray) -> np.ndarray:
    """A uniform random θ inside the joint box (±π for unlimited hinges, ±1 m for slides); a
    free joint's coordinates stay at ``around``'s (a base thrown a metre away or upside down
    only lengthens the descent: the other joints' random pose is the restart)."""
    lo = np.where(box.limited_lower, box.lower, around - box.span)
    hi = np.where(box.limited_upper, box.upper, around + box.span)
    theta = lo + (hi - lo) * rng.random(lo.shape[0])
    theta[box.free] = around[box.free]
    return theta


class _PoeDescent:
    """One POE descent for the shared search (:mod:`treeik.solvers.search`): the loop of
    ``loop_mode`` on ``problem`` inside ``bounds`` (default the joint box), restarts drawn in
    ``box``. The loop (compiled or plain Python) is chosen at the first descent and kept for
    the search: :func:`newton_jit.loop` may switch to the compiled one between searches."""

    def __init__(
        self,
        problem: _Problem,
        box: _Box,
        loop_mode: bool | None,
        method: int,
        settings: dict[str, Any],
        bounds: tuple[np.ndarray, np.ndarray] | None = None,
    ):
        self.problem, self.box, self.loop_mode, self.method = problem, box, loop_mode, method
        self.settings, self.bounds = settings, bounds
        self.chained, self.moves = problem.chained, problem.moves
        self._loop: Callable[..., Any] | None = None

    def descend(self, x0: np.ndarray) -> Attempt:
        if self._loop is None:
            self._loop = newton_jit.loop(self.loop_mode)
        out = self.problem.run(self._loop, self.method, x0, bounds=self.bounds, **self.settings)
        return _attempt(out)

    def draw(self, rng: np.random.Generator, around: np.ndarray) -> np.ndarray:
        return _random_theta(rng, self.box, around)

    def settle(self, stalled: np.ndarray, x: np.ndarray) -> np.ndarray:
        return x


#: Loop statuses after which a restart cannot help.
_ENDED = (newton_jit.CONVERGED, newton_jit.ITERATION_LIMIT, newton_jit.NOT_FINITE)


def _attempt(out: _Outcome) -> Attempt:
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


def _base_turned_far(tree: PoeTree, theta: np.ndarray) -> bool:
    """True if θ turns a free joint of ``tree`` by |b| > _REBASE_ANGLE from its reference."""
    for j in tree.free:
        if abs(theta[tree.joint_names.index(f"{j.name}:ry")]) > _REBASE_ANGLE:
            return True
    return False


def _problem_on(
    tree: PoeTree, wrap: np.ndarray, targets: list[Target], idx: np.ndarray | None = None
) -> _Problem:
    """The problem of ``targets`` on the tree's coordinates ``idx`` (ascending, every chain
    coordinate of the targets' frames among them; default all), renumbered 0.. in that order."""
    if idx is None:
        idx = np.arange(tree.n)
    pos = {int(i): k for k, i in enumerate(idx)}
    fcs = [tree.frame(t.frame) for t in targets]
    return _Problem(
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


def _place_bases(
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


def _check_settings(
    method: str,
    step_size: float | None,
    max_iter: int | None,
    rcond: float,
    mu0: float,
    iterations_per_step: int,
    convergence: str,
) -> tuple[float, int]:
    if method not in METHODS:
        raise SolverError(f"unknown POE method {method!r}; valid methods: {', '.join(METHODS)}")
    if convergence not in CONVERGENCE:
        raise SolverError(
            f"convergence must be one of {', '.join(CONVERGENCE)}, got {convergence!r}"
        )
    if step_size is not None and method != "damped":
        raise SolverError(f"step_size applies to method 'damped' only (method {method!r})")
    lam = DEFAULT_STEP_SIZE if step_size is None else step_size
    if method == "damped" and not (_is_real(lam) and 0.0 < lam <= 2.0):
        raise SolverError(f"step_size must be a number in (0, 2], got {step_size!r}")
    lam = float(lam) if method == "damped" else 1.0
    # rcond is relative to the largest singular value: 1 or more discards every direction;
    # mu0 is a damping [cost]² the LM update grows from, bounded as the QP's damping is.
    check_number(rcond, "rcond", SolverError, low=0.0, high=0.5, strict=True)
    check_number(mu0, "mu0", SolverError, low=0.0, high=MAX_COST, strict=True)
    if (
        isinstance(iterations_per_step, bool)
        or not isinstance(iterations_per_step, int)
        or not 1 <= iterations_per_step <= MAX_ITERATIONS
    ):
        raise SolverError(
            f"iterations_per_step must be an int from 1 to {MAX_ITERATIONS:,}, got "
            f"{iterations_per_step!r}"
        )
    return lam, _check_max_iter(max_iter, _default_max_iter(method, lam))


def _is_real(x: Any) -> bool:
    return isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x)


def _check_max_iter(max_iter: int | None, default: int) -> int:
    if max_iter is None:
        return default
    if isinstance(max_iter, bool) or not isinstance(max_iter, int | np.integer) or max_iter < 0:
        raise SolverError(f"max_iter must be an int >= 0, got {max_iter!r}")
    if max_iter > MAX_ITERATIONS:
        raise SolverError(f"max_iter {max_iter:,} is over the limit of {MAX_ITERATIONS:,}")
    return int(max_iter)


def _check_tols(tol_pos: float, tol_rot: float) -> None:
    for name, val in (("tol_pos", tol_pos), ("tol_rot", tol_rot)):
        if not (_is_real(val) and val > 0):
            raise SolverError(f"{name} must be a finite number > 0, got {val!r}")


# ---------------------------------------------------------------------------------- solver
class PoeSolver(PolicyOwner, Solver):
    """Multi-frame POE Newton–Raphson IK on the hinge and slide joints of a MuJoCo model.

    Args:
        model: the robot; a model with active MJCF equality constraints is refused
            (:class:`~treeik.errors.SolverError` naming them): the POE model has no coupled
            or closed chains, and ignoring them would return poses the robot cannot take.
        method: ``newton`` (λ = 1), ``damped`` (λ = ``step_size``), ``lm`` or ``broyden``.
        step_size: λ of ``damped`` [-], in (0, 2]; default 0.01, the report's final setting.
        max_iter: default iteration limit of :meth:`solve`; default 100 (newton), 200 (lm,
            broyden), max(50, ⌈25/λ⌉) (damped: 2,500 at λ = 0.01).
        rcond: relative singular-value cut-off of the least-squares step [-]; default 1e-10.
        mu0: initial Levenberg–Marquardt damping relative to max diag(JᵀJ) [-]; default 0.1.
        iterations_per_step: Newton updates per :meth:`step` call; default 10 (the report's
            ``ct = 10`` per trajectory sample).
        convergence: ``pose`` (default): each frame's position error [m] and rotation angle [rad]
            within tolerance; ``twist``: Modern Robotics' test, ‖ω_s‖ ≤ tol_rot and ‖v_s‖ ≤ tol_pos
            of the space error twist.
        restarts: how many times a static solve that *stalls* (see ``stall_window``) or stops
            without progress restarts: from a stalled θ (the best so far and the last in
            turn) with the joints of the frames it did not reach drawn anew in their limits
            (every 10th restart, or when no such joints are left, every joint; a floating base
            keeps its pose); default
            :data:`~treeik.solvers.policy.DEFAULT_RESTARTS`; 0 gives the textbook method.
            Reaching ``max_iter`` does not restart. :meth:`step` never restarts (a trajectory
            must stay continuous).
        stall_window: a solve has stalled when its weighted cost ‖e‖² fell by less than 1% over
            this many iterations [-]; default
            :data:`~treeik.solvers.policy.DEFAULT_STALL_WINDOW`; 0 turns the test off.
        seed: seed of the restart configurations, reset on every solve (results repeat).
        policy: all three (and the share the cost must fall by) as one
            :class:`~treeik.solvers.policy.RestartPolicy`; the three keywords override it.
        jit: True runs the Numba-compiled loop (:mod:`treeik.solvers.newton_jit`); False runs
            the same loop as plain Python (the same iterates, 100–1000 times slower); None
            (default) runs the compiled loop when Numba is installed, once the process has
            spent a quarter second in the Python loop (:func:`newton_jit.loop`): a one-off
            solve never waits for Numba to load.
        hold_base: hold free joints (a floating base) at their pose in ``q0``; default False:
            the base moves, as in the QP solver. Ball joints are always held.
    """

    name: ClassVar[str] = "poe"

    def __init__(
        self,
        model: RobotModel,
        method: str = "newton",
        *,
        step_size: float | None = None,
        max_iter: int | None = None,
        rcond: float = DEFAULT_RCOND,
        mu0: float = DEFAULT_MU0,
        iterations_per_step: int = DEFAULT_ITERATIONS_PER_STEP,
        convergence: str = "pose",
        restarts: int | None = None,
        stall_window: int | None = None,
        seed: int | None = None,
        policy: RestartPolicy | None = None,
        jit: bool | None = None,
        hold_base: bool = False,
    ):
        super().__init__(model)
        if not isinstance(hold_base, bool):
            raise SolverError(f"hold_base must be True or False, got {hold_base!r}")
        self.hold_base = hold_base
        if jit is not None and not isinstance(jit, bool):
            raise SolverError(f"jit must be True, False or None, got {jit!r}")
        if jit and not newton_jit.available():
            raise SolverError(f"jit=True, but {newton_jit.unavailable_reason()}")
        #: May run the compiled loop (default: whenever Numba is available).
        self.jit = newton_jit.available() if jit is None else jit
        self._loop_mode = jit if self.jit else False  # None: auto (see newton_jit.loop)
        if policy is not None and not isinstance(policy, RestartPolicy):
            raise SolverError(f"policy must be a RestartPolicy, got {policy!r}")
        base = policy or RestartPolicy()
        given = {"restarts": restarts, "stall_window": stall_window, "seed": seed}
        #: Restarts, stall test and seed of :meth:`solve`.
        self.policy = RestartPolicy(
            **{k: getattr(base, k) if v is None else v for k, v in given.items()},
            stall_drop=base.stall_drop,
        )
        self.step_size, self.max_iter = _check_settings(
            method, step_size, max_iter, rcond, mu0, iterations_per_step, convergence
        )
        _refuse_equality_constraints(model)
        self.method = method
        self.rcond = float(rcond)
        self.mu0 = float(mu0)
        self.iterations_per_step = iterations_per_step
        self.convergence = convergence
        self.name = "poe" if method == "newton" else f"poe-{method}"  # type: ignore[misc]
        self._data = mujoco.MjData(model.mj)
        self._tree_cache: tuple[bytes, PoeTree, np.ndarray] | None = None
        self._problem_cache: tuple[Any, _Problem] | None = None
        self._locked_idx = np.array(
            [
                a
                for j in model.joints
                if j.type == "ball" or (j.type == "free" and hold_base)
                for a in range(j.qpos_adr, j.qpos_adr + (7 if j.type == "free" else 4))
            ],
            dtype=int,
        )
        self._tree(model.home_q())

    def __repr__(self) -> str:
        extra = f", step_size={self.step_size}" if self.method == "damped" else ""
        return (
            f"PoeSolver(model={self.model.name!r}, method={self.method!r}{extra}, "
            f"loop={_LOOP_NAMES[self._loop_mode]!r})"
        )

    @property
    def tree(self) -> PoeTree:
        """The POE model in use (built at the free/ball pose of the last ``q0``)."""
        assert self._tree_cache is not None
        return self._tree_cache[1]

    def _check_targets(self, targets: Sequence[Target] | Mapping[str, Target]) -> list[Target]:
        items = target_items(targets)  # None, one bare Target, ...: a TargetError
        if any(isinstance(t, Target) and t.frame == COM_FRAME for t in items):
            raise SolverError(
                f"the POE model has no centre of mass frame ({COM_FRAME!r}); use the qp solver"
            )
        return check_targets(self.model, items)

    def _tree(self, q: np.ndarray) -> tuple[PoeTree, np.ndarray, np.ndarray]:
        # Ball joints (and free ones with hold_base) are locked by the POE model, so hold them
        # where q puts them. A moving free joint's Euler angles are taken from the pose the
        # tree was built at: rebuild there once q turns the base far from it (away from the
        # angles' singularity at 90°), not on every tick of a tracking loop.
        key = q[self._locked_idx].tobytes()
        cached = self._tree_cache
        theta = None
        if cached is not None and cached[0] == key:
            theta = cached[1].theta(q)
            if _base_turned_far(cached[1], theta):
                theta = None
        if theta is None:
            q_ref = self.model.qpos0
            q_ref[self._locked_idx] = q[self._locked_idx]
            for j in self.model.joints:
                if j.type == "free" and not self.hold_base:
                    q_ref[j.qpos_adr : j.qpos_adr + 7] = q[j.qpos_adr : j.qpos_adr + 7]
            if not any(j.type in ("hinge", "slide") for j in self.model.joints):
                raise UnsupportedJointError(
                    f"model {self.model.name!r} has no hinge or slide joints for the POE solver"
                )
            tree = PoeTree(self.model, q_ref, free_base=not self.hold_base)
            wrap = (np.array(tree.joint_types) == "hinge") & ~np.isfinite(tree.theta_lower)
            self._tree_cache = (key, tree, wrap)
            self._box = _Box.of(tree)
            theta = tree.theta(q)
        _, tree, wrap = self._tree_cache
        return tree, wrap, theta

    def _problem(
        self, q: np.ndarray, targets: list[Target]
    ) -> tuple[PoeTree, _Problem, np.ndarray]:
        """The tree, the problem and θ of q."""
        tree, wrap, theta = self._tree(q)
        # Trajectories and benchmarks reuse one frame set: then only the target poses change.
        key = (
            id(tree),
            tuple((t.frame, t.position_only, t.position_cost, t.orientation_cost) for t in targets),
        )
        cached = self._problem_cache
        if cached is not None and cached[0] == key:
            cached[1].set_targets(targets)
            return tree, cached[1], theta
        problem = _problem_on(tree, wrap, targets)
        self._problem_cache = (key, problem)
        return tree, problem, theta

    def _parts(self, problem: _Problem, targets: list[Target], held: np.ndarray) -> list[_Part]:
        """The targets in groups that share no joint outside ``held``, each with a problem on
        the coordinates its frames depend on alone; targets whose chain is all held are left
        out (nothing moves them). Kept with ``problem`` (its frames do not change)."""
        key = held.tobytes()
        cached = problem.parts.get(key)
        if cached is not None:
            return cached
        free = problem.chained.copy()
        free[:, held] = False
        groups: list[list[int]] = []
        joints: list[np.ndarray] = []
        for g in range(len(targets)):
            mine = free[g]
            if not mine.any():
                continue
            touching = [k for k, js in enumerate(joints) if (js & mine).any()]
            merged = [g] + [x for k in touching for x in groups[k]]
            for k in touching:
                mine = mine | joints[k]
            groups = [gr for k, gr in enumerate(groups) if k not in touching] + [sorted(merged)]
            joints = [js for k, js in enumerate(joints) if k not in touching] + [mine]
        assert self._tree_cache is not None
        _, tree, wrap = self._tree_cache
        parts = []
        for goals in groups:
            mine = [targets[g] for g in goals]
            # A frame depends on its chain only, and a chain holds every ancestor's coordinate:
            # the group's problem needs no other joint (FK and Jacobian over fewer joints).
            idx = np.array(sorted({i for t in mine for i in tree.frame(t.frame).chain}))
            part = _problem_on(tree, wrap, mine, idx)
            parts.append(_Part(goals, idx, part, self._box.subset(idx)))
        problem.parts[key] = parts
        return parts

    def _run(
        self,
        q0: np.ndarray,
        targets: list[Target],
        max_iter: int,
        tol_pos: float,
        tol_rot: float,
        record_history: bool,
        restarts: int = 0,
    ) -> tuple[PoeTree, _Outcome, str, int]:
        """Descents from q0 (restarts after stalls): the tree, the best outcome, why it
        stopped and how many restarts were made."""
        tree, problem, theta0 = self._problem(q0, targets)
        theta0 = np.clip(theta0, tree.theta_lower, tree.theta_upper)
        settings: dict[str, Any] = {
            "step_size": self.step_size,
            "max_iter": max_iter,
            "tol_pos": tol_pos,
            "tol_rot": tol_rot,
            "convergence": self.convergence,
            "rcond": self.rcond,
            "mu0": self.mu0,
            "stall_window": self.policy.stall_window if restarts else 0,
            "stall_drop": self.policy.stall_drop,
            "record_history": record_history,
        }
        history: list[np.ndarray] | None = [] if record_history else None
        held = _place_bases(tree, targets, theta0) if restarts else None
        if held is not None and _base_turned_far(tree, held[0]):
            # The placed base is far from the pose the tree was built at: rebuild it there.
            tree, problem, theta0 = self._problem(tree.qpos(held[0]), targets)
            held = _place_bases(tree, targets, theta0)
        method = _METHOD_CODE[self.method]
        parts = None
        if held is not None:
            # A full-pose target on a floating base fixes the base's pose: hold it there first
            # (treeik.solvers.search.held_then_free), the groups of targets that share no
            # joint but the base's descending one at a time, each on its own frames.
            theta0, idx = held
            lower, upper = problem.lower.copy(), problem.upper.copy()
            lower[idx] = upper[idx] = theta0[idx]
            parts = []
            for part in self._parts(problem, targets, idx):
                part.problem.set_targets([targets[g] for g in part.goals])
                bounds = (lower[part.idx], upper[part.idx])
                descent = _PoeDescent(
                    part.problem, part.box, self._loop_mode, method, settings, bounds
                )
                parts.append(Part(part.idx, descent))
        check = {**settings, "max_iter": 0, "record_history": False}
        found = held_then_free(
            _PoeDescent(problem, self._box, self._loop_mode, method, settings),
            theta0,
            parts,
            lambda th: _attempt(problem.run(newton_jit.loop(self._loop_mode), method, th, **check)),
            restarts,
            self.policy,
            history,
        )
        best: _Outcome = found.best.detail
        return (
            tree,
            best._replace(iterations=found.iterations, history=found.history),
            self._say(best, max_iter, found.restarts),
            found.restarts,
        )

    def _say(self, best: _Outcome, max_iter: int, restarts: int) -> str:
        message = _message(best, self.method, max_iter, self.policy)
        return (
            f"{message} ({restarts} restart{'s' if restarts != 1 else ''})" if restarts else message
        )

    def solve(
        self,
        targets: Sequence[Target] | Mapping[str, Target],
        q0: np.ndarray | None = None,
        *,
        tol_pos: float = DEFAULT_TOL_POS,
        tol_rot: float = DEFAULT_TOL_ROT,
        max_iter: int | None = None,
        record_history: bool = False,
        restarts: int | None = None,
    ) -> IKResult:
        """Static IK from ``q0`` (default: the home keyframe), clamped into the joint limits.

        Args:
            targets: frame targets (all solved together).
            q0: start configuration (qpos); free/ball joints are held at its pose.
            tol_pos: position tolerance [m] per frame.
            tol_rot: rotation tolerance [rad] per frame.
            max_iter: iteration limit (updates, including rejected LM trials); default per method.
            record_history: keep every iterate (qpos) in ``IKResult.history``.
            restarts: random restarts allowed if the solve stalls; default the ``restarts``
                setting; 0 for tracking loops that must not jump.

        Returns:
            The result; ``errors`` by POE FK at the returned q (equal to MuJoCo's FK).
        """
        with Stopwatch() as sw:
            items = self._check_targets(targets)
            _check_tols(tol_pos, tol_rot)
            n_iter = _check_max_iter(max_iter, self.max_iter)
            q0 = self.model.home_q() if q0 is None else self.model.check_q(q0, "q0")
            if restarts is None:
                restarts = self.restarts
            elif not (
                isinstance(restarts, int) and not isinstance(restarts, bool) and restarts >= 0
            ):
                raise SolverError(f"restarts must be an integer >= 0, got {restarts!r}")
            tree, out, message, made = self._run(
                q0, items, n_iter, tol_pos, tol_rot, record_history, restarts
            )
            q = tree.qpos(out.theta)
            # POE FK equals MuJoCo's to ~1e-15 (tested), so the last iterate's errors are final.
            errors = {
                t.frame: FrameError(float(e[0]), float(e[1]))
                for t, e in zip(items, out.errs, strict=True)
            }
            converged = out.converged
        history = None
        if out.history is not None:
            history = np.array([tree.qpos(th) for th in out.history])
        return IKResult(
            solver=self.name,
            q=q,
            converged=converged,
            iterations=out.iterations,
            time_s=sw.elapsed,
            errors=errors,
            message=message,
            history=history,
            restarts=made,
        )

    def step(
        self, q: np.ndarray, targets: Sequence[Target] | Mapping[str, Target], dt: float
    ) -> np.ndarray:
        """Up to ``iterations_per_step`` updates toward the targets, warm-started from ``q``.

        The POE baseline works on positions: it iterates toward each target's pose at the end
        of the tick (:meth:`Target.extrapolated` by ``dt`` [s] along its feed-forward velocity;
        a target without one is reached as it is). Stops early once the default tolerances
        (1e-6 m, 1e-6 rad) hold; never restarts.
        """
        if not (_is_real(dt) and dt > 0):
            raise SolverError(f"dt must be a finite number > 0 [s], got {dt!r}")
        items = [t.extrapolated(dt) for t in self._check_targets(targets)]
        q = self.model.check_q(q)
        tree, out, _, _ = self._run(
            q, items, self.iterations_per_step, DEFAULT_TOL_POS, DEFAULT_TOL_ROT, False
        )
        return tree.qpos(out.theta)


def _refuse_equality_constraints(model: RobotModel) -> None:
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


# ---------------------------------------------------------------------------------- flat chains
class ChainIKResult(NamedTuple):
    """Result of :func:`ik_space` / :func:`ik_body`: joint values, success, updates taken."""

    thetalist: np.ndarray
    success: bool
    iterations: int


def _chain_ik(
    Slist: np.ndarray,
    M: np.ndarray,
    T: np.ndarray,
    thetalist0: np.ndarray,
    eomg: float,
    ev: float,
    body: bool,
    method: str,
    max_iter: int,
    step_size: float | None,
    rcond: float,
) -> ChainIKResult:
    lam, n_iter = _check_settings(method, step_size, max_iter, rcond, DEFAULT_MU0, 1, "twist")
    S = np.asarray(Slist, dtype=float).reshape(6, -1)
    n = S.shape[1]
    inf = np.full(n, np.inf)
    problem = _Problem(
        S,
        np.arange(n) - 1,
        [tuple(range(n))],
        np.asarray(M, dtype=float),
        [Target("chain", np.asarray(T, dtype=float))],
        -inf,
        inf,
        np.zeros(n, dtype=bool),
        np.zeros(n),
        body=body,
    )
    theta0 = np.asarray(thetalist0, dtype=float).reshape(n).copy()
    out = problem.run(
        newton_jit.loop(None),
        _METHOD_CODE[method],
        theta0,
        step_size=lam,
        max_iter=n_iter,
        tol_pos=ev,
        tol_rot=eomg,
        convergence="twist",
        rcond=rcond,
        mu0=DEFAULT_MU0,
        stall_window=0,
        stall_drop=0.0,
        record_history=False,
    )
    return ChainIKResult(out.theta, out.converged, out.iterations)


def ik_space(
    Slist: np.ndarray,
    M: np.ndarray,
    T: np.ndarray,
    thetalist0: np.ndarray,
    eomg: float,
    ev: float,
    *,
    method: str = "newton",
    max_iter: int = 20,
    step_size: float | None = None,
    rcond: float = DEFAULT_RCOND,
) -> ChainIKResult:
    """IK of one chain with space-frame screws, Modern Robotics' ``IKinSpace`` generalised.

    Stops when ‖ω_s‖ ≤ eomg [rad] and ‖v_s‖ ≤ ev [m] for V_s = [Ad_{T_sb}] log6(T_sb⁻¹ T);
    no joint limits. With ``method="newton"`` and ``max_iter=20`` it is MR's algorithm.

    Modern Robotics' ``IKinSpace`` example:

    >>> Slist = np.array([[0, 0, 1, 4, 0, 0], [0, 0, 0, 0, 1, 0], [0, 0, -1, -6, 0, -0.1]]).T
    >>> M = np.array([[-1, 0, 0, 0], [0, 1, 0, 6], [0, 0, -1, 2], [0, 0, 0, 1]])
    >>> T = np.array([[0, 1, 0, -5], [1, 0, 0, 4], [0, 0, -1, 1.6858], [0, 0, 0, 1]])
    >>> th, ok, it = ik_space(Slist, M, T, [1.5, 2.5, 3], 0.01, 0.001)
    >>> th.round(8), ok
    (array([1.57073783, 2.99966384, 3.1415342 ]), True)
    """
    return _chain_ik(Slist, M, T, thetalist0, eomg, ev, False, method, max_iter, step_size, rcond)


def ik_body(
    Blist: np.ndarray,
    M: np.ndarray,
    T: np.ndarray,
    thetalist0: np.ndarray,
    eomg: float,
    ev: float,
    *,
    method: str = "newton",
    max_iter: int = 20,
    step_size: float | None = None,
    rcond: float = DEFAULT_RCOND,
) -> ChainIKResult:
    """IK of one chain with body-frame screws, Modern Robotics' ``IKinBody`` generalised.

    The update is θ ← θ + λ J_b⁺ V_b with V_b = log6(T_sb⁻¹ T); stops when ‖ω_b‖ ≤ eomg [rad]
    and ‖v_b‖ ≤ ev [m].

    Modern Robotics' ``IKinBody`` example:

    >>> Blist = np.array([[0, 0, -1, 2, 0, 0], [0, 0, 0, 0, 1, 0], [0, 0, 1, 0, 0, 0.1]]).T
    >>> M = np.array([[-1, 0, 0, 0], [0, 1, 0, 6], [0, 0, -1, 2], [0, 0, 0, 1]])
    >>> T = np.array([[0, 1, 0, -5], [1, 0, 0, 4], [0, 0, -1, 1.6858], [0, 0, 0, 1]])
    >>> th, ok, it = ik_body(Blist, M, T, [1.5, 2.5, 3], 0.01, 0.001)
    >>> th.round(8), ok
    (array([1.57073819, 2.999667  , 3.14153913]), True)
    """
    B = np.asarray(Blist, dtype=float).reshape(6, -1)
    Slist = adjoint(np.asarray(M, dtype=float)) @ B
    return _chain_ik(Slist, M, T, thetalist0, eomg, ev, True, method, max_iter, step_size, rcond)
