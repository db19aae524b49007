"""The collision first frame of a hand pressed on the trunk comes to rest in few ticks.

A box hand on a wrist roll, its targets inside a box trunk's side and out of reach (a Unitree
G1's or H1-2's hands held on the hips by the hop clip's first frame): with little damping the
ticks do come to rest there, but only after 74-125 of them, the step guard re-solving nearly
every tick against the trunk. Sixty ticks of little damping gave up on them and ran the
solver's damped ticks from the start again (178-227 ticks in all here; 720 on the G1, where
those 600 did not come to rest either). Counted in ticks, not time.
"""

from __future__ import annotations

from typing import Any

import mujoco
import numpy as np
import pytest

import treeik.retarget.first_frame as ff
from treeik.model import RobotModel
from treeik.solvers import make_solver, make_target
from treeik.solvers.collision_guard import GUARD_BAND, GUARD_TOLERANCE
from treeik.solvers.collision_pairs import pair_distances

FPS = 120.0


def _pressed_arm(seed: int) -> tuple[RobotModel, dict[str, str], np.ndarray]:
    """A fixed box trunk under random names and sizes, one arm (shoulder pitch, roll, yaw,
    elbow) of capsules ending in a box hand on a wrist roll about the forearm. Returns the
    robot, role -> name and the trunk's half sizes [m]."""
    rng = np.random.default_rng(seed)
    trunk = np.array([0.1, 0.15, 0.3]) + rng.uniform(-0.01, 0.01, 3)
    names = zip(rng.choice(list("qzkxwv"), 40), rng.integers(10**6, size=40), strict=True)
    pool = iter(f"{c}{int(x)}" for c, x in names)
    g = {role: next(pool) for role in ("trunk", "hand", "tip", "elbow")}
    h = rng.uniform(0.03, 0.045)  # the hand's half width [m]
    shoulder = "".join(
        f'<joint name="{next(pool)}" axis="{axis}" range="-2.5 2.5"/>'
        for axis in ("0 1 0", "1 0 0", "0 0 1")
    )
    xml = f"""<mujoco><compiler angle="radian"/><default><geom density="500"/></default>
      <worldbody><body name="{next(pool)}" pos="0 0 1">
        <geom name="{g["trunk"]}" type="box" size="{" ".join(f"{x:.4f}" for x in trunk)}"/>
        <body name="{next(pool)}" pos="0 -0.22 0.25">{shoulder}
          <geom name="{next(pool)}" type="capsule" fromto="0 0 0 0 0 -0.22" size="0.03"/>
          <body name="{g["elbow"]}" pos="0 0 -0.25">
            <joint name="{next(pool)}" axis="0 1 0" range="-2.6 0"/>
            <geom name="{next(pool)}" type="capsule" fromto="0 0 -0.03 0 0 -0.16" size="0.025"/>
            <body name="{next(pool)}" pos="0 0 -0.2">
              <joint name="{next(pool)}" axis="0 0 1" range="-1.5 1.5"/>
              <geom name="{g["hand"]}" type="box" size="{h:.4f} {0.5 * h:.4f} {1.2 * h:.4f}"
                    pos="0 0 -0.05"/>
              <site name="{g["tip"]}"/>
            </body>
          </body>
        </body>
      </body></worldbody></mujoco>"""
    return RobotModel(mujoco.MjModel.from_xml_string(xml), name=f"pressed{seed}"), g, trunk


def _first_frame(seed: int, fast: bool = True) -> dict[str, Any]:
    """The collision first frame from home with the retarget's solver settings: the wrist's
    target inside the trunk's side, the elbow's beside it (neither reachable at once). Returns
    its ticks, whether ticks of little damping reached it, the targets' RMS error [m], the
    hand-trunk distance [m] and q; with ``fast=False``, the solver's damped ticks alone."""
    robot, g, trunk = _pressed_arm(seed)
    rng = np.random.default_rng(seed + 100)
    solver = make_solver("qp", robot, collision="self", damping=0.1, posture_cost=1e-2,
                         dt=1.0 / FPS)  # fmt: skip
    if not fast:
        solver.marks.add(ff.NOT_FAST)
    tip = np.array([rng.uniform(-0.03, 0.03), 0.02 - trunk[1], 1.0 + rng.uniform(-0.1, 0.05)])
    targets = [
        make_target("site:" + g["tip"], tip),
        make_target("body:" + g["elbow"], [0.0, -0.25, 1.1], position_cost=0.5),
    ]
    ticks = [0]
    step = solver.step

    def counted(*args: Any, **kwargs: Any) -> np.ndarray:
        ticks[0] += 1
        return step(*args, **kwargs)

    solver.step = counted  # type: ignore[method-assign]
    q = ff._collision_settle(solver, robot.home_q(), targets, 1.0 / FPS)
    del solver.step
    fk = robot.fk(q, [t.frame for t in targets])
    err = [np.linalg.norm(fk[t.frame][:3, 3] - t.position) for t in targets]
    mj = robot.mj
    data = mujoco.MjData(mj)
    data.qpos[:] = q
    mujoco.mj_kinematics(mj, data)
    pair = [(mj.geom(g["trunk"]).id, mj.geom(g["hand"]).id)]
    lo, hi = robot.lower_upper()
    assert np.all(np.isfinite(q)) and np.all(q >= lo) and np.all(q <= hi)
    names = [tuple(sorted(p)) for p in solver.collision_pairs.names]
    minimum = solver.collision_pairs.minimum[names.index(tuple(sorted((g["trunk"], g["hand"]))))]
    return {
        "minimum": float(minimum),
        "ticks": ticks[0],
        "fast": ff.NOT_FAST not in solver.marks,
        "rms": float(np.sqrt(np.mean(np.square(err)))),
        "distance": float(pair_distances(robot, data, pair)[0]),
    }


@pytest.mark.parametrize("seed", [3, 4, 7])
def test_a_hand_pressed_on_the_trunk_comes_to_rest_in_few_ticks(seed: int) -> None:
    out = _first_frame(seed)
    damped = _first_frame(seed, fast=False)
    # The ticks of little damping came to rest (no fall-back to the damped ticks).
    assert out["fast"], out["ticks"]
    assert out["ticks"] <= 150, out["ticks"]
    # The pose of the damped ticks alone (74-125 ticks against their 106-163 here), as near
    # the targets, the hand no deeper than the guard lets a tick take it under its minimum.
    assert out["rms"] <= damped["rms"] + 1e-3, (out["rms"], damped["rms"])
    floor = out["minimum"] - GUARD_TOLERANCE - GUARD_BAND
    assert out["distance"] >= floor - 1e-6, (out["distance"], floor)
