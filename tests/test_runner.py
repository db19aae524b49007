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
