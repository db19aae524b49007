"""Section *cold start*: ``treeik solve`` in a new process, wall time per solver.

A user's first contact with treeik is one command, so its cost is everything a new process
pays: the interpreter, treeik's and its libraries' imports (the named subcommand's only),
loading the model, the solver's one-off setup (the POE loop's ahead-of-time build when ``make``
made one; without it, ``poe-damped`` loads Numba's loop from the disk cache, 1 s more, as its
~2,000-iteration descent would take seconds as Python, and the other POE methods run their few
tens of iterations as Python) and the solve itself. Each solver runs
the README's three-target command on the seed tree in a fresh process, once unmeasured (it
fills the Numba and OS file caches; its time is reported apart as the first run) and then
``cold_start_runs`` times, the solvers interleaved in rotating order.
Two baselines split the time: the bare interpreter (``python -c pass``) and ``treeik --version``
(the command's imports and argument parser, no model, no solver). Beside the wall time, each
process's CPU time (user + system, from ``getrusage``): on a loaded host the wall time grows
with the load, the CPU time much less, so it tells what the command costs on a quiet one.
The section also records what the processes found on disk, since both change the answer: how
many of treeik's modules had a current ``.pyc`` (without one, and with
``PYTHONDONTWRITEBYTECODE`` set, every process compiles that module from source again: an
editable install gets them from ``make``, a wheel from pip) and whether the POE loop's
ahead-of-time build exists for the current sources (:mod:`treeik.solvers.aot`).
"""

from __future__ import annotations

import importlib.util
import json
import math
import os
import resource
import shlex
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from treeik.bench.config import W_COLD, BenchConfig
from treeik.bench.timing import advance, summary
from treeik.progress import tqdm

# The README's example: E1, E2, E3 of the seed tree at once, position-only.
SOLVE_ARGS = (
    "solve",
    "seed_tree",
    "--target",
    "E1=-0.395,3.376,6.883",
    "--target",
    "E2=3.255,-3.31,4.599",
    "--target",
    "E3=4.546,-9.757,4.765",
)
TIMEOUT_S = 300.0  # one process; a first run may compile the POE kernel (10-15 s on 2 cores)


def treeik_command() -> list[str]:
    """How to start ``treeik`` in a new process: the console script installed beside this
    interpreter, else ``python -m treeik``."""
    script = Path(sys.executable).with_name("treeik")
    return [str(script)] if script.is_file() else [sys.executable, "-m", "treeik"]


def bytecode_status(package_dir: Path) -> dict[str, int]:
    """How many ``.py`` files under ``package_dir`` have a ``.pyc`` the import system accepts
    as current (same magic number and, for a timestamp pyc, the source's mtime and size; for a
    checked hash pyc, the source's hash), out of how many."""
    sources = sorted(package_dir.rglob("*.py"))
    current = 0
    for src in sources:
        try:
            with open(importlib.util.cache_from_source(str(src)), "rb") as f:
                head = f.read(16)
        except OSError:
            continue
        if len(head) < 16 or head[:4] != importlib.util.MAGIC_NUMBER:
            continue
        flags = int.from_bytes(head[4:8], "little")
        if flags & 1:  # hash-based: checked or not, the hash must be the source's to count
            ok = head[8:16] == importlib.util.source_hash(src.read_bytes())
        else:
            st = src.stat()
            ok = head[8:12] == (int(st.st_mtime) & 0xFFFFFFFF).to_bytes(4, "little") and head[
                12:16
            ] == (st.st_size & 0xFFFFFFFF).to_bytes(4, "little")
        current += ok
    return {"modules": len(sources), "current_pyc": current}


def ahead_status() -> dict[str, Any]:
    """Whether the POE loop's ahead-of-time build exists for the current sources (and where),
    and whether this environment disables it (``TREEIK_NO_AOT``)."""
    from treeik.solvers import aot, newton_jit

    k = newton_jit.KERNEL
    path = aot.module_path(k.ahead or "", k.sources)
    return {"poe_loop": str(path) if path.is_file() else None, "disabled": aot.disabled()}


