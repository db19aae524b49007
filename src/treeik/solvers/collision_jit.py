"""The collision limit's loops compiled with Numba, loaded on first use.

:mod:`treeik.solvers._collision_kernels` is their only source; this module names its entry
points as one :class:`~treeik.solvers.jit.LazyKernel`, with the policy of
:mod:`treeik.solvers.jit` (Numba imported on first need, the cache stamp, ``TREEIK_NO_JIT``).
Uncompiled, the same entry points run as plain Python (:func:`loops`): one implementation of
the broad phase, the distance reuse and the rows, run two ways. The limit runs inside the QP
solver, so in auto mode it follows the QP's assembly (:mod:`treeik.solvers.qp_jit`): plain
Python while the assembly runs as Python (a one-off solve never loads Numba for it), then
compiled; the first compile after an install (~10-20 s on 2 cores) runs in a background thread
while plain Python serves the calls. ``make`` (:func:`warm_up`) does it ahead, and builds the
kernels ahead of time as well (:func:`build_ahead`, :mod:`treeik.solvers.aot`): with the
assembly's build, auto mode then runs both from a new process's first tick without importing
Numba (0.3-0.5 s of CPU of a Unitree G1's retarget). The pair choice's grid and the retarget
metrics' pair minimum run the same way (:func:`compiled_now`): the grid, before the QP's first
tick, loads the build ahead of time if there is one (the limit's ticks then run it too).

Plain Python costs more per tick than the NumPy broad phase and rows it replaced: the limit's
``compute_qp_inequalities`` (broad phase, reuse, narrow phase, rows; 0.05 m, 120 Hz-sized steps
from random configurations, CPU time, medians, 2026-12-24 on 2 loaded cores) 0.61 ms against
0.11 ms on the bundled humanoid (99 pairs, 5.6x), 2.4 ms against 0.25 ms on a Unitree G1 (559
pairs, 9.6x; the broad phase is ~1.6 ms of it: ~1 ms the spheres of every pair, the rest the
boxes of the ~60 they leave; compiled, 24 and 122 µs, unchanged). It runs only with
``jit=False``, without Numba or with ``TREEIK_NO_JIT``, and in auto mode in a short process or
until the background compile ends.

The narrow phase calls MuJoCo's own ``mj_geomDistance`` from the compiled loop, at its
address in the library the ``mujoco`` package loaded (:func:`geom_distance_c`, called by
:func:`register_geom_distance`'s intrinsic; pointers passed as integers, the same registers on
every 64-bit ABI Numba targets): the same function as ``mujoco.mj_geomDistance``, without a
Python call per pair (~1 µs each). An address, not a ctypes function: a build ahead of time
cannot take one (its unboxing imports Numba). Uncompiled, the same loop calls it through
ctypes (one function per address); where that library cannot be found, the limit and
:func:`~treeik.solvers.collision_pairs.pair_distances` call ``mujoco.mj_geomDistance`` from
Python.
"""

from __future__ import annotations

import ctypes
import functools
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

from treeik.solvers import _collision_kernels as ck
from treeik.solvers.jit import LazyKernel, available


@functools.cache
def geom_distance_c() -> int | None:
    """The address of MuJoCo's ``mj_geomDistance`` in the library the ``mujoco`` package
    loaded, for :func:`~treeik.solvers._collision_kernels.distances` (None if it cannot be
    found: the narrow phase then calls it from Python)."""
    folder = Path(mujoco.__file__).parent
    pattern = {"darwin": "libmujoco*.dylib", "win32": "mujoco*.dll"}
    found = sorted(folder.glob(pattern.get(sys.platform, "libmujoco.so*")))
    if len(found) != 1 or ctypes.sizeof(ctypes.c_void_p) != ctypes.sizeof(ctypes.c_size_t):
        return None
    if not hasattr(_probe_model()[0], "_address"):  # the bindings' struct address (not public)
        return None
    try:
        fn = ctypes.CDLL(str(found[0])).mj_geomDistance  # the library stays loaded: mujoco's
    except (OSError, AttributeError):
        return None
    return ctypes.cast(fn, ctypes.c_void_p).value


