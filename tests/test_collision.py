"""Collision avoidance on the QP: the pairs treeik chooses, bad input, and that it keeps geoms
apart where the same motion without it penetrates."""

from __future__ import annotations

from pathlib import Path

import mujoco
import numpy as np
import pytest

from treeik.errors import SolverError
from treeik.solvers import make_solver, make_target
from treeik.solvers.collision import CollisionSettings, pair_distances, select_pairs

CHAIN = Path(__file__).parent / "models" / "closed_chain.xml"


def test_self_pairs_and_why_the_others_are_dropped(chain) -> None:
    chosen = select_pairs(chain, CollisionSettings(environment=["obstacle"]), chain.home_q())
    assert chosen.names == [("obstacle", "l2_geom")]
    reasons = {(a, b): r for a, b, r in chosen.dropped}
    assert reasons[("l1_geom", "l2_geom")] == "parent and child bodies"
    assert reasons[("obstacle", "l1_geom")] == "parent and child bodies"  # l1 hangs off the world
    unnamed = {
        k: r for k, r in reasons.items() if k[0].startswith("geom") or k[1].startswith("geom")
    }
    assert unnamed and set(unnamed.values()) == {"contype/conaffinity: cannot collide"}


def _sweep(model, solver, pairs, dt=0.01, seconds=3.0) -> float:
    """The tip sweeps a half circle through the obstacle; the smallest pair distance [m]."""
    data = mujoco.MjData(model.mj)
    q, worst = model.home_q(), np.inf
    n = int(seconds / dt)
    for k in range(n):
        a = k / n * np.pi
        q = solver.step(q, [make_target("tip", [1 + np.cos(a), 1.2 * np.sin(a), 0.0])], dt)
        data.qpos[:] = q
        mujoco.mj_kinematics(model.mj, data)
        worst = min(worst, float(pair_distances(model, data, pairs).min()))
    return worst


def test_collision_keeps_the_link_out_of_the_obstacle(chain) -> None:
    setting = {"environment": ["obstacle"], "minimum_distance": 0.02, "detection_distance": 0.1}
    on = make_solver("qp", chain, collision=setting)
    pairs = on.collision_pairs.pairs
    off = make_solver("qp", chain)
    assert _sweep(chain, off, pairs) < -0.2  # without it the link goes through the sphere
    # With it the link stays out, within 1 mm of the margin: the linearised limit alone lets
    # the gap fall ~10 mm under it on this sweep; the step guard cuts that back.
    assert _sweep(chain, on, pairs) >= 0.02 - 1e-3
    assert on.failed_ticks == 0
    assert on.guarded_ticks > 0  # the guard was needed here, not idle


@pytest.mark.parametrize(
    "setting,match",
    [
        ({"pairs": [("l2_geom", "nothing")]}, r"no geom or body named 'nothing'"),
        ({"pairs": []}, r"no geom pair left to watch"),
        ({"minimum_distance": -0.1}, r"minimum_distance must be a number >= 0"),
        ({"minimum_distance": 0.1, "detection_distance": 0.05}, r"must exceed minimum_distance"),
        ({"gain": 2.0}, r"gain must be in \(0, 1\]"),
        (
            {"pairs": [("obstacle", "l2_geom")], "minimum_distance": 1.5, "detection_distance": 2},
            r"at the start",
        ),
        ({"pairz": "self"}, r"unknown key 'pairz'"),
        (42, r"must be 'self' or a table"),
        ({"pairs": [("l2_geom",)]}, r"must be a pair"),
    ],
)
def test_bad_collision_settings_give_one_clear_error(chain, setting, match) -> None:
    with pytest.raises(SolverError, match=match):
        make_solver("qp", chain, collision=setting)


def test_named_pair_in_penetration_is_named(chain) -> None:
    # The obstacle moved onto l2 for this test: the pair starts 0.1 m deep.
    spec = mujoco.MjSpec.from_file(str(CHAIN))
    spec.geom("obstacle").pos = [1.5, 0.0, 0.0]
    from treeik.model import RobotModel

    moved = RobotModel(spec.compile(), "moved")
    with pytest.raises(SolverError, match=r"collision pair \(obstacle, l2_geom\) is -\d+\.\d mm"):
        make_solver("qp", moved, collision={"pairs": [("obstacle", "l2")]})


