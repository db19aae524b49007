"""The POE Newton iterations on one Modern Robotics chain: :func:`ik_space` and :func:`ik_body`.

The flat functions run the POE loop (:func:`treeik.solvers._newton_kernels.loop`, plain Python)
on a Modern Robotics ``Slist``/``Blist`` chain, with MR's stopping test (‖ω‖ ≤ eomg, ‖v‖ ≤ ev on
the error twist) and no joint limits, so they reproduce ``IKinSpace`` / ``IKinBody``.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from treeik.poe.core import adjoint
from treeik.solvers import newton_jit
from treeik.solvers.base import Target
from treeik.solvers.newton_problem import METHOD_CODE, LoopSettings, Problem
from treeik.solvers.newton_settings import DEFAULT_MU0, DEFAULT_RCOND, NewtonSettings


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
    settings = NewtonSettings(
        method=method, step_size=step_size, max_iter=max_iter, rcond=rcond, convergence="twist"
    )
    S = np.asarray(Slist, dtype=float).reshape(6, -1)
    n = S.shape[1]
    inf = np.full(n, np.inf)
    problem = Problem(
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
    run = LoopSettings(
        step_size=settings.step,
        max_iter=settings.iterations,
        tol_pos=ev,
        tol_rot=eomg,
        twist=True,
        rcond=rcond,
        mu0=DEFAULT_MU0,
        stall_window=0,
        stall_drop=0.0,
        record_history=False,
    )
    out = problem.run(newton_jit.loop(None), METHOD_CODE[method], theta0, run)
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
