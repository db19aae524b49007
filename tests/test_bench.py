"""``treeik bench --quick`` runs end to end: sections present, rates in [0, 1], ratios finite,
JSON and Markdown written where asked (folders created), nothing on stderr when it is not a
terminal. Harness correctness only: no timing is asserted."""

from __future__ import annotations

import fcntl
import json
import math
import os
import re
import select
import struct
import subprocess
import sys
import termios
from pathlib import Path

import mujoco
import numpy as np
import pytest

from treeik import bench
from treeik.bench import report, report_batch, report_static
from treeik.bench.coldstart import bench_cold_start
from treeik.bench.config import BenchConfig
from treeik.bench.timing import advance, progress_bar
from treeik.errors import ConfigurationError
from treeik.model import RobotModel
from treeik.solvers.registry import solver_names


def _strict_json(text: str):
    def refuse(name: str):
        raise ValueError(f"not JSON: {name}")

    return json.loads(text, parse_constant=refuse)


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory):
    """The real command in a new process, stderr a pipe (not a terminal), into folders that do
    not exist yet."""
    root = tmp_path_factory.mktemp("bench")
    out, js = root / "new" / "deeper" / "benchmarks.md", root / "raw" / "bench.json"
    proc = subprocess.run(
        [sys.executable, "-m", "treeik", "bench", "--quick", "--out", str(out), "--json", str(js)],
        capture_output=True,
        text=True,
        timeout=1800,
        cwd=root,
    )
    return proc, out, js


def _rates(results):
    for starts in results["static"]["starts"].values():
        for row in starts.values():
            yield row["success_rate"]
    for starts in results["peers"].get("starts", {}).values():
        for who in ("poe", "IKinSpace"):
            yield starts[who]["success_rate"]
            yield starts[who]["success_in_limits_rate"]
    for row in results["scaling"]["rows"]:
        for s in row.get("static", {}).values():
            yield s["success_rate"]


def test_quick_bench_writes_every_section(quick_run):
    proc, out, js = quick_run
    assert proc.returncode == 0, proc.stderr
    results = _strict_json(js.read_text())
    for key in (
        "machine",
        "step",
        "collision",
        "static",
        "peers",
        "scaling",
        "cold_start",
        "targets",
        "retarget",
        "batch",
    ):
        assert key in results
    rows = results["retarget"]["rows"]
    assert {r["robot"] for r in rows} >= {"humanoid"} and all(r["loop_fps"] > 0 for r in rows)
    assert all(r["limit_violations"] == 0 and r["keypoint_rms_m"] < 0.05 for r in rows)
    assert set(results["retarget"]["targets"]) >= {"fps", "stance_drift", "keypoint_rms"}
    col = results["collision"]  # same limit, same pairs: the same Δq as stock mink
    assert col["pairs"] == 99 and col["pairs_within_detection"] > 0  # the exclusion rule's pairs
    assert col["max_abs_dq_diff"] < 1e-9 and col["max_abs_dq_diff_off"] < 1e-9
    pool = [r for r in results["batch"]["rows"] if r["executor"] == "pool"]
    assert {(r["kind"], r["workers"]) for r in pool} == {
        (k, w) for k in ("solve", "retarget", "clips", "clips10") for w in (1, 2)
    }
    assert all(r["throughput"] > 0 and r["task_cpu_s"] > 0 for r in pool)
    assert results["machine"]["cpu"] and results["machine"]["versions"]["mujoco"]
    assert results["static"]["n"] == 100
    assert results["static"]["starts"], "no static solver ran"
    rates = list(_rates(results))
    assert rates and all(0.0 <= r <= 1.0 for r in rates)
    assert set(results["targets"]) == {
        "step_ratio",
        "static_success",
        "static_median",
        "peer_speedup",
        "humanoid_tick",
        "static_rows",
        "cold_start",
    }
    # Issue 17 item 3: static rows on both humanoids, judged with the scaling trees.
    static_rows = {r["label"]: r for r in results["static_rows"]}
    assert {"treeik humanoid", "gymnasium humanoid"} <= set(static_rows)
    for row in static_rows.values():
        assert row["static"]["poe-lm"]["n"] == 20 and row["static"]["qp"]["n"] == 5
    judged = results["targets"]["static_rows"]
    assert judged["solver"] in ("poe", "poe-lm") and 0.0 <= judged["value"] <= 1.0
    assert len(judged["cases"]) == 2 + len(results["scaling"]["rows"])
    text = out.read_text()
    assert "**Which solver.**" in text and "static IK >= 99.9% on humanoids" in text
    for heading in (
        "## Targets",
        "## Step latency",
        "## Collision avoidance",
        "## Static IK",
        "## Static IK on humanoids",
        "## Peers",
        "## Scaling",
        "## Cold start",
        "## Retargeting",
        "## Batches",
    ):
        assert heading in text
    assert (out.parent / "img" / "bench_scaling.png").stat().st_size > 0


