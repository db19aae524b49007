"""A command's start: ``treeik CMD`` imports CMD's module only, ``--version`` no NumPy, ``--solver
qp`` nothing it does not run, a one-off damped POE solve without an ahead-of-time loop waits for
Numba's loop rather than running seconds of Python, and the bytecode check of the bench.

Each case runs in a new interpreter (what is imported is the point); the timings themselves
live in the bench's cold-start section, not here.
"""

from __future__ import annotations

import compileall
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from treeik.bench.coldstart import bytecode_status
from treeik.cli import COMMANDS, build_parser, command_modules
from treeik.solvers import newton_jit

TARGET = ["--target", "E1=-0.395,3.376,6.883", "--target", "E2=3.255,-3.31,4.599"]


def _run(code: str, **env: str) -> str:
    out = subprocess.run(
        [sys.executable, "-c", code],
        env={**os.environ, **env},
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )
    assert out.returncode == 0, out.stderr
    assert out.stderr == ""  # no warnings either
    return out.stdout


def test_the_command_table_names_every_subcommand_of_its_module():
    parser = build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    assert sorted(sub.choices) == sorted(n for names in COMMANDS.values() for n in names)
    for module, names in COMMANDS.items():
        for name in names:
            assert command_modules([name, "x"]) == [module]
            alone = build_parser([name], every=False)
            (action,) = (a for a in alone._actions if a.dest == "command")
            assert set(action.choices) == set(names)


@pytest.mark.parametrize(
    ("argv", "expected"),
    [
        (["--version"], []),
        ([], []),
        (["--help"], list(COMMANDS)),
        (["-h", "solve"], list(COMMANDS)),
        (["solve", "--help"], [".solve"]),
        (["nope"], list(COMMANDS)),
    ],
)
def test_without_a_known_command_the_parser_loads_what_its_answer_needs(argv, expected):
    assert command_modules(argv) == expected


def test_version_imports_no_numpy_and_solve_no_batch_engine():
    code = (
        "import sys, contextlib, io\n"
        "from treeik.cli import main\n"
        "with contextlib.suppress(SystemExit), contextlib.redirect_stdout(io.StringIO()):\n"
        "    main(['--version'])\n"
        "print(sorted(m for m in ('numpy', 'mujoco', 'tqdm') if m in sys.modules))\n"
        f"rc = main(['solve', 'seed_tree', *{TARGET!r}, '--json'])\n"
        "print(rc, sorted(m for m in ('numpy', 'mujoco', 'tqdm', 'treeik.batch', 'numba')"
        " if m in sys.modules))\n"
    )
    lines = _run(code).splitlines()
    assert lines[0] == "[]"
    assert json.loads(lines[1])["converged"]
    assert lines[2] == "0 ['mujoco', 'numpy']"


def test_a_damped_descent_is_expected_long_and_the_others_short():
    damped = newton_jit.expected_iterations(newton_jit.NEWTON, 0.01)
    assert 900 < damped < 950  # ln(1e4) / -ln(0.99)
    assert damped * newton_jit.PYTHON_ITERATION_S > newton_jit.PYTHON_BUDGET_S
    for method in (newton_jit.NEWTON, newton_jit.LM, newton_jit.BROYDEN):
        short = newton_jit.expected_iterations(method, 1.0)
        assert short * newton_jit.PYTHON_ITERATION_S < newton_jit.PYTHON_BUDGET_S


@pytest.mark.skipif(not newton_jit.available(), reason=newton_jit.unavailable_reason() or "jit")
def test_a_one_off_damped_solve_runs_the_compiled_loop():
    """In a new process without the ahead-of-time loop (tests/test_aot.py has it), `treeik
    solve --solver poe-damped` loads Numba's loop before its ~2,000-iteration descent (seconds
    as plain Python) and converges."""
    code = (
        "import sys\n"
        "from treeik.cli import main\n"
        "from treeik.solvers import newton_jit\n"
        f"rc = main(['solve', 'seed_tree', *{TARGET!r}, '--solver', 'poe-damped', '--json'])\n"
        "print(rc, newton_jit.loaded(), newton_jit.KERNEL.python_seconds)\n"
    )
    lines = _run(code, TREEIK_NO_AOT="1").splitlines()
    result = json.loads(lines[0])
    rc, loaded, python_s = lines[1].split()
    assert (rc, loaded) == ("0", "True") and result["converged"]
    assert result["iterations"] > 500  # a long descent indeed
    assert float(python_s) < 0.05  # only the setup's one iteration ran as Python


def test_the_retarget_writer_imports_matplotlib_only_to_plot():
    """``plots=False`` (and a batch worker's start-up) skips matplotlib's 0.8 s import."""
    code = (
        "import sys\n"
        "from treeik.retarget import output\n"
        "before = 'matplotlib.pyplot' in sys.modules\n"
        "output.pyplot()\n"
        "print(before, 'matplotlib.pyplot' in sys.modules)\n"
    )
    assert _run(code).split() == ["False", "True"]