@pytest.mark.parametrize("name", ["humanoid", "seed_tree"])
def test_collision_geoms_change_no_mass_and_are_not_drawn(name: str) -> None:
    """The bundled collision capsules (class "collision") add no mass: the same model with
    them deleted has the same masses, inertias and centre of mass to 1e-12."""
    from treeik.resources import bundled_model

    path = str(bundled_model(name))
    full = mujoco.MjModel.from_xml_path(path)
    spec = mujoco.MjSpec.from_file(path)
    for g in [g for g in spec.geoms if g.name.endswith("_collision")]:
        spec.delete(g)
    bare = spec.compile()
    ids = [g for g in range(full.ngeom) if full.geom(g).name.endswith("_collision")]
    assert len(ids) >= 9 and full.ngeom - bare.ngeom == len(ids)
    assert all(full.geom_group[g] == 3 and full.geom_contype[g] == 2 for g in ids)
    for attr in ("body_mass", "body_inertia", "body_ipos", "body_iquat"):
        np.testing.assert_allclose(getattr(full, attr), getattr(bare, attr), atol=1e-12)
    rng = np.random.default_rng(0)
    for _ in range(3):
        q = full.qpos0 + rng.uniform(-0.3, 0.3, full.nq) * (
            np.arange(full.nq) >= (7 if name == "humanoid" else 0)
        )
        d_full, d_bare = mujoco.MjData(full), mujoco.MjData(bare)
        d_full.qpos[:] = d_bare.qpos[:] = q
        mujoco.mj_forward(full, d_full)
        mujoco.mj_forward(bare, d_bare)
        np.testing.assert_allclose(d_full.subtree_com, d_bare.subtree_com, atol=1e-12)
        np.testing.assert_allclose(d_full.site_xpos, d_bare.site_xpos, atol=1e-12)


SCENARIO_DIR = Path(__file__).resolve().parents[1] / "scenarios"


@pytest.mark.parametrize(
    "name,pair",
    [
        ("humanoid_hand_sweep", "right_"),  # the right forearm or hand
        ("tree_obstacle", "post–L5_collision"),
    ],
)
def test_bundled_collision_scenarios_keep_the_margin_and_penetrate_without(
    name: str, pair: str
) -> None:
    from treeik.runner import run
    from treeik.scenario import load_scenario

    sc = load_scenario(SCENARIO_DIR / f"{name}.toml")
    minimum = sc.collision_settings().minimum_distance
    on = run(sc)
    m = on.collision_metrics()
    assert m["avoidance"] and m["ticks_in_penetration"] == 0
    assert on.min_collision_distance >= minimum - 1e-3, m
    assert pair in on.closest_pair()  # the pair the scenario is about did come close
    assert on.failed_ticks == 0 and on.passed, on.failures()
    off = run(sc, collision=False)
    m_off = off.collision_metrics()
    assert not m_off["avoidance"] and m_off["pairs"] == m["pairs"]  # the same pairs measured
    assert off.min_collision_distance < -0.05 and m_off["ticks_in_penetration"] > 20, m_off
    assert pair in off.closest_pair()
    assert not off.passed  # its min_collision_distance tolerance catches it


def test_scenario_obstacles_metrics_and_plot(tmp_path: Path) -> None:
    from treeik.runner import run
    from treeik.scenario import load_scenario

    sc = load_scenario(SCENARIO_DIR / "tree_obstacle.toml")
    post = sc.model.mj.geom("post")
    assert post.type[0] == mujoco.mjtGeom.mjGEOM_CAPSULE
    np.testing.assert_allclose(post.size[:2], [0.2, 0.6])
    assert sc.obstacles == ("post",) and "post" in sc.collision["environment"]
    res = run(sc, duration=0.5, collision=False)
    written = res.save(tmp_path)
    assert tmp_path / "collision.png" in written and (tmp_path / "collision.png").stat().st_size
    log = np.load(tmp_path / "log.npz")
    assert log["collision/distance"].shape == (len(res.t), len(res.collision_pairs.pairs))
    assert ("post", "L5_collision") in [tuple(p) for p in log["collision/pairs"]]


OBSTACLE_BASE = """
model = "seed_tree"
duration = 1.0
rate = 10.0
[tolerance]
max_position = 1.0
[[obstacles]]
name = "ball"
type = "sphere"
size = [0.2]
position = [0.0, 3.0, 4.0]
[solver.settings]
collision = "self"
[frames.E1]
position_only = true
trajectory = { type = "hold" }
"""


