"""The code's shape holds the line of issue 26: no function outside the compiled kernels has
more than 12 parameters or a cyclomatic complexity over 20 (ruff's PLR0913 and C901), and no
module is longer than :data:`MAX_MODULE_LINES` but the few on a shrinking allow-list."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SRC = ROOT / "src" / "treeik"

MAX_ARGS = 12
MAX_COMPLEXITY = 20
#: [lines] a module longer than this does not read in one sitting.
MAX_MODULE_LINES = 650

#: Compiled kernels, exempt from the function bounds: Numba compiles a function's whole loop
#: with its arrays as arguments (no objects, no closures), so a kernel's parameters are its
#: flat arrays and its branches one loop body; splitting them costs calls in the hot loop.
COMPILED_KERNELS = (
    "solvers/_qp_kernels.py",  # the QP's frame objective and boxes (qp_jit compiles them)
    "solvers/_qp_kernels_directions.py",  # the QP's segment directions (compiled with them)
    "solvers/_newton_kernels.py",  # the POE Newton loop (newton_jit, aot)
    "solvers/_newton_kernels_lm.py",  # its Levenberg-Marquardt step
    "solvers/_newton_kernels_lstsq.py",  # its least-squares step
    "poe/kernels.py",  # tree FK, Jacobian columns, log3/log6 inside those loops
    "solvers/_collision_kernels.py",  # the collision limit's measurement in one call
)

#: Modules over the limit today, each capped at its size when the cap was set: they may only
#: shrink (being split by their owners); lower a cap when its module shrinks, drop it under
#: the limit.
LONG_MODULES: dict[str, int] = {}


def _ruff_violations(paths: list[Path]) -> list[str]:
    """ruff's PLR0913 / C901 findings at the issue's bounds, one ``path:line:col: ...`` each."""
    out = subprocess.run(
        [sys.executable, "-m", "ruff", "check", "--no-cache", "--isolated",
         "--select", "C901,PLR0913",
         "--config", f"lint.mccabe.max-complexity={MAX_COMPLEXITY}",
         "--config", f"lint.pylint.max-args={MAX_ARGS}",
         "--output-format", "concise", *map(str, paths)],
        capture_output=True, text=True, check=False,
    )  # fmt: skip
    assert out.returncode in (0, 1), out.stderr  # 2: ruff itself failed
    return [line for line in out.stdout.splitlines() if ": C901 " in line or ": PLR0913 " in line]


def _modules() -> dict[str, int]:
    """Every module of the package, path below src/treeik → its line count."""
    return {
        p.relative_to(SRC).as_posix(): len(p.read_text(encoding="utf-8").splitlines())
        for p in sorted(SRC.rglob("*.py"))
    }


def test_no_function_over_12_parameters_or_complexity_20_outside_compiled_kernels() -> None:
    modules = _modules()
    assert set(COMPILED_KERNELS) <= set(modules), "an exempt kernel file moved: update the list"
    checked = [SRC / m for m in modules if m not in COMPILED_KERNELS]
    assert _ruff_violations(checked) == []


def test_the_function_bounds_catch_a_long_signature_and_a_tangled_body(tmp_path: Path) -> None:
    """The check above can fail: 13 parameters and 21 branches are each one finding."""
    many = ", ".join(f"a{i}" for i in range(MAX_ARGS + 1))
    branches = "".join(f"    if x == {i}:\n        return {i}\n" for i in range(MAX_COMPLEXITY))
    bad = tmp_path / "bad.py"
    wide = f"def wide({many}):\n    return a0\n\n\n"
    bad.write_text(f"{wide}def tangled(x):\n{branches}    return -1\n")
    ok = tmp_path / "ok.py"
    ok.write_text(f"def fine({', '.join(f'a{i}' for i in range(MAX_ARGS))}):\n    return a0\n")
    found = _ruff_violations([bad, ok])
    assert len(found) == 2, found
    assert any("PLR0913" in f and "13 > 12" in f for f in found), found
    assert any("C901" in f and "`tangled`" in f and "21 > 20" in f for f in found), found


def test_no_module_over_the_line_limit_but_the_capped_few() -> None:
    modules = _modules()
    over = {m: n for m, n in modules.items() if n > MAX_MODULE_LINES and m not in LONG_MODULES}
    assert over == {}, f"split these along their concerns (limit {MAX_MODULE_LINES} lines)"
    grown = {m: (n, LONG_MODULES[m]) for m, n in modules.items() if n > LONG_MODULES.get(m, n)}
    assert grown == {}, "allow-listed modules may only shrink: (lines, cap)"
    stale = sorted(m for m in LONG_MODULES if modules.get(m, 0) <= MAX_MODULE_LINES)
    assert stale == [], "under the limit (or gone): drop these from LONG_MODULES"


def _private_imports(path: Path) -> list[str]:
    """``module.name`` of each private name (``_x``) that ``path`` imports from treeik."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    return [
        f"{node.module}.{a.name}"
        for node in ast.walk(tree)
        if isinstance(node, ast.ImportFrom) and (node.module or "").startswith("treeik")
        for a in node.names
        if a.name.startswith("_") and not a.name.startswith("__")
    ]


