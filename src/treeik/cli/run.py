"""``treeik run`` and ``treeik compare``: scenario files run headless, with metrics and plots."""

from __future__ import annotations

import argparse
import contextlib
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

from treeik.atomic import write_atomic
from treeik.cli._common import (
    add_origin_arguments,
    cell,
    check_interrupt,
    check_viewer_options,
    interrupts_deferred,
    origin_settings,
    path_arg,
    table,
)
from treeik.errors import TreeikError
from treeik.jsonio import dumps
from treeik.resources import scenario_path
from treeik.solvers.registry import check_backend, solver_names

if TYPE_CHECKING:  # the runner (SciPy, the solvers) is imported when a command runs
    from treeik.runner import RunResult, TickCallback

SCENARIO_HELP = (
    "scenario TOML file or bundled scenario name, e.g. 2r_circle (the file format: python -m "
    "pydoc treeik.scenario)"
)


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "run",
        help="run a scenario headless: metrics.json, log.npz and plots",
        description=(
            "Run a scenario file: its frames follow their trajectories while the solver tracks "
            "them, per sample (newton mode, POE solvers) or per control tick with velocity "
            "feed-forward (differential mode, qp). Writes metrics.json, log.npz, path.png, "
            "joints.png and errors.png into --out. Exit codes: 0 the run met the scenario's "
            "tolerance; 1 it ran and missed it (a result, as a failed test is: the outputs are "
            "written either way, the FAIL line and metrics.json's failures name the bounds); 2 "
            "bad input (one line on stderr: the scenario, an option, --out); 130 interrupted "
            "before the run ended (Ctrl-C; with --viz --keep-open, the Ctrl-C that closes the "
            "viewer after the run gives 0 or 1)."
        ),
    )
    p.add_argument("scenario", metavar="SCENARIO", help=SCENARIO_HELP)
    p.add_argument("--solver", choices=solver_names(), help="override the scenario's solver")
    p.add_argument("--backend", help="QP backend for qp (daqp, osqp, quadprog, clarabel)")
    p.add_argument("--duration", type=float, metavar="S", help="override the duration [s]")
    p.add_argument("--rate", type=float, metavar="HZ", help="override the rate [Hz]")
    p.add_argument(
        "--out", type=path_arg, metavar="DIR", help="output folder (default: runs/<scenario name>)"
    )
    p.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    p.add_argument(
        "--collision",
        action=argparse.BooleanOptionalAction,
        help="turn the qp solver's collision avoidance on (the scenario's setting, else 'self' "
        "with its obstacles) or off; the pairs are measured either way (default: as the file)",
    )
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
    viz.add_argument(
        "--no-wait",
        action="store_true",
        help="with --viz, start the run at once instead of waiting for the first browser",
    )
    add_origin_arguments(viz)  # type: ignore[arg-type]  # a group takes the same arguments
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
    p.add_argument("--out", type=path_arg, metavar="DIR", help="write the runs and the table here")
    p.add_argument("--json", action="store_true", help="print one JSON object; quiet")
    p.set_defaults(func=run_compare)


