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
Restarts redraw only joints some target depends on; on a tree whose frames share a trunk,
a partial restart's redrawn branches with joints to spare are first searched alone at the
held trunk (:func:`~treeik.solvers.search.place_branches`), and every third restart is a
full draw placed trunk outer, branches inner (:func:`~treeik.solvers.search.trunk_outer`);
from the 9th restart on such a draw starts from a sampled trunk that every branch can reach
from instead (:mod:`treeik.solvers.newton_consensus`). The restarts and the held base are
the static search every solver shares (:mod:`treeik.solvers.search`); this module supplies
its descent (``PoeDescent``). Measured on Menagerie's Unitree G1 (29 hinges and a free
base; pelvis, feet and wrist targets at FK of random in-limit angles, 300 problems from
home, ``lm`` with μ0 = 1e-3): 300 of 300 either way, median 2.6 -> 1.1 ms, mean 5.5 ->
1.4 ms; on the bundled humanoid median 0.73 -> 0.56 ms, mean 1.4 -> 0.84 ms.

Every method runs in one loop, :func:`treeik.solvers._newton_kernels.loop`, on the tree FK,
Jacobian and log6 of :mod:`treeik.poe.kernels` (the code :class:`~treeik.poe.tree.PoeTree`
runs): compiled by Numba (:mod:`treeik.solvers.newton_jit`), or the same function as plain
Python (``PoeSolver(..., jit=False)``, ``TREEIK_NO_JIT=1``, and the first quarter second of a
process, see ``jit``). LM's step (JᵀJ + μI)⁻¹Jᵀe comes from a Cholesky factorisation of the
Gram matrix built once per Jacobian on J's non-zero pattern (each frame's rows are zero off its
chain; JᵀJ is eliminated leaves first, which on a tree creates no new non-zeros), or, where
that fails, from the least-squares solution of [J; √μ I] Δθ ≈ [e; 0] by the loop's one
least-squares routine.

