"""What the solvers take from the static search's modules is public (issue 26): the POE
solvers' problem side (:mod:`~treeik.solvers.newton_problem`), the QP's static search
(:mod:`~treeik.solvers.qp_static`), the shared search and the POE settings."""

from __future__ import annotations

from test_code_shape import SRC, _private_imports

SEARCH_SIDE = ("newton_problem", "newton_chain", "newton_settings", "qp_static", "search")


def test_no_module_imports_a_private_name_of_the_search_side() -> None:
    found = {
        p.relative_to(SRC).as_posix(): names
        for p in sorted(SRC.rglob("*.py"))
        if (
            names := [
                n
                for n in _private_imports(p)
                if n.rsplit(".", 2)[-2] in SEARCH_SIDE and n.startswith("treeik.solvers.")
            ]
        )
    }
    assert found == {}
