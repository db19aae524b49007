"""treeik's exception types.

Every error the API raises on bad input derives from :class:`TreeikError`; the CLI turns each
into a single line on stderr and exit code 2. Failing to converge is *not* an error: solvers
return a result with ``converged=False``.
"""

from __future__ import annotations

import difflib
from collections.abc import Iterable


class TreeikError(Exception):
    """Base class of all treeik errors."""


class ModelError(TreeikError):
    """A model could not be found, read or compiled (MuJoCo's message is passed through)."""


class FrameNotFoundError(TreeikError, KeyError):
    """A frame name matches no site, body or geom of the model."""

    def __str__(self) -> str:  # KeyError would quote the message
        return str(self.args[0]) if self.args else ""


class ConfigurationError(TreeikError, ValueError):
    """A joint configuration has the wrong length or non-finite values."""


class TargetError(TreeikError, ValueError):
    """A target pose is malformed: non-finite values, not a rotation, or an empty target set."""


class UnsupportedJointError(TreeikError):
    """A joint type that the POE baseline cannot represent."""


class SolverError(TreeikError, ValueError):
    """Unknown solver or QP backend, or invalid solver settings."""


class ScenarioError(TreeikError, ValueError):
    """A scenario file is malformed: bad TOML, missing key, wrong type or out-of-range value."""


class MotionError(TreeikError, ValueError):
    """A motion file (BVH, keypoint npz) is malformed: the message names file, line or key."""


class MapError(TreeikError, ValueError):
    """A retargeting map is malformed or names robot frames or source joints that do not exist."""


class BatchError(TreeikError, ValueError):
    """A batch cannot run: unreadable inputs, an output in the way, Ray missing or unreachable;
    or a task's exception that could not cross a process boundary as itself (its type is named).
    """


class ViewerError(TreeikError):
    """The viewer could not start (for example, the port is already in use)."""


def closest_first(name: str, choices: Iterable[str], limit: int = 12) -> str:
    """Format valid choices with the ones closest to ``name`` first.

    >>> closest_first("E4", ["base", "E1", "E2", "E3"])
    'E1, E2, E3, base'
    """
    choices = list(dict.fromkeys(choices))
    # Stable: equally close names keep the model's order.
    score = {c: difflib.SequenceMatcher(None, name.lower(), c.lower()).ratio() for c in choices}
    ordered = sorted(choices, key=lambda c: -score[c])
    shown = ordered[:limit]
    more = len(ordered) - len(shown)
    return ", ".join(shown) + (f", ... ({more} more)" if more > 0 else "")


def shown(x: object, limit: int = 60) -> str:
    """``repr(x)`` on one line, cut to ``limit`` characters: for error messages."""
    text = " ".join(repr(x).split())
    return text if len(text) <= limit else text[: limit - 3] + "..."
