"""The POE loop compiled with Numba: one entry point, loaded on first use.

:func:`treeik.solvers._newton_kernels.loop` is the only source of every POE method. This
module compiles it with ``numba.njit(cache=True)``, after registering each function it calls
(:data:`treeik.poe.kernels.JITABLE`, :data:`treeik.solvers._newton_kernels.JITABLE`) with
``numba.extending.register_jitable``, so the compiled loop and the plain-Python loop run the
same functions: the dispatcher's ``py_func`` *is* ``_newton_kernels.loop``.

Numba is imported only when a compiled loop is first needed — building a solver does not import
it, and by default (see :func:`loop`) a process runs the Python loop for its first quarter
second of POE work — and the loop has one entry point called with one fixed signature, so a
process loads one cache entry. That load is mostly Numba building its typing and lowering
registries, which no cache skips. The kernel is compiled once per install and cached on disk
(``cache=True``): only the first process after an install pays the compile (one to two minutes
on 2 busy cores); ``make`` does it while setting up. Numba keys its cache on the entry point's
own file only, so the cache stamp here covers the contents of every kernel source file.
Without Numba, or with ``TREEIK_NO_JIT=1`` in the environment, :func:`available` is False and
the plain-Python loop runs (the same iterates, 100–1000 times slower).
"""

from __future__ import annotations

import hashlib
import importlib.util
import os
import time
from collections.abc import Callable
from typing import Any

from treeik.solvers import _newton_kernels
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

#: Message of a loop that stopped on an overflowed error.
NOT_FINITE_MESSAGE = "overflow: a target lies too far away for floating point"

#: Seconds of Python loop a process runs before auto mode loads the compiled loop. Loading it
#: (importing Numba, which then builds its typing and lowering registries: no cache skips that)
#: takes 0.2–0.3 s on an idle 2-core machine, about as long as this budget; the Python loop
#: takes ~1 ms per update on the seed tree, so a one-off solve finishes well inside it.
PYTHON_BUDGET_S = 0.25

_dispatcher: Any = None
_reason: str | None = None
_python_seconds = 0.0


def available() -> bool:
    """True when the compiled loop can run (Numba installed, not disabled); imports no Numba."""
    return unavailable_reason() == ""


def unavailable_reason() -> str:
    """Why :func:`available` is False ('' when it is True)."""
    global _reason
    if _reason is None:
        if os.environ.get("TREEIK_NO_JIT", "") not in ("", "0"):
            _reason = "disabled by TREEIK_NO_JIT"
        elif importlib.util.find_spec("numba") is None:
            _reason = "numba is not installed"
        else:
            _reason = ""
    return _reason


def loop(jit: bool | None) -> Callable[..., Any]:
    """The POE loop to run next: the compiled dispatcher or the plain-Python function.

    Both take the arguments of :func:`treeik.solvers._newton_kernels.loop`. ``jit=False`` (or
    no Numba): always Python. ``jit=True``: compiled (loaded now if need be). ``jit=None``
    (auto): compiled once it is loaded in this process; until then Python, as long as this
    process has spent less than :data:`PYTHON_BUDGET_S` in the Python loop. A short-lived
    process (one ``treeik solve``) thus never pays for loading Numba, and a long one loses at
    most the budget (plus the descent under way) before it switches.
    """
    if jit is False or not available():
        return _newton_kernels.loop
    if _dispatcher is not None:
        return _dispatcher
    if jit is None and _python_seconds < PYTHON_BUDGET_S:
        return _timed_python_loop
    return _compile()


def is_compiled(fn: Callable[..., Any]) -> bool:
    """True if ``fn`` (from :func:`loop`) is the compiled loop, False for the Python one."""
    return fn is _dispatcher and fn is not None


def loaded() -> bool:
    """True once this process has loaded (or compiled) the compiled loop."""
    return _dispatcher is not None


def _timed_python_loop(*args: Any) -> Any:
    """The plain-Python loop, its time counted against :data:`PYTHON_BUDGET_S`."""
    global _python_seconds
    start = time.perf_counter()
    try:
        return _newton_kernels.loop(*args)
    finally:
        _python_seconds += time.perf_counter() - start


def _compile() -> Any:
    """Register the kernels with Numba and wrap the loop (compiled or loaded at its first call)."""
    global _dispatcher
    import numba
    from numba.extending import register_jitable

    from treeik.poe import kernels as poe_kernels
    from treeik.solvers import policy

    for fn in poe_kernels.JITABLE + _newton_kernels.JITABLE:
        register_jitable(fn)
    dispatcher = numba.njit(cache=True, nogil=True)(_newton_kernels.loop)
    # Numba's cache is stale when the entry point's file changes, not when a function it calls
    # changes elsewhere: stamp it with the contents of every kernel source file.
    digest = hashlib.sha256()
    for module in (_newton_kernels, poe_kernels, policy):
        with open(module.__file__, "rb") as f:
            digest.update(f.read())
    stamp = digest.hexdigest()
    cache_file = getattr(getattr(dispatcher, "_cache", None), "_cache_file", None)
    if cache_file is not None and hasattr(cache_file, "_source_stamp"):
        cache_file._source_stamp = stamp
    _dispatcher = dispatcher
    return dispatcher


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
