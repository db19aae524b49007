"""The collision step guard re-solves a violating tick instead of scaling it (issue 23 item 4).

A hand pressed on a trunk sits at the guard's floor; a pair's distance is not linear in Δq (a
disc hand's flat face on a box: any tilt brings its rim in at once), so the QP's own row lets
almost every tick close on the floor. Scaling the whole step then froze the whole robot (a
Booster T1 on the hop clip: keypoint RMS 203 mm against 51 mm without collision). The guard
now re-solves the tick's QP with a row per violating pair, linearised where the step ends, so
only the motion into the contact goes.
"""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from treeik.model import RobotModel
from treeik.solvers import make_solver, make_target
from treeik.solvers.collision import pair_distances
from treeik.solvers.collision_guard import GUARD_BAND, GUARD_TOLERANCE

DT = 0.01
TICKS = 1000
MINIMUM = 0.01  # [m]
#: [m]: how far under its own minimum a watched pair may sit (the guard's floor).
FLOOR = GUARD_TOLERANCE + GUARD_BAND
from real_robots import T1  # noqa: E402  (a Booster T1 when TREEIK_T1_MJCF names one)


def _pressed_robot(seed: int) -> tuple[RobotModel, dict[str, str]]:
    """A T1-like fixed trunk under random names and sizes: a box trunk, two arms (shoulder
    pitch, roll, yaw, elbow, wrist roll) of capsules ending in a disc hand (a cylinder whose
    flat face looks sideways, as the T1's hand links do). Returns the robot and role → name."""
    rng = np.random.default_rng(seed)
    trunk = np.array([0.12, 0.13, 0.3]) + rng.uniform(-0.01, 0.01, 3)  # half sizes [m]
    disc = 0.04 + float(rng.uniform(-0.005, 0.005))  # the hand's radius [m]
    letters, numbers = rng.choice(list("qzkxwv"), 40), rng.integers(10**6, size=40)
    pool = iter(f"{c}{int(x)}" for c, x in zip(letters, numbers, strict=True))
    g = {role: next(pool) for role in ("trunk", "r_hand", "l_hand", "r_tip", "l_tip")}
    arms = []
    for side, y in (("r", -0.2), ("l", 0.2)):
        joints = "".join(
            f'<joint name="{next(pool)}" axis="{axis}" range="-2.5 2.5"/>'
            for axis in ("0 1 0", "1 0 0", "0 0 1")
        )
        arms.append(f"""
        <body name="{next(pool)}" pos="0 {y} 0.2">{joints}
          <geom name="{next(pool)}" type="capsule" fromto="0 0 0 0 0 -0.22" size="0.035"/>
          <body name="{next(pool)}" pos="0 0 -0.25">
            <joint name="{next(pool)}" axis="0 1 0" range="-2.6 0"/>
            <geom name="{next(pool)}" type="capsule" fromto="0 0 -0.03 0 0 -0.16" size="0.03"/>
            <body name="{next(pool)}" pos="0 0 -0.2">
              <joint name="{next(pool)}" axis="1 0 0" range="-1 1"/>
              <geom name="{g[side + "_hand"]}" type="cylinder" size="{disc:.4f}"
                    fromto="0 -0.02 -0.04 0 0.02 -0.04"/>
              <site name="{g[side + "_tip"]}" pos="0 0 -0.08"/>
            </body>
          </body>
        </body>""")
    xml = f"""<mujoco><compiler angle="radian"/><default><geom density="500"/></default>
      <worldbody><body name="{next(pool)}" pos="0 0 1">
        <geom name="{g["trunk"]}" type="box" size="{" ".join(f"{x:.4f}" for x in trunk)}"/>
        {"".join(arms)}
      </body></worldbody></mujoco>"""
    return RobotModel(mujoco.MjModel.from_xml_string(xml), name=f"pressed{seed}"), g


