"""A sole coming down into the skating band faster than touchdown allows
(:data:`treeik.retarget.feet.TOUCHDOWN_SPEED_MAX` against ``HOLD_SPEED_MAX``): held from
touchdown, and after lift-off; both speeds at the actor's scale; and the hop clip's skating
figure on a generated humanoid."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from test_automap import generate
from test_retarget_quality_targets import _foot_model
from treeik.model import load_model
from treeik.retarget.automap import automatic_map
from treeik.retarget.contacts import speed_factor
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


def test_a_sole_landing_faster_than_touchdown_allows_is_held_after_lift_off_only(
    tmp_path: Path,
) -> None:
    """Down from frame 10 to 39, sliding at 0.55 m/s (over TOUCHDOWN_SPEED_MAX, under
    HOLD_SPEED_MAX), coming down and rising 4 mm a frame: not held before touchdown (from frame
    10, the shift growing by the distance slid), held BAND_HOLD_S after lift-off (frames 40-41,
    in the band), then faded out."""
    assert TOUCHDOWN_SPEED_MAX < 0.55 < HOLD_SPEED_MAX
    model = _foot_model(tmp_path, visual_below=0.0)
    T, fps, v = 80, 120.0, 0.55
    t = np.arange(T)
    q = np.tile(model.qpos0, (T, 1))
    q[:, 0] = v * t / fps
    h = 0.002 + 0.004 * (np.clip(10 - t, 0, None) + np.clip(t - 39, 0, None))
    q[:, 2] = 0.1 + 0.002 + h  # the toe ball's bottom at h
    contacts = np.zeros((T, 1), dtype=bool)
    contacts[10:40] = True
    x = sole_slide(model, q, fps, ["ankle"], np.array([True]), contacts)[:, 0, 0]
    last = 39 + round(BAND_HOLD_S * fps)
    assert last == 41 and np.abs(x[:10]).max() == 0.0
    give = SLIDE_GIVE_BACK / fps  # given back a frame
    held = np.minimum((v / fps - give) * np.arange(1, last - 10 + 2), SLIDE_MAX_M - give)
    assert x[10 : last + 1] == pytest.approx(-held, abs=1e-9)
    assert x[last + 1] == pytest.approx(x[last] * (1 - smoothstep(1 / 13)), abs=1e-12)


def test_the_holds_speeds_are_at_the_actors_scale(tmp_path: Path) -> None:
    """The same foot sliding at 0.4 m/s, landing and lifting off through the band: on a robot
    at the actor's scale the frames in the band before touchdown and after lift-off are held
    (under TOUCHDOWN_SPEED_MAX and HOLD_SPEED_MAX); on one a third of its size
    (contacts.speed_factor 0.58: 0.29 and 0.35 m/s) neither is, the shift held inside the
    contact only and faded out from lift-off (before: 0.4 m/s was over the 0.25 m/s that held a
    sole after lift-off, at every scale)."""
    small = 1.0 / 3.0
    k = speed_factor(small)
    v = 0.4
    assert k * HOLD_SPEED_MAX < v < HOLD_SPEED_MAX and k * TOUCHDOWN_SPEED_MAX < v
    model = _foot_model(tmp_path, visual_below=0.0)
    T, fps = 80, 120.0
    t = np.arange(T)
    q = np.tile(model.qpos0, (T, 1))
    q[:, 0] = v * t / fps
    h = 0.002 + 0.004 * (np.clip(10 - t, 0, None) + np.clip(t - 39, 0, None))
    q[:, 2] = 0.1 + 0.002 + h  # the toe ball's bottom at h
    contacts = np.zeros((T, 1), dtype=bool)
    contacts[10:40] = True
    args = (model, q, fps, ["ankle"], np.array([True]), contacts)
    give = SLIDE_GIVE_BACK / fps
    edge = round(BAND_HOLD_S * fps)  # 2
    full = sole_slide(*args, scale=1.0)[:, 0, 0]
    held = np.minimum((v / fps - give) * np.arange(1, 30 + 2 * edge + 1), SLIDE_MAX_M - give)
    assert np.abs(full[: 10 - edge]).max() == 0.0
    assert full[10 - edge : 40 + edge] == pytest.approx(-held, abs=1e-9)
    little = sole_slide(*args, scale=small)[:, 0, 0]
    assert np.abs(little[:10]).max() == 0.0
    assert little[10:40] == pytest.approx(-held[:30], abs=1e-9)
    assert little[40] == pytest.approx(little[39] * (1 - smoothstep(1 / 13)), abs=1e-12)


#: seed → the hop clip's non-skating share its generated humanoid (random link names, free
#: root, automatic map) keeps, and its non-penetration and non-floating floors. Measured
#: 2026-12-24 before the touchdown hold and the bridged breaks, then after: 5 has mesh feet
#: (95.9 %, 96.6 %; floors 99.3 and 99.2 % both times), 6 box and sphere feet and a toe joint
#: (91.4 %, 92.9 %; 96.8-96.9 % and 99.7-99.9 %). Then the swing lift counting a foot's depth
#: once (feet.sole_lift: chatter on real robots down, e.g. H1_2 6 -> 0 frames): 5 at 95.4 %.
#: Then the hold below 0.6 m/s after lift-off at the actor's scale (feet.HOLD_SPEED_MAX):
#: 5 at 96.5 %, 6 at 95.1 %. Then a contact's edge frame floating by the figures lowered by
#: its whole share (feet.sole_lift, 2026-12-25): 5's non-floating 99.27 -> 100 % (its
#: touchdowns' first frames had stood 1-2 cm up), non-skating 96.32 % both; 6's 99.90 -> 100 %.
LEVELS = {5: (0.955, 0.99, 0.998), 6: (0.94, 0.965, 0.99)}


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
