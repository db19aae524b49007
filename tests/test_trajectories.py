"""Trajectories: shapes, the report's paths, and velocity = d/dt position (finite differences)."""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import pytest

from treeik import trajectories as tr
from treeik.poe.core import exp3, log3


def _rot(axis: list[float], angle: float) -> np.ndarray:
    a = np.asarray(axis, dtype=float)
    return exp3(a / np.linalg.norm(a) * angle)


CASES = {
    "circle": tr.report_circle(),
    "circle_tilted": tr.Circle((1, 2, 3), 0.4, 7.0, normal=(1, 1, 1), phase=0.3),
    "circle_cw": tr.Circle((0, 0, 0), 1.0, -5.0, normal=(0, 1, 0)),
    "eight": tr.FigureEight((0, 0, 1), 0.5, 8.0, normal=(0, 1, 0)),
    "line_quintic": tr.Line((0, 0, 0), (1, -2, 0.5), 4.0, scaling="quintic"),
    "line_cubic": tr.Line((0, 0, 0), (1, -2, 0.5), 4.0, scaling="cubic"),
    "square": tr.report_square(),
    "via": tr.ViaPoints(
        [(0, 0, 0), (1, 0.5, 0), (1.5, -0.5, 0.2), (2, 0, 0)],
        [0, 2, 3.5, 6],
        rotations=[np.eye(3), None, _rot([0, 0, 1], 1.0), _rot([1, 1, 0], 2.5)],
    ),
    "via_stop": tr.ViaPoints([(0, 0, 0), (1, 1, 1), (0, 2, 0)], [1, 2, 4], stop_at_vias=True),
    "anchored": tr.Anchored(
        tr.ViaPoints([(0, 0, 0), (0.2, 0, 0)], [0, 2], [np.eye(3), _rot([0, 1, 0], 0.7)]),
        np.block([[_rot([1, 0, 0], 0.5), np.array([[1.0], [2.0], [3.0]])], [np.zeros((1, 3)), 1]]),
    ),
}

# Instants where the velocity is discontinuous (polyline corners) are skipped.
CORNERS = {"square": [5.0, 10.0, 15.0, 20.0], "line_quintic": [], "line_cubic": []}


def _fd_twist(traj: tr.Trajectory, t: float, h: float = 1e-6) -> tuple[np.ndarray, np.ndarray]:
    a, b = traj.sample(t - h), traj.sample(t + h)
    v = (b.position - a.position) / (2 * h)
    w = log3(b.rotation @ a.rotation.T) / (2 * h)  # world-frame angular velocity
    return v, w


@pytest.mark.parametrize("name", list(CASES))
def test_velocity_is_derivative_of_pose(name: str) -> None:
    traj = CASES[name]
    end = traj.duration if math.isfinite(traj.duration) else 20.0
    for t in np.linspace(0.0, end + 1.0, 97)[1:]:
        if any(abs(t - c) < 1e-3 for c in CORNERS.get(name, [])) or abs(t - end) < 1e-3:
            continue
        s = traj.sample(float(t))
        v, w = _fd_twist(traj, float(t))
        np.testing.assert_allclose(s.linear_velocity, v, atol=1e-6, err_msg=f"{name} v t={t}")
        np.testing.assert_allclose(s.angular_velocity, w, atol=1e-6, err_msg=f"{name} w t={t}")
        R = s.rotation
        assert np.max(np.abs(R.T @ R - np.eye(3))) < 1e-12


def test_report_circle_matches_report_formula() -> None:
    times = tr.sample_times(20.0, 10.0)
    assert times.shape == (201,)
    p = tr.report_circle().positions(times)
    expected = np.stack(
        [
            2.5 + np.cos(2 * np.pi * times / 20) / np.sqrt(2),
            2.5 + np.sin(2 * np.pi * times / 20) / np.sqrt(2),
        ],
        axis=1,
    )
    np.testing.assert_allclose(p[:, :2], expected, atol=1e-14)
    assert np.all(p[:, 2] == 0)


def test_report_line_reaches_end_unlike_report_code() -> None:
    times = tr.sample_times(20.0, 10.0)
    p = tr.report_line().positions(times)
    np.testing.assert_allclose(p[0], [2, 2, 0])
    np.testing.assert_allclose(p[-1], [3, 3, 0])
    np.testing.assert_allclose(np.diff(p[:, 0]), 0.005, atol=1e-12)  # constant 0.05 m/s
    # The report's 2 + (1/length(t)) * t stops short.
    report_end = 2 + (1 / len(times)) * times[-1]
    assert abs(report_end - 2.0995) < 1e-4


