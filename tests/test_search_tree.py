"""The two-level restarts of the shared search on a deep tree: the bench's 60-joint, 8-frame
tree (a 6-joint trunk, six 7-joint and two 6-joint branches), where a partial restart's redrawn
branches are searched alone at the trunk before the whole tree descends."""

from __future__ import annotations

import numpy as np
import pytest

from treeik.bench.problems import scaling_tree, static_problems, step_problem
from treeik.solvers import newton_jit
from treeik.solvers.base import pose_errors
from treeik.solvers.newton_consensus import trunk_end
from treeik.solvers.newton_problem import (
    Box,
    LoopSettings,
    PoeDescent,
    Problem,
    tree_branches,
)
from treeik.solvers.policy import RestartPolicy
from treeik.solvers.registry import make_solver
from treeik.solvers.search import CONSENSUS_FROM, _place, trunk_of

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
def test_the_deep_tree_is_solved_more_often(deep_tree_solves) -> None:
    """The bench's first 400 problems (from home, success judged by MuJoCo FK at 1e-6 m and
    1e-6 rad): at least 398 solved. Measured: 400 with the consensus starts, 395 before them
    with trunk_outer's full draws every third restart; 383 (189 + 194 in the two halves) with
    every tenth a plain full draw; 377 before the branches were placed alone at partial
    restarts. The solves are conftest's, shared with tests/test_solver_newton.py."""
    solved = sum(deep_tree_solves.first(400))
    assert solved >= 398, solved


def _reaching(levels, x: np.ndarray, rng: np.random.Generator) -> int:
    """How many of the tree's branches reach their goals alone at the trunk of ``x``."""
    policy = RestartPolicy()
    return sum(_place(b, x.copy(), policy, rng)[0].best.converged for b in levels.every)


def test_consensus_trunks_let_more_branches_reach() -> None:
    """At the trunks of the first six consensus starts of bench problems 65 and 205 (missed
    by 200 restarts before them), more branches reach their targets alone than at random
    trunks. Measured: 16 and 22 of 48 branch searches against 1 and 3."""
    rng = np.random.default_rng(1)
    for k in (65, 205):
        problem, _, levels = _levels(k)
        assert levels is not None and levels.consensus is not None
        starts = levels.consensus()
        assert len(starts) == 24
        for x in starts:
            assert np.all(x >= problem.lower) and np.all(x <= problem.upper)
        at_consensus = sum(_reaching(levels, x, rng) for x in starts[:6])
        draws = [rng.uniform(problem.lower, problem.upper) for _ in range(6)]
        at_random = sum(_reaching(levels, x, rng) for x in draws)
        assert at_consensus >= 10 and at_consensus >= 3 * at_random, (k, at_consensus, at_random)


def test_the_missed_problems_are_solved() -> None:
    """poe-lm solves bench problems 65 and 205 of the 60 x 8 tree from home (judged by MuJoCo
    FK at 1e-6 m, 1e-6 rad), which every one of 200 restarts missed before the consensus
    starts (and with policy seed 1 too). Measured: after 12-15 restarts."""
    for k in (65, 205):
        model, problems = _bench_problems(k, k + 1)
        targets = problems[0][0]
        res = make_solver("poe-lm", model).solve(targets, tol_pos=1e-6, tol_rot=1e-6)
        errors = pose_errors(model, res.q, targets)
        assert all(e.position <= 1e-6 and e.rotation <= 1e-6 for e in errors.values()), k
        assert res.restarts < 100, (k, res.restarts)


def test_an_easy_solve_samples_no_clouds() -> None:
    """A solve within CONSENSUS_FROM restarts never samples the consensus clouds (bench
    problem 1: 4 restarts): the easy problems pay nothing for them."""
    model, problems = _bench_problems(1, 2)
    targets = problems[0][0]
    solver = make_solver("poe-lm", model)
    res = solver.solve(targets, tol_pos=1e-6, tol_rot=1e-6)
    assert res.restarts < CONSENSUS_FROM
    assert solver._problem(model.home_q(), list(targets))[1].clouds is None


def test_a_trunk_end_is_one_joint_all_branches_leave() -> None:
    """trunk_end: the trunk joint every branch starts from, or None when branches leave the
    trunk at different joints (no single pose to search)."""
    # joints 0-1 trunk (a chain), 2 and 3 two branches from joint 1
    chained = np.array([[1, 1, 1, 0], [1, 1, 0, 1]], dtype=bool)
    assert trunk_end(chained, np.array([-1, 0, 1, 1]), np.array([0, 1])) == 1
    # branch 3 leaves at joint 0 (while 0-1 are still both goals' joints)
    assert trunk_end(chained, np.array([-1, 0, 1, 0]), np.array([0, 1])) is None