@pytest.mark.parametrize(
    "edit,words",
    [
        (('type = "sphere"', 'type = "cone"'), ["obstacles[0].type", "unknown value 'cone'"]),
        (("size = [0.2]", "size = [0.2, 1.0]"), ["obstacles[0].size", "array of 1 numbers"]),
        (("size = [0.2]", "size = [-0.2]"), ["obstacles[0].size", "must be > 0"]),
        (('name = "ball"', 'name = "L5_vis"'), ["obstacles[0].name", "already taken"]),
        (("position = [0.0, 3.0, 4.0]", "pos = [0, 3, 4]"), ["obstacles[0].position", "missing"]),
        (
            ('collision = "self"', 'collision = { pairs = [["ball", "L99"]] }'),
            ["solver.settings.collision", "no geom or body named 'L99'"],
        ),
        (
            (
                'collision = "self"',
                'collision = { pairs = [["ball", "L2"]], minimum_distance = 3.0, '
                "detection_distance = 4.0 }",
            ),
            ["solver.settings.collision", "(ball, L2_collision) is", "at the start"],
        ),
    ],
)
def test_bad_obstacles_and_collision_tables_give_one_line(tmp_path: Path, edit, words) -> None:
    from conftest import assert_one_line_error
    from treeik.errors import ScenarioError
    from treeik.scenario import load_scenario

    text = OBSTACLE_BASE.replace(*edit)
    assert text != OBSTACLE_BASE
    p = tmp_path / "bad.toml"
    p.write_text(text)
    assert_one_line_error(ScenarioError, lambda: load_scenario(p), *words)


def test_step_guard_finds_what_measuring_every_pair_finds() -> None:
    """The guard measures only the pairs that could have come close; on random steps, small
    and large, its worst violation equals the one found by measuring every pair."""
    from treeik.model import load_model
    from treeik.solvers.collision import StepGuard
    from treeik.solvers.collision_guard import GUARD_BAND, GUARD_CREEP, GUARD_TOLERANCE

    model = load_model("humanoid")
    setting = {"environment": ["floor"], "minimum_distance": 0.02, "detection_distance": 0.08}
    solver = make_solver("qp", model, collision=setting)
    guard = solver._guard
    assert isinstance(guard, StepGuard)
    pairs = list(zip(guard.g1, guard.g2, strict=True))
    lo, hi = model.lower_upper()
    rng = np.random.default_rng(3)
    start, end = mujoco.MjData(model.mj), mujoco.MjData(model.mj)
    violations = 0
    for i in range(60):
        q = model.home_q().copy()
        q[7:] = np.clip(q[7:] + rng.normal(0.0, 0.3, model.nq - 7), lo[7:], hi[7:])
        dq = rng.normal(0.0, [0.003, 0.03, 0.2][i % 3], model.nv)
        solver.configuration.update(q)
        guard.limit.compute_qp_inequalities(solver.configuration, 0.01)  # as the QP does
        q_next, worst = guard.overshoot(q, dq, solver.configuration.data)
        start.qpos[:], end.qpos[:] = q, q_next
        mujoco.mj_kinematics(model.mj, start)
        mujoco.mj_kinematics(model.mj, end)
        d0, d1 = pair_distances(model, start, pairs), pair_distances(model, end, pairs)
        limit = guard.limit.pair_minimum - GUARD_TOLERANCE
        # A tick may creep GUARD_CREEP under the limit (or its start), down to GUARD_BAND.
        floor = np.maximum(np.minimum(limit, d0) - GUARD_CREEP, np.minimum(limit - GUARD_BAND, d0))
        bad = (d1 < limit) & (d1 < floor)
        expect = float(np.max(floor - d1, where=bad, initial=0.0))
        assert worst == pytest.approx(expect, abs=1e-12), i
        violations += worst > 0
    assert violations >= 10  # the large steps do violate: the comparison is not vacuous


def _random_q(model, rng, spread: float) -> np.ndarray:
    lo, hi = model.lower_upper()
    q = model.home_q().copy()
    q[7:] = np.clip(q[7:] + rng.normal(0.0, spread, model.nq - 7), lo[7:], hi[7:])
    return q


