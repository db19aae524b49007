"""The ankle's hinges fitted to a shin direction seen from the foot (the foot targets'
reach, :func:`~treeik.retarget.targets.reachable_feet`): the shin turned hinge by hinge, its
analytic Jacobian, and a damped Gauss-Newton fit over every frame at once."""

from __future__ import annotations

import numpy as np

from treeik.retarget.align import AnkleChain
from treeik.rotations import rotate_vectors

__all__ = ["fit_angles", "shin_in_foot", "solve_spd", "turned_shin"]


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