def test_quick_bench_robot_rows_tick_like_stock_mink(quick_run):
    """The humanoid rows ran treeik, stock mink and pink; treeik's Δq is stock mink's."""
    _, out, js = quick_run
    results = _strict_json(js.read_text())
    rows = {r["label"]: r for r in results["step_rows"]}
    assert {"treeik humanoid", "gymnasium humanoid"} <= set(rows)
    for label, row in rows.items():
        assert set(row["times"]) == {"stock", "treeik", "pink"}, (label, row.get("pink_missing"))
        assert row["max_abs_dq_diff"] < 1e-9, label
        assert math.isfinite(row["ratio_treeik_over_pink"]["median"]), label
    assert rows["treeik humanoid"]["nv"] == 35 and rows["treeik humanoid"]["free_base"]
    target = results["targets"]["humanoid_tick"]
    assert target["rows"] == ["treeik humanoid"]  # gymnasium's has 17 joints: not judged
    assert "## Step latency on robots" in out.read_text()


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--model", "humanoid"], "--model and --frames go together"),
        (["--frames", "pelvis"], "--model and --frames go together"),
        (["--model", "humanoid", "--frames", "pelvis,nope"], "nope"),
        (["--model", "no_such_robot.xml", "--frames", "a"], "no_such_robot.xml"),
    ],
)
def test_bench_model_row_refuses_bad_input_at_once(argv, message):
    """A bad --model/--frames row fails with one line and exit code 2 before any measuring."""
    proc = subprocess.run(
        [sys.executable, "-m", "treeik", "bench", "--quick", *argv],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 2
    assert message in proc.stderr and len(proc.stderr.strip().splitlines()) == 1
    assert proc.stdout == ""


def test_quick_bench_out_creates_its_folders_and_records_its_command(quick_run):
    proc, out, js = quick_run
    assert proc.returncode == 0, proc.stderr
    assert out.is_file() and js.is_file()
    command = f"treeik bench --quick --seed 0 --out {out} --json {js}"
    assert f"Generated by `{command}`" in out.read_text()
    assert _strict_json(js.read_text())["command"] == command
    assert f"report: {out}" in proc.stdout


def test_quick_bench_keeps_stderr_clean_off_a_terminal(quick_run):
    proc, _, _ = quick_run
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr == ""  # no progress bar, no warnings
    assert "cold_start" in proc.stdout


def test_quick_bench_cold_start_measures_every_solver(quick_run):
    _, _, js = quick_run
    cold = _strict_json(js.read_text())["cold_start"]
    assert set(cold["solvers"]) == set(solver_names())
    assert cold["errors"] == {}
    for name, e in cold["solvers"].items():
        assert e["wall_s"]["n"] == BenchConfig.make(quick=True).cold_start_runs, name
        assert e["exit_codes"] == [0] * e["wall_s"]["n"], name
        assert e["all_converged"], name
        # the process does more than the solve it reports, and more than a bare interpreter
        assert e["wall_s"]["min"] > e["reported_time_s"]["median"] > 0, name
        assert e["wall_s"]["min"] > cold["baselines"]["python -c pass"]["wall_s"]["min"], name
    assert cold["worst_median_s"] == max(e["wall_s"]["median"] for e in cold["solvers"].values())
    target = _strict_json(js.read_text())["targets"]["cold_start"]
    assert target["value"] == cold["worst_median_s"]
    assert target["hit"] == (cold["worst_median_s"] <= 0.5)


def test_cold_start_reports_a_failing_command():
    cold = bench_cold_start(BenchConfig(cold_start_runs=1), ["no-such-solver"])
    err = cold["solvers"]["no-such-solver"]["error"]
    assert err.startswith("exit code 2: ") and "unknown solver" in err
    assert cold["worst_solver"] is None and set(cold["errors"]) == {"no-such-solver"}
    base = cold["baselines"]["python -c pass"]
    assert base["wall_s"]["n"] == base["cpu_s"]["n"] == 1
    # one thread: its CPU time (user + system) is some of its wall time, not more
    assert 0 < base["cpu_s"]["min"] <= base["wall_s"]["min"]
    # what the processes found on disk: treeik's bytecode and the POE loop's ahead-of-time build
    bc = cold["bytecode"]
    assert bc["modules"] > 50 and 0 <= bc["current_pyc"] <= bc["modules"]
    ahead = cold["ahead_of_time"]
    assert ahead["poe_loop"] is None or Path(ahead["poe_loop"]).is_file()
    prose = "\n".join(report_static.render_cold_start(cold))
    assert f"{bc['current_pyc']} of treeik's {bc['modules']} modules had a current .pyc" in prose
    built = "had its ahead-of-time build" in prose
    assert built == (ahead["poe_loop"] is not None and not ahead["disabled"])


def _read_all(fd: int) -> str:
    """Everything written to a pty so far (one os.read may return only the first chunk)."""
    chunks = []
    while select.select([fd], [], [], 0.5)[0]:
        try:
            chunk = os.read(fd, 65536)
        except OSError:  # the slave end is closed and drained
            break
        if not chunk:
            break
        chunks.append(chunk)
    os.close(fd)
    return b"".join(chunks).decode()


def test_progress_bar_draws_on_a_terminal_only(capsys, monkeypatch):
    bar = progress_bar(10)  # stderr is pytest's capture here: not a terminal
    advance(bar, "step: daqp", 5)
    bar.close()
    assert capsys.readouterr().err == ""
    master, slave = os.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 100, 0, 0))  # 100 columns
    with os.fdopen(slave, "w") as tty:
        monkeypatch.setattr(sys, "stderr", tty)
        bar = progress_bar(10)
        advance(bar, "step: daqp", 5)
        bar.close()
        off = progress_bar(10, enabled=False)
        advance(off, "static", 5)
        off.close()
    drawn = _read_all(master)
    assert "50%" in drawn and "step: daqp" in drawn and "100%" not in drawn
    assert "static" not in drawn


