"""The QP's per-tick assembly compiled with Numba, loaded on first use.

:mod:`treeik.solvers._qp_kernels` and :mod:`treeik.solvers._qp_kernels_directions` are the only
source of the QP's hot terms; this module names its frames term
(:func:`~treeik.solvers._qp_kernels.frame_objective`), the functions it calls
(:data:`treeik.solvers._qp_kernels.JITABLE`), the daqp backend's two held-bounds helpers, the
joint boxes (:func:`~treeik.solvers._qp_kernels.joint_boxes`) and the segment directions
(:func:`~treeik.solvers._qp_kernels_directions.direction_objective`) as one
:class:`~treeik.solvers.jit.LazyKernel`. The
policy (Numba imported on first need, a Python budget in auto mode, the cache stamp,
``TREEIK_NO_JIT``) is :mod:`treeik.solvers.jit`'s, the same as the POE loop's. The first
compile after an install (15-30 s on 2 cores) runs, in auto mode, in a background thread while
the assembly keeps running in Python, after one line on stderr; ``make`` (or :func:`warm_up`,
once) does it ahead. ``make`` also builds the five entry points ahead of time
(:func:`build_ahead`, :mod:`treeik.solvers.aot`): in auto mode a new process then runs them
from its first tick without importing Numba (and the collision kernels' build with them).
"""

from __future__ import annotations

import inspect
from collections.abc import Callable
from typing import Any

import numpy as np

from treeik.solvers import _qp_kernels, _qp_kernels_directions
from treeik.solvers.jit import LazyKernel, available

#: The frames term's parameters by name: their positions in a call of it.
_FRAME_ARG = {
    name: i for i, name in enumerate(inspect.signature(_qp_kernels.frame_objective).parameters)
}
#: The MjData arrays and model topology the segment-direction term shares with the frames term,
#: in the direction term's order.
_SHARED = (
    "site_xpos", "xpos", "geom_xpos", "cdof", "subtree_com",
    "body_rootid", "body_dofnum", "body_dofadr", "body_parentid", "dof_parentid",
)  # fmt: skip


def _compile_all(args: tuple[Any, ...], dispatchers: tuple[Any, ...]) -> None:
    """Compile the frames term for the types of ``args`` (a call of it), the two helpers for
    the daqp backend's and the joint boxes, without running the term on the caller's buffers."""
    import numba

    dispatchers[0].compile(tuple(numba.typeof(a) for a in args))
    _call_holders(dispatchers[1], dispatchers[2])
    _call_boxes(dispatchers[3])
    shared = tuple(args[_FRAME_ARG[name]] for name in _SHARED)
    _call_directions(dispatchers[4], shared, args[_FRAME_ARG["c"]].size)


def _call_holders(hold: Callable[..., Any], optimal: Callable[..., Any]) -> None:
    """One call of each held-bounds helper on a one-variable QP (of the backend's types)."""
    H, c, G = np.eye(1), np.zeros(1), np.zeros((0, 1))
    flags = np.ones(1, dtype=np.intc)
    x, free = np.zeros(1), np.zeros(1, dtype=np.int64)
    n = hold(
        H, c, G, -np.ones(1), np.ones(1), np.zeros(0), np.zeros(0), flags, np.zeros(4), x, free
    )
    optimal(H, c, G, x, np.zeros(0), free[:n], flags, flags, flags.copy(), np.zeros(n))


def _call_boxes(boxes: Callable[..., Any]) -> None:
    """One call of the joint boxes on one DoF (of the boxes term's types)."""
    one, adr = np.zeros(1), np.zeros(1, dtype=np.int64)
    boxes(one, np.ones(1), -np.ones(1), np.ones(1), adr, 0.95, -np.ones(1), np.ones(1))


def _call_directions(directions: Callable[..., Any], arrays: tuple[Any, ...], nv: int) -> None:
    """One call of the segment-direction term on one point of body 0 and a weightless segment
    (of the term's types), given a frame term call's MjData and topology arrays."""
    one, pair = np.zeros(1, dtype=np.int64), np.zeros((1, 2), dtype=np.int64)
    directions(one, one, one, pair, np.zeros((1, 7)), pair, np.zeros(1), 1.0, *arrays,
               np.zeros((nv, nv)), np.zeros(nv))  # fmt: skip


