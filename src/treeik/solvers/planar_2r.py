"""The seed report's planar 2R arm: closed-form IK and its two Newton–Raphson iterations.

Link lengths ``l1``, ``l2`` [m], joint angles [rad], the tool at

    x = l1 cos θ1 + l2 cos(θ1 + θ2),   y = l1 sin θ1 + l2 sin(θ1 + θ2).

* :func:`ik_2r` — the report's "geometrical approach" in closed form: both elbow solutions.
* :func:`select_closest` — the report's ``solution_t1t2``: the solution nearest a previous one.
* :func:`newton_2r_geometric` — Newton on the 2×2 geometric (position) Jacobian.
* :func:`newton_2r_screw` — Newton on the body Jacobian with B1 = [0 0 1 0 l1+l2 0],
  B2 = [0 0 1 0 l2 0] and the body error twist log6(T_sb⁻¹ T_sd), the report's screw approach.

Unlike the report's MATLAB, everything is in radians (the report fed degree-valued angles to a
radian Jacobian, which silently scaled every step by π/180).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from treeik.poe.core import fk_body, jacobian_body, log6, trans_inv


def fk_2r(l1: float, l2: float, theta1: float, theta2: float) -> tuple[float, float]:
    """Tool position (x, y) [m] of the 2R arm at joint angles [rad].

    >>> fk_2r(3.0, 2.0, 0.0, math.pi / 2)
    (3.0, 2.0)
    """
    return (
        l1 * math.cos(theta1) + l2 * math.cos(theta1 + theta2),
        l1 * math.sin(theta1) + l2 * math.sin(theta1 + theta2),
    )


@dataclass(frozen=True)
class Ik2rSolutions:
    """Both closed-form solutions of a 2R position target.

    Attributes:
        solutions: (2, 2) array, rows (θ1, θ2) [rad] in (−π, π]: row 0 with θ2 ≥ 0 ("elbow
            down" for y up), row 1 with θ2 ≤ 0. They coincide at the workspace boundary.
        reachable: the target lies in the annulus |l1 − l2| ≤ r ≤ l1 + l2.
        distance: how far the target lies outside that annulus [m] (0 when reachable); the
            solutions then reach the closest workspace point on the target's ray.
    """

    solutions: np.ndarray
    reachable: bool
    distance: float


def _wrap(a: float) -> float:
    """Angle in (−π, π]."""
    return math.pi - (math.pi - a) % (2.0 * math.pi)


def ik_2r(l1: float, l2: float, x: float, y: float) -> Ik2rSolutions:
    """Both elbow solutions of the 2R arm reaching (x, y) [m].

    cos θ2 = (r² − l1² − l2²)/(2 l1 l2); θ1 = atan2(y, x) − atan2(l2 sin θ2, l1 + l2 cos θ2).

    >>> s = ik_2r(3.0, 2.0, 3.0, 2.0)
    >>> s.solutions.round(6) + 0.0, s.reachable
    (array([[ 0.      ,  1.570796],
           [ 1.176005, -1.570796]]), True)
    """
    if not (l1 > 0 and l2 > 0 and math.isfinite(l1) and math.isfinite(l2)):
        raise ValueError(f"link lengths must be finite and > 0, got l1={l1!r}, l2={l2!r}")
    if not (math.isfinite(x) and math.isfinite(y)):
        raise ValueError(f"target must be finite, got ({x!r}, {y!r})")
    r = math.hypot(x, y)
    r_min, r_max = abs(l1 - l2), l1 + l2
    distance = max(0.0, r - r_max, r_min - r)
    c2 = (r * r - l1 * l1 - l2 * l2) / (2.0 * l1 * l2)
    c2 = max(-1.0, min(1.0, c2))
    s2 = math.sqrt(max(0.0, 1.0 - c2 * c2))
    phi = math.atan2(y, x)  # 0 at the origin, where any θ1 works when l1 = l2
    sols = []
    for sign in (1.0, -1.0):
        t2 = math.atan2(sign * s2, c2)
        t1 = phi - math.atan2(l2 * sign * s2, l1 + l2 * c2)
        sols.append((_wrap(t1), t2))
    return Ik2rSolutions(np.array(sols), distance == 0.0, distance)


def select_closest(solutions: np.ndarray | Ik2rSolutions, q_prev: np.ndarray) -> np.ndarray:
    """The solution (θ1, θ2) [rad] closest to ``q_prev`` in summed |Δθ|, as ``solution_t1t2``.

    Differences are wrapped into (−π, π], so 179° and −179° count as 2° apart.

    >>> select_closest(ik_2r(3.0, 2.0, 3.0, 2.0), [1.0, -1.0]).round(6)
    array([ 1.176005, -1.570796])
    """
    S = solutions.solutions if isinstance(solutions, Ik2rSolutions) else solutions
    S = np.asarray(S, dtype=float).reshape(-1, 2)
    q = np.asarray(q_prev, dtype=float).reshape(2)
    d = np.pi - np.mod(np.pi - (S - q), 2.0 * np.pi)
    return S[int(np.argmin(np.abs(d).sum(axis=1)))].copy()


def jacobian_2r(l1: float, l2: float, theta: np.ndarray) -> np.ndarray:
    """The 2×2 geometric Jacobian ∂(x, y)/∂(θ1, θ2) [m/rad]."""
    t1, t2 = float(theta[0]), float(theta[1])
    s1, c1 = math.sin(t1), math.cos(t1)
    s12, c12 = math.sin(t1 + t2), math.cos(t1 + t2)
    return np.array([[-l1 * s1 - l2 * s12, -l2 * s12], [l1 * c1 + l2 * c12, l2 * c12]])


def newton_2r_geometric(
    l1: float,
    l2: float,
    p_d: np.ndarray,
    theta0: np.ndarray,
    n_iter: int,
    step_size: float = 1.0,
) -> np.ndarray:
    """The report's geometric Newton iteration θ ← θ − λ J⁺ (f(θ) − p_d), in radians.

    Args:
        l1, l2: link lengths [m].
        p_d: desired tool position (x, y) [m].
        theta0: start (θ1, θ2) [rad].
        n_iter: number of updates.
        step_size: λ [-] (the report used 0.9).

    Returns:
        (n_iter + 1, 2) array of iterates [rad], the start first.
    """
    th = np.asarray(theta0, dtype=float).reshape(2).copy()
    p = np.asarray(p_d, dtype=float).reshape(2)
    out = [th.copy()]
    for _ in range(n_iter):
        f = np.array(fk_2r(l1, l2, th[0], th[1]))
        th = th - step_size * (np.linalg.pinv(jacobian_2r(l1, l2, th), rcond=1e-12) @ (f - p))
        out.append(th.copy())
    return np.array(out)


def screws_2r(l1: float, l2: float) -> tuple[np.ndarray, np.ndarray]:
    """Body screw axes ``Blist`` (6×2, [ω; v]) and home pose ``M`` of the tool frame."""
    Blist = np.array([[0, 0, 1, 0, l1 + l2, 0], [0, 0, 1, 0, l2, 0]], dtype=float).T
    M = np.eye(4)
    M[0, 3] = l1 + l2
    return Blist, M


def pose_2r(l1: float, l2: float, theta1: float, theta2: float) -> np.ndarray:
    """T_sb (4×4) of the tool: position (x, y, 0), rotated by θ1 + θ2 about z."""
    x, y = fk_2r(l1, l2, theta1, theta2)
    a = theta1 + theta2
    T = np.eye(4)
    T[:2, :2] = [[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]]
    T[0, 3], T[1, 3] = x, y
    return T


def newton_2r_screw(
    l1: float,
    l2: float,
    T_sd: np.ndarray,
    theta0: np.ndarray,
    n_iter: int,
    step_size: float = 1.0,
) -> np.ndarray:
    """The report's screw-theory iteration θ ← θ + λ J_b⁺ log6(T_sb⁻¹ T_sd), in radians.

    Args:
        l1, l2: link lengths [m].
        T_sd: desired tool pose (4×4).
        theta0: start (θ1, θ2) [rad].
        n_iter: number of updates.
        step_size: λ [-] (the report used 0.5).

    Returns:
        (n_iter + 1, 2) array of iterates [rad], the start first.
    """
    Blist, M = screws_2r(l1, l2)
    T_sd = np.asarray(T_sd, dtype=float)
    th = np.asarray(theta0, dtype=float).reshape(2).copy()
    out = [th.copy()]
    for _ in range(n_iter):
        V_b = log6(trans_inv(fk_body(M, Blist, th)) @ T_sd)
        J_b = jacobian_body(Blist, th)
        th = th + step_size * (np.linalg.pinv(J_b, rcond=1e-12) @ V_b)
        out.append(th.copy())
    return np.array(out)
