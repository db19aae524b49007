"""The QP solver's construction: its settings turned into mink objects and QP terms.

:class:`QPBuild` is the part of :class:`~treeik.solvers.qp.QPSolver` that turns a checked
:class:`~treeik.solvers.qp_settings.QPSettings` and the model into what a tick stacks: the
posture target and per-joint weights, the velocity limits, the batched terms
(:mod:`treeik.solvers.terms`) of the fast path and the mink limits of the stock one.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any

import mujoco
import numpy as np

from treeik.errors import SolverError, TreeikError
from treeik.model import RobotModel
from treeik.solvers.qp_problem import Assembly
from treeik.solvers.terms import Stack, Term
from treeik.solvers.terms.base import KINDS as TERM_KINDS
from treeik.solvers.terms.boxes import FreeJointRows, HeldDofs, JointBoxes
from treeik.solvers.terms.collision import CollisionRows
from treeik.solvers.terms.equality import MinkConstraint
from treeik.solvers.terms.frames import FramesTerm
from treeik.solvers.terms.mink_limit import MinkLimit
from treeik.solvers.terms.mink_task import MinkTask

if TYPE_CHECKING:
    import mink


def _instances(name: str, items: object, kinds: Any, what: str, each: str) -> list[Any]:
    """``items`` (one object or a list of them) as a list of instances of ``kinds``; a bad
    value is one error naming the setting (``what``: the list's items, ``each``: the kind)."""
    if isinstance(items, kinds):
        items = [items]
    if not isinstance(items, Sequence) or isinstance(items, str):
        raise SolverError(f"QP setting {name} must be a list of {what}, got {items!r}")
    out = list(items)
    for i, item in enumerate(out):
        if not isinstance(item, kinds):
            raise SolverError(f"QP setting {name}[{i}] must be {each}, got {type(item).__name__}")
    return out


def mink_objects(name: str, items: object, kind_name: str, what: str) -> list[Any]:
    """A list of mink objects of class ``kind_name`` (``BaseTask``, ``Limit``, ``Task``) for
    ``tasks``, ``limits``, ``constraints``; mink is imported only when there are some."""
    if items is None or (isinstance(items, Sequence) and not isinstance(items, str) and not items):
        return []
    import mink
    from mink.tasks import BaseTask

    kind = BaseTask if kind_name == "BaseTask" else getattr(mink, kind_name)
    each = f"a {what} (an instance of {kind.__module__}.{kind.__qualname__})"
    return _instances(name, items, kind, what, each)


def checked_terms(items: object) -> list[Term]:
    """The user's own QP terms (``terms=``): instances of one of the four kinds."""
    if items is None:
        return []
    each = "an ObjectiveTerm, BoxTerm, InequalityTerm or EqualityTerm (treeik.solvers.terms)"
    return _instances("terms", items, TERM_KINDS, "QP terms", each)


class Kinematics:
    """What the fast path reads of a ``mink.Configuration``: an MjData that :meth:`update`
    brings to q as mink does (``mj_kinematics``, ``mj_comPos``), without importing mink."""

    def __init__(self, model: RobotModel, q: np.ndarray):
        self.model = model.mj
        self.data = mujoco.MjData(model.mj)
        self._qpos = self.data.qpos  # one view, kept (each ``data.qpos`` makes a new one)
        self.update(q)

    def update(self, q: np.ndarray) -> None:
        np.copyto(self._qpos, q)
        mujoco.mj_kinematics(self.model, self.data)
        mujoco.mj_comPos(self.model, self.data)

    @property
    def q(self) -> np.ndarray:
        return self.data.qpos.copy()


class QPBuild:
    """Settings → posture, velocity limits, terms (a part of :class:`~treeik.solvers.qp.QPSolver`,
    whose ``__init__`` calls these)."""

    def _posture_joint_costs(self, costs: Mapping[str, float] | None) -> dict[str, float]:
        """Validated per-joint posture weights (not on free joints)."""
        if costs is None:
            return {}
        if not isinstance(costs, Mapping):
            raise SolverError(
                f"QP setting posture_joint_costs must map joint names to costs, got {costs!r}"
            )
        out = {}
        for name, val in costs.items():
            try:
                joint = self.model.joint(name)
            except TreeikError as exc:
                raise SolverError(f"QP setting posture_joint_costs: {exc}") from None
            if joint.type == "free":
                raise SolverError(
                    f"QP setting posture_joint_costs: {name!r} is a free joint, which the "
                    "posture task does not pull (use a frame task on the base)"
                )
            out[name] = val  # checked by QPSettings
        return out

    def _posture_target(self, posture: object) -> np.ndarray:
        """The posture setting as a qpos vector (keyframe name, qpos, or None for home)."""
        if posture is None:
            return self._q_home.copy()
        if isinstance(posture, str):
            try:
                return self.model.keyframe(posture)
            except TreeikError as exc:
                raise SolverError(f"QP setting posture: {exc}") from None
        try:
            return self.model.check_q(posture, "QP setting posture")
        except TreeikError as exc:
            raise SolverError(str(exc)) from None

    def _joint_velocities(
        self, setting: float | Mapping[str, float] | None, hinge: float, slide: float
    ) -> dict[str, np.ndarray]:
        """Velocity limit per hinge/slide/ball joint name, [rad]/[s] or [m]/[s]."""
        overrides: dict[str, float] = {}
        uniform: float | None = None
        if isinstance(setting, Mapping):
            for name, val in setting.items():
                joint = self.model.joint(name)  # ConfigurationError lists valid joints
                if joint.type == "free":
                    raise SolverError(
                        f"joint {name!r} is a free joint: set free_linear_velocity and "
                        "free_angular_velocity instead"
                    )
                overrides[name] = val  # checked by QPSettings
        elif setting is not None:
            uniform = float(setting)
        out: dict[str, np.ndarray] = {}
        for j in self.model.joints:
            if j.type == "free":
                continue
            default = uniform if uniform is not None else (slide if j.type == "slide" else hinge)
            width = 3 if j.type == "ball" else 1
            out[j.name] = np.full(width, overrides.get(j.name, default))
        return out

    @property
    def posture_task(self) -> mink.PostureTask:
        """The posture task as mink's object (built on first use: the fast path needs none)."""
        if self._posture_task is None:
            import mink

            task = mink.PostureTask(self.model.mj, cost=self._post_cost, gain=self.gain)
            task.set_target(self._q_posture)
            self._posture_task = task
        return self._posture_task

    @property
    def limits(self) -> list[mink.Limit]:
        """Every limit as mink objects: configuration, velocity, floating base, the user's
        (built on first use, for the stock path)."""
        if self._limits is None:
            self._limits = self._mink_limits(self._free) + self.user_limits
        return self._limits

    def _mink_limits(self, free: list) -> list[mink.Limit]:
        """The configuration, velocity and floating-base limits as mink objects."""
        import mink

        mj = self.model.mj
        limits: list[mink.Limit] = [
            mink.ConfigurationLimit(
                mj, gain=self.limit_gain, min_distance_from_limits=self.min_distance_from_limits
            )
        ]
        if self.velocity:
            # Keyed by joint id: MuJoCo's model.joint() takes ids too, and unnamed joints
            # (treeik calls them joint<id>) have no name mink could look up.
            by_id = {self.model.joint(name).id: v for name, v in self.velocity.items()}
            limits.append(mink.VelocityLimit(mj, by_id))  # type: ignore[arg-type]
        for j in free:
            limits.append(
                mink.FreeJointVelocityLimit(
                    mj,
                    max_linear_velocity=self.free_linear_velocity,
                    max_angular_velocity=self.free_angular_velocity,
                    joint_name=j.name if len(free) > 1 else None,
                )
            )
        return limits

    def _new_assembly(self, free: list) -> Assembly:
        """The batched QP terms of these settings (see :mod:`treeik.solvers.qp_problem`)."""
        model, mj = self.model, self.model.mj
        limited = [j for j in model.joints if j.type in ("hinge", "slide") and j.range]
        self._cfg_qadr = np.array([j.qpos_adr for j in limited], dtype=int)
        m = self.min_distance_from_limits
        self._cfg_lo = self._lower[self._cfg_qadr] + m
        self._cfg_hi = self._upper[self._cfg_qadr] - m
        dof_velocity = np.zeros(model.nv)
        for name, lim in self.velocity.items():
            j = model.joint(name)
            dof_velocity[j.dof_adr : j.dof_adr + lim.size] = lim
        free_joints = [(int(mj.jnt_bodyid[j.id]), j.dof_adr) for j in free]
        for _, adr in free_joints:  # angular DoFs of a free joint are boxes
            dof_velocity[adr + 3 : adr + 6] = self.free_angular_velocity
        self._dof_velocity = dof_velocity  # the boxes a split tick's whole motion must keep
        self._free_dofs = free_joints
        frames = FramesTerm(
            model,
            self.gain,
            self.lm_damping,
            self.damping,
            self._post_cost,
            self._q_posture,
            [adr for _, adr in free_joints],
            jit=self.jit,
        )
        cfg_dofs = np.array([j.dof_adr for j in limited], dtype=int)
        dof_qadr = np.full(model.nv, -1, dtype=np.int64)  # qpos address of a limited DoF
        dof_qadr[cfg_dofs] = self._cfg_qadr
        lower, upper = np.full(model.nv, -np.inf), np.full(model.nv, np.inf)
        lower[cfg_dofs], upper[cfg_dofs] = self._cfg_lo, self._cfg_hi
        self._held_dofs = HeldDofs()  # a static descent's placed floating base
        terms: list[Term] = [
            frames,
            JointBoxes(dof_velocity, dof_qadr, lower, upper, self.limit_gain, jit=self.jit),
            self._held_dofs,
            FreeJointRows(model.nv, free_joints, self.free_linear_velocity),
        ]
        if self._ball_dofs.size:  # the ball rows of mink's ConfigurationLimit (boxes: the rest)
            import mink

            ball = mink.ConfigurationLimit(
                mj, gain=self.limit_gain, min_distance_from_limits=self.min_distance_from_limits
            )
            terms.append(MinkLimit(ball, within=self._ball_dofs))
        terms += [MinkTask(task) for task in self.user_tasks]
        terms += [
            CollisionRows(limit) if limit is self._collision_limit else MinkLimit(limit)
            for limit in self.user_limits
        ]
        terms += [MinkConstraint(task) for task in self.constraints]
        terms += self.user_terms
        #: Every term of the QP, in the stack's order (the fast path's).
        self.terms = terms
        return Assembly(model, self.configuration, Stack(model.nv, terms), frames, not self.fast)
