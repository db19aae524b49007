"""Procedural human motion: a skeleton that walks (straight, or turning left), reaches and
squats, to try retargeting without data and to test it with known answers.

The skeleton comes in the two common BVH naming dialects: ``"cmu"`` (the CMU database's BVH
conversion: ``Hips, LHipJoint, LeftUpLeg, LeftLeg, LeftFoot, LeftToeBase, …, LowerBack, Spine,
Spine1, Neck, Neck1, Head, LeftShoulder, LeftArm, LeftForeArm, LeftHand, LeftFingerBase,
LeftHandIndex1, LThumb, …``) and ``"lafan1"`` (``Hips, LeftUpLeg, LeftLeg, LeftFoot, LeftToe, …,
Spine, Spine1, Spine2, Neck, Head, LeftShoulder, LeftArm, LeftForeArm, LeftHand``; End Sites of
zero length, as in LAFAN1). Its rest pose is a T-pose facing +X, Z up, left +Y.

The legs are solved exactly (a two-bone solve per frame), so the ground truth is exact: during
stance a foot does not move or turn at all (zero slide) and its toe tip is on the ground
(z = 0); the clip's :attr:`SynthClip.contacts` say when each foot is planted.

Write a clip from the shell (BVH in the dialect's usual unit and order, or keypoints)::

    python -m treeik.retarget.synth --dialect cmu --motion walk --out walk.bvh
    python -m treeik.retarget.synth --dialect lafan1 --motion squat --fps 30 --order ZXY --out s.bvh
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from treeik.errors import MotionError
from treeik.retarget.bvh import shortest_rotation
from treeik.retarget.motion import (
    Motion,
    check_fps,
    matrices_to_quat,
    quat_to_matrices,
    save_motion,
)
from treeik.rotations import euler_to_matrix
from treeik.trajectories import minimum_jerk

DIALECTS = ("cmu", "lafan1")
MOTIONS = ("walk", "turn", "reach", "squat")
#: Rest poses: a T-pose, or every joint's frame turned so the bone to its first child lies along
#: its local +X (as in LAFAN1's files, whose rest pose then lies along +X, not a T-pose).
RESTS = ("tpose", "bones-x")
#: The dialect's usual BVH length unit and rate (CMU: 0.0564 m units at 120 Hz; LAFAN1: cm, 30 Hz).
DEFAULT_UNIT = {"cmu": "cmu", "lafan1": "cm"}
DEFAULT_FPS = {"cmu": 120.0, "lafan1": 30.0}
#: Most frames a synthetic clip may have (over two hours at 120 Hz).
MAX_FRAMES = 1_000_000

# Body dimensions [m] (an adult of about 1.6 m).
THIGH, SHIN = 0.42, 0.41
ANKLE_HEIGHT = 0.08  # ankle above the sole; the toe tip is on the sole
HIP_Y, HIP_Z = 0.09, -0.07  # hip joints from the pelvis centre
STAND_Z = -HIP_Z + THIGH + SHIN + ANKLE_HEIGHT  # pelvis height, legs straight (0.98 m)
TOE = (0.12, 0.0, -0.06)  # ankle → toe base
TOE_TIP = (0.05, 0.0, -0.02)  # toe base → tip (on the sole)

_Bone = tuple[str, str | None, tuple[float, float, float]]


def _legs(toe: str, hip_joint: bool) -> list[_Bone]:
    bones: list[_Bone] = []
    for side, s, short in (("Left", 1.0, "L"), ("Right", -1.0, "R")):
        up = "Hips"
        if hip_joint:
            bones.append((f"{short}HipJoint", "Hips", (0.0, 0.0, 0.0)))
            up = f"{short}HipJoint"
        bones += [
            (f"{side}UpLeg", up, (0.0, s * HIP_Y, HIP_Z)),
            (f"{side}Leg", f"{side}UpLeg", (0.0, 0.0, -THIGH)),
            (f"{side}Foot", f"{side}Leg", (0.0, 0.0, -SHIN)),
            (f"{side}{toe}", f"{side}Foot", TOE),
            (f"{side}{toe}_end", f"{side}{toe}", TOE_TIP),
        ]
    return bones


def _arms(
    chest: str, shoulder: tuple[float, float], arm: tuple[float, float], fingers: bool
) -> list[_Bone]:
    """Both arms in a T-pose; ``shoulder`` and ``arm`` are (out, up) offsets [m]."""
    bones: list[_Bone] = []
    for side, s, short in (("Left", 1.0, "L"), ("Right", -1.0, "R")):
        bones += [
            (f"{side}Shoulder", chest, (0.0, s * shoulder[0], shoulder[1])),
            (f"{side}Arm", f"{side}Shoulder", (0.0, s * arm[0], arm[1])),
            (f"{side}ForeArm", f"{side}Arm", (0.0, s * 0.28, 0.0)),
            (f"{side}Hand", f"{side}ForeArm", (0.0, s * 0.25, 0.0)),
        ]
        if fingers:
            bones += [
                (f"{side}FingerBase", f"{side}Hand", (0.0, 0.0, 0.0)),
                (f"{side}HandIndex1", f"{side}FingerBase", (0.0, s * 0.04, 0.0)),
                (f"{side}HandIndex1_end", f"{side}HandIndex1", (0.0, s * 0.03, 0.0)),
                (f"{short}Thumb", f"{side}Hand", (0.0, 0.0, 0.0)),
                (f"{short}Thumb_end", f"{short}Thumb", (0.03, s * 0.03, 0.0)),
            ]
        else:
            bones.append((f"{side}Hand_end", f"{side}Hand", (0.0, 0.0, 0.0)))
    return bones


def skeleton(dialect: str) -> list[_Bone]:
    """The bones ``(name, parent, rest offset [m])`` of the dialect's skeleton, parents first."""
    if dialect == "cmu":
        # CMU puts the shoulder joints' offsets on LeftArm (LeftShoulder sits on Spine1).
        spine: list[_Bone] = [
            ("LowerBack", "Hips", (0.0, 0.0, 0.0)),
            ("Spine", "LowerBack", (0.0, 0.0, 0.14)),
            ("Spine1", "Spine", (0.0, 0.0, 0.14)),
            ("Neck", "Spine1", (0.0, 0.0, 0.0)),
            ("Neck1", "Neck", (0.0, 0.0, 0.12)),
            ("Head", "Neck1", (0.0, 0.0, 0.10)),
            ("Head_end", "Head", (0.0, 0.0, 0.15)),
        ]
        bones = [("Hips", None, (0.0, 0.0, 0.0)), *_legs("ToeBase", True), *spine]
        return bones + _arms("Spine1", (0.0, 0.0), (0.17, 0.12), True)
    if dialect == "lafan1":
        spine = [
            ("Spine", "Hips", (0.0, 0.0, 0.07)),
            ("Spine1", "Spine", (0.0, 0.0, 0.12)),
            ("Spine2", "Spine1", (0.0, 0.0, 0.12)),
            ("Neck", "Spine2", (0.0, 0.0, 0.20)),
            ("Head", "Neck", (0.0, 0.0, 0.11)),
            ("Head_end", "Head", (0.0, 0.0, 0.0)),
        ]
        bones = [("Hips", None, (0.0, 0.0, STAND_Z)), *_legs("Toe", False), *spine]
        return bones + _arms("Spine2", (0.05, 0.17), (0.12, 0.0), False)
    raise MotionError(f"unknown dialect {dialect!r} (one of {', '.join(DIALECTS)})")


