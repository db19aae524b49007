"""Time-parametrised target trajectories: a frame's desired pose and twist at time t.

Every trajectory answers :meth:`Trajectory.sample` with a :class:`TrajectorySample`: the pose
``T_world_target`` (4×4) and its twist in the **world** frame, linear velocity of the target's
origin [m/s] and angular velocity [rad/s]. The velocities are the exact time derivatives of the
pose (the tests check them by finite differences), so a differential solver can use them as
feed-forward.

Positions are [m], times [s], angles [rad]. A trajectory without orientation data holds the
rotation it was given (``R_world_target``, identity by default); :class:`Anchored` re-expresses
any trajectory as an offset from a frame's current pose ("E2 draws a 0.5 m circle where it
stands").

The seed report's three 2R paths are :func:`report_circle`, :func:`report_line` and
:func:`report_square`. Its line code, ``2 + (1/length(t))*t``, divides by the sample count (201)
instead of the duration (20 s), so it stops at about (2.1, 2.1); :func:`report_line` reaches
(3, 3) at t = 20 s as the report intended.
"""

from __future__ import annotations

import abc
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TypeVar

import numpy as np

from treeik.poe.core import exp3, log3

__all__ = [
    "Anchored",
    "Circle",
    "FigureEight",
    "Hold",
    "Line",
    "Polyline",
    "Trajectory",
    "TrajectorySample",
    "ViaPoints",
    "minimum_jerk",
    "plane_axes",
    "report_circle",
    "report_line",
    "report_square",
    "sample_count",
    "sample_times",
    "smoothstep",
    "time_scaling",
]

TIME_SCALINGS = ("linear", "cubic", "quintic")
_S = TypeVar("_S", float, np.ndarray)  # a scaling works on a float or elementwise


@dataclass(frozen=True)
class TrajectorySample:
    """A trajectory at one instant.

    Attributes:
        T_world_target: desired pose, 4×4.
        linear_velocity: d/dt of the target's origin, world frame [m/s].
        angular_velocity: angular velocity of the target, world frame [rad/s].
    """

    T_world_target: np.ndarray
    linear_velocity: np.ndarray
    angular_velocity: np.ndarray

    @property
    def position(self) -> np.ndarray:
        return self.T_world_target[:3, 3]

    @property
    def rotation(self) -> np.ndarray:
        return self.T_world_target[:3, :3]


