"""Scenario files: a TOML description of frames moving along trajectories, loaded into
frozen dataclasses.

The schema is documented in ``docs/scenarios.md``. In short::

    model = "planar_2r"          # bundled model name, or MJCF path relative to this file
    start = "home"               # keyframe name, or a list of nq joint values [rad | m]
    duration = 20.0              # [s]
    rate = 10.0                  # samples / control ticks per second [Hz]

    [solver]
    name = "poe"                 # qp | poe | poe-damped | poe-lm | poe-broyden
    mode = "auto"                # auto | newton | differential

    [tolerance]
    max_position = 1e-6          # [m]

    [frames.tool]
    position_only = true
    trajectory = { type = "circle", center = [2.5, 2.5, 0], radius = 0.7071, period = 20 }

``[frames.com]`` is the robot's centre of mass (the reserved frame name ``com``, see
:mod:`treeik.solvers.qp`): a position-only frame that only the ``qp`` solver tracks. A scenario
with it defaults to ``initial_solver = "same"``.

``[[obstacles]]`` (box, sphere or capsule with a pose) are added to the model at load through
``mujoco.MjSpec``; a ``collision`` solver setting avoids them (they join its ``environment``),
and the runner measures the distance of its pairs whether the setting is on or off.

Every error is a :class:`~treeik.errors.ScenarioError` whose message is one line,
``FILE: key.path: reason``.

The package, by concern: :mod:`~treeik.scenario.spec` (the dataclasses),
:mod:`~treeik.scenario.reader` (typed TOML tables), :mod:`~treeik.scenario.shapes` (trajectory
types), :mod:`~treeik.scenario.obstacles` and :mod:`~treeik.scenario.loading` (files →
scenarios); the names below are re-exported here, where they have always been imported from.
"""

from treeik.scenario.loading import load_scenario, scenario_from_dict
from treeik.scenario.obstacles import OBSTACLE_BITS, OBSTACLE_SIZES, add_obstacles
from treeik.scenario.reader import TableReader
from treeik.scenario.shapes import (
    SHAPES,
    Shape,
    ShapeContext,
    build_trajectory,
    register_shape,
    validate_trajectory,
)
from treeik.scenario.spec import (
    INITIAL,
    MAX_SAMPLES,
    MODES,
    TOLERANCE_KEYS,
    FrameSpec,
    Scenario,
    SolverSpec,
    Tolerance,
    check_sample_count,
    frame_poses,
    solver_supports_com,
    solver_supports_tasks,
)

__all__ = [
    "INITIAL",
    "MAX_SAMPLES",
    "MODES",
    "OBSTACLE_BITS",
    "OBSTACLE_SIZES",
    "SHAPES",
    "TOLERANCE_KEYS",
    "FrameSpec",
    "Scenario",
    "Shape",
    "ShapeContext",
    "SolverSpec",
    "TableReader",
    "Tolerance",
    "add_obstacles",
    "build_trajectory",
    "check_sample_count",
    "frame_poses",
    "load_scenario",
    "register_shape",
    "scenario_from_dict",
    "solver_supports_com",
    "solver_supports_tasks",
    "validate_trajectory",
]
