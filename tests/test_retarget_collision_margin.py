"""The distance retargeting's collision limit keeps between the two legs: legs whose geoms rest
9.5 mm apart (a Kuavo S45's two hip-pitch cylinders) may still bring their feet together by
what the geoms have to give, down to :data:`~treeik.retarget.self_collision.LEGS_MINIMUM_M`,
never into each other; and the ``closer`` setting that carries it."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from treeik.errors import SolverError
from treeik.model import RobotModel
from treeik.retarget.mapping import Keypoint, RetargetMap
from treeik.retarget.self_collision import collision_settings
from treeik.solvers import make_solver, make_target
from treeik.solvers.collision import CollisionSettings, pair_distances, select_pairs

#: [m]: the thigh balls' gap at rest, their radius, their offset below each hip, the hips' y.
REST_GAP, RADIUS, BELOW, HIP_Y = 0.0095, 0.02, 0.1, 0.05


def _legs(seed: int) -> tuple[RobotModel, list[str], list[str]]:
    """Two legs hanging off the world on hip-roll hinges, a ball on each thigh 9.5 mm from the
    other's at rest (each leg's other geom, a shin, a visual geom named like its body); the
    feet's site names and the legs' body names."""
    rng = np.random.default_rng(seed)
    n = ["".join(rng.choice(list("lmnopqrstu"), 7)) for _ in range(5)]
    inward = HIP_Y - (REST_GAP / 2 + RADIUS)
    legs = ""
    for k, sign in enumerate((1.0, -1.0)):
        legs += f"""<body name="{n[k]}" pos="0 {sign * HIP_Y} 1">
 <joint name="{n[k]}j" axis="1 0 0" range="-0.5 0.5"/>
 <geom type="sphere" size="{RADIUS}" pos="0 {-sign * inward} {-BELOW}"/>
 <geom name="{n[k]}" type="capsule" size="0.01" fromto="0 0 -0.15 0 0 -0.45" contype="0"
  conaffinity="0"/>
 <site name="{n[k + 2]}" pos="0 0 -0.5"/>
</body>"""
    xml = f'<mujoco><compiler angle="radian"/><worldbody>{legs}</worldbody></mujoco>'
    return RobotModel(mujoco.MjModel.from_xml_string(xml), n[4]), n[2:4], n[:2]


def test_legs_resting_inside_a_centimetre_bring_their_feet_together() -> None:
    """Feet targets 13.5 mm nearer the middle each (thighs 4.1 mm apart there): kept 1 cm
    apart, the pair kept its rest distance less 1 mm and the feet stopped about 11 mm short
    each; as two legs (the map's contact keypoints on the two feet) they reach their targets,
    the balls never closer than 3 mm."""
    model, feet, _ = _legs(4)
    mj, data = model.mj, mujoco.MjData(model.mj)
    balls = (0, 2)
    data.qpos[:] = [-0.027, 0.027]  # each leg 27 mrad inward
    mujoco.mj_kinematics(mj, data)
    assert 0.004 < float(pair_distances(model, data, [balls])[0]) < 0.0043
    targets = [make_target(f, data.site(f).xpos.copy()) for f in feet]
    m = RetargetMap(tuple(Keypoint(f, f"src{i}", contact=True) for i, f in enumerate(feet)))
    dt = 1 / 120
    solver = make_solver("qp", model, collision=collision_settings("self", model, m, dt))
    assert [tuple(p) for p in solver.collision_pairs.pairs] == [balls]
    q, closest = model.home_q(), np.inf
    for _ in range(240):
        q = solver.step(q, targets, dt)
        data.qpos[:] = q
        mujoco.mj_kinematics(mj, data)
        closest = min(closest, float(pair_distances(model, data, [balls])[0]))
    for t, f in zip(targets, feet, strict=True):
        assert np.linalg.norm(data.site(f).xpos - t.position) < 5e-4
    assert 0.003 - 5e-4 <= closest < 0.0043  # the legs' minimum, less the step guard's 0.5 mm


def test_closer_sets_a_pairs_distance_and_bad_closer_is_one_line() -> None:
    """``closer`` (A, B, distance): the pairs between A and B keep it (``body:NAME`` the
    body where a geom shares its name); bad triples are one SolverError line."""
    model, _, bodies = _legs(5)
    base = {"detection_distance": 0.05}
    plain = select_pairs(model, CollisionSettings(**base), model.home_q())
    assert plain.minimum == [pytest.approx(REST_GAP - 1e-3)]  # resting inside 1 cm
    sides = (f"body:{bodies[0]}", f"body:{bodies[1]}")
    near = select_pairs(model, CollisionSettings(**base, closer=[(*sides, 0.004)]), model.home_q())
    assert near.pairs == plain.pairs and near.minimum == [0.004]
    # without the prefix the name is the visual geom's, which pairs with nothing
    by_geom = CollisionSettings(**base, closer=[(*bodies, 0.004)])
    assert select_pairs(model, by_geom, model.home_q()).minimum == plain.minimum
    for closer, words in (
        ([sides], "must be \\(A, B, distance\\)"),
        ([(*sides, 0.05)], "must be under detection_distance"),
        ([(*sides, -0.001)], "closer\\[0\\] distance"),
        ([("body:nope", sides[1], 0.004)], "no geom or body named"),
    ):
        with pytest.raises(SolverError, match=words):
            select_pairs(model, CollisionSettings(**base, closer=closer), model.home_q())
