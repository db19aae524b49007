"""The out-of-reach bounds are computed once per model *content*: a retarget works on its own
copy of the model, and on a Unitree G1 computing them again cost 1-3 s of every call."""

from __future__ import annotations

import copy

import pytest

from treeik.model import RobotModel, load_model
from treeik.solvers import collision_reach
from treeik.solvers.collision import CollisionSettings, select_pairs


def test_bounds_are_kept_for_a_copy_of_the_model_and_recomputed_for_another(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    calls = []
    sampled = collision_reach.Reach._sampled

    def counted(self, *args):  # type: ignore[no-untyped-def]
        calls.append(args[:2])
        return sampled(self, *args)

    monkeypatch.setattr(collision_reach.Reach, "_sampled", counted)
    monkeypatch.setattr(collision_reach, "_BOUNDS", {})  # what earlier tests computed
    model = load_model("humanoid")
    settings = CollisionSettings(detection_distance=0.08)
    first = select_pairs(model, settings, model.home_q())
    computed = len(calls)
    assert computed > 0 and len(first.pairs) == 99
    twin = RobotModel(copy.deepcopy(model.mj), name="twin")
    again = select_pairs(twin, settings, twin.home_q())
    assert len(calls) == computed  # the same content: nothing sampled again
    assert again.pairs == first.pairs and again.dropped == first.dropped
    other = copy.deepcopy(model.mj)
    other.jnt_range[other.jnt_range[:, 1] > 0, 1] *= 0.5  # other joint ranges: other bounds
    select_pairs(RobotModel(other, name="other"), settings, model.home_q())
    assert len(calls) > computed
