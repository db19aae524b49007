"""Numba, loaded on first use: the one policy behind every compiled kernel of treeik.

A kernel (the POE loop, the QP's per-tick assembly) is plain Python that Numba can compile:
its entry points and the functions they call (registered with ``register_jitable``) are the
only source, so the compiled and the Python kernel run the same functions. Numba is imported
only when a compiled kernel is first needed. In auto mode (``jit=None``) a process runs the
Python kernel for its first :data:`PYTHON_BUDGET_S` of work in it, so a one-off ``treeik solve``
never pays for loading Numba (0.2–0.3 s on an idle 2-core machine: Numba builds its typing
and lowering registries, which no cache skips) while a control loop switches within a fraction
of a second. A kernel may also estimate a call's Python time from its arguments
(``python_estimate``): a call expected to overrun the budget loads the compiled kernel first,
so one long descent (thousands of damped iterations) does not run seconds in Python.
Compiled code is cached on disk (``cache=True``); Numba keys that cache on the entry point's
own file only, so the stamp here covers every source file the kernel reads. A kernel may also
have an ahead-of-time build (:mod:`treeik.solvers.aot`, made by ``make``): once one exists for
the current sources, auto mode runs it from the first call instead of Python, and never loads
Numba for it (but for arguments of another type than the build's): it loads in a millisecond,
and runs 5-10 % slower than the JIT's code, which a one-off command or a viewer does not
notice. ``jit=True`` and :func:`prefer_compiled` (benchmarks, batch workers) still take the JIT.
Without Numba, or with ``TREEIK_NO_JIT=1``, :func:`available` is False and Python runs.

The first compile after an install (an empty disk cache) takes long: 15-30 s for the QP's
assembly, minutes for the POE loop. A kernel with a ``label`` says so in one line on stderr
before it starts; one with a ``background`` compile (the QP's) does it, in auto mode, in a
background thread while its calls keep running in Python (a viewer keeps ticking, a drag is
followed), and switches once that is done. A warm cache loads in the calling thread as before:
a second or less, not worth the Python ticks it would cost.
"""

from __future__ import annotations

import importlib.util
import os
import sys
import threading
import time
from collections.abc import Callable, Sequence
from types import ModuleType
from typing import Any

#: Seconds of Python work a process runs in a kernel before auto mode loads the compiled one.
PYTHON_BUDGET_S = 0.25

_reason: str | None = None
_prefer_compiled = False


def prefer_compiled() -> None:
    """From now on, auto mode (``jit=None``) runs every kernel compiled, loading it at its first
    call: for a long-lived process (a batch worker), which would otherwise run its first
    quarter second as Python and then load Numba in the middle of its work."""
    global _prefer_compiled
    _prefer_compiled = True


def available() -> bool:
    """True when compiled kernels can run (Numba installed, not disabled); imports no Numba."""
    reason = _reason  # known after the first call: no second call (a kernel asks every tick)
    return (reason if reason is not None else unavailable_reason()) == ""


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


