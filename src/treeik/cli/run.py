"""``treeik run`` and ``treeik compare``: scenario files run headless, with metrics and plots."""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

from treeik.errors import TreeikError
from treeik.resources import scenario_path
from treeik.runner import RunResult, TickCallback, compare, jsonable, run
from treeik.scenario import load_scenario
from treeik.solvers.base import is_com
from treeik.solvers.registry import check_backend, solver_names

SCENARIO_HELP = "scenario TOML file or bundled scenario name, e.g. 2r_circle (docs/scenarios.md)"


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "run",
        help="run a scenario headless: metrics.json, log.npz and plots",
        description=(
            "Run a scenario file: its frames follow their trajectories while the solver tracks "
            "them, per sample (newton mode, POE solvers) or per control tick with velocity "
            "feed-forward (differential mode, qp). Writes metrics.json, log.npz, path.png, "
            "joints.png and errors.png into --out. Exit 0 when the scenario's tolerance is met, "
            "1 when not, 2 on bad input."
        ),
    )
    p.add_argument("scenario", metavar="SCENARIO", help=SCENARIO_HELP)
    p.add_argument("--solver", choices=solver_names(), help="override the scenario's solver")
    p.add_argument("--backend", help="QP backend for qp (daqp, osqp, quadprog, clarabel)")
    p.add_argument("--duration", type=float, metavar="S", help="override the duration [s]")
    p.add_argument("--rate", type=float, metavar="HZ", help="override the rate [Hz]")
    p.add_argument("--out", metavar="DIR", help="output folder (default: runs/<scenario name>)")
    p.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    p.add_argument("--json", action="store_true", help="print metrics as one JSON object; quiet")
    viz = p.add_argument_group("live viewer")
    viz.add_argument(
        "--viz", action="store_true", help="stream the run to a browser viewer (viser) as it goes"
    )
    viz.add_argument(
        "--speed", type=float, default=1.0, help="playback speed with --viz, 1 = real time"
    )
    viz.add_argument(
        "--host",
        default="127.0.0.1",
        help="viewer address (default 127.0.0.1: this machine only; 0.0.0.0 exposes it)",
    )
    viz.add_argument("--port", type=int, default=8080, help="viewer port (default 8080; 0: any)")
    viz.add_argument(
        "--keep-open", action="store_true", help="with --viz, keep the viewer up after the run"
    )
    p.set_defaults(func=run_run)

    p = sub.add_parser(
        "compare",
        help="run a scenario with the QP and the POE baseline, side by side",
        description=(
            "Run the same scenario with qp (differential, feed-forward) and poe (newton, "
            "warm-started) and print a table of their metrics. With --out, each run's outputs go "
            "into DIR/<solver>/ and the table into DIR/compare.txt and DIR/compare.json. Exit 0 "
            "when every run meets its tolerance, 1 when not, 2 on bad input."
        ),
    )
    p.add_argument("scenario", metavar="SCENARIO", help=SCENARIO_HELP)
    p.add_argument(
        "--solvers", default="qp,poe", help="comma-separated solvers to compare (default qp,poe)"
    )
    p.add_argument("--duration", type=float, metavar="S", help="override the duration [s]")
    p.add_argument("--rate", type=float, metavar="HZ", help="override the rate [Hz]")
    p.add_argument("--out", metavar="DIR", help="write the runs and the table here")
    p.add_argument("--json", action="store_true", help="print one JSON object; quiet")
    p.set_defaults(func=run_compare)


def run_run(args: argparse.Namespace, on_tick: TickCallback | None = None) -> int:
    """The ``run`` subcommand; ``on_tick`` lets a viewer follow the run."""
    scenario = load_scenario(scenario_path(args.scenario))
    if args.backend is not None:
        check_backend(args.backend)
    viewer = None
    if getattr(args, "viz", False):
        from treeik.viewer.scene import Pacer, Viewer, print_start

        pacer = Pacer(args.speed)  # checks the speed before a server starts
        frames = [f.frame for f in scenario.frames if not is_com(f.frame)]
        viewer = Viewer(scenario.model, frames, host=args.host, port=args.port)
        viewer.draw_scenario(scenario)
        print_start(viewer.url, args.host, stream=sys.stderr if args.json else None)
        on_tick = viewer.tick_callback(duration=args.duration or scenario.duration, pacer=pacer)
    try:
        result = run(
            scenario,
            solver=args.solver,
            backend=args.backend,
            duration=args.duration,
            rate=args.rate,
            on_tick=on_tick,
            progress=not args.json and viewer is None,
        )
        if viewer is not None and args.keep_open:
            print("treeik run: run finished; viewer still open (Ctrl-C to stop)", file=sys.stderr)
            _wait_for_interrupt()
    finally:
        if viewer is not None:
            viewer.close()
    out = Path(args.out) if args.out else Path("runs") / scenario.name
    result.save(out, plots=not args.no_plots)
    metrics = result.metrics()
    if args.json:
        print(json.dumps(jsonable({**metrics, "out": str(out)})))
    else:
        print(summary(result))
        print(f"wrote {out}/: metrics.json, log.npz" + ("" if args.no_plots else ", PNG plots"))
    return 0 if result.passed else 1


