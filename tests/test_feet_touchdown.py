"""A sole coming down into the skating band faster than it may leave it
(:data:`treeik.retarget.feet.TOUCHDOWN_SPEED_MAX` against ``HOLD_SPEED_MAX``): held from the
band before touchdown, released at lift-off; and the hop clip's skating figure on a generated
humanoid."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from test_automap import generate
from test_retarget_quality_targets import _foot_model
from treeik.model import load_model
from treeik.retarget.automap import automatic_map
from treeik.retarget.feet import (
    BAND_HOLD_S,
    HOLD_SPEED_MAX,
    SLIDE_GIVE_BACK,
    SLIDE_MAX_M,
    TOUCHDOWN_SPEED_MAX,
    sole_slide,
)
from treeik.retarget.motion import load_motion
from treeik.retarget.pipeline import retarget
from treeik.retarget.samples import sample_clip
from treeik.trajectories import smoothstep


def test_a_sole_landing_faster_than_it_may_lift_off_is_held_before_touchdown_only(
    tmp_path: Path,
) -> None:
    """Down from frame 10 to 39, sliding at 1.6 HOLD_SPEED_MAX (0.4 m/s, under
    TOUCHDOWN_SPEED_MAX), coming down and rising 4 mm a frame: held from frame 8 (BAND_HOLD_S
    before touchdown, in the band), the shift growing by the distance slid (before: from
    touchdown only, the sole skimming into it at 0.4 m/s); after lift-off the shift fades out
    at once (a foot pulled back while leaving reverses its knee)."""
    assert 1.6 * HOLD_SPEED_MAX < TOUCHDOWN_SPEED_MAX
    model = _foot_model(tmp_path, visual_below=0.0)
    T, fps, v = 80, 120.0, 1.6 * HOLD_SPEED_MAX
    t = np.arange(T)
    q = np.tile(model.qpos0, (T, 1))
    q[:, 0] = v * t / fps
    h = 0.002 + 0.004 * (np.clip(10 - t, 0, None) + np.clip(t - 39, 0, None))
    q[:, 2] = 0.1 + 0.002 + h  # the toe ball's bottom at h
    contacts = np.zeros((T, 1), dtype=bool)
    contacts[10:40] = True
    x = sole_slide(model, q, fps, ["ankle"], np.array([True]), contacts)[:, 0, 0]
    first = 10 - round(BAND_HOLD_S * fps)
    assert first == 8 and np.abs(x[:first]).max() == 0.0
    give = SLIDE_GIVE_BACK / fps  # given back a frame
    held = np.minimum((v / fps - give) * np.arange(1, 40 - first + 1), SLIDE_MAX_M - give)
    assert x[first:40] == pytest.approx(-held, abs=1e-9)
    assert x[40] == pytest.approx(x[39] * (1 - smoothstep(1 / 13)), abs=1e-12)


#: seed → the hop clip's non-skating share its generated humanoid (random link names, free
#: root, automatic map) keeps, and its non-penetration and non-floating floors. Measured
#: 2026-12-24 before the touchdown hold and the bridged breaks, then after: 5 has mesh feet
#: (95.9 %, 96.6 %; floors 99.3 and 99.2 % both times), 6 box and sphere feet and a toe joint
#: (91.4 %, 92.9 %; 96.8-96.9 % and 99.7-99.9 %). Then the swing lift counting a foot's depth
#: once (feet.sole_lift: chatter on real robots down, e.g. H1_2 6 -> 0 frames): 5 at 95.4 %.
LEVELS = {5: (0.95, 0.99, 0.99), 6: (0.924, 0.965, 0.99)}


@pytest.mark.parametrize("seed", sorted(LEVELS))
def test_the_hop_clip_on_a_generated_humanoid_keeps_its_feet_from_skating(
    tmp_path: Path, seed: int
) -> None:
    """The whole hop clip on a generated humanoid with box or mesh feet: the share of its
    near-floor foot-frames that move slower than 10 cm/s, the other floor figures kept."""
    gen = generate(seed, free=True)
    assert {"box foot", "mesh foot"} & gen.features
    path = tmp_path / f"gen{seed}.xml"
    path.write_text(gen.xml)
    model = load_model(path)
    clip = load_motion(sample_clip("cmu_131_03_hop.bvh"))
    x = retarget(clip, model, automatic_map(model, "cmu")).metrics
    skating, penetration, floating = LEVELS[seed]
    assert x["foot_near_floor_frames"] > 1000  # the feet are judged
    assert x["nonskating_share"] >= skating
    assert x["nonpenetration_share"] >= penetration and x["nonfloating_share"] >= floating
    assert x["limit_violations"] == 0
