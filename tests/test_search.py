"""The one static search (treeik.solvers.search) that the QP and the POE solvers share: partial
and best-stall restarts, a held floating base, the best attempt; its rules on a toy descent
and its effect on both solvers."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from treeik.bench.problems import random_q, scaling_tree, static_problems, step_problem, targets_at
from treeik.model import RobotModel, load_model
from treeik.solvers.base import Target, pose_errors
from treeik.solvers.policy import RestartPolicy
from treeik.solvers.registry import make_solver
from treeik.solvers.search import (
    BRANCH_RESTARTS,
    FULL_RESTART_EVERY,
    TRUNK_EVERY,
    TRUNK_ROUNDS,
    Attempt,
    Branch,
    Part,
    TreeSearch,
    held_then_free,
    place_branches,
    search,
    trunk_outer,
)

SOLVERS = ("qp", "poe-lm")


# ------------------------------------------------------------------ the rules, on a toy descent
class Toy:
    """Goal g depends on coordinates ``chains[g]``; a descent reaches a goal when its
    coordinates start within 0.5 of the goal's values (else it stalls there)."""

    def __init__(self, goal: np.ndarray, chains: list[list[int]]):
        self.goal = goal
        self.chained = np.zeros((len(chains), goal.size), dtype=bool)
        for g, c in enumerate(chains):
            self.chained[g, c] = True
        self.moves = self.chained.any(axis=0)
        self.starts: list[np.ndarray] = []

    def descend(self, x0: np.ndarray) -> Attempt:
        self.starts.append(x0.copy())
        x = x0.copy()
        errs = []
        for row in self.chained:
            near = bool(np.all(np.abs(x0[row] - self.goal[row]) < 0.5))
            if near:
                x[row] = self.goal[row]
            errs.append([0.0 if near else 1.0, 0.0])
        e = np.array(errs)
        done = not e.any()
        return Attempt(x, float(e.sum()), e, 1, done, done)

    def draw(self, rng: np.random.Generator, around: np.ndarray) -> np.ndarray:
        return rng.uniform(-2.0, 2.0, around.size)

    def settle(self, stalled: np.ndarray, x: np.ndarray) -> np.ndarray:
        return x


def test_partial_restarts_keep_the_reached_goals_coordinates() -> None:
    """Two goals on coordinates {0, 1} and {2, 3}: once the first is reached, the restarts
    redraw only 2 and 3 (until the full restart, every 10th)."""
    toy = Toy(np.array([1.5, -1.5, 1.9, -1.9]), [[0, 1], [2, 3]])
    x0 = np.array([1.4, -1.4, -1.0, 1.0])  # goal 0 reached by the first descent, goal 1 not
    found = search(toy, x0, FULL_RESTART_EVERY - 2, RestartPolicy(seed=3))
    assert not found.best.converged  # goal 1's basin (a 0.5 box) is small: missed here
    for start in toy.starts[1:]:
        np.testing.assert_array_equal(start[:2], [1.5, -1.5])
    redrawn = np.array([s[2:] for s in toy.starts[1:]])
    assert len(np.unique(redrawn[:, 0])) == len(redrawn)  # each a new draw


def test_every_tenth_restart_draws_every_coordinate() -> None:
    toy = Toy(np.array([1.5, -1.5, 1.9, -1.9]), [[0, 1], [2, 3]])
    search(toy, np.array([1.4, -1.4, -1.0, 1.0]), FULL_RESTART_EVERY, RestartPolicy(seed=3))
    kept = [bool(np.all(s[:2] == [1.5, -1.5])) for s in toy.starts[1:]]
    assert kept[: FULL_RESTART_EVERY - 1] == [True] * (FULL_RESTART_EVERY - 1)
    assert kept[FULL_RESTART_EVERY - 1] is False


def test_a_converged_attempt_is_the_answer_and_stops_the_search() -> None:
    toy = Toy(np.array([0.0, 0.0]), [[0], [1]])
    found = search(toy, np.array([0.1, -0.1]), 50, RestartPolicy())
    assert found.best.converged and found.restarts == 0 and len(toy.starts) == 1


def test_held_parts_then_a_free_search_only_if_a_part_failed() -> None:
    """The held phase searches each part on its coordinates; the whole problem is searched
    only when a part failed, with the restarts the parts left."""
    goal = np.array([0.3, 1.0, -1.0])
    whole = Toy(goal, [[0, 1], [0, 2]])
    parts = [Part(np.array([0, k]), Toy(goal[[0, k]], [[0, 1]])) for k in (1, 2)]
    found = held_then_free(
        whole,
        np.array([0.3, 0.0, 0.0]),
        parts,
        whole.descend,
        20,
        RestartPolicy(),
    )
    assert found.best.converged
    np.testing.assert_allclose(found.best.x, goal)
    assert len(whole.starts) == 1  # the check at the composed start, no free search


