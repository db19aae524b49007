"""The POE loop compiled with Numba, loaded on first use.

:func:`treeik.solvers._newton_kernels.loop` is the only source of every POE method; this module
names it and the functions it calls (:data:`treeik.poe.kernels.JITABLE`,
:data:`treeik.solvers._newton_kernels.JITABLE`) as one :class:`~treeik.solvers.jit.LazyKernel`,
so the compiled loop and the plain-Python loop run the same functions. The policy (Numba
imported on first need, a Python budget in auto mode, the disk-cache stamp, ``TREEIK_NO_JIT``)
is :mod:`treeik.solvers.jit`'s. The loop has one entry point called with one fixed signature,
so a process loads one cache entry; the first process after an install compiles it (one to two
minutes on 2 busy cores), which ``make`` does while setting up. ``make`` then builds the loop
ahead of time as well (:func:`build_ahead`, :mod:`treeik.solvers.aot`): in auto mode a new
process runs it compiled from its first call without importing Numba, which a damped descent
(thousands of iterations) needs to answer a one-off ``treeik solve`` in well under a second.
Without Numba the Python loop runs the same iterates, 100–1000 times slower.
"""

from __future__ import annotations

import inspect
import math
from collections.abc import Callable
from typing import Any

from treeik.poe import kernels as poe_kernels
from treeik.solvers import _newton_kernels, _newton_kernels_lm, _newton_kernels_lstsq, policy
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

#: Seconds of one iteration of the Python loop: 1-3 ms on the 9-joint seed tree on this 2-core
#: machine (more on larger trees, where the budget then switches after the first descent).
PYTHON_ITERATION_S = 2e-3

#: Error reduction a damped descent is assumed to need (start error over tolerance).
_DAMPED_REDUCTION = 1e4

_ARG = {name: i for i, name in enumerate(inspect.signature(_newton_kernels.loop).parameters)}


def expected_iterations(method: int, step_size: float) -> float:
    """Iterations a descent of ``method`` typically takes. ``damped`` (NEWTON with a step
    factor λ < 1) shrinks the error by 1 − λ per iteration: ln(10⁴)/−ln(1 − λ) iterations
    (921 at the default λ = 0.01; 1,850-3,300 measured on the seed tree); the others converge
    quadratically or superlinearly in a few tens. The method's length, not this call's
    ``max_iter``, decides: a process that runs a damped descent once runs it again."""
    if method == NEWTON and step_size < 1.0:
        return math.log(_DAMPED_REDUCTION) / -math.log1p(-step_size)
    return 30.0


def _python_estimate(*args: Any) -> float:
    """Expected Python seconds of one loop call (its arguments as :func:`loop` takes them)."""
    method, step = int(args[_ARG["method"]]), float(args[_ARG["step_size"]])
    return expected_iterations(method, step) * PYTHON_ITERATION_S


#: The POE loop: one entry point, the kernels of treeik.poe and of the solvers it calls. In
#: auto mode its ahead-of-time build runs from the first call when there is one; otherwise a
#: descent expected to run past the Python budget (damped at a small step) waits for Numba to
#: load the compiled loop instead: 0.6-1.3 s of CPU against seconds of Python.
KERNEL = LazyKernel(
    [_newton_kernels.loop],
    poe_kernels.JITABLE + _newton_kernels.JITABLE,
    [_newton_kernels, _newton_kernels_lstsq, _newton_kernels_lm, poe_kernels, policy],
    python_estimate=_python_estimate,
    ahead="poe_loop",
    label="the POE loop",
    compile_time="one to two minutes",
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
    """Load the loop now, the one auto mode's solves then run (``treeik solve``'s): its
    ahead-of-time build when there is one for the current sources (Numba not imported), else
    the JIT's, compiled or loaded from the disk cache; False if it is unavailable.

    ``make`` runs this once after installing, so that the first POE solve does not wait for
    the compiler (and :func:`build_ahead` for the JIT's signatures). Every method runs in the
    one loop, so one solve compiles all of them. Loading the JIT here when a build exists
    would make every later auto-mode solve of the process (a bench section's) run the JIT's
    loop instead of the build a one-off command runs.
    """
    if not available():
        return False
    from treeik.model import load_model
    from treeik.solvers.base import make_target
    from treeik.solvers.newton import PoeSolver

    built = KERNEL.compiled is None and KERNEL.load_ahead() is not None
    model = load_model("planar_2r")
    PoeSolver(model, jit=None if built else True).solve([make_target("tool", [1.0, 1.0, 0.0])])
    return True


def build_ahead() -> str:
    """Compile the loop with Numba (:func:`warm_up`), then build it ahead of time from that
    signature (1-2 minutes on 2 cores, once per change of the kernel sources; a C compiler is
    needed). One line saying what was done, or why not (the JIT then serves every mode)."""
    return KERNEL.build_ahead(warm_up)
