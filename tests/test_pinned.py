"""The pinned figures (treeik.retarget.quality): a hinge on the solver's narrowed bound counts as
pinned though feasibility, measured against the model's own range, still holds."""

from __future__ import annotations

import random
import string

import mujoco
import numpy as np
import pytest

from treeik.model import RobotModel
from treeik.retarget.quality import LIMIT_BAND, PIN_BAND, compute_quality

FPS = 100.0
MARGIN = 0.012  # the retarget's margin, as pipeline.LIMIT_MARGIN_SHARE


def _chain(seed: int) -> tuple[RobotModel, list[str]]:
    """A floating chain of three hinges with random names and ranges (one unlimited)."""
    rng = random.Random(seed)
    names = ["".join(rng.choices(string.ascii_lowercase, k=7)) for _ in range(3)]
    ranges = [(-rng.uniform(0.2, 1.5), rng.uniform(0.2, 1.5)) for _ in range(2)]
    xml = f"""<mujoco><worldbody><body name="b0" pos="0 0 1"><freejoint/>
      <geom type="capsule" fromto="0 0 0 0 0 -0.3" size="0.04"/>
      <body name="b1" pos="0 0 -0.3">
        <joint name="{names[0]}" axis="0 1 0" range="{ranges[0][0]} {ranges[0][1]}"/>
        <geom type="capsule" fromto="0 0 0 0 0 -0.3" size="0.03"/>
        <body name="b2" pos="0 0 -0.3">
          <joint name="{names[1]}" axis="1 0 0" range="{ranges[1][0]} {ranges[1][1]}"/>
          <geom type="box" size="0.08 0.04 0.02"/>
          <body name="b3" pos="0.1 0 0"><joint name="{names[2]}" axis="0 0 1" limited="false"/>
            <geom type="sphere" size="0.02"/></body></body></body></body>
    </worldbody></mujoco>"""
    return RobotModel(mujoco.MjModel.from_xml_string(xml), name=f"chain{seed}"), names


def _quality(robot: RobotModel, qpos: np.ndarray, margin: float) -> dict:
    T = qpos.shape[0]
    return compute_quality(robot, qpos, FPS, frames=[], names=[], is_contact=np.zeros(0, bool),
                           contacts=np.zeros((T, 0), bool), points=np.zeros((T, 0, 3)),
                           source=np.zeros((T, 0, 3)), limit_margin=margin)  # fmt: skip


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_a_hinge_on_the_narrowed_bound_is_pinned_while_feasible(seed: int) -> None:
    robot, names = _chain(seed)
    mj = robot.mj
    T = 100
    q = np.tile(robot.qpos0, (T, 1))
    ranges = {}
    for n in names[:2]:  # both limited hinges mid-range
        j = mj.joint(n)
        lo, hi = mj.jnt_range[j.id]
        ranges[n] = (j.qposadr[0], lo, hi)
        q[:, j.qposadr[0]] = 0.5 * (lo + hi)
    a, lo, hi = ranges[names[0]]
    span = hi - lo
    q[10:30, a] = lo + MARGIN * span  # on the solver's lower bound: pinned
    q[30:35, a] = lo + (MARGIN + 0.9 * PIN_BAND) * span  # inside the band above it: pinned
    q[35:45, a] = lo + (MARGIN + 2.0 * PIN_BAND) * span  # clear of the band: not
    b, lo2, hi2 = ranges[names[1]]
    q[40:52, b] = hi2 - MARGIN * (hi2 - lo2)  # the other hinge on its upper bound
    q[:, mj.joint(names[2]).qposadr[0]] = 1e3  # an unlimited hinge is never pinned
    m = _quality(robot, q, MARGIN)
    # Feasibility (within 98 % of the model's range) holds throughout: the margin is outside it.
    assert MARGIN > LIMIT_BAND and m["feasibility_share"] == 1.0
    assert m["pinned_share_each"] == {names[0]: pytest.approx(25 / T),
                                      names[1]: pytest.approx(12 / T)}  # fmt: skip
    assert m["pinned_frames"] == 25 + 12  # frames 10..34 and 40..51
    assert m["pinned_share"] == pytest.approx(37 / T)
    # Against the model's own range (no margin) none of these frames is pinned.
    m0 = _quality(robot, q, 0.0)
    assert m0["pinned_frames"] == 0 and m0["feasibility_share"] == 1.0
    # A hinge on the model's stop is pinned with or without the margin, and infeasible.
    q[60:63, a] = lo
    assert _quality(robot, q, 0.0)["pinned_frames"] == 3
    assert _quality(robot, q, MARGIN)["pinned_frames"] == 37 + 3


def test_the_retarget_reports_the_joints_its_margin_holds(tmp_path) -> None:
    """The hop clip on the bundled humanoid (no collision, no sole passes: the fast path): the
    metrics' pinned figures are those of its qpos against the ranges the QP kept (the model's
    less pipeline.LIMIT_MARGIN_SHARE at each end, plus PIN_BAND), and some joints are pinned
    (a planted ankle's pitch in the crouch) while feasibility still reads 100 %."""
    from treeik.retarget import pipeline
    from treeik.retarget.motion import load_motion
    from treeik.retarget.samples import sample_clip

    motion = load_motion(sample_clip("cmu_131_03_hop.bvh"))
    r = pipeline.retarget(motion, "humanoid", collision=None, sole_passes=0)
    mj, share = r.model.mj, pipeline.LIMIT_MARGIN_SHARE + PIN_BAND
    limited = [j for j in range(mj.njnt) if mj.jnt_type[j] == mujoco.mjtJoint.mjJNT_HINGE
               and mj.jnt_limited[j]]  # fmt: skip
    lo, hi = mj.jnt_range[limited, 0], mj.jnt_range[limited, 1]
    q = r.qpos[:, mj.jnt_qposadr[limited]]
    on = (q <= lo + share * (hi - lo)) | (q >= hi - share * (hi - lo))
    m = r.metrics
    assert m["pinned_frames"] == int(on.any(axis=1).sum()) > 0
    assert m["pinned_share"] == pytest.approx(on.any(axis=1).mean())
    each = m["pinned_share_each"]
    assert [each[mj.joint(j).name] for j in limited] == pytest.approx(list(on.mean(axis=0)))
    assert m["feasibility_share"] == 1.0