def run_run(args: argparse.Namespace, on_tick: TickCallback | None = None) -> int:
    """The ``run`` subcommand; ``on_tick`` lets a viewer follow the run."""
    from treeik.runner import run
    from treeik.scenario import load_scenario
    from treeik.solvers.base import is_com

    check_viewer_options(args, ("--speed", getattr(args, "speed", 1.0) != 1.0),
                         ("--keep-open", getattr(args, "keep_open", False)),
                         ("--no-wait", getattr(args, "no_wait", False)))  # fmt: skip
    scenario = load_scenario(scenario_path(args.scenario))
    if args.backend is not None:
        check_backend(args.backend)
    # Bad overrides (a rate that makes too many samples) fail before a viewer starts.
    scenario.with_overrides(
        solver=args.solver, duration=args.duration, rate=args.rate, collision=args.collision
    )
    viewer = None
    viz = bool(getattr(args, "viz", False))
    closed = False  # the kept-open viewer closed by Ctrl-C: the run's verdict is the exit code
    # With a viewer, from the server's start: a Ctrl-C is flagged and raised at the checks
    # below (the waits, between samples), never inside viser's or threading's code, which it
    # left half done; a Ctrl-C while the scene is drawn stops it once drawn.
    with interrupts_deferred(raise_after=False) if viz else contextlib.nullcontext():
        try:
            if viz:
                from treeik.viewer.scene import Pacer, Viewer, print_start

                pacer = Pacer(args.speed)  # checks the speed before a server starts
                frames = [f.frame for f in scenario.frames if not is_com(f.frame)]
                viewer = Viewer(
                    scenario.model, frames, host=args.host, port=args.port, **origin_settings(args)
                )
                viewer.draw_scenario(scenario)
                check_interrupt()
                wait = not args.no_wait
                stream = sys.stderr if args.json else None
                print_start(viewer.url, args.host, stream=stream, wait=wait)
                duration = args.duration or scenario.duration
                on_tick = _checked(viewer.tick_callback(duration=duration, pacer=pacer))
            if viewer is not None and wait:
                # a run nobody sees would end before a browser connects
                while not viewer.wait_for_client(timeout=0.1):
                    check_interrupt()
            result = run(
                scenario,
                solver=args.solver,
                backend=args.backend,
                duration=args.duration,
                rate=args.rate,
                collision=args.collision,
                on_tick=on_tick,
                progress=not args.json and viewer is None,
                warn=_warn("run"),
            )
            if viewer is not None and args.keep_open:
                print(
                    "treeik run: run finished; viewer still open (Ctrl-C to stop)", file=sys.stderr
                )
                _wait_for_interrupt()
                closed = True
            elif viz:
                check_interrupt()
        finally:
            if viewer is not None:
                viewer.close()
    out = Path(args.out) if args.out else Path("runs") / scenario.name
    # A Ctrl-C while writing: the files whole, then exit 130 (after the Ctrl-C that closed a
    # kept-open viewer, a second one stops the save at once: the folder stays as it was).
    with interrupts_deferred(raise_after=not closed):
        result.save(out, plots=not args.no_plots)
    metrics = result.metrics()
    if args.json:
        print(dumps({**metrics, "out": str(out)}))
    else:
        print(summary(result))
        print(f"wrote {out}/: metrics.json, log.npz" + ("" if args.no_plots else ", PNG plots"))
    return 0 if result.passed else 1


def _warn(command: str) -> Callable[[str], None]:
    """One ``treeik CMD: warning: ...`` line on stderr."""
    return lambda message: print(f"treeik {command}: warning: {message}", file=sys.stderr)


def _checked(on_tick: TickCallback) -> TickCallback:
    """``on_tick`` that first raises a Ctrl-C flagged since the last sample."""

    def tick(t: float, q: Any, targets: Any) -> None:
        check_interrupt()
        on_tick(t, q, targets)

    return tick


def _wait_for_interrupt() -> None:
    try:
        while True:
            time.sleep(0.5)
            check_interrupt()
    except KeyboardInterrupt:
        pass


def summary(result: RunResult) -> str:
    """A few human-readable lines about one run (``-``: a part of the pose the frame does not
    track)."""
    m = result.metrics()
    lines = [
        f"scenario {m['scenario']} on {m['model']}: solver {m['solver']} ({m['mode']}), "
        f"{m['samples']} samples at {m['rate_hz']:g} Hz over {m['duration_s']:g} s",
    ]
    keys = ("max_position_error_m", "rms_position_error_m")
    keys += ("max_rotation_error_rad", "rms_rotation_error_rad")
    rows = [[f, *(cell(e[k], ".3e") for k in keys)] for f, e in m["frames"].items()]
    header = ["frame", "max pos [m]", "rms pos [m]", "max rot [rad]", "rms rot [rad]"]
    lines += table(header, rows)
    lines.append(
        f"min joint-limit margin {m['min_limit_margin']:.4g} ({m['min_limit_margin_joint']}); "
        f"step time median {1e3 * m['step_time_median_s']:.3f} ms, "
        f"p95 {1e3 * m['step_time_p95_s']:.3f} ms; real-time factor "
        + cell(m["real_time_factor"], ".3g")
    )
    c = m["collision"]
    if c is not None:
        lines.append(
            f"collision ({'on' if c['avoidance'] else 'off'}, {c['pairs']} pairs): closest "
            f"{c['closest_pair']} at {c['min_distance_m']:.4g} m (minimum_distance "
            f"{c['minimum_distance_m']:g} m); {c['ticks_in_penetration']} samples in penetration"
        )
    if m["failed_ticks"]:
        lines.append(
            f"{m['failed_ticks']} of {m['samples'] - 1} ticks failed and held their input "
            f"(last: {m['last_failure']})"
        )
    verdict = "PASS" if m["passed"] else "FAIL: " + "; ".join(m["failures"])
    lines.append(f"tolerance {dumps(m['tolerance'])}: {verdict}")
    return "\n".join(lines)


