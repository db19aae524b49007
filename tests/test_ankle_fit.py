"""The ankle fit behind :func:`~treeik.retarget.targets.reachable_feet`: the shin direction's
analytic Jacobian by the hinge angles against finite differences, and the Gauss-Newton fit
built on it, on generated hinge chains (random axes, shins and foot frames)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from treeik.retarget.align import AnkleChain
from treeik.retarget.ankle_fit import fit_angles, shin_in_foot, solve_spd, turned_shin


def _chain(rng: np.random.Generator, n: int) -> AnkleChain:
    """``n`` hinges about random axes (any length), a random unit shin, a random foot frame."""
    shin = rng.normal(size=3)
    frame, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    return AnkleChain(
        ankle=1, knee=0, foot=(1,), axes=rng.normal(size=(n, 3)) * rng.uniform(0.5, 2.0, (n, 1)),
        low=-np.ones(n), high=np.ones(n), shin=shin / np.linalg.norm(shin),
        rest_rotation=frame, toe=np.zeros(3),
    )  # fmt: skip


@pytest.mark.parametrize("n", [1, 2, 3])
def test_the_shins_jacobian_is_its_derivative(n: int) -> None:
    """Row 1 + j of :func:`turned_shin` is ∂shin/∂θ_j: central differences of
    :func:`shin_in_foot` (h = 1e-6, error ~h²) agree within 1e-8 at 400 random angle sets,
    and row 0 is the shin itself."""
    rng = np.random.default_rng(n)
    for _ in range(5):
        c = _chain(rng, n)
        theta = rng.uniform(-np.pi, np.pi, (400, n))
        V = turned_shin(c, theta.T, jacobian=True)
        assert V.shape == (1 + n, 3, 400)
        assert np.abs(V[0].T - shin_in_foot(c, theta)).max() < 1e-15
        h = 1e-6
        for j in range(n):
            step = h * np.eye(n)[j]
            fd = (shin_in_foot(c, theta + step) - shin_in_foot(c, theta - step)) / (2 * h)
            assert np.abs(V[1 + j].T - fd).max() < 1e-8, (n, j)


def test_two_hinges_fit_the_angles_a_direction_came_from() -> None:
    """Shin directions made by two hinges at known angles within ±0.6 rad: the fit finds those
    angles again (its residual at rounding level), frame by frame."""
    rng = np.random.default_rng(7)
    for _ in range(5):
        c = _chain(rng, 2)
        # a pitch and a roll square to each other and to the shin (a G1's), any lengths
        e1 = np.cross(c.shin, rng.normal(size=3))
        e1 /= np.linalg.norm(e1)
        c = replace(c, axes=np.stack([e1, np.cross(c.shin, e1)]) * rng.uniform(0.5, 2.0, (2, 1)))
        theta = rng.uniform(-0.6, 0.6, (300, 2))
        fit = fit_angles(c, shin_in_foot(c, theta))
        assert np.abs(shin_in_foot(c, fit) - shin_in_foot(c, theta)).max() < 1e-12
        assert np.abs(fit - theta).max() < 1e-9


def test_one_hinge_fits_the_nearest_direction_it_can_reach() -> None:
    """A single hinge cannot reach most directions: the fit is then where the squared distance
    has no slope (Jᵀr = 0 within 1e-10; the finite-difference Jacobian stopped ~1e-8 off it)
    and no other angle of a fine sweep comes nearer."""
    rng = np.random.default_rng(3)
    c = _chain(rng, 1)
    want = rng.normal(size=(200, 3)) * 0.05 + shin_in_foot(c, rng.uniform(-1, 1, (200, 1)))
    want /= np.linalg.norm(want, axis=-1, keepdims=True)
    fit = fit_angles(c, want)
    V = turned_shin(c, fit.T, jacobian=True)
    slope = np.einsum("it,it->t", V[1], V[0] - want.T)
    assert np.abs(slope).max() < 1e-10
    sweep = np.linspace(-np.pi, np.pi, 20001)
    dist = np.linalg.norm(shin_in_foot(c, sweep[:, None])[None] - want[:, None], axis=-1)
    best = np.linalg.norm(shin_in_foot(c, fit) - want, axis=-1)
    assert np.all(best <= dist.min(axis=1) + 1e-12)


def test_the_small_solve_is_numpys() -> None:
    """:func:`solve_spd` on 1,000 random symmetric positive definite systems of 1 to 4
    unknowns gives numpy's solution within 1e-12 (relative)."""
    rng = np.random.default_rng(11)
    for n in range(1, 5):
        M = rng.normal(size=(1000, n, n))
        A = M @ M.transpose(0, 2, 1) + 0.1 * np.eye(n)
        b = rng.normal(size=(1000, n))
        ref = np.linalg.solve(A, b[..., None])[..., 0]
        x = solve_spd(A.transpose(1, 2, 0), b.T).T
        assert np.abs(x - ref).max() <= 1e-12 * np.abs(ref).max()