def test_quick_bench_ratios_are_finite(quick_run):
    _, _, js = quick_run
    results = json.loads(js.read_text())
    for backend, entry in results["step"]["backends"].items():
        if "times" not in entry:
            continue
        for share in entry["split_share_of_stock"].values():
            assert math.isfinite(share) and share > 0, backend
        if "ratio_treeik_over_stock" in entry:
            assert math.isfinite(entry["ratio_treeik_over_stock"]["median"])
    for starts in results["peers"].get("starts", {}).values():
        assert math.isfinite(starts["speedup_all"]["median"])
    for row in results["scaling"]["rows"]:
        assert row["step_s"]["stock"]["median"] > 0


def test_interleaving_rotates_the_order():
    calls: list[str] = []
    bench.interleaved_times(
        {"a": lambda: calls.append("a"), "b": lambda: calls.append("b")}, rounds=3, inner=1
    )
    assert calls == ["a", "b", "a", "b", "b", "a", "a", "b"]  # warm-up, then rotating rounds


def test_paired_ratio_and_summary():
    r = bench.paired_ratio([2.0, 4.0, 6.0], [1.0, 2.0, 0.0])  # a zero denominator is dropped
    assert r["n"] == 2 and r["median"] == pytest.approx(2.0)
    assert math.isnan(bench.summary([])["median"])


