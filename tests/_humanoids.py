"""A 1.3 m humanoid MJCF with random link names, for tests that vary its ankles or its wrists
(tests/test_ankle_reach.py, tests/test_automap_wrist.py): a free pelvis box, legs of three hip
hinges, a knee and the test's ankle, a waist of two hinges under a torso box, arms of three
shoulder hinges, an elbow and the test's forearm, and a head sphere."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np


class Names:
    """Unique random names ``{prefix}NNNNNN`` drawn from ``rng``, and hinges named by them."""

    def __init__(self, rng: np.random.Generator, prefix: str) -> None:
        self.rng, self.prefix = rng, prefix
        self.used: set[str] = set()

    def __call__(self) -> str:
        while True:
            n = f"{self.prefix}{int(self.rng.integers(1_000_000)):06d}"
            if n not in self.used:
                self.used.add(n)
                return n

    def hinge(self, axis: str, lo: float, hi: float, into: list[str] | None = None) -> str:
        """A ``<joint>`` about ``axis`` with range ``[lo, hi]`` [rad]; its name appended to
        ``into`` when given."""
        n = self()
        if into is not None:
            into.append(n)
        return f'<joint name="{n}" axis="{axis}" range="{lo} {hi}"/>'


def humanoid_xml(
    model: str,
    names: Names,
    *,
    hip_y: float,
    pelvis_half_width: float,
    ankle: Callable[[], str],
    forearm: Callable[[], str],
    shoulder_yaws: list[str] | None = None,
) -> str:
    """The MJCF of model ``model``: hips ``±hip_y`` [m] apart from the pelvis's centre line, a
    pelvis box ``pelvis_half_width`` [m] to either side; ``ankle()`` is the shin's child body
    (at the shin's end, 0.34 m below the knee), ``forearm()`` what the elbow's body holds after
    its hinge (its geoms and the wrist's bodies); the shoulders' yaw hinges are named into
    ``shoulder_yaws`` when given. The names are drawn in the file's order."""
    h = names.hinge

    def leg(y: float) -> str:
        return f"""
      <body name="{names()}" pos="0 {y} -0.05">
        {h("0 1 0", -1.6, 1.0)}{h("1 0 0", -0.9, 0.9)}{h("0 0 1", -1.2, 1.2)}
        <geom type="capsule" fromto="0 0 -0.04 0 0 -0.30" size="0.05"/>
        <body name="{names()}" pos="0 0 -0.34">
          {h("0 1 0", 0.0, 2.4)}
          <geom type="capsule" fromto="0 0 -0.04 0 0 -0.30" size="0.04"/>{ankle()}
        </body>
      </body>"""

    def arm(y: float) -> str:
        out, inward = (1.5, 0.3) if y > 0 else (0.3, 1.5)  # abduction away from the body
        return f"""
        <body name="{names()}" pos="0 {y} 0.30">
          {h("0 1 0", -2.5, 2.5)}{h("1 0 0", -inward, out)}{h("0 0 1", -1.5, 1.5, shoulder_yaws)}
          <geom type="capsule" fromto="0 0 -0.03 0 0 -0.24" size="0.035"/>
          <body name="{names()}" pos="0 0 -0.27">
            {h("0 1 0", -2.4, 0.0)}{forearm()}
          </body>
        </body>"""

    return f"""<mujoco model="{model}">
  <compiler angle="radian"/>
  <worldbody>
    <body name="{names()}" pos="0 0 0.80">
      <freejoint name="{names()}"/>
      <geom type="box" size="0.08 {pelvis_half_width} 0.06"/>
      {leg(hip_y)}{leg(-hip_y)}
      <body name="{names()}" pos="0 0 0.08">
        {h("0 0 1", -0.8, 0.8)}{h("0 1 0", -0.5, 0.7)}
        <geom type="box" pos="0 0 0.18" size="0.08 0.14 0.16"/>
        {arm(0.19)}{arm(-0.19)}
        <body name="{names()}" pos="0 0 0.42">
          <geom type="sphere" pos="0 0 0.08" size="0.08"/>
        </body>
      </body>
    </body>
  </worldbody>
</mujoco>"""


def rolled_box_ankle(
    names: Names, roll: float, rolls: list[str] | None = None
) -> Callable[[], str]:
    """An ``ankle`` for :func:`humanoid_xml`: a pitch hinge, then a roll of ±``roll`` [rad]
    (its name appended to ``rolls`` when given) holding a box foot."""
    h = names.hinge

    def ankle() -> str:
        return f"""
          <body name="{names()}" pos="0 0 -0.34">
            {h("0 1 0", -0.8, 0.6)}
            <geom type="sphere" size="0.025" contype="0" conaffinity="0"/>
            <body name="{names()}" pos="0 0 0">
              {h("1 0 0", -roll, roll, rolls)}
              <geom type="box" pos="0.04 0 -0.04" size="0.11 0.045 0.02"/>
            </body>
          </body>"""

    return ankle
