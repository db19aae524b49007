"""The two-level restarts of the shared search on a deep tree: the bench's 60-joint, 8-frame
tree (a 6-joint trunk, six 7-joint and two 6-joint branches), where a partial restart's redrawn
branches are searched alone at the trunk before the whole tree descends."""

from __future__ import annotations

import numpy as np
import pytest

from treeik.bench.problems import scaling_tree, static_problems, step_problem
from treeik.solvers import newton_jit
from treeik.solvers.base import pose_errors
from treeik.solvers.newton_problem import (
    Box,
    LoopSettings,
    PoeDescent,
    Problem,
    tree_branches,
)
from treeik.solvers.registry import make_solver
from treeik.solvers.search import trunk_of

FRAMES = [f"tip{b}" for b in range(8)]


def _bench_problems(first: int, last: int) -> tuple:
    """The bench's static problems of the 60 x 8 tree (its draws, in its order), first..last-1."""
    model = scaling_tree(60, 8)
    rng = np.random.default_rng([0, 4, 60, 8])
    step_problem(model, rng, FRAMES)
    return model, static_problems(model, last, rng, FRAMES)[first:]


def _levels(k: int = 0):
    """The 60 x 8 tree's two levels for bench problem ``k``, with poe-lm's descents."""
    model, problems = _bench_problems(k, k + 1)
    solver = make_solver("poe-lm", model)
    targets = list(problems[0][0])
    tree, problem, theta = solver._problem(model.home_q(), targets)
    assert solver._tree_cache is not None
    wrap = solver._tree_cache[2]
    settings = LoopSettings(1.0, 200, 1e-6, 1e-6, False, solver.rcond, solver.mu0, 8, 0.01, False)

    def descent(p: Problem, box: Box, bounds: tuple[np.ndarray, np.ndarray]) -> PoeDescent:
        return PoeDescent(p, box, None, newton_jit.LM, settings, bounds)

    levels = tree_branches(problem, targets, tree, wrap, solver._box, descent)
    return problem, theta, levels


def test_the_tree_places_its_redundant_branches_only() -> None:
    """The trunk is the 6 shared joints; the six 7-joint branches are placed alone at partial
    restarts, the two 6-joint ones (no joint to spare for a 6-D pose) only in trunk_outer's
    rounds, which place every branch."""
    problem, _, levels = _levels()
    trunk = trunk_of(problem.chained)
    assert trunk is not None and trunk.tolist() == list(range(6))
    assert levels is not None
    assert sorted(int(b.own.sum()) for b in levels.placed) == [7] * 6
    assert sorted(int(b.own.sum()) for b in levels.every) == [6, 6] + [7] * 6


def test_a_branch_alone_and_the_trunk_alone_keep_what_they_hold() -> None:
    """A branch's search alone draws its restarts with the trunk where it is held (the draws
    ignored the bounds before: a restart started the branch at a random trunk, and its answer
    could carry one), and the trunk's descent leaves every branch joint where it is."""
    problem, theta, levels = _levels()
    assert levels is not None
    rng = np.random.default_rng(5)
    x = theta + rng.uniform(-0.5, 0.5, theta.size)
    for b in levels.every:
        d = b.held(x[b.idx])
        for _ in range(5):
            drawn = d.draw(rng, x[b.idx])
            np.testing.assert_array_equal(drawn[~b.own], x[b.idx][~b.own])
            assert not np.allclose(drawn[b.own], x[b.idx][b.own])
    out = levels.trunk(x).descend(x)
    branch = np.ones(problem.n, dtype=bool)
    branch[trunk_of(problem.chained)] = False
    np.testing.assert_array_equal(out.x[branch], x[branch])
    assert out.iterations > 0 and not np.allclose(out.x[~branch], x[~branch])


@pytest.mark.slow
def test_the_deep_tree_is_solved_more_often() -> None:
    """The bench's first 400 problems (from home, success judged by MuJoCo FK at 1e-6 m and
    1e-6 rad): at least 392 solved. Measured: 395 with trunk_outer's full draws every third
    restart; 383 (189 + 194 in the two halves) with every tenth a plain full draw; 377 before
    the branches were placed alone at partial restarts."""
    model, problems = _bench_problems(0, 400)
    solver = make_solver("poe-lm", model)
    solved = 0
    for targets, _ in problems:
        res = solver.solve(targets)
        errors = pose_errors(model, res.q, targets)
        solved += all(e.position <= 1e-6 and e.rotation <= 1e-6 for e in errors.values())
    assert solved >= 392, solved