@pytest.mark.parametrize(("joints", "frames"), [(6, 1), (12, 3), (48, 8)])
def test_scaling_tree_has_the_requested_size(joints, frames):
    mj = mujoco.MjModel.from_xml_string(bench.scaling_tree_xml(joints, frames, seed=3))
    model = RobotModel(mj)
    assert model.nv == joints
    assert sorted(model.site_names()) == sorted(f"tip{b}" for b in range(frames))
    assert bench.scaling_tree_xml(joints, frames, 3) == bench.scaling_tree_xml(joints, frames, 3)
    lo, hi = model.lower_upper()
    q = bench.random_q(model, np.random.default_rng(0))
    assert np.all(q >= lo) and np.all(q <= hi)


def _static_summary(n: int, rate: float, median_s: float, its: float, per_it_s: float) -> dict:
    return {
        "n": n,
        "success_rate": rate,
        "time_s": {"median": median_s},
        "iterations_median": its,
        "per_iteration_s": per_it_s,
    }


def test_missed_targets_say_by_how_much_and_why():
    """A missed static-rows target names each missed row with its gap and why (unsolved count
    and restart budget, joints per branch of a tree, iterations × cost per iteration); a missed
    cold start splits the slowest solver's time into interpreter, imports, solve and the rest."""
    from treeik.bench.targets import _cold_split, judge_static_rows
    from treeik.solvers.policy import DEFAULT_RESTARTS

    g1 = _static_summary(1000, 1.0, 1.2e-3, 80, 15e-6)
    g1.update(first_descent_rate=0.125, restarts_mean=4.25)
    rows = [{"label": "g1", "joints": 29, "static": {"poe-lm": g1}}]
    trees = [
        {
            "joints": 24,
            "frames": 3,
            "static": {"poe-lm": _static_summary(1000, 0.995, 0.9e-3, 60, 15e-6)},
        },
        {
            "joints": 60,
            "frames": 8,
            "static": {"poe-lm": _static_summary(1000, 0.9, 30e-3, 700, 40e-6)},
        },
    ]
    sr = judge_static_rows(rows, trees)
    assert sr["hit"] is False and sr["solver"] == "poe-lm"
    assert sr["misses"] == ["g1: median 1.20 ms", "tree 24×3: 99.5%", "tree 60×8: 90.0%"]
    why = sr["reasons"]
    assert why[0] == (
        "g1: median 1.20 ms = 80 iterations (restarts included) at 15.0 µs each, Python's "
        "share of a restart included; the first descent from home solved 12.5% of the "
        "problems, the rest restarted (4.25 restarts a solve on average)"
    )
    assert why[1].startswith(
        f"tree 24×3: 5 of 1000 unsolved after up to {DEFAULT_RESTARTS} restarts "
        "(6 joints per branch"
    )
    assert (
        why[2].startswith("tree 60×8: 100 of 1000 unsolved") and "6.75 joints per branch" in why[2]
    )
    cold = {
        "worst_solver": "poe",
        "baselines": {
            "python -c pass": {"wall_s": {"median": 0.05}},
            "treeik --version": {"wall_s": {"median": 0.07}},
        },
        "solvers": {"poe": {"wall_s": {"median": 0.56}, "reported_time_s": {"median": 0.001}}},
    }
    split = _cold_split(cold)
    assert split == pytest.approx(
        {
            "wall_s": 0.56,
            "interpreter_s": 0.05,
            "imports_s": 0.02,
            "solve_s": 0.001,
            "rest_s": 0.489,
        }
    )
    lines = report._render_reasons(
        {"static_rows": sr, "cold_start": {"hit": False, "solver": "poe", "split": split}}
    )
    assert lines[1] == "Why the misses missed (figures of this run):"
    assert lines[-1] == (
        "- cold start, poe: 0.56 s = 0.05 s the bare interpreter + 0.02 s treeik's imports and "
        "argument parser (`treeik --version` minus the interpreter) + 0.001 s the solve + 0.49 s "
        "the model, the solver's imports and set-up"
    )
    assert (
        report._render_reasons({"static_rows": {"reasons": []}, "cold_start": {"hit": True}}) == []
    )


