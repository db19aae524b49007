"""The static search every solver shares: restarts around one solver-supplied descent.

A solver supplies a :class:`Descent` — one descent from a start ``x`` (its own coordinates:
POE θ or qpos) to an :class:`Attempt` — and this module supplies the rest of a static solve:

* **restarts** after a stall, at most ``restarts`` of them, drawn from
  :meth:`RestartPolicy.rng <treeik.solvers.policy.RestartPolicy.rng>` (results repeat);
* the **best iterate**: the attempt of lowest weighted cost is the answer;
* **partial restarts**: only the coordinates of the frames a stall did not reach are drawn anew
  (every :data:`FULL_RESTART_EVERY`-th restart draws every one), alternately from the best stall
  so far and from the last (**best-stall restarts**);
* **two-level restarts** on a tree whose goals share only a trunk (:class:`TreeSearch`): a
  partial restart's redrawn branches are first searched alone with the trunk held
  (:func:`place_branches`), and every :data:`TRUNK_EVERY`-th restart is a full draw placed by
  :func:`trunk_outer` (trunk outer, branches inner: every branch searched alone at the held
  trunk, then the trunk alone with the branches held, for a few rounds); then the whole tree
  descends from there; from restart :data:`CONSENSUS_FROM` on, those full draws start from the
  tree's **consensus starts** while they last (``TreeSearch.consensus``; the POE solvers'
  :mod:`~treeik.solvers.newton_consensus`: sampled trunks from whose end every branch can
  reach its target, each branch at the joints of its nearest sample);
* coordinates no target depends on stay where the descent left them;
* a **held floating base** (:func:`held_then_free`): the base put where a full-pose target on it
  puts it and held there while the groups of targets that share no other joint descend and
  restart, then freed for a last search only if a group failed.

The tree's shape is read here, once for every solver (:func:`trunk_of`, :func:`groups`,
:func:`tree_search`); the POE solvers search its two levels, the QP does not (its tick costs
nearly as much for one branch as for the whole: :class:`~treeik.solvers.qp_static.QPStatic`
has the figures). For a target beyond its chain's reach (:mod:`treeik.solvers.reach`) the
POE solvers pass no two levels: plain restarts only.

The stall test itself (:func:`~treeik.solvers.policy.stall_update`) runs inside each descent,
compiled for the POE loop, in Python for the QP's ticks; a descent that stalls returns with
``ended=False`` and is restarted here.

Measured with the POE solvers (module text of :mod:`treeik.solvers.newton`): on a generated
60-joint, 8-frame tree, 1,000 problems, partial restarts from the best stall and the last in
turn solve 94.4 % in 200 restarts (92.4 % from the last stall alone). Tried and left out: a
two-level search (after each stall, the coordinates of the reached goals held and each missed
group searched alone, 10 restarts each; run as a second search once the first failed) solved
959 of those 1,000 — exactly what a second plain search of 200 restarts from the best attempt
solves: the misses there are the restart budget, not the shape of the search. Measured again
on the first 200 of those problems (poe-lm, 200 restarts: 190 solved): the stalls end with LM's
damping saturated, 17-18 of the 60 joints at a limit and usually all 8 frames over 1 mm off,
so a partial restart mostly falls back to a full draw. Tried and left out: every other partial
restart also moving the shared joints by N(0, 0.3 / 1.0 rad) (190 / 193); when no frame is
reached, keeping the better half of the frames' joints (189) or redrawing a random 15 / 30 / 50 %
of the coordinates (191 / 191 / 192; shorter descents, but as many misses). More restarts do
solve them: 1,000 -> 197 of 200, and 3,000 solve each of the 10 misses (after 206-2,450), at
the price of a solve that cannot succeed taking that many times longer. Closest so far, also
left out: restart draws from the middle half of each limited joint's range (away from the
limits where the stalls sit) solve 967 of the 1,000 (944) with the median 37 -> 10 ms, but
Menagerie's G1 (pelvis, feet, wrists, 100 problems) drops to 98 of 100 and the seed tree's LM
takes 2.6x the iterations; every other draw from the middle half: 960, G1 100 of 100 with
8 % more LM iterations, the seed tree's 20 % more.

The two-level restarts (poe-lm, bench problems of the 60 x 8 tree from home, 200 restarts):
676 of the first 700 solved, 659 without them (problems 0-199: 189 / 190, 200-699: 487 /
469, 24.5 / 37.1 restarts a solve). Not faster: a restart costs more (its branch searches) and
fewer are needed; on problems 200-399, both run side by side under the same load (other jobs
on 2 cores), 194 / 187 solved, median 114 / 108 ms, p95 1.44 / 1.24 s, mean 275 / 264 ms,
27.2 / 39.9 restarts a solve. Why the branches: with each branch at the solution's
joints and a random trunk, a descent of the whole converges in 11-32 of 40; with the
solution's trunk and random branches in 0-3. Only branches with joints to spare are placed
(a 6-joint branch has a few isolated solutions for its 6-D pose; placing those too: 481 of
500 with 3 restarts a branch, 474 with 1, 475 with 6; with 10, 189 of the first 200; and on
the 24 x 3 tree, 6-joint branches only, 999 of 1,000 against 1,000; 5 restarts a branch:
485; also placing the branches of the full draws: 481), and none when a
branch has fewer joints than rows (the 36 x 6 tree's 5-joint branches: placing its one 6-joint
branch took 99 to 90 of 100). Tried on the first 100 or 200 problems and left out: a trunk
outer loop over random trunks, each branch searched alone at it, then the whole (88 of 100
against 97: at a random trunk 0-4 of the 8 branches can reach their targets at all); after
every stall each branch searched alone at the stall's trunk, then every other restart a full
draw (97 of 100); each restart's drawn coordinates first descending on the targets' positions
alone (189 of 200, alone or with middle-half draws: 96 of 100); a near miss (every frame
within 1 mm, not converged) redrawing its worst branch instead of every coordinate (191 of
200; qp on the 36 x 6 test problem 76 solved, poe-lm's problem 83 lost); redrawing the joints
a stall left at a limit, alone or with the joints after them in their chains (190 / 188).

Trunk outer, branches inner (:func:`trunk_outer`; poe-lm, the bench's 1,000 problems of the
60 x 8 tree from home, judged by MuJoCo FK at 1e-6 m / 1e-6 rad, all runs on the loaded 2-core
machine, load 5-9): 971 solved before; with a trunk_outer full draw every 10th restart 978,
every 5th 985, every 3rd 992 (:data:`TRUNK_EVERY`; median 82-104 ms against 72-86 ms every
10th and 23-107 ms before, times under that load), every 2nd 987 (median 246-282 ms). The
price: a solve that cannot succeed there (a tip 10 m out, 200 restarts) takes 7.5 s, not
0.78 s (median of 5; a round early-out at half the cost: 6.2 s, 987 solved). Such a tip is
now seen out of reach (:mod:`treeik.solvers.reach`: it lies 10.3 m from its chain's first
joint, which reaches 3.7 m), and its search makes the plain restarts alone (they still refine
the best effort; none at all left poe's undamped Newton farther from 100 m targets than it
started). Measured and left out: stopping once the best cost has not fallen by 1 % over N
attempts. The 10 m tip's best stops falling after
18 attempts, but solvable problems plateau longer: of poe-lm's successes on the bench's first
300 problems, problem 62 converged after 133 attempts without such a fall, 227 after 113, 41
after 50; an N that saves the unreachable solve's time loses them. A
branch's restarts alone now keep the held trunk (they drew it too, and a restart's answer
could carry a random trunk); that alone: 954, trunk_outer without it: 972. As a search of its
own (rounds from random draws, then the whole) it solved 8 of the 11 problems of the first
200 that 200 restarts miss, within 100 attempts of 5 rounds, but only 92 of the first 100 (98
with the restarts): it complements them, it does not replace them. 3,000 plain restarts solve
the same 8; problems 65, 100 and 108 resist both: their best attempts sit 1.2 rad RMS from
the generating angles, whose basin for one descent is wide (20-28 of 50 descents from
N(0, 0.8 rad) around them converge). Tried and left out: goals added one at a time, fewest
spare joints first, each stage a search of the sub-tree (973 of 1,000; median 9-69 ms against
23-107 ms); restarts drawn from the middle half of each range on this tree alone (190 of the
first 200, 189 before).

What the misses of the 60 x 8 tree have in common (poe-lm, the bench's 1,000 problems from
home, e20db9c: 992 solved, misses 65, 151, 205, 228, 383, 438, 700, 769): all 200 restarts
spent, the best attempt 0.45-60 mm off, 1.2-1.3 rad RMS from the generating angles. Nearly
every stall of a whole-tree descent misses all 8 frames at once (at 2e-6; 191 of problem 65's
201), and each is a local minimum: continued without the stall test, none of 80 (65, 205)
converges (LM saturates), and from 12 of those ends a step along the projected gradient of the
loop's cost lowers it by 0.001-0.2 % at best. At the best stall's trunk the missed branches
cannot reach alone either (the first four misses, 30 restarts of their own each: none does).
What sets them apart is the generating angles: the restarts a solve needs grow with how many of
them lie in the outer tenth of their range (Spearman 0.22 over the 1,000, p = 4e-12; 7.75 such
joints in the misses, 5.70 in the solves of <= 10 restarts), not with a branch's conditioning.
With policy seed 1 instead of 0, 6 of those 89 problems (the misses and the solves after >= 40
restarts) are missed, 65 and 205 again; the rest are the tail of the restart budget. Tried and
left out: every partial restart (or every other) placed by :func:`trunk_outer` instead of
:func:`place_branches` (those 89: 79 / 81 solved against 81, seed 1: 83 against 83; the 1,000
every other: 990); after a stall, the missed goals' sub-tree (trunk free) searched alone, the
other branches placed at its trunk, then the whole (2 of 80 from four misses' stalls); descents
in a box widened by 20 % of each range, then clamped (100 draws of five hard problems: 1
solved, as many as plain descents); restart draws from Beta(0.5, 0.5) in each range (toward the
limits, where the hard problems' angles lie) or Beta(2, 2) (away from them): 81 of those 89
each with seed 1, 83 uniform; 10 rounds of :func:`trunk_outer` or 6 restarts a branch: 83 / 85
(noise: a second seed moves these counts by 2).

Consensus starts (``TreeSearch.consensus``, :mod:`~treeik.solvers.newton_consensus`; the same
1,000 problems, both runs interleaved problem by problem on the loaded 2-core machine, load
9-11): from restart 9 on, a full draw starts from the next of 24 sampled trunks ranked by how
near every target, seen from the trunk end, lies to a sampled pose of its branch. 992 -> 1,000
solved (the 8 misses after 12-35 restarts), restarts a solve 15.7 -> 7.4, mean 523 -> 321 ms,
p95 2.03 -> 1.30 s, median 139 -> 149 ms: the 576 solves within 8 restarts never sample the
clouds (34 / 33 ms median), the 289 after 9-29 restarts pay the ranking (411 -> 479 ms). The 89
hard problems above: 81 -> 89 solved, median 2.5 -> 1.2 s; from restart 30 on instead: 89,
1.9 s. At the first six consensus trunks of problems 65 and 205, 16 and 22 of 48 branch
searches alone reach their targets; at six random trunks 1 and 3. Tried and left out: ranking
1,000 of the 4,000 sampled trunks, 200 of them by pose (a cheaper ranking): of the first 25
hard problems 24 solved, 24.6 restarts a solve against 25 and 16.3 with every trunk ranked.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any, NamedTuple, Protocol

import numpy as np

from treeik.solvers.policy import RestartPolicy

#: A frame is "reached" at a stall when within these [m], [rad]: its own coordinates are kept.
REACHED_POS, REACHED_ROT = 1e-3, 1e-3
#: ... or when its error is below this share of the worst frame's [-].
REACHED_SHARE = 0.1
#: Every this-many-th restart draws every coordinate (the others: :func:`partial_restart`).
FULL_RESTART_EVERY = 10
#: Restarts of a branch's own search when a partial restart places it (:class:`Branch`).
BRANCH_RESTARTS = 3
#: On a tree's two levels (:class:`TreeSearch`), every this-many-th restart is a full draw
#: placed by :func:`trunk_outer` (instead of every :data:`FULL_RESTART_EVERY`-th).
TRUNK_EVERY = 3
#: Rounds of :func:`trunk_outer` (every branch placed, then the trunk moved) after a full draw.
TRUNK_ROUNDS = 5
#: From this restart on, a tree's full draws start from its consensus starts while they last
#: (``TreeSearch.consensus``; a solve that needs fewer restarts never samples them).
CONSENSUS_FROM = 9


class Attempt(NamedTuple):
    """One descent's outcome.

    Attributes:
        x: where the descent ended (its best iterate), in the descent's coordinates.
        cost: weighted cost ‖e‖² there [cost²]; the search keeps the attempt of lowest cost.
        errs: per goal, its position [m] and rotation [rad] errors first (more columns allowed).
        iterations: iterations the descent took.
        converged: every goal within tolerance.
        ended: a restart cannot help (converged, out of iterations, not finite, at the
            solver's numerical resolution); False after a stall.
        history: the descent's iterates, if recorded.
        detail: the solver's own record of the descent (a status, a message).
    """

    x: np.ndarray
    cost: float
    errs: np.ndarray
    iterations: int
    converged: bool
    ended: bool
    history: list[np.ndarray] | None = None
    detail: Any = None


class Descent(Protocol):
    """What a solver supplies to the search: its descent, and where restarts may draw."""

    #: (goals, coordinates) bool: goal g depends on coordinate i.
    chained: np.ndarray
    #: (coordinates,) bool: some goal depends on coordinate i (``chained.any(axis=0)``).
    moves: np.ndarray

    def descend(self, x0: np.ndarray) -> Attempt:
        """One descent from ``x0``."""
        ...

    def draw(self, rng: np.random.Generator, around: np.ndarray) -> np.ndarray:
        """A uniform random start in the joint box (unlimited coordinates around ``around``)."""
        ...

    def settle(self, stalled: np.ndarray, x: np.ndarray) -> np.ndarray:
        """The restart start ``x`` made admissible from the stall ``stalled`` (e.g. moved only
        along held constraints); ``x`` itself when nothing is held."""
        ...


class Found(NamedTuple):
    """A search's outcome: the best attempt, iterations and history in all, restarts made."""

    best: Attempt
    iterations: int
    history: list[np.ndarray] | None
    restarts: int


class Branch(NamedTuple):
    """A group of goals that shares no coordinate with the others but a trunk's: its
    coordinates in the whole problem (``idx``, the trunk's among them), which of those are its
    own (``own``, bool over ``idx``), and ``held(x)``: its descent on those coordinates alone
    with the trunk held where ``x`` (over ``idx``) puts it."""

    idx: np.ndarray
    own: np.ndarray
    held: Callable[[np.ndarray], Descent]


class TreeSearch(NamedTuple):
    """The two levels of a tree whose goals share only a trunk: the branches that partial
    restarts place (``placed``: those with joints to spare), every branch (``every``),
    ``trunk(x)``: the whole problem's descent with every coordinate but the trunk's held where
    ``x`` puts it, and ``consensus()`` (or None): starts whose trunk most branches can reach
    from, best first, for the full draws from restart :data:`CONSENSUS_FROM` on."""

    placed: Sequence[Branch]
    every: Sequence[Branch]
    trunk: Callable[[np.ndarray], Descent]
    consensus: Callable[[], list[np.ndarray]] | None = None


def trunk_of(chained: np.ndarray) -> np.ndarray | None:
    """The coordinates several goals depend on (a tree's trunk) in ``chained`` ((goals,
    coordinates) bool), if every goal also depends on coordinates of its own; None otherwise
    (one goal, no shared coordinate, or a goal on the trunk alone). Held, they leave each goal
    a group of its own (:func:`groups`)."""
    shared = chained.sum(axis=0) >= 2
    if len(chained) < 2 or not shared.any():
        return None
    if not (chained & ~shared).any(axis=1).all():
        return None
    return np.flatnonzero(shared).astype(np.int64)


def groups(chained: np.ndarray, held: np.ndarray) -> list[list[int]]:
    """The goals of ``chained`` ((goals, coordinates) bool) in groups that share no
    coordinate outside ``held`` (indices), each sorted; goals that depend on held
    coordinates alone are left out (nothing moves them)."""
    free = chained.copy()
    free[:, held] = False
    out: list[list[int]] = []
    joints: list[np.ndarray] = []
    for g in range(len(chained)):
        mine = free[g]
        if not mine.any():
            continue
        touching = [k for k, js in enumerate(joints) if (js & mine).any()]
        merged = [g] + [x for k in touching for x in out[k]]
        for k in touching:
            mine = mine | joints[k]
        out = [gr for k, gr in enumerate(out) if k not in touching] + [sorted(merged)]
        joints = [js for k, js in enumerate(joints) if k not in touching] + [mine]
    return out


def tree_search(
    branches: Sequence[tuple[Branch, int]],
    trunk: Callable[[np.ndarray], Descent],
    consensus: Callable[[], list[np.ndarray]] | None = None,
) -> TreeSearch | None:
    """The :class:`TreeSearch` of these branches (each with its joints to spare: its own
    DoFs less its goals' rows) and trunk descent; None when a branch has fewer own joints
    than rows, or none has a joint to spare.

    Fewer own joints than rows: the trunk must place that branch, and branches placed alone
    at a held trunk then hold the search back (a 36-joint, 6-frame tree, 5-joint branches:
    99 -> 90 of 100 with the 6-joint one placed). With none to spare a branch alone has a
    few isolated solutions, which three restarts rarely find at a partial restart (24
    joints, 3 frames of 6 joints: 1,000 -> 999 of 1,000 placed); :func:`trunk_outer`'s
    rounds place it all the same (``every``).
    """
    if not branches or any(spare < 0 for _, spare in branches):
        return None
    placed = [b for b, spare in branches if spare > 0]
    if not placed:
        return None
    return TreeSearch(placed, [b for b, _ in branches], trunk, consensus)


def partial_restart(
    rng: np.random.Generator, descent: Descent, out: Attempt, around: np.ndarray
) -> tuple[np.ndarray, np.ndarray | None]:
    """The stalled ``out.x`` with only the coordinates of the goals it did not reach drawn anew
    (those no reached goal depends on), and which those are; a full random start (and None)
    when there are none.

    With many frames a full random restart must land every branch in its basin at once (on a
    60-joint, 8-frame tree hardly ever); keeping the reached branches lets each restart work on
    the ones left.
    """
    # Reached: within the tolerance-like bound, or far better than the worst goal (a stalled
    # compromise spreads some error over every goal that shares joints with a missed one).
    # (Lists: a handful of goals, where NumPy's per-call cost would dominate.)
    size = [e[0] / REACHED_POS + e[1] / REACHED_ROT for e in out.errs.tolist()]
    top = max(size, default=0.0)
    missed = [x > 1.0 and x > REACHED_SHARE * top for x in size]
    if any(missed) and not all(missed):
        rows = np.array(missed)
        kept = descent.chained[~rows].any(axis=0)
        redraw = descent.chained[rows].any(axis=0) & ~kept
        if redraw.any():
            x = out.x.copy()
            x[redraw] = descent.draw(rng, around)[redraw]
            return x, redraw
    return descent.draw(rng, around), None


def _place(
    b: Branch, x: np.ndarray, policy: RestartPolicy, rng: np.random.Generator
) -> tuple[Found, np.ndarray]:
    """Branch ``b`` searched alone with the trunk held where ``x`` puts it (in place), and
    that search's outcome."""
    found = search(b.held(x[b.idx]), x[b.idx], BRANCH_RESTARTS, policy, rng=rng)
    x[b.idx] = found.best.x
    return found, x


def place_branches(
    branches: Sequence[Branch],
    x: np.ndarray,
    redrawn: np.ndarray,
    policy: RestartPolicy,
    rng: np.random.Generator,
) -> tuple[np.ndarray, int]:
    """``x`` with every branch whose own coordinates were ``redrawn`` searched alone first
    (the trunk held where ``x`` puts it, :data:`BRANCH_RESTARTS` restarts), and the iterations
    that took.

    Given the trunk the branches are independent: a branch alone (a few joints, one frame)
    costs a fraction of a descent of the whole tree, and its own restarts find the solution of
    its frame at this trunk, which a redraw followed by a descent of the whole rarely lands
    in: on the 60-joint, 8-frame tree, a random trunk with each branch at its solution's
    joints converges in 11-32 of 40 descents, the solution's trunk with random branches in 0-3.
    """
    x = x.copy()
    spent = 0
    for b in branches:
        if redrawn[b.idx[b.own]].any():
            found, x = _place(b, x, policy, rng)
            spent += found.iterations
    return x, spent


def trunk_outer(
    tree: TreeSearch, x: np.ndarray, policy: RestartPolicy, rng: np.random.Generator
) -> tuple[np.ndarray, int]:
    """``x`` after up to :data:`TRUNK_ROUNDS` rounds of a two-level search, and the iterations
    they took: every branch searched alone at the held trunk (its own restarts), then the
    trunk alone descending on every goal with the branches held; until every branch reaches
    its goal alone.

    The trunk is the outer level, moved by block descent; the branches the inner, each
    re-solved with restarts at every new trunk, so that a branch stuck in a local minimum is
    not what the trunk settles against (a descent of the whole moves both at once, and the
    stuck branch drags the trunk into a compromise).
    """
    x = x.copy()
    spent = 0
    for _ in range(TRUNK_ROUNDS):
        reached = True
        for b in tree.every:
            found, x = _place(b, x, policy, rng)
            spent += found.iterations
            reached = reached and found.best.converged
        if reached:
            break
        out = tree.trunk(x).descend(x)
        spent += out.iterations
        x = out.x
    return x, spent


def search(
    descent: Descent,
    x0: np.ndarray,
    restarts: int,
    policy: RestartPolicy,
    history: list[np.ndarray] | None = None,
    *,
    rng: np.random.Generator | None = None,
    tree: Callable[[], TreeSearch | None] | None = None,
) -> Found:
    """Descents from ``x0`` and up to ``restarts`` restarts after stalls; the best attempt.

    Restart k (0-based) draws every coordinate when k % :data:`FULL_RESTART_EVERY` is
    ``FULL_RESTART_EVERY - 1``; the others are partial, from the best stall so far and from the
    last in turn: a descent from a worse stall rarely finds the branches the best one missed
    (60 joints x 8 frames, 1,000 problems: 92.4 % -> 94.4 %), while the last keeps the search
    moving. ``history`` (if given) gets every attempt's iterates appended. ``rng`` draws the
    restarts (default ``policy.rng()``, made at the first restart). With ``tree`` (a tree whose
    goals share only a trunk; called at the first restart, so a solve that needs none builds
    none; None where it has no two levels), a partial restart's redrawn branches are placed by
    :func:`place_branches` before the whole descends (the trunk moves with the whole, each
    branch searched alone at it), and a full draw is first placed by :func:`trunk_outer`
    (from restart :data:`CONSENSUS_FROM` on, a consensus start instead of the draw).
    """
    best: Attempt | None = None
    total = attempt = partial = 0
    levels: TreeSearch | None = None
    queue: list[np.ndarray] | None = None
    for attempt in range(restarts + 1):
        out = descent.descend(x0)
        total += out.iterations
        if history is not None and out.history is not None:
            history += out.history
        if best is None or out.converged or out.cost < best.cost:
            best = out  # a converged attempt wins even where a target's cost weight is 0
        if out.ended or attempt == restarts:  # the last attempt draws no restart
            break
        rng = rng or policy.rng()
        if tree is not None:
            levels, tree = tree(), None  # built once, at the first restart
        every = FULL_RESTART_EVERY if levels is None else TRUNK_EVERY
        if attempt % every == every - 1:
            x0 = descent.draw(rng, x0)
            if levels is not None and levels.consensus is not None and attempt >= CONSENSUS_FROM:
                if queue is None:
                    queue = levels.consensus()
                if queue:
                    x0 = queue.pop(0)
            if levels is not None:
                x0, spent = trunk_outer(levels, x0, policy, rng)
                total += spent
        else:
            partial += 1
            x0, redrawn = partial_restart(rng, descent, best if partial % 2 else out, x0)
            if levels is not None and redrawn is not None:
                x0, spent = place_branches(levels.placed, x0, redrawn, policy, rng)
                total += spent
        # Coordinates no goal of this descent depends on stay where they are.
        x0 = descent.settle(out.x, np.where(descent.moves, x0, out.x))
    assert best is not None
    return Found(best, total, history, attempt)


class Part(NamedTuple):
    """A group of goals that shares no coordinate with the others but held ones: the whole
    problem's coordinates it depends on (``idx``) and its descent on those alone."""

    idx: np.ndarray
    descent: Descent


def held_then_free(
    whole: Descent,
    x0: np.ndarray,
    parts: Sequence[Part] | None,
    check: Callable[[np.ndarray], Attempt],
    restarts: int,
    policy: RestartPolicy,
    history: list[np.ndarray] | None = None,
    tree: Callable[[], TreeSearch | None] | None = None,
) -> Found:
    """A static search with a held floating base first (``parts`` not None: the held base is
    already in ``x0``), then, unless every part converged and ``check`` confirms it at the
    composed start, the free search of ``whole`` from there with the restarts left (on a
    ``tree``'s two levels: :func:`search`).

    Holding the base first: a branch stuck in a local minimum then cannot drag the base (and
    with it every other frame) away, and the branches that share no joint but the base's
    descend and restart one group at a time, each on its own frames. Measured on Menagerie's
    Unitree G1 (pelvis, feet and wrist targets, ``poe-lm``): median 2.6 -> 1.1 ms.
    """
    total = used = 0
    if parts is not None:
        solved = True
        for part in parts:
            own: list[np.ndarray] | None = [] if history is not None else None
            found = search(part.descent, x0[part.idx], restarts - used, policy, own)
            total += found.iterations
            used += found.restarts
            for th in own or ():  # the group's iterates as the whole problem's
                full = x0.copy()
                full[part.idx] = th
                history.append(full)  # type: ignore[union-attr]
            x0 = x0.copy()
            x0[part.idx] = found.best.x
            solved = solved and found.best.converged
        if solved:
            best = check(x0)
            if best.converged:
                return Found(best, total, history, used)
    found = search(whole, x0, restarts - used, policy, history, tree=tree)
    return Found(found.best, total + found.iterations, history, used + found.restarts)
