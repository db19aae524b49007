"""The QP of a tick as a list of terms, stacked by one loop (:mod:`.stack`).

Each term is one object of one kind (:mod:`.base`): the batched frames term
(:mod:`.frames`, compiled), the joint boxes and floating-base rows (:mod:`.boxes`), any mink
task (:mod:`.mink_task`) or limit (:mod:`.mink_limit`), equality rows (:mod:`.equality`) and
the collision rows (:mod:`.collision`). A user's term subclasses one of the four kinds and
goes in ``QPSolver(terms=...)``.
"""

from treeik.solvers.terms.base import (
    BoxTerm,
    Equality,
    EqualityTerm,
    InequalityTerm,
    ObjectiveTerm,
    Rows,
    Term,
    Tick,
)
from treeik.solvers.terms.stack import QP, Stack

__all__ = [
    "QP",
    "BoxTerm",
    "Equality",
    "EqualityTerm",
    "InequalityTerm",
    "ObjectiveTerm",
    "Rows",
    "Stack",
    "Term",
    "Tick",
]