def test_rows_and_dq_equal_stock_minks_collision_limit() -> None:
    """treeik assembles the limit's rows itself (active pairs only, Jacobians batched); the
    oracle is mink's own CollisionAvoidanceLimit through mink.solve_ik: same rows for the
    pairs within the detection distance, no row for the others, Δq equal to 1e-9."""
    import mink

    from treeik.model import load_model

    model = load_model("humanoid")
    setting = {
        "environment": ["floor"],
        "minimum_distance": 0.02,
        "detection_distance": 0.08,
        "gain": 0.5,
    }
    on = make_solver("qp", model, collision=setting)
    limit = on._guard.limit
    stock_limit = mink.CollisionAvoidanceLimit(
        model.mj,
        [([a], [b]) for a, b in on.collision_pairs.pairs],
        gain=0.5,
        minimum_distance_from_collisions=0.02,
        collision_detection_distance=0.08,
    )
    stock = make_solver("qp", model, fast=False, collision=setting)
    stock.user_limits[-1] = stock_limit  # stock mink's limit object, through mink.solve_ik
    stock._limits = None
    row_of = {p: i for i, p in enumerate(stock_limit.geom_id_pairs)}
    cfg = mink.Configuration(model.mj)
    rng = np.random.default_rng(5)
    active = 0
    for i in range(12):
        q = _random_q(model, rng, 0.5)
        cfg.update(q)
        mine, theirs = (
            limit.compute_qp_inequalities(cfg, 0.01),
            stock_limit.compute_qp_inequalities(cfg, 0.01),
        )
        bounded = np.flatnonzero(np.isfinite(theirs.h))
        rows = [row_of[limit.geom_id_pairs[k]] for k in limit.last.idx]
        assert sorted(rows) == sorted(bounded.tolist()), i
        if rows:
            np.testing.assert_allclose(mine.G, theirs.G[rows], atol=1e-12)
            np.testing.assert_allclose(mine.h, theirs.h[rows], rtol=1e-12)
        active += len(rows)
        targets = [make_target("right_hand", [0.2, -0.1, 1.1]), make_target("pelvis", [0, 0, 0.9])]
        np.testing.assert_allclose(
            on.delta_q(q, targets, 0.01), stock.delta_q(q, targets, 0.01), atol=1e-9
        )
    assert active >= 20  # pairs within the detection distance: the rows were compared


def test_reused_measurements_change_nothing(monkeypatch: pytest.MonkeyPatch) -> None:
    """The guard's measurement at a tick's end is the next tick's: the same run with the
    reuse switched off gives the same configurations bit for bit (every pair within the
    detection distance measured: which pairs a measurement leaves out depends on what it
    reuses, tests/test_collision_leave_out.py)."""
    from treeik.model import load_model
    from treeik.solvers import collision_limit

    monkeypatch.setattr(collision_limit, "LEAVE_OUT_MARGIN", np.inf)
    model = load_model("humanoid")
    setting = {"minimum_distance": 0.02, "detection_distance": 0.08, "gain": 0.5}
    runs = []
    for reuse in (True, False):
        solver = make_solver("qp", model, collision=setting)
        solver._guard.limit._reuse = reuse
        q, out, watched = model.home_q(), [], 0
        for k in range(40):
            hand = [0.25 - 0.01 * k, -0.2 + 0.01 * k, 1.1]  # across the chest
            q = solver.step(q, [make_target("right_hand", hand)], 0.02)
            out.append(q)
            watched += solver._guard.limit.last.idx.size
        runs.append((np.array(out), solver.guarded_ticks, watched))
    assert runs[0][1:] == runs[1][1:] and runs[0][2] > 40  # pairs were watched all along
    assert np.array_equal(runs[0][0], runs[1][0])


def test_pairs_out_of_reach_are_left_out_and_never_come_close() -> None:
    """A pair whose bound (reach, or sampled over the joint ranges) exceeds the detection
    distance is dropped with its bound; random configurations never bring it closer."""
    from treeik.model import load_model
    from treeik.solvers.collision import Reach

    # Sibling bodies (the two thighs) and pairs within minimum_distance at home (not touching)
    # are watched: humanoid 99 (91 before), seed tree 34 (33).
    for name, kept in (("humanoid", 99), ("seed_tree", 34)):
        model = load_model(name)
        settings = CollisionSettings(minimum_distance=0.02, detection_distance=0.08)
        chosen = select_pairs(model, settings, model.home_q())
        assert len(chosen.pairs) == kept
        out = [(a, b) for a, b, r in chosen.dropped if r.startswith("out of reach")]
        assert len(out) in (2, 6)
        mj = model.mj
        ids = [(mj.geom(a).id, mj.geom(b).id) for a, b in out]
        reach = Reach(mj)
        bounds = np.array([reach.lower_bound(a, b) for a, b in ids])
        assert (bounds > 0.08).all()
        lo, hi = model.lower_upper()
        lo, hi = np.maximum(lo, -np.pi), np.minimum(hi, np.pi)
        rng = np.random.default_rng(2)
        data = mujoco.MjData(mj)
        closest = np.full(len(ids), np.inf)
        for _ in range(1500):
            data.qpos[:] = rng.uniform(lo, hi)
            mujoco.mj_kinematics(mj, data)
            closest = np.minimum(closest, pair_distances(model, data, ids))
        assert (closest >= bounds).all(), (name, closest, bounds)