def _wait_for_interrupt() -> None:
    try:
        while True:
            time.sleep(0.5)
    except KeyboardInterrupt:
        pass


def summary(result: RunResult) -> str:
    """A few human-readable lines about one run."""
    m = result.metrics()
    lines = [
        f"scenario {m['scenario']} on {m['model']}: solver {m['solver']} ({m['mode']}), "
        f"{m['samples']} samples at {m['rate_hz']:g} Hz over {m['duration_s']:g} s",
        f"{'frame':<12}{'max pos [m]':>14}{'rms pos [m]':>14}{'max rot [rad]':>15}"
        f"{'rms rot [rad]':>15}",
    ]
    for f, e in m["frames"].items():
        rot = (
            ("-", "-")
            if e["position_only"]
            else (
                f"{e['max_rotation_error_rad']:.3e}",
                f"{e['rms_rotation_error_rad']:.3e}",
            )
        )
        lines.append(
            f"{f:<12}{e['max_position_error_m']:>14.3e}{e['rms_position_error_m']:>14.3e}"
            f"{rot[0]:>15}{rot[1]:>15}"
        )
    lines.append(
        f"min joint-limit margin {m['min_limit_margin']:.4g} ({m['min_limit_margin_joint']}); "
        f"step time median {1e3 * m['step_time_median_s']:.3f} ms, "
        f"p95 {1e3 * m['step_time_p95_s']:.3f} ms; real-time factor {m['real_time_factor']:.3g}"
    )
    verdict = "PASS" if m["passed"] else "FAIL: " + "; ".join(m["failures"])
    lines.append(f"tolerance {json.dumps(m['tolerance'])}: {verdict}")
    return "\n".join(lines)


def compare_table(results: list[RunResult]) -> str:
    """Metrics of several runs of one scenario, one column per solver."""
    metrics = [r.metrics() for r in results]
    rows: list[tuple[str, list[str]]] = [
        ("mode", [m["mode"] for m in metrics]),
        ("rate [Hz]", [f"{m['rate_hz']:g}" for m in metrics]),
    ]
    for f in results[0].frames:
        for key, label in (
            ("max_position_error_m", "max pos [m]"),
            ("rms_position_error_m", "rms pos [m]"),
            ("max_rotation_error_rad", "max rot [rad]"),
            ("rms_rotation_error_rad", "rms rot [rad]"),
        ):
            if "rotation" in key and metrics[0]["frames"][f]["position_only"]:
                continue
            rows.append((f"{f} {label}", [f"{m['frames'][f][key]:.3e}" for m in metrics]))
    rows += [
        ("min limit margin", [f"{m['min_limit_margin']:.4g}" for m in metrics]),
        ("step median [ms]", [f"{1e3 * m['step_time_median_s']:.3f}" for m in metrics]),
        ("step p95 [ms]", [f"{1e3 * m['step_time_p95_s']:.3f}" for m in metrics]),
        ("real-time factor", [f"{m['real_time_factor']:.3g}" for m in metrics]),
        ("tolerance met", ["yes" if m["passed"] else "NO" for m in metrics]),
    ]
    width = max(len(r[0]) for r in rows) + 2
    col = max(14, *(len(m["solver"]) + 2 for m in metrics))
    head = f"{'scenario ' + results[0].scenario.name:<{width}}" + "".join(
        f"{m['solver']:>{col}}" for m in metrics
    )
    body = [f"{label:<{width}}" + "".join(f"{v:>{col}}" for v in vals) for label, vals in rows]
    return "\n".join([head, "-" * len(head), *body])


def run_compare(args: argparse.Namespace) -> int:
    scenario = load_scenario(scenario_path(args.scenario))
    solvers = [s.strip() for s in args.solvers.split(",") if s.strip()]
    if not solvers:
        raise TreeikError("--solvers is empty; give comma-separated solver names")
    for s in solvers:
        if s not in solver_names():
            raise TreeikError(
                f"--solvers: unknown solver {s!r}; valid solvers: {', '.join(solver_names())}"
            )
    results = compare(
        scenario, solvers, duration=args.duration, rate=args.rate, progress=not args.json
    )
    table = compare_table(results)
    payload: dict[str, Any] = {
        "scenario": scenario.name,
        "runs": {r.solver: r.metrics() for r in results},
    }
    if args.out:
        out = Path(args.out)
        for r in results:
            r.save(out / r.solver)
        (out / "compare.txt").write_text(table + "\n")
        (out / "compare.json").write_text(json.dumps(jsonable(payload), indent=2) + "\n")
    if args.json:
        print(json.dumps(jsonable(payload)))
    else:
        print(table)
        if args.out:
            print(f"wrote {args.out}/: compare.txt, compare.json, one folder per solver")
    return 0 if all(r.passed for r in results) else 1
