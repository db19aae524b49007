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
Free and ball joints are held at the pose they have in ``q0``.

Measured on the seed tree (3 full-pose targets, FK of random in-limit configurations): from
near starts every method converges. From home, without restarts, ``poe`` converges on 149 of
200; the rest stall with a slide (J6) at its limit, a local minimum of the boxed problem. With
the default 20 random restarts on a stall, ``poe``, ``poe-lm`` and ``poe-broyden`` converge on
200 of 200 (median 9, 11 and 18 iterations). Next to a singularity
the pseudo-inverse step is huge (``newton``/``damped`` may end pinned at limits); ``lm`` is the
robust choice there.

``newton`` and ``damped`` run in a Numba-compiled copy of the loop
(:mod:`treeik.solvers.newton_jit`) when Numba is installed: the same iterates (tested to
1e-9), without NumPy's per-call overhead, which dominates on 6×9 systems. ``PoeSolver(...,
jit=False)`` keeps the NumPy loop below, the readable reference.

The flat functions :func:`ik_space` and :func:`ik_body` run the same iterations on a Modern
Robotics ``Slist``/``Blist`` chain, with MR's stopping test (‖ω‖ ≤ eomg, ‖v‖ ≤ ev on the error
twist) and no joint limits, so they reproduce ``IKinSpace`` / ``IKinBody``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, ClassVar, NamedTuple

import mujoco
import numpy as np

from treeik.errors import SolverError, UnsupportedJointError
from treeik.model import RobotModel
from treeik.poe.core import NEAR_PI, SMALL_ANGLE, adjoint, log6, trans_inv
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
)
from treeik.solvers.newton_jit import ACTIVE_SET_ROUNDS

METHODS = ("newton", "damped", "lm", "broyden")
CONVERGENCE = ("pose", "twist")

DEFAULT_STEP_SIZE = 0.01  # λ of ``damped``: the report's final setting [-]
DEFAULT_RCOND = 1e-10  # singular values below rcond·σ_max are dropped [-]
DEFAULT_MU0 = 1e-3  # initial LM damping, relative to max diag(JᵀJ) [-]
DEFAULT_ITERATIONS_PER_STEP = 10  # the report's ct = 10 Newton updates per trajectory sample
DEFAULT_RESTARTS = 20  # random restarts of a static solve that stalls [-]
DEFAULT_STALL_WINDOW = 20  # iterations over which the cost must fall by 1% [-]
_DEFAULT_MAX_ITER = {"newton": 100, "lm": 200, "broyden": 200}
_MU_MAX_RATIO = 1e12  # LM gives up once μ exceeds this times its scale
# Why a loop stopped, the same words from the NumPy and the compiled loop.
_NO_STEP = "no progress: the step is zero (joints at limits or singular)"


def _limit_message(max_iter: int) -> str:
    return f"iteration limit ({max_iter}) reached"


def _stall_message(stall_window: int) -> str:
    return f"stalled: error fell by < 1% over {stall_window} iterations"


def _default_max_iter(method: str, step_size: float) -> int:
    if method == "damped":
        # e shrinks by (1 − λ) per update: 1e6 reduction needs ≈ 14/λ; margin for larger starts.
        return max(50, math.ceil(25.0 / step_size))
    return _DEFAULT_MAX_ITER[method]


