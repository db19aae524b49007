"""The POE model against MuJoCo: worst FK and space-Jacobian differences, random configurations.

For each model, ``--configs`` random configurations inside the joint limits (±π for unlimited
hinges) and every site, named body and named geom: the largest absolute entry of
``T_poe - T_mujoco`` and of ``J_poe - J_mujoco`` (space Jacobians, [ω; v], MuJoCo's converted
from its point Jacobian). ``tests/test_tree_vs_mujoco.py`` runs the same function and bounds it;
this prints the figures the README quotes.

    .venv/bin/python scripts/poe_vs_mujoco.py     # seed_tree, planar_2r, tests/models/offsets.xml

Exit code 0 when every difference is below ``--bound`` (1e-10), 1 otherwise.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import mujoco
import numpy as np

from treeik.errors import TreeikError
from treeik.model import RobotModel, frame_jacobian, frame_pose, load_model
from treeik.poe import PoeTree, core

REPO = Path(__file__).resolve().parents[1]
MODELS = ("seed_tree", "planar_2r", str(REPO / "tests" / "models" / "offsets.xml"))


def all_frames(model: RobotModel) -> list[str]:
    """Every site, plus every named body and geom as ``kind:name``."""
    return (
        model.site_names()
        + [f"body:{b}" for b in model.names("body") if b != "world"]
        + [f"geom:{g}" for g in model.names("geom")]
    )


def random_q(model: RobotModel, rng: np.random.Generator) -> np.ndarray:
    """A random configuration inside the joint limits (±π for unlimited hinges)."""
    lo, hi = model.lower_upper()
    lo = np.where(np.isfinite(lo), lo, -np.pi)
    hi = np.where(np.isfinite(hi), hi, np.pi)
    q = model.qpos0
    for j in model.joints:
        if j.type in ("hinge", "slide"):
            q[j.qpos_adr] = rng.uniform(lo[j.qpos_adr], hi[j.qpos_adr])
    return q


def worst_differences(model: RobotModel, configs: int, seed: int = 7) -> tuple[float, float]:
    """Largest |T_poe - T_mujoco| and |J_poe - J_mujoco| entries over random configurations."""
    tree = PoeTree(model)
    frames = all_frames(model)
    resolved = [model.frame(f) for f in frames]
    data = mujoco.MjData(model.mj)
    rng = np.random.default_rng(seed)
    worst_T = worst_J = 0.0
    for _ in range(configs):
        q = random_q(model, rng)
        data.qpos[:] = q
        mujoco.mj_kinematics(model.mj, data)
        mujoco.mj_comPos(model.mj, data)
        poses, jacs = tree.fk_jacobians(tree.theta(q), frames)
        for spec, fr in zip(frames, resolved, strict=True):
            T = frame_pose(data, fr)
            worst_T = max(worst_T, float(np.max(np.abs(poses[spec] - T), initial=0.0)))
            J_mj = core.point_to_space_jacobian(frame_jacobian(model.mj, data, fr), T[:3, 3])
            worst_J = max(
                worst_J, float(np.max(np.abs(jacs[spec] - J_mj[:, tree.dof_adr]), initial=0.0))
            )
    return worst_T, worst_J


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("models", nargs="*", default=list(MODELS), help="bundled names or MJCF paths")
    ap.add_argument("--configs", type=int, default=1000, help="random configurations per model")
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--bound", type=float, default=1e-10, help="largest difference accepted")
    args = ap.parse_args(argv)
    worst = 0.0
    print(f"{'model':<12} {'frames':>6} {'configs':>7} {'max |ΔT|':>10} {'max |ΔJ|':>10}")
    for spec in args.models:
        try:
            model = load_model(spec)
            dT, dJ = worst_differences(model, args.configs, args.seed)
        except TreeikError as exc:
            print(f"poe_vs_mujoco: error: {exc}", file=sys.stderr)
            return 2
        worst = max(worst, dT, dJ)
        n = len(all_frames(model))
        print(f"{model.name:<12} {n:>6} {args.configs:>7} {dT:>10.1e} {dJ:>10.1e}")
    print(f"worst {worst:.1e} ({'<' if worst < args.bound else '>='} {args.bound:.0e})")
    return 0 if worst < args.bound else 1


if __name__ == "__main__":
    sys.exit(main())
