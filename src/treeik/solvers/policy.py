"""When a static solve gives up on its basin: the restart and stall policy of the solvers.

A static solve *stalls* when its weighted cost ‖e‖² has fallen by less than ``stall_drop``
(a share, 1% by default) over the last ``stall_window`` iterations; a stalled solve restarts
from a random in-limit configuration (the POE solvers redraw only the joints of the frames they
did not reach: :class:`~treeik.solvers.newton.PoeSolver`), at most ``restarts`` times, the
random starts drawn from ``numpy.random.default_rng(seed)`` afresh on every solve (results
repeat).

:class:`RestartPolicy` holds the settings (one set of defaults for every solver);
:class:`StallDetector` is the stall test for a loop written in plain Python, one
:meth:`~StallDetector.update` per iteration. The test itself is :func:`stall_update` on a ring
of the last ``stall_window + 1`` costs: the compiled POE loop calls that same function.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from treeik.errors import SolverError

#: Largest iteration limit a static solve accepts: past it a solve would run for hours, and a
#: recorded history would not fit in memory (the CLI and scenario files bound it too).
MAX_ITERATIONS = 1_000_000
DEFAULT_TOL_POS = 1e-6  # [m], a static solve's default tolerances (every solver)
DEFAULT_TOL_ROT = 1e-6  # [rad]

# The defaults, measured on the seed tree (3 full poses = FK of random in-limit
# configurations, 200 problems, from home and from random starts): with 100 restarts and a
# window of 8, poe, poe-lm and poe-broyden solve 200 of 200 from both starts, and a stalled
# poe / poe-lm descent is left sooner than with the window of 20 (worst case 361 / 268
# iterations instead of 581 / 356); with 20 restarts and a window of 20 (the POE solvers'
# former defaults) poe solved 199 of 200. They are also the QP solver's own settings.
# 200 restarts rather than 100: on the bench's 24-joint, 3-frame tree (each branch has just the
# 6 joints of its 6-D pose) poe-lm solved 995 of 1,000 targets from home with 100 and 999 with
# 200 (the four it gained converged after 106-121 restarts); the median is unchanged (1.1 ms),
# a solve that cannot succeed (a target out of reach) takes twice as long: 24 instead of 13 ms
# on the seed tree, 41 instead of 23 ms on the bundled humanoid.
#: Default restarts of a static solve that stalls [-].
DEFAULT_RESTARTS = 200
#: Default number of iterations over which the cost must fall by ``stall_drop`` [-].
DEFAULT_STALL_WINDOW = 8
#: Default share by which the cost must fall over the window [-].
DEFAULT_STALL_DROP = 0.01


def stall_update(ring: np.ndarray, count: int, cost: float, drop: float) -> bool:
    """Record the ``count``-th cost (0-based) of a solve; True once it has stalled.

    ``ring`` holds the last ``window + 1`` costs (its length fixes the window); the solve has
    stalled when ``cost`` [cost²] exceeds (1 − drop) × the cost ``window`` iterations earlier.
    A ring of length 1 (window 0) never stalls. Written in the subset of Python that Numba
    compiles: the compiled POE loop calls this function.
    """
    size = ring.shape[0]
    ring[count % size] = cost
    window = size - 1
    return window > 0 and count >= window and cost > (1.0 - drop) * ring[(count + 1) % size]


@dataclass(frozen=True)
class RestartPolicy:
    """Restart and stall settings of a static solve.

    Args:
        restarts: random restarts allowed after a stall [-]; 0 gives the textbook method.
        stall_window: iterations over which the cost must fall by ``stall_drop`` [-]; 0 turns
            the stall test off (and with it the restarts).
        stall_drop: share by which the cost must fall over the window [-], in [0, 1).
        seed: seed of the restart configurations, reset on every solve.
    """

    restarts: int = DEFAULT_RESTARTS
    stall_window: int = DEFAULT_STALL_WINDOW
    stall_drop: float = DEFAULT_STALL_DROP
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("restarts", "stall_window", "seed"):
            val = getattr(self, name)
            if not (isinstance(val, int | np.integer) and not isinstance(val, bool) and val >= 0):
                raise SolverError(f"{name} must be an integer >= 0, got {val!r}")
            object.__setattr__(self, name, int(val))
        d = self.stall_drop
        if not (
            isinstance(d, int | float) and not isinstance(d, bool) and math.isfinite(d)
        ) or not (0.0 <= d < 1.0):
            raise SolverError(f"stall_drop must be a number in [0, 1), got {d!r}")
        object.__setattr__(self, "stall_drop", float(d))

    def detector(self) -> StallDetector:
        """A fresh stall test for one descent."""
        return StallDetector(self.stall_window, self.stall_drop)

    def rng(self) -> np.random.Generator:
        """The generator of one solve's restart configurations."""
        return np.random.default_rng(self.seed)

    def stall_message(self) -> str:
        """Why a descent that :class:`StallDetector` stopped was stopped."""
        return (
            f"stalled: error fell by < {100 * self.stall_drop:g}% over "
            f"{self.stall_window} iterations"
        )


class PolicyOwner:
    """A solver whose restart settings are its ``policy``'s (one copy of them, read-only)."""

    policy: RestartPolicy

    @property
    def restarts(self) -> int:
        """Random restarts of a stalled static solve (``policy.restarts``)."""
        return self.policy.restarts

    @property
    def stall_window(self) -> int:
        """Iterations of the stall test (``policy.stall_window``)."""
        return self.policy.stall_window

    @property
    def seed(self) -> int:
        """Seed of the restart configurations (``policy.seed``)."""
        return self.policy.seed


@dataclass
class StallDetector:
    """The stall test of one descent, for a loop in plain Python.

    >>> d = StallDetector(window=2, drop=0.01)
    >>> [d.update(c) for c in (4.0, 2.0, 1.0, 0.999, 0.998)]
    [False, False, False, False, True]
    """

    window: int
    drop: float = DEFAULT_STALL_DROP
    count: int = 0
    _ring: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        self._ring = np.zeros(self.window + 1)

    def update(self, cost: float) -> bool:
        """Record this iteration's weighted cost [cost²]; True when the descent has stalled."""
        out = bool(stall_update(self._ring, self.count, cost, self.drop))
        self.count += 1
        return out

    def reset(self) -> None:
        """Forget the costs seen so far (after a restart, or a change of the problem)."""
        self.count = 0
