"""The installed wheel works on its own: bundled models and scenarios, the console script.

Builds the wheel from a copy of the sources, installs it with its dependencies into a fresh
venv outside the repository (pip takes the dependency wheels from the same local package cache
as ``make``), and runs it from another folder, as a user of ``pip install .`` would. About
1.5-2 minutes on 2 cores, most of it pip unpacking the dependencies.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
import time
import venv
import zipfile
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from conftest import REPO

# What a wheel is built from: everything else in the repository stays behind.
SOURCES = ("pyproject.toml", "README.md", "src", "models", "scenarios")
# Imports that only the test client of the viewer needs; the package must not import them.
UNDECLARED = ("msgspec", "websockets", "zstandard", "playwright", "pytest", "hypothesis")


@dataclass
class Installed:
    wheel: Path
    venv: Path
    cwd: Path  # a folder outside the repository and outside the venv
    seconds: dict[str, float]

    def run(self, *args: str, timeout: float = 300) -> subprocess.CompletedProcess[str]:
        env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "TREEIK_MODELS")}
        exe = args[0] if args[0].startswith("/") else str(self.venv / "bin" / args[0])
        return subprocess.run(
            [exe, *args[1:]],
            cwd=self.cwd,
            env=env,
            capture_output=True,
            text=True,
            timeout=timeout,
        )


def _check(proc: subprocess.CompletedProcess[str], what: str) -> None:
    assert proc.returncode == 0, f"{what}: exit {proc.returncode}\n{proc.stdout}\n{proc.stderr}"


@pytest.fixture(scope="module")
def installed(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Installed]:
    root = tmp_path_factory.mktemp("wheel")
    src, dist, env_dir, cwd = root / "src", root / "dist", root / "venv", root / "elsewhere"
    cwd.mkdir()
    for name in SOURCES:
        p = REPO / name
        if p.is_dir():
            shutil.copytree(
                p, src / name, ignore=shutil.ignore_patterns("*.egg-info", "__pycache__")
            )
        else:
            src.mkdir(exist_ok=True)
            shutil.copy2(p, src / name)
    seconds: dict[str, float] = {}
    pip = [sys.executable, "-m", "pip", "--disable-pip-version-check"]

    t0 = time.perf_counter()
    proc = subprocess.run(
        [*pip, "wheel", "--no-deps", "--quiet", "--wheel-dir", str(dist), str(src)],
        capture_output=True,
        text=True,
        timeout=600,
    )
    _check(proc, "pip wheel")
    (wheel,) = dist.glob("treeik-*.whl")
    seconds["build"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    # A venv without pip of its own (creating one costs ~15 s); this pip installs into it.
    venv.EnvBuilder(with_pip=False).create(env_dir)
    into = ["--python", str(env_dir / "bin" / "python")]
    proc = subprocess.run(
        [*pip, *into, "install", "--quiet", "--no-compile", str(wheel)],
        capture_output=True,
        text=True,
        timeout=900,
    )
    _check(proc, "pip install")
    seconds["install"] = time.perf_counter() - t0
    yield Installed(wheel, env_dir, cwd, seconds)
    shutil.rmtree(root, ignore_errors=True)


def test_wheel_holds_every_module_model_and_scenario(installed: Installed) -> None:
    names = set(zipfile.ZipFile(installed.wheel).namelist())
    modules = {
        "treeik/" + p.relative_to(REPO / "src" / "treeik").as_posix()
        for p in (REPO / "src" / "treeik").rglob("*.py")
    }
    assert modules - names == set(), "modules missing from the wheel (pyproject's packages list)"
    data = {f"treeik/models/{p.name}" for p in (REPO / "models").glob("*.xml")}
    data |= {f"treeik/scenarios/{p.name}" for p in (REPO / "scenarios").glob("*.toml")}
    maps = REPO / "src" / "treeik" / "retarget" / "maps"
    data |= {f"treeik/retarget/maps/{p.name}" for p in maps.glob("*.toml")}  # bundled maps
    # the sample clip with its licence, and report_experiments (python -m treeik.scenarios...)
    data |= {"treeik/retarget/clips/cmu_12_01_walk_1s.bvh", "treeik/retarget/clips/README.md"}
    data |= {"treeik/scenarios/report_experiments.py"}
    assert len(data) >= 3 + 9 + 4 + 3
    assert data - names == set()
    assert not any(n.startswith(("tests/", "viser_client")) for n in names)


def test_package_imports_only_declared_dependencies(installed: Installed) -> None:
    pattern = re.compile(rf"^\s*(?:import|from)\s+({'|'.join(UNDECLARED)})\b", re.MULTILINE)
    with zipfile.ZipFile(installed.wheel) as whl:
        offenders = {
            n: pattern.findall(whl.read(n).decode())
            for n in whl.namelist()
            if n.endswith(".py") and pattern.search(whl.read(n).decode())
        }
    assert offenders == {}


def test_installed_solve_run_and_load_from_another_folder(installed: Installed) -> None:
    t0 = time.perf_counter()
    proc = installed.run(
        "python", "-c", "import treeik; print(treeik.__file__); print(*treeik.bundled_models())"
    )
    _check(proc, "import")
    where, names = proc.stdout.splitlines()
    assert where.startswith(str(installed.venv))  # the wheel's copy, not the repository's
    assert names.split() == ["humanoid", "planar_2r", "seed_tree"]

    proc = installed.run(
        "treeik", "solve", "seed_tree", "--json",
        "--target", "E1=-0.395,3.376,6.883", "--target", "E2=3.255,-3.31,4.599",
        "--target", "E3=4.546,-9.757,4.765",
    )  # fmt: skip
    _check(proc, "treeik solve seed_tree")
    result = json.loads(proc.stdout)
    assert result["converged"] is True

    # The POE kernel's warm-up loads a bundled model too (compiles, 10-40 s on a loaded
    # machine; the run below, with the POE solver, then loads the kernel from Numba's cache).
    proc = installed.run(
        "python", "-c", "from treeik.solvers import newton_jit; print(newton_jit.warm_up())"
    )
    _check(proc, "newton_jit.warm_up()")
    assert proc.stdout.strip() == "True"

    proc = installed.run("treeik", "run", "2r_circle", "--out", "out", "--json")
    _check(proc, "treeik run 2r_circle")
    metrics = json.loads(proc.stdout)
    assert metrics["passed"] is True
    assert metrics["frames"]["tool"]["max_position_error_m"] < 1e-6
    assert (installed.cwd / "out" / "metrics.json").is_file()
    assert (installed.cwd / "out" / "path.png").is_file()

    proc = installed.run(
        "python", "-c", "from treeik import load_model; print(load_model('humanoid').nq)"
    )
    _check(proc, "load_model('humanoid')")
    assert proc.stdout.strip() == "36"

    installed.seconds["use"] = time.perf_counter() - t0
    print("wheel test [s]:", {k: round(v, 1) for k, v in installed.seconds.items()})


def test_installed_first_steps_of_the_docs(installed: Installed) -> None:
    """A pip user's first steps, from an empty folder, as docs/scale.md, docs/motion-io.md and
    docs/report_experiments.md show them: a solve-batch targets file, the sample clip
    retargeted, the report's experiments."""
    cwd = installed.cwd / "first_steps"
    cwd.mkdir()
    here = Installed(installed.wheel, installed.venv, cwd, installed.seconds)
    t0 = time.perf_counter()

    proc = here.run(
        "python", "-m", "treeik.bench.make_targets", "seed_tree", "--n", "20", "--out", "t.npz"
    )
    _check(proc, "make_targets")
    assert proc.stdout.strip() == "20 problems for E1, E2, E3 of seed_tree in t.npz"
    proc = here.run(
        "treeik", "solve-batch", "t.npz", "--robot", "seed_tree", "--out", "r.npz",
        "--workers", "1", "--json",
    )  # fmt: skip
    _check(proc, "treeik solve-batch")
    summary = json.loads(proc.stdout)
    assert summary["problems"] == 20 and summary["solved"] == 20
    assert summary["converged"] >= 18  # random reachable poses; restarts solve nearly all
    with np.load(cwd / "r.npz") as result:
        assert result["q"].shape == (20, 9)

    proc = here.run("python", "-m", "treeik.retarget.samples")
    _check(proc, "python -m treeik.retarget.samples")
    shipped = REPO / "src" / "treeik" / "retarget" / "clips" / "cmu_12_01_walk_1s.bvh"
    assert (cwd / "cmu_12_01_walk_1s.bvh").read_bytes() == shipped.read_bytes()
    proc = here.run(
        "treeik", "retarget", "cmu_12_01_walk_1s.bvh", "--robot", "humanoid", "--out", "cmu",
        "--json",
    )  # fmt: skip
    _check(proc, "treeik retarget of the sample clip")
    metrics = json.loads(proc.stdout)
    assert metrics["frames"] == 120 and metrics["keypoint_rms_m"] < 0.05  # measured 0.020 m
    assert (cwd / "cmu" / "motion.npz").is_file()

    proc = here.run("python", "-m", "treeik.scenarios.report_experiments", "--out-dir", "rep")
    _check(proc, "python -m treeik.scenarios.report_experiments")
    written = (cwd / "rep" / "report_experiments.md").read_text(encoding="utf-8")
    assert written == (REPO / "docs" / "report_experiments.md").read_text(encoding="utf-8")
    assert len(list((cwd / "rep" / "img").glob("report_*.png"))) == 5
    installed.seconds["first steps"] = time.perf_counter() - t0
