"""The one interface of a QP term: what a tick gives it, and the four kinds it may be.

A tick's QP in the joint displacement Δq (tangent space, [rad] and [m]) is

    min_Δq  ½ Δqᵀ H Δq + cᵀ Δq    s.t.   lb ≤ Δq ≤ ub,   lo ≤ G Δq ≤ hi,   A Δq = b

and every piece of it is a term of one kind: an :class:`ObjectiveTerm` adds to H and c, a
:class:`BoxTerm` narrows lb and ub, an :class:`InequalityTerm` gives rows (G, lo, hi), an
:class:`EqualityTerm` gives rows (A, b). :class:`~treeik.solvers.terms.stack.Stack` calls them
in one loop; a term never sees another's numbers. A user's term is a subclass of one of the
four with its one method (see docs/architecture.md, "The QP core").
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, ClassVar, NamedTuple

import numpy as np

if TYPE_CHECKING:
    from treeik.solvers.terms.frames import FrameSet


class Tick(NamedTuple):
    """What every term reads at one tick.

    Attributes:
        configuration: the configuration at ``q`` (``mink.Configuration`` when the QP has
            mink objects, else the solver's bare holder); its ``data`` is after
            ``mj_kinematics`` and ``mj_comPos``.
        q: the configuration (qpos).
        dt: the tick [s].
        frames: the frame set of the tick's targets.
        posture_gain: the posture task's gain this tick (0: pure damping).
    """

    configuration: Any
    q: np.ndarray
    dt: float
    frames: FrameSet
    posture_gain: float


class Rows(NamedTuple):
    """Inequality rows lo ≤ G Δq ≤ hi (±:data:`~treeik.solvers._qp_kernels.INF`: no bound)."""

    G: np.ndarray
    lo: np.ndarray
    hi: np.ndarray


class Equality(NamedTuple):
    """Equality rows A Δq = b."""

    A: np.ndarray
    b: np.ndarray


class Term:
    """One objective or constraint of a tick's QP; subclass one of the four kinds below."""

    #: ``"objective"``, ``"box"``, ``"inequality"`` or ``"equality"``.
    kind: ClassVar[str] = ""

    def reset(self) -> None:
        """Forget what earlier ticks and solves left in this term, as its solver's
        :meth:`~treeik.solvers.qp.QPSolver.reset` asks: none here. A term that carries numbers
        from one tick to the next overrides it; a cache of what never changes (its model's
        arrays, a step per tick length) may stay."""

    def __repr__(self) -> str:
        return f"{type(self).__name__}()"


class ObjectiveTerm(Term):
    """A term of the objective."""

    kind: ClassVar[str] = "objective"

    def add_objective(self, tick: Tick, H: np.ndarray, c: np.ndarray) -> float:
        """Add this term's Hessian to ``H`` (nv × nv) and gradient to ``c`` (nv,) in place.

        Returns the Levenberg–Marquardt μ it asks for (mink's ``lm_damping`` · ‖error‖²),
        which the stack adds to H's diagonal once, summed over the terms; 0 for none.
        """
        raise NotImplementedError


class BoxTerm(Term):
    """Per-DoF bounds lb ≤ Δq ≤ ub."""

    kind: ClassVar[str] = "box"

    def bound(self, tick: Tick, lb: np.ndarray, ub: np.ndarray) -> None:
        """Narrow ``lb`` and ``ub`` (nv,) in place (intersect, never widen)."""
        raise NotImplementedError


class InequalityTerm(Term):
    """Rows lo ≤ G Δq ≤ hi."""

    kind: ClassVar[str] = "inequality"

    def inequalities(self, tick: Tick) -> Rows | None:
        """This tick's rows, or None when it has none."""
        raise NotImplementedError


class EqualityTerm(Term):
    """Rows A Δq = b, held exactly."""

    kind: ClassVar[str] = "equality"

    def equalities(self, tick: Tick) -> Equality:
        """This tick's rows."""
        raise NotImplementedError


#: The four kinds a term may be of.
KINDS = (ObjectiveTerm, BoxTerm, InequalityTerm, EqualityTerm)
