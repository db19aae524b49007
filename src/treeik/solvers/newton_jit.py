"""The POE loop compiled with Numba, loaded on first use.

:func:`treeik.solvers._newton_kernels.loop` is the only source of every POE method; this module
names it and the functions it calls (:data:`treeik.poe.kernels.JITABLE`,
:data:`treeik.solvers._newton_kernels.JITABLE`) as one :class:`~treeik.solvers.jit.LazyKernel`,
so the compiled loop and the plain-Python loop run the same functions. The policy (Numba
imported on first need, a Python budget in auto mode, the disk-cache stamp, ``TREEIK_NO_JIT``)
is :mod:`treeik.solvers.jit`'s. The loop has one entry point called with one fixed signature,
so a process loads one cache entry; the first process after an install compiles it (one to two
minutes on 2 busy cores), which ``make`` does while setting up. Without Numba the Python loop
runs the same iterates, 100–1000 times slower.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from treeik.poe import kernels as poe_kernels
from treeik.solvers import _newton_kernels, policy
from treeik.solvers._newton_kernels import (  # noqa: F401 - re-exported for the solvers
    ACTIVE_SET_ROUNDS,
    BROYDEN,
    CONVERGED,
    ITERATION_LIMIT,
    LM,
    NEWTON,
    NO_PROGRESS,
    NOT_FINITE,
    SATURATED,
    STALLED,
)
from treeik.solvers.jit import (  # noqa: F401 - re-exported: the solvers ask here
    PYTHON_BUDGET_S,
    LazyKernel,
    available,
    unavailable_reason,
)

#: Message of a loop that stopped on an overflowed error.
NOT_FINITE_MESSAGE = "overflow: a target lies too far away for floating point"

#: The POE loop: one entry point, the kernels of treeik.poe and of the solvers it calls.
KERNEL = LazyKernel(
    [_newton_kernels.loop],
    poe_kernels.JITABLE + _newton_kernels.JITABLE,
    [_newton_kernels, poe_kernels, policy],
)


def loop(jit: bool | None) -> Callable[..., Any]:
    """The POE loop to run next: compiled or plain Python (see :meth:`LazyKernel.select`).

    Both take the arguments of :func:`treeik.solvers._newton_kernels.loop`. A short-lived
    process (one ``treeik solve``) thus never pays for loading Numba, and a long one loses at
    most the budget (plus the descent under way) before it switches.
    """
    return KERNEL.select(jit)


def is_compiled(fn: Callable[..., Any]) -> bool:
    """True if ``fn`` (from :func:`loop`) is the compiled loop, False for the Python one."""
    return KERNEL.is_compiled(fn)


def loaded() -> bool:
    """True once this process has loaded (or compiled) the compiled loop."""
    return KERNEL.loaded()


def warm_up() -> bool:
    """Compile (or load from the disk cache) the loop now; False if it is unavailable.

    ``make`` runs this once after installing, so that the first POE solve does not wait for
    the compiler. Every method runs in the one loop, so one solve compiles all of them.
    """
    if not available():
        return False
    from treeik.model import load_model
    from treeik.solvers.base import make_target
    from treeik.solvers.newton import PoeSolver

    model = load_model("planar_2r")
    PoeSolver(model, jit=True).solve([make_target("tool", [1.0, 1.0, 0.0])])
    return True