def compare_table(results: list[RunResult]) -> str:
    """Metrics of several runs of one scenario, one column per solver."""
    metrics = [r.metrics() for r in results]
    rows: list[list[str]] = [
        ["mode", *(m["mode"] for m in metrics)],
        ["rate [Hz]", *(f"{m['rate_hz']:g}" for m in metrics)],
    ]
    for f in results[0].frames:
        for key, label in (
            ("max_position_error_m", "max pos [m]"),
            ("rms_position_error_m", "rms pos [m]"),
            ("max_rotation_error_rad", "max rot [rad]"),
            ("rms_rotation_error_rad", "rms rot [rad]"),
        ):
            values = [m["frames"][f][key] for m in metrics]
            if all(v is None for v in values):
                continue  # a part of the pose this frame does not track
            rows.append([f"{f} {label}", *(cell(v, ".3e") for v in values)])
    rows += [
        ["min limit margin", *(f"{m['min_limit_margin']:.4g}" for m in metrics)],
        ["step median [ms]", *(f"{1e3 * m['step_time_median_s']:.3f}" for m in metrics)],
        ["step p95 [ms]", *(f"{1e3 * m['step_time_p95_s']:.3f}" for m in metrics)],
        ["real-time factor", *(cell(m["real_time_factor"], ".3g") for m in metrics)],
        ["tolerance met", *("yes" if m["passed"] else "NO" for m in metrics)],
    ]
    head, *body = table(
        [f"scenario {results[0].scenario.name}", *(m["solver"] for m in metrics)], rows, gap=4
    )
    return "\n".join([head, "-" * len(head), *body])


def run_compare(args: argparse.Namespace) -> int:
    from treeik.runner import compare
    from treeik.scenario import load_scenario, solver_supports_com

    scenario = load_scenario(scenario_path(args.scenario))
    solvers = [s.strip() for s in args.solvers.split(",") if s.strip()]
    if not solvers:
        raise TreeikError("--solvers is empty; give comma-separated solver names")
    for s in solvers:
        if s not in solver_names():
            raise TreeikError(
                f"--solvers: unknown solver {s!r}; valid solvers: {', '.join(solver_names())}"
            )
        if scenario.has_com and not solver_supports_com(s):
            capable = [n for n in solver_names() if solver_supports_com(n)]
            raise TreeikError(
                f"--solvers: {s!r} cannot track the centre of mass ([frames.com] in scenario "
                f"{scenario.name!r}); compare solvers that can: --solvers {','.join(capable)}"
            )
    results = compare(
        scenario,
        solvers,
        duration=args.duration,
        rate=args.rate,
        progress=not args.json,
        warn=_warn("compare"),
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
        write_atomic(out / "compare.txt", table + "\n")  # whole or absent, as each run's files
        write_atomic(out / "compare.json", dumps(payload, indent=2) + "\n")
    if args.json:
        print(dumps(payload))
    else:
        print(table)
        if args.out:
            print(f"wrote {args.out}/: compare.txt, compare.json, one folder per solver")
    return 0 if all(r.passed for r in results) else 1
