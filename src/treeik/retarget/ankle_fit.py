"""The ankle's hinges fitted to a shin direction seen from the foot (the foot targets'
reach, :func:`~treeik.retarget.targets.reachable_feet`): the shin turned hinge by hinge, its
analytic Jacobian, a damped Gauss-Newton fit over every frame at once, and the foot's turn
that brings the fitted angles within reach (:func:`reach_turn`)."""

from __future__ import annotations

import numpy as np

from treeik.retarget.align import AnkleChain
from treeik.rotations import axis_angle_to_matrix, rotate_vectors, shortest_axis_angle

__all__ = [
    "ANKLE_CLEAR_SHARE",
    "ANKLE_EASE_SHARE",
    "fit_angles",
    "reach_turn",
    "rolls",
    "shin_in_foot",
    "solve_spd",
    "turned_shin",
]

#: Shares of an ankle hinge's range: the foot's targets keep ANKLE_CLEAR_SHARE of it clear at
#: each end (:func:`~treeik.retarget.targets.reachable_feet`) and ease into that over
#: ANKLE_EASE_SHARE of it.
ANKLE_CLEAR_SHARE = 0.05
ANKLE_EASE_SHARE = 0.08


def shin_in_foot(c: AnkleChain, theta: np.ndarray) -> np.ndarray:
    """``(T, 3)``: the rest shin direction in the foot's frame with the ankle's hinges turned
    by ``theta`` ``(T, n)`` from the rest pose (the shin held, the foot turned): with the foot
    turned by F = exp(a1 θ1) exp(a2 θ2) …, the shin is Fᵀ u = … exp(−a2 θ2) exp(−a1 θ1) u,
    a vector turned hinge by hinge (:func:`turned_shin`)."""
    return turned_shin(c, theta.T, jacobian=False)[0].T


def turned_shin(c: AnkleChain, theta: np.ndarray, jacobian: bool) -> np.ndarray:
    """``(1 + n, 3, T)`` (``jacobian``; else ``(1, 3, T)``): the shin of :func:`shin_in_foot`
    for angles ``theta`` ``(n, T)`` in row 0, its derivative by θ_j in row 1 + j.

    Hinge j turns the shin by v_j = exp(−k_j θ_j) v_{j−1}
    (:func:`~treeik.rotations.rotate_vectors`), so ∂v_j/∂θ_j = −k_j × v_j, and the
    derivatives by earlier hinges turn with v through the later ones. Coordinates first,
    frames last: each hinge's fixed products (k ×, k kᵀ) are one matrix product over every
    frame, the angles' factors broadcast."""
    n, T = theta.shape
    V = np.zeros((1 + n if jacobian else 1, 3, T))
    V[0] = c.shin[:, None]
    for j, k in enumerate(c.unit_axes):
        m = j + 1 if jacobian else 1  # the rows so far
        V[:m] = rotate_vectors(V[:m].transpose(0, 2, 1), k, -theta[j]).transpose(0, 2, 1)
        if jacobian:
            V[m] = -(c.cross[j] @ V[0])
    return c.rest_rotation.T @ V


def fit_angles(c: AnkleChain, want: np.ndarray, iterations: int = 8) -> np.ndarray:
    """``(T, n)``: the ankle angles whose shin direction (:func:`shin_in_foot`) is nearest
    ``want`` ``(T, 3)`` (damped Gauss-Newton from the rest pose, on the analytic Jacobian of
    :func:`turned_shin`; frames last, as there)."""
    n = c.axes.shape[0]
    theta = np.zeros((n, want.shape[0]))
    for _ in range(iterations):
        V = turned_shin(c, theta, jacobian=True)
        r, J = V[0] - want.T, V[1:]  # J[j]: ∂shin/∂θ_j, (n, 3, T)
        A = (J[:, None] * J[None]).sum(axis=2) + 1e-6 * np.eye(n)[..., None]
        theta -= solve_spd(A, (J * r).sum(axis=1))
        theta = np.clip(theta, -np.pi, np.pi)
    return theta.T


def solve_spd(A: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``(n, T)``: x with A x = b for symmetric positive definite ``A`` ``(n, n, T)`` and
    ``b`` ``(n, T)``, every frame at once (Gaussian elimination without pivoting; n is a few:
    numpy's batched solve costs ~10 times more on these)."""
    A, b = A.copy(), b.copy()
    n = b.shape[0]
    for i in range(n - 1):
        f = A[i + 1 :, i] / A[i, i]
        A[i + 1 :] -= f[:, None] * A[i]
        b[i + 1 :] -= f * b[i]
    x = np.empty_like(b)
    for i in reversed(range(n)):
        x[i] = (b[i] - (A[i, i + 1 :] * x[i + 1 :]).sum(axis=0)) / A[i, i]
    return x


def reach_turn(c: AnkleChain, R: np.ndarray, u: np.ndarray, swing: np.ndarray) -> np.ndarray:
    """``(T, 3, 3)`` world turns of foot frames ``R`` that bring the ankle angles their shin
    directions ``u`` need within reach (pitches by the shares ``swing`` ``(T,)``)."""
    want = np.einsum("tji,tj->ti", R, u)  # the shin in the foot's frame
    theta = fit_angles(c, want)
    lo, hi = c.low, c.high
    span = np.where(np.isfinite(hi - lo), hi - lo, 0.0)
    clear, ease = ANKLE_CLEAR_SHARE * span, ANKLE_EASE_SHARE * span
    near_hi, near_lo = hi - clear - ease, lo + clear + ease
    e = np.maximum(ease, 1e-12)
    held = np.where(theta > near_hi, near_hi + ease * np.tanh((theta - near_hi) / e), theta)
    held = np.where(theta < near_lo, near_lo + ease * np.tanh((theta - near_lo) / e), held)
    # Unlimited hinges reach anything. A pitch held back would tilt a planted foot off its
    # heel or toe targets (the bundled humanoid's stance feet 2 mm higher on a walk): the
    # hinges about the foot's long axis (rolls) are held always, the others as the foot swings
    # (``swing``: 1 - the planted share of the orientation cost,
    # :func:`~treeik.retarget.targets.swinging_feet`).
    held = np.where(span > 0, held, theta)
    held = np.where(rolls(c), held, theta + swing[:, None] * (held - theta))
    now, then = shin_in_foot(c, theta), shin_in_foot(c, held)
    axis, angle = shortest_axis_angle(then, now)  # the foot turns by then → now in its frame
    return axis_angle_to_matrix(np.einsum("tij,tj->ti", R, axis), angle)


def rolls(c: AnkleChain) -> np.ndarray:
    """``(n,)``: which of the chain's hinges turn about the foot's long axis (within 45°; a
    foot without a toe keypoint: about the rest frame's x)."""
    forward = c.rest_rotation @ (c.toe if np.linalg.norm(c.toe) > 1e-9 else np.eye(3)[0])
    return np.abs(c.unit_axes @ forward) > np.linalg.norm(forward) * np.sqrt(0.5)