@functools.cache
def register_geom_distance() -> None:
    """Compile :func:`~treeik.solvers._collision_kernels.geom_distance` as a direct call of
    the C function at its address (an LLVM ``inttoptr`` and call, no Python): registered with
    Numba before the kernels compile, by the JIT or ahead of time, which then build the same
    code."""
    from llvmlite import ir
    from numba.core import types
    from numba.extending import intrinsic, overload

    @intrinsic
    def call(typingctx: Any, address: Any, model: Any, data: Any, g1: Any, g2: Any,
             distmax: Any, fromto: Any) -> Any:  # fmt: skip
        sig = types.float64(address, model, data, g1, g2, distmax, fromto)

        def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
            ptr, i32, f64 = ir.IntType(8).as_pointer(), ir.IntType(32), ir.DoubleType()
            fnty = ir.FunctionType(f64, [ptr, ptr, i32, i32, f64, f64.as_pointer()])
            wanted = (types.intp, types.intp, types.intp, types.int32, types.int32,
                      types.float64, types.intp)  # fmt: skip
            a, m, d, x, y, dm, ft = (
                context.cast(builder, v, t, w)
                for v, t, w in zip(args, signature.args, wanted, strict=True)
            )
            fn = builder.inttoptr(a, fnty.as_pointer())
            at = [builder.inttoptr(m, ptr), builder.inttoptr(d, ptr), x, y, dm,
                  builder.inttoptr(ft, f64.as_pointer())]  # fmt: skip
            return builder.call(fn, at)

        return sig, codegen

    @overload(ck.geom_distance)
    def _compiled(address: Any, model: Any, data: Any, g1: Any, g2: Any, distmax: Any,
                  fromto: Any) -> Any:  # fmt: skip
        def run(
            address: Any, model: Any, data: Any, g1: Any, g2: Any, distmax: Any, fromto: Any
        ) -> Any:  # Numba: the parameters as the overload's
            return call(address, model, data, g1, g2, distmax, fromto)

        return run


@functools.cache
def _probe_model() -> tuple[mujoco.MjModel, mujoco.MjData]:
    mj = mujoco.MjModel.from_xml_string(
        '<mujoco><worldbody><geom size=".1"/><body pos="1 0 0"><freejoint/><geom size=".1"/>'
        "</body></worldbody></mujoco>"
    )
    data = mujoco.MjData(mj)
    mujoco.mj_kinematics(mj, data)
    return mj, data


def _probe_args() -> tuple[tuple[Any, ...], ...]:
    """One call of each entry point on two small geoms (of the limit's argument types)."""
    xpos, xmat = np.zeros((2, 3)), np.tile(np.eye(3).ravel(), (2, 1))
    xpos[1, 0] = 1.0
    one = np.zeros(1, dtype=np.int64)
    g1, g2, kind = one, one + 1, one.copy()
    boxes = np.full((2, 3), 0.1)
    lower, kept = np.zeros(1), np.full(1, -np.inf)
    kept_x, kept_R = np.zeros((1, 2, 3)), np.zeros((1, 2, 9))
    dist, fromto, normal = np.zeros(1), np.zeros((1, 6)), np.full((1, 3), np.nan)
    fromto[0, 3] = 1.0
    cdof, com = np.ones((1, 6)), np.zeros((2, 3))
    ends, chain = np.zeros((1, 2, 2), dtype=np.int64), np.array([2, 3, 0], dtype=np.int64)
    rest = (np.zeros(1), np.ones(2), np.zeros((1, 1)), np.zeros(1))  # minimum, coef., G, h
    # each pair's minimum, margin, low, per motion, left, bounds
    left = (np.zeros(1), np.inf, np.inf, 1.0, np.zeros(2, dtype=np.int64), np.zeros(1))
    return (
        (xpos, xmat, g1, g2, kind, np.ones(1), boxes, boxes, 0.05, lower),
        (
            lower,
            0.05,
            xpos,
            xmat,
            g1,
            g2,
            kind,
            np.ones(2),
            kept,
            kept_x,
            kept_R,
            one.copy(),
            *left,
        ),
        (one, dist, xpos, xmat, g1, g2, kept, kept_x, kept_R),
        (one, dist, fromto, normal, cdof, com, ends, chain, *rest),
    )