#: The frames term, the two held-bounds helpers of the daqp backend, the joint boxes and the
#: segment-direction term, compiled together (in auto mode, the first time, in a background thread).
KERNEL = LazyKernel(
    [
        _qp_kernels.frame_objective,
        _qp_kernels.hold_bounds,
        _qp_kernels.held_bounds_optimal,
        _qp_kernels.joint_boxes,
        _qp_kernels_directions.direction_objective,
    ],
    _qp_kernels.JITABLE,
    [_qp_kernels, _qp_kernels_directions],
    ahead="qp_assembly",
    label="the QP assembly",
    compile_time="~15-30 s",
    background=_compile_all,
)


def assembler(jit: bool | None) -> Callable[..., Any]:
    """The frames term to run next (arguments of
    :func:`~treeik.solvers._qp_kernels.frame_objective`; compiled or plain Python, see
    :meth:`~treeik.solvers.jit.LazyKernel.select`)."""
    return KERNEL.select(jit)


def boxer(jit: bool | None) -> Callable[..., Any]:
    """:func:`~treeik.solvers._qp_kernels.joint_boxes`, compiled once the frames term is
    loaded compiled (by the JIT, or in auto mode ahead of time), plain Python before (and
    with ``jit=False``)."""
    compiled = KERNEL.running(jit)
    return _qp_kernels.joint_boxes if compiled is None else compiled[3]


def directions(jit: bool | None) -> Callable[..., Any]:
    """:func:`~treeik.solvers._qp_kernels_directions.direction_objective`: compiled with
    ``jit=True`` (loaded now if need be), in auto mode once the frames term is loaded compiled;
    plain Python before (and with ``jit=False``)."""
    compiled = KERNEL.compile() if jit is True and available() else KERNEL.running(jit)
    return _qp_kernels_directions.direction_objective if compiled is None else compiled[4]


def box_holders(jit: bool | None) -> tuple[Callable[..., Any], Callable[..., Any]]:
    """:func:`~treeik.solvers._qp_kernels.hold_bounds` and
    :func:`~treeik.solvers._qp_kernels.held_bounds_optimal`: compiled once the compiled
    assembly is loaded, plain Python before (and with ``jit=False``).

    Both paths run them, so both take the same route through daqp: with only the held bounds'
    solve compiled, a QP whose Hessian is near-singular (``posture_cost=0``: five eigenvalues
    of 1e-12 on the bundled humanoid) gave ``jit=True`` and ``jit=False`` Δq 2.3e-2 rad apart
    from the same bits of H, c, G and bounds; in Python they cost ~0.1 ms a tick."""
    compiled = KERNEL.running(jit)
    if compiled is None:
        return _qp_kernels.hold_bounds, _qp_kernels.held_bounds_optimal
    return compiled[1], compiled[2]


def is_compiled(fn: Callable[..., Any]) -> bool:
    """True if ``fn`` (from :func:`assembler`) is the compiled assembly."""
    return KERNEL.is_compiled(fn)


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
    _call_holders(*box_holders(True))  # compiled even if no bound was active in those ticks
    _call_boxes(boxer(True))
    data = solver.configuration.data
    views = (data.site_xpos, data.xpos, data.geom_xpos, data.cdof, data.subtree_com)
    mj = model.mj
    topology = (mj.body_rootid, mj.body_dofnum, mj.body_dofadr, mj.body_parentid, mj.dof_parentid)
    _call_directions(directions(True), (*views, *topology), model.nv)
    return True


def build_ahead() -> str:
    """Compile the assembly with Numba (:func:`warm_up`), then build it ahead of time from
    those signatures (:mod:`treeik.solvers.aot`: in auto mode a new process then runs it from
    its first tick without importing Numba). One line saying what was done, or why not."""
    return KERNEL.build_ahead(warm_up)
