"""The one JSON writer of treeik's outputs (``--json``, ``metrics.json``, ``compare.json``).

Strict JSON: NumPy scalars and arrays become plain numbers and lists, and a non-finite float
(±inf, NaN — e.g. the error of a solve toward a target at 1e308 m) becomes ``null``, never the
``Infinity`` / ``NaN`` tokens that Python's ``json`` writes by default and strict parsers reject.
"""

from __future__ import annotations

import json
import math
from typing import Any

import numpy as np


def to_jsonable(x: Any) -> Any:
    """Plain JSON values of ``x``: dicts, lists, str, int, finite float, bool or ``None``.

    >>> to_jsonable({"e": np.array([1.0, np.inf]), "n": np.int64(3), "ok": np.bool_(True)})
    {'e': [1.0, None], 'n': 3, 'ok': True}
    """
    if isinstance(x, dict):
        return {str(k): to_jsonable(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [to_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return to_jsonable(x.tolist())
    if isinstance(x, np.generic):
        x = x.item()
    if isinstance(x, bool) or x is None:
        return x
    if isinstance(x, float):
        return x + 0.0 if math.isfinite(x) else None  # + 0.0: no "-0.0"
    return x


def dumps(obj: Any, indent: int | None = None) -> str:
    """``obj`` as strict JSON text (non-finite numbers as ``null``)."""
    return json.dumps(to_jsonable(obj), indent=indent, allow_nan=False)
