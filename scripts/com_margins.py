"""Centre of mass over the support polygon: how far inside it stays along humanoid scenarios.

Runs each scenario (the bundled humanoid ones by default) and, at every sample, measures the
horizontal distance of the CoM inside the support polygon: the convex hull of the bottom-face
corners of the sole box geoms (``--soles``) that are within ``ON_FLOOR`` of the floor (z = 0).
Prints the smallest distance over the run, when it happens, and how many soles were down.
``tests/test_humanoid_ik.py`` uses the same functions; docs/humanoid.md quotes this output.

    .venv/bin/python scripts/com_margins.py        # humanoid_squat_circles, _reach, _walk

Exit code 0 when the CoM stays inside (margin > 0) and a sole is always down, 1 otherwise.
"""

from __future__ import annotations

import argparse
import math
import sys

import mujoco
import numpy as np

from treeik.errors import TreeikError
from treeik.model import RobotModel, com_position
from treeik.resources import scenario_path
from treeik.runner import run
from treeik.scenario import load_scenario

SCENARIOS = ("humanoid_squat_circles", "humanoid_reach", "humanoid_walk")
SOLES = ("left_foot", "right_foot")  # the bundled humanoid's sole boxes (geoms)
#: A sole counts as on the floor when its lowest corner is within this height [m].
ON_FLOOR = 1e-3


def sole_corners(model: RobotModel, data: mujoco.MjData, geom: str) -> np.ndarray:
    """World corners (4×3) of the bottom face of a box geom [m]."""
    gid = model.frame(f"geom:{geom}").id
    half = model.mj.geom_size[gid]
    R = data.geom_xmat[gid].reshape(3, 3)
    local = np.array([[sx * half[0], sy * half[1], -half[2]] for sx in (-1, 1) for sy in (-1, 1)])
    return data.geom_xpos[gid] + local @ R.T


def convex_hull(points: np.ndarray) -> np.ndarray:
    """Convex hull of 2-D points, counter-clockwise (Andrew's monotone chain)."""
    pts = sorted(map(tuple, points))

    def cross(o: tuple, a: tuple, b: tuple) -> float:
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])

    lower: list[tuple] = []
    upper: list[tuple] = []
    for p in pts:
        while len(lower) >= 2 and cross(lower[-2], lower[-1], p) <= 0:
            lower.pop()
        lower.append(p)
    for p in reversed(pts):
        while len(upper) >= 2 and cross(upper[-2], upper[-1], p) <= 0:
            upper.pop()
        upper.append(p)
    return np.array(lower[:-1] + upper[:-1])


def inside_distance(hull: np.ndarray, p: np.ndarray) -> float:
    """Signed distance [m] of a 2-D point inside a CCW convex polygon (< 0: outside)."""
    out = math.inf
    for a, b in zip(hull, np.roll(hull, -1, axis=0), strict=True):
        edge = b - a
        normal = np.array([-edge[1], edge[0]]) / np.linalg.norm(edge)  # inward for CCW
        out = min(out, float(normal @ (p - a)))
    return out


def support_margins(
    model: RobotModel, qs: np.ndarray, soles: tuple[str, ...] = SOLES
) -> tuple[np.ndarray, np.ndarray]:
    """Per sample: CoM distance inside the support polygon [m] (``-inf`` with no sole down) and
    the number of soles on the floor."""
    data = mujoco.MjData(model.mj)
    margins, contacts = np.zeros(len(qs)), np.zeros(len(qs), dtype=int)
    for k, q in enumerate(qs):
        data.qpos[:] = q
        mujoco.mj_kinematics(model.mj, data)
        com = com_position(model, data)
        corners = [sole_corners(model, data, g) for g in soles]
        down = [c for c in corners if c[:, 2].max() <= ON_FLOOR]
        contacts[k] = len(down)
        hull = convex_hull(np.vstack(down)[:, :2]) if down else None
        margins[k] = inside_distance(hull, com[:2]) if hull is not None else -math.inf
    return margins, contacts


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scenarios", nargs="*", default=list(SCENARIOS), help="files or bundled names")
    ap.add_argument("--soles", default=",".join(SOLES), help="sole box geoms, comma-separated")
    args = ap.parse_args(argv)
    soles = tuple(s for s in args.soles.split(",") if s)
    ok = True
    print(f"{'scenario':<24} {'samples':>7} {'min CoM margin [m]':>18} {'at t [s]':>8} soles down")
    for spec in args.scenarios:
        try:
            result = run(load_scenario(scenario_path(spec)))
            margins, contacts = support_margins(result.scenario.model, result.q, soles)
        except TreeikError as exc:
            print(f"com_margins: error: {exc}", file=sys.stderr)
            return 2
        k = int(np.argmin(margins))
        down = f"{contacts.min()}-{contacts.max()}"
        name = result.scenario.name
        print(f"{name:<24} {len(margins):>7} {margins[k]:>18.3f} {result.t[k]:>8.2f} {down}")
        ok = ok and margins[k] > 0 and contacts.min() >= 1
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