class Reach(Toy):
    """A branch alone: every descent reaches its goal, but only with the trunk (coordinate 0)
    where ``trunk`` says; records the trunk it was held at."""

    def __init__(self, goal: np.ndarray, trunk: float, seen: list[float]):
        super().__init__(goal, [list(range(goal.size))])
        self.trunk, self.seen = trunk, seen

    def descend(self, x0: np.ndarray, drawn: np.ndarray | None = None) -> Attempt:
        self.seen.append(float(x0[0]))
        x = x0.copy()
        x[1:] = self.goal[1:]
        ok = x0[0] == self.trunk
        e = np.array([[0.0 if ok else 1.0, 0.0]])
        return Attempt(x, float(e.sum()), e, 2, ok, ok)


def test_place_branches_searches_only_the_redrawn_branches_at_the_held_trunk() -> None:
    """Two branches on coordinates {0, 1, 2} and {0, 3, 4} (0 the trunk): with 3 and 4
    redrawn, only the second is searched alone, at the trunk x puts it, and its coordinates
    take that search's answer; the trunk and the first branch stay as they were."""
    seen: list[list[float]] = [[], []]
    goals = [np.array([0.2, 1.0, -1.0]), np.array([0.2, 0.5, 0.7])]

    def branch(k: int, idx: list[int]) -> Branch:
        own = np.array([False, True, True])
        return Branch(np.array(idx), own, lambda x: Reach(goals[k], 0.2, seen[k]))

    branches = [branch(0, [0, 1, 2]), branch(1, [0, 3, 4])]
    x = np.array([0.2, 9.0, 9.0, -3.0, 3.0])
    redrawn = np.array([False, False, False, True, True])
    out, spent = place_branches(branches, x, redrawn, RestartPolicy(), np.random.default_rng(0))
    np.testing.assert_array_equal(out, [0.2, 9.0, 9.0, 0.5, 0.7])
    assert seen == [[], [0.2]] and spent == 2
    assert x[3] == -3.0  # the caller's start is not changed in place


def test_the_search_places_branches_only_at_partial_restarts() -> None:
    """The whole tree's partial restarts place the redrawn branches (the branches are built at
    the first of them); the first descent and full redraws do not."""
    goal = np.array([0.2, 1.0, -1.0, 0.5, 0.7])
    whole = Toy(goal, [[0, 1, 2], [0, 3, 4]])
    built: list[int] = []
    seen: list[float] = []

    def branches() -> TreeSearch:
        built.append(1)
        own = np.array([False, True, True])
        every = [
            Branch(np.array([0, 1, 2]), own, lambda x: Reach(goal[[0, 1, 2]], 0.2, seen)),
            Branch(np.array([0, 3, 4]), own, lambda x: Reach(goal[[0, 3, 4]], 0.2, seen)),
        ]
        return TreeSearch(every, every, lambda x: whole)

    x0 = np.array([0.2, 1.1, -1.1, 3.0, -3.0])  # the first branch reached, the second not
    found = search(whole, x0, 5, RestartPolicy(seed=1), tree=branches)
    assert found.best.converged and found.restarts == 1
    np.testing.assert_array_equal(whole.starts[1], goal)  # placed, then the whole descends
    assert built == [1] and seen == [0.2]
    toy = Toy(goal, [[0, 1, 2], [0, 3, 4]])
    assert search(toy, goal.copy(), 5, RestartPolicy(), tree=branches).restarts == 0
    assert built == [1]  # a solve without a partial restart builds no branches


class Trunk(Toy):
    """The trunk alone (branches held): each descent moves coordinate 0 halfway to 0.2."""

    def __init__(self, held: list[np.ndarray]):
        super().__init__(np.zeros(5), [[0]])
        self.held = held

    def descend(self, x0: np.ndarray) -> Attempt:
        self.held.append(x0[1:].copy())
        x = x0.copy()
        x[0] = 0.5 * (x0[0] + 0.2)
        return Attempt(x, 1.0, np.array([[1.0, 0.0]]), 1, False, False)