The flat functions :func:`ik_space` and :func:`ik_body` (:mod:`treeik.solvers.newton_chain`)
run the same iterations on a Modern Robotics chain, as ``IKinSpace`` / ``IKinBody``. The
settings are one checked :class:`~treeik.solvers.newton_settings.NewtonSettings`; a target
set's arrays, the loop's outcome and the descent the search restarts are
:mod:`treeik.solvers.newton_problem`.
"""

from __future__ import annotations

import dataclasses
import inspect
from collections.abc import Mapping, Sequence
from typing import Any, ClassVar

import mujoco
import numpy as np

from treeik.errors import SolverError, UnsupportedJointError
from treeik.model import RobotModel
from treeik.poe.tree import PoeTree
from treeik.solvers import newton_jit
from treeik.solvers.base import (
    COM_FRAME,
    DEFAULT_TOL_POS,
    DEFAULT_TOL_ROT,
    FrameError,
    IKResult,
    Solver,
    Stopwatch,
    Target,
    check_targets,
    target_items,
)
from treeik.solvers.newton_chain import ChainIKResult, ik_body, ik_space
from treeik.solvers.newton_problem import (
    METHOD_CODE,
    Box,
    LoopSettings,
    Outcome,
    PoeDescent,
    Problem,
    as_attempt,
    base_turned_far,
    held_parts,
    outcome_message,
    place_bases,
    problem_on,
    refuse_equality_constraints,
    tree_branches,
)
from treeik.solvers.newton_settings import (
    CONVERGENCE,
    DEFAULT_ITERATIONS_PER_STEP,
    DEFAULT_MU0,
    DEFAULT_RCOND,
    DEFAULT_STEP_SIZE,
    METHODS,
    POLICY_KEYWORDS,
    NewtonSettings,
    NewtonSettingsError,
    check_max_iter,
    check_tols,
    is_real,
)
from treeik.solvers.policy import PolicyOwner
from treeik.solvers.reach import ReachBound
from treeik.solvers.search import Attempt, Part, TreeSearch, held_then_free

__all__ = [
    "CONVERGENCE",
    "DEFAULT_ITERATIONS_PER_STEP",
    "DEFAULT_MU0",
    "DEFAULT_RCOND",
    "DEFAULT_STEP_SIZE",
    "METHODS",
    "ChainIKResult",
    "NewtonSettings",
    "NewtonSettingsError",
    "PoeSolver",
    "ik_body",
    "ik_space",
]

_LOOP_NAMES = {True: "compiled", False: "python", None: "auto"}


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
            Reaching ``max_iter`` does not restart. A target beyond its chain's reach
            (:mod:`treeik.solvers.reach`) gets the plain restarts only, not the two-level
            ones. :meth:`step` never restarts (a trajectory must stay continuous).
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
        settings: all of the above (but ``model``) as one checked
            :class:`~treeik.solvers.newton_settings.NewtonSettings`; ``method`` and the
            keywords given override its fields. A bad one raises
            :class:`~treeik.solvers.newton_settings.NewtonSettingsError` naming it.
    """

    name: ClassVar[str] = "poe"
    #: The type of this solver's settings (:func:`~treeik.solvers.registry.build_settings`).
    settings_type: ClassVar[type[NewtonSettings]] = NewtonSettings

    def __init__(
        self,
        model: RobotModel,
        method: str | None = None,
        *,
        settings: NewtonSettings | None = None,
        **keywords: Any,
    ):
        super().__init__(model)
        #: The checked settings (``method`` and the keywords applied).
        self.settings = s = NewtonSettings.build(settings, method=method, **keywords)
        if s.jit and not newton_jit.available():
            raise NewtonSettingsError("jit", f"jit=True, but {newton_jit.unavailable_reason()}")
        self.hold_base = s.hold_base
        #: May run the compiled loop (default: whenever Numba is available).
        self.jit = newton_jit.available() if s.jit is None else s.jit
        self._loop_mode = s.jit if self.jit else False  # None: auto (see newton_jit.loop)
        #: Restarts, stall test and seed of :meth:`solve`.
        self.policy = s.policy
        self.step_size, self.max_iter = s.step, s.iterations
        refuse_equality_constraints(model)
        self.method = method = s.method
        self.rcond = float(s.rcond)
        self.mu0 = float(s.mu0)
        self.iterations_per_step = s.iterations_per_step
        self.convergence = s.convergence
        self.name = "poe" if method == "newton" else f"poe-{method}"  # type: ignore[misc]
        self._data = mujoco.MjData(model.mj)
        self._reach = ReachBound(model)  # targets no restart can reach
        self._tree_cache: tuple[bytes, PoeTree, np.ndarray] | None = None
        self._problem_cache: tuple[Any, Problem] | None = None
        self._locked_idx = np.array(
            [
                a
                for j in model.joints
                if j.type == "ball" or (j.type == "free" and s.hold_base)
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
            if base_turned_far(cached[1], theta):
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
            self._box = Box.of(tree)
            theta = tree.theta(q)
        _, tree, wrap = self._tree_cache
        return tree, wrap, theta

    def _problem(self, q: np.ndarray, targets: list[Target]) -> tuple[PoeTree, Problem, np.ndarray]:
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
        problem = problem_on(tree, wrap, targets)
        self._problem_cache = (key, problem)
        return tree, problem, theta

    def _run(
        self,
        q0: np.ndarray,
        targets: list[Target],
        max_iter: int,
        tol_pos: float,
        tol_rot: float,
        record_history: bool,
        restarts: int = 0,
    ) -> tuple[PoeTree, Outcome, str, int]:
        """Descents from q0 (restarts after stalls): the tree, the best outcome, why it
        stopped and how many restarts were made."""
        tree, problem, theta0 = self._problem(q0, targets)
        theta0 = np.clip(theta0, tree.theta_lower, tree.theta_upper)
        settings = LoopSettings(
            step_size=self.step_size,
            max_iter=max_iter,
            tol_pos=tol_pos,
            tol_rot=tol_rot,
            twist=self.convergence == "twist",
            rcond=self.rcond,
            mu0=self.mu0,
            stall_window=self.policy.stall_window if restarts else 0,
            stall_drop=self.policy.stall_drop,
            record_history=record_history,
        )
        # A target beyond its chain's reach: no search converges, so the restarts only refine
        # the best effort, and the plain ones do that at a tenth of the two levels' cost.
        beyond = self._reach.beyond(targets, tol_pos) if restarts else None
        history: list[np.ndarray] | None = [] if record_history else None
        held = place_bases(tree, targets, theta0) if restarts else None
        if held is not None and base_turned_far(tree, held[0]):
            # The placed base is far from the pose the tree was built at: rebuild it there.
            tree, problem, theta0 = self._problem(tree.qpos(held[0]), targets)
            held = place_bases(tree, targets, theta0)
        method = METHOD_CODE[self.method]
        parts = None
        if held is not None:
            # A full-pose target on a floating base fixes the base's pose: hold it there first
            # (treeik.solvers.search.held_then_free), the groups of targets that share no
            # joint but the base's descending one at a time, each on its own frames.
            theta0, idx = held
            lower, upper = problem.lower.copy(), problem.upper.copy()
            lower[idx] = upper[idx] = theta0[idx]
            parts = []
            assert self._tree_cache is not None
            _, _, wrap = self._tree_cache
            for part in held_parts(problem, targets, idx, tree, wrap, self._box):
                part.problem.set_targets([targets[g] for g in part.goals])
                bounds = (lower[part.idx], upper[part.idx])
                descent = PoeDescent(
                    part.problem, part.box, self._loop_mode, method, settings, bounds
                )
                parts.append(Part(part.idx, descent))
        check = settings._replace(max_iter=0, record_history=False)
        # A tree whose frames share a trunk: its two levels, branches alone at a held trunk
        # and the trunk alone (treeik.solvers.search.TreeSearch), for the search's restarts.
        assert self._tree_cache is not None
        wrap = self._tree_cache[2]

        def descent(p: Problem, box: Box, bounds: tuple[np.ndarray, ...]) -> PoeDescent:
            return PoeDescent(p, box, self._loop_mode, method, settings, bounds)

        def levels() -> TreeSearch | None:
            return tree_branches(problem, targets, tree, wrap, self._box, descent)

        def judged(th: np.ndarray) -> Attempt:
            return as_attempt(problem.run(newton_jit.loop(self._loop_mode), method, th, check))

        found = held_then_free(
            PoeDescent(problem, self._box, self._loop_mode, method, settings),
            theta0,
            parts,
            judged,
            restarts,
            self.policy,
            history,
            levels if held is None and beyond is None else None,
        )
        best: Outcome = found.best.detail
        return (
            tree,
            best._replace(iterations=found.iterations, history=found.history),
            self._say(best, max_iter, found.restarts)
            + (f"; {beyond}" if beyond is not None and not best.converged else ""),
            found.restarts,
        )

    def _say(self, best: Outcome, max_iter: int, restarts: int) -> str:
        message = outcome_message(best, self.method, max_iter, self.policy)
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
            check_tols(tol_pos, tol_rot)
            n_iter = check_max_iter(max_iter, self.max_iter)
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
        if not (is_real(dt) and dt > 0):
            raise SolverError(f"dt must be a finite number > 0 [s], got {dt!r}")
        items = [t.extrapolated(dt) for t in self._check_targets(targets)]
        q = self.model.check_q(q)
        tree, out, _, _ = self._run(
            q, items, self.iterations_per_step, DEFAULT_TOL_POS, DEFAULT_TOL_ROT, False
        )
        return tree.qpos(out.theta)


def _keyword_signature() -> inspect.Signature:
    """``PoeSolver(model, method, *, <settings>, settings)`` as the registry and ``help`` read
    it: the settings' fields and the policy keywords, one list (:class:`NewtonSettings`)."""
    kw = inspect.Parameter.KEYWORD_ONLY
    fields = {f.name: f for f in dataclasses.fields(NewtonSettings)}
    order = [
        "step_size", "max_iter", "rcond", "mu0", "iterations_per_step", "convergence",
        *POLICY_KEYWORDS, "policy", "jit", "hold_base",
    ]  # fmt: skip
    assert set(order) == (set(fields) - {"method"}) | set(POLICY_KEYWORDS), "a setting unlisted"
    params = [
        inspect.Parameter("model", inspect.Parameter.POSITIONAL_OR_KEYWORD),
        inspect.Parameter("method", inspect.Parameter.POSITIONAL_OR_KEYWORD, default=None),
    ]
    params += [inspect.Parameter(name, kw, default=None) for name in order]
    params.append(inspect.Parameter("settings", kw, default=None))
    return inspect.Signature(params)


PoeSolver.__signature__ = _keyword_signature()  # type: ignore[attr-defined]
