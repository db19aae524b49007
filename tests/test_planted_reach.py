"""Planted feet within their legs' reach and idle wrists off their stops (issue 23 item 3:
joints off their limits; the forced share). On a generated humanoid with random link names,
ankle rolls of ±15° (an H1-2's), whose planted toe targets (the actor's feet turned out of
their knees' planes) sat out of the rolls' reach, and wrists whose point is where their axes
meet (no target moves them)."""

from __future__ import annotations

import math
from pathlib import Path

import mujoco
import numpy as np
import pytest

import treeik.retarget.pipeline as pipeline
import treeik.retarget.planted_turn as turn
import treeik.retarget.prepare as prepare_module
import treeik.retarget.targets as targets
from _humanoids import Names, humanoid_xml, rolled_box_ankle
from treeik.retarget.align import AnkleChain
from treeik.retarget.motion import load_motion
from treeik.retarget.pinned import PIN_BAND
from treeik.retarget.prepare import prepare
from treeik.retarget.samples import sample_clip
from treeik.retarget.settings import RetargetSettings

ROLL = math.radians(15.0)  # [rad]: the ankle roll's range each way


def _humanoid(seed: int) -> tuple[str, dict[str, list[str]]]:
    """A 1.3 m humanoid MJCF with random link names (tests/_humanoids.py), hips 0.3 m apart,
    box feet on an ankle pitch then a ±15° roll, and wrists (a roll and a pitch meeting at the
    forearm's end, a hand beyond); and the names of its ankle rolls, wrist hinges and shoulder
    yaws."""
    names = Names(np.random.default_rng(seed), "P")
    kinds: dict[str, list[str]] = {"roll": [], "wrist": [], "shoulder_yaw": []}
    h = names.hinge
    ankle = rolled_box_ankle(names, ROLL, kinds["roll"])

    def forearm() -> str:
        return f"""
            <geom type="capsule" fromto="0 0 -0.03 0 0 -0.22" size="0.03"/>
            <body name="{names()}" pos="0 0 -0.25">
              {h("1 0 0", -0.5, 0.5, kinds["wrist"])}
              <geom type="sphere" size="0.02" contype="0" conaffinity="0"/>
              <body name="{names()}" pos="0 0 0">
                {h("0 1 0", -0.5, 0.5, kinds["wrist"])}
                <geom type="box" pos="0 0 -0.05" size="0.02 0.035 0.05"/>
              </body>
            </body>"""

    xml = humanoid_xml(
        f"planted_{seed}", names, hip_y=0.15, pelvis_half_width=0.19,
        ankle=ankle, forearm=forearm, shoulder_yaws=kinds["shoulder_yaw"],
    )  # fmt: skip
    return xml, kinds


def _on_stop(mj: mujoco.MjModel, qpos: np.ndarray, joint: str) -> np.ndarray:
    """``(T,)``: the joint within :data:`PIN_BAND` of its range of the retarget's narrowed
    bound (pinned)."""
    j = mj.joint(joint).id
    lo, hi = mj.jnt_range[j]
    x, pin = qpos[:, mj.jnt_qposadr[j]], (pipeline.LIMIT_MARGIN_SHARE + PIN_BAND) * (hi - lo)
    return (x <= lo + pin) | (x >= hi - pin)


