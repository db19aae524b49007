"""Kernels compiled ahead of time: an extension module per kernel that loads without Numba.

Loading a kernel from Numba's disk cache still imports Numba and builds its typing and lowering
registries: 0.6-1.3 s of CPU in a new process, more than a one-off ``treeik solve`` may take.
``numba.pycc`` (pending deprecation since Numba 0.57, still shipped in 0.68) compiles the same
Python entry points, with the one signature each was JIT-compiled for, into a plain CPython
extension that imports in about a millisecond and needs NumPy only. ``make`` builds it once
(:func:`build`, 1-2 minutes on 2 cores, a C compiler needed); a process loads the one built
from the current sources (:func:`load`), or none. A call whose arguments are not of the built
signature is not the extension's: :func:`matches` says so, and a loaded kernel's entry point
(:func:`entry_point`) then runs what auto mode runs without a build (Python or the JIT).
With ``TREEIK_NO_AOT=1`` nothing is loaded (the JIT policy alone, as without a build).
"""

from __future__ import annotations

import contextlib
import hashlib
import importlib.machinery
import importlib.util
import json
import os
import shutil
import sys
import tempfile
import warnings
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np

#: An argument's type as built: ("array", dtype, ndim, layout, writable) or ("scalar", kind).
Spec = list[list[Any]]

_SCALARS: dict[str, tuple[type, ...]] = {
    "int64": (int, np.integer),
    "float64": (float, np.floating),
    "bool": (bool, np.bool_),
}
#: The Python type of each scalar kind, tested first (the common case, one `is`).
_PYTHON_TYPE = {"int64": "int", "float64": "float", "bool": "bool"}
#: Element types of the arrays a build may take (int32: daqp's sense flags, a C int).
_ARRAY_DTYPES = ("int64", "int32", "float64", "bool")


def disabled() -> bool:
    """True when ``TREEIK_NO_AOT`` is set (to anything but '' or '0')."""
    return os.environ.get("TREEIK_NO_AOT", "") not in ("", "0")


def source_stamp(sources: Sequence[ModuleType]) -> str:
    """SHA-256 of the source files' contents (what Numba's cache stamp is set to as well)."""
    digest = hashlib.sha256()
    for module in sources:
        with open(module.__file__ or "", "rb") as f:
            digest.update(f.read())
    return digest.hexdigest()


def module_path(name: str, sources: Sequence[ModuleType]) -> Path:
    """Where the extension of kernel ``name`` built from ``sources`` lives: the first source's
    ``__pycache__``, named by the sources, this module (the build's recipe), NumPy's version
    and the interpreter."""
    recipe = source_stamp([sys.modules[__name__]])
    key = f"{source_stamp(sources)} {recipe} numpy {np.__version__} {sys.version}"
    digest = hashlib.sha256(key.encode()).hexdigest()[:16]
    folder = Path(sources[0].__file__ or "").parent / "__pycache__"
    suffix = importlib.machinery.EXTENSION_SUFFIXES[0]
    return folder / f"treeik_aot_{name}_{digest}{suffix}"


def _spec_path(path: Path) -> Path:
    return path.with_name(path.name.split(".", 1)[0] + ".json")


def load(
    name: str, sources: Sequence[ModuleType]
) -> tuple[list[Callable[..., Any]], list[Spec]] | None:
    """The entry points of kernel ``name`` built from the current ``sources`` and their argument
    types, in build order; None if there is no such build (or ``TREEIK_NO_AOT``)."""
    if disabled():
        return None
    path = module_path(name, sources)
    spec_file = _spec_path(path)
    if not (path.is_file() and spec_file.is_file()):
        return None
    with open(spec_file, encoding="utf-8") as f:
        built = json.load(f)
    loader_spec = importlib.util.spec_from_file_location(path.name.split(".", 1)[0], path)
    if loader_spec is None or loader_spec.loader is None:  # pragma: no cover - a file exists
        return None
    module = importlib.util.module_from_spec(loader_spec)
    loader_spec.loader.exec_module(module)
    names = list(built["entries"])
    return [getattr(module, n) for n in names], [built["entries"][n] for n in names]


