"""Issue 23 item 3: the geometry figures on a real CMU clip with jumps, on every humanoid the
tests use, with no map file (the automatic map) and with the bundled maps where they exist.

The clip is the shipped ``cmu_131_03_hop.bvh`` (9.2 s at 120 Hz: start, hops, stop), whole.
The targets are :data:`TARGETS`; where a robot falls short today, :data:`SHORT` holds the level
it reaches (measured on 2026-12-23, a small slack below), so a regression still fails and a fix
shows as a number to raise: those are named in the report, not hidden.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import mujoco
import numpy as np
import pytest

from test_automap import generate
from treeik.bench.humanoids import QUALITY_TARGETS
from treeik.errors import MapError
from treeik.model import RobotModel, load_model
from treeik.retarget.automap import automatic_map, map_text
from treeik.retarget.contacts import planted_heights
from treeik.retarget.feet import (
    LOWER_SHARE,
    SLIDE_GIVE_BACK,
    SLIDE_MAX_M,
    SWING_CLEARANCE_M,
    sole_lift,
    sole_slide,
)
from treeik.retarget.mapping import parse_map, robot_with_points
from treeik.retarget.motion import load_motion
from treeik.retarget.pipeline import load_robot, retarget
from treeik.retarget.samples import sample_clip

HOP = sample_clip("cmu_131_03_hop.bvh")

#: figure → (">=" or "<=", target): issue 23 item 3, as the bench judges it
#: (:data:`treeik.bench.humanoids.QUALITY_TARGETS`); self-penetration is item 4's, and the
#: joint limits are asserted on their own.
TARGETS: dict[str, tuple[str, float]] = {
    metric: (">=" if at_least else "<=", float(target))
    for key, (metric, _, target, at_least) in QUALITY_TARGETS.items()
    if key not in ("self_penetration", "limits")
}

#: (robot, figure) → today's level where it misses its target (measured, then a slack of about
#: a percentage point or half a degree; chatter: one frame more than measured).
SHORT: dict[tuple[str, str], float] = {
    # Skating: at the target on all of them since the hold's speeds are at the actor's scale
    # and a sole is held below 0.6 m/s after lift-off (feet.HOLD_SPEED_MAX; 95.4-96.7 %, the
    # generated humanoids 95.8-98.7 %); 92-95 % before (skims faster than 0.25 m/s at lift-off,
    # a sole slid farther than feet.SLIDE_MAX_M, with the collision limit on arms pressed on
    # the pelvis in the hops' landings), 69-89 % before feet.sole_slide.
    # Chatter: at the target on all of them since the chatter repair
    # (retarget/chatter_repair.py): the bundled humanoid (3 before, its left hip yaw at 762;
    # bundled and automatic map) and generated-2 (3, a knee) have none; generated-1 none since
    # the repair slows the whole robot at a turn (3 before: a knee at frames 541-543, the
    # source's push-off, straightening then bending as the toe leaves the floor, where a clip,
    # retime or smoothing of the knee alone slid the toe; 6 before the repair retimed a turn
    # from the window as given, 19 before the repair).
    # Limb directions: at the target on all of them since the arms' direction cost is 0.3
    # (RetargetSettings.limb_direction_costs; generated-1 8.19 -> 6.61 degrees, its right
    # forearm 11.0 -> 5.1: from frame 218 its shoulder hinge sat on its stop and the elbow
    # bent onto its own, 105 degrees off the source's at frame 248; 9.1 without the costs,
    # 11.0 before them). The CMU humanoid's (13.3 degrees, its left arm on its elbow's stop
    # from the first frame's ticks from its T-pose home) meets the target since
    # self_collision.clear_start (7.6; 6.7 with the limb-direction costs, 5.5 with 0.3 on
    # the arms).
}


def _cmu_humanoid_path() -> Path:
    dm_control = pytest.importorskip("dm_control", reason="dm-control is not installed")
    return Path(dm_control.__file__).parent / "locomotion/walkers/assets/humanoid_CMU_V2020.xml"


def _robot(name: str, tmp: Path) -> tuple[RobotModel, Any]:
    """The robot and the map to use (None: the bundled one)."""
    if name in ("humanoid", "gymnasium_humanoid"):
        return load_robot(name), None
    if name.endswith("-auto"):
        model = load_robot(name[: -len("-auto")])
        return model, automatic_map(model, "cmu")
    if name == "cmu_humanoid":
        model = load_model(_cmu_humanoid_path())
        return model, automatic_map(model, "cmu")
    seed = int(name.split("-")[1])
    path = tmp / f"gen{seed}.xml"
    path.write_text(generate(seed, free=True).xml)
    model = load_model(path)
    return model, automatic_map(model, "cmu")


ROBOTS = [
    "humanoid",
    "humanoid-auto",
    "gymnasium_humanoid",
    "gymnasium_humanoid-auto",
    "cmu_humanoid",
    "generated-1",
    "generated-2",
    "generated-3",
]

_CACHE: dict[str, dict[str, Any]] = {}


@pytest.fixture(scope="module")
def hop():
    return load_motion(HOP)


def _metrics(name: str, hop, tmp_path_factory) -> dict[str, Any]:
    if name not in _CACHE:
        model, m = _robot(name, tmp_path_factory.mktemp("robots"))
        _CACHE[name] = retarget(hop, model, m).metrics
    return _CACHE[name]


@pytest.mark.parametrize("name", ROBOTS)
def test_the_hop_clip_meets_the_geometry_targets(name: str, hop, tmp_path_factory) -> None:
    """Every figure at its target, or at the level today's :data:`SHORT` records."""
    x = _metrics(name, hop, tmp_path_factory)
    assert x["frames"] == 1102 and x["limit_violations"] == 0  # joint limits never left
    if not name.startswith("gymnasium"):
        assert x["foot_down_frames"] > 600  # the feet are found and judged
    failures = []
    for figure, (op, target) in TARGETS.items():
        bound = SHORT.get((name, figure), target)
        value = x[figure]
        ok = value >= bound if op == ">=" else value <= bound
        if not ok or not math.isfinite(value):
            failures.append(f"{figure} = {value:.4g} (bound {op} {bound:.4g}, target {target})")
    assert not failures, failures
    # The keypoints are still followed: the robot is doing the clip, not standing still
    # (17-39 mm measured; 57 mm on generated-1, whose right foot the sole passes lift up to
    # 14 cm out of the floor on a hop its leg cannot fold for).
    assert x["keypoint_rms_m"] < 0.065


