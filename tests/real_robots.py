"""Real humanoid MJCFs that tests use when the machine has them (they are not shipped: BSD and
other licences, meshes of several MB). Point an environment variable at a model file:

    TREEIK_G1_MJCF=/path/to/unitree_mujoco/unitree_robots/g1/g1_29dof.xml
    (or MuJoCo Menagerie's unitree_g1/g1.xml)
    TREEIK_T1_MJCF=/path/to/mujoco_menagerie/booster_t1/t1.xml  (or GMR's
    assets/booster_t1/t1_mocap.xml: the 2x RMS bound holds on both, 1.20x and 1.67x)

A test that needs one is skipped with the variable's name when it is unset or names no file.
"""

from __future__ import annotations

import os
from pathlib import Path


def real_robot(variable: str) -> Path | None:
    """The MJCF named by the environment variable, or None when unset or not a file."""
    value = os.environ.get(variable, "").strip()
    return Path(value) if value and Path(value).is_file() else None


G1 = real_robot("TREEIK_G1_MJCF")
T1 = real_robot("TREEIK_T1_MJCF")