def _probe_distances() -> tuple[Any, ...] | None:
    fn = geom_distance_c()
    if fn is None:
        return None
    mj, data = _probe_model()
    g = np.zeros(1, dtype=np.int64)
    idx, dist, fromto = g.copy(), np.zeros(1), np.zeros((1, 6))
    return (fn, mj._address, data._address, g, g + 1, idx, np.ones(1), dist, fromto)


def _probe_measure() -> tuple[Any, ...] | None:
    """A call of the whole measurement (:func:`~treeik.solvers._collision_kernels.measure`)
    on the probe model's two spheres."""
    at = _probe_distances()
    if at is None:
        return None
    broad, reuse = _probe_args()[:2]  # lower_bounds' and to_measure's
    xpos, xmat, g1, g2, kind, rsum, offset, half, within, lower = broad
    kept = reuse[8:11]
    pairs = (xpos, xmat, g1, g2, kind, rsum, offset, half, True, within, reuse[7], np.ones(1))
    return (*pairs, *kept, *at[:3], lower, at[5], *at[7:9], *reuse[12:18])


def _probe_unsure() -> tuple[Any, ...]:
    """A call of :func:`~treeik.solvers._collision_kernels.unsure` (one pair left out)."""
    broad, reuse, _, rows = _probe_args()
    xpos, g1, g2 = broad[0], broad[2], broad[3]
    cdof, com, ends, chain, minimum, coefficients = rows[4:10]
    left = np.zeros(1, dtype=np.int64)
    return (np.ones(1), cdof, com, xpos, g1, g2, ends, chain, reuse[7], left, np.ones(1),
            minimum, coefficients, 0.05, np.zeros(1, dtype=np.int64))  # fmt: skip


def _probe_posed() -> tuple[tuple[Any, ...], tuple[Any, ...]] | None:
    """A call of :func:`~treeik.solvers._collision_kernels.grid_distances` (one hinge, one
    point) and one of :func:`~treeik.solvers._collision_kernels.clip_minimum` (one frame) on
    the probe model's two spheres, with the argument types of their callers."""
    at = _probe_distances()
    if at is None:
        return None
    mj, data = _probe_model()
    heads = (at[0], at[1], at[2], data.geom_xpos, data.geom_xmat)
    pair, one = np.array([0, 1], dtype=np.int64), np.zeros(1, dtype=np.int64)
    start = np.hstack([data.geom_xpos, data.geom_xmat])
    rot, anchor = np.eye(3).reshape(1, 1, 9), np.zeros((1, 3))
    stops = np.array([np.inf, 1e-3, 0.0, -np.inf, 10.0])
    grid = (*heads, pair, np.zeros((1, 1), dtype=np.int64), one, rot, anchor, start,
            np.full(1, -np.inf), stops, np.zeros(1))  # fmt: skip
    kept = (np.full(1, -np.inf), np.zeros((1, 2, 3)), np.zeros((1, 2, 9)))
    clip = (*heads, data.geom_xpos.copy(), data.geom_xmat.copy(), mj.ngeom, one, one.copy(),
            np.full(1, -np.inf), pair[:1].copy(), pair[1:].copy(), np.ones(1, dtype=bool),
            mj.geom_rbound.copy(), np.array([np.inf, 0.02]), *kept)  # fmt: skip
    return grid, clip