def test_retarget_modules_import_no_private_names() -> None:
    """What one retarget module takes from another is public: the streamed retarget's modules
    build their targets with :mod:`treeik.retarget.targets`, not pipeline's private helpers,
    and the BVH reader's parts share public names."""
    found = {
        p.relative_to(SRC).as_posix(): names
        for p in sorted((SRC / "retarget").rglob("*.py"))
        if (names := _private_imports(p))
    }
    assert found == {}


def test_the_private_import_check_sees_one(tmp_path: Path) -> None:
    bad = tmp_path / "bad.py"
    bad.write_text("from treeik.retarget.pipeline import _bend_knee, load_robot\n")
    assert _private_imports(bad) == ["treeik.retarget.pipeline._bend_knee"]


#: Public classes that share a name with another module's (each may only leave this list):
#: ``model.Equality`` (an MJCF equality) and ``solvers.terms.base.Equality`` (QP rows A, b).
SHARED_CLASS_NAMES = {"Equality"}


def test_no_two_public_classes_share_a_name_but_the_listed_few() -> None:
    """One name, one class: ``treeik.npzio.BlockArray`` was a second ``Rows`` beside the QP's
    ``solvers.terms.base.Rows``, ``retarget.stream_plan.WorkClip`` a second ``Clip`` beside
    ``retarget.edits.Clip``."""
    where: dict[str, list[str]] = {}
    for p in sorted(SRC.rglob("*.py")):
        for node in ast.parse(p.read_text(encoding="utf-8")).body:
            if isinstance(node, ast.ClassDef) and not node.name.startswith("_"):
                where.setdefault(node.name, []).append(p.relative_to(SRC).as_posix())
    shared = {name: files for name, files in where.items() if len(files) > 1}
    assert set(shared) <= SHARED_CLASS_NAMES, shared
    assert set(shared) == SHARED_CLASS_NAMES, "a listed name is unique now: drop it"


#: Modules that still call ``np.savez*`` themselves, by their owners' leave: the keypoint
#: writer (its own atomic write of ``np.savez``'s bytes).
OWN_SAVEZ = {"retarget/keypoints.py"}


def test_every_npz_is_written_by_npzio() -> None:
    """:mod:`treeik.npzio` is the one ``.npz`` writer (issue 26 item 4): no other module calls
    ``np.savez`` or ``np.savez_compressed`` (batch parts, the runner's ``log.npz``, mjlab's
    clip, a stream's chunks go through it)."""
    calls = {}
    for p in sorted(SRC.rglob("*.py")):
        rel = p.relative_to(SRC).as_posix()
        found = [
            node.lineno
            for node in ast.walk(ast.parse(p.read_text(encoding="utf-8")))
            if isinstance(node, ast.Attribute) and node.attr in ("savez", "savez_compressed")
        ]
        if found and rel != "npzio.py":
            calls[rel] = found
    assert set(calls) <= OWN_SAVEZ, calls
