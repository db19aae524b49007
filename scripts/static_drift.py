"""Did the static solvers get slower? Two treeik source trees timed alternately (A B B A ...).

Each run is a new process with one tree's ``src`` first on its path (build each tree's
ahead-of-time kernels first). A run solves the same problems as the bench's static sections —
the seed tree (3 frames, from home), the bundled humanoid (5 full poses, from home), ``--model``
if given, and the E3 chain from random starts next to ``modern_robotics.IKinSpace`` (the bench's
peers section; skipped when it is not installed) — each problem ``--repeats`` times, keeping the
fastest (wall and CPU): on a loaded host the minimum of a few repeats is far steadier than one
timing. Printed per figure: each tree's median over runs, and the new/old ratio of runs paired
in order (min, median, max). Also each tree's hash of every returned q and flag: the same hash
means the same solutions. IKinSpace is the same code for both trees: its ratio is the noise::

    git worktree add --detach /tmp/old e20db9c   # and build its kernels there
    python scripts/static_drift.py /tmp/old/src src --rounds 3
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path
from typing import Any


def _solve_rows(args: argparse.Namespace, out: dict[str, Any], h: Any) -> None:
    """Fastest of ``repeats`` solves per problem for poe and poe-lm on every row."""
    import numpy as np

    from treeik.bench.config import SEED_FRAMES, TOL_POS, TOL_ROT
    from treeik.bench.problems import make_bench_solver, static_problems
    from treeik.bench.step import HUMANOID_FRAMES
    from treeik.model import load_model

    rows = [("seed", "seed_tree", list(SEED_FRAMES)), ("humanoid", "humanoid", HUMANOID_FRAMES)]
    if args.model:
        rows.append((Path(args.model).stem, args.model, args.frames.split(",")))
    for label, spec, frames in rows:
        model = load_model(spec)
        problems = static_problems(model, args.n, np.random.default_rng([0, 8]), list(frames))
        names = ["poe", "poe-lm"]
        solvers = {s: make_bench_solver(s, model) for s in names}
        home = model.home_q()
        rec: dict[str, list[list[float]]] = {s: [[], [], []] for s in names}
        for i, (targets, _) in enumerate(problems):
            k = i % len(names)
            for s in names[k:] + names[:k]:
                wall, cpu = [], []
                for _ in range(args.repeats):
                    c0, w0 = time.process_time(), time.perf_counter()
                    res = solvers[s].solve(targets, home.copy(), tol_pos=TOL_POS, tol_rot=TOL_ROT)
                    wall.append(time.perf_counter() - w0)
                    cpu.append(time.process_time() - c0)
                rec[s][0].append(min(wall))
                rec[s][1].append(min(cpu))
                rec[s][2].append(res.iterations)
                h.update(np.ascontiguousarray(res.q).tobytes() + bytes([bool(res.converged)]))
        for s in names:
            out[f"{label} {s} wall [us]"] = statistics.median(rec[s][0]) * 1e6
            out[f"{label} {s} cpu [us]"] = statistics.median(rec[s][1]) * 1e6
            out[f"{label} {s} iterations"] = sum(rec[s][2])


def _peers(args: argparse.Namespace, out: dict[str, Any], h: Any) -> None:
    """The E3 chain from random starts: poe and IKinSpace, fastest of ``repeats`` each."""
    import numpy as np

    try:
        import modern_robotics as mr
    except ImportError:
        return
    from treeik.bench.config import TOL_POS, TOL_ROT
    from treeik.bench.problems import make_bench_solver, static_problems
    from treeik.model import load_model
    from treeik.poe import PoeTree

    model = load_model("seed_tree")
    tree = PoeTree(model)
    fc = tree.frame("E3")
    chain = list(fc.chain)
    poe = make_bench_solver("poe", model)
    rec: dict[str, list[float]] = {"poe": [], "IKinSpace": []}
    for targets, q in static_problems(model, args.n, np.random.default_rng([0, 3]), ["E3"]):
        theta0 = tree.theta(q)[chain]
        for who in rec:
            best = np.inf
            for _ in range(args.repeats):
                t0 = time.perf_counter()
                if who == "poe":
                    res = poe.solve(targets, q.copy(), tol_pos=TOL_POS, tol_rot=TOL_ROT)
                else:
                    mr.IKinSpace(tree.S[:, chain], fc.M, targets[0].T_world_target, theta0,
                                 TOL_ROT, TOL_POS)  # fmt: skip
                best = min(best, time.perf_counter() - t0)
            rec[who].append(best)
        h.update(res.q.tobytes())
    for who, t in rec.items():
        out[f"E3 {who} wall [us]"] = statistics.median(t) * 1e6
    ratios = [m / p for m, p in zip(rec["IKinSpace"], rec["poe"], strict=True)]
    out["E3 IKinSpace / poe"] = statistics.median(ratios)


def child(args: argparse.Namespace) -> None:
    """One run in this process's treeik: its figures as one JSON line on stdout."""
    import treeik
    from treeik.solvers import newton_jit

    newton_jit.warm_up()
    h = hashlib.sha256()
    out: dict[str, Any] = {"src": str(Path(treeik.__file__).parents[1]), "load": os.getloadavg()}
    _peers(args, out, h)
    _solve_rows(args, out, h)
    out["hash"] = h.hexdigest()[:12]
    print(json.dumps(out))


