"""Kernels built ahead of time (treeik.solvers.aot): a toy kernel built, loaded without the JIT,
its argument check, the fallback to the JIT, staleness and TREEIK_NO_AOT; and the POE loop's
own build, when ``make`` has made it, answering a damped solve with no Numba imported."""

from __future__ import annotations

import importlib
import json
import os
import shutil
import subprocess
import sys
import sysconfig
import threading
from pathlib import Path

import numpy as np
import pytest

from treeik.solvers import aot, jit, newton_jit

TOY = '''
def scale_add(a, x, n):
    """a += x, n times; the sum."""
    for _ in range(n):
        for i in range(a.shape[0]):
            a[i] += x
    return a.sum()
'''

TARGET = ["--target", "E1=-0.395,3.376,6.883", "--target", "E2=3.255,-3.31,4.599"]


def test_the_argument_check_is_numbas_typing():
    spec = [["array", "float64", 2, "C", True], ["scalar", "int64"], ["scalar", "float64"],
            ["scalar", "bool"]]  # fmt: skip
    a = np.zeros((2, 3))
    assert aot.matches(spec, (a, 3, 0.5, True))
    assert aot.matches(spec, (a, np.int64(3), np.float64(0.5), np.bool_(False)))
    ro = a.copy()
    ro.flags.writeable = False
    for bad in [
        (a.astype(np.float32), 3, 0.5, True),  # dtype
        (a[0], 3, 0.5, True),  # ndim
        (np.zeros((3, 2)).T, 3, 0.5, True),  # not C-contiguous
        (ro, 3, 0.5, True),  # read-only where the build writes
        (a, True, 0.5, True),  # bool is not an int64 to Numba
        (a, 3, 1, True),  # an int is not a float64
        (a, 3, 0.5, 1),  # nor an int a bool
        (a, 3, 0.5),  # arity
        (a.tolist(), 3, 0.5, True),
    ]:
        assert not aot.matches(spec, bad)
    flags = [["array", "int32", 1, "C", True]]  # daqp's sense flags (a C int)
    assert aot.matches(flags, (np.zeros(3, dtype=np.intc),))
    assert not aot.matches(flags, (np.zeros(3, dtype=np.int64),))
    assert aot.matches([], ()) and not aot.matches([], (a,))


def test_the_check_passes_the_previous_calls_own_objects_and_tests_any_other():
    """A prepared check passes an argument that is the previous matching call's very object
    (a hot kernel's caller passes its own buffers again) and tests every other in full: a new
    object of the wrong type fails right after a match, and a failed call is not remembered."""
    spec = [["array", "float64", 1, "C", True], ["scalar", "float64"]]
    check = aot.checker(spec)
    a, x = np.zeros(3), 0.5
    assert check((a, x)) and check((a, x))
    assert not check((a.astype(np.float32), x))  # another object: tested, and fails
    assert not check((a, 1))  # the same array, another scalar: the scalar is tested
    ro = np.zeros(3)
    ro.flags.writeable = False
    assert not check((ro, x)) and not check((ro, x))  # a failed call is not remembered
    assert check((np.zeros(3), 2.0))  # new objects of the right types


def test_an_entry_point_runs_the_build_for_its_types_and_the_fallback_for_any_other():
    """The function a loaded build's entry point is: the build for arguments of its spec (the
    held objects too), the fallback (auto mode's Python or JIT) for any other."""
    spec = [["array", "float64", 1, "C", True], ["scalar", "float64"]]
    entry = aot.entry_point(spec, lambda a, x: ("build", x), lambda *args: ("other", args[1]))
    a = np.zeros(3)
    assert entry(a, 0.5) == ("build", 0.5) and entry(a, 0.5) == ("build", 0.5)
    assert entry(a, 1) == ("other", 1)  # an int is not a float64
    assert entry(a.astype(np.float32), 0.5) == ("other", 0.5)
    assert entry(np.zeros(3), 2.0) == ("build", 2.0)  # new objects of the right types
    with pytest.raises(TypeError):
        entry(a)  # another arity: Python's own error, as the kernels' own functions raise
    none = aot.entry_point([], lambda: "build", lambda: "other")
    assert none() == "build"


def _no_compiler() -> str:
    if not jit.available():
        return jit.unavailable_reason()
    cc = (sysconfig.get_config_var("CC") or "cc").split()[0]
    return "" if shutil.which(cc) else f"no C compiler ({cc}) for numba.pycc"