def _press(robot: RobotModel, g: dict[str, str], collision: dict | None) -> dict:
    """1,000 ticks: the right hand's target slides under and into the trunk's lower end
    (pressing the hand on it), the left hand's circles in free space. Returns the left hand's RMS
    error after the first 0.5 s, the deepest watched pair under its own minimum and the
    solver."""
    solver = make_solver("qp", robot, collision=collision)
    mj, q = robot.mj, robot.home_q().copy()
    data = mujoco.MjData(mj)
    watched = (
        [(mj.geom(a).id, mj.geom(b).id) for a, b in solver.collision_pairs.names]
        if collision
        else [(mj.geom(g["trunk"]).id, mj.geom(g["r_hand"]).id)]
    )
    own = np.array(solver.collision_pairs.minimum) if collision else np.array([MINIMUM])
    lo, hi = robot.lower_upper()
    errors, under, pressed = [], -np.inf, np.inf
    for k in range(TICKS):
        t = k * DT
        right = [0.1 * np.sin(3 * t), -0.05, 0.55 + 0.15 * np.cos(2.5 * t)]
        left = [0.25 + 0.1 * np.cos(2 * t), 0.35, 0.9 + 0.1 * np.sin(2 * t)]
        q = solver.step(q, [make_target(g["r_tip"], right), make_target(g["l_tip"], left)], DT)
        assert np.isfinite(q).all() and (q >= lo - 1e-9).all() and (q <= hi + 1e-9).all()
        data.qpos[:] = q
        mujoco.mj_kinematics(mj, data)
        d = pair_distances(robot, data, watched)
        under = max(under, float(np.max(own - d)))
        pressed = min(pressed, float(d[0]) if not collision else pressed)
        if k >= 50:
            errors.append(float(np.linalg.norm(data.site(g["l_tip"]).xpos - left)))
    rms = float(np.sqrt(np.mean(np.square(errors))))
    return {"left_rms": rms, "under": under, "solver": solver, "pressed": pressed}


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_a_hand_pressed_on_the_trunk_leaves_the_rest_of_the_body_tracking(seed: int) -> None:
    """With the right hand pressed on the trunk at the guard's floor, the left hand tracks as
    without collision (RMS within 1 mm of the collision-off run's; before: 310 mm, the whole
    step scaled to 0 on ~8,000 sub-steps) while no watched pair goes under its floor (its own
    minimum less 0.9 mm) and every tick works."""
    robot, g = _pressed_robot(seed)
    off = _press(robot, g, None)
    assert off["pressed"] < -0.05  # without the limit the hand goes 5+ cm into the trunk
    on = _press(robot, g, {"minimum_distance": MINIMUM})
    solver = on["solver"]
    assert on["under"] <= FLOOR + 1e-9, on["under"]  # nothing under the floor
    assert on["under"] > GUARD_TOLERANCE  # ... and the hand was pressed to within its band
    assert on["left_rms"] <= off["left_rms"] + 1e-3, (on["left_rms"], off["left_rms"])
    assert solver.failed_ticks == 0 and solver.clipped_ticks == 0
    assert solver.guarded_ticks > TICKS // 2  # the guard was needed nearly every tick
    assert solver.resolved_ticks >= 0.8 * solver.guarded_ticks  # most by the re-solve alone
    assert solver.scaled_ticks <= 0.02 * TICKS  # scaling: the last resort, counted


@pytest.mark.skipif(T1 is None, reason="TREEIK_T1_MJCF names no Booster T1 MJCF")
def test_booster_t1_tracks_the_hop_clip_with_collision_on() -> None:
    """A Booster T1 (automatic map) on the CMU hop clip: with collision on (the default) its
    keypoint RMS stays within 2x the collision-off run's, no frame has self-penetration, no
    watched pair goes under its floor.

    The bound guards the guard's stall: a violating tick whose step is scaled to nothing
    keeps its start, and the robot lags the source (before the re-solve: 203 mm against
    51 mm). The collision limit's own cost is the hands held out of the trunk, which is the
    MJCF's: 1.20x on Menagerie's ``booster_t1/t1.xml`` (12.8 -> 15.3 mm), 1.67x on GMR's
    ``t1_mocap.xml`` (12.8 -> 21.4 mm; 815 frames with self-penetration collision off against
    587). With every violating tick kept at its start (``GUARD_RESOLVES``, ``GUARD_SPLITS``
    and ``GUARD_HALVINGS`` 0): 14.1x and 2.60x (hop clip, 18c06c5 + automap drives,
    2026-12-25)."""
    from treeik.retarget import load_motion, retarget
    from treeik.retarget.samples import sample_clip
    from treeik.retarget.self_collision import collision_settings
    from treeik.solvers.collision import select_pairs

    motion = load_motion(sample_clip("cmu_131_03_hop.bvh"))
    off = retarget(motion, str(T1), collision=None).metrics
    res = retarget(motion, str(T1))
    on = res.metrics
    assert on["keypoint_rms_m"] <= 2.0 * off["keypoint_rms_m"], (on["keypoint_rms_m"], off)
    assert on["self_penetration_frames"] == 0 and off["self_penetration_frames"] > 100
    assert on["failed_ticks"] == 0 and on["limit_violations"] == 0
    settings = collision_settings("self", res.model, res.map, 1 / motion.fps)
    rest = np.clip(res.model.home_q(), *res.model.lower_upper())
    lowest = min(select_pairs(res.model, settings, rest).minimum)
    assert on["collision_min_distance_m"] >= lowest - FLOOR - 1e-9