def matches(spec: Spec, args: tuple[Any, ...]) -> bool:
    """True if ``args`` have the types of ``spec`` exactly as Numba's dispatch would type them
    (dtype, dimensions, contiguity and writability of arrays; the kind of scalars), so the
    extension runs the same specialisation the JIT would. A kernel called often takes
    :func:`entry_point`'s function instead, which prepares the spec once."""
    return checker(spec)(args)


def checker(spec: Spec) -> Callable[[tuple[Any, ...]], bool]:
    """:func:`matches` for one ``spec``, prepared once: :func:`entry_point`'s test of the
    arguments, answering True or False (an arity not the spec's: False)."""
    n = len(spec)
    test = entry_point(spec, lambda *args: True, lambda *args: False)
    return lambda args: len(args) == n and test(*args)


def entry_point(
    spec: Spec, fn: Callable[..., Any], fallback: Callable[..., Any]
) -> Callable[..., Any]:
    """``fn(*args)`` when ``args`` match ``spec`` (see :func:`matches`), else
    ``fallback(*args)``: a function written for the spec, taking its arguments by name, one
    test per argument unrolled (a loop over the spec cost 9 µs a call of the QP's 34-argument
    frames term, ~30 calls a frame of a retarget). It compares dtype objects and flags only
    (``dtype.name`` is computed in Python by NumPy: 4 µs an argument).

    An argument that is the very object that last passed its test passes at once: most
    arguments of a hot kernel are its caller's own buffers, passed again tick after tick, and
    an array object keeps its dtype, dimensions and memory (the full tests cost 5.7 µs of a
    humanoid's 31 µs QP tick, the identity tests 1 µs). Those objects are held, so an identity
    is never a new object at a freed one's address. Named parameters, not ``*args`` and a
    check function: no tuple unpacked, no second call (the cost over the bare extension's call,
    min of 60 runs: the daqp backend's helpers and the joint boxes 0.10-0.12 -> 0.06-0.08 µs,
    the 34-argument frames term about 0.43 µs either way: its identity tests)."""
    n = len(spec)
    scope: dict[str, Any] = {"ndarray": np.ndarray, "bools": (bool, np.bool_)}
    tests = []
    for i, s in enumerate(spec):
        a = f"a{i}"
        if s[0] == "array":
            scope[f"d{i}"] = np.dtype(s[1])  # built-in dtypes are singletons: `is` first
            test = f"type({a}) is ndarray and {a}.ndim == {int(s[2])}"
            test += f" and ({a}.dtype is d{i} or {a}.dtype == d{i})"
            flags = [f for f, on in (("c_contiguous", s[3] == "C"), ("writeable", s[4])) if on]
            if flags:
                test += f" and (f := {a}.flags)." + " and f.".join(flags)
        else:
            scope[f"k{i}"] = _SCALARS[s[1]]
            kind = f"isinstance({a}, k{i})"
            if s[1] != "bool":  # a bool is an int to Python, not to Numba
                kind = f"({kind} and not isinstance({a}, bools))"
            test = f"type({a}) is {_PYTHON_TYPE[s[1]]} or {kind}"
        # (p := a) is a: held once it passed (always true; an array has no truth value)
        tests.append(f"({a} is p{i} or (({test}) and (p{i} := {a}) is {a}))")
    names = ", ".join(f"a{i}" for i in range(n))
    held = ", ".join(f"p{i}" for i in range(n))
    source = _entry_source(names, held, " and ".join(tests) or "True")
    exec(compile(source, f"<ahead-of-time entry of {n} arguments>", "exec"), scope)
    return scope["make"](fn, fallback, *(object() for _ in range(n)))  # type: ignore[no-any-return]


