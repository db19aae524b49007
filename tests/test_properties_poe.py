"""Property tests: on random MJCF trees, the POE model equals MuJoCo's FK and Jacobians.

Each example builds a new MJCF: a random tree of bodies with rotated frames, joint ``pos``
offsets, zero to three hinge/slide joints per body (some with a nonzero ``ref``) and sites with
random poses, compiles it with MuJoCo and compares at random configurations.
"""

from __future__ import annotations

import mujoco
import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from poe_vs_mujoco import worst_differences
from treeik.model import RobotModel


def _fmt(v) -> str:
    return " ".join(f"{x:.6g}" for x in v)


def random_mjcf(rng: np.random.Generator, n_bodies: int) -> str:
    """An MJCF tree with ``n_bodies`` moving bodies, each with a site."""
    children: dict[int, list[int]] = {-1: []}
    for b in range(n_bodies):
        parent = int(rng.integers(-1, b)) if b else -1
        children.setdefault(parent, []).append(b)
        children.setdefault(b, [])

    def unit() -> np.ndarray:
        v = rng.normal(size=3)
        return v / np.linalg.norm(v)

    def body_xml(b: int, depth: int) -> str:
        quat = rng.normal(size=4)
        quat /= np.linalg.norm(quat)
        parts = [f'<body name="b{b}" pos="{_fmt(rng.uniform(-0.5, 0.5, 3))}" quat="{_fmt(quat)}">']
        for j in range(int(rng.integers(0, 4))):
            kind = "slide" if rng.random() < 0.3 else "hinge"
            ref = f' ref="{rng.uniform(-0.5, 0.5):.6g}"' if rng.random() < 0.3 else ""
            parts.append(
                f'<joint name="j{b}_{j}" type="{kind}" axis="{_fmt(unit())}" '
                f'pos="{_fmt(rng.uniform(-0.2, 0.2, 3))}" range="-1.5 1.5"{ref}/>'
            )
        parts.append('<geom type="sphere" size="0.05"/>')
        squat = rng.normal(size=4)
        squat /= np.linalg.norm(squat)
        parts.append(
            f'<site name="s{b}" pos="{_fmt(rng.uniform(-0.3, 0.3, 3))}" quat="{_fmt(squat)}"/>'
        )
        parts += [body_xml(c, depth + 1) for c in children[b]]
        parts.append("</body>")
        return "\n".join(parts)

    bodies = "\n".join(body_xml(b, 0) for b in children[-1])
    return (
        '<mujoco><compiler angle="radian" autolimits="true"/>'
        f"<default><geom contype='0' conaffinity='0'/></default><worldbody>{bodies}</worldbody>"
        "</mujoco>"
    )


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2**32 - 1), n_bodies=st.integers(1, 9))
def test_random_trees_poe_equals_mujoco(seed, n_bodies):
    rng = np.random.default_rng(seed)
    model = RobotModel(mujoco.MjModel.from_xml_string(random_mjcf(rng, n_bodies)), "random")
    # Every site, body and geom, at 5 random in-limit configurations (the script's comparison).
    worst_T, worst_J = worst_differences(model, configs=5, seed=seed)
    assert worst_T < 1e-10 and worst_J < 1e-10, (worst_T, worst_J)