ARM = """<mujoco><compiler angle="radian"/><worldbody>
<geom name="ball" type="sphere" size="0.2" pos="1 1.2 0"/>
<body name="l1"><joint name="a1" axis="0 0 1" range="-3 3"/>
<geom name="g1" type="capsule" fromto="0 0 0 1 0 0" size="0.05"/>
<body name="l2" pos="1 0 0"><joint name="a2" axis="0 0 1" range="-3 3"/>
<geom name="g2" type="capsule" fromto="0 0 0 1 0 0" size="0.05"/><site name="tip" pos="1 0 0"/>
</body></body></worldbody></mujoco>"""


@pytest.mark.parametrize("start", ["touching", "inside"])
def test_a_pair_starting_at_or_inside_the_margin_recovers(start: str) -> None:
    """Touching (distance exactly 0) mink's normal is its x-axis fallback: the tick headed into
    the ball, the guard refused it, every tick (frozen). With the distance's gradient as the
    normal, and inside the ball, the arm moves out toward a target away from it."""
    from treeik.model import RobotModel

    arm = RobotModel(mujoco.MjModel.from_xml_string(ARM), "arm")
    setting = {"environment": ["ball"], "minimum_distance": 0.02, "detection_distance": 0.1}
    solver = make_solver("qp", arm, collision=setting)
    pair = [(0, 2)]
    data = mujoco.MjData(arm.mj)

    def dist(q):
        data.qpos[:] = q
        mujoco.mj_kinematics(arm.mj, data)
        return float(pair_distances(arm, data, pair)[0])

    q = arm.home_q().copy()
    if start == "inside":
        q[1] = np.pi / 2  # the tip 50 mm deep
    else:
        lo, hi = 1.2, np.pi / 2
        for _ in range(60):
            q[1] = 0.5 * (lo + hi)
            lo, hi = (q[1], hi) if dist(q) > 0 else (lo, q[1])
        q[1] = hi
    d0, q0 = dist(q), q.copy()
    assert (abs(d0) < 1e-12) if start == "touching" else d0 < -0.04
    for _ in range(150):
        q = solver.step(q, [make_target("tip", [0.3, 1.0, 0.0])], 0.01)
        assert dist(q) >= min(d0, 0.02 - 5e-4) - 1e-9  # never deeper than it started
    assert np.abs(q - q0).max() > 0.4 and dist(q) > 0.02
    assert np.linalg.norm(data.site_xpos[0] - [0.3, 1.0, 0.0]) < 1e-3


def test_split_ticks_keep_the_floating_base_speed_limits() -> None:
    """A split tick's sub-steps each keep their share of the base's limits in their own
    frame; added up they left it (measured here before the fix: 5 % over the angular limit,
    17 % over the linear one at dt = 0.2 s). The whole tick is now scaled back into them."""
    from treeik.model import load_model

    model = load_model("humanoid")
    setting = {"minimum_distance": 0.02, "detection_distance": 0.08, "gain": 0.5}
    solver = make_solver("qp", model, collision=setting)
    dt, q = 0.2, model.home_q().copy()
    data = mujoco.MjData(model.mj)
    pelvis = model.mj.body("pelvis").id
    rng = np.random.default_rng(0)
    worst = 0.0
    for _ in range(40):
        data.qpos[:] = q
        mujoco.mj_kinematics(model.mj, data)
        R = data.xmat[1].reshape(3, 3)  # the free joint's body
        axis = rng.normal(size=3)
        turn = np.concatenate([[np.cos(1.0)], np.sin(1.0) * axis / np.linalg.norm(axis)])
        wxyz = np.zeros(4)
        mujoco.mju_mulQuat(wxyz, data.xquat[pelvis], turn)
        hand = data.xpos[1] + R @ np.array([0.08, 0.0, 0.05])  # into the chest
        where = data.xpos[pelvis] + rng.normal(size=3) * 0.5
        targets = [make_target("pelvis", where, wxyz), make_target("right_hand", hand)]
        q_next = solver.step(q, targets, dt)
        total = np.zeros(model.nv)
        mujoco.mj_differentiatePos(model.mj, total, 1.0, q, q_next)
        angular = np.abs(total[3:6]).max() / (solver.free_angular_velocity * dt)
        linear = np.abs(R.T @ total[:3]).max() / (solver.free_linear_velocity * dt)
        worst = max(worst, angular, linear)
        q = q_next
    assert solver.guarded_ticks > 20 and solver.failed_ticks == 0
    assert worst <= 1.0 + 1e-9


