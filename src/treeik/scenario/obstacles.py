"""``[[obstacles]]``: boxes, spheres and capsules added to a model through ``mujoco.MjSpec``,
and the ``collision`` setting that avoids them."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from typing import Any

import mujoco
import numpy as np

from treeik.errors import TreeikError
from treeik.model import RobotModel
from treeik.rotations import matrix_to_quat
from treeik.scenario.reader import TableReader, read_quaternion
from treeik.scenario.spec import SolverSpec
from treeik.solvers.collision import CollisionSettings, select_pairs

#: Obstacle shapes and the length of their ``size`` [m]: sphere (radius), capsule (radius,
#: half length along its z axis), box (half sizes along x, y, z).
OBSTACLE_SIZES = {"sphere": 1, "capsule": 2, "box": 3}
#: contype/conaffinity of obstacles: every bit, so they meet any geom that collides at all.
OBSTACLE_BITS = 0x7FFFFFFF


def add_obstacles(
    model: RobotModel, obstacles: Sequence[Mapping[str, Any]], source: str = "--obstacle"
) -> tuple[RobotModel, tuple[str, ...]]:
    """``model`` with obstacles added to its worldbody, each a table as in ``[[obstacles]]``
    (name, type, size, position, orientation, rgba); bad ones raise :class:`ScenarioError`
    naming ``source``. Returns the new model and the obstacles' geom names."""
    return read_obstacles(TableReader(source, {"obstacles": list(obstacles)}), model)


def read_obstacles(r: TableReader, model: RobotModel) -> tuple[RobotModel, tuple[str, ...]]:
    """The model with the ``[[obstacles]]`` geoms added to its worldbody (``mujoco.MjSpec``)."""
    items = r.raw("obstacles", [])
    if not isinstance(items, list) or not all(isinstance(x, Mapping) for x in items):
        raise r.error("obstacles", f"expected an array of tables ([[obstacles]]), got {items!r}")
    if not items:
        return model, ()
    if model.path is None:
        raise r.error("obstacles", "obstacles need a model loaded from an MJCF file")
    spec = mujoco.MjSpec.from_file(str(model.path))
    names: list[str] = []
    for i, item in enumerate(items):
        o = TableReader(r.file, item, f"obstacles[{i}]")
        name = o.string("name")
        taken = name in names or mujoco.mj_name2id(model.mj, mujoco.mjtObj.mjOBJ_GEOM, name) >= 0
        if not name or taken:
            raise o.error(o.key("name"), f"geom name {name!r} is empty or already taken")
        kind = o.string("type", choices=tuple(OBSTACLE_SIZES))
        size = o.vector("size", OBSTACLE_SIZES[kind], unit=" [m]")
        if np.any(size <= 0):
            raise o.error(o.key("size"), f"sizes must be > 0 [m], got {size.tolist()}")
        pos = o.vector("position", 3, unit=" [m]")
        wxyz = o.raw("orientation", [1.0, 0.0, 0.0, 0.0])
        rot = read_quaternion(o, o.key("orientation"), wxyz)
        rgba = o.vector("rgba", 4, [0.8, 0.3, 0.3, 0.6])
        o.finish()
        quat = matrix_to_quat(rot, canonical=False)
        full = np.zeros(3)
        full[: size.size] = size
        spec.worldbody.add_geom(
            name=name,
            type=getattr(mujoco.mjtGeom, f"mjGEOM_{kind.upper()}"),
            size=full,
            pos=pos,
            quat=quat,
            rgba=np.asarray(rgba, dtype=float),
            contype=OBSTACLE_BITS,
            conaffinity=OBSTACLE_BITS,
        )
        names.append(name)
    try:
        mj = spec.compile()
    except Exception as exc:  # MuJoCo's compiler message, on one line
        raise r.error("obstacles", " ".join(str(exc).split())) from None
    return RobotModel(mj, name=model.name, path=model.path), tuple(names)


def read_collision(
    r: TableReader, model: RobotModel, solver: SolverSpec, obstacles: tuple[str, ...]
) -> tuple[SolverSpec, Mapping[str, Any] | None]:
    """The ``collision`` setting with the obstacles in its environment, checked at load."""
    if "collision" not in solver.settings:
        return solver, None
    key = "solver.settings.collision"
    value = solver.settings["collision"]
    try:
        settings = CollisionSettings.from_value(value)
        env = list(settings.environment) + [o for o in obstacles if o not in settings.environment]
        settings = dataclasses.replace(settings, environment=tuple(env))
        select_pairs(model, settings, model.home_q())
    except TreeikError as exc:
        raise r.error(key, str(exc)) from None
    table = {k: getattr(settings, k) for k in CollisionSettings.__dataclass_fields__}
    merged = dataclasses.replace(solver, settings={**solver.settings, "collision": table})
    return merged, table