def test_batch_section_says_how_much_a_task_slows_beside_a_second_worker():
    rows = [
        {"kind": "retarget", "executor": "pool", "workers": 1, "task_cpu_s": 0.400},
        {"kind": "retarget", "executor": "pool", "workers": 2, "task_cpu_s": 0.452},
        {"kind": "solve", "executor": "ray", "workers": 1, "task_cpu_s": 0.250},
        {"kind": "solve", "executor": "ray", "workers": 2, "task_cpu_s": 0.240},
    ]
    growth = report_batch._task_cpu_growth(rows)
    assert growth == pytest.approx({"retarget pool": 13.0, "solve ray": -4.0})


def test_bench_only_runs_the_sections_it_names(tmp_path):
    """``--only static,cold_start``: those two sections in the JSON and the report, the other
    sections absent and their targets "not measured" (null in the JSON), the command line
    recorded with ``--only``; a misspelt section is refused at once, nothing written."""
    out, js = tmp_path / "b.md", tmp_path / "b.json"
    argv = [sys.executable, "-m", "treeik", "bench", "--quick", "--no-progress"]
    proc = subprocess.run(
        [*argv, "--only", "static,cold_start", "--out", str(out), "--json", str(js)],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stderr
    results = _strict_json(js.read_text())
    assert results["sections"] == ["static", "cold_start"]
    assert {"static", "cold_start"} <= set(results) and not {"step", "peers", "batch"} & set(
        results
    )
    targets = results["targets"]
    assert targets["static_success"]["hit"] is not None and targets["cold_start"]["hit"] is not None
    for key in ("step_ratio", "peer_speedup", "humanoid_tick", "static_rows"):
        assert targets[key]["hit"] is None, key
    assert "--only static,cold_start" in results["command"]
    md = out.read_text()
    assert "## Static IK (seed tree" in md and "## Cold start" in md
    assert "## Step latency" not in md and "## Batches" not in md
    assert "Sections run (`--only`): static, cold_start." in md
    bad = subprocess.run(
        [*argv, "--only", "static,stpe", "--out", str(tmp_path / "x.md")],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert bad.returncode == 2 and not (tmp_path / "x.md").exists()
    assert bad.stderr.strip().splitlines() == [
        "treeik bench: error: --only: unknown bench section(s) stpe; sections: step, step_rows, "
        "collision, static, static_rows, peers, scaling, cold_start, retarget, humanoids, batch"
    ]
    with pytest.raises(ConfigurationError, match=r"unknown bench section\(s\) nope"):
        bench.run_bench(quick=True, only=["nope"], progress=False)


def test_a_missed_timing_target_says_how_busy_the_host_was():
    """Beside a missed timing target (issue 25, item 12: "QP step 5.64x stock: miss" with
    nothing to say the host was busy): the load average at the run's start and end against
    the usable cores, and the spread of the repeats, in the JSON, the report and the lines
    the command prints; a hit gets none."""
    from treeik.bench.targets import judge_targets, note_load, target_lines

    ratios = {"median": 5.64, "p95": 7.2, "mean": 5.7, "min": 3.9, "n": 30}
    results = {
        "machine": {"load_average_1_5_15": [5.64, 4.0, 3.0], "cores_usable": 2},
        "step": {
            "backends": {"daqp": {"ratio_treeik_over_stock": ratios, "max_abs_dq_diff": 1e-13}},
            "judged_backend": "daqp",
            "judged_ratio": 5.64,
        },
    }
    t = judge_targets(results)
    sr = t["step_ratio"]
    assert sr["hit"] is False and sr["load"]["load_average_1m_start"] == 5.64
    assert sr["load"]["repeats"] == {"min": 3.9, "median": 5.64, "p95": 7.2, "n": 30, "unit": "x"}
    assert "load" not in t["static_success"]  # not measured: nothing to explain
    note_load(t, results, now=6.1)  # the end's load fixed, to check the words
    note = t["step_ratio"]["load_note"]
    assert note == (
        "host busy: load average 5.64 at the start and 6.10 at the end on 2 cores; "
        "repeats 3.9x min, 5.64x median, 7.2x p95 over 30"
    )
    assert t["step_ratio"]["load"]["busy"] is True
    assert any(line.startswith("step_ratio      MISS") and note in line for line in target_lines(t))
    assert any(note in line and "**miss**" in line for line in report._render_targets(t))
    json.dumps(t, allow_nan=False)  # the JSON takes it as it is
    quiet = {**results, "machine": {"load_average_1_5_15": [0.3, 0.2, 0.1], "cores_usable": 2}}
    note_load(t, quiet, now=0.4)
    assert t["step_ratio"]["load_note"].startswith("host not busy: load average 0.30 at the start")
    results["step"]["judged_ratio"] = 0.1  # a hit: no note
    hit = judge_targets(results)["step_ratio"]
    assert hit["hit"] is True and "load_note" not in hit
    assert all("host" not in line for line in target_lines({"step_ratio": hit}))


def test_every_report_table_is_drawn_by_one_helper(quick_run):
    """Each table of the quick run's report has as many cells in every row as in its header,
    and no bench module writes a table row by hand (``markdown.table`` draws them all)."""
    _, out, _ = quick_run
    tables, current = [], []
    for line in out.read_text(encoding="utf-8").splitlines():
        if line.startswith("|"):
            current.append(line)
        elif current:
            tables.append(current)
            current = []
    assert len(tables) >= 13
    for t in tables:
        assert re.fullmatch(r"\|( --- \|)+", t[1]), t[:2]
        assert {line.count("|") for line in t} == {t[0].count("|")}, t
    from treeik.bench.markdown import table

    assert table(["a", "", "c"], [[1, "", 0]]) == [
        "| a | | c |",
        "| --- | --- | --- |",
        "| 1 | | 0 |",
    ]
    src = Path(bench.__file__).parent
    by_hand = [
        f"{p.name}:{n}"
        for p in sorted(src.glob("*.py"))
        if p.name != "markdown.py"
        for n, line in enumerate(p.read_text(encoding="utf-8").splitlines(), 1)
        if re.search(r"""(^|[\s(\[])f?["']\|[ -]""", line)
    ]
    assert not by_hand, by_hand


def test_the_retargeting_targets_show_their_goals_units():
    """The targets table gives each figure in its goal's unit (it printed the stance drift's
    metres as a bare 0.05997 beside "<= 5 mm")."""
    from treeik.bench.report_batch import render_retarget
    from treeik.bench.retarget import judge_retarget

    row = {"robot": "humanoid", "collision": False, "loop_fps": 2552.4,
           "stance_drift_max_m": 0.05997, "keypoint_rms_m": 0.01847,
           "limit_violations": 0, "speed_violations": 0}  # fmt: skip
    section = {"clip_s": 10.0, "runs": 1, "rows": [], "targets": judge_retarget([row])}
    lines = render_retarget(section)
    assert "| stance drift <= 5 mm | 59.97 mm | **miss** |" in lines
    assert "| keypoint RMS <= 3 cm | 18.5 mm | **hit** |" in lines
    assert "| >= 2,000 frames/s | 2,552 frames/s | **hit** |" in lines
    assert "| 0 joint-limit violations | 0 | **hit** |" in lines