# ---------------------------------------------------------------------------------- kinematics
class _Kernel:
    """Vectorised POE forward kinematics and space-Jacobian columns of a joint tree.

    All joint exponentials are built at once; prefix products along the tree come from pointer
    jumping (⌈log₂ depth⌉ batched 4×4 products instead of one product per joint).
    """

    def __init__(self, S: np.ndarray, prev: np.ndarray):
        S = np.asarray(S, dtype=float).reshape(6, -1)
        n = S.shape[1]
        self.n = n
        self.S = np.ascontiguousarray(S)
        w, v = S[:3].T, S[3:].T
        k = np.linalg.norm(w, axis=1)
        # exp([S]θ) = exp([S/k] kθ): unit-ω screws make Rodrigues' formula exact for any pitch.
        self.k = np.where(k > 0, k, 1.0)
        self.omega_norm = k  # 0 for a pure translation
        wu, vu = w / self.k[:, None], v / self.k[:, None]
        W = np.zeros((n, 3, 3))
        W[:, 0, 1], W[:, 0, 2], W[:, 1, 2] = -wu[:, 2], wu[:, 1], -wu[:, 0]
        W[:, 1, 0], W[:, 2, 0], W[:, 2, 1] = wu[:, 2], -wu[:, 1], wu[:, 0]
        W2 = W @ W
        # E_i = C0 + sin t·C1 + (1 − cos t)·C2 + t·C3 + (t − sin t)·C4 with t = kθ, regrouped
        # as [1, sin t, cos t, t] @ D_i: one batched (1×4)(4×16) product for all joints. Row n
        # is the identity, the parent of root joints.
        C = np.zeros((n + 1, 5, 4, 4))
        C[:, 0] = np.eye(4)
        C[:n, 1, :3, :3] = W
        C[:n, 2, :3, :3] = W2
        C[:n, 2, :3, 3] = np.einsum("nij,nj->ni", W, vu)
        C[:n, 3, :3, 3] = vu
        C[:n, 4, :3, 3] = np.einsum("nij,nj->ni", W2, vu)
        C = C.reshape(n + 1, 5, 16)
        self._D = np.stack([C[:, 0] + C[:, 2], C[:, 1] - C[:, 4], -C[:, 2], C[:, 3] + C[:, 4]], 1)
        self._u = np.zeros((n + 1, 1, 4))
        self._u[:, 0, 0] = 1.0
        self._phase = np.array([0.0, 0.5 * math.pi])  # sin(t + π/2) = cos t
        self.Swv = np.stack([w, v], axis=2)  # (n, 3, 2): [ω v] per joint
        prev = np.asarray(prev, dtype=np.int64).reshape(n)
        self.prev = prev
        anc = np.where(prev < 0, n, prev)
        self._anc0 = np.concatenate([anc, [n]])
        depth = np.zeros(n, dtype=int)
        for i in range(n):  # parents precede children in MuJoCo's joint order
            if prev[i] >= i:
                raise UnsupportedJointError("joint tree is not in parent-first order")
            depth[i] = 1 if prev[i] < 0 else depth[prev[i]] + 1
        self.rounds = max(0, math.ceil(math.log2(int(depth.max())))) if n else 0

    def transforms(self, theta: np.ndarray) -> np.ndarray:
        """Prefix products P_i = ∏_{root → i} e^[S]θ as an (n, 4, 4) array."""
        t = theta * self.k
        u = self._u.copy()
        u[:-1, 0, 1:3] = np.sin(t[:, None] + self._phase)
        u[:-1, 0, 3] = t
        E = (u @ self._D).reshape(-1, 4, 4)
        anc = self._anc0
        for _ in range(self.rounds):
            E = E[anc] @ E
            anc = anc[anc]
        return E[:-1]

    def columns(self, P: np.ndarray) -> np.ndarray:
        """Space-Jacobian columns [Ad_{P_i}] S_i (6×n); P_i may end in e^[S_i]θ_i (fixes S_i)."""
        RS = P[:, :3, :3] @ self.Swv
        w, Rv = RS[:, :, 0], RS[:, :, 1]
        p = P[:, :3, 3]
        out = np.empty((6, self.n))
        out[:3] = w.T
        out[3] = Rv[:, 0] + p[:, 1] * w[:, 2] - p[:, 2] * w[:, 1]
        out[4] = Rv[:, 1] + p[:, 2] * w[:, 0] - p[:, 0] * w[:, 2]
        out[5] = Rv[:, 2] + p[:, 0] * w[:, 1] - p[:, 1] * w[:, 0]
        return out