def test_report_square_corners_and_speed() -> None:
    sq = tr.report_square()
    for t, corner in [(0, (2, 2)), (5, (3, 2)), (10, (3, 3)), (15, (2, 3)), (20, (2, 2))]:
        np.testing.assert_allclose(sq.position(t)[:2], corner, atol=1e-12)
    for t in (1.0, 6.0, 11.0, 16.0):
        assert abs(np.linalg.norm(sq.sample(t).linear_velocity) - 0.2) < 1e-12


def test_circle_stays_on_circle_in_its_plane() -> None:
    c = CASES["circle_tilted"]
    n = np.array([1, 1, 1]) / math.sqrt(3)
    for t in np.linspace(0, 7, 30):
        d = c.position(float(t)) - np.array([1, 2, 3])
        assert abs(np.linalg.norm(d) - 0.4) < 1e-12
        assert abs(d @ n) < 1e-12
    np.testing.assert_allclose(c.position(0.0), c.position(7.0), atol=1e-12)


def test_figure_eight_crosses_centre_twice_per_period() -> None:
    e = CASES["eight"]
    np.testing.assert_allclose(e.position(0.0), [0, 0, 1], atol=1e-12)
    np.testing.assert_allclose(e.position(4.0), [0, 0, 1], atol=1e-12)
    assert abs(e.position(2.0) @ np.array([1, 0, 0])) == pytest.approx(0.5)


def test_via_points_interpolate_and_are_smooth() -> None:
    via = CASES["via"]
    for p, t in zip(via.points, via.times, strict=True):
        np.testing.assert_allclose(via.position(float(t)), p, atol=1e-12)
    # Orientation keys are met; the waypoint without one does not constrain it.
    np.testing.assert_allclose(via.sample(3.5).rotation, _rot([0, 0, 1], 1.0), atol=1e-12)
    np.testing.assert_allclose(via.sample(6.0).rotation, _rot([1, 1, 0], 2.5), atol=1e-12)
    # Velocity continuous through the vias, zero at both ends.
    for t in via.times[1:-1]:
        a, b = via.sample(float(t) - 1e-7), via.sample(float(t) + 1e-7)
        np.testing.assert_allclose(a.linear_velocity, b.linear_velocity, atol=1e-5)
        np.testing.assert_allclose(a.angular_velocity, b.angular_velocity, atol=1e-5)
    np.testing.assert_allclose(via.sample(0.0).linear_velocity, 0, atol=1e-12)
    np.testing.assert_allclose(via.sample(6.0).linear_velocity, 0, atol=1e-12)
    # Non-zero through the first via (x keeps increasing there).
    assert via.sample(2.0).linear_velocity[0] > 0.1


def test_two_waypoints_are_minimum_jerk() -> None:
    via = tr.ViaPoints([(0, 0, 0), (1, 0, 0)], [0, 2])
    for t in np.linspace(0, 2, 11):
        s, _ = tr.time_scaling(float(t) / 2, "quintic")
        assert via.position(float(t))[0] == pytest.approx(s, abs=1e-12)


def test_via_stop_rests_at_each_waypoint_and_holds_outside() -> None:
    via = CASES["via_stop"]
    for t in (1.0, 2.0, 4.0):
        np.testing.assert_allclose(via.sample(t).linear_velocity, 0, atol=1e-12)
    np.testing.assert_allclose(via.position(0.0), [0, 0, 0])
    np.testing.assert_allclose(via.position(9.0), [0, 2, 0])


def test_anchored_offsets_from_anchor_pose() -> None:
    T = np.eye(4)
    T[:3, :3] = _rot([0, 0, 1], 0.3)
    T[:3, 3] = [1, 2, 3]
    circ = tr.Anchored(tr.Circle((0, -0.25, 0), 0.25, 10.0, phase=math.pi / 2), T)
    np.testing.assert_allclose(circ.sample(0.0).T_world_target, T, atol=1e-12)
    far = max(np.linalg.norm(circ.position(float(t)) - T[:3, 3]) for t in np.linspace(0, 10, 101))
    assert far == pytest.approx(0.5, abs=1e-3)


