"""The 2R closed form and the report's two Newton iterations, in radians."""

from __future__ import annotations

import math

import numpy as np
import pytest

from treeik.solvers.planar_2r import (
    fk_2r,
    ik_2r,
    newton_2r_geometric,
    newton_2r_screw,
    pose_2r,
    select_closest,
)

L1, L2 = 3.0, 2.0


def test_closed_form_both_elbows_reproduce_the_target():
    rng = np.random.default_rng(0)
    for _ in range(500):
        r = rng.uniform(L1 - L2 + 1e-6, L1 + L2 - 1e-6)
        a = rng.uniform(-math.pi, math.pi)
        x, y = r * math.cos(a), r * math.sin(a)
        sol = ik_2r(L1, L2, x, y)
        assert sol.reachable and sol.distance == 0.0
        assert sol.solutions[0, 1] >= 0 >= sol.solutions[1, 1]
        for t1, t2 in sol.solutions:
            assert -math.pi < t1 <= math.pi and -math.pi < t2 <= math.pi
            px, py = fk_2r(L1, L2, t1, t2)
            assert abs(px - x) <= 1e-12 and abs(py - y) <= 1e-12


def test_known_solutions_and_boundary():
    sol = ik_2r(L1, L2, *fk_2r(L1, L2, math.radians(30), math.radians(100)))
    np.testing.assert_allclose(sol.solutions[0], np.radians([30, 100]), atol=1e-12)
    stretched = ik_2r(L1, L2, 5.0, 0.0)  # boundary: the two elbows coincide
    np.testing.assert_allclose(stretched.solutions, 0.0, atol=1e-7)


def test_unreachable_targets_are_flagged_with_their_distance():
    far = ik_2r(L1, L2, 6.0, 8.0)  # r = 10
    assert not far.reachable and far.distance == pytest.approx(5.0)
    np.testing.assert_allclose(far.solutions[0], [math.atan2(8, 6), 0.0], atol=1e-12)
    near = ik_2r(L1, L2, 0.3, 0.4)  # r = 0.5 < l1 - l2 = 1
    assert not near.reachable and near.distance == pytest.approx(0.5)
    with pytest.raises(ValueError):
        ik_2r(L1, L2, math.nan, 0.0)
    with pytest.raises(ValueError):
        ik_2r(0.0, L2, 1.0, 0.0)


def test_select_closest_like_solution_t1t2():
    sol = ik_2r(L1, L2, 3.0, 2.0)
    np.testing.assert_allclose(select_closest(sol, [0.1, 1.4]), sol.solutions[0])
    np.testing.assert_allclose(select_closest(sol, [1.0, -1.0]), sol.solutions[1])
    # wrapped differences: −179° is close to +179°
    S = np.radians([[179.0, 0.0], [90.0, 0.0]])
    np.testing.assert_allclose(select_closest(S, np.radians([-179.0, 0.0])), S[0])


@pytest.mark.parametrize("case", [(30.0, 10.0), (30.0, 100.0)])
def test_screw_iteration_reaches_the_report_goals(case):
    td = np.radians(case)
    h = newton_2r_screw(L1, L2, pose_2r(L1, L2, *td), np.radians([15, 15]), 30, 0.5)
    assert h.shape == (31, 2)
    err = np.abs(h - td).max(axis=1)
    assert err[-1] < 1e-8
    assert np.all(np.diff(err[1:]) < 0)  # linear convergence at rate 1 − λ = 0.5


def test_geometric_iteration_numbers():
    td = np.radians([30, 10])
    p = np.array(fk_2r(L1, L2, *td))
    h = newton_2r_geometric(L1, L2, p, np.radians([15, 15]), 20, 0.9)
    np.testing.assert_allclose(h[-1], td, atol=1e-12)
    # (30°, 100°): the position-only iteration settles on the other elbow
    td = np.radians([30, 100])
    p = np.array(fk_2r(L1, L2, *td))
    h = newton_2r_geometric(L1, L2, p, np.radians([15, 15]), 60, 0.9)
    np.testing.assert_allclose(fk_2r(L1, L2, *h[-1]), p, atol=1e-12)
    other = ik_2r(L1, L2, *p).solutions[1]
    np.testing.assert_allclose(np.mod(h[-1] - other + np.pi, 2 * np.pi) - np.pi, 0, atol=1e-9)
