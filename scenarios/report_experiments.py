"""The seed report's IK experiments, reproduced in radians: plots and tables.

Writes ``docs/img/report_*.png`` and ``docs/report_experiments.md``. Run:

    .venv/bin/python scenarios/report_experiments.py [--out-dir docs]
    python -m treeik.scenarios.report_experiments --out-dir report   # installed, any folder

* 2R arm (l1 = 3 m, l2 = 2 m): θd = (30°, 10°) and (30°, 100°) from (15°, 15°), the geometric
  (position Jacobian, λ = 0.9) and screw-theory (body Jacobian, λ = 0.5) iterations, as the
  report's MATLAB.
* Tree (models/seed_tree.xml): goals 1–3 for E1, E2, E3 from the report's initial guesses, one
  frame at a time as in the report, with λ = 1, 0.1 and 0.01 (``PoeSolver(method="damped")``).
"""

from __future__ import annotations

import argparse
import math
from dataclasses import dataclass
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from treeik.model import load_model
from treeik.solvers.base import Target
from treeik.solvers.newton import PoeSolver
from treeik.solvers.planar_2r import (
    fk_2r,
    newton_2r_geometric,
    newton_2r_screw,
    pose_2r,
)

L1, L2 = 3.0, 2.0
THETA0_2R_DEG = (15.0, 15.0)
CASES_2R_DEG = ((30.0, 10.0), (30.0, 100.0))
LAMBDA_GEOMETRIC = 0.9  # the report's damper in its geometric script
LAMBDA_SCREW = 0.5  # the report's damper in its screw-theory script
N_2R = 60

# The report's joint values (degrees for revolute joints; "degrees" for the slides too, which
# its MATLAB turns into metres as deg2rad(θ)·‖v‖, with ‖v‖ = 1 for J6 and 6 for J9).
GOALS_DEG = {
    "E1": (10, 20, 30, 5, 45, 0, 0, 0, 0),
    "E2": (10, 20, 30, 5, 0, 65, 12, 26, 0),
    "E3": (25, 60, 38, 10, 0, 34, 11, 2, 100),
}
INITS_DEG = {
    "E1": (9, 18, 27, 4, 46, 0, 0, 0, 0),
    "E2": (9, 18, 27, 4, 0, 69, 10, 23, 0),
    "E3": (20, 55, 40, 12, 0, 30, 9, 4, 94),
}
SLIDE_SCALE = {5: 1.0, 8: 6.0}  # joint index → ‖v‖ of the report's screw axis (J6, J9)
LAMBDAS = (1.0, 0.1, 0.01)
N_REPORT = 1000  # the report's N
N_TREE = 5000  # enough for λ = 0.01 to reach 1e-6
TOL = 1e-6  # [m] and [rad]


def report_to_q(values_deg: tuple[float, ...]) -> np.ndarray:
    """The report's joint list as our qpos: degrees → rad, slides deg2rad(θ)·‖v‖ → m."""
    q = np.deg2rad(np.asarray(values_deg, dtype=float))
    for i, scale in SLIDE_SCALE.items():
        q[i] *= scale
    return q


@dataclass
class Run2R:
    case_deg: tuple[float, float]
    approach: str
    step_size: float
    history: np.ndarray  # rad
    iterations: int | None  # to max joint error 1e-6 rad from the goal it reaches
    final_deg: np.ndarray


def _iters_to(err: np.ndarray, tol: float) -> int | None:
    hit = np.flatnonzero(err <= tol)
    return int(hit[0]) if hit.size else None


def run_2r() -> list[Run2R]:
    out = []
    th0 = np.deg2rad(THETA0_2R_DEG)
    for case in CASES_2R_DEG:
        td = np.deg2rad(case)
        p_d = np.array(fk_2r(L1, L2, *td))
        hg = newton_2r_geometric(L1, L2, p_d, th0, N_2R, LAMBDA_GEOMETRIC)
        # position error: the geometric approach may settle on the other elbow
        errg = np.array([math.dist(fk_2r(L1, L2, *h), p_d) for h in hg])
        out.append(
            Run2R(case, "geometric", LAMBDA_GEOMETRIC, hg, _iters_to(errg, TOL), np.rad2deg(hg[-1]))
        )
        hs = newton_2r_screw(L1, L2, pose_2r(L1, L2, *td), th0, N_2R, LAMBDA_SCREW)
        errs = np.abs(hs - td).max(axis=1)
        out.append(Run2R(case, "screw", LAMBDA_SCREW, hs, _iters_to(errs, TOL), np.rad2deg(hs[-1])))
    return out


