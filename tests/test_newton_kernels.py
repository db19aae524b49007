"""The POE loop's active set at joint limits: one rule (``block_pushed``) that both the
least-squares step and LM's step call, checked against the rule written as array masks, and
both steps against dense NumPy solves with the same active set."""

from __future__ import annotations

import numpy as np
import pytest

from treeik.solvers import _newton_kernels_lm as lm
from treeik.solvers import _newton_kernels_lstsq as ls


def _rule(theta, d, lower, upper, blocked) -> bool:
    """The active set's rule as array masks (not the kernel's loop): block every joint that
    sits on a limit the step pushes further past; True if any was not blocked yet."""
    push = ((theta <= lower) & (d < 0)) | ((theta >= upper) & (d > 0))
    fresh = push & ~blocked
    blocked |= push
    return bool(fresh.any())


def _case(rng: np.random.Generator, n: int) -> tuple[np.ndarray, ...]:
    """θ in a box with about a third of the joints exactly at a limit (some held: lower =
    upper), a random step and a random blocked set."""
    lower = -rng.uniform(0.5, 2.0, n)
    upper = rng.uniform(0.5, 2.0, n)
    theta = rng.uniform(lower, upper)
    at = rng.random(n)
    theta = np.where(at < 0.15, lower, np.where(at < 0.3, upper, theta))
    held = rng.random(n) < 0.05
    lower[held] = upper[held] = theta[held]
    d = rng.normal(size=n)
    d[rng.random(n) < 0.1] = 0.0
    blocked = rng.random(n) < 0.2
    return theta, d, lower, upper, blocked


def test_block_pushed_is_the_rule_on_random_inputs() -> None:
    rng = np.random.default_rng(7)
    changed = 0
    for k in range(2000):
        theta, d, lower, upper, blocked = _case(rng, int(rng.integers(1, 40)))
        old, new = blocked.copy(), blocked.copy()
        assert ls.block_pushed(theta, d, lower, upper, new) == _rule(theta, d, lower, upper, old), k
        np.testing.assert_array_equal(new, old)
        changed += int((new != blocked).any())
    assert changed > 1000  # the cases exercise the rule: most block a new joint


def _dense_active(solve, theta, lower, upper) -> np.ndarray:
    """The active-set iteration in NumPy: solve on the free columns, block the joints the
    step pushes past the limit they sit on, at most ACTIVE_SET_ROUNDS re-solves."""
    n = theta.size
    blocked = lower == upper
    d = solve(blocked)
    for _ in range(ls.ACTIVE_SET_ROUNDS):
        push = ((theta <= lower) & (d < 0)) | ((theta >= upper) & (d > 0))
        if not (push & ~blocked).any():
            break
        blocked = blocked | push
        d = solve(blocked)
    assert d.shape == (n,)
    return d


@pytest.mark.parametrize("seed", range(20))
def test_both_steps_keep_their_active_set(seed: int) -> None:
    """``active_step`` (least squares) and ``lm_active_step`` (LM on a dense pattern) equal
    the dense NumPy iteration to 1e-9 on random tall and wide systems."""
    rng = np.random.default_rng(seed)
    n = int(rng.integers(3, 15))
    m = int(rng.integers(2, 20))
    theta, _, lower, upper, _ = _case(rng, n)
    J, r = rng.normal(size=(m, n)), rng.normal(size=m)

    def lsq(blocked: np.ndarray) -> np.ndarray:
        d = np.zeros(n)
        free = ~blocked
        if free.any():
            d[free] = np.linalg.lstsq(J[:, free], r, rcond=None)[0]
        return d

    mu = 0.3

    def damped(blocked: np.ndarray) -> np.ndarray:
        d = np.zeros(n)
        Jf = J[:, ~blocked]
        d[~blocked] = np.linalg.solve(Jf.T @ Jf + mu * np.eye(Jf.shape[1]), Jf.T @ r)
        return d

    got = ls.active_step(theta, J, r, lower, upper, True, 1e-10)
    np.testing.assert_allclose(got, _dense_active(lsq, theta, lower, upper), atol=1e-9)

    # One 6-row frame's pattern: pad J to 6k rows (zero rows change neither step).
    rows = 6 * -(-m // 6)
    Jp, rp = np.zeros((rows, n)), np.zeros(rows)
    Jp[:m], rp[:m] = J, r
    pattern = lm.sparsity(np.ones((rows // 6, n)), np.zeros(rows // 6, dtype=bool))
    tall = bool(lm.gram_is_tall(rows, n, pattern))
    G0 = np.empty((n, n)) if tall else np.empty((rows, rows))
    lm.gram(Jp, pattern, tall, np.zeros(n, dtype=bool), G0)
    A, b = np.empty((rows + n, n)), np.empty(rows + n)
    got = lm.lm_active_step(theta, Jp, rp, mu, lower, upper, True, A, b, 1e-10, G0, pattern, tall)
    np.testing.assert_allclose(got, _dense_active(damped, theta, lower, upper), atol=1e-9)


def test_the_kernel_modules_import_no_private_name_of_each_other() -> None:
    """The helpers the three POE kernel modules share (all_finite, block_held, damped_solve)
    are public where they live: no module imports another's underscored name."""
    import ast
    from pathlib import Path

    from treeik.solvers import _newton_kernels

    folder = Path(_newton_kernels.__file__).parent
    private = []
    for path in sorted(folder.glob("_newton_kernels*.py")):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.ImportFrom) and (node.module or "").startswith(
                "treeik.solvers._newton_kernels"
            ):
                private += [
                    f"{path.name}: {node.module}.{a.name}"
                    for a in node.names
                    if a.name.startswith("_") and not a.name.startswith("__")
                ]
    assert len(list(folder.glob("_newton_kernels*.py"))) == 3
    assert private == []