def test_drag_obstacle_flag_adds_the_obstacle_and_joins_the_environment() -> None:
    import argparse

    from conftest import assert_one_line_error
    from treeik.cli import drag
    from treeik.errors import ScenarioError, ViewerError

    parser = argparse.ArgumentParser()
    drag.add_parser(parser.add_subparsers())
    args = parser.parse_args(
        [
            "drag",
            "seed_tree",
            "--collision",
            "self",
            "--obstacle",
            "post=capsule:0.2,0.6@0.75,2.9,5.05",
        ]
    )
    model, collision = drag.drag_model(args)
    np.testing.assert_allclose(model.mj.geom("post").size[:2], [0.2, 0.6])
    np.testing.assert_allclose(model.mj.geom("post").pos, [0.75, 2.9, 5.05])
    assert collision == {"pairs": "self", "environment": ["post"]}
    solver = make_solver("qp", model, collision=collision)
    assert ("post", "L5_collision") in solver.collision_pairs.names
    for bad, cls, words in [
        ("ball=cone:0.2@0,0,0", ScenarioError, ["--obstacle", "unknown value 'cone'"]),
        ("ball=sphere:0.2", ViewerError, ["NAME=TYPE:SIZE@X,Y,Z"]),
        ("ball=sphere:-1@0,0,0", ScenarioError, ["must be > 0"]),
    ]:
        args = parser.parse_args(["drag", "seed_tree", "--obstacle", bad])
        assert_one_line_error(cls, lambda a=args: drag.drag_model(a), *words)


def test_the_mink_pin_covers_the_private_members_read() -> None:
    """WatchedLimit reads no private member of mink's (MINK_PRIVATE_MEMBERS is empty: its pairs,
    broad phase and rows come from public MuJoCo data); the installed mink lies inside
    pyproject's pin and the source check below finds none read."""
    import re
    from importlib.metadata import version

    import mink

    from conftest import REPO
    from treeik.model import load_model
    from treeik.solvers.collision import MINK_PRIVATE_MEMBERS

    pin = re.search(r'"mink>=([\d.]+),<([\d.]+)"', (REPO / "pyproject.toml").read_text())
    assert pin, "pyproject.toml pins mink with an upper bound"
    installed = tuple(int(x) for x in version("mink").split(".")[:2])
    low = tuple(int(x) for x in pin[1].split(".")[:2])
    high = tuple(int(x) for x in pin[2].split(".")[:2])
    assert low <= installed < high, (installed, pin.group(0))
    model = load_model("humanoid")
    solver = make_solver("qp", model, collision={"environment": ["floor"]})
    limit = solver._guard.limit
    assert isinstance(limit, mink.CollisionAvoidanceLimit)
    missing = [n for n in MINK_PRIVATE_MEMBERS if not hasattr(limit, n)]
    assert missing == [], missing
    # ... and the list is whole: every mink-private name WatchedLimit's source reads is in it.
    import inspect

    from treeik.solvers.collision import WatchedLimit

    private = r"self\.(_[a-z][a-z0-9_]*)"
    ours = set(re.findall(private, inspect.getsource(WatchedLimit)))
    minks = set(re.findall(private, inspect.getsource(mink.CollisionAvoidanceLimit)))
    minks |= set(
        re.findall(r"def (_[a-z][a-z0-9_]*)", inspect.getsource(mink.CollisionAvoidanceLimit))
    )
    defined_here = set(re.findall(r"def (_[a-z][a-z0-9_]*)", inspect.getsource(WatchedLimit)))
    assert (ours & minks) - defined_here == set(MINK_PRIVATE_MEMBERS)