@dataclass
class RunTree:
    frame: str
    step_size: float
    history: np.ndarray  # qpos per iteration
    errors: np.ndarray  # max(position [m], rotation [rad]) per iteration
    iterations: int | None  # to 1e-6 m / 1e-6 rad
    final_error: float
    goal: np.ndarray  # qpos of the report's goal


def run_tree() -> list[RunTree]:
    model = load_model("seed_tree")
    out = []
    for frame in ("E1", "E2", "E3"):
        goal, init = report_to_q(GOALS_DEG[frame]), report_to_q(INITS_DEG[frame])
        T = model.fk(goal, [frame])[frame]
        target = Target(frame, T)
        for lam in LAMBDAS:
            solver = PoeSolver(model, "damped", step_size=lam)
            res = solver.solve(
                [target], init, max_iter=N_TREE, tol_pos=TOL, tol_rot=TOL, record_history=True
            )
            assert res.history is not None
            errs = []
            for q in res.history:
                Tq = model.fk(q, [frame])[frame]
                dp = float(np.linalg.norm(Tq[:3, 3] - T[:3, 3]))
                c = max(-1.0, min(1.0, 0.5 * (np.trace(Tq[:3, :3].T @ T[:3, :3]) - 1.0)))
                errs.append(max(dp, math.acos(c)))
            out.append(
                RunTree(
                    frame,
                    lam,
                    res.history,
                    np.array(errs),
                    res.iterations if res.converged else None,
                    max(max(e.position, e.rotation) for e in res.errors.values()),
                    goal,
                )
            )
    return out


# ---------------------------------------------------------------------------------- plots
def plot_2r(runs: list[Run2R], img: Path) -> list[str]:
    names = []
    for case in CASES_2R_DEG:
        fig, axes = plt.subplots(2, 1, figsize=(8, 7), sharex=True)
        for ax, r in zip(axes, [r for r in runs if r.case_deg == case], strict=True):
            it = np.arange(r.history.shape[0])
            ax.axhline(case[0], ls="--", color="C0", label=r"$\theta_{1d}$")
            ax.axhline(case[1], ls="--", color="C1", label=r"$\theta_{2d}$")
            ax.plot(it, np.rad2deg(r.history[:, 0]), "C0-", marker=".", label=r"$\theta_1$")
            ax.plot(it, np.rad2deg(r.history[:, 1]), "C1-", marker=".", label=r"$\theta_2$")
            ax.set_title(f"2R, {r.approach} approach, λ = {r.step_size}")
            ax.set_ylabel("joint angle [deg]")
            ax.grid(alpha=0.3)
            ax.legend(loc="right")
        axes[-1].set_xlabel("iteration")
        fig.suptitle(
            f"2R IK from (15°, 15°) to θd = ({case[0]:g}°, {case[1]:g}°), l1 = 3 m, l2 = 2 m"
        )
        fig.tight_layout()
        name = f"report_2r_{case[0]:g}_{case[1]:g}.png"
        fig.savefig(img / name, dpi=110)
        plt.close(fig)
        names.append(name)
    return names


def plot_tree(runs: list[RunTree], img: Path) -> list[str]:
    model = load_model("seed_tree")
    joint_names = model.joint_names()
    names = []
    for frame in ("E1", "E2", "E3"):
        rs = [r for r in runs if r.frame == frame]
        fig, axes = plt.subplots(2, 2, figsize=(12, 8))
        for ax, r in zip(axes.flat[:3], rs, strict=True):
            it = np.arange(r.history.shape[0])
            for j, jn in enumerate(joint_names):
                ax.plot(it, r.history[:, j] - r.goal[j], label=jn)
            ax.set_title(f"{frame}, λ = {r.step_size:g}")
            ax.set_xlabel("iteration")
            ax.set_ylabel("q − q_goal [rad] (J6, J9: [m])")
            ax.grid(alpha=0.3)
        axes.flat[0].legend(ncol=3, fontsize=8)
        ax = axes.flat[3]
        for r in rs:
            ax.semilogy(
                np.arange(r.errors.shape[0]),
                np.maximum(r.errors, 1e-16),
                label=f"λ = {r.step_size:g}",
            )
        ax.axhline(TOL, ls="--", color="k", lw=0.8, label="tolerance 1e-6")
        ax.set_title(f"{frame}: error vs iteration")
        ax.set_xlabel("iteration")
        ax.set_ylabel("max(position [m], rotation [rad])")
        ax.grid(alpha=0.3, which="both")
        ax.legend()
        fig.suptitle(f"Seed tree, goal for {frame} from the report's initial guess")
        fig.tight_layout()
        name = f"report_tree_{frame}.png"
        fig.savefig(img / name, dpi=100)
        plt.close(fig)
        names.append(name)
    return names