def _compile_all(args: tuple[Any, ...], dispatchers: tuple[Any, ...]) -> None:
    """Compile every entry point by one call on the probe's small arrays."""
    for fn, probe in zip(dispatchers, _probe_args(), strict=False):
        fn(*probe)
    for i, probe in ((4, _probe_distances()), (5, _probe_measure()), (6, _probe_unsure())):
        if probe is not None:
            dispatchers[i](*probe)
    posed = _probe_posed()
    if posed is not None:
        dispatchers[7](*posed[0])
        dispatchers[8](*posed[1])


def _estimate(*args: Any) -> float:
    # Over any budget: auto mode's first call (:func:`kernels`) loads the compiled loops or
    # starts their background compile; until then the limit runs ``KERNEL.entries`` itself.
    return float("inf")


#: The broad phase, the choice of pairs to measure, the kept distances, the rows, the check
#: of the pairs left out, and the posed distances of a grid and of a clip.
KERNEL = LazyKernel(
    [
        ck.lower_bounds,
        ck.to_measure,
        ck.keep,
        ck.rows,
        ck.distances,
        ck.measure,
        ck.unsure,
        ck.grid_distances,
        ck.clip_minimum,
    ],
    ck.JITABLE,
    [ck, sys.modules[__name__]],  # this module too: it compiles the call of mj_geomDistance
    python_estimate=_estimate,
    ahead="collision",
    label="the collision kernels",
    compile_time="~10-20 s",
    background=_compile_all,
    prepare=register_geom_distance,
)


def kernels(jit: bool | None) -> tuple[Callable[..., Any], ...] | None:
    """The compiled entry points (``lower_bounds, to_measure, keep, rows, distances,
    measure, unsure, grid_distances, clip_minimum``), or
    None: they run as plain Python (:func:`loops`). ``jit=False`` or no Numba: None.
    ``jit=True``: compiled now if need be. Auto (``jit=None``): None until the QP's assembly
    is loaded compiled in this process (by the JIT or ahead of time); then the build ahead of
    time if there is one, else the disk cache is loaded, or a background compile started
    (None until it is done)."""
    running = KERNEL.running(jit)
    if running is not None or jit is False or not available():
        return running
    if jit is True:
        compiled = KERNEL.compile()
        _compile_all((), compiled)
        return compiled
    from treeik.solvers import qp_jit

    if not qp_jit.KERNEL.loaded() or KERNEL.job is not None:
        return None  # the assembly runs as Python, or the compile is under way behind
    # The kernel's own rule on one probe call: it loads the build ahead of time or a warm
    # cache now, or starts the background compile (its estimate is over any budget) and runs
    # the probe as Python.
    first = _probe_args()[0]
    KERNEL.select(None)(*first)
    return KERNEL.running(None)


def compiled_now() -> tuple[Callable[..., Any], ...] | None:
    """:func:`kernels` in auto mode, else the build ahead of time if there is one for the
    current sources (loaded now: a millisecond, no Numba), else None: for one-off loops
    outside the limit's ticks that may run before the QP's first (a pair choice's grid)."""
    fns = kernels(None)
    return KERNEL.load_ahead() if fns is None and available() else fns


def loops(jit: bool | None) -> tuple[Callable[..., Any], ...]:
    """The entry points to run now: :func:`kernels`'s compiled ones, else the plain-Python
    ``KERNEL.entries`` (the same functions, uncompiled)."""
    compiled = kernels(jit)
    return KERNEL.entries if compiled is None else compiled


def is_compiled(fns: tuple[Callable[..., Any], ...]) -> bool:
    """True if ``fns`` (from :func:`loops`) are the compiled entry points."""
    return fns is not KERNEL.entries


def warm_up() -> bool:
    """Compile (or load from the disk cache) the kernels now; False if they are unavailable."""
    return kernels(True) is not None


def build_ahead() -> str:
    """Compile the kernels with Numba (:func:`warm_up`), then build them ahead of time from
    those signatures (:mod:`treeik.solvers.aot`), which auto mode then loads with the QP's
    assembly built ahead of time. One line saying what was done, or why not."""
    return KERNEL.build_ahead(warm_up)