@pytest.mark.skipif(
    bool(_no_compiler()) and os.environ.get("CI") != "true", reason=_no_compiler() or "cc"
)
def test_a_toy_kernel_built_ahead_runs_without_the_jit(tmp_path, monkeypatch):
    """Build, load, the argument check and the JIT fallback, staleness, TREEIK_NO_AOT (about
    10 s: Numba and the C compiler build a one-function extension)."""
    assert not _no_compiler(), _no_compiler()
    (tmp_path / "toy_kernel.py").write_text(TOY)
    monkeypatch.syspath_prepend(str(tmp_path))
    toy = importlib.import_module("toy_kernel")
    kernel = jit.LazyKernel([toy.scale_add], [], [toy], ahead="toy")
    assert kernel.build_ahead().startswith("no ahead-of-time toy kernel (RuntimeError")
    kernel.select(True)(np.zeros(4), 0.5, 2)  # the JIT's one signature: the build's
    message = kernel.build_ahead()
    path = aot.module_path("toy", [toy])
    assert message == f"ahead-of-time toy kernel built: {path}"
    assert path.parent == tmp_path / "__pycache__"
    assert sorted(p.name for p in path.parent.glob("treeik_aot_toy_*")) == sorted(
        [path.name, path.name.split(".")[0] + ".json"]
    )
    assert not list(path.parent.glob(".aot-*"))  # the temporary folder is gone
    spec = [["array", "float64", 1, "C", True], ["scalar", "float64"], ["scalar", "int64"]]
    built = json.loads(path.with_name(path.name.split(".")[0] + ".json").read_text())
    assert built == {"entries": {"scale_add": spec}}
    assert kernel.build_ahead() == "ahead-of-time toy kernel: up to date"

    fresh = jit.LazyKernel([toy.scale_add], [], [toy], ahead="toy")
    fn = fresh.select(None)
    assert fresh.is_compiled(fn) and fresh.loaded() and fresh.compiled is None
    assert fn.py_func is toy.scale_add
    a = np.zeros(4)
    assert fn(a, 0.25, 3) == 3.0 and a.tolist() == [0.75] * 4
    assert fresh.compiled is None  # the build ran it, not the JIT
    # Another signature is not the build's: auto mode's rule, Python within the budget...
    assert fn(np.zeros(4, dtype=np.int64), 1, 2) == 8
    assert fresh.compiled is None and fresh.python_seconds > 0
    fresh.python_seconds = jit.PYTHON_BUDGET_S  # ... then the JIT's entry point
    assert fn(np.zeros(4, dtype=np.int64), 1, 2) == 8 and fresh.compiled is not None
    assert fresh.select(None) is fresh.compiled[0]  # once loaded, auto mode runs the JIT's

    # The build releases the GIL as the JIT's nogil kernels do: this thread sees the array
    # half-way through a long call (a call holding the GIL would let it see 0 or the end only).
    big, midway = np.zeros(4), False
    worker = threading.Thread(target=fn, args=(big, 1.0, 20_000_000))
    worker.start()
    while worker.is_alive():
        midway = midway or 0.0 < big[0] < 2e7
    worker.join()
    assert midway and big[0] == 2e7

    monkeypatch.setenv("TREEIK_NO_AOT", "1")
    assert aot.load("toy", [toy]) is None
    monkeypatch.delenv("TREEIK_NO_AOT")
    (tmp_path / "toy_kernel.py").write_text(TOY + "\n# edited\n")
    assert aot.load("toy", [toy]) is None  # the sources changed: that build is not theirs
    assert aot.module_path("toy", [toy]) != path


def _poe_build_missing() -> str:
    k = newton_jit.KERNEL
    if aot.disabled() or not aot.module_path(k.ahead or "", k.sources).is_file():
        return "no ahead-of-time POE loop for these sources (make builds it)"
    return ""


