"""What the QP solver's modules take from one another is public (issue 26): ``qp`` builds its
terms with :mod:`~treeik.solvers.qp_build`'s and checks its arguments with
:mod:`~treeik.solvers.qp_settings`'s public names."""

from __future__ import annotations

from test_code_shape import SRC, _private_imports

#: Still private (none since qp_static's Budget became public).
KNOWN: set[str] = set()


def test_qp_modules_import_no_private_names_from_each_other() -> None:
    found = {
        p.name: names
        for p in sorted((SRC / "solvers").glob("qp*.py"))
        if (names := [n for n in _private_imports(p) if n.startswith("treeik.solvers.qp")])
        and set(names) - KNOWN
    }
    assert found == {}