def test_shortfalls_are_real_shortfalls(hop, tmp_path_factory) -> None:
    """A recorded shortfall is below its target (else it belongs in TARGETS, not SHORT)."""
    for (name, figure), bound in SHORT.items():
        op, target = TARGETS[figure]
        assert (bound < target) if op == ">=" else (bound > target), (name, figure)
        assert name in ROBOTS


# ---------------------------------------------------------------------- the fixes, one by one
def _foot_model(tmp_path: Path, visual_below: float) -> RobotModel:
    """A free body with a collision box sole 1 cm thick at z = 0 and a visual box whose bottom
    is ``visual_below`` lower; a toe body below it carries a collision sphere."""
    xml = f"""<mujoco><worldbody><body name="foot" pos="0 0 0.1"><freejoint/>
      <geom name="sole" type="box" size="0.1 0.05 0.005" pos="0 0 -0.095"/>
      <geom name="skin" type="box" size="0.1 0.05 0.005" pos="0 0 {-0.095 - visual_below}"
            contype="0" conaffinity="0"/>
      <site name="ankle" pos="0 0 -0.03"/>
      <body name="toe" pos="0.12 0 -0.09"><joint type="hinge" axis="0 1 0"/>
        <geom name="toe_ball" type="sphere" size="0.012" pos="0 0 0"/>
      </body></body></worldbody></mujoco>"""
    path = tmp_path / "foot.xml"
    path.write_text(xml)
    return load_model(path)