def _log6_parts(R: np.ndarray, p: np.ndarray) -> tuple[list[float], list[float], float]:
    """ω, v and angle θ of log6([[R, p], [0, 1]]) in plain floats (fast path of core.log6)."""
    (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = R.tolist()
    sx, sy, sz = r21 - r12, r02 - r20, r10 - r01
    sin2 = math.sqrt(sx * sx + sy * sy + sz * sz)  # 2 sin θ
    cos_t = max(-1.0, min(1.0, 0.5 * (r00 + r11 + r22 - 1.0)))
    theta = math.atan2(0.5 * sin2, cos_t)
    if math.pi - theta <= NEAR_PI:
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = R, p
        xi = log6(T).tolist()
        return xi[:3], xi[3:], theta
    if theta < SMALL_ANGLE:
        a = 0.5 + theta * theta / 12.0
        k = 1.0 / 12.0 + theta * theta / 720.0
    else:
        a = theta / sin2
        half = 0.5 * theta
        k = (1.0 - half * math.cos(half) / math.sin(half)) / (theta * theta)
    wx, wy, wz = a * sx, a * sy, a * sz
    px, py, pz = p.tolist()
    # v = (I − ½[ω] + k[ω]²) p with [ω]p = ω × p and [ω]²p = ω(ω·p) − θ²p
    cx, cy, cz = wy * pz - wz * py, wz * px - wx * pz, wx * py - wy * px
    d = wx * px + wy * py + wz * pz
    t2 = theta * theta
    v = [
        px - 0.5 * cx + k * (wx * d - t2 * px),
        py - 0.5 * cy + k * (wy * d - t2 * py),
        pz - 0.5 * cz + k * (wz * d - t2 * pz),
    ]
    return [wx, wy, wz], v, theta


# ---------------------------------------------------------------------------------- problem
@dataclass
class _Goal:
    last: int  # last joint of the chain, -1 for a frame no joint moves
    M_R: np.ndarray
    M_p: np.ndarray
    mask: np.ndarray  # (n,) 1 on the chain, 0 elsewhere
    R_d: np.ndarray
    p_d: np.ndarray
    position_only: bool
    row: int  # first row in the stacked system
    # position_cost = 0 on a full-pose target: its position error is neither weighted nor
    # judged (reported as 0), as in the QP solver.
    orientation_only: bool = False

    def set_target(self, R_d: np.ndarray, p_d: np.ndarray) -> None:
        self.R_d = np.array(R_d, dtype=float)
        self.p_d = np.array(p_d, dtype=float)
        self.p_d_list = self.p_d.tolist()

    def __post_init__(self) -> None:
        self.M = np.eye(4)
        self.M[:3, :3], self.M[:3, 3] = self.M_R, self.M_p
        self.set_target(self.R_d, self.p_d)
        self.full_chain = bool(np.all(self.mask == 1.0))


@dataclass
class _Eval:
    r: np.ndarray  # weighted stacked residual
    J: np.ndarray | None  # weighted stacked Jacobian, r(θ + s) ≈ r − J s; lazy
    pos: list[float]  # per-goal position error [m]
    rot: list[float]  # per-goal rotation error [rad]
    tw_w: list[float]  # per-goal ‖ω‖ of the error twist [rad]
    tw_v: list[float]  # per-goal ‖v‖ of the error twist (‖e‖ for position-only) [m]
    P: np.ndarray | None  # joint prefix transforms at θ (None from the compiled loop)
    poses: list[np.ndarray]  # T_world_frame per goal at θ


class _Problem:
    """Stacked residuals and Jacobians of a target set on one kernel, plus the joint box."""

    def __init__(
        self,
        kernel: _Kernel,
        goals: list[_Goal],
        row_weights: np.ndarray,
        lower: np.ndarray,
        upper: np.ndarray,
        wrap_mask: np.ndarray,
        q_ref: np.ndarray,
        body: bool = False,
    ):
        self.kernel = kernel
        self.goals = goals
        self.wrow = row_weights
        self.m = row_weights.shape[0]
        self.weighted = bool(np.any(row_weights != 1.0))
        self.lower, self.upper = lower, upper
        self.clamp = bool(np.any(np.isfinite(lower)) or np.any(np.isfinite(upper)))
        self.wrap_idx = np.flatnonzero(wrap_mask)
        self.wrap_ref = q_ref[self.wrap_idx] if self.wrap_idx.size else q_ref[:0]
        self.body = body
        self._packed: tuple[np.ndarray | bool, ...] | None = None

    def evaluate(self, theta: np.ndarray) -> _Eval:
        """Residuals and per-goal errors at θ; the Jacobian waits for :meth:`jacobian`."""
        P = self.kernel.transforms(theta)
        r: list[float] = []
        poses, pos, rot, tw_w, tw_v = [], [], [], [], []
        for g in self.goals:
            Tb = P[g.last] @ g.M if g.last >= 0 else g.M
            poses.append(Tb)
            pb = Tb[:3, 3]
            if g.position_only:
                e = (g.p_d - pb).tolist()
                pe = math.sqrt(e[0] * e[0] + e[1] * e[1] + e[2] * e[2])
                r += e
                pos.append(pe)
                rot.append(0.0)
                tw_w.append(0.0)
                tw_v.append(pe)
                continue
            Rerr = g.R_d @ Tb[:3, :3].T
            w, v, th = _log6_parts(Rerr, g.p_d - Rerr @ pb)
            if self.body:
                # the body twist [Ad_{T_sb⁻¹}] V_s (MR's IKinBody)
                wv = (adjoint(trans_inv(Tb)) @ np.array(w + v)).tolist()
                w, v = wv[:3], wv[3:]
            r += w
            r += v
            pos.append(0.0 if g.orientation_only else math.dist(g.p_d_list, pb.tolist()))
            rot.append(th)
            tw_w.append(math.sqrt(w[0] * w[0] + w[1] * w[1] + w[2] * w[2]))
            tw_v.append(
                0.0 if g.orientation_only else math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
            )
        res = np.array(r)
        if self.weighted:
            res *= self.wrow
        return _Eval(res, None, pos, rot, tw_w, tw_v, P, poses)

    def jacobian(self, ev: _Eval) -> np.ndarray:
        """The weighted stacked Jacobian at ``ev`` (computed once, then kept in ``ev.J``)."""
        if ev.J is not None:
            return ev.J
        assert ev.P is not None, "an evaluation of the compiled loop carries no transforms"
        cols = self.kernel.columns(ev.P)
        blocks = []
        for g, Tb in zip(self.goals, ev.poses, strict=True):
            if g.position_only:
                # linear velocity of the frame point: v + ω × p_b, per column
                w = cols[:3]
                px, py, pz = Tb[:3, 3].tolist()
                Jp = np.empty((3, cols.shape[1]))
                Jp[0] = cols[3] + w[1] * pz - w[2] * py
                Jp[1] = cols[4] + w[2] * px - w[0] * pz
                Jp[2] = cols[5] + w[0] * py - w[1] * px
                blocks.append(Jp * g.mask)
                continue
            Jg = cols if g.full_chain else cols * g.mask
            if self.body:
                Jg = adjoint(trans_inv(Tb)) @ Jg
            blocks.append(Jg)
        J = blocks[0] if len(blocks) == 1 else np.concatenate(blocks)
        if self.weighted:
            J = J * self.wrow[:, None]
        ev.J = J
        return J

    def packed(self) -> tuple[np.ndarray | bool, ...]:
        """The fixed arrays of the compiled loop: kernel, goals (less targets), box, wrap."""
        if self._packed is None:
            k, goals = self.kernel, self.goals
            self._packed = (
                k.S,
                k.omega_norm,
                k.prev,
                np.array([g.last for g in goals], dtype=np.int64),
                np.array([g.M for g in goals]),
                # R_d and p_d go here, per call
                np.array([g.mask for g in goals]),
                np.array([g.position_only for g in goals], dtype=np.bool_),
                np.array([g.orientation_only for g in goals], dtype=np.bool_),
                np.ascontiguousarray(self.wrow, dtype=float),
                np.ascontiguousarray(self.lower, dtype=float),
                np.ascontiguousarray(self.upper, dtype=float),
                self.clamp,
                self.wrap_idx.astype(np.int64),
                np.ascontiguousarray(self.wrap_ref, dtype=float),
            )
        return self._packed

    def project(self, theta: np.ndarray, step: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """θ + step clamped into the joint box, unlimited hinges wrapped; also the step taken."""
        cand = theta + step
        if self.clamp:
            np.clip(cand, self.lower, self.upper, out=cand)
        taken = cand - theta
        if self.wrap_idx.size:
            q = cand[self.wrap_idx] + self.wrap_ref
            cand[self.wrap_idx] = math.pi - np.mod(math.pi - q, 2.0 * math.pi) - self.wrap_ref
        return cand, taken


def _converged(ev: _Eval, tol_pos: float, tol_rot: float, convergence: str) -> bool:
    if convergence == "pose":
        return all(p <= tol_pos for p in ev.pos) and all(a <= tol_rot for a in ev.rot)
    return all(v <= tol_pos for v in ev.tw_v) and all(w <= tol_rot for w in ev.tw_w)


class _Outcome(NamedTuple):
    theta: np.ndarray
    iterations: int
    converged: bool
    message: str
    history: list[np.ndarray] | None
    final: _Eval  # residuals and per-goal errors at theta


try:  # LAPACK directly: np.linalg.lstsq's Python overhead is most of a small solve
    from scipy.linalg.lapack import dgelsy as _dgelsy
    from scipy.linalg.lapack import dgelsy_lwork as _dgelsy_lwork
except ImportError:  # pragma: no cover - scipy comes with qpsolvers
    _dgelsy = None

_LWORK: dict[tuple[int, int], int] = {}


def _lstsq(J: np.ndarray, r: np.ndarray, rcond: float) -> np.ndarray:
    """Minimum-norm least-squares solution of J x ≈ r, numerical rank cut at ``rcond``.

    LAPACK's ``dgelsy`` (complete orthogonal factorisation with column pivoting; the rank is
    where the R factor's condition estimate exceeds 1/rcond) gives the same minimum-norm answer
    as the SVD-based ``lstsq`` at about a third of its cost on these small systems.
    """
    m, n = J.shape
    # A finite sum proves finite entries; only an overflowed sum needs the entry-wise test.
    cheap = math.isfinite(float(r.sum())) and math.isfinite(float(J.sum()))
    if not cheap and not (np.isfinite(r).all() and np.isfinite(J).all()):
        return np.zeros(n)  # no step from overflowed numbers (LAPACK would reject them)
    if _dgelsy is None or m == 0 or n == 0:
        return np.linalg.lstsq(J, r, rcond=rcond)[0]
    lw = _LWORK.get((m, n))
    if lw is None:
        lw = _LWORK[(m, n)] = int(_dgelsy_lwork(m, n, 1, rcond)[0])
    b = np.zeros(max(m, n))
    b[:m] = r
    _, x, _, _, info = _dgelsy(J, b, np.zeros(n, dtype=np.int32), rcond, lw)
    if info != 0:
        return np.linalg.lstsq(J, r, rcond=rcond)[0]
    return x[:n]


def _active_step(
    problem: _Problem,
    theta: np.ndarray,
    J: np.ndarray,
    solve: Callable[[np.ndarray], np.ndarray],
) -> np.ndarray:
    """A step from ``solve(J)``, re-solved without the joints it pushes past a limit they are on.

    Clamping alone lets Newton zig-zag: a joint pinned at its limit keeps taking its share of
    the step, which is then cut off. Dropping such joints (an active set, a few rounds) lets
    the free joints make up for them.
    """
    d = _finite_or_zero(solve(J))
    if not problem.clamp or min((theta - problem.lower).min(), (problem.upper - theta).min()) > 0:
        return d
    blocked = np.zeros(theta.shape[0], dtype=bool)
    for _ in range(ACTIVE_SET_ROUNDS):
        push = ((theta <= problem.lower) & (d < 0)) | ((theta >= problem.upper) & (d > 0))
        if not np.any(push & ~blocked):
            break
        blocked |= push
        Jm = J.copy()
        Jm[:, blocked] = 0.0
        d = _finite_or_zero(solve(Jm))
        d[blocked] = 0.0
    return d


def _finite_or_zero(d: np.ndarray) -> np.ndarray:
    """``d``, or no step if it overflowed (errors near float range): θ must stay finite."""
    if math.isfinite(float(d.sum())):
        return d
    return np.zeros_like(d)


def _iterate(problem: _Problem, theta0: np.ndarray, **settings: Any) -> _Outcome:
    """:func:`_iterate_numpy` with overflow warnings off: a target at 1e308 m overflows the
    error norm; the loop then stops with :data:`~treeik.solvers.newton_jit.NOT_FINITE_MESSAGE`.
    """
    with np.errstate(over="ignore", invalid="ignore"):
        return _iterate_numpy(problem, theta0, **settings)


def _iterate_numpy(
    problem: _Problem,
    theta0: np.ndarray,
    *,
    method: str,
    step_size: float,
    max_iter: int,
    tol_pos: float,
    tol_rot: float,
    convergence: str,
    rcond: float,
    mu0: float,
    record_history: bool,
    stall_window: int = 0,
) -> _Outcome:
    """The iteration loop shared by every method; θ0 must already be inside the box.

    With ``stall_window`` > 0 the loop stops (message starting ``stalled``) once the weighted
    cost ‖e‖² has fallen by less than 1% over that many iterations.
    """
    theta = theta0.copy()
    hist = [theta.copy()] if record_history else None
    ev = problem.evaluate(theta)
    it = 0
    costs = [float(ev.r @ ev.r)]
    message = _limit_message(max_iter)
    if method == "lm":
        J0 = problem.jacobian(ev)
        scale = max(float((J0 * J0).sum(axis=0).max()) if J0.size else 0.0, 1e-12)
        mu, nu = mu0 * scale, 2.0
        eye = np.eye(problem.kernel.n)
    B: np.ndarray | None = None  # Broyden's Jacobian estimate
    fresh = True  # B equals the true Jacobian at θ
    while True:
        if _converged(ev, tol_pos, tol_rot, convergence):
            message = "converged"
            break
        if it >= max_iter:
            break
        if not math.isfinite(costs[-1]) and not np.isfinite(ev.r).all():
            message = newton_jit.NOT_FINITE_MESSAGE
            break
        it += 1
        if method == "lm":
            J = problem.jacobian(ev)

            def lm_step(A: np.ndarray, r: np.ndarray = ev.r, mu: float = mu) -> np.ndarray:
                H = A.T @ A + mu * eye
                try:
                    return np.linalg.solve(H, A.T @ r)
                except np.linalg.LinAlgError:
                    return _lstsq(H, A.T @ r, rcond)

            d = _active_step(problem, theta, J, lm_step)
            cand, s = problem.project(theta, d)
            if not s.any():
                message = "no progress: the step is zero (joints at limits or a stationary point)"
                break
            ev_new = problem.evaluate(cand)
            f_old = float(ev.r @ ev.r)
            lin = ev.r - J @ s
            predicted = f_old - float(lin @ lin)
            actual = f_old - float(ev_new.r @ ev_new.r)
            rho = actual / predicted if predicted > 0 else -1.0
            if rho > 0:
                theta, ev = cand, ev_new
                mu *= max(1.0 / 3.0, 1.0 - (2.0 * rho - 1.0) ** 3)
                nu = 2.0
            else:
                mu *= nu
                nu *= 2.0
                if mu > _MU_MAX_RATIO * scale:
                    message = "LM damping saturated: no step lowers the error (local minimum)"
                    break
        elif method == "broyden":
            if B is None:
                B, fresh = problem.jacobian(ev), True
            d = _active_step(problem, theta, B, lambda A, r=ev.r: _lstsq(A, r, rcond))
            cand, s = problem.project(theta, d)
            if not s.any():
                if fresh:
                    message = _NO_STEP
                    break
                B, fresh = problem.jacobian(ev), True
                continue
            ev_new = problem.evaluate(cand)
            if float(ev_new.r @ ev_new.r) >= float(ev.r @ ev.r):
                # stalled: restart from the true Jacobian at the new point
                B, fresh = problem.jacobian(ev_new), True
            else:
                y = ev.r - ev_new.r  # ≈ B s
                B = B + np.outer(y - B @ s, s) / float(s @ s)
                fresh = False
            theta, ev = cand, ev_new
        else:
            J = problem.jacobian(ev)
            d = _active_step(problem, theta, J, lambda A, r=ev.r: _lstsq(A, r, rcond))
            if step_size != 1.0:
                d *= step_size
            cand, s = problem.project(theta, d)
            if not s.any():
                message = _NO_STEP
                break
            theta = cand
            ev = problem.evaluate(theta)
        if hist is not None:
            hist.append(theta.copy())
        costs.append(float(ev.r @ ev.r))
        if (
            stall_window
            and len(costs) > stall_window
            and costs[-1] > 0.99 * costs[-1 - stall_window]
        ):
            message = _stall_message(stall_window)
            break
    return _Outcome(theta, it, message == "converged", message, hist, ev)


def _iterate_jit(
    problem: _Problem,
    theta0: np.ndarray,
    *,
    step_size: float,
    max_iter: int,
    tol_pos: float,
    tol_rot: float,
    convergence: str,
    rcond: float,
    stall_window: int = 0,
) -> _Outcome:
    """:func:`_iterate` for ``newton`` / ``damped`` in the compiled loop (same iterates)."""
    packed = problem.packed()
    goals = problem.goals
    Rd = np.array([g.R_d for g in goals])
    pd = np.array([g.p_d for g in goals])
    theta, it, status, r, errs = newton_jit.newton_loop(
        *packed[:5], Rd, pd, *packed[5:],
        np.ascontiguousarray(theta0, dtype=float), float(step_size), int(max_iter),
        float(tol_pos), float(tol_rot), convergence == "twist", float(rcond), int(stall_window),
    )  # fmt: skip
    message = {
        newton_jit.CONVERGED: "converged",
        newton_jit.ITERATION_LIMIT: _limit_message(max_iter),
        newton_jit.NO_PROGRESS: _NO_STEP,
        newton_jit.STALLED: _stall_message(stall_window),
        newton_jit.NOT_FINITE: newton_jit.NOT_FINITE_MESSAGE,
    }[status]
    e = errs.T.tolist()
    final = _Eval(r, None, e[0], e[1], e[2], e[3], None, [])
    return _Outcome(theta, int(it), status == newton_jit.CONVERGED, message, None, final)


def _cost(out: _Outcome) -> float:
    """‖r‖² of the final iterate; inf (without an overflow warning) past float range."""
    return sum(x * x for x in out.final.r.tolist())


def _random_theta(rng: np.random.Generator, tree: PoeTree, around: np.ndarray) -> np.ndarray:
    """A uniform random θ inside the joint box (±π for unlimited hinges, ±1 m for slides)."""
    span = np.where(np.array(tree.joint_types) == "hinge", math.pi, 1.0)
    lo = np.where(np.isfinite(tree.theta_lower), tree.theta_lower, around - span)
    hi = np.where(np.isfinite(tree.theta_upper), tree.theta_upper, around + span)
    return rng.uniform(lo, hi)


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
    for name, val in (("rcond", rcond), ("mu0", mu0)):
        if not (_is_real(val) and val > 0):
            raise SolverError(f"{name} must be a finite number > 0, got {val!r}")
    if not (isinstance(iterations_per_step, int) and iterations_per_step >= 1):
        raise SolverError(f"iterations_per_step must be an int >= 1, got {iterations_per_step!r}")
    return lam, _check_max_iter(max_iter, _default_max_iter(method, lam))


def _is_real(x: Any) -> bool:
    return isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x)


def _check_max_iter(max_iter: int | None, default: int) -> int:
    if max_iter is None:
        return default
    if isinstance(max_iter, bool) or not isinstance(max_iter, int | np.integer) or max_iter < 0:
        raise SolverError(f"max_iter must be an int >= 0, got {max_iter!r}")
    return int(max_iter)


def _check_tols(tol_pos: float, tol_rot: float) -> None:
    for name, val in (("tol_pos", tol_pos), ("tol_rot", tol_rot)):
        if not (_is_real(val) and val > 0):
            raise SolverError(f"{name} must be a finite number > 0, got {val!r}")


# ---------------------------------------------------------------------------------- solver
class PoeSolver(Solver):
    """Multi-frame POE Newton–Raphson IK on the hinge and slide joints of a MuJoCo model.

    Args:
        model: the robot.
        method: ``newton`` (λ = 1), ``damped`` (λ = ``step_size``), ``lm`` or ``broyden``.
        step_size: λ of ``damped`` [-], in (0, 2]; default 0.01, the report's final setting.
        max_iter: default iteration limit of :meth:`solve`; default 100 (newton), 200 (lm,
            broyden), max(50, ⌈25/λ⌉) (damped: 2,500 at λ = 0.01).
        rcond: relative singular-value cut-off of the least-squares step [-]; default 1e-10.
        mu0: initial Levenberg–Marquardt damping relative to max diag(JᵀJ) [-]; default 1e-3.
        iterations_per_step: Newton updates per :meth:`step` call; default 10 (the report's
            ``ct = 10`` per trajectory sample).
        convergence: ``pose`` (default): each frame's position error [m] and rotation angle [rad]
            within tolerance; ``twist``: Modern Robotics' test, ‖ω_s‖ ≤ tol_rot and ‖v_s‖ ≤ tol_pos
            of the space error twist.
        restarts: how many times a static solve that *stalls* (see ``stall_window``) or stops
            without progress restarts from a random in-limit configuration; default 20; 0 gives
            the textbook method. Reaching ``max_iter`` does not restart. :meth:`step` never
            restarts (a trajectory must stay continuous).
        stall_window: a solve has stalled when its weighted cost ‖e‖² fell by less than 1% over
            this many iterations [-]; default 20; 0 turns the test off.
        seed: seed of the restart configurations, reset on every solve (results repeat).
        jit: run ``newton`` and ``damped`` in the Numba-compiled loop
            (:mod:`treeik.solvers.newton_jit`, the same iterates); None (default) uses it when
            Numba is installed; False keeps the NumPy loop. ``lm``, ``broyden`` and
            ``record_history`` always use the NumPy loop.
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
        restarts: int = DEFAULT_RESTARTS,
        stall_window: int = DEFAULT_STALL_WINDOW,
        seed: int = 0,
        jit: bool | None = None,
    ):
        super().__init__(model)
        if jit is not None and not isinstance(jit, bool):
            raise SolverError(f"jit must be True, False or None, got {jit!r}")
        if jit and not newton_jit.available():
            raise SolverError(f"jit=True, but {newton_jit.unavailable_reason()}")
        #: Run newton/damped in the compiled loop (default: whenever Numba is available).
        self.jit = newton_jit.available() if jit is None else jit
        for name, val in (("restarts", restarts), ("stall_window", stall_window), ("seed", seed)):
            if not (isinstance(val, int | np.integer) and not isinstance(val, bool) and val >= 0):
                raise SolverError(f"{name} must be an integer >= 0, got {val!r}")
        self.restarts, self.stall_window, self.seed = int(restarts), int(stall_window), int(seed)
        self.step_size, self.max_iter = _check_settings(
            method, step_size, max_iter, rcond, mu0, iterations_per_step, convergence
        )
        self.method = method
        self.rcond = float(rcond)
        self.mu0 = float(mu0)
        self.iterations_per_step = iterations_per_step
        self.convergence = convergence
        self.name = "poe" if method == "newton" else f"poe-{method}"  # type: ignore[misc]
        self._data = mujoco.MjData(model.mj)
        self._tree_cache: tuple[bytes, PoeTree, _Kernel, np.ndarray] | None = None
        self._problem_cache: tuple[Any, _Problem] | None = None
        self._locked_idx = np.array(
            [
                a
                for j in model.joints
                if j.type in ("free", "ball")
                for a in range(j.qpos_adr, j.qpos_adr + (7 if j.type == "free" else 4))
            ],
            dtype=int,
        )
        self._tree(model.home_q())

    def __repr__(self) -> str:
        extra = f", step_size={self.step_size}" if self.method == "damped" else ""
        compiled = self.jit and self.method in ("newton", "damped")
        return (
            f"PoeSolver(model={self.model.name!r}, method={self.method!r}{extra}, "
            f"loop={'compiled' if compiled else 'numpy'!r})"
        )

    @property
    def tree(self) -> PoeTree:
        """The POE model in use (built at the free/ball pose of the last ``q0``)."""
        assert self._tree_cache is not None
        return self._tree_cache[1]

    def _check_targets(self, targets: Sequence[Target] | Mapping[str, Target]) -> list[Target]:
        items = list(targets.values()) if isinstance(targets, Mapping) else list(targets)
        if any(isinstance(t, Target) and t.frame == COM_FRAME for t in items):
            raise SolverError(
                f"the POE baseline holds the floating base and cannot track the centre of mass "
                f"({COM_FRAME!r}); use the qp solver"
            )
        return check_targets(self.model, items)

    def _tree(self, q: np.ndarray) -> tuple[PoeTree, _Kernel, np.ndarray]:
        # Free/ball joints are locked by the POE model, so hold them where q puts them.
        key = q[self._locked_idx].tobytes()
        if self._tree_cache is None or self._tree_cache[0] != key:
            q_ref = self.model.qpos0
            q_ref[self._locked_idx] = q[self._locked_idx]
            tree = PoeTree(self.model, q_ref)
            if tree.n == 0:
                raise UnsupportedJointError(
                    f"model {self.model.name!r} has no hinge or slide joints for the POE solver"
                )
            by_adr = {j.qpos_adr: j for j in self.model.joints}
            wrap = np.array(
                [
                    t == "hinge" and by_adr[int(a)].range is None
                    for t, a in zip(tree.joint_types, tree.qpos_adr, strict=True)
                ],
                dtype=bool,
            )
            self._tree_cache = (key, tree, _Kernel(tree.S, tree.prev), wrap)
        _, tree, kernel, wrap = self._tree_cache
        return tree, kernel, wrap

    def _problem(self, q: np.ndarray, targets: list[Target]) -> tuple[PoeTree, _Problem]:
        tree, kernel, wrap = self._tree(q)
        # Trajectories and benchmarks reuse one frame set: then only the target poses change.
        key = (
            id(tree),
            tuple((t.frame, t.position_only, t.position_cost, t.orientation_cost) for t in targets),
        )
        cached = self._problem_cache
        if cached is not None and cached[0] == key:
            problem = cached[1]
            for g, t in zip(problem.goals, targets, strict=True):
                g.set_target(t.rotation, t.position)
            return tree, problem
        goals, weights = [], []
        row = 0
        for t in targets:
            fc = tree.frame(t.frame)
            mask = np.zeros(tree.n)
            mask[list(fc.chain)] = 1.0
            goals.append(
                _Goal(
                    last=fc.chain[-1] if fc.chain else -1,
                    M_R=fc.M[:3, :3].copy(),
                    M_p=fc.M[:3, 3].copy(),
                    mask=mask,
                    R_d=t.rotation.copy(),
                    p_d=t.position.copy(),
                    position_only=t.position_only,
                    row=row,
                    orientation_only=not t.position_only and t.position_cost == 0.0,
                )
            )
            sp = math.sqrt(t.position_cost)
            if t.position_only:
                weights += [sp] * 3
                row += 3
            else:
                so = math.sqrt(t.orientation_cost)
                weights += [so] * 3 + [sp] * 3
                row += 6
        problem = _Problem(
            kernel,
            goals,
            np.array(weights),
            tree.theta_lower,
            tree.theta_upper,
            wrap,
            tree.q_ref[tree.qpos_adr],
        )
        self._problem_cache = (key, problem)
        return tree, problem

    def _run(
        self,
        q0: np.ndarray,
        targets: list[Target],
        max_iter: int,
        tol_pos: float,
        tol_rot: float,
        record_history: bool,
        restarts: int = 0,
    ) -> tuple[PoeTree, _Outcome]:
        tree, problem = self._problem(q0, targets)
        theta0 = np.clip(tree.theta(q0), tree.theta_lower, tree.theta_upper)
        rng: np.random.Generator | None = None
        best: _Outcome | None = None
        total, history = 0, [] if record_history else None
        attempt = 0
        settings: dict[str, Any] = {
            "step_size": self.step_size,
            "max_iter": max_iter,
            "tol_pos": tol_pos,
            "tol_rot": tol_rot,
            "convergence": self.convergence,
            "rcond": self.rcond,
            "stall_window": self.stall_window if restarts else 0,
        }
        if self.jit and not record_history and self.method in ("newton", "damped"):
            iterate: Callable[..., _Outcome] = _iterate_jit
        else:
            iterate = _iterate
            settings.update(method=self.method, mu0=self.mu0, record_history=record_history)
        for attempt in range(restarts + 1):  # noqa: B007 - reported in the message
            out = iterate(problem, theta0, **settings)
            total += out.iterations
            if history is not None and out.history is not None:
                history += out.history
            if best is None or _cost(out) < _cost(best):
                best = out
            if out.converged or out.message.startswith(
                ("iteration limit", newton_jit.NOT_FINITE_MESSAGE)
            ):
                break
            # A stall is a local minimum of the boxed problem (often a slide pinned at a limit):
            # Newton from elsewhere usually finds the global one.
            rng = rng or np.random.default_rng(self.seed)
            theta0 = _random_theta(rng, tree, theta0)
        assert best is not None
        message = best.message if attempt == 0 else f"{best.message} ({attempt} restarts)"
        return tree, best._replace(iterations=total, message=message, history=history)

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
            tree, out = self._run(q0, items, n_iter, tol_pos, tol_rot, record_history, restarts)
            q = tree.qpos(out.theta)
            # POE FK equals MuJoCo's to ~1e-15 (tested), so the last iterate's errors are final.
            errors = {
                t.frame: FrameError(p, a)
                for t, p, a in zip(items, out.final.pos, out.final.rot, strict=True)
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
            message=out.message,
            history=history,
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
        tree, out = self._run(
            q, items, self.iterations_per_step, DEFAULT_TOL_POS, DEFAULT_TOL_ROT, False
        )
        return tree.qpos(out.theta)


# ---------------------------------------------------------------------------------- flat chains
class ChainIKResult(NamedTuple):
    """Result of :func:`ik_space` / :func:`ik_body`: joint values, success, updates taken."""

    thetalist: np.ndarray
    success: bool
    iterations: int


_CHAIN_KERNELS: dict[bytes, _Kernel] = {}  # a few recent Slists: the setup costs ~3 iterations


def _chain_problem(Slist: np.ndarray, M: np.ndarray, T: np.ndarray, body: bool) -> _Problem:
    S = np.asarray(Slist, dtype=float).reshape(6, -1)
    n = S.shape[1]
    M = np.asarray(M, dtype=float)
    T = np.asarray(T, dtype=float)
    goal = _Goal(
        last=n - 1 if n else -1,
        M_R=M[:3, :3].copy(),
        M_p=M[:3, 3].copy(),
        mask=np.ones(n),
        R_d=T[:3, :3].copy(),
        p_d=T[:3, 3].copy(),
        position_only=False,
        row=0,
    )
    inf = np.full(n, np.inf)
    key = S.tobytes()
    kernel = _CHAIN_KERNELS.get(key)
    if kernel is None:
        if len(_CHAIN_KERNELS) >= 16:
            _CHAIN_KERNELS.clear()
        kernel = _CHAIN_KERNELS[key] = _Kernel(S, np.arange(n) - 1)
    return _Problem(
        kernel,
        [goal],
        np.ones(6),
        -inf,
        inf,
        np.zeros(n, dtype=bool),
        np.zeros(n),
        body=body,
    )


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
    problem = _chain_problem(Slist, M, T, body)
    theta0 = np.asarray(thetalist0, dtype=float).reshape(problem.kernel.n).copy()
    out = _iterate(
        problem,
        theta0,
        method=method,
        step_size=lam,
        max_iter=n_iter,
        tol_pos=ev,
        tol_rot=eomg,
        convergence="twist",
        rcond=rcond,
        mu0=DEFAULT_MU0,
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
