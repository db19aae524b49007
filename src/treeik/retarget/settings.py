"""The settings of a retarget, as one checked type: :class:`RetargetSettings`.

:func:`~treeik.retarget.pipeline.retarget`, :func:`~treeik.retarget.stream.retarget_stream`,
the batch job (:class:`~treeik.batch.retarget.RetargetJob`) and ``treeik retarget`` all build
one, so every setting is checked once, here: a bad field raises one :class:`RetargetError`
naming it (its ``field`` attribute says which, for the CLI to name its flag instead).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import asdict, dataclass, fields, replace
from typing import Any

from treeik.errors import TreeikError
from treeik.retarget.contacts import ContactSettings
from treeik.tomlio import MAX_COST, check_number

__all__ = ["DEFAULT_JOINT_SPEED", "RetargetError", "RetargetSettings"]

#: [rad]/[s]: default speed limit of hinge joints (MJCF files rarely declare one; human joints
#: peak around 10-15 rad/s in fast motions, robot actuators at 20-30).
DEFAULT_JOINT_SPEED = 15.0
#: Largest ``ticks_per_frame``.
MAX_TICKS_PER_FRAME = 10


class RetargetError(TreeikError, ValueError):
    """A retargeting setting is invalid (a robot that cannot be loaded, a bad option).

    ``field``: the :class:`RetargetSettings` field at fault, when one is (else None).
    """

    field: str | None = None


def _fail(field: str, message: str) -> RetargetError:
    exc = RetargetError(message)
    exc.field = field  # kept by pickling (BaseException carries its __dict__)
    return exc


def positive_setting(name: str, value: object, *, allow_zero: bool = False) -> float:
    """A setting > 0 (>= 0 with ``allow_zero``) and <= MAX_COST (larger ones overflow when the
    QP squares them: every tick failed, the robot unmoved)."""
    try:
        return check_number(
            value, f"retarget setting {name}", RetargetError, low=0.0, high=MAX_COST,
            strict=not allow_zero,
        )  # fmt: skip
    except RetargetError as exc:
        raise _fail(name, str(exc)) from None


@dataclass(frozen=True)
class RetargetSettings:
    """What a retarget takes besides the motion, the robot and the map.

    Attributes:
        ticks_per_frame: differential QP ticks per frame, 1 to 10 (1 or 2 are typical).
        joint_speed: speed limit of hinge joints [rad]/[s] (slide joints: [m]/[s]), one
            number or joint name → limit (a table is checked by the QP solver, per joint).
        base_speed: floating-base linear speed limit [m]/[s].
        base_angular_speed: floating-base angular speed limit [rad]/[s].
        posture_cost: pull toward the rest pose [cost]/[rad] (keeps redundant joints calm).
        idle_posture_cost: that pull on the joints no target moves
            (:func:`~treeik.retarget.idle_joints.untargeted_joints`: a wrist whose point sits where
            its axes meet) [cost]/[rad]: one the collision limit pushes onto a stop returns
            within a few frames (against the damping 0.1: ~47 % of the way a tick at 0.3; ~0.1 %
            at the posture cost 1e-2, ~700 frames); 0: the posture cost's.
        stance_cost: factor on a contact keypoint's position cost while it is in contact.
        damping: Levenberg–Marquardt damping of every tick [cost]²: calms joints that the
            keypoints barely determine (a hip's yaw about a straight leg) and the jerk
            (0.1: the hop clip's chatter 7.4 -> 0.27 % on the bundled humanoid; 1e-3 before).
        sole_passes: the most solves after the first whose foot targets are corrected from
            the feet's geoms (:mod:`treeik.retarget.feet`), 0 to 5: after two, only while the
            soles are not settled (:func:`~treeik.retarget.feet.soles_settled`).
        collision: ``"self"`` (the default: the robot's geoms kept apart,
            :mod:`treeik.retarget.self_collision`), None (off) or a collision table for the QP
            solver (:class:`~treeik.solvers.collision.CollisionSettings`, or a mapping of its
            fields).
        contacts: contact detection settings (None: the defaults).
        backend: QP backend.
        keep_calibration: retarget a leading calibration pose too (by default its frames,
            :func:`~treeik.retarget.pipeline.calibration_frames`, are left out).
        chatter_repair: after the sole passes (none without them), flatten each reversal
            left where no floor figure gets worse (:mod:`treeik.retarget.chatter_repair`).
        size_cost_exponents: (arms, legs): on a robot smaller than the actor, the arms' and
            the legs' position costs times ``(1 / root_scale) ** e``
            (:func:`~treeik.retarget.targets.size_cost_factors`; 0 turns it off).
        limb_direction_costs: (arms, legs): weight of each upper arm's and forearm's, and
            each thigh's and shin's, direction (the segment between its robot points against
            its targets') [cost]/[rad] (:func:`~treeik.retarget.targets.limb_direction_term`;
            0 turns it off; docs/retargeting.md, "Limb angle").
    """

    ticks_per_frame: int = 1
    joint_speed: float | Mapping[str, float] = DEFAULT_JOINT_SPEED
    base_speed: float = 5.0
    base_angular_speed: float = 15.0
    posture_cost: float = 1e-2
    idle_posture_cost: float = 0.3
    stance_cost: float = 10.0
    damping: float = 0.1
    sole_passes: int = 4
    collision: Any = "self"
    contacts: ContactSettings | None = None
    backend: str = "daqp"
    keep_calibration: bool = False
    chatter_repair: bool = True
    size_cost_exponents: tuple[float, float] = (0.5, 0.0)
    limb_direction_costs: tuple[float, float] = (0.3, 0.15)

    def __post_init__(self) -> None:
        """The one validator: each bad field raises one :class:`RetargetError` naming it."""
        set_ = object.__setattr__  # frozen: the checked values replace the given ones
        t = self.ticks_per_frame
        if not isinstance(t, int) or isinstance(t, bool):
            raise _fail(
                "ticks_per_frame",
                f"retarget setting ticks_per_frame must be an integer, got {t!r}",
            )
        if not 1 <= t <= MAX_TICKS_PER_FRAME:
            raise _fail(
                "ticks_per_frame",
                f"retarget setting ticks_per_frame must be 1 to {MAX_TICKS_PER_FRAME}, got {t}",
            )
        if isinstance(self.joint_speed, Mapping):
            if not all(isinstance(k, str) for k in self.joint_speed):
                raise _fail(
                    "joint_speed",
                    "retarget setting joint_speed: a table's keys must be joint names, got "
                    f"{sorted(map(repr, self.joint_speed))}",
                )
            set_(self, "joint_speed", dict(self.joint_speed))  # a copy the caller cannot change
        else:
            set_(self, "joint_speed", positive_setting("joint_speed", self.joint_speed))
        p = self.sole_passes
        if not isinstance(p, int) or isinstance(p, bool) or not 0 <= p <= 5:
            raise _fail(
                "sole_passes", f"retarget setting sole_passes must be an integer 0 to 5, got {p!r}"
            )
        for name in ("base_speed", "base_angular_speed", "stance_cost"):
            set_(self, name, positive_setting(name, getattr(self, name)))
        for name in ("posture_cost", "idle_posture_cost", "damping"):  # 0 turns them off
            set_(self, name, positive_setting(name, getattr(self, name), allow_zero=True))
        set_(self, "collision", _collision(self.collision))
        if self.contacts is None:
            set_(self, "contacts", ContactSettings())
        elif not isinstance(self.contacts, ContactSettings):
            raise _fail(
                "contacts",
                "retarget setting contacts must be a ContactSettings, got "
                f"{type(self.contacts).__name__}",
            )
        set_(self, "backend", _backend(self.backend))
        if not isinstance(self.keep_calibration, bool):
            raise _fail(
                "keep_calibration",
                f"retarget setting keep_calibration must be true or false, got "
                f"{self.keep_calibration!r}",
            )
        if not isinstance(self.chatter_repair, bool):
            raise _fail(
                "chatter_repair",
                f"retarget setting chatter_repair must be true or false, got "
                f"{self.chatter_repair!r}",
            )

        e = self.size_cost_exponents
        if (
            not isinstance(e, (tuple, list))
            or len(e) != 2
            or not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in e)
            or not all(0.0 <= x <= 1.0 for x in e)
        ):
            raise _fail(
                "size_cost_exponents",
                f"retarget setting size_cost_exponents must be two numbers 0 to 1, got {e!r}",
            )
        set_(self, "size_cost_exponents", (float(e[0]), float(e[1])))
        d = self.limb_direction_costs
        if not isinstance(d, (tuple, list)) or len(d) != 2:
            raise _fail(
                "limb_direction_costs",
                f"retarget setting limb_direction_costs must be two numbers >= 0, got {d!r}",
            )
        set_(self, "limb_direction_costs", tuple(
            positive_setting("limb_direction_costs", x, allow_zero=True) for x in d
        ))  # fmt: skip

    def with_overrides(self, **overrides: Any) -> RetargetSettings:
        """A copy with ``overrides`` (field name → value), checked; an unknown name is one
        :class:`RetargetError` listing the valid ones."""
        if not overrides:
            return self
        names = [f.name for f in fields(self)]
        unknown = sorted(set(overrides) - set(names))
        if unknown:
            raise _fail(
                unknown[0],
                f"unknown retarget setting {unknown[0]!r}; valid: {', '.join(names)}",
            )
        return replace(self, **overrides)

    def to_dict(self) -> dict[str, Any]:
        """The settings as JSON-ready values (a batch's manifest, a stream's ``job.json``)."""
        out = {f.name: getattr(self, f.name) for f in fields(self)}
        out["collision"] = repr(self.collision)
        out["contacts"] = asdict(self.contacts)  # type: ignore[arg-type]
        return out


def settings_from(
    settings: RetargetSettings | None, overrides: Mapping[str, Any]
) -> RetargetSettings:
    """``settings`` (None: the defaults) with the keyword ``overrides`` of a call."""
    if settings is not None and not isinstance(settings, RetargetSettings):
        raise RetargetError(f"settings must be a RetargetSettings, got {type(settings).__name__}")
    base = settings if settings is not None else RetargetSettings()
    return base.with_overrides(**overrides)


def _collision(value: Any) -> Any:
    """None, ``"self"`` (its pairs are chosen per clip), or a checked CollisionSettings."""
    if value is None or value == "self":
        return value
    from treeik.solvers.collision import CollisionSettings

    try:
        return CollisionSettings.from_value(value)
    except TreeikError as exc:
        raise _fail("collision", f"retarget setting collision: {exc}") from None


def _backend(value: object) -> str:
    from treeik.solvers.registry import check_backend

    if not isinstance(value, str):
        raise _fail("backend", f"retarget setting backend must be a name, got {value!r}")
    try:
        return check_backend(value)
    except TreeikError as exc:
        raise _fail("backend", f"retarget setting backend: {exc}") from None
