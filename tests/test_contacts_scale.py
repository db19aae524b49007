"""Contact speeds at the actor's scale (issue 23 item 3): a clip scaled onto a small robot keeps
the actor's timing, so its feet move at the clip's scale times the actor's speed; the detection
scales its speed thresholds by the square root of that scale (``contacts.speed_factor``) and
finds contacts nearer the actor's."""

from __future__ import annotations

import math

import numpy as np
import pytest

from treeik.errors import TreeikError
from treeik.retarget.contacts import ContactSettings, detect, speed_factor
from treeik.retarget.synth import make_clip


def _feet(motion: str) -> tuple[np.ndarray, np.ndarray, float]:
    """The synthetic actor's foot joints ``(T, 2, 3)``, its exact planted flags ``(T, 2)``
    and the frame rate."""
    clip = make_clip(motion, "cmu", duration=6.0)
    names = list(clip.motion.joint_names)
    cols = [names.index("LeftFoot"), names.index("RightFoot")]
    truth = np.stack([clip.contacts["LeftFoot"], clip.contacts["RightFoot"]], axis=1)
    return clip.motion.positions[:, cols], truth, clip.motion.fps


@pytest.mark.parametrize("motion", ["walk", "turn"])
@pytest.mark.parametrize("k", [0.33, 0.55])
def test_a_small_robots_contacts_are_nearer_the_actors(motion: str, k: float) -> None:
    """The actor's feet scaled by ``k`` (ToddlerBot's and Hi's clip scales). At the actor's
    own scale 98.6 % of the foot-frames agree with the synthetic clip's exact contacts. Scaled,
    with the speeds unscaled the feet stay down 80 (k 0.55) to 189 (k 0.33) foot-frames while
    the actor's foot moves (86.9-94.4 % agree); with them times ``sqrt(k)`` 56-80 (94.4-96.1 %
    agree). Measured 24 Dec 2026."""
    pos, truth, fps = _feet(motion)
    h = np.percentile(pos[..., 2], 5.0, axis=0)  # the stance level: planted heights
    actor = detect(pos, h, fps, ContactSettings())
    assert (actor == truth).mean() > 0.98
    ruled = detect(k * pos, k * h, fps, ContactSettings(), scale=k)
    unscaled = detect(k * pos, k * h, fps, ContactSettings(scale_speeds=False), scale=k)
    agree, agree_before = (ruled == truth).mean(), (unscaled == truth).mean()
    assert agree > 0.94 and agree > agree_before + 0.008
    early, early_before = (ruled & ~truth).sum(), (unscaled & ~truth).sum()
    assert early <= 0.85 * early_before
    assert (~ruled & truth).sum() <= 1  # and no stance lost


def test_scale_one_and_user_speeds_mean_what_they_say() -> None:
    """At scale 1 the rule changes nothing, nor above (a robot larger than the actor); user
    speeds are at the actor's scale (times ``sqrt(scale)``) unless ``scale_speeds`` is off,
    then at the robot's, as set."""
    pos, _, fps = _feet("walk")
    h = np.percentile(pos[..., 2], 5.0, axis=0)
    s = ContactSettings(speed_on=0.2, speed_off=0.5)
    assert detect(pos, h, fps, s, scale=1.0).tolist() == detect(pos, h, fps, s).tolist()
    assert detect(pos, h, fps, s, scale=1.2).tolist() == detect(pos, h, fps, s).tolist()
    assert speed_factor(0.25) == 0.5 and speed_factor(1.5) == 1.0
    k = 0.4
    scaled = detect(k * pos, k * h, fps, s, scale=k)
    r = math.sqrt(k)
    at_robot = ContactSettings(speed_on=0.2 * r, speed_off=0.5 * r, scale_speeds=False)
    assert scaled.tolist() == detect(k * pos, k * h, fps, at_robot, scale=k).tolist()


@pytest.mark.parametrize("scale", [0.0, -1.0, float("nan"), float("inf"), True])
def test_a_bad_scale_is_one_error(scale: float) -> None:
    with pytest.raises(TreeikError, match="contact scale must be a number > 0"):
        detect(np.zeros((5, 1, 3)), np.zeros(1), 100.0, ContactSettings(), scale=scale)


def test_scale_speeds_must_be_a_bool() -> None:
    with pytest.raises(TreeikError, match="scale_speeds must be true or false"):
        ContactSettings(scale_speeds=1)  # type: ignore[arg-type]
