"""The two-level restarts of the shared search on a deep tree: the bench's 60-joint, 8-frame
tree (a 6-joint trunk, six 7-joint and two 6-joint branches), where a partial restart's redrawn
branches are searched alone at the trunk before the whole tree descends."""

from __future__ import annotations

import numpy as np
import pytest

from treeik.bench.problems import scaling_tree, static_problems, step_problem
from treeik.solvers.base import pose_errors
from treeik.solvers.newton_problem import tree_branches, trunk_of
from treeik.solvers.registry import make_solver

FRAMES = [f"tip{b}" for b in range(8)]


def _bench_problems(first: int, last: int) -> tuple:
    """The bench's static problems of the 60 x 8 tree (its draws, in its order), first..last-1."""
    model = scaling_tree(60, 8)
    rng = np.random.default_rng([0, 4, 60, 8])
    step_problem(model, rng, FRAMES)
    return model, static_problems(model, last, rng, FRAMES)[first:]


def test_the_tree_places_its_redundant_branches_only() -> None:
    """The trunk is the 6 shared joints; the six 7-joint branches are placed alone, the two
    6-joint ones (no joint to spare for a 6-D pose) are not."""
    model, problems = _bench_problems(0, 1)
    solver = make_solver("poe-lm", model)
    targets = list(problems[0][0])
    tree, problem, _ = solver._problem(model.home_q(), targets)
    trunk = trunk_of(problem)
    assert trunk is not None and trunk.tolist() == list(range(6))
    assert solver._tree_cache is not None
    wrap = solver._tree_cache[2]
    branches = tree_branches(problem, targets, tree, wrap, solver._box, lambda *bounds: None)
    assert sorted(int(b.own.sum()) for b in branches) == [7] * 6


@pytest.mark.slow
def test_the_deep_tree_is_solved_more_often() -> None:
    """The bench's first 400 problems (from home, success judged by MuJoCo FK at 1e-6 m and
    1e-6 rad): at least 381 solved. Measured: 383 (189 + 194 in the two halves); 377 (190 +
    187) before the branches were placed alone; on the next 500, 487 against 469."""
    model, problems = _bench_problems(0, 400)
    solver = make_solver("poe-lm", model)
    solved = 0
    for targets, _ in problems:
        res = solver.solve(targets)
        errors = pose_errors(model, res.q, targets)
        solved += all(e.position <= 1e-6 and e.rotation <= 1e-6 for e in errors.values())
    assert solved >= 381, solved