def _entry_source(names: str, held: str, test: str) -> str:
    """The source of :func:`entry_point`'s function: the held objects are cells of the
    closure, so the common call (every argument the held one) loads and compares them only."""
    local = f"    nonlocal {held}\n" if held else ""
    return (
        f"def make(fn, fallback, {held}):\n"
        f"  def entry({names}):\n"
        f"{local}"
        f"    if {test}:\n"
        f"        return fn({names})\n"
        f"    return fallback({names})\n"
        "  return entry\n"
    )


def _spec_of(arg_types: Sequence[Any]) -> Spec:
    """The :data:`Spec` of Numba argument types; only types :func:`matches` can check."""
    from numba.core import types

    out: Spec = []
    for t in arg_types:
        if isinstance(t, types.Array) and t.dtype.name in _ARRAY_DTYPES and t.layout in ("C", "A"):
            out.append(["array", t.dtype.name, t.ndim, t.layout, bool(t.mutable)])
        elif t in (types.int64, types.float64, types.boolean):
            out.append(["scalar", "bool" if t == types.boolean else t.name])
        else:
            raise TypeError(f"argument type {t} has no ahead-of-time check")
    return out


@contextlib.contextmanager
def _releasing_the_gil() -> Iterator[None]:
    """pycc compiles with Numba's default flags, whose wrapper holds the GIL for the whole
    call; the JIT kernels are ``nogil``, so that a viewer's or a server's other threads run
    during a long descent. pycc takes no option for it: its flags class is swapped for one that
    releases the GIL while it compiles."""
    from numba.pycc import compiler

    base = compiler.Flags

    class NoGilFlags(base):  # type: ignore[misc, valid-type]
        def __init__(self, *args: Any, **kwargs: Any):
            super().__init__(*args, **kwargs)
            self.release_gil = True

    compiler.Flags = NoGilFlags
    try:
        yield
    finally:
        compiler.Flags = base


def build(
    name: str, entries: Sequence[Callable[..., Any]], dispatchers: Sequence[Any],
    sources: Sequence[ModuleType],
) -> Path:  # fmt: skip
    """Compile ``entries`` ahead of time, each with the one signature its JIT ``dispatcher``
    was compiled for (the functions they call registered with Numba already), into the
    extension :func:`load` finds; builds of older sources are removed. Written in a temporary
    folder and renamed, so a failed build leaves nothing behind.

    Raises:
        RuntimeError: a dispatcher has not exactly one signature.
        TypeError: an argument type has no ahead-of-time check.
        Exception: from Numba or the C compiler (pycc needs one).
    """
    with warnings.catch_warnings():  # pycc's pending deprecation: known, said in the docstring
        warnings.simplefilter("ignore")
        from numba.pycc import CC

    path = module_path(name, sources)
    module_name = path.name.split(".", 1)[0]
    specs: dict[str, Spec] = {}
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=".aot-", dir=path.parent))
    try:
        cc = CC(module_name)
        cc.output_dir = str(tmp)
        cc.target_cpu = "host"  # built on the machine that runs it, as the JIT compiles
        cc.verbose = False
        for fn, dispatcher in zip(entries, dispatchers, strict=True):
            if len(dispatcher.signatures) != 1:
                raise RuntimeError(
                    f"{fn.__name__}: {len(dispatcher.signatures)} compiled signatures, expected 1"
                )
            (sig,) = dispatcher.signatures
            ret = dispatcher.overloads[sig].signature.return_type
            specs[fn.__name__] = _spec_of(sig)
            cc.export(fn.__name__, ret(*sig))(fn)
        with warnings.catch_warnings(), _releasing_the_gil():
            warnings.simplefilter("ignore")
            cc.compile()
        with open(tmp / "spec.json", "w", encoding="utf-8") as f:
            json.dump({"entries": specs}, f)
        for old in path.parent.glob(f"treeik_aot_{name}_*"):
            old.unlink(missing_ok=True)
        os.replace(tmp / "spec.json", _spec_path(path))
        os.replace(tmp / path.name, path)  # last: load() needs both files
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return path
