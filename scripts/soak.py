"""Soak test of the QP step: many ticks on random moving targets, every tick checked.

A benchmark script, not a timed test. On the seed tree (or ``--model``), the targets of every
site move along random smooth paths that change every ``--segment`` ticks: near the robot or
far outside its workspace, position-only or full poses with random orientations, with their
velocity as feed-forward. Every tick checks that q is finite and inside the joint limits (to
1e-9), and that a tick whose QP failed left q unchanged. RSS (and, with ``--tracemalloc``, the
Python heap) is sampled to show whether memory stays flat.

    python scripts/soak.py                 # 10^6 steps (about 3-5 minutes)
    python scripts/soak.py --steps 20000   # a quick look

Exit code 0 when every check held, 1 otherwise.
"""

from __future__ import annotations

import argparse
import gc
import json
import math
import os
import sys
import time
import tracemalloc

import numpy as np

from treeik.model import load_model
from treeik.solvers.base import Target
from treeik.solvers.qp import QPSolver

LIMIT_TOL = 1e-9  # [rad | m]


def rss_bytes() -> int:
    """Resident set size of this process [B] (Linux /proc)."""
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    """A uniformly random rotation matrix (from a normalised Gaussian quaternion)."""
    w, x, y, z = rng.normal(size=4)
    n = math.sqrt(w * w + x * x + y * y + z * z)
    w, x, y, z = w / n, x / n, y / n, z / n
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=1_000_000, help="QP steps (default 10^6)")
    ap.add_argument("--model", default="seed_tree", help="bundled model name or MJCF path")
    ap.add_argument("--segment", type=int, default=2000, help="ticks per random path segment")
    ap.add_argument("--dt", type=float, default=0.01, help="control tick [s]")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--backend", default="daqp")
    ap.add_argument("--tracemalloc", action="store_true", help="also trace the Python heap (slow)")
    ap.add_argument("--json", metavar="FILE", help="write the summary as JSON here")
    args = ap.parse_args(argv)
    if args.steps < 1 or args.segment < 1 or not args.dt > 0:
        ap.error("--steps and --segment must be >= 1, --dt > 0")

    model = load_model(args.model)
    solver = QPSolver(model, backend=args.backend, dt=args.dt)
    rng = np.random.default_rng(args.seed)
    frames = model.site_names()
    lo, hi = model.lower_upper()
    home = model.home_q()
    q = home.copy()
    centres = {f: T[:3, 3].copy() for f, T in model.fk(home, frames).items()}
    reach = float(max(np.linalg.norm(c) for c in centres.values()))

    sample_every = max(1, args.steps // 200)
    # Samples in preallocated arrays, so that recording them does not grow the heap measured.
    n_samples = args.steps // sample_every + 2
    at = np.zeros(n_samples, dtype=np.int64)  # step of each sample
    rss = np.zeros(n_samples, dtype=np.int64)  # [B]
    heap = np.zeros(n_samples, dtype=np.int64)  # [B], traced Python heap (--tracemalloc)
    objects = np.zeros(n_samples, dtype=np.int64)  # live objects tracked by the GC
    n = 0
    if args.tracemalloc:
        tracemalloc.start()
    nonfinite = violations = failed = failed_moved = 0
    worst_violation = 0.0
    min_margin = math.inf
    kinds = {"near": 0, "far": 0, "pose": 0}
    t0 = time.perf_counter()
    step_time = 0.0
    paths: dict[str, tuple[np.ndarray, np.ndarray, float, np.ndarray, bool]] = {}
    for k in range(args.steps):
        if k % args.segment == 0:
            # New segment: per frame a centre, an amplitude vector, an angular frequency, a
            # fixed orientation and whether the target is position-only.
            far = rng.random() < 0.25
            pose = rng.random() < 0.3
            kinds["far" if far else "near"] += 1
            kinds["pose"] += int(pose)
            for f in frames:
                c = centres[f] + (rng.normal(size=3) * reach * (3.0 if far else 0.15))
                amp = rng.normal(size=3) * (reach * (1.0 if far else 0.1))
                omega = rng.uniform(0.2, 3.0)
                paths[f] = (c, amp, omega, random_rotation(rng), not pose)
        t = k * args.dt
        targets = []
        for f in frames:
            c, amp, omega, R, pos_only = paths[f]
            T = np.eye(4)
            T[:3, :3] = R
            T[:3, 3] = c + amp * math.sin(omega * t)
            targets.append(
                Target(
                    f,
                    T,
                    position_only=pos_only,
                    orientation_cost=0.0 if pos_only else 0.3,
                    linear_velocity=amp * (omega * math.cos(omega * t)),
                )
            )
        s0 = time.perf_counter()
        q_next = solver.step(q, targets)
        step_time += time.perf_counter() - s0
        if not np.all(np.isfinite(q_next)):
            nonfinite += 1
            q_next = home.copy()
        over = float(max(np.max(lo - q_next), np.max(q_next - hi)))
        if over > LIMIT_TOL:
            violations += 1
        worst_violation = max(worst_violation, over)
        min_margin = min(min_margin, model.limit_margin(q_next))
        if solver.last_status != "ok":
            failed += 1
            if not np.array_equal(q_next, np.clip(q, lo, hi)):
                failed_moved += 1
        q = q_next
        if k % sample_every == 0 or k == args.steps - 1:
            at[n], rss[n], objects[n] = k, rss_bytes(), len(gc.get_objects())
            if args.tracemalloc:
                heap[n] = tracemalloc.get_traced_memory()[0]
            n += 1
        if k and k % (args.steps // 10 or 1) == 0:
            print(f"  {k:>9d} steps, {time.perf_counter() - t0:7.1f} s", file=sys.stderr)
    wall = time.perf_counter() - t0

    # Growth after warm-up (the first 5% of the run): allocator pools and caches fill early.
    at, rss, heap, objects = at[:n], rss[:n], heap[:n], objects[:n]
    warm = int(np.argmax(at >= args.steps // 20))
    summary = {
        "model": model.name,
        "steps": args.steps,
        "segments": kinds,
        "wall_s": wall,
        "step_mean_us": 1e6 * step_time / args.steps,
        "nonfinite_steps": nonfinite,
        "limit_violations_over_1e-9": violations,
        "worst_limit_excess": worst_violation,
        "min_limit_margin": min_margin,
        # Ticks the solver's final clip into the joint range changed by more than 1e-9: the
        # QP's own bounds keep q + dq in range, so this should be 0 (the limit checks above
        # would pass anyway, since the clip runs last).
        "ticks_clipped_over_1e-9": solver.clipped_ticks,
        "qp_failures": failed,
        "qp_failures_that_moved_q": failed_moved,
        "rss_start_mb": rss[0] / 2**20,
        "rss_after_warmup_mb": rss[warm] / 2**20,
        "rss_end_mb": rss[-1] / 2**20,
        "rss_growth_after_warmup_mb": (rss[-1] - rss[warm]) / 2**20,
        "rss_max_mb": rss.max() / 2**20,
        "gc_objects_after_warmup": int(objects[warm]),
        "gc_objects_end": int(objects[-1]),
    }
    if args.tracemalloc:
        summary["heap_after_warmup_kb"] = heap[warm] / 1024
        summary["heap_end_kb"] = heap[-1] / 1024
        summary["heap_growth_after_warmup_kb"] = (heap[-1] - heap[warm]) / 1024
    ok = nonfinite == 0 and violations == 0 and failed_moved == 0 and solver.clipped_ticks == 0
    summary["passed"] = ok
    for key, val in summary.items():
        shown = f"{val:.4g}" if isinstance(val, float) else val
        print(f"{key:32s} {shown}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(summary, f, indent=2)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