# ------------------------------------------------------------------------ rotations


def _rx(a: np.ndarray) -> np.ndarray:
    return euler_to_matrix("x", np.asarray(a, float)[..., None])


def _ry(a: np.ndarray) -> np.ndarray:
    return euler_to_matrix("y", np.asarray(a, float)[..., None])


def _rz(a: np.ndarray) -> np.ndarray:
    return euler_to_matrix("z", np.asarray(a, float)[..., None])


def _frame_from(z_axis: np.ndarray, forward: np.ndarray) -> np.ndarray:
    """(T, 3, 3) rotations whose z column is ``z_axis`` and x column leans to ``forward``."""
    z = z_axis / np.linalg.norm(z_axis, axis=-1, keepdims=True)
    x = forward - np.sum(forward * z, axis=-1, keepdims=True) * z
    x /= np.linalg.norm(x, axis=-1, keepdims=True)
    y = np.cross(z, x)
    return np.stack([x, y, z], axis=-1)


@dataclass
class _Pose:
    """What a motion prescribes per frame; the legs are solved to put the ankles on target."""

    root_pos: np.ndarray  # (T, 3)
    root_rot: np.ndarray  # (T, 3, 3)
    ankles: dict[str, np.ndarray]  # "Left"/"Right" → (T, 3) ankle targets
    foot_yaw: dict[str, np.ndarray]  # "Left"/"Right" → (T,) heading of each foot [rad]
    local: dict[str, np.ndarray]  # joint → (T, 3, 3) local rotation (others: identity)
    contacts: dict[str, np.ndarray]  # "Left"/"Right" → (T,) planted