def _pose(R: np.ndarray, p: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = p
    return T


def _sample(R: np.ndarray, p: np.ndarray, v: np.ndarray, w: np.ndarray) -> TrajectorySample:
    return TrajectorySample(_pose(R, p), np.asarray(v, dtype=float), np.asarray(w, dtype=float))


def _vec3(x: Sequence[float] | np.ndarray, what: str) -> np.ndarray:
    a = np.asarray(x, dtype=float).reshape(-1)
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise ValueError(f"{what} must be 3 finite numbers, got {np.asarray(x).tolist()}")
    return a


def _rotation(R: np.ndarray | None) -> np.ndarray:
    if R is None:
        return np.eye(3)
    R = np.asarray(R, dtype=float)
    if R.shape != (3, 3) or np.max(np.abs(R.T @ R - np.eye(3))) > 1e-6 or np.linalg.det(R) <= 0:
        raise ValueError("R_world_target must be a 3x3 rotation matrix")
    return R


def sample_times(duration: float, rate: float) -> np.ndarray:
    """Sample instants 0, 1/rate, ..., duration [s] (the report's ``t = 0:0.1:20`` at 10 Hz).

    >>> sample_times(20.0, 10.0).shape
    (201,)
    >>> sample_times(1.0, 4.0)
    array([0.  , 0.25, 0.5 , 0.75, 1.  ])
    """
    if not (duration > 0 and math.isfinite(duration)):
        raise ValueError(f"duration must be a positive number of seconds, got {duration!r}")
    if not (rate > 0 and math.isfinite(rate)):
        raise ValueError(f"rate must be a positive number of hertz, got {rate!r}")
    return np.arange(sample_count(duration, rate)) / rate


def sample_count(duration: float, rate: float) -> int | float:
    """How many instants :func:`sample_times` gives, without allocating them (``math.inf`` when
    ``duration · rate`` overflows).

    >>> sample_count(20.0, 10.0), sample_count(1e15, 10.0), sample_count(1e308, 1e308)
    (201, 10000000000000001, inf)
    """
    x = duration * rate
    return math.floor(x + 1e-9) + 1 if math.isfinite(x) else math.inf


def smoothstep(tau: _S) -> _S:
    """The cubic 0 → 1 on [0, 1]: 3τ² − 2τ³ (zero end velocity), of a float or an array.

    >>> smoothstep(0.25)
    0.15625
    """
    return 3 * tau**2 - 2 * tau**3


def minimum_jerk(tau: _S) -> _S:
    """The quintic 0 → 1 on [0, 1]: 10τ³ − 15τ⁴ + 6τ⁵ (zero end velocity and acceleration; the
    minimum-jerk profile), of a float or an array.

    >>> minimum_jerk(0.5)
    0.5
    """
    return 10 * tau**3 - 15 * tau**4 + 6 * tau**5


def time_scaling(tau: float, kind: str = "quintic") -> tuple[float, float]:
    """A time scaling s(τ) and ds/dτ for τ in [0, 1] (clamped outside).

    ``linear``: s = τ (constant speed, velocity jumps at the ends); ``cubic``: 3τ² − 2τ³ (zero end
    velocity); ``quintic``: 10τ³ − 15τ⁴ + 6τ⁵, the minimum-jerk profile (zero end velocity and
    acceleration).

    >>> time_scaling(0.5, "quintic")
    (0.5, 1.875)
    """
    if kind not in TIME_SCALINGS:
        raise ValueError(f"unknown time scaling {kind!r}; valid: {', '.join(TIME_SCALINGS)}")
    # At τ = 0 the derivative is the one from the right (the motion is starting); at τ = 1 it
    # is 0, because the motion holds afterwards.
    if tau < 0.0:
        return 0.0, 0.0
    if tau >= 1.0:
        return 1.0, 0.0
    if kind == "linear":
        return tau, 1.0
    if kind == "cubic":
        return smoothstep(tau), 6 * tau - 6 * tau**2
    return minimum_jerk(tau), 30 * tau**2 - 60 * tau**3 + 30 * tau**4


def plane_axes(normal: Sequence[float] | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Orthonormal in-plane axes (u, v) with u × v = n̂ for a plane with normal ``normal``.

    u is the world x axis projected into the plane when possible, else the world y axis, so that
    the xy plane (normal +z) gets u = x, v = y.

    >>> [a.tolist() for a in plane_axes([0, 0, 1])]
    [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]
    """
    n = _vec3(normal, "normal")
    norm = float(np.linalg.norm(n))
    if norm < 1e-12:
        raise ValueError("normal must be a non-zero vector")
    n = n / norm
    for guess in (np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0])):
        u = guess - (guess @ n) * n
        if np.linalg.norm(u) > 1e-6:
            u = u / np.linalg.norm(u)
            return u, np.cross(n, u)
    raise AssertionError("unreachable")  # pragma: no cover


class Trajectory(abc.ABC):
    """A target pose and world twist as a function of time t [s]."""

    #: Time [s] after which the trajectory holds still (``math.inf`` for periodic ones).
    duration: float = math.inf

    @abc.abstractmethod
    def sample(self, t: float) -> TrajectorySample:
        """Pose and world twist at time ``t`` [s]."""

    def position(self, t: float) -> np.ndarray:
        return self.sample(t).position

    def positions(self, times: Sequence[float] | np.ndarray) -> np.ndarray:
        """Target origins at ``times``, len(times)×3 [m]."""
        return np.array([self.sample(float(t)).position for t in times])


class Hold(Trajectory):
    """Stay at one pose: zero twist at all times."""

    def __init__(self, position: Sequence[float], R_world_target: np.ndarray | None = None):
        self.p = _vec3(position, "position")
        self.R = _rotation(R_world_target)
        self.duration = 0.0

    def sample(self, t: float) -> TrajectorySample:
        return _sample(self.R, self.p, np.zeros(3), np.zeros(3))

    def __repr__(self) -> str:
        return f"Hold(position={self.p.tolist()})"


class Circle(Trajectory):
    """A circle in any plane: p(t) = c + r (cos φ u + sin φ v), φ = φ₀ + 2π t / period.

    (u, v) are :func:`plane_axes` of ``normal``; the motion is counter-clockwise about the normal
    (use a negative ``period`` for clockwise). The orientation is held at ``R_world_target``.

    Args:
        center: circle centre [m].
        radius: [m], > 0.
        period: time of one turn [s], non-zero.
        normal: plane normal (default +z: the xy plane).
        phase: φ₀ [rad], where on the circle the motion starts (0: c + r u).
        R_world_target: held orientation (identity by default).
    """

    def __init__(
        self,
        center: Sequence[float],
        radius: float,
        period: float,
        normal: Sequence[float] = (0.0, 0.0, 1.0),
        phase: float = 0.0,
        R_world_target: np.ndarray | None = None,
    ):
        if not (radius > 0 and math.isfinite(radius)):
            raise ValueError(f"radius must be > 0 [m], got {radius!r}")
        if not (math.isfinite(period) and period != 0):
            raise ValueError(f"period must be a non-zero number of seconds, got {period!r}")
        self.c = _vec3(center, "center")
        self.r = float(radius)
        self.period = float(period)
        self.u, self.v = plane_axes(normal)
        self.phase = float(phase)
        self.R = _rotation(R_world_target)

    def sample(self, t: float) -> TrajectorySample:
        rate = 2 * math.pi / self.period  # [rad/s]
        phi = self.phase + rate * t
        p = self.c + self.r * (math.cos(phi) * self.u + math.sin(phi) * self.v)
        v = self.r * rate * (-math.sin(phi) * self.u + math.cos(phi) * self.v)
        return _sample(self.R, p, v, np.zeros(3))

    def __repr__(self) -> str:
        return f"Circle(center={self.c.tolist()}, radius={self.r}, period={self.period})"


class FigureEight(Trajectory):
    """A figure-eight (lemniscate of Gerono) in any plane.

    p(t) = c + a sin φ u + (a/2) sin 2φ v with φ = φ₀ + 2π t / period: it starts at the centre
    (φ₀ = 0), has half-width ``size`` along u and quarter-width ``size``/2 along v.

    Args:
        center: the crossing point [m].
        size: half-width a along u [m], > 0.
        period: time of one full figure [s], non-zero.
        normal: plane normal (default +z).
        phase: φ₀ [rad].
        R_world_target: held orientation.
    """

    def __init__(
        self,
        center: Sequence[float],
        size: float,
        period: float,
        normal: Sequence[float] = (0.0, 0.0, 1.0),
        phase: float = 0.0,
        R_world_target: np.ndarray | None = None,
    ):
        if not (size > 0 and math.isfinite(size)):
            raise ValueError(f"size must be > 0 [m], got {size!r}")
        if not (math.isfinite(period) and period != 0):
            raise ValueError(f"period must be a non-zero number of seconds, got {period!r}")
        self.c = _vec3(center, "center")
        self.a = float(size)
        self.period = float(period)
        self.u, self.v = plane_axes(normal)
        self.phase = float(phase)
        self.R = _rotation(R_world_target)

    def sample(self, t: float) -> TrajectorySample:
        rate = 2 * math.pi / self.period
        phi = self.phase + rate * t
        p = self.c + self.a * (math.sin(phi) * self.u + 0.5 * math.sin(2 * phi) * self.v)
        v = self.a * rate * (math.cos(phi) * self.u + math.cos(2 * phi) * self.v)
        return _sample(self.R, p, v, np.zeros(3))

    def __repr__(self) -> str:
        return f"FigureEight(center={self.c.tolist()}, size={self.a}, period={self.period})"


class Polyline(Trajectory):
    """Straight segments through corner points, each segment time-scaled on its own.

    With ``scaling="linear"`` the speed is constant on each segment and the velocity jumps at
    the corners (the report's square, which tests exactly that); ``"quintic"`` stops at each
    corner. At a corner instant the velocity of the segment that starts there is returned.

    Args:
        points: k ≥ 2 corner positions [m].
        times: k increasing times [s] at the corners, the first one ≥ 0.
        scaling: ``linear``, ``cubic`` or ``quintic`` (see :func:`time_scaling`).
        R_world_target: held orientation.
    """

    def __init__(
        self,
        points: Sequence[Sequence[float]],
        times: Sequence[float],
        scaling: str = "linear",
        R_world_target: np.ndarray | None = None,
    ):
        self.points = np.array([_vec3(p, f"points[{i}]") for i, p in enumerate(points)])
        self.times = np.asarray(times, dtype=float).reshape(-1)
        _check_times(self.times, len(self.points), "points")
        time_scaling(0.5, scaling)  # validates the name
        self.scaling = scaling
        self.R = _rotation(R_world_target)
        self.duration = float(self.times[-1])

    def sample(self, t: float) -> TrajectorySample:
        i, tau, span = _segment(self.times, t)
        if i < 0:
            p = self.points[0] if t < self.times[0] else self.points[-1]
            return _sample(self.R, p, np.zeros(3), np.zeros(3))
        s, ds = time_scaling(tau, self.scaling)
        d = self.points[i + 1] - self.points[i]
        return _sample(self.R, self.points[i] + s * d, d * ds / span, np.zeros(3))

    def __repr__(self) -> str:
        return f"Polyline({len(self.points)} points, {self.scaling})"


def Line(
    start: Sequence[float],
    end: Sequence[float],
    duration: float,
    scaling: str = "linear",
    R_world_target: np.ndarray | None = None,
) -> Polyline:
    """A straight line from ``start`` to ``end`` [m] in ``duration`` [s], then hold."""
    if not (duration > 0 and math.isfinite(duration)):
        raise ValueError(f"duration must be > 0 [s], got {duration!r}")
    return Polyline([start, end], [0.0, duration], scaling, R_world_target)


class ViaPoints(Trajectory):
    """Smooth motion through SE(3) waypoints at given times.

    **Position**: piecewise quintic per axis (scipy's ``BPoly.from_derivatives``: the quintic
    through each segment's end positions, velocities and accelerations). At each waypoint the
    position is met exactly, the acceleration is zero and the velocity is Craig's heuristic: the
    mean of the adjacent segments' average velocities, or zero on an axis where they change sign
    (so the path does not overshoot a turning point); the first and last velocities are zero.
    Velocity and acceleration are therefore continuous everywhere, and a single segment is
    exactly the minimum-jerk motion. ``stop_at_vias=True`` makes every via velocity zero
    instead (rest-to-rest minimum-jerk segments).

    **Orientation**, on SO(3), between consecutive waypoints that give one: R(t) = R_k exp(s(τ)
    log(R_kᵀ R_{k+1})) with the minimum-jerk time scaling s(τ): the geodesic, as scipy's
    ``Slerp`` evaluated at the scaled time. The rotation comes to rest at each orientation key,
    so the angular velocity is continuous (zero there). Waypoints without an orientation
    constrain position only; before the first and after the last orientation key the
    orientation is held (``R_world_target`` if no waypoint gives one).

    Args:
        positions: k ≥ 2 waypoint positions [m].
        times: k increasing waypoint times [s], the first one ≥ 0.
        rotations: per waypoint a 3×3 rotation or ``None``; default all ``None``.
        stop_at_vias: zero velocity at every waypoint.
        R_world_target: orientation held when no waypoint gives one.
    """

    def __init__(
        self,
        positions: Sequence[Sequence[float]],
        times: Sequence[float],
        rotations: Sequence[np.ndarray | None] | None = None,
        stop_at_vias: bool = False,
        R_world_target: np.ndarray | None = None,
    ):
        self.points = np.array([_vec3(p, f"positions[{i}]") for i, p in enumerate(positions)])
        self.times = np.asarray(times, dtype=float).reshape(-1)
        _check_times(self.times, len(self.points), "positions")
        k = len(self.points)
        rotations = [None] * k if rotations is None else list(rotations)
        if len(rotations) != k:
            raise ValueError(f"rotations has {len(rotations)} entries for {k} waypoints")
        self.key_index = [i for i, R in enumerate(rotations) if R is not None]
        self.key_R = [_rotation(rotations[i]) for i in self.key_index]
        self.key_times = self.times[self.key_index] if self.key_index else np.zeros(0)
        self.R = _rotation(R_world_target) if not self.key_R else self.key_R[0]
        # log(R_kᵀ R_{k+1}) per orientation segment, the rotation vector it sweeps [rad]
        self.key_phi = [
            log3(self.key_R[j].T @ self.key_R[j + 1]) for j in range(len(self.key_R) - 1)
        ]
        self.velocities = self._via_velocities(stop_at_vias)
        from scipy.interpolate import BPoly  # here: retargeting imports this module's smoothstep

        self._spline = BPoly.from_derivatives(
            self.times, np.stack([self.points, self.velocities, np.zeros_like(self.points)], 1)
        )
        self._dspline = self._spline.derivative()
        self.duration = float(self.times[-1])

    def _via_velocities(self, stop: bool) -> np.ndarray:
        vel = np.zeros_like(self.points)
        if stop:
            return vel
        slopes = np.diff(self.points, axis=0) / np.diff(self.times)[:, None]
        for i in range(1, len(self.points) - 1):
            before, after = slopes[i - 1], slopes[i]
            same_sign = before * after > 0
            vel[i] = np.where(same_sign, 0.5 * (before + after), 0.0)
        return vel

    def sample(self, t: float) -> TrajectorySample:
        p, v = self._position(t)
        R, w = self._orientation(t)
        return _sample(R, p, v, w)

    def _position(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        if t < self.times[0] or t >= self.times[-1]:  # held before and after
            p = self.points[0] if t < self.times[0] else self.points[-1]
            return p.copy(), np.zeros(3)
        return self._spline(t), self._dspline(t)

    def _orientation(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        if len(self.key_R) < 2:
            return self.R, np.zeros(3)
        j, tau, h = _segment(self.key_times, t)
        if j < 0:
            R = self.key_R[0] if t < self.key_times[0] else self.key_R[-1]
            return R, np.zeros(3)
        s, ds = time_scaling(tau, "quintic")
        phi = self.key_phi[j]
        # The geodesic (scipy's Slerp at the scaled time gives the same rotation, tested, at
        # about 10× the cost per sample through its array-API layer).
        R = self.key_R[j] @ exp3(s * phi)
        # d/dt R_k exp(s φ̂) = R [φ ṡ]^ (body frame); φ is fixed by exp(sφ̂), so ω_world = R_k φ ṡ.
        return R, self.key_R[j] @ phi * (ds / h)

    def __repr__(self) -> str:
        return f"ViaPoints({len(self.points)} waypoints, {len(self.key_R)} orientation keys)"


class Anchored(Trajectory):
    """A trajectory expressed relative to an anchor pose ``T_world_anchor``.

    The inner trajectory's position is an offset in **world axes** from the anchor's origin and
    its rotation is applied on top of the anchor's, in world axes:
    p = p_anchor + p_inner, R = R_inner R_anchor. Twists are unchanged (world frame). With the
    anchor at a frame's current pose, ``Anchored(Circle((0, -0.25, 0), 0.25, 10, phase=pi/2),
    T)`` draws a 0.5 m circle starting where the frame stands.
    """

    def __init__(self, inner: Trajectory, T_world_anchor: np.ndarray):
        T = np.asarray(T_world_anchor, dtype=float)
        if T.shape != (4, 4):
            raise ValueError("T_world_anchor must be 4x4")
        self.inner = inner
        self.T_world_anchor = T
        self.duration = inner.duration

    def sample(self, t: float) -> TrajectorySample:
        s = self.inner.sample(t)
        p = self.T_world_anchor[:3, 3] + s.position
        R = s.rotation @ self.T_world_anchor[:3, :3]
        return _sample(R, p, s.linear_velocity, s.angular_velocity)

    def __repr__(self) -> str:
        return f"Anchored({self.inner!r}, at={self.T_world_anchor[:3, 3].tolist()})"


def _check_times(times: np.ndarray, k: int, what: str) -> None:
    if k < 2:
        raise ValueError(f"{what} needs at least 2 entries, got {k}")
    if times.shape != (k,):
        raise ValueError(f"times has {times.shape[0]} entries for {k} {what}")
    if not np.all(np.isfinite(times)) or times[0] < 0 or np.any(np.diff(times) <= 0):
        raise ValueError(f"times must be finite, >= 0 and strictly increasing, got {times}")


def _segment(times: np.ndarray, t: float) -> tuple[int, float, float]:
    """Segment index i with times[i] <= t < times[i+1], τ in [0, 1) and its span [s].

    Returns i = -1 outside [times[0], times[-1]); the last instant counts as outside (hold).
    """
    if t < times[0] or t >= times[-1]:
        return -1, 0.0, 1.0
    i = int(np.searchsorted(times, t, side="right")) - 1
    span = float(times[i + 1] - times[i])
    return i, (t - float(times[i])) / span, span


# ---------------------------------------------------------------------- the report's 2R paths
def report_circle() -> Circle:
    """The report's circle: centre (2.5, 2.5), radius 1/√2 [m], one turn in 20 s, in z = 0."""
    return Circle((2.5, 2.5, 0.0), 1 / math.sqrt(2), 20.0)


def report_line() -> Polyline:
    """The report's line (2, 2) → (3, 3) at constant speed, reaching (3, 3) at t = 20 s."""
    return Line((2.0, 2.0, 0.0), (3.0, 3.0, 0.0), 20.0)


def report_square() -> Polyline:
    """The report's square (2, 2) → (3, 2) → (3, 3) → (2, 3) → (2, 2), 5 s per side."""
    corners = [(2, 2, 0), (3, 2, 0), (3, 3, 0), (2, 3, 0), (2, 2, 0)]
    return Polyline(corners, [0.0, 5.0, 10.0, 15.0, 20.0])
