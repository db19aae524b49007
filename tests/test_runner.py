"""The runner: the report's 2R paths, the 3-frame tree under the QP, conflicts, limits, outputs."""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
import pytest

from treeik.runner import run
from treeik.scenario import load_scenario
from treeik.solvers.base import Solver, Target
from treeik.solvers.registry import make_solver

SCENARIOS = Path(__file__).resolve().parents[1] / "scenarios"


@pytest.mark.parametrize("name", ["2r_circle", "2r_line", "2r_square"])
def test_report_2r_paths_tracked_to_1e_6_by_poe_at_10_hz(name: str) -> None:
    sc = load_scenario(SCENARIOS / f"{name}.toml")
    r = run(sc, solver="poe")
    assert r.mode == "newton" and sc.rate == 10.0 and len(r.t) == 201  # t = 0:0.1:20
    assert r.frame_metrics["tool"].max_position < 1e-6
    # The line really reaches (3, 3), unlike the report's code.
    if name == "2r_line":
        np.testing.assert_allclose(r.p_actual["tool"][-1], [3, 3, 0], atol=1e-6)


class _NoFeedForward(Solver):
    """The QP with the targets' velocities removed: pure feedback, for comparison."""

    name = "qp"

    def __init__(self, inner: Solver):
        super().__init__(inner.model)
        self.inner = inner

    def _strip(self, targets: Sequence[Target] | Mapping[str, Target]) -> list[Target]:
        items = list(targets.values()) if isinstance(targets, Mapping) else list(targets)
        return [
            Target(t.frame, t.T_world_target, t.position_only, t.position_cost, t.orientation_cost)
            for t in items
        ]

    def solve(self, targets, q0=None, **kw):  # type: ignore[no-untyped-def, override]
        return self.inner.solve(self._strip(targets), q0, **kw)

    def step(self, q, targets, dt):  # type: ignore[no-untyped-def, override]
        return self.inner.step(q, self._strip(targets), dt)


def test_qp_tracks_three_frames_at_100_hz_with_feed_forward() -> None:
    sc = load_scenario(SCENARIOS / "tree_three_effectors.toml")
    r = run(sc)
    assert r.solver == "qp" and r.mode == "differential" and sc.rate == 100.0
    for f in ("E1", "E2", "E3"):
        m = r.frame_metrics[f]
        # Measured: max 1.1e-5 m, RMS 6e-6 m; the aim was 1 mm RMS.
        assert m.rms_position < 5e-5, (f, m)
        assert m.max_position < 1e-4, (f, m)
    assert r.min_limit_margin > 0
    # Without feed-forward the same QP lags by about one tick of motion (~1e-3 m here).
    lag = run(sc, solver=_NoFeedForward(make_solver("qp", sc.model)), duration=3.0)
    ff = run(sc, duration=3.0)
    for f in ("E1", "E2", "E3"):
        assert lag.frame_metrics[f].rms_position > 10 * ff.frame_metrics[f].rms_position


def test_conflict_gives_weighted_compromise_within_limits() -> None:
    sc = load_scenario(SCENARIOS / "tree_conflict.toml")
    r = run(sc)
    e2, e3 = r.frame_metrics["E2"], r.frame_metrics["E3"]
    # E2 (cost 10) stays far closer to its target than E3 (cost 1), which lags the 1 m pull.
    assert e2.max_position < 0.05 * e3.max_position
    assert 0.3 < e3.max_position < 0.9
    assert r.min_limit_margin >= 0 and r.passed


def test_joint_limits_are_reached_but_never_crossed() -> None:
    sc = load_scenario(SCENARIOS / "tree_joint_limits.toml")
    r = run(sc)
    lo, hi = sc.model.lower_upper()
    assert np.all(r.q >= lo - 1e-12) and np.all(r.q <= hi + 1e-12)
    j9, j5 = sc.model.joint("J9").qpos_adr, sc.model.joint("J5").qpos_adr
    assert hi[j9] - r.q[-1, j9] < 1e-4 and hi[j5] - r.q[-1, j5] < 1e-4
    assert r.frame_metrics["E2"].max_position < 0.05 and r.passed


