"""The chest's rest alignment without a head (treeik.retarget.align): a chest keypoint whose
only children are the shoulders, its point on their line, gets the orientation targets of the
same robot with a head mapped, to a few degrees; before, the fit of its two bones along one
line turned its frame about that line as the map's 0.1 mm rounding of the points happened to
put the chest point off it (an Adam Lite's 2 µm: 175 degrees; its orientation target bent the
waist onto its stop, limb angle 9.9°, hips and chest 121 and 112 mm off their targets)."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from _humanoids import Names, humanoid_xml, rolled_box_ankle
from treeik.model import load_model
from treeik.retarget.align import align
from treeik.retarget.automap import automatic_map
from treeik.retarget.motion import load_motion
from treeik.retarget.pipeline import _with_points, retarget
from treeik.retarget.samples import sample_clip
from treeik.retarget.targets import rest_q

HOP = sample_clip("cmu_131_03_hop.bvh")
HEAD = re.compile(r'\s*<body name="\w+" pos="0 0 0.42">\s*<geom type="sphere"[^>]*/>\s*</body>')
#: [m]: the shoulders' height off 0.30 m: the map's chest point, their centre rounded to
#: 0.1 mm, 40 µm above or below their line.
OFF_LINE = (-4e-5, 4e-5)


def _models(seed: int, dz: float, tmp_path: Path) -> tuple[Path, Path]:
    """The generated humanoid with its head and without it (the same names), its shoulders
    ``dz`` [m] off their 0.30 m above the waist."""
    rng = np.random.default_rng(seed)
    names = Names(rng, "C")

    def forearm() -> str:
        return '<geom type="capsule" fromto="0 0 -0.03 0 0 -0.22" size="0.03"/>'

    xml = humanoid_xml(f"chest_{seed}", names, hip_y=0.09, pelvis_half_width=0.12,
                       ankle=rolled_box_ankle(names, 0.3), forearm=forearm)  # fmt: skip
    xml, n_arms = re.subn(r'pos="0 (-?0\.19) 0\.30"', rf'pos="0 \1 {0.30 + dz:.5f}"', xml)
    headless, n_heads = HEAD.subn("", xml)
    assert (n_arms, n_heads) == (2, 1)
    paths = tmp_path / f"head{seed}.xml", tmp_path / f"headless{seed}.xml"
    paths[0].write_text(xml)
    paths[1].write_text(headless)
    return paths


def _chest_rotations(path: Path) -> np.ndarray:
    """The chest keypoint's orientation targets over the hop clip's first 2 s."""
    model = load_model(path)
    m = automatic_map(model, "cmu")
    robot = _with_points(model, m, floating=True)
    al = align(load_motion(HOP).slice(0.0, 2.0), m, robot, rest_q(robot, m))
    assert al.rotations is not None
    i = [k.source for k in m.keypoints].index("Spine1")
    assert al.determined[i]
    return al.rotations[:, i]


@pytest.mark.parametrize("dz", OFF_LINE)
@pytest.mark.parametrize("seed", [1, 2])
def test_a_headless_chest_is_aligned_as_with_its_head(seed: int, dz: float, tmp_path: Path) -> None:
    """Within 5 degrees of the headed robot's chest targets in every frame (3.7: the head's
    bone joins the fit there, the pelvis's without it); before: 171 and 9.0 degrees off."""
    head, headless = _models(seed, dz, tmp_path)
    assert "Head" not in [k.source for k in automatic_map(load_model(headless), "cmu").keypoints]
    a, b = _chest_rotations(head), _chest_rotations(headless)
    cos = (np.einsum("tij,tij->t", a, b) - 1.0) / 2.0
    off = np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))
    assert off.max() < 5.0, off.max()


def test_a_headless_robot_tracks_its_pelvis_and_chest(tmp_path: Path) -> None:
    """Retargeted (1 s, collision off, no sole pass), the headless robot's pelvis and chest
    are as near their targets as the headed one's, within 10 mm RMS."""
    rms = []
    for path in _models(1, OFF_LINE[0], tmp_path):
        r = retarget(load_motion(HOP).slice(0.0, 1.0), load_model(path), collision=None,
                     sole_passes=0)  # fmt: skip
        err = np.linalg.norm(r.robot_points - r.keypoints, axis=-1)
        rms.append([float(np.sqrt(np.mean(err[:, r.source_names.index(n)] ** 2)))
                    for n in ("Hips", "Spine1")])  # fmt: skip
    assert np.all(np.abs(np.subtract(*rms)) < 0.010), rms