def _solve(bones: list[_Bone], pose: _Pose, fps: float, source: str) -> Motion:
    names = [b[0] for b in bones]
    index = {n: i for i, n in enumerate(names)}
    parents = [-1 if p is None else index[p] for _, p, _ in bones]
    offsets = np.array([o for _, _, o in bones], float)
    T, J = len(pose.root_pos), len(bones)
    pos = np.zeros((T, J, 3))
    rot = np.zeros((T, J, 3, 3))
    eye = np.broadcast_to(np.eye(3), (T, 3, 3))
    world: dict[int, np.ndarray] = {}
    R_feet = {side: _rz(yaw) for side, yaw in pose.foot_yaw.items()}
    for j, (name, _, off) in enumerate(bones):
        p = parents[j]
        if p < 0:
            pos[:, j] = pose.root_pos
            rot[:, j] = pose.root_rot
            continue
        pos[:, j] = pos[:, p] + np.einsum("tab,b->ta", rot[:, p], off)
        side = "Left" if name.startswith("Left") else "Right"
        if name.endswith("UpLeg"):
            rot[:, j], world[index[f"{side}Leg"]] = _leg(pos[:, j], pose.ankles[side], R_feet[side])
        elif j in world:
            rot[:, j] = world[j]
        elif name == f"{side}Foot":
            rot[:, j] = R_feet[side]
        else:
            rot[:, j] = rot[:, p] @ pose.local.get(name, eye)
    return Motion(tuple(names), tuple(parents), offsets, pos, matrices_to_quat(rot), fps, source)