# ---------------------------------------------------------------------------------- report
def _fmt_iters(n: int | None) -> str:
    return f"not within {N_TREE}" if n is None else str(n)


def write_markdown(
    r2: list[Run2R], rt: list[RunTree], img2: list[str], imgt: list[str], path: Path
) -> None:
    lines = [
        "# The seed report's experiments, reproduced in radians",
        "",
        "Generated by `scenarios/report_experiments.py` (about 20 s on 2 cores; `--out-dir DIR` "
        "writes elsewhere). Tolerance 1e-6 m / 1e-6 rad. Rerun it in the repository, or from "
        "any folder after a `pip install` (the script ships as `treeik.scenarios`):",
        "",
        "```sh",
        ".venv/bin/python scenarios/report_experiments.py",
        "python -m treeik.scenarios.report_experiments --out-dir report  # report/*.md, report/img",
        "```",
        "",
        "## 2R arm: geometric and screw-theory Newton iterations",
        "",
        "l1 = 3 m, l2 = 2 m, start (15°, 15°), the report's step factors (geometric λ = 0.9, "
        "screw λ = 0.5). The geometric approach solves the *position* (x, y) only; the screw "
        "approach the pose, including the tool angle θ1 + θ2.",
        "",
        "| θd | approach | λ | iterations to 1e-6 | final (θ1, θ2) [deg] |",
        "| --- | --- | --- | --- | --- |",
    ]
    for r in r2:
        fin = ", ".join(f"{x:.6f}" for x in r.final_deg)
        lines.append(
            f"| ({r.case_deg[0]:g}°, {r.case_deg[1]:g}°) | {r.approach} | {r.step_size:g} | "
            f"{_fmt_iters(r.iterations)} | ({fin}) |"
        )
    other = [r for r in r2 if r.approach == "geometric" and abs(r.final_deg[1] - r.case_deg[1]) > 1]
    if other:
        r = other[0]
        lines += [
            "",
            f"For θd = ({r.case_deg[0]:g}°, {r.case_deg[1]:g}°) the geometric iteration reaches "
            f"the same tool position on the *other elbow* (θ2 = {r.final_deg[1]:.2f}° ≡ "
            f"{r.final_deg[1] - 360:.2f}°). At (15°, 15°) the arm is nearly stretched and its "
            f"2×2 Jacobian nearly singular, so the first step is huge (θ2 goes from 15° to "
            f"{np.rad2deg(r.history[1, 1]):.0f}°) and the iterate wanders before it settles. "
            "Both answers are exact IK solutions of a position target; the screw approach also "
            "fixes the tool angle θ1 + θ2 and so has a single answer.",
        ]
    lines += [""] + [f"![2R]({'img/' + n})" for n in img2]
    lines += [
        "",
        "## Tree: goals 1–3 for E1, E2, E3 with λ = 1, 0.1, 0.01",
        "",
        "The report's joint lists converted as its MATLAB does: revolute degrees → radians, "
        "prismatic θ → deg2rad(θ)·‖v‖ metres (‖v‖ = 1 for J6, 6 for J9). Targets are the FK of "
        "the goal in `models/seed_tree.xml` (its J8/J9 axes are the ones consistent with the "
        "link lengths). One frame at a time, full pose, as in the report; `PoeSolver(method="
        '"damped", step_size=λ)`, at most 5000 iterations (the report ran N = 1000).',
        "",
        "| frame | λ = 1 | λ = 0.1 | λ = 0.01 |",
        "| --- | --- | --- | --- |",
    ]
    for frame in ("E1", "E2", "E3"):
        cells = [_fmt_iters(r.iterations) for r in rt if r.frame == frame]
        lines.append(f"| {frame} | " + " | ".join(cells) + " |")
    lines += ["", "Final error max(position [m], rotation [rad]) after the run:", ""]
    lines += ["| frame | λ = 1 | λ = 0.1 | λ = 0.01 |", "| --- | --- | --- | --- |"]
    for frame in ("E1", "E2", "E3"):
        cells = [f"{r.final_error:.2e}" for r in rt if r.frame == frame]
        lines.append(f"| {frame} | " + " | ".join(cells) + " |")
    n1 = [r.iterations for r in rt if r.step_size == 1.0]
    n01 = [r.iterations for r in rt if r.step_size == 0.01]
    e01 = [float(r.errors[N_REPORT]) for r in rt if r.step_size == 0.01]
    lines += [
        "",
        f"With radians throughout and a correct matrix logarithm, undamped Newton (λ = 1) "
        f"converges in {', '.join(_fmt_iters(n) for n in n1)} iterations for E1, E2, E3. The "
        "report saw λ = 1 oscillate and diverge, and settled on λ = 0.01 with 1000 iterations. "
        "Its MATLAB evaluated the exponentials with degree arguments (`sind`, `cosd`) while the "
        "Jacobian and the pseudo-inverse step are per radian, added the radian step to degree "
        "values, and its `matLog` returned the unit screw axis without the angle, so the step "
        "never shrank with the error. Done right, λ = 0.01 is simply slow: the error shrinks "
        f"by a factor 0.99 per update, so it needs {', '.join(_fmt_iters(n) for n in n01)} "
        f"iterations (more than the report's {N_REPORT}: after {N_REPORT} updates the error is "
        f"still {', '.join(f'{e:.1e}' for e in e01)}), hundreds of times the cost of λ = 1.",
        "",
        "The joint plots show q − q_goal. For E1 (a 5-joint chain) it goes to zero: the "
        "solver returns the goal's joint values. E2's chain has 7 joints and E3's 8 for a 6-D "
        "pose, so a whole family of configurations reaches the same pose; Newton's "
        "minimum-norm steps settle on one near the initial guess (0.05 and 0.51 from the goal's "
        "values at most), not on the goal's. The target is the pose, and the error plot shows "
        "it reached.",
        "",
    ]
    lines += [f"![tree]({'img/' + n})" for n in imgt]
    lines.append("")
    path.write_text("\n".join(lines))