class LazyKernel:
    """Entry points compiled together on first need; the first one is the kernel proper.

    Args:
        entries: the plain-Python entry points (``entries[0]`` is what :meth:`select` returns).
        jitable: the functions they call, registered with Numba before compiling.
        sources: the modules whose file contents stamp the disk cache.
        python_estimate: the seconds a call of the kernel proper with these arguments is
            expected to run in Python (auto mode only; None: every call fits the budget).
        ahead: the name of the kernel's ahead-of-time build (None: it has none).
        label: what the kernel is, for the one stderr line before a compile that the disk
            cache cannot serve (None: compiled silently).
        compile_time: how long that compile takes, in that line ("~15-30 s").
        background: compiles every entry point given the kernel's dispatchers and the
            arguments of a call of ``entries[0]``; with it, auto mode runs such a compile in a
            background thread while Python serves the calls (None: in the calling thread).
        prepare: registers with Numba what the entry points call beyond ``jitable`` (an
            overload with its own compiled form), before they compile (None: nothing).
    """

    def __init__(
        self,
        entries: Sequence[Callable[..., Any]],
        jitable: Sequence[Callable[..., Any]],
        sources: Sequence[ModuleType],
        python_estimate: Callable[..., float] | None = None,
        ahead: str | None = None,
        label: str | None = None,
        compile_time: str = "",
        background: Callable[[tuple[Any, ...], tuple[Any, ...]], None] | None = None,
        prepare: Callable[[], None] | None = None,
    ):
        self.entries = tuple(entries)
        self.jitable = tuple(jitable)
        self.sources = tuple(sources)
        self.python_estimate = python_estimate
        self.ahead = ahead
        self.label = label
        self.compile_time = compile_time
        self.background = background
        self.prepare = prepare
        #: The background compile under way or done (None: none started).
        self.job: threading.Thread | None = None
        self._lock = threading.Lock()  # one set of dispatchers, whichever thread asks first
        self._announced = False
        self.compiled: tuple[Any, ...] | None = None
        self.built: tuple[Callable[..., Any], ...] | None = None  # the ahead-of-time entries
        self._looked_ahead = False
        self.python_seconds = 0.0  # Python work in this kernel so far (auto mode's budget)

    def select(self, jit: bool | None) -> Callable[..., Any]:
        """The kernel to run next. ``jit=False`` (or no Numba): Python. ``jit=True``: the JIT's
        (loaded now if need be). ``jit=None``: the JIT's once loaded in this process; else the
        ahead-of-time build if there is one; else Python, while this process has spent less
        than :data:`PYTHON_BUDGET_S` in it and the call is not expected to overrun that budget
        (``python_estimate``), then the JIT's."""
        if jit is False or not available():
            return self.entries[0]
        if self.compiled is not None:
            return self.compiled[0]
        if jit is None and not _prefer_compiled:
            built = self.built if self._looked_ahead else self.load_ahead()  # (a call less)
            if built is not None:
                return built[0]
            if self.python_seconds < PYTHON_BUDGET_S or self.background is not None:
                return self._auto  # within the budget, or it decides how to compile
        return self.compile()[0]

    def running(self, jit: bool | None) -> tuple[Callable[..., Any], ...] | None:
        """The compiled entry points that a call with ``jit`` runs now, loading nothing: the
        JIT's once loaded; else, in auto mode, the ahead-of-time ones once loaded; else None
        (Python). For the entry points after the first, which follow the first's choice."""
        if jit is False or not available():
            return None
        if self.compiled is not None:
            return self.compiled
        return self.built if jit is None else None

    def loaded(self) -> bool:
        """True once this process has loaded compiled entry points (JIT or ahead of time)."""
        return self.compiled is not None or self.built is not None

    def is_compiled(self, fn: Callable[..., Any]) -> bool:
        """True if ``fn`` (from :meth:`select`) is the compiled kernel."""
        return (self.compiled is not None and fn is self.compiled[0]) or (
            self.built is not None and fn is self.built[0]
        )

    def load_ahead(self) -> tuple[Callable[..., Any], ...] | None:
        """The ahead-of-time entry points, loaded at the first look in this process; None
        without a build for the current sources. Each runs the build for arguments of its
        signature; for any others, what auto mode runs without a build (Python within the
        budget, else the JIT's entry point)."""
        if self._looked_ahead or self.ahead is None:
            return self.built
        self._looked_ahead = True
        from treeik.solvers import aot

        found = aot.load(self.ahead, self.sources)
        if found is not None:
            self.built = tuple(
                self._dispatch(i, fn, spec) for i, (fn, spec) in enumerate(zip(*found, strict=True))
            )
        return self.built

    def _dispatch(self, i: int, fn: Callable[..., Any], spec: Any) -> Callable[..., Any]:
        """Entry point ``i``: the build ``fn`` for arguments of its ``spec``, else what auto
        mode runs without a build (:func:`treeik.solvers.aot.entry_point`)."""
        from treeik.solvers.aot import entry_point

        def other(*args: Any) -> Any:  # arguments of another type than the build's
            if i == 0 and self.compiled is None and self.python_seconds < PYTHON_BUDGET_S:
                return self._auto(*args)  # auto mode's rule, as without a build
            return self.compile()[i](*args)

        entry = entry_point(spec, fn, other)
        entry.py_func = self.entries[i]  # type: ignore[attr-defined] - as a dispatcher has
        entry.__name__ = entry.__qualname__ = self.entries[i].__name__
        return entry

    def build_ahead(self, warm_up: Callable[[], Any] | None = None) -> str:
        """Build the ahead-of-time kernel from the JIT-compiled entry points, each called once
        already so that each has its signature (by ``warm_up``, run first when there is no
        build for the current sources yet); one line saying what was done, or why not."""
        from treeik.solvers import aot

        if self.ahead is None:
            return "this kernel has no ahead-of-time build"
        if not available():
            return f"no ahead-of-time {self.ahead} kernel: {unavailable_reason()}"
        if aot.module_path(self.ahead, self.sources).is_file():
            return f"ahead-of-time {self.ahead} kernel: up to date"
        if warm_up is not None:
            warm_up()  # the JIT's signatures are the build's (and a cached JIT the fallback)
        try:
            path = aot.build(self.ahead, self.entries, self.compile(), self.sources)
        except Exception as exc:  # any failure (no C compiler...) leaves the JIT: said so
            why = f"{type(exc).__name__}: {exc}"
            return f"no ahead-of-time {self.ahead} kernel ({why}); the JIT runs"
        return f"ahead-of-time {self.ahead} kernel built: {path}"

    def _auto(self, *args: Any) -> Any:
        if self.compiled is not None:  # the background compile has finished
            return self.compiled[0](*args)
        if self.job is None:
            expected = 0.0 if self.python_estimate is None else self.python_estimate(*args)
            if self.python_seconds + expected > PYTHON_BUDGET_S and not self._compile_behind(args):
                return self.compile()[0](*args)
        start = time.perf_counter()
        try:
            return self.entries[0](*args)
        finally:
            self.python_seconds += time.perf_counter() - start

    def _compile_behind(self, args: tuple[Any, ...]) -> bool:
        """Start the background compile (True), unless the kernel has none or the disk cache
        serves it (False: the caller loads it now)."""
        if self.background is None:
            return False
        with self._lock:
            if self.compiled is not None:
                return False
            dispatchers = self._dispatchers()
            if _cached(dispatchers[0]):
                self.compiled = dispatchers
                return False
            self._announce()
            background = self.background

            def run() -> None:
                try:
                    background(args, dispatchers)
                except Exception as exc:  # Python keeps serving; said once
                    print(
                        f"treeik: compiling {self.label} failed ({type(exc).__name__}: {exc}); "
                        "it runs uncompiled",
                        file=sys.stderr,
                        flush=True,
                    )
                    return
                self.compiled = dispatchers

            # Not a daemon: a process that ends first waits for it, so the cache is written.
            self.job = threading.Thread(target=run, name=f"treeik compiling {self.label}")
            self.job.start()
        return True

    def _announce(self) -> None:
        if self.label is not None and not self._announced:
            self._announced = True
            print(
                f"treeik: compiling {self.label} once ({self.compile_time}; cached afterwards)",
                file=sys.stderr,
                flush=True,
            )

    def compile(self) -> tuple[Any, ...]:
        """Register the called functions with Numba and wrap every entry point (each is
        compiled, or loaded from the disk cache, at its first call). A background compile
        under way is waited for."""
        job = self.job
        if job is not None and job is not threading.current_thread():
            job.join()
        with self._lock:
            if self.compiled is None:
                dispatchers = self._dispatchers()
                if not _cached(dispatchers[0]):
                    self._announce()
                self.compiled = dispatchers
            return self.compiled

    def _dispatchers(self) -> tuple[Any, ...]:
        import numba
        from numba.extending import register_jitable

        from treeik.solvers.aot import source_stamp

        for fn in self.jitable:
            register_jitable(fn)
        if self.prepare is not None:
            self.prepare()
        stamp = source_stamp(self.sources)
        out = []
        for fn in self.entries:
            dispatcher = numba.njit(cache=True, nogil=True)(fn)
            cache_file = getattr(getattr(dispatcher, "_cache", None), "_cache_file", None)
            if cache_file is not None and hasattr(cache_file, "_source_stamp"):
                cache_file._source_stamp = stamp
            out.append(dispatcher)
        return tuple(out)


def _cached(dispatcher: Any) -> bool:
    """True if the disk cache holds compiled code of ``dispatcher``'s current sources (its
    index for this stamp and Numba version is not empty); False when it cannot tell."""
    try:
        return bool(dispatcher._cache._cache_file._load_index())
    except Exception:  # Numba's private layout changed: assume a compile, and say so
        return False