def test_a_planted_toe_is_turned_once_per_contact_into_its_rolls_reach() -> None:
    """A leg bent 30° whose planted toe target is 20° off the knee's plane about the shin
    (the rolls reach ~4°) for frames 20-59, the pelvis turning the knee's plane by ±3° over the
    contact: the toe target is turned about the vertical through the ankle by one angle for
    the whole contact (it stays still while down), which brings its median azimuth onto the
    plane (within 0.5°); the ankle's target and the frames out of the contact's blend are left
    as they were."""
    T, blend = 80, 12
    c = AnkleChain(
        ankle=2, knee=1, foot=(2, 3), axes=np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0]]),
        low=np.array([-0.8, -ROLL]), high=np.array([0.6, ROLL]), shin=np.array([0.0, 0.0, 1.0]),
        rest_rotation=np.eye(3), toe=np.array([0.15, 0.0, -0.05]), hip=0,
    )  # fmt: skip
    sway = np.radians(3.0) * np.sin(np.linspace(0.0, 2.0 * np.pi, T))
    bend = math.radians(30.0)
    positions = np.zeros((T, 4, 3))
    positions[:, 2] = [0.0, 0.0, 0.05]  # the ankle, held
    knee = np.array([0.34 * math.sin(0.5 * bend), 0.0, 0.05 + 0.34 * math.cos(0.5 * bend)])
    hip = knee + np.array([-0.34 * math.sin(0.5 * bend), 0.0, 0.34 * math.cos(0.5 * bend)])
    for t, s in enumerate(sway):  # the knee's plane turned about the vertical by the sway
        Rz = targets.axis_angle_to_matrix(np.array([0.0, 0.0, 1.0]), np.array([s]))[0]
        positions[t, 1] = positions[t, 2] + Rz @ (knee - positions[t, 2])
        positions[t, 0] = positions[t, 2] + Rz @ (hip - positions[t, 2])
    off = math.radians(20.0)
    positions[:, 3] = [0.15 * math.cos(off), 0.15 * math.sin(off), 0.0]  # the toe, held
    flags = np.zeros((T, 4), dtype=bool)
    flags[20:60, 2:] = True
    before = positions.copy()
    turn.planted_in_reach((c,), positions, flags, blend)
    assert np.array_equal(positions[:, :3], before[:, :3])
    assert np.array_equal(positions[: 20 - blend, 3], before[: 20 - blend, 3])
    assert np.array_equal(positions[60 + blend :, 3], before[60 + blend :, 3])
    held = positions[20:60, 3]
    assert np.abs(held - held[0]).max() < 1e-12  # one turn for the contact
    assert abs(held[0, 2]) < 1e-12  # about the vertical: the foot stays flat
    psi, _, _, _ = turn.knee_azimuth(c, positions[20:60], 3)
    assert abs(np.median(psi)) < math.radians(0.5), math.degrees(np.median(psi))
    assert np.all(np.isfinite(positions))


def _leg(T: int, bend: float, toe_off: np.ndarray) -> tuple[AnkleChain, np.ndarray]:
    """The chain of the test above and ``(T, 4, 3)`` its hip, knee, ankle and toe targets: the
    ankle at (0, 0, 0.05), the knee bent by ``bend`` [rad] in the x-z plane, the toe 0.15 m
    ahead on the floor at azimuths ``toe_off`` ``(T,)`` [rad] off that plane."""
    c = AnkleChain(
        ankle=2, knee=1, foot=(2, 3), axes=np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0]]),
        low=np.array([-0.8, -ROLL]), high=np.array([0.6, ROLL]), shin=np.array([0.0, 0.0, 1.0]),
        rest_rotation=np.eye(3), toe=np.array([0.15, 0.0, -0.05]), hip=0,
    )  # fmt: skip
    positions = np.zeros((T, 4, 3))
    positions[:, 2] = [0.0, 0.0, 0.05]
    positions[:, 1] = [0.34 * math.sin(0.5 * bend), 0.0, 0.05 + 0.34 * math.cos(0.5 * bend)]
    positions[:, 0] = positions[:, 1] + [
        -0.34 * math.sin(0.5 * bend),
        0.0,
        0.34 * math.cos(0.5 * bend),
    ]
    positions[:, 3, 0], positions[:, 3, 1] = 0.15 * np.cos(toe_off), 0.15 * np.sin(toe_off)
    return c, positions


def test_a_toe_landing_again_turned_in_its_contact_is_turned_for_that_stretch() -> None:
    """The heel down on frames 20-89, the toe on 20-49 at 3° off the knee's plane (within
    the rolls' ~4°) and again on 60-89 at 40° off (it lifted and landed where the actor's foot
    had turned on its heel; T1's left foot, 34°): the first stretch is left as it was, the
    second comes onto the plane (within 0.5°), the turn eased in while the toe is up (before:
    one turn for the contact, from its median, 3°: none, the landed toe left 38° off)."""
    T = 110
    off = np.where(np.arange(T) < 55, math.radians(3.0), math.radians(40.0))
    c, positions = _leg(T, math.radians(30.0), off)
    flags = np.zeros((T, 4), dtype=bool)
    flags[20:90, 2] = True
    flags[20:50, 3] = flags[60:90, 3] = True
    before = positions.copy()
    turn.planted_in_reach((c,), positions, flags, 12)
    assert np.array_equal(positions[:50], before[:50])  # eased to the next while up
    landed = positions[60:90, 3]
    assert np.abs(landed - landed[0]).max() < 1e-12
    psi = turn.knee_azimuth(c, positions[60:90], 3)[0]
    assert np.abs(psi).max() < math.radians(0.5), np.degrees(psi).max()
    assert np.all(np.isfinite(positions))