def main(out_dir: Path = Path("docs")) -> dict[str, object]:
    """Run every experiment, write the plots and ``report_experiments.md`` under ``out_dir``.

    Args:
        out_dir: folder for the markdown; plots go to ``out_dir/img``.

    Returns:
        The tables: ``{"2r": [...], "tree": [...]}`` with iterations to converge.
    """
    out_dir = Path(out_dir)
    img = out_dir / "img"
    img.mkdir(parents=True, exist_ok=True)
    r2, rt = run_2r(), run_tree()
    img2, imgt = plot_2r(r2, img), plot_tree(rt, img)
    write_markdown(r2, rt, img2, imgt, out_dir / "report_experiments.md")
    return {
        "2r": [
            {
                "case_deg": r.case_deg,
                "approach": r.approach,
                "iterations": r.iterations,
                "final_deg": r.final_deg.tolist(),
            }
            for r in r2
        ],
        "tree": [
            {
                "frame": r.frame,
                "step_size": r.step_size,
                "iterations": r.iterations,
                "final_error": r.final_error,
            }
            for r in rt
        ],
    }


def cli(argv: list[str] | None = None) -> int:
    """The command: ``python scenarios/report_experiments.py`` or, installed, ``python -m
    treeik.scenarios.report_experiments`` (the same module)."""
    parser = argparse.ArgumentParser(
        prog="python -m treeik.scenarios.report_experiments",
        description=(__doc__ or "").split("\n", 1)[0],
    )
    parser.add_argument(
        "--out-dir",
        type=Path,
        default=Path("docs"),
        help="folder for report_experiments.md; plots go to OUT_DIR/img (default: docs)",
    )
    args = parser.parse_args(argv)
    main(out_dir=args.out_dir)
    print(f"wrote {args.out_dir / 'report_experiments.md'} and its plots in {args.out_dir / 'img'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(cli())