class Near(Toy):
    """A branch alone on coordinates {trunk, own...}: reaches its goal once the trunk
    (coordinate 0, held: its draws keep it) is within 0.01 of 0.2; records the trunk."""

    def __init__(self, goal: np.ndarray, seen: list[float]):
        super().__init__(goal, [list(range(goal.size))])
        self.seen = seen

    def descend(self, x0: np.ndarray) -> Attempt:
        self.seen.append(float(x0[0]))
        ok = abs(x0[0] - 0.2) < 0.01
        x = x0.copy()
        x[1:] = self.goal[1:]
        e = np.array([[0.0 if ok else 1.0, 0.0]])
        return Attempt(x, float(e.sum()), e, 1, ok, ok)

    def draw(self, rng: np.random.Generator, around: np.ndarray) -> np.ndarray:
        x = super().draw(rng, around)
        x[0] = around[0]
        return x


def _two_branches(seen: list[list[float]], held: list[np.ndarray], placed: slice) -> TreeSearch:
    """Branches on {0, 1, 2} and {0, 3, 4} of a tree whose trunk is coordinate 0."""
    goals = [np.array([0.2, 1.0, -1.0]), np.array([0.2, 0.5, 0.7])]
    own = np.array([False, True, True])
    every = [
        Branch(np.array(idx), own, lambda x, k=k: Near(goals[k], seen[k]))
        for k, idx in enumerate(([0, 1, 2], [0, 3, 4]))
    ]
    return TreeSearch(every[placed], every, lambda x: Trunk(held))


def test_trunk_outer_moves_the_trunk_until_every_branch_reaches_alone() -> None:
    """Rounds of every branch searched alone at the held trunk, then the trunk alone with the
    branches held (at the branches' answers), until every branch reaches its goal: the trunk
    halves its distance to 0.2 in each round, so the branches reach from the 6th round on."""
    seen: list[list[float]] = [[], []]
    held: list[np.ndarray] = []
    tree = _two_branches(seen, held, slice(None))
    x = np.array([0.2 + 0.32, 9.0, 9.0, -3.0, 3.0])
    out, spent = trunk_outer(tree, x, RestartPolicy(), np.random.default_rng(0))
    trunks = [0.2 + 0.32 / 2**k for k in range(TRUNK_ROUNDS)]
    # each branch: its search (1 + BRANCH_RESTARTS descents) at each round's trunk
    assert seen[0] == pytest.approx([t for t in trunks for _ in range(1 + BRANCH_RESTARTS)])
    assert len(held) == TRUNK_ROUNDS  # no round reached both: the trunk moved after each
    for h in held:  # the trunk descended with the branches at their answers
        np.testing.assert_array_equal(h, [1.0, -1.0, 0.5, 0.7])
    assert out[0] == pytest.approx(0.2 + 0.32 / 2**TRUNK_ROUNDS)
    assert spent > 0 and x[0] == 0.52  # the caller's start is not changed in place


def test_trunk_outer_stops_once_every_branch_reaches() -> None:
    seen: list[list[float]] = [[], []]
    held: list[np.ndarray] = []
    out, _ = trunk_outer(
        _two_branches(seen, held, slice(None)),
        np.array([0.205, 9.0, 9.0, -3.0, 3.0]),
        RestartPolicy(),
        np.random.default_rng(0),
    )
    assert held == [] and seen == [[0.205], [0.205]]
    np.testing.assert_array_equal(out, [0.205, 1.0, -1.0, 0.5, 0.7])


def test_a_full_draw_of_a_tree_is_placed_by_trunk_outer() -> None:
    """On a tree's two levels, the search's full draws (every TRUNK_EVERY-th restart) are
    placed by trunk_outer before the whole descends; its partial restarts by place_branches,
    and only its ``placed`` branches."""
    seen: list[list[float]] = [[], []]
    held: list[np.ndarray] = []
    tree = _two_branches(seen, held, slice(1, None))  # the second branch placed
    whole = Toy(np.array([0.2, 1.0, -1.0, 0.5, 0.7]), [[0, 1, 2], [0, 3, 4]])
    stall = np.array([[0.0, 0.0], [1.0, 0.0]])  # the first goal reached, the second not

    def stalls(x0: np.ndarray) -> Attempt:
        return Attempt(x0, 1.0, stall, 1, False, False)

    whole.descend = stalls  # type: ignore[method-assign]
    search(whole, np.zeros(5), TRUNK_EVERY - 1, RestartPolicy(), tree=lambda: tree)
    assert held == [] and seen[0] == []  # partial restarts only: the placed branch alone
    assert len(seen[1]) == (TRUNK_EVERY - 1) * (1 + BRANCH_RESTARTS)  # its searches
    seen[1].clear()
    search(whole, np.zeros(5), TRUNK_EVERY, RestartPolicy(), tree=lambda: tree)
    assert 1 <= len(held) <= TRUNK_ROUNDS and seen[0]  # the full draw: every branch, the trunk


