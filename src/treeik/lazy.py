"""Names a package re-exports lazily (PEP 562): the module behind a name loads on first use.

``import treeik``, ``treeik.solvers`` and ``treeik.batch`` thus import no MuJoCo, mink or Numba
until one of their names is used, which keeps every command's start short.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Mapping
from typing import Any


def lazy_exports(
    package: str, table: Mapping[str, str], namespace: dict[str, Any]
) -> tuple[Callable[[str], Any], Callable[[], list[str]]]:
    """The ``__getattr__`` and ``__dir__`` of ``package``, whose names ``table`` maps to the
    modules that define them; a name looked up once is cached in ``namespace`` (its globals).

    >>> import treeik.solvers
    >>> treeik.solvers.make_solver.__module__
    'treeik.solvers.registry'
    """

    def getattr_(name: str) -> Any:
        module = table.get(name)
        if module is None:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        value = getattr(importlib.import_module(module), name)
        namespace[name] = value
        return value

    def dir_() -> list[str]:
        return sorted({*namespace, *table})

    return getattr_, dir_
