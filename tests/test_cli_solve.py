"""``treeik solve``: exit codes, JSON, and answers checked through MuJoCo FK."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from treeik.cli import main
from treeik.model import load_model, rotation_to_wxyz
from treeik.solvers import make_target, pose_errors

Q_GOAL = np.deg2rad([10, 20, 30, 5, 45, 20, 12, 26, 30])


def target_args(q: np.ndarray = Q_GOAL) -> list[str]:
    model = load_model("seed_tree")
    out = []
    for name, T in model.fk(q, ["E1", "E2", "E3"]).items():
        nums = [*T[:3, 3], *rotation_to_wxyz(T[:3, :3])]
        out += ["--target", f"{name}=" + ",".join(repr(float(x)) for x in nums)]
    return out


def run(capsys, argv: list[str]) -> tuple[int, str, str]:
    try:
        code = main(argv)
    except SystemExit as exc:  # fail() exits with 2
        code = int(exc.code)
    cap = capsys.readouterr()
    return code, cap.out, cap.err


# a start near the goal, so that every variant (poe-damped at λ = 0.01 too) converges quickly
Q0_NEAR = ",".join(repr(float(x)) for x in Q_GOAL + 0.05)


@pytest.mark.parametrize("solver", ["poe", "poe-damped", "poe-lm", "poe-broyden", "qp"])
def test_three_consistent_targets_converge(capsys, solver):
    extra = ["--max-iter", "3000"] if solver == "poe-damped" else []
    code, out, err = run(capsys, ["solve", "seed_tree", *target_args(), "--solver", solver,
                                  "--q0", Q0_NEAR, "--json", *extra])  # fmt: skip
    assert code == 0, err
    res = json.loads(out)
    assert set(res) >= {"solver", "converged", "q", "iterations", "time_s", "errors"}
    assert res["solver"] == solver and res["converged"] is True
    for e in res["errors"].values():
        assert e["position"] <= 1e-6 and e["rotation"] <= 1e-6
    model = load_model("seed_tree")
    targets = [make_target(n, T[:3, 3], rotation_to_wxyz(T[:3, :3]))
               for n, T in model.fk(Q_GOAL, ["E1", "E2", "E3"]).items()]  # fmt: skip
    for e in pose_errors(model, np.array(res["q"]), targets).values():
        assert e.position <= 1e-6 and e.rotation <= 1e-6


def test_default_solver_is_poe_lm_unless_the_request_needs_the_qp(capsys):
    code, out, err = run(capsys, ["solve", "seed_tree", *target_args(), "--json"])
    assert code == 0, err
    assert json.loads(out)["solver"] == "poe-lm"
    # A centre-of-mass target (and --tasks, --collision, --backend) only the QP tracks.
    code, out, err = run(capsys, ["solve", "humanoid", "--target", "com=0,0.02,0.88", "--json"])
    assert code == 0, err
    assert json.loads(out)["solver"] == "qp"
    code, out, err = run(capsys, ["solve", "seed_tree", *target_args(), "--backend", "daqp",
                                  "--json"])  # fmt: skip
    assert code == 0, err
    assert json.loads(out)["solver"] == "qp"


def test_position_only_table_output(capsys):
    code, out, _ = run(capsys, ["solve", "seed_tree", "--target", "E1=0,3.9,6.5", "--solver",
                                "poe-lm", "--q0", "0.1,0,0,0,0.2,0,0,0,0"])  # fmt: skip
    assert code == 0
    assert "converged" in out and "E1" in out and "J9" in out


def test_unreachable_target_exits_1_with_json(capsys):
    code, out, _ = run(capsys, ["solve", "seed_tree", "--target", "E1=60,60,60", "--solver",
                                "poe", "--max-iter", "50", "--json"])  # fmt: skip
    assert code == 1
    res = json.loads(out)
    assert res["converged"] is False
    lo, hi = load_model("seed_tree").lower_upper()
    q = np.array(res["q"])
    assert np.all(q >= lo) and np.all(q <= hi)


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--target", "E9=1,2,3"], "unknown frame 'E9'"),
        (["--target", "E1=1,2,x"], "not a number"),
        (["--target", "E1=1,2"], "expected 3 numbers"),
        (["--target", "E1=1,2,3,0,0,0,0"], "zero norm"),
        (["--target", "E1=1,nan,3"], "not finite"),
        (["--target", "E1"], "expected NAME=x,y,z"),
        (["--target", "E1=1,2,3", "--solver", "newton"], "unknown solver"),
        (["--target", "E1=1,2,3", "--solver", "poe", "--backend", "daqp"], "has no QP backends"),
        (["--target", "E1=1,2,3", "--backend", "nope"], "unknown or uninstalled QP backend"),
        (["--target", "E1=1,2,3", "--q0", "1,2"], "q0 has 2 values"),
        (["--target", "E1=1,2,3", "--tol-pos", "0"], "--tol-pos must be"),
        (["--target", "E1=1,2,3", "--max-iter", "-3"], "--max-iter must be"),
    ],
)
def test_bad_input_exits_2_with_one_line(capsys, args, message):
    code, out, err = run(capsys, ["solve", "seed_tree", *args])
    assert code == 2
    assert out == ""
    assert message in err and err.count("\n") == 1


def test_subprocess_entry_point():
    home_ok = np.deg2rad([10, 20, 30, 5, 45, 0, 0, 0, 0])
    home_ok[5] = 0.3  # J6 [m]; poe converges on this from home (12 iterations)
    proc = subprocess.run(
        [sys.executable, "-c", "import sys; from treeik.cli import main; sys.exit(main())",
         "solve", "seed_tree", *target_args(home_ok), "--solver", "poe", "--json"],
        capture_output=True, text=True, timeout=120, check=False,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)["converged"] is True


def test_tasks_file_enters_the_solve(capsys, tmp_path) -> None:
    """--tasks FILE: mink objects from TOML; J1 frozen by a held DofFreezingTask."""
    path = tmp_path / "tasks.toml"
    path.write_text('[[tasks]]\nkind = "DofFreezingTask"\ndof_indices = [0]\nhold = true\n')
    goal = "--target", "E1=-0.395,3.376,6.883"
    code, out, _ = run(capsys, ["solve", "seed_tree", *goal, "--tasks", str(path), "--json"])
    res = json.loads(out)
    assert code == 0 and res["converged"] and res["q"][0] == pytest.approx(0.0, abs=1e-12)
    code, out, _ = run(capsys, ["solve", "seed_tree", *goal, "--json"])
    assert abs(json.loads(out)["q"][0]) > 1e-3  # without the task J1 moves
    code, _, err = run(
        capsys, ["solve", "seed_tree", *goal, "--tasks", str(path), "--solver", "poe"]
    )
    assert code == 2 and err.strip().endswith("--tasks: solver 'poe' takes no mink tasks; use qp")
    path.write_text('[[tasks]]\nkind = "DofFreezingTask"\ndof_indices = [99]\n')
    code, _, err = run(capsys, ["solve", "seed_tree", *goal, "--tasks", str(path)])
    assert code == 2 and "tasks[0]: DofFreezingTask" in err and len(err.strip().splitlines()) == 1


def test_equality_constraint_residual_is_reported(capsys) -> None:
    chain = str(Path(__file__).parent / "models" / "closed_chain.xml")
    code, out, _ = run(capsys, ["solve", chain, "--target", "tip=1.6,0.6,0"])
    assert code == 0 and "equality constraints held to" in out
    code, out, _ = run(capsys, ["solve", chain, "--target", "tip=1.6,0.6,0", "--json"])
    assert json.loads(out)["constraint_residual"] <= 1e-6


def test_json_stays_one_object_on_stdout_with_osqp() -> None:
    """osqp 1.x prints "Polishing not needed ..." on stdout (C code, verbose off) at each solve
    without an active set; ``--json`` promises one JSON object there. Before: 4 such lines
    ahead of the object, which no JSON reader takes."""
    argv = [sys.executable, "-m", "treeik", "solve", "planar_2r", "--target", "tool=3,1,0",
            "--backend", "osqp", "--json"]  # fmt: skip
    proc = subprocess.run(argv, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    result = json.loads(proc.stdout)
    assert result["solver"] == "qp" and result["converged"]
