"""The seed report's experiments (scenarios/report_experiments.py): the numbers in the docs."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest

from conftest import REPO


@pytest.fixture(scope="module")
def experiments():
    path = REPO / "scenarios" / "report_experiments.py"
    spec = importlib.util.spec_from_file_location("report_experiments", path)
    module = importlib.util.module_from_spec(spec)
    assert spec.loader is not None
    sys.modules["report_experiments"] = module  # dataclasses look their module up
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def tables(experiments, tmp_path_factory):
    out = tmp_path_factory.mktemp("docs")
    return out, experiments.main(out_dir=out)


def test_unit_conversion_as_the_report_matlab(experiments):
    q = experiments.report_to_q((25, 60, 38, 10, 0, 34, 11, 2, 100))
    np.testing.assert_allclose(q[:5], np.radians([25, 60, 38, 10, 0]))
    assert q[5] == pytest.approx(np.radians(34) * 1.0)  # J6, ‖v‖ = 1 [m]
    assert q[8] == pytest.approx(np.radians(100) * 6.0)  # J9, ‖v‖ = 6 [m]


def test_tree_iterations_to_converge(tables):
    _, t = tables
    iters = {(r["frame"], r["step_size"]): r["iterations"] for r in t["tree"]}
    # λ = 1: a handful of iterations (the report saw oscillation and divergence)
    for f in ("E1", "E2", "E3"):
        assert iters[(f, 1.0)] == 3
    # λ = 0.1 and 0.01: the error shrinks by 1 − λ per update (measured 127/114/129 and
    # 1322/1185/1349); λ = 0.01 needs more than the report's 1000
    for f, n01, n001 in (("E1", 127, 1322), ("E2", 114, 1185), ("E3", 129, 1349)):
        assert abs(iters[(f, 0.1)] - n01) <= 2
        assert abs(iters[(f, 0.01)] - n001) <= 5
        assert iters[(f, 0.01)] > 1000
    for r in t["tree"]:
        assert r["final_error"] <= 1e-6


def test_2r_table(tables):
    _, t = tables
    rows = {(tuple(r["case_deg"]), r["approach"]): r for r in t["2r"]}
    assert rows[((30.0, 10.0), "geometric")]["iterations"] == 8
    assert rows[((30.0, 10.0), "screw")]["iterations"] == 19
    assert rows[((30.0, 100.0), "screw")]["iterations"] == 21
    np.testing.assert_allclose(rows[((30.0, 100.0), "screw")]["final_deg"], [30, 100], atol=1e-8)
    # the geometric approach reaches the other elbow: θ2 = 260° ≡ −100°
    assert rows[((30.0, 100.0), "geometric")]["final_deg"][1] == pytest.approx(260.0, abs=1e-8)


def test_files_written(tables):
    out, _ = tables
    md = (out / "report_experiments.md").read_text()
    assert "| E3 | 3 |" in md
    for name in ("report_2r_30_10", "report_2r_30_100", "report_tree_E1", "report_tree_E3"):
        png = out / "img" / f"{name}.png"
        assert png.stat().st_size > 10_000
        assert f"img/{name}.png" in md
    assert Path(out / "img").is_dir()