def _children_cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def timed_run(argv: list[str]) -> tuple[float, int, str, str, float]:
    """Wall time [s] from start to exit of one process, its exit code, stdout, stderr and its
    CPU time [s] (user + system, its threads and children included)."""
    c0, t0 = _children_cpu_s(), time.perf_counter()
    proc = subprocess.run(argv, capture_output=True, text=True, timeout=TIMEOUT_S, check=False)
    wall = time.perf_counter() - t0
    return wall, proc.returncode, proc.stdout, proc.stderr, _children_cpu_s() - c0


def _reported(stdout: str) -> dict[str, Any]:
    """``converged`` and ``time_s`` from ``treeik solve --json`` output (empty if unparsable)."""
    try:
        out = json.loads(stdout)
    except ValueError:
        return {}
    return out if isinstance(out, dict) else {}


def bench_cold_start(
    cfg: BenchConfig, solvers: list[str], progress: tqdm | None = None
) -> dict[str, Any]:
    """Median wall time of ``treeik solve seed_tree --target ... --solver S --json`` per solver.

    Exit codes 0 (converged) and 1 (not converged) are runs; any other code is an error, reported
    with the last line of the child's stderr, and that solver gets no time.
    """
    base = treeik_command()
    runs = cfg.cold_start_runs
    commands = {s: [*base, *SOLVE_ARGS, "--solver", s, "--json"] for s in solvers}
    baselines = {
        "python -c pass": [sys.executable, "-c", "pass"],
        "treeik --version": [*base, "--version"],
    }
    out: dict[str, Any] = {
        "command": shlex.join(["treeik", *SOLVE_ARGS, "--solver", "S", "--json"]),
        "launcher": shlex.join(base),
        "runs": runs,
        "bytecode": bytecode_status(Path(__file__).resolve().parents[1]),
        "pythondontwritebytecode": bool(os.environ.get("PYTHONDONTWRITEBYTECODE")),
        "ahead_of_time": ahead_status(),
        "baselines": {},
        "solvers": {},
    }
    wall: dict[str, list[float]] = {name: [] for name in [*baselines, *commands]}
    cpu: dict[str, list[float]] = {name: [] for name in wall}
    solve_s: dict[str, list[float]] = {s: [] for s in commands}
    info: dict[str, dict[str, Any]] = {s: {"exit_codes": [], "converged": []} for s in commands}
    errors: dict[str, str] = {}
    argvs = {**baselines, **commands}
    names = list(argvs)
    for r in range(-1, runs):  # round -1: the unmeasured warm-up
        k = max(r, 0) % len(names)
        for name in names[k:] + names[:k]:
            if name in errors:
                continue
            elapsed, code, stdout, stderr, cpu_s = timed_run(argvs[name])
            if code not in (0, 1) or (name in baselines and code != 0):
                lines = stderr.strip().splitlines()
                errors[name] = f"exit code {code}: {lines[-1] if lines else '(no stderr)'}"
                continue
            if r < 0:
                if name in info:
                    info[name]["first_run_s"] = elapsed
                continue
            wall[name].append(elapsed)
            cpu[name].append(cpu_s)
            if name in info:
                rep = _reported(stdout)
                info[name]["exit_codes"].append(code)
                info[name]["converged"].append(rep.get("converged"))
                t = rep.get("time_s")
                if isinstance(t, int | float) and math.isfinite(t):
                    solve_s[name].append(float(t))
        advance(progress, f"cold start: round {r + 2} of {runs + 1}", W_COLD * len(commands))
    for name in baselines:
        out["baselines"][name] = {
            "wall_s": summary(wall[name]),
            "cpu_s": summary(cpu[name]),
            "error": errors.get(name),
        }
    for s in commands:
        out["solvers"][s] = {
            "wall_s": summary(wall[s]),
            "cpu_s": summary(cpu[s]),
            "reported_time_s": summary(solve_s[s]),
            "first_run_s": info[s].get("first_run_s"),
            "exit_codes": info[s]["exit_codes"],
            "all_converged": bool(info[s]["converged"]) and all(info[s]["converged"]),
            "error": errors.get(s),
        }
    medians = {
        s: e["wall_s"]["median"]
        for s, e in out["solvers"].items()
        if e["error"] is None and math.isfinite(e["wall_s"]["median"])
    }
    worst = max(medians, key=medians.__getitem__) if medians else None
    out["worst_solver"] = worst
    out["worst_median_s"] = medians[worst] if worst else None
    out["errors"] = errors
    return out
