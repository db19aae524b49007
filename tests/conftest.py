"""Shared fixtures: the bundled models and the test-only MJCF files."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from treeik.model import RobotModel, load_model

TESTS = Path(__file__).resolve().parent
REPO = TESTS.parent
TEST_MODELS = TESTS / "models"


@pytest.fixture(scope="session")
def seed_tree() -> RobotModel:
    return load_model("seed_tree")


@pytest.fixture(scope="session")
def planar_2r() -> RobotModel:
    return load_model("planar_2r")


@pytest.fixture(scope="session")
def offsets_model() -> RobotModel:
    return load_model(TEST_MODELS / "offsets.xml")


def random_q(model: RobotModel, rng: np.random.Generator) -> np.ndarray:
    """A random configuration inside the joint limits (±π for unlimited hinges)."""
    lo, hi = model.lower_upper()
    lo = np.where(np.isfinite(lo), lo, -np.pi)
    hi = np.where(np.isfinite(hi), hi, np.pi)
    q = model.qpos0
    for j in model.joints:
        if j.type in ("hinge", "slide"):
            q[j.qpos_adr] = rng.uniform(lo[j.qpos_adr], hi[j.qpos_adr])
    return q