def test_a_qp_solve_imports_neither_mink_nor_qpsolvers_scipy_numba_or_logging():
    """The plain QP solve calls daqp directly: mink, qpsolvers and SciPy load only for tasks,
    limits or another backend; Numba after the Python budget; numpy.random at a restart;
    logging at a failed tick."""
    code = (
        "import sys\n"
        "from treeik.cli import main\n"
        f"rc = main(['solve', 'seed_tree', *{TARGET!r}, '--solver', 'qp', '--json'])\n"
        "heavy = ('mink', 'qpsolvers', 'scipy', 'numba', 'logging', 'numpy.random', 'tqdm')\n"
        "print(rc, sorted(m for m in heavy if m in sys.modules))\n"
    )
    lines = _run(code).splitlines()
    result = json.loads(lines[0])
    assert result["converged"]
    assert lines[1] == "0 []"


def test_the_bytecode_check_counts_what_the_import_system_accepts(tmp_path: Path):
    pkg = tmp_path / "pkg"
    (pkg / "sub").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "sub" / "mod.py").write_text("x = 1\n")
    assert bytecode_status(pkg) == {"modules": 2, "current_pyc": 0}
    assert compileall.compile_dir(str(pkg), quiet=1)
    assert bytecode_status(pkg) == {"modules": 2, "current_pyc": 2}
    (pkg / "sub" / "mod.py").write_text("x = 12\n")  # another size: the pyc is stale
    assert bytecode_status(pkg) == {"modules": 2, "current_pyc": 1}
    st = (pkg / "__init__.py").stat()
    os.utime(pkg / "__init__.py", (st.st_atime, st.st_mtime + 5))  # a newer mtime: stale too
    assert bytecode_status(pkg) == {"modules": 2, "current_pyc": 0}
    import py_compile

    py_compile.compile(
        str(pkg / "sub" / "mod.py"), invalidation_mode=py_compile.PycInvalidationMode.CHECKED_HASH
    )
    assert bytecode_status(pkg) == {"modules": 2, "current_pyc": 1}  # a hash pyc counts by hash
    (pkg / "sub" / "mod.py").write_text("x = 13\n")
    assert bytecode_status(pkg) == {"modules": 2, "current_pyc": 0}


def test_a_command_of_ones_own_is_its_module_and_one_line(tmp_path, monkeypatch, capsys):
    """A module outside treeik (add_parser and its func) and one COMMANDS line: the command
    runs, its bad input is one line and exit 2, --help lists it, and naming another command
    does not import it."""
    (tmp_path / "treeik_test_hello.py").write_text(
        "def add_parser(sub):\n"
        "    p = sub.add_parser('hello', help='say hello to a frame of a model')\n"
        "    p.add_argument('model')\n"
        "    p.add_argument('frame')\n"
        "    p.set_defaults(func=run)\n\n"
        "def run(args):\n"
        "    from treeik import load_model\n"
        "    m = load_model(args.model)\n"
        "    print('hello', args.frame, *m.fk(m.home_q(), [args.frame])[args.frame][:3, 3])\n"
        "    return 0\n"
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setitem(COMMANDS, "treeik_test_hello", ("hello",))
    monkeypatch.delitem(sys.modules, "treeik_test_hello", raising=False)
    from treeik.cli import main

    assert main(["hello", "seed_tree", "E1"]) == 0
    assert capsys.readouterr().out.split() == ["hello", "E1", "0.0", "4.0", "6.0"]
    with pytest.raises(SystemExit) as info:
        main(["hello", "seed_tree", "E9"])
    err = capsys.readouterr().err
    assert info.value.code == 2 and err.count("\n") == 1, err
    assert err.startswith("treeik hello: error: ") and "E9" in err
    assert "hello" in build_parser(["--help"]).format_help()
    del sys.modules["treeik_test_hello"]
    build_parser(["solve", "x"], every=False)
    assert "treeik_test_hello" not in sys.modules


@pytest.mark.parametrize("solver", ["poe", "poe-lm"])
def test_a_poe_solve_imports_neither_scipy_nor_numba_nor_mink(solver: str):
    """The POE solvers run their ahead-of-time build; SciPy (the tree search's k-d trees,
    :mod:`treeik.solvers.newton_consensus`) loads only when a hard solve reaches them: at the
    top of that module it cost every new process 0.5 s (a cold `treeik solve` 0.17 -> 0.56 s)."""
    code = (
        "import sys\n"
        "from treeik.cli import main\n"
        f"rc = main(['solve', 'seed_tree', *{TARGET!r}, '--solver', {solver!r}, '--json'])\n"
        "heavy = ('mink', 'qpsolvers', 'scipy', 'numba')\n"
        "print(rc, sorted(m for m in heavy if m in sys.modules))\n"
    )
    lines = _run(code).splitlines()
    assert json.loads(lines[0])["converged"]
    assert lines[1] == "0 []"