def _leg(hip: np.ndarray, ankle: np.ndarray, R_feet: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World rotations (thigh, shin) putting the ankle exactly on ``ankle``, knee forward."""
    d = ankle - hip
    D = np.linalg.norm(d, axis=-1)
    if np.any(D > THIGH + SHIN - 1e-6) or np.any(abs(THIGH - SHIN) + 1e-6 > D):
        raise AssertionError("synth: an ankle target out of the leg's reach")  # a bug here
    u = d / D[:, None]
    a = (THIGH**2 - SHIN**2 + D**2) / (2.0 * D)
    b = np.sqrt(np.maximum(THIGH**2 - a**2, 0.0))
    forward = R_feet[:, :, 0]
    w = forward - np.sum(forward * u, axis=-1, keepdims=True) * u
    w /= np.linalg.norm(w, axis=-1, keepdims=True)
    knee = hip + a[:, None] * u + b[:, None] * w
    # rest: bones along -z, knee bending about y; z column = -bone direction
    thigh = _frame_from(hip - knee, forward)
    shin = _frame_from(knee - ankle, forward)
    return thigh, shin


# ------------------------------------------------------------------------ motions


def _standing_z(reach: float, lateral: float = 0.0) -> float:
    """Pelvis height that leaves the legs 2 % short of straight with a foot ``reach`` m ahead."""
    leg = 0.98 * (THIGH + SHIN)
    return ANKLE_HEIGHT - HIP_Z + math.sqrt(leg**2 - reach**2 - lateral**2)


def _arm_local(
    side: str, flex: np.ndarray, elbow: np.ndarray, abduct: float | np.ndarray = 0.0
) -> dict[str, np.ndarray]:
    """Local rotations of a T-pose arm brought down, raised forward by ``flex`` [rad] and
    bent at the elbow by ``elbow`` [rad] (forward)."""
    s = 1.0 if side == "Left" else -1.0
    down = _rx(np.broadcast_to(-s * (math.pi / 2 - np.asarray(abduct)), flex.shape))
    return {
        f"{side}Arm": _ry(-flex) @ down,
        f"{side}ForeArm": _rz(-s * elbow),
    }


def _gait(
    t: np.ndarray, path: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]], v: float
) -> _Pose:
    """Walking along ``path(t) -> (xy (T, 2), heading (T,))`` at ``v`` [m/s]: each foot planted
    for 60 % of a 1 s gait cycle beside the path at its mid-stance point, then swung (minimum
    jerk, 8 cm lift) to the next footprint."""
    period, stance = 1.0, 0.6
    stride = v * period
    lift, sway, bob = 0.08, 0.02, 0.01
    z0 = _standing_z(stride * stance / 2 + 0.02, sway + 0.02) - bob  # 2 cm for the curve
    ankles, contacts, yaws = {}, {}, {}
    for side, s, shift in (("Left", 1.0, 0.0), ("Right", -1.0, 0.5)):
        phase = t / period + shift
        k = np.floor(phase)
        f = phase - k
        t_mid = period * (k + stance / 2 - shift)  # mid-stance of this cycle's stance

        def footprint(tm: np.ndarray, s: float = s) -> tuple[np.ndarray, np.ndarray]:
            xy, psi = path(tm)
            return xy + s * HIP_Y * np.stack([-np.sin(psi), np.cos(psi)], axis=-1), psi

        (xy0, psi0), (xy1, psi1) = footprint(t_mid), footprint(t_mid + period)
        tau = (f - stance) / (1.0 - stance)
        on = f < stance
        a = np.where(on, 0.0, minimum_jerk(np.clip(tau, 0.0, 1.0)))
        xy = xy0 + a[:, None] * (xy1 - xy0)
        z = ANKLE_HEIGHT + np.where(on, 0.0, lift * np.sin(math.pi * np.clip(tau, 0.0, 1.0)))
        ankles[side] = np.column_stack([xy, z])
        yaws[side] = psi0 + a * (psi1 - psi0)
        contacts[side] = on
    w = 2.0 * math.pi * t / period
    xy, psi = path(t)
    left = np.stack([-np.sin(psi), np.cos(psi)], axis=-1)
    root = np.column_stack([xy - sway * np.sin(w)[:, None] * left, z0 + bob * np.cos(2 * w)])
    yaw = 0.08 * np.sin(w)
    swing = 0.35 * np.sin(w)  # arms opposite to the legs
    local = {
        **_arm_local("Left", -swing, 0.25 + 0.1 * np.cos(w)),
        **_arm_local("Right", swing, 0.25 - 0.1 * np.cos(w)),
        "Spine": _rz(-0.5 * yaw),
        "Neck1": _rz(-0.5 * yaw),
        "Neck": _rz(-0.5 * yaw),
    }
    return _Pose(root, _rz(psi + yaw), ankles, yaws, local, contacts)


def _walk(t: np.ndarray) -> _Pose:
    v = 1.0
    return _gait(t, lambda tm: (np.column_stack([v * tm, np.zeros_like(tm)]), 0.0 * tm), v)


def _turn(t: np.ndarray) -> _Pose:
    """Walking a left turn on a circle of 2 m radius at 0.8 m/s (a quarter turn in 3.9 s)."""
    v, radius = 0.8, 2.0

    def path(tm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        psi = v * tm / radius
        return np.column_stack([radius * np.sin(psi), radius * (1.0 - np.cos(psi))]), psi

    return _gait(t, path, v)


def _reach(t: np.ndarray) -> _Pose:
    period = 2.0
    x = 0.5 - 0.5 * np.cos(2 * math.pi * t / period)  # 0 → 1 → 0 each period
    low = (np.floor(t / period) % 2) * x  # every other reach is low (switching at rest, x = 0)
    z0 = _standing_z(0.0)
    root = np.stack([-0.05 * low, 0.03 * np.sin(math.pi * t / period), z0 - 0.12 * low], axis=-1)
    yaw = 0.35 * np.sin(math.pi * t / period)
    ankles = {
        side: np.broadcast_to([0.0, s * HIP_Y, ANKLE_HEIGHT], (len(t), 3)).copy()
        for side, s in (("Left", 1.0), ("Right", -1.0))
    }
    flex = 0.2 + 2.0 * (x - low) + 1.0 * low  # up high, or forward and down when low
    local = {
        **_arm_local("Right", flex, 1.2 * (1.0 - x)),
        **_arm_local("Left", 0.2 + 0.6 * x, 0.4, abduct=0.6 * x),
        "LowerBack": _ry(0.5 * low),
        "Spine": _ry(0.3 * low) @ _rz(0.5 * yaw),
        "Spine1": _ry(0.2 * low),
        "Head": _ry(-0.3 * low),
    }
    contacts = {side: np.ones(len(t), bool) for side in ("Left", "Right")}
    flat = {side: np.zeros_like(t) for side in ("Left", "Right")}
    return _Pose(root, _rz(-0.5 * yaw), ankles, flat, local, contacts)


def _squat(t: np.ndarray) -> _Pose:
    period = 2.0
    x = 0.5 - 0.5 * np.cos(2 * math.pi * t / period)
    wide = 0.13
    z_top = _standing_z(0.0, wide - HIP_Y)
    root = np.stack([-0.14 * x, np.zeros_like(t), z_top - 0.40 * x], axis=-1)
    ankles = {
        side: np.broadcast_to([0.0, s * wide, ANKLE_HEIGHT], (len(t), 3)).copy()
        for side, s in (("Left", 1.0), ("Right", -1.0))
    }
    local = {
        **_arm_local("Left", 0.3 + 1.2 * x, 0.3 * (1.0 - x)),
        **_arm_local("Right", 0.3 + 1.2 * x, 0.3 * (1.0 - x)),
        "LowerBack": _ry(0.3 * x),
        "Spine": _ry(0.3 * x),
        "Spine1": _ry(0.1 * x),
        "Head": _ry(-0.4 * x),
    }
    contacts = {side: np.ones(len(t), bool) for side in ("Left", "Right")}
    flat = {side: np.zeros_like(t) for side in ("Left", "Right")}
    return _Pose(root, _ry(0.25 * x), ankles, flat, local, contacts)


_MOTIONS: dict[str, Callable[[np.ndarray], _Pose]] = {
    "walk": _walk,
    "turn": _turn,
    "reach": _reach,
    "squat": _squat,
}


@dataclass(frozen=True)
class SynthClip:
    """A procedural clip and its ground truth.

    Attributes:
        motion: The skeleton's motion (Z up, metres, wxyz).
        contacts: Foot joint name (``"LeftFoot"``, ``"RightFoot"``) → ``(T,)`` planted flags;
            while planted the foot does not move and its toe tip is at z = 0.
        ground_z: The ground height [m].
    """

    motion: Motion
    contacts: dict[str, np.ndarray]
    ground_z: float = 0.0


def make_clip(
    motion: str = "walk",
    dialect: str = "cmu",
    fps: float | None = None,
    duration: float = 4.0,
    rest: str = "tpose",
) -> SynthClip:
    """A procedural clip: ``motion`` in :data:`MOTIONS`, ``dialect`` in {cmu, lafan1}.

    ``fps`` defaults to the dialect's usual rate (CMU 120 Hz, LAFAN1 30 Hz). ``rest`` picks the
    skeleton's rest pose (:data:`RESTS`); the world motion is the same for both.

    >>> clip = make_clip("walk", "lafan1", fps=30, duration=2.0)
    >>> clip.motion.n_frames, clip.motion.joint_names[:5]
    (61, ('Hips', 'LeftUpLeg', 'LeftLeg', 'LeftFoot', 'LeftToe'))
    """
    if motion not in _MOTIONS:
        raise MotionError(f"unknown motion {motion!r} (one of {', '.join(MOTIONS)})")
    bones = skeleton(dialect)
    fps = check_fps(DEFAULT_FPS[dialect] if fps is None else float(fps), "synth")
    if not (math.isfinite(duration) and duration > 0):
        raise MotionError(f"duration must be positive [s], got {duration!r}")
    if duration * fps > MAX_FRAMES:  # the poses are made whole in memory (~2 kB a frame)
        raise MotionError(
            f"synth: {duration:g} s at {fps:g} Hz is {duration * fps:.3g} frames, over the "
            f"{MAX_FRAMES:,} a clip may have"
        )
    t = np.arange(round(duration * fps) + 1) / fps
    pose = _MOTIONS[motion](t)
    if rest not in RESTS:
        raise MotionError(f"unknown rest pose {rest!r} (one of {', '.join(RESTS)})")
    m = _solve(bones, pose, fps, f"synth:{motion}:{dialect}@{fps:g}Hz")
    if rest == "bones-x":
        m = _bones_along_x(m)
    return SynthClip(m, {f"{side}Foot": on.copy() for side, on in pose.contacts.items()})


def _bones_along_x(m: Motion) -> Motion:
    """The same world motion with each joint's frame turned by a constant B_j that takes its
    local +X onto its first bone at rest: offsets B_parent^T o_j, orientations R_j B_j."""
    rest = m.rest_positions()
    J = len(m.joint_names)
    B = np.zeros((J, 3, 3))
    for j, p in enumerate(m.parents):
        kids = [k for k in m.children(j) if np.linalg.norm(m.offsets[k]) > 1e-9]
        if kids:
            B[j] = shortest_rotation(np.array([1.0, 0.0, 0.0]), (rest[kids[0]] - rest[j])[None])[0]
        else:
            B[j] = B[p] if p >= 0 else np.eye(3)
    offsets = np.array(
        [o if p < 0 else B[p].T @ o for o, p in zip(m.offsets, m.parents, strict=True)]
    )
    q = matrices_to_quat(quat_to_matrices(m.rotations) @ B)
    return Motion(
        m.joint_names,
        m.parents,
        offsets,
        m.positions,
        q,
        m.fps,
        m.source + ":bones-x",
    )


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m treeik.retarget.synth``: write a procedural clip as BVH or keypoints."""
    parser = argparse.ArgumentParser(
        prog="python -m treeik.retarget.synth",
        description="Write a procedural human clip (walk, turn, reach, squat) as BVH or keypoints: "
        "feet planted during stance (zero slide), toe tips on the ground (z = 0).",
    )
    parser.add_argument("--dialect", choices=DIALECTS, default="cmu", help="joint naming")
    parser.add_argument("--motion", choices=MOTIONS, default="walk")
    parser.add_argument("--fps", type=float, help="frames per second (cmu: 120, lafan1: 30)")
    parser.add_argument("--duration", type=float, default=4.0, help="seconds (default 4)")
    parser.add_argument(
        "--rest",
        choices=RESTS,
        default="tpose",
        help="rest pose: a T-pose, or bones along each joint's local +X (as LAFAN1's files)",
    )
    parser.add_argument(
        "--order", default="ZYX", help="BVH rotation order: XYZ, XZY, YXZ, YZX, ZXY, ZYX"
    )
    parser.add_argument("--unit", help="BVH length unit: m, cm, mm, inch, cmu (the dialect's)")
    parser.add_argument("--out", required=True, help="FILE.bvh or FILE.npz (keypoints)")
    args = parser.parse_args(argv)
    try:
        clip = make_clip(args.motion, args.dialect, args.fps, args.duration, args.rest)
        options = {}
        if args.out.lower().endswith(".bvh"):
            options = {"order": args.order, "unit": args.unit or DEFAULT_UNIT[args.dialect]}
        path = save_motion(clip.motion, args.out, **options)
    except MotionError as exc:
        print(f"treeik.retarget.synth: error: {exc}", file=sys.stderr)
        return 2
    print(f"wrote {path}: {clip.motion!r}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
