"""treeik: multi-end-effector inverse kinematics for branched robots.

MJCF models run by MuJoCo; mink's QP solves all end-effectors at once with joint limits; a
product-of-exponentials Newton-Raphson solver derived from the same MJCF is the reference
baseline. Units are metres and radians; quaternions are (w, x, y, z).
"""

from treeik.errors import (
    ConfigurationError,
    FrameNotFoundError,
    ModelError,
    ScenarioError,
    SolverError,
    TargetError,
    TreeikError,
    UnsupportedJointError,
    ViewerError,
)
from treeik.model import Frame, RobotModel, bundled_models, load_model
from treeik.poe import PoeTree

__version__ = "0.1.0"

__all__ = [
    "ConfigurationError",
    "Frame",
    "FrameNotFoundError",
    "ModelError",
    "PoeTree",
    "RobotModel",
    "ScenarioError",
    "SolverError",
    "TargetError",
    "TreeikError",
    "UnsupportedJointError",
    "ViewerError",
    "__version__",
    "bundled_models",
    "load_model",
]
