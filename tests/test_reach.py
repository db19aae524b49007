"""The reach bound (treeik.solvers.reach): a target farther from its chain's first joint than
the chain can stretch is named in a failed solve's message, and the POE solvers search it with
plain restarts, not the two-level ones (a tip 10 m out on the 60-joint, 8-frame tree took 7.5 s
with them, 0.78 s without)."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from treeik.bench.problems import random_q, scaling_tree, static_problems
from treeik.model import RobotModel, frame_pose
from treeik.solvers import make_target
from treeik.solvers.reach import ReachBound
from treeik.solvers.registry import make_solver


def _mixed_chain(seed: int) -> RobotModel:
    """A fixed-base tree of randomly named links with hinge, ball and slide joints (one with
    its qpos0 off zero), two sites on two branches."""
    rng = np.random.default_rng(seed)
    names = [f"l{seed}_{k}_{rng.integers(1_000_000)}" for k in range(7)]

    def off() -> str:
        return " ".join(f"{v:.3f}" for v in rng.uniform(-0.4, 0.4, 3))

    def axis() -> str:
        return " ".join(f"{v:.3f}" for v in rng.normal(size=3))

    xml = f"""<mujoco><worldbody>
      <body name="{names[0]}" pos="0.2 -0.1 0.5">
        <joint name="j0" type="hinge" axis="{axis()}" range="-2 2" pos="{off()}"/>
        <geom size="0.05"/>
        <body name="{names[1]}" pos="{off()}">
          <joint name="j1" type="ball" range="0 1.2" pos="{off()}"/>
          <geom size="0.05"/>
          <body name="{names[2]}" pos="{off()}">
            <joint name="j2" type="slide" axis="{axis()}" range="-0.3 0.5" ref="0.2"/>
            <joint name="j3" type="hinge" axis="{axis()}" range="-1.5 1.5" pos="{off()}"/>
            <geom size="0.05"/>
            <site name="s_{names[3]}" pos="{off()}"/>
          </body>
        </body>
        <body name="{names[4]}" pos="{off()}">
          <joint name="j4" type="hinge" axis="{axis()}" range="-2 2"/>
          <geom size="0.05"/>
          <body name="{names[5]}" pos="{off()}">
            <joint name="j5" type="hinge" axis="{axis()}" range="-2 2" pos="{off()}"/>
            <geom size="0.05"/>
            <site name="s_{names[6]}" pos="{off()}"/>
          </body>
        </body>
      </body>
    </worldbody></mujoco>"""
    return RobotModel(mujoco.MjModel.from_xml_string(xml), name=f"mixed{seed}")


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_every_configuration_keeps_each_frame_within_its_bound(seed: int) -> None:
    """At 2,000 random configurations (ball joints turned anywhere, slides over their whole
    range) no frame leaves its bound's ball (the farthest seen: 23-70 % of its radius: the
    random axes and ranges keep the links from lining up; the straight chain below reaches
    its bound)."""
    model = _mixed_chain(seed)
    mj = model.mj
    reach = ReachBound(model)
    sites = [mujoco.mj_id2name(mj, mujoco.mjtObj.mjOBJ_SITE, i) for i in range(mj.nsite)]
    bounds = {s: reach.bound(s) for s in sites}
    assert all(b is not None for b in bounds.values())
    data = mujoco.MjData(mj)
    rng = np.random.default_rng(seed)
    for _ in range(2000):
        data.qpos[:] = random_q(model, rng)
        for j in model.joints:  # ball joints turned anywhere (random_q leaves them)
            if j.type == "ball":
                quat = rng.normal(size=4)
                data.qpos[j.qpos_adr : j.qpos_adr + 4] = quat / np.linalg.norm(quat)
        mujoco.mj_kinematics(mj, data)
        for s in sites:
            anchor, radius = bounds[s]  # type: ignore[misc]
            d = float(np.linalg.norm(frame_pose(data, model.frame(s))[:3, 3] - anchor))
            assert d <= radius * (1 + 1e-12), (s, d, radius)


def test_a_straight_chain_at_full_stretch_is_at_its_bound() -> None:
    """Links in a line along x, hinges about z, a slide along x at the end of its travel:
    the tip sits exactly on the bound (it is tight where the chain can stretch)."""
    xml = """<mujoco><worldbody><body name="a" pos="0 0 1">
      <joint type="hinge" axis="0 0 1" range="-1 1"/><geom size="0.05"/>
      <body name="b" pos="0.4 0 0"><joint type="hinge" axis="0 0 1" range="-1 1"/>
        <geom size="0.05"/>
        <body name="c" pos="0.3 0 0"><joint name="s" type="slide" axis="1 0 0" range="0 0.25"/>
          <geom size="0.05"/><site name="tip" pos="0.2 0 0"/></body></body>
    </body></worldbody></mujoco>"""
    model = RobotModel(mujoco.MjModel.from_xml_string(xml), name="straight")
    found = ReachBound(model).bound("tip")
    assert found is not None
    anchor, radius = found
    np.testing.assert_allclose(anchor, [0.0, 0.0, 1.0], atol=1e-12)
    assert radius == pytest.approx(0.4 + 0.3 + 0.2 + 0.25, abs=1e-12)


def test_a_floating_base_has_no_bound() -> None:
    from treeik.model import load_model

    reach = ReachBound(load_model("humanoid"))
    assert reach.bound("left_hand") is None
    assert reach.beyond([make_target("left_hand", [50.0, 0.0, 0.0])], 1e-6) is None


@pytest.mark.parametrize("name", ["poe-lm", "qp"])
def test_a_target_out_of_reach_is_named_and_skips_the_two_levels(
    name: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A tip 10 m out on the bench's 60 x 8 tree (3.7 m of reach): the message says which
    target and by how much; poe-lm's search makes its 200 restarts without the two-level
    search (built at the first restart before: a tenth of the cost after it); the bench's
    reachable targets (FK of random angles) are never judged out of reach."""
    from treeik.solvers import newton

    model = scaling_tree(60, 8)
    frames = [f"tip{b}" for b in range(8)]
    problems = static_problems(model, 100, np.random.default_rng(3), frames)
    reach = ReachBound(model)
    assert all(reach.beyond(targets, 1e-6) is None for targets, _ in problems)
    built = []
    real = newton.tree_branches
    monkeypatch.setattr(newton, "tree_branches", lambda *a: built.append(1) or real(*a))
    targets = list(problems[0][0])
    targets[0] = make_target("tip0", [10.0, 0.0, 0.0])
    solver = make_solver(name, model)
    res = solver.solve(targets, restarts=20)
    assert not res.converged and res.restarts == 20, res.message
    assert "target 'tip0' lies 10.3 m from its chain's first joint, which reaches 3." in res.message
    assert built == []
    solver.solve(problems[1][0], restarts=20)  # reachable: the two levels as before
    assert built == ([1] if name == "poe-lm" else [])
