"""Collision avoidance on robot models as they come (issue 23 item 4): fixed-base robots with a
torso welded to the world, collision meshes, boxes and capsules under random names, pairs
resting inside the margin, the one exclusion rule shared with the self-penetration figure, and
retargeting with collision on by default."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import mujoco
import numpy as np
import pytest

from treeik.model import RobotModel
from treeik.solvers import make_solver, make_target
from treeik.solvers.collision import pair_distances, select_pairs

# A cube's corners as a collision mesh (MuJoCo builds its convex hull).
_CUBE = " ".join(f"{x} {y} {z}" for x in (-1, 1) for y in (-1, 1) for z in (-1, 1))


def _fixed_torso_robot(seed: int, shoulder_gap: float = 0.05) -> tuple[RobotModel, dict[str, str]]:
    """A fixed-base robot under random names: a torso welded to the world (a body without a
    joint) as a box with a collision-mesh chest on it, two arms (shoulder pitch and roll, elbow)
    of capsules ending in a box hand; the upper arms hang ``shoulder_gap`` [m] from the torso.
    Returns the robot and role → geom name."""
    rng = np.random.default_rng(seed)
    letters = rng.choice(list("qzkxwvmjrt"), size=40)
    pool = iter(f"{a}{int(x)}" for a, x in zip(letters, rng.integers(10**6, size=40), strict=True))
    n = lambda: next(pool)  # noqa: E731
    roles = ("torso", "chest", "r_hand", "l_hand", "r_fore", "l_fore", "r_upper", "l_upper")
    g = {role: n() for role in roles}
    mesh = n()
    arms = []
    for side, y in (("r", -1.0), ("l", 1.0)):
        y *= 0.16 + 0.04 + shoulder_gap  # torso half width, upper arm radius, gap
        arms.append(f"""
        <body name="{n()}" pos="0 {y} 0.2">
          <joint name="{n()}" axis="0 1 0" range="-2.5 2.5"/>
          <joint name="{n()}" axis="1 0 0" range="-2.5 2.5"/>
          <geom name="{g[side + "_upper"]}" type="capsule" fromto="0 0 0 0 0 -0.25" size="0.04"/>
          <body name="{n()}" pos="0 0 -0.25">
            <joint name="{n()}" axis="0 1 0" range="-2.6 0"/>
            <geom name="{g[side + "_fore"]}" type="capsule" fromto="0 0 0 0 0 -0.22"
                  size="0.035"/>
            <geom name="{g[side + "_hand"]}" type="box" pos="0 0 -0.27" size="0.03 0.02 0.04"/>
            <site name="{side}_tip" pos="0 0 -0.3"/>
          </body>
        </body>""")
    xml = f"""<mujoco>
      <compiler angle="radian"/><default><geom density="500"/></default>
      <asset><mesh name="{mesh}" vertex="{_CUBE}" scale="0.06 0.12 0.08"/></asset>
      <worldbody>
        <geom name="{n()}" type="plane" size="2 2 0.1"/>
        <body name="{n()}" pos="0 0 1">
          <geom name="{g["torso"]}" type="box" size="0.1 0.16 0.25"/>
          <geom name="{g["chest"]}" type="mesh" mesh="{mesh}" pos="0.13 0 0.1"/>
          {"".join(arms)}
        </body>
      </worldbody></mujoco>"""
    return RobotModel(mujoco.MjModel.from_xml_string(xml), name=f"fixed{seed}"), g


def _distance(robot: RobotModel, q: np.ndarray, a: str, b: str) -> float:
    data = mujoco.MjData(robot.mj)
    data.qpos[:] = q
    mujoco.mj_kinematics(robot.mj, data)
    ids = [(robot.mj.geom(a).id, robot.mj.geom(b).id)]
    return float(pair_distances(robot, data, ids)[0])


@pytest.mark.parametrize("seed", [0, 1])
def test_a_hand_stays_out_of_a_torso_welded_to_the_world(seed: int) -> None:
    """The torso of a fixed-base robot is welded to the world; its geoms are the robot's, so the
    hand driven into the torso (a target 8 cm inside it) stops at the margin (before: the
    torso was left out of "self" and the hand went in)."""
    robot, g = _fixed_torso_robot(seed)
    solver = make_solver("qp", robot, collision={"minimum_distance": 0.02})
    q = robot.home_q().copy()
    inside = [0.02, -0.1, 1.1]  # in the torso's box, right of its centre
    closest = np.inf
    for _ in range(300):
        q = solver.step(q, [make_target("r_tip", inside)], 0.01)
        assert np.isfinite(q).all()
        for part in ("r_hand", "r_fore"):
            for body in ("torso", "chest"):
                closest = min(closest, _distance(robot, q, g[part], g[body]))
    lo, hi = robot.lower_upper()
    assert (q >= lo - 1e-9).all() and (q <= hi + 1e-9).all()
    assert solver.failed_ticks == 0
    assert closest >= 0.02 - 1e-3, closest  # the margin less the guard's band
    watched = {frozenset(p) for p in solver.collision_pairs.names}
    assert {frozenset((g["torso"], g[part])) for part in ("r_hand", "r_fore")} <= watched
    # ... and the arm did go to the torso: the limit held it, not the target's distance.
    assert closest < 0.03


def test_a_pair_resting_inside_the_margin_is_watched_and_recovers() -> None:
    """Forearms hanging 8 mm from the torso, inside a 20 mm minimum distance: the pairs are
    watched, each keeping its rest distance less 1 mm (before: dropped as 'closer than
    minimum_distance at home', and an arm pressed inward went into the torso). Pressed in for
    1 s the arm stays out; pulled away it leaves the margin within 50 ticks."""
    robot, g = _fixed_torso_robot(3, shoulder_gap=0.003)
    solver = make_solver("qp", robot, collision={"minimum_distance": 0.02})
    q = robot.home_q().copy()
    rest = _distance(robot, q, g["torso"], g["r_fore"])
    assert rest == pytest.approx(0.008, abs=1e-6)
    deepest = np.inf
    for _ in range(100):  # the tip pulled toward the body's middle plane
        q = solver.step(q, [make_target("r_tip", [0.0, -0.05, 0.45])], 0.01)
        deepest = min(deepest, _distance(robot, q, g["torso"], g["r_fore"]))
    assert deepest >= 0.007 - 1e-3, deepest  # its own minimum, less the guard's band
    pairs = solver.collision_pairs
    own = {frozenset(p): m for p, m in zip(pairs.names, pairs.minimum, strict=True)}
    assert own[frozenset((g["torso"], g["r_fore"]))] == pytest.approx(0.008 - 1e-3, abs=1e-6)
    for i in range(50):  # pulled out sideways  # noqa: B007
        q = solver.step(q, [make_target("r_tip", [0.0, -0.6, 0.6])], 0.01)
        assert np.isfinite(q).all()
        if _distance(robot, q, g["torso"], g["r_fore"]) > 0.02:
            break
    assert _distance(robot, q, g["torso"], g["r_fore"]) > 0.02, i
    lo, hi = robot.lower_upper()
    assert (q >= lo - 1e-9).all() and (q <= hi + 1e-9).all() and solver.failed_ticks == 0


# ---------------------------------------------------------------------- retargeting
def _generated(seed: int, tmp_path: Path, collide: bool = True) -> Path:
    """A humanoid of tests/test_automap.py's generator (boxes, capsules, spheres, random link
    names), its geoms made collision geoms (the generator draws them visual only)."""
    from test_automap import generate

    xml = generate(seed, free=True).xml
    if collide:
        xml = xml.replace(
            '<geom contype="0" conaffinity="0"/>', '<geom contype="1" conaffinity="1"/>'
        )
    path = tmp_path / f"gen{seed}.xml"
    path.write_text(xml, encoding="utf-8")
    return path


def _cli(*args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "PYTHONWARNINGS": "error::DeprecationWarning:treeik"}
    return subprocess.run(
        [sys.executable, "-m", "treeik", *args], cwd=cwd, env=env, capture_output=True,
        text=True, timeout=600,
    )  # fmt: skip


def test_retarget_keeps_geoms_apart_by_default_and_no_collision_turns_it_off(
    tmp_path: Path,
) -> None:
    """`treeik retarget` runs with the self-collision limit unless --no-collision; a robot
    without collision geoms says so in one stderr line and runs without."""
    from treeik.retarget.samples import sample_clip

    clip = str(sample_clip())
    runs = {}
    for flag in ((), ("--no-collision",)):
        out = tmp_path / ("off" if flag else "on")
        done = _cli("retarget", clip, "--robot", "humanoid", "--out", str(out), "--json",
                    "--no-plots", *flag, cwd=tmp_path)  # fmt: skip
        assert done.returncode == 0 and done.stderr == "", done.stderr
        runs[bool(flag)] = json.loads(done.stdout)
        assert (
            json.loads((out / "metrics.json").read_text())["frames"] == runs[bool(flag)]["frames"]
        )
    assert runs[False]["collision_pairs"] == 99  # every "self" pair of the bundled humanoid
    assert "collision_pairs" not in runs[True]
    plain = _generated(2, tmp_path, collide=False)
    done = _cli("retarget", clip, "--robot", plain.name, "--out", "plain", "--json",
                "--no-plots", cwd=tmp_path)  # fmt: skip
    assert done.returncode == 0, done.stderr
    notes = [line for line in done.stderr.splitlines() if "collision" in line]
    assert notes == [
        "gen2: no collision geoms (contype/conaffinity 0 on every geom): retargeting without "
        "the collision limit"
    ]
    assert "collision_pairs" not in json.loads(done.stdout)


@pytest.mark.parametrize("robot", ["humanoid", "gen0", "gen1"])
def test_hop_clip_has_no_self_penetration_and_one_exclusion_list(
    robot: str, tmp_path: Path
) -> None:
    """The CMU hop clip (jumps, arms swinging) retargeted with the defaults: no frame with a
    pair of non-adjacent collision geoms deeper than 5 mm (without the limit: 606 of 1,102
    frames on the bundled humanoid), and metrics.json's excluded pairs are the limit's own,
    reason for reason."""
    from treeik.retarget.floor import judged_geoms
    from treeik.retarget.motion import load_motion
    from treeik.retarget.pipeline import retarget
    from treeik.retarget.samples import sample_clip
    from treeik.retarget.self_collision import collision_settings

    model = robot if robot == "humanoid" else str(_generated(int(robot[3:]), tmp_path))
    res = retarget(load_motion(sample_clip("cmu_131_03_hop.bvh")), model)
    m = res.metrics
    assert m["self_penetration_frames"] == 0, m["self_penetration_pairs"]
    assert m["failed_ticks"] == 0 and m["limit_violations"] == 0
    mj = res.model.mj
    judged = {mj.geom(g).name or f"geom{g}" for g in judged_geoms(mj)[0]}
    settings = collision_settings("self", res.model, res.map, 1 / 120)
    rest = np.clip(res.model.home_q(), *res.model.lower_upper())
    chosen = select_pairs(res.model, settings, rest)
    solver_excluded = {
        (a, b, why)
        for a, b, why in chosen.dropped
        # out of reach, or a joint stop (the joints' ranges keep it apart): the solver's
        # alone, the figure still measures those pairs
        if a in judged and b in judged and not why.startswith(("out of reach", "joint stop"))
    }
    assert solver_excluded == {tuple(e) for e in m["self_penetration_excluded"]}