# ------------------------------------------------------------------ both solvers
def _humanoid_problem(model: RobotModel, seed: int) -> list[Target]:
    """Pelvis, feet and hands at FK of random angles with the base moved 0.3 m and turned."""
    rng = np.random.default_rng(seed)
    q = random_q(model, rng)
    q[0:3] += [0.3, -0.2, 0.1]
    yaw = 0.8
    q[3:7] = [np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)]
    return targets_at(model, q, ["pelvis", "left_foot", "right_foot", "left_hand", "right_hand"])


@pytest.mark.parametrize("name", SOLVERS)
def test_a_placed_floating_base_is_held_first(name: str) -> None:
    """A full-pose pelvis target puts the floating base where it says before any descent, and
    the base stays exactly there while the limbs descend (the QP moved the base from the first
    tick before)."""
    model = load_model("humanoid")
    targets = _humanoid_problem(model, 0)
    res = make_solver(name, model).solve(targets, record_history=True)
    assert res.converged, res.message
    h = res.history
    assert h is not None and len(h) >= 3
    pelvis = [pose_errors(model, q, targets[:1])["pelvis"] for q in h[:3]]
    assert max(max(e.position, e.rotation) for e in pelvis) <= 1e-9
    np.testing.assert_allclose(h[1:3, :7], h[[0, 0], :7], rtol=0, atol=1e-12)


def test_the_qp_restarts_partially_on_a_branched_tree() -> None:
    """The QP's restarts keep the branches a stall reached (the search's partial and best-stall
    restarts): 30 problems on a 24-joint, 6-frame tree (bench targets: FK of random in-limit
    angles, from home) all solved, 2.83 restarts a solve on average (6.53 when the QP redrew
    every joint at each restart)."""
    model = scaling_tree(24, 6)
    frames = [f"tip{b}" for b in range(6)]
    rng = np.random.default_rng([0, 4, 24, 6])
    step_problem(model, rng, frames)  # the bench's draws, in its order
    problems = static_problems(model, 30, rng, frames)
    solver = make_solver("qp", model)
    results = [solver.solve(targets) for targets, _ in problems]
    assert all(r.converged for r in results), [r.message for r in results if not r.converged]
    assert np.mean([r.restarts for r in results]) <= 4.0


def test_the_restarts_not_the_tick_limit_bound_a_default_qp_solve() -> None:
    """With its defaults the QP's search, as the POE solvers', ends on its restarts: a target
    out of reach is given up after all 200 of them, not cut at the tick limit (2,000 ticks
    cut it after about 100), and a hard bench problem that poe-lm solves after 81 restarts is
    solved by the QP too (a 36-joint, 6-frame tree; it ran out of the 2,000 ticks after 67)."""
    from treeik.solvers import make_target

    model = load_model("humanoid")
    qp = make_solver("qp", model, jit=True)  # compiled: the same iterates every run
    far = [make_target("left_hand", [3.0, 2.0, 1.0]), make_target("right_foot", [0, -0.1, 0.05])]
    res = qp.solve(far)
    assert not res.converged and res.restarts == qp.restarts == 200, res.message
    assert res.iterations < qp.max_iter and "iteration limit" not in res.message, res.message

    tree = scaling_tree(36, 6)
    frames = [f"tip{b}" for b in range(6)]
    targets, q0 = static_problems(tree, 41, np.random.default_rng(0), frames)[40]
    lm = make_solver("poe-lm", tree).solve(targets, q0.copy())
    assert lm.converged and lm.restarts > 50, lm.message
    res = make_solver("qp", tree, jit=True).solve(targets, q0.copy())
    assert res.converged, res.message


def test_a_qp_static_solve_does_not_depend_on_the_solve_before() -> None:
    """A static solve gives the same bits whatever the solver solved before: daqp's warm start
    (the last solve's active set) is dropped at a solve's start. Kept, it moved the bundled
    humanoid's answer by 2.4e-10 after another problem (daqp's answer depends on its start
    within its tolerance), and on the 60-joint, 8-frame tree such a difference was seen to
    decide whether a problem was solved."""
    model = load_model("humanoid")
    frames = ["pelvis", "left_foot", "right_foot", "left_hand", "right_hand"]
    problems = static_problems(model, 3, np.random.default_rng(5), frames)
    used = make_solver("qp", model, jit=True)
    for (before, _), (targets, _) in itertools.pairwise(problems):
        used.solve(before)
        after = used.solve(targets)
        fresh = make_solver("qp", model, jit=True).solve(targets)
        assert fresh.converged and after.iterations == fresh.iterations
        np.testing.assert_array_equal(after.q, fresh.q)
