"""The QP's per-tick assembly compiled with Numba: one entry point, loaded on first use.

:func:`treeik.solvers._qp_kernels.assemble` is the only source of the QP's batched terms. This
module compiles it with ``numba.njit(cache=True)`` after registering the functions it calls
(:data:`treeik.solvers._qp_kernels.JITABLE`) with ``register_jitable``, so the compiled and the
plain-Python assembly run the same functions. The policy is the POE loop's
(:mod:`treeik.solvers.newton_jit`): Numba is imported only when the compiled assembly is first
needed, and in auto mode a process runs the Python assembly for its first
:data:`PYTHON_BUDGET_S` of QP work, so a one-off ``treeik solve`` never pays for loading Numba
and a control loop switches to the compiled code within a fraction of a second. The cache is
stamped with the kernel file's contents; ``TREEIK_NO_JIT=1`` keeps the Python assembly.
"""

from __future__ import annotations

import hashlib
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from treeik.solvers import _qp_kernels
from treeik.solvers.newton_jit import available

#: Seconds of Python assembly a process runs before auto mode loads the compiled one.
PYTHON_BUDGET_S = 0.25

_dispatcher: Any = None
_holders: Any = None
_python_seconds = 0.0


def assembler(jit: bool | None) -> Callable[..., Any]:
    """The assembly to run next (arguments of :func:`~treeik.solvers._qp_kernels.assemble`).

    ``jit=False`` (or no Numba): Python. ``jit=True``: compiled (loaded now if need be).
    ``jit=None`` (auto): compiled once loaded in this process; until then Python, while this
    process has spent less than :data:`PYTHON_BUDGET_S` in it.
    """
    if jit is False or not available():
        return _qp_kernels.assemble
    if _dispatcher is not None:
        return _dispatcher
    if jit is None and _python_seconds < PYTHON_BUDGET_S:
        return _timed_python
    return _compile()


def box_holders(jit: bool | None) -> tuple[Callable[..., Any], Callable[..., Any]] | None:
    """Compiled :func:`~treeik.solvers._qp_kernels.hold_bounds` and
    :func:`~treeik.solvers._qp_kernels.held_bounds_optimal`, once the compiled assembly is
    loaded (None before, and with ``jit=False``: their loops in Python would cost more than
    the daqp work they save)."""
    if jit is False or _dispatcher is None:
        return None
    return _holders


def is_compiled(fn: Callable[..., Any]) -> bool:
    """True if ``fn`` (from :func:`assembler`) is the compiled assembly."""
    return fn is _dispatcher and fn is not None


def _timed_python(*args: Any) -> Any:
    global _python_seconds
    start = time.perf_counter()
    try:
        return _qp_kernels.assemble(*args)
    finally:
        _python_seconds += time.perf_counter() - start


def _compile() -> Any:
    global _dispatcher, _holders
    import numba
    from numba.extending import register_jitable

    for fn in _qp_kernels.JITABLE:
        register_jitable(fn)
    with open(_qp_kernels.__file__, "rb") as f:
        stamp = hashlib.sha256(f.read()).hexdigest()
    compiled = []
    for fn in (_qp_kernels.assemble, _qp_kernels.hold_bounds, _qp_kernels.held_bounds_optimal):
        dispatcher = numba.njit(cache=True, nogil=True)(fn)
        cache_file = getattr(getattr(dispatcher, "_cache", None), "_cache_file", None)
        if cache_file is not None and hasattr(cache_file, "_source_stamp"):
            cache_file._source_stamp = stamp
        compiled.append(dispatcher)
    _dispatcher = compiled[0]
    _holders = (compiled[1], compiled[2])
    return _dispatcher


def warm_up() -> bool:
    """Compile (or load from the disk cache) the assembly now; False if it is unavailable.

    ``make`` runs this once after installing, so that the first long QP run does not wait for
    the compiler (about half a minute on 2 busy cores).
    """
    if not available():
        return False
    from treeik.model import load_model
    from treeik.solvers.base import make_target
    from treeik.solvers.qp import QPSolver

    model = load_model("planar_2r")
    solver = QPSolver(model, jit=True)
    q = model.home_q()
    for _ in range(3):  # the second tick onward also compiles the held-bounds path
        q = solver.step(q, [make_target("tool", [1.5, 1.0, 0.0])])
    holders = box_holders(True)
    if holders is not None:  # compile them even if no bound was active in those ticks
        H, c, G = np.eye(1), np.zeros(1), np.zeros((0, 1))
        flags = np.ones(1, dtype=np.intc)
        out = holders[0](H, c, G, -np.ones(1), np.ones(1), np.zeros(0), np.zeros(0), flags)
        lam = np.zeros(0)
        holders[1](H, c, G, out[5], lam, out[6], flags, flags, flags.copy())
    return True