def _run(src: str, argv: list[str]) -> dict[str, Any]:
    env = dict(os.environ, PYTHONPATH=str(Path(src).resolve()))
    cmd = [sys.executable, str(Path(__file__).resolve()), "--child", *argv]
    done = subprocess.run(cmd, env=env, cwd="/", capture_output=True, text=True, check=True)
    return json.loads(done.stdout.splitlines()[-1])  # type: ignore[no-any-return]


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("old", nargs="?", help="the first tree's src folder")
    p.add_argument("new", nargs="?", help="the second tree's src folder")
    p.add_argument("--rounds", type=int, default=3, help="rounds of A B B A (default 3)")
    p.add_argument("--n", type=int, default=100, help="problems per row (default 100)")
    p.add_argument("--repeats", type=int, default=5, help="solves per problem (default 5)")
    p.add_argument("--model", help="an MJCF file to add as a row (needs --frames)")
    p.add_argument("--frames", help="its frames, comma-separated")
    p.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.child:
        return child(args)
    if not (args.old and args.new) or bool(args.model) != bool(args.frames):
        p.error("give two src folders, and --model with --frames")
    argv = [f"--n={args.n}", f"--repeats={args.repeats}"]
    argv += [f"--model={args.model}", f"--frames={args.frames}"] if args.model else []
    runs: dict[str, list[dict[str, Any]]] = {args.old: [], args.new: []}
    for _ in range(args.rounds):
        for src in (args.old, args.new, args.new, args.old):
            runs[src].append(_run(src, argv))
            print(f"{src}: load {runs[src][-1]['load'][0]:.1f}", file=sys.stderr)
    old, new = runs[args.old], runs[args.new]
    print("hashes: old", sorted({r["hash"] for r in old}), "new", sorted({r["hash"] for r in new}))
    print(f"{'figure':28s}{'old':>10s}{'new':>10s}   new/old paired: min median max")
    for key in [k for k in old[0] if k not in ("src", "load", "hash")]:
        a, b = [r[key] for r in old], [r[key] for r in new]
        pr = sorted(y / x for x, y in zip(a, b, strict=True))
        print(f"{key:28s}{statistics.median(a):10.4g}{statistics.median(b):10.4g}   "
              f"{pr[0]:.2f} {statistics.median(pr):.2f} {pr[-1]:.2f}")  # fmt: skip


if __name__ == "__main__":
    main()