@pytest.mark.skipif(
    bool(_poe_build_missing()) and os.environ.get("CI") != "true", reason=_poe_build_missing()
)
def test_a_one_off_damped_solve_runs_the_loop_built_ahead_without_numba():
    """Under CI=true (`make test` has built it) a missing build fails instead of skipping."""
    assert not _poe_build_missing(), _poe_build_missing()
    code = (
        "import sys\n"
        "from treeik.cli import main\n"
        "from treeik.solvers import newton_jit\n"
        f"rc = main(['solve', 'seed_tree', *{TARGET!r}, '--solver', 'poe-damped', '--json'])\n"
        "k = newton_jit.KERNEL\n"
        "print(rc, k.built is not None, k.compiled is None, k.python_seconds,"
        " 'numba' in sys.modules)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0 and out.stderr == "", out.stderr
    lines = out.stdout.splitlines()
    result = json.loads(lines[0])
    assert result["converged"] and result["iterations"] > 500
    assert lines[1].split() == ["0", "True", "True", "0.0", "False"]


def test_aot_module_names_its_build_by_sources_numpy_and_interpreter(tmp_path):
    a, b = tmp_path / "a.py", tmp_path / "b.py"
    a.write_text("x = 1\n")
    b.write_text("y = 2\n")
    mods = [type(sys)("a"), type(sys)("b")]
    mods[0].__file__, mods[1].__file__ = str(a), str(b)
    p = aot.module_path("k", mods)
    assert p.parent == tmp_path / "__pycache__" and p.name.startswith("treeik_aot_k_")
    assert p == aot.module_path("k", mods)
    b.write_text("y = 3\n")
    assert p != aot.module_path("k", mods)
    assert Path(p).suffix == ".so" or sys.platform == "win32"


SAME_ITERATES = """
import json, sys
import numpy as np
from treeik import load_model
from treeik.solvers import Target, newton_jit
from treeik.solvers.newton import PoeSolver

m = load_model("seed_tree")
rng = np.random.default_rng(3)
lo, hi = m.mj.jnt_range[:, 0], m.mj.jnt_range[:, 1]
worst, same = 0.0, True
for k, method in enumerate(["newton", "damped", "lm", "broyden"] * 2):
    poses = m.fk(rng.uniform(lo, hi), ["E1", "E2", "E3"])
    full = k % 2 == 0  # full poses, or positions only
    targets = [Target(f, T, position_only=not full) for f, T in poses.items()]
    step = {"step_size": 0.5} if method == "damped" else {}
    auto = PoeSolver(m, method=method, **step).solve(targets)
    python = PoeSolver(m, method=method, jit=False, **step).solve(targets)
    same &= (auto.iterations, auto.message) == (python.iterations, python.message)
    worst = max(worst, float(np.abs(auto.q - python.q).max()))
k = newton_jit.KERNEL
print(json.dumps([same, worst, k.built is not None, k.compiled is None, "numba" in sys.modules]))
"""


@pytest.mark.skipif(
    bool(_poe_build_missing()) and os.environ.get("CI") != "true", reason=_poe_build_missing()
)
def test_the_poe_loop_built_ahead_takes_the_python_loops_steps():
    """Auto mode on the build against jit=False: the same iterations and messages for every
    method, full poses and positions, the answers equal to round-off."""
    assert not _poe_build_missing(), _poe_build_missing()
    out = subprocess.run(
        [sys.executable, "-c", SAME_ITERATES], capture_output=True, text=True, timeout=300
    )
    assert out.returncode == 0 and out.stderr == "", out.stderr
    same, worst, built, no_jit, numba = json.loads(out.stdout)
    assert same and worst < 1e-9 and built and no_jit and not numba, out.stdout


WARM_UP = """
import json, sys
from treeik.solvers import newton_jit

newton_jit.warm_up()
k = newton_jit.KERNEL
ran = newton_jit.loop(None)  # what the process's auto-mode solves run next
print(json.dumps([k.built is not None, k.compiled is not None, "numba" in sys.modules,
                  k.built is not None and ran is k.built[0]]))
"""


@pytest.mark.skipif(
    bool(_poe_build_missing()) and os.environ.get("CI") != "true", reason=_poe_build_missing()
)
def test_warm_up_loads_the_loop_a_one_off_solve_runs():
    """``warm_up`` (the bench's static sections call it) loads the build, as ``treeik solve``
    runs it, and no Numba; the process's auto-mode solves then run the build. Before: it
    compiled the JIT's loop (Numba imported), which every later solve then ran. With
    ``TREEIK_NO_AOT`` it loads the JIT's, as before."""
    assert not _poe_build_missing(), _poe_build_missing()
    runs = {}
    for no_aot in ("0", "1"):
        env = {**os.environ, "TREEIK_NO_AOT": no_aot}
        out = subprocess.run([sys.executable, "-c", WARM_UP], capture_output=True, text=True,
                             timeout=300, env=env)  # fmt: skip
        assert out.returncode == 0, out.stderr
        runs[no_aot] = json.loads(out.stdout)
    assert runs == {"0": [True, False, False, True], "1": [False, True, True, False]}