def test_a_stretch_of_a_few_frames_takes_its_neighbours_turn() -> None:
    """As above, but the toe lands again for frames 80-85 only (fewer than the blend's 12 all
    down): no heading of its own, the first stretch's turn (none) held through the contact, the
    landed toe left 38° off (turned on its own, a T1's 6 frames chattered its hip yaw)."""
    T = 110
    off = np.where(np.arange(T) < 55, math.radians(3.0), math.radians(40.0))
    c, positions = _leg(T, math.radians(30.0), off)
    flags = np.zeros((T, 4), dtype=bool)
    flags[20:86, 2] = True
    flags[20:50, 3] = flags[80:86, 3] = True
    before = positions.copy()
    turn.planted_in_reach((c,), positions, flags, 12)
    assert np.array_equal(positions, before)


def test_a_toe_down_while_its_heel_lifts_stays_still() -> None:
    """The toe down on frames 20-69 at 20° off the knee's plane, the heel on 20-44 only, then
    lifting 10 cm and 6 cm back as the foot rolls onto its toe: the turned toe target does not
    move while down (before: turned about the lifting ankle's vertical, it moved 2.1 cm, a
    turned toe skating), and it is turned onto the plane (within 0.5° on the stretch's
    frames all down)."""
    T = 90
    c, positions = _leg(T, math.radians(30.0), np.full(T, math.radians(20.0)))
    lift = np.clip((np.arange(T) - 44) / 25.0, 0.0, 1.0)[:, None] * [-0.06, 0.0, 0.1]
    positions[:, :3] += lift[:, None, :]  # the ankle, knee and hip lift with the heel
    flags = np.zeros((T, 4), dtype=bool)
    flags[20:45, 2] = True
    flags[20:70, 3] = True
    turn.planted_in_reach((c,), positions, flags, 12)
    toe = positions[20:70, 3]
    moved = np.linalg.norm(toe - toe[0], axis=1).max()
    assert moved < 1e-12, moved
    psi = turn.knee_azimuth(c, positions[20:45], 3)[0]
    assert abs(np.median(psi)) < math.radians(0.5), math.degrees(np.median(psi))


def test_a_toe_held_while_its_heel_pivots_round_keeps_the_foot_length() -> None:
    """The toe down on frames 20-89 at 20° off the knee's plane, the heel on 20-44, then the
    leg turned 60° about the toe's vertical over frames 45-59 (the heel 15 cm round: a pivot
    on the toe, a G1's left foot on the hop clip) and down again on 60-89: the toe target
    stays still while down and its distance from the ankle's changes by at most
    ``PLANTED_STRETCH_M`` on any of those frames (before: the whole 20° about where the heel
    first stood, 44 mm), turned toward the plane by less (measured 2.3°)."""
    T = 110
    c, positions = _leg(T, math.radians(30.0), np.full(T, math.radians(20.0)))
    toe = positions[0, 3].copy()
    phi = np.radians(60.0) * np.clip((np.arange(T) - 44) / 15.0, 0.0, 1.0)
    R = targets.axis_angle_to_matrix(np.array([0.0, 0.0, 1.0]), phi)
    positions[:, :3] = toe + np.einsum("tij,tkj->tki", R, positions[:, :3] - toe)
    flags = np.zeros((T, 4), dtype=bool)
    flags[20:45, 2] = flags[60:90, 2] = True
    flags[20:90, 3] = True
    before = positions.copy()
    turn.planted_in_reach((c,), positions, flags, 12)
    held = positions[20:90, 3]
    assert np.abs(held - held[0]).max() < 1e-12
    length = np.linalg.norm(before[20:90, 3] - before[20:90, 2], axis=1)
    stretch = np.abs(np.linalg.norm(held - positions[20:90, 2], axis=1) - length).max()
    assert stretch <= turn.PLANTED_STRETCH_M + 1e-6, stretch
    turned = math.atan2(held[0, 1], held[0, 0]) - math.atan2(toe[1], toe[0])
    assert 0.1 < -math.degrees(turned) < 19.0, math.degrees(turned)
    assert np.array_equal(positions[:, :3], before[:, :3])
    assert np.all(np.isfinite(positions))