def test_newton_mode_is_warm_started_with_report_iterations() -> None:
    sc = load_scenario(SCENARIOS / "2r_circle.toml")
    assert sc.solver.iterations == 10 and sc.solver.resolved_mode == "newton"
    calls: list[tuple[float, np.ndarray]] = []
    r = run(sc, duration=2.0, rate=5.0, on_tick=lambda t, q, targets: calls.append((t, q)))
    assert [round(t, 9) for t, _ in calls] == [
        0.0,
        0.2,
        0.4,
        0.6,
        0.8,
        1.0,
        1.2,
        1.4,
        1.6,
        1.8,
        2.0,
    ]
    assert r.initial is not None and r.initial["converged"]
    # Warm start: consecutive samples 0.2 s apart stay on the same elbow branch, close in q.
    assert np.max(np.abs(np.diff(r.q, axis=0))) < 0.2


def test_outputs_written(tmp_path: Path) -> None:
    sc = load_scenario(SCENARIOS / "tree_three_effectors.toml")
    r = run(sc, duration=1.0, rate=50.0)
    files = r.save(tmp_path)
    names = {p.name for p in files}
    assert names == {"metrics.json", "log.npz", "path.png", "joints.png", "errors.png"}
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert set(m["frames"]) == {"E1", "E2", "E3"}
    for key in ("min_limit_margin", "step_time_median_s", "step_time_p95_s", "real_time_factor"):
        assert isinstance(m[key], float)
    assert m["samples"] == 51 and m["passed"] is True
    log = np.load(tmp_path / "log.npz")
    assert log["q"].shape == (51, 9) and log["E1/p_target"].shape == (51, 3)
    np.testing.assert_allclose(log["E2/position_error"], r.position_error["E2"])
    for png in ("path.png", "joints.png", "errors.png"):
        assert (tmp_path / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def _files(folder: Path) -> dict[str, bytes]:
    """Every entry of ``folder`` (hidden ones too: a writer's temporary folder) by name."""
    return {p.name: p.read_bytes() if p.is_file() else b"<dir>" for p in folder.iterdir()}


def test_a_save_that_fails_midway_leaves_the_folder_as_it_was(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A plot that raises after metrics.json and log.npz are written (the disk full, a
    matplotlib error): the run folder is the previous run's, byte for byte, with nothing of
    the failed save in or beside it; a folder that did not exist is not made. Before:
    metrics.json and log.npz were already this run's beside the last run's plots, and a new
    folder was left with two of its files."""
    import errno

    from treeik import plots

    sc = load_scenario(SCENARIOS / "2r_line.toml")
    first, second = run(sc, duration=1.0), run(sc, duration=2.0)
    out = tmp_path / "runs" / "line"
    first.save(out)
    (out / "notes.txt").write_text("the user's\n")
    before = _files(out)
    assert {"metrics.json", "log.npz", "path.png", "joints.png", "errors.png"} < set(before)

    def full_disk(*args: object) -> Path:
        raise OSError(errno.ENOSPC, "No space left on device", "joints.png")

    monkeypatch.setattr(plots, "plot_joints", full_disk)
    for folder in (out, tmp_path / "runs" / "fresh"):
        with pytest.raises(OSError, match="No space left"):
            second.save(folder)
    assert _files(out) == before
    assert sorted(p.name for p in (tmp_path / "runs").iterdir()) == ["line"]
    monkeypatch.undo()
    written = second.save(out, plots=False)  # whole: this run's files, the old plots gone
    assert sorted(p.name for p in written) == ["log.npz", "metrics.json"]
    assert sorted(_files(out)) == ["log.npz", "metrics.json", "notes.txt"]
    assert json.loads((out / "metrics.json").read_text())["samples"] == len(second.t)
    assert sorted(p.name for p in (tmp_path / "runs").iterdir()) == ["line"]


# ---------------------------------------------------------------------- what a frame tracks
# E1 orientation-only (position free), E3 position-only along a line; seed tree, 1 s at 20 Hz.
PARTS = {
    "model": "seed_tree",
    "start": [0.1, 0.8, 0.4, -0.4, 0.4, 0.7, 0.9, 0.2, 1.6],
    "duration": 1.0,
    "rate": 20.0,
    "solver": {"name": "qp"},
    "tolerance": {"max_position": 1e-3, "max_rotation": 1e-3},
    "frames": {
        "E1": {"position_cost": 0.0, "trajectory": {"type": "hold"}},
        "E3": {
            "position_only": True,
            "tolerance": {"max_position": 1e-12},  # too tight on purpose: a FAIL line
            "trajectory": {"type": "line", "relative": True, "end": [0.05, 0.0, 0.0]},
        },
    },
}


def _parts_run(**kw):  # type: ignore[no-untyped-def]
    from treeik.scenario import scenario_from_dict

    return run(scenario_from_dict(PARTS, file="parts.toml"), **kw)


def test_untracked_parts_are_none_not_zero(tmp_path: Path) -> None:
    """The position of an orientation-only frame and the rotation of a position-only one are
    not measured: None in the metrics, null in metrics.json (they were exactly 0 before)."""
    r = _parts_run()
    e1, e3 = r.frame_metrics["E1"], r.frame_metrics["E3"]
    assert e1.max_position is None and e1.rms_position is None
    assert e1.max_rotation is not None and e1.max_rotation < 1e-3
    assert e3.max_rotation is None and e3.rms_rotation is None
    assert e3.max_position is not None and 0 < e3.max_position < 0.1
    r.save(tmp_path, plots=False)
    frames = json.loads((tmp_path / "metrics.json").read_text())["frames"]
    assert frames["E1"]["max_position_error_m"] is None
    assert frames["E3"]["max_rotation_error_rad"] is None


def test_fail_line_names_the_bound_and_its_key() -> None:
    r = _parts_run()
    (line,) = r.failures()
    assert line.startswith("E3: max_position ") and "> 1e-12 m" in line, line
    assert line.endswith("(frames.E3.tolerance.max_position)"), line


def test_summary_table_dashes_what_a_frame_does_not_track() -> None:
    from treeik.cli.run import summary

    lines = summary(_parts_run()).splitlines()
    e1 = next(ln for ln in lines if ln.startswith("E1 ")).split()
    e3 = next(ln for ln in lines if ln.startswith("E3 ")).split()
    assert e1[1:3] == ["-", "-"] and e1[3] != "-"
    assert e3[3:5] == ["-", "-"] and e3[1] != "-"
    assert "(frames.E3.tolerance.max_position)" in lines[-1]


def test_plots_of_untracked_parts_and_joint_limits(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """path.png does not title an orientation-only frame with an error of 0; joints.png
    draws both limits of every limited joint, however far the motion stays from them."""
    from treeik import plots

    figures = []
    monkeypatch.setattr(plots.plt, "close", figures.append)
    r = _parts_run()
    plots.save_all(r, tmp_path)
    path_fig, joints_fig, errors_fig = figures
    titles = [ax.get_title() for ax in path_fig.axes]
    assert "E1: orientation only (position free)" in titles
    assert not any("0.00e+00" in t for t in titles)
    lines_by_joint = {
        ax.get_title().removesuffix(" displacement"): ax for ax in joints_fig.axes if ax.lines
    }
    limited = [j for j in r.scenario.model.joints if j.range is not None]
    assert limited
    for j in limited:
        ax = lines_by_joint[j.name]
        flat = {float(ln.get_ydata()[0]) for ln in ax.lines[1:]}  # axhline: constant y
        for bound in j.range:
            assert min(abs(y - bound) for y in flat) < 1e-12, (j.name, flat, j.range)
        lo, hi = ax.get_ylim()
        assert lo < j.range[0] and j.range[1] < hi
    (position_ax, _) = errors_fig.axes[:2]
    assert [ln.get_label() for ln in position_ax.lines if ln.get_label() in ("E1", "E3")] == ["E3"]


def test_long_run_warns_once_before_the_first_sample(monkeypatch: pytest.MonkeyPatch) -> None:
    import treeik.runner as runner

    events: list[str] = []
    monkeypatch.setattr(runner, "LONG_RUN_SAMPLES", 10)  # 21 samples count as long here
    _parts_run(
        warn=lambda msg: events.append("warn: " + msg), on_tick=lambda *a: events.append("tick")
    )
    assert events[0].startswith("warn: 21 samples (1 s at 20 Hz): a long run")
    assert events.count("tick") == 21 and sum(e.startswith("warn") for e in events) == 1
    events.clear()
    monkeypatch.setattr(runner, "LONG_RUN_SAMPLES", 21)
    _parts_run(warn=events.append)
    assert events == []


def test_sample_count_past_the_limit_is_refused_before_allocating() -> None:
    from treeik.errors import ScenarioError
    from treeik.scenario import MAX_SAMPLES, scenario_from_dict

    sc = scenario_from_dict(PARTS, file="parts.toml")
    with pytest.raises(ScenarioError, match=r"^--rate: .* makes 2e\+06 samples, over the limit"):
        run(sc, rate=2e6)
    with pytest.raises(ScenarioError, match=r"^--duration and --rate: .*limit of 1,000,000"):
        run(sc, duration=1e3, rate=1e4)
    assert len(run(sc, duration=MAX_SAMPLES / 1e6 - 1e-6, rate=1e6 / 1000).t) > 0


def test_progress_bar_from_tqdm_on_stderr(
    capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    import io
    import sys

    import treeik.runner as runner

    class Terminal(io.StringIO):  # the bar draws on a terminal only (treeik.progress)
        def isatty(self) -> bool:
            return True

    monkeypatch.setattr(runner, "PROGRESS_AFTER_S", 0.0)
    captured = sys.stderr
    monkeypatch.setattr(sys, "stderr", terminal := Terminal())
    _parts_run(progress=True)
    err = terminal.getvalue()
    assert "sample" in err and "%|" in err, err  # tqdm's bar: "parts [qp]: 50%|█████  | ..."
    monkeypatch.setattr(sys, "stderr", captured)
    _parts_run(progress=True)  # stderr captured, not a terminal: no bar
    _parts_run(progress=False)
    assert capsys.readouterr().err == ""


def test_failed_ticks_show_in_metrics_and_summary(tmp_path) -> None:
    """A tick whose QP fails is not silent: J9 starts at its upper limit with a 0.1 m margin
    that a 10 ms tick at 1 m/s cannot restore, so every tick's QP is infeasible."""
    from treeik.cli.run import summary

    path = tmp_path / "stuck.toml"
    path.write_text(
        'name = "stuck"\nmodel = "seed_tree"\n'
        "start = [0.0, 0.0, 0.0, 0.0, 1.3, 0.0, 0.0, 0.0, 11.0]\n"
        "duration = 0.1\nrate = 100.0\n"
        '[solver]\nname = "qp"\nsettings = { min_distance_from_limits = 0.1 }\n'
        '[frames.E1]\nposition_only = true\ntrajectory = { type = "hold" }\n'
    )
    result = run(load_scenario(path))
    m = result.metrics()
    assert m["failed_ticks"] == 10 and m["last_failure"].startswith("no solution")
    assert "10 of 10 ticks failed and held their input (last: no solution" in summary(result)
