"""The POE Newton loop of :mod:`treeik.solvers.newton`, compiled with Numba.

The same iteration as :func:`treeik.solvers.newton._iterate` for ``newton`` and ``damped``
(λ·J⁺·V_s steps on the stacked space Jacobian, the small active set at joint limits, clamping,
wrapping of unlimited hinges, the stall window), written as plain loops over joints, goals and
the 3×3 / 4×4 entries. On arrays this small NumPy spends its time in call overhead, not in
arithmetic (about 1 µs per call, ~80 calls per update); compiled loops take a few µs per update.
The NumPy loop stays the reference: ``tests/test_solver_newton.py`` checks that both give the
same iterates.

The kernel is compiled on first use and cached on disk (``cache=True``), so only the first
process after an install pays the compile time (10–15 s on 2 cores). Without Numba, or with
``TREEIK_NO_JIT=1`` in the environment, :func:`available` is False and the NumPy loop runs.
"""

from __future__ import annotations

import os
from typing import Any

import numpy as np

# Status codes of :func:`newton_loop`.
CONVERGED, ITERATION_LIMIT, NO_PROGRESS, STALLED, NOT_FINITE = 0, 1, 2, 3, 4
#: Message of a loop that stopped on an overflowed error (both loops say the same).
NOT_FINITE_MESSAGE = "overflow: a target lies too far away for floating point"

#: Re-solves per step without the joints it pushes past a limit they sit on (both loops).
ACTIVE_SET_ROUNDS = 3

_kernel: Any = None
_reason = ""


def available() -> bool:
    """True when the compiled loop can run (Numba importable, not disabled)."""
    return _load() is not None


def unavailable_reason() -> str:
    """Why :func:`available` is False ('' when it is True)."""
    _load()
    return _reason


def _load() -> Any:
    global _kernel, _reason
    if _kernel is not None or _reason:
        return _kernel
    if os.environ.get("TREEIK_NO_JIT", "") not in ("", "0"):
        _reason = "disabled by TREEIK_NO_JIT"
        return None
    try:
        from treeik.solvers import _newton_kernels
    except ImportError as exc:
        _reason = f"numba is not installed ({exc})"
        return None
    _kernel = _newton_kernels.loop
    return _kernel


def newton_loop(*args: Any) -> tuple[np.ndarray, int, int, np.ndarray, np.ndarray]:
    """Run the compiled loop (arguments: ``treeik.solvers._newton_kernels.loop``)."""
    kernel = _load()
    if kernel is None:
        raise RuntimeError(f"the compiled POE loop is unavailable: {_reason}")
    return kernel(*args)


def warm_up() -> bool:
    """Compile (or load from the disk cache) the loop now; False if it is unavailable.

    ``make`` runs this once after installing, so that the first POE solve does not wait for
    the compiler.
    """
    if not available():
        return False
    from treeik.model import load_model
    from treeik.solvers.base import make_target
    from treeik.solvers.newton import PoeSolver

    model = load_model("planar_2r")
    PoeSolver(model, jit=True).solve([make_target("tool", [1.0, 1.0, 0.0])])
    return True