def test_a_straight_knee_turns_its_planted_toe_only_in_part() -> None:
    """A knee bent 6° (its plane fixed by sin 6° / sin 15° = 40 %: a straight leg turns its
    foot with the hip's yaw) and its planted toe 20° off that plane for frames 20-59: the toe
    is turned by 40 % of the 20° (8°, within 0.5°; before: the whole 20°, T1's left foot 44.8°
    where the source's foot is 16.5° off its own knee's plane)."""
    T = 80
    c, positions = _leg(T, math.radians(6.0), np.full(T, math.radians(20.0)))
    flags = np.zeros((T, 4), dtype=bool)
    flags[20:60, 2:] = True
    turn.planted_in_reach((c,), positions, flags, 12)
    psi = turn.knee_azimuth(c, positions[20:60], 3)[0]
    share = math.sin(math.radians(6.0)) / math.sin(turn.KNEE_PLANE_BEND)
    assert abs(math.degrees(np.median(psi)) - 20.0 * (1.0 - share)) < 0.5, np.degrees(psi[0])


def test_planted_feet_leave_their_ankle_rolls_stops(tmp_path: Path) -> None:
    """The hop clip (1,102 frames at 120 Hz) onto the generated humanoid, collision off: the
    frames a foot is planted (all its points down) with its ankle roll on the retarget's
    bound are at most 25 of the two feet's 622 (measured 10; before: 54, the actor's toes
    10-15° off the knees' planes, the rolls reach ~4°), and non-skating stays over the issue's
    95 % (measured 97.3 % since branch plantcap, 97.1 % before; before the turn: 97.6 %)."""
    xml, kinds = _humanoid(5)
    path = tmp_path / "planted.xml"
    path.write_text(xml, encoding="utf-8")
    motion = load_motion(sample_clip("cmu_131_03_hop.bvh"))
    res = pipeline.retarget(motion, str(path), collision=None)
    src = list(res.source_names)
    mj = res.model.mj
    pinned, planted = 0, 0
    for side, roll in zip(("Left", "Right"), kinds["roll"], strict=True):
        down = res.contacts[:, [src.index(f"{side}Foot"), src.index(f"{side}ToeBase")]]
        down = down.all(axis=1)
        planted += int(down.sum())
        pinned += int((_on_stop(mj, res.qpos, roll) & down).sum())
    assert planted > 500, planted
    assert pinned <= 25, (pinned, planted)
    assert res.metrics["nonskating_share"] >= 0.96, res.metrics["nonskating_share"]


def test_an_idle_wrist_pushed_onto_its_stop_returns_within_a_few_frames(tmp_path: Path) -> None:
    """The generated humanoid's wrists (their point where their axes meet: no target moves
    them) started on their stops, as the collision limit leaves them, then 240 frames of the
    hop clip tracked: each wrist is back within 5 % of its range of its rest pose within 10
    frames (measured 4; before: none within the 240, still 38 % of its range off at the end:
    the posture cost of 1e-2 against the damping 0.1 took ~0.1 % of the way a tick), and the
    shoulders' yaws, which no target
    moves over a straight arm at rest but do once the elbow bends, keep the posture cost."""
    xml, kinds = _humanoid(5)
    path = tmp_path / "wrists.xml"
    path.write_text(xml, encoding="utf-8")
    motion = load_motion(sample_clip("cmu_131_03_hop.bvh")).slice(0.0, 2.0)
    s = RetargetSettings(collision=None)
    robot_in = pipeline.load_robot(str(path))
    m = pipeline.resolve_map(None, robot_in, motion.joint_names, motion.source)
    robot = pipeline._with_points(robot_in, m, floating=True)
    clip = prepare(motion, m, robot, s)
    solver = pipeline.new_solver(robot, m, motion.fps, clip.q_rest, s)
    costs = solver.posture_joint_costs
    assert not set(kinds["shoulder_yaw"]) & set(costs), costs
    mj = robot.mj
    q0 = clip.q_rest.copy()
    adrs = [mj.jnt_qposadr[mj.joint(n).id] for n in kinds["wrist"]]
    lo, hi = mj.jnt_range[[mj.joint(n).id for n in kinds["wrist"]]].T
    margin = pipeline.LIMIT_MARGIN_SHARE * (hi - lo)
    q0[adrs] = lo + margin  # on the narrowed bound
    qpos = solver.follow(clip.targets.track[1:241], q0, 1.0 / motion.fps)
    near = np.abs(qpos[:, adrs] - clip.q_rest[adrs]) <= 0.05 * (hi - lo)
    back = [int(np.argmax(near[:, i])) if near[:, i].any() else None for i in range(len(adrs))]
    assert all(b is not None and b <= 10 for b in back), back