def test_hold_and_sampling() -> None:
    h = tr.Hold((1, 2, 3))
    s = h.sample(5.0)
    np.testing.assert_allclose(s.position, [1, 2, 3])
    assert not s.linear_velocity.any() and not s.angular_velocity.any()
    assert len(tr.sample_times(2.0, 100.0)) == 201
    assert tr.sample_times(1.0, 3.0)[-1] == pytest.approx(1.0)


@pytest.mark.parametrize(
    "make",
    [
        lambda: tr.Circle((0, 0, 0), -1.0, 1.0),
        lambda: tr.Circle((0, 0, 0), 1.0, 0.0),
        lambda: tr.Circle((0, 0, 0), 1.0, 1.0, normal=(0, 0, 0)),
        lambda: tr.Line((0, 0, 0), (1, 0, 0), 0.0),
        lambda: tr.Polyline([(0, 0, 0), (1, 0, 0)], [1.0, 0.5]),
        lambda: tr.ViaPoints([(0, 0, 0)], [0.0]),
        lambda: tr.ViaPoints([(0, 0, 0), (1, 0, 0)], [0.0, 1.0], rotations=[np.ones((3, 3)), None]),
        lambda: tr.time_scaling(0.5, "septic"),
        lambda: tr.sample_times(1.0, 0.0),
    ],
)
def test_bad_parameters_raise(make) -> None:
    with pytest.raises(ValueError):
        make()


def test_linear_segments_move_from_their_first_instant() -> None:
    line = tr.report_line()
    np.testing.assert_allclose(line.sample(0.0).linear_velocity, [0.05, 0.05, 0], atol=1e-15)
    np.testing.assert_allclose(line.sample(20.0).linear_velocity, 0, atol=1e-15)
    # At a corner the outgoing segment's velocity is returned.
    np.testing.assert_allclose(tr.report_square().sample(5.0).linear_velocity, [0, 0.2, 0])


def test_via_orientation_is_scipys_slerp_at_the_scaled_time() -> None:
    """The SO(3) segments are the geodesic: scipy's Slerp between the keys, evaluated at the
    minimum-jerk scaled time, gives the same rotations (to 1e-12)."""
    from scipy.spatial.transform import Rotation, Slerp

    keys = Rotation.random(4, random_state=5)
    times = [0.0, 1.0, 2.5, 4.0]
    via = tr.ViaPoints([[0, 0, 0], [1, 2, 0], [2, 0, 1], [3, 1, 1]], times, list(keys.as_matrix()))
    slerp = Slerp(times, keys)
    for t in np.linspace(0.0, 3.999, 97):
        j = int(np.searchsorted(times, t, side="right")) - 1
        tau = (t - times[j]) / (times[j + 1] - times[j])
        s, _ = tr.time_scaling(tau, "quintic")
        expected = slerp(times[j] + s * (times[j + 1] - times[j])).as_matrix()
        np.testing.assert_allclose(via.sample(t).rotation, expected, atol=1e-12)


def test_smoothstep_and_minimum_jerk_are_the_time_scalings_and_written_once() -> None:
    from treeik.trajectories import minimum_jerk, smoothstep

    tau = np.linspace(0.0, 1.0, 201)
    for f, kind in ((smoothstep, "cubic"), (minimum_jerk, "quintic")):
        scaled = [tr.time_scaling(float(t), kind)[0] for t in tau]
        assert np.max(np.abs(f(tau) - scaled)) < 1e-14  # elementwise as for one float
        assert f(0.0) == 0.0 and f(1.0) == 1.0 and f(0.5) == 0.5
        h = 1e-5  # zero end velocity (and acceleration for the quintic) by finite differences
        assert abs(f(h) / h) < 1e-4 and abs((1.0 - f(1.0 - h)) / h) < 1e-4
    assert abs(minimum_jerk(2e-3) / 2e-3**2) < 0.03  # 10τ: no τ² term
    # No module but trajectories writes either polynomial (contacts and synth use these).
    src = Path(__file__).resolve().parents[1] / "src" / "treeik"
    poly = re.compile(r"3 - 2 \*|3\.0 - 2\.0 \*|10\.0 - 15\.0|10 \* \w+\*\*3|\w+ \* \w+ \* \(3")
    offenders = [
        f"{p.relative_to(src)}:{n}"
        for p in sorted(src.rglob("*.py"))
        if p.name != "trajectories.py"
        for n, line in enumerate(p.read_text(encoding="utf-8").splitlines(), 1)
        if poly.search(line)
    ]
    assert not offenders, offenders