def test_planted_heights_read_the_feet_collision_geoms_and_their_descendants(
    tmp_path: Path,
) -> None:
    """The sole is the exact lowest point of the foot's collision geoms over its subtree: a
    visual skin 17 mm lower does not count (an H1's feet floated in every stance frame), a toe
    body's sphere 2 mm below the sole does."""
    model = _foot_model(tmp_path, visual_below=0.017)
    d = mujoco.MjData(model.mj)
    mujoco.mj_kinematics(model.mj, d)
    ankle_z = d.site_xpos[model.frame("ankle").id][2]
    h = planted_heights(model, ["ankle"], np.array([ankle_z]), model.qpos0)
    # toe ball's bottom: 0.1 - 0.09 - 0.012 = -0.002; the ankle at 0.07
    assert h[0] == pytest.approx(0.072, abs=1e-9)


def test_sole_lift_lifts_a_sole_in_the_floor_and_a_skimming_swing_foot(tmp_path: Path) -> None:
    """sole_lift reads the solved clip's geometry: a foot 15 mm in the floor is lifted by the
    depth, a foot 5 mm above the floor sliding at 1 m/s outside a contact is lifted to the
    swing clearance, and one in contact 8 mm above the floor is lowered by LOWER_SHARE of it."""
    model = _foot_model(tmp_path, visual_below=0.0)
    T, fps = 60, 120.0
    q = np.tile(model.qpos0, (T, 1))
    frames, is_contact = ["ankle"], np.array([True])
    contacts = np.zeros((T, 1), dtype=bool)
    q[:, 2] = 0.1 - 0.015 + 0.002  # the toe ball's bottom 15 mm below the floor
    lift = sole_lift(model, q, fps, frames, is_contact, contacts)
    assert lift[:, 0] == pytest.approx(0.015, abs=1e-9)
    q[:, 2] = 0.1 + 0.005 + 0.002  # 5 mm above, sliding along x at 1 m/s
    q[:, 0] = np.arange(T) / fps
    lift = sole_lift(model, q, fps, frames, is_contact, contacts)
    assert lift[:, 0] == pytest.approx(SWING_CLEARANCE_M - 0.005, abs=1e-9)
    q[:, 0] = 0.0
    q[:, 2] = 0.1 + 0.008 + 0.002  # standing, 8 mm above the floor, the source's foot down
    contacts[:] = True
    lift = sole_lift(model, q, fps, frames, is_contact, contacts)
    assert lift[T // 2, 0] == pytest.approx(-LOWER_SHARE * 0.008, abs=1e-9)


def test_a_y_up_humanoid_without_a_free_joint_stands_up_and_moves() -> None:
    """dm_control's CMU humanoid (drawn y-up, no free joint: its walker code adds one): the
    automatic map says ``up = [0, 1, 0]``, retargeting gives it a floating base and stands it on
    z (before: keypoint RMS 1.1 m, every frame 24 cm in the floor)."""
    model = load_model(_cmu_humanoid_path())
    text = map_text(model, "cmu")
    assert "up = [0.0000, 1.0000, 0.0000]" in text
    m = automatic_map(model, "cmu")
    assert m.up == (0.0, 1.0, 0.0)
    floating = robot_with_points(model, m, floating=True)
    assert floating.nq == model.nq + 7 and floating.joints[0].type == "free"
    clip = load_motion(HOP).slice(0.0, 1.0)
    r = retarget(clip, model, m)
    assert r.qpos.shape[1] == model.nq + 7
    assert r.metrics["keypoint_rms_m"] < 0.05
    assert r.metrics["lowest_geom_min_m"] > -0.01


def test_up_must_be_a_unit_vector() -> None:
    row = {"keypoints": [{"frame": "pelvis", "source": "Hips"}]}
    assert parse_map({**row, "up": [0, 0, 1]}).up == (0.0, 0.0, 1.0)
    for bad in ([0, 1], [0, 2, 0], [0, 0, 0], "y", [0, float("nan"), 1]):
        with pytest.raises(MapError, match="up"):
            parse_map({**row, "up": bad}, "m.toml")


def test_joints_stay_off_their_stops() -> None:
    """The QP keeps 2 % of every range clear of its stops: no hinge of the bundled humanoid in
    the outer 1 % band on the hop clip (before: left ankle pitch at its stop in 20 % of the
    frames, in a deep squat with the foot planted flat)."""
    x = retarget(load_motion(HOP), "humanoid").metrics
    assert x["feasibility_share"] == 1.0
    assert max(x["limit_near_share_each"].values()) == 0.0


def test_blends_of_two_close_contacts_do_not_jump() -> None:
    """Two contacts 4 frames apart, the source point drifting at 0.2 m/s while down and
    moving at 1 m/s between: across the gap the target goes from the first hold to the second
    in even steps (17.7 mm at most here; before: the stronger blend's offset was switched in
    one frame, a 38 mm step here, 56 mm on a generated humanoid's ankle whose knee then
    reversed at 12.8 rad/s)."""
    from treeik.retarget.contacts import plant

    fps, T = 120.0, 60
    v = np.full(T, 0.2)
    v[25:29] = 1.0
    pos = np.zeros((T, 1, 3))
    pos[:, 0, 0] = np.concatenate([[0.0], np.cumsum(v[:-1])]) / fps
    flags = np.zeros((T, 1), dtype=bool)
    flags[5:25, 0] = True
    flags[29:50, 0] = True
    out = plant(pos, flags, np.zeros(1), fps, blend_s=0.1)
    step = np.linalg.norm(np.diff(out[:, 0], axis=0), axis=-1)
    assert step[5:24].max() < 1e-12 and step[29:49].max() < 1e-12  # held
    gap = step[24:29]  # hold 1 -> hold 2: 61 mm in 5 steps
    assert gap.sum() == pytest.approx(out[29, 0, 0] - out[24, 0, 0], abs=1e-12)
    assert gap.max() < 0.02 and gap.max() < 1.5 * gap.mean(), gap.round(4)


def test_sole_slide_holds_the_soles_point_not_the_keypoint(tmp_path: Path) -> None:
    """A foot down whose sole slides 0.2 m/s along x on the floor: its targets move back by the
    distance slid since touchdown (capped at SLIDE_MAX_M), then fade out after the contact; a
    foot in the air (above the skating band) is not moved."""
    model = _foot_model(tmp_path, visual_below=0.0)
    T, fps = 60, 120.0
    q = np.tile(model.qpos0, (T, 1))
    q[:, 2] = 0.1 + 0.002  # the toe ball's bottom on the floor
    q[:, 0] = 0.2 * np.arange(T) / fps
    contacts = np.zeros((T, 1), dtype=bool)
    contacts[10:40] = True
    out = sole_slide(model, q, fps, ["ankle"], np.array([True]), contacts)
    # Held from 2 frames before the contact to 2 after (feet.BAND_HOLD_S: the sole in the band)
    assert np.abs(out[:8]).max() == 0.0  # before the contact
    give = SLIDE_GIVE_BACK / fps  # from frame 8 on, one frame's step each, less what is given
    held = np.minimum((0.2 / fps - give) * np.arange(1, 35), SLIDE_MAX_M - give)
    assert out[8:42, 0, 0] == pytest.approx(-held, abs=1e-9)
    assert np.abs(out[8:42, 0, 1]).max() < 1e-12
    tail = out[42:, 0, 0]
    assert tail[0] > out[41, 0, 0] and tail[-1] == 0.0  # fading back to 0
    assert np.all(np.diff(out[41:, 0, 0]) >= -1e-12)
    q[:, 2] = 0.1 + 0.002 + 0.05  # 5 cm up: no sole on the floor to hold
    assert np.abs(sole_slide(model, q, fps, ["ankle"], np.array([True]), contacts)).max() == 0.0