def _turned(c: AnkleChain, positions: np.ndarray, flags: np.ndarray, blend: int) -> np.ndarray:
    """``positions`` after :func:`planted_in_reach` (a copy)."""
    p = positions.copy()
    turn.planted_in_reach((c,), p, flags, blend)
    return p


def _contacts_clip() -> tuple[AnkleChain, np.ndarray, np.ndarray, int]:
    """The leg of :func:`_leg` over 900 frames of 24 contacts (lasting 8-40 frames, the toe
    8-40° off the knee's plane, lifting inside some; gaps of 1-30 frames), the knee's plane
    swaying ±3°: the chain, positions, flags ``(T, 4)`` and n."""
    T = 900
    rng = np.random.default_rng(3)
    flags = np.zeros((T, 4), dtype=bool)
    toe_off = np.zeros(T)
    t, n = 2, 0
    while t < T - 10:
        b = min(T, t + int(rng.integers(8, 40)))
        flags[t:b, 2:] = True
        if rng.random() < 0.4:  # the toe up inside the contact, the heel held
            flags[t + (b - t) // 2 : t + (b - t) // 2 + 3, 3] = False
        toe_off[t:b] = np.radians(rng.uniform(8.0, 40.0)) * rng.choice([-1.0, 1.0])
        t, n = b + int(rng.integers(1, 30)), n + 1
    c, positions = _leg(T, math.radians(30.0), toe_off)
    sway = np.radians(3.0) * np.sin(np.linspace(0.0, 12.0 * np.pi, T))
    Rz = targets.axis_angle_to_matrix(np.array([0.0, 0.0, 1.0]), sway)
    for i in (0, 1):  # the knee's plane turned about the vertical through the ankle
        positions[:, i] = positions[:, 2] + np.einsum(
            "tij,tj->ti", Rz, positions[:, i] - positions[:, 2]
        )
    return c, positions, flags, n


def test_the_planted_turn_in_blocks_of_contacts_is_the_whole_clips(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """The 24 contacts of :func:`_contacts_clip` (gaps of 1-30 frames against a 12-frame
    blend: neighbouring blends overlap) turned in blocks of whole contacts of 1, 37 or 100
    frames: every point bit-equal to the turn in one block. Blocks of 37 or 100 frames cut
    at fixed frames, each turned alone, are 11 and 3.7 cm off; blocks of whole contacts whose
    ramp is read without its 12 frames more each side, ~2 cm (measured, 2026-12-25)."""
    c, positions, flags, n = _contacts_clip()
    blend = 12
    monkeypatch.setattr(turn, "REACH_BLOCK_FRAMES", 10**9)
    whole = _turned(c, positions, flags, blend)
    assert n >= 20 and np.abs(whole - positions).max() > 0.02  # contacts turned, by cm
    for block in (1, 37, 100):
        monkeypatch.setattr(turn, "REACH_BLOCK_FRAMES", block)
        assert np.array_equal(_turned(c, positions, flags, blend), whole), block


def test_the_hop_clips_planted_turn_in_blocks_is_the_whole_clips(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """The hop clip prepared for the bundled humanoid: its planted turn in blocks of whole
    contacts (each contact a block, or 200 frames) is bit-equal to the one-block turn."""
    calls: list[tuple[tuple[AnkleChain, ...], np.ndarray, np.ndarray, int]] = []
    real = turn.planted_in_reach

    def spy(
        ankles: tuple[AnkleChain, ...], positions: np.ndarray, flags: np.ndarray, blend: int
    ) -> None:
        calls.append((ankles, positions.copy(), flags.copy(), blend))
        real(ankles, positions, flags, blend)

    monkeypatch.setattr(prepare_module, "planted_in_reach", spy)
    motion = load_motion(sample_clip("cmu_131_03_hop.bvh"))
    robot_in = pipeline.load_robot("humanoid")
    m = pipeline.resolve_map(None, robot_in, motion.joint_names, motion.source)
    prepare(motion, m, pipeline._with_points(robot_in, m, floating=True), RetargetSettings())
    ((ankles, positions, flags, blend),) = calls
    out = {}
    for block in (10**9, 1, 200):
        monkeypatch.setattr(turn, "REACH_BLOCK_FRAMES", block)
        out[block] = positions.copy()
        real(ankles, out[block], flags, blend)
    assert np.abs(out[10**9] - positions).max() > 0.01  # the clip's feet turned
    assert np.array_equal(out[1], out[10**9]) and np.array_equal(out[200], out[10**9])
