"""The out-of-reach bounds are computed once per model *content*: a retarget works on its own
copy of the model, and on a Unitree G1 computing them again cost 1-3 s of every call."""

from __future__ import annotations

import copy

import pytest

from real_robots import G1  # a Unitree G1 when TREEIK_G1_MJCF names one
from treeik.model import RobotModel, load_model
from treeik.solvers import collision_pairs, collision_reach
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


@pytest.mark.parametrize("robot", ["humanoid", "g1"])
def test_pairs_within_reach_at_the_start_are_not_bounded_and_the_choice_is_the_same(
    monkeypatch: pytest.MonkeyPatch, robot: str
) -> None:
    """A pair measured within the detection distance at a start inside every range is within
    reach without its bound (``collision_pairs._within``): the choice, reasons and minima are
    those of bounding every pair (the humanoid's and a G1's, whose joint stops it must still
    find)."""
    if robot == "g1" and G1 is None:
        pytest.skip("TREEIK_G1_MJCF names no Unitree G1 MJCF")

    asked: list[tuple[int, int, float]] = []
    cached = collision_reach.Reach.cached_bound

    def counted(self, a, b, need, exact_to=None):  # type: ignore[no-untyped-def]
        asked.append((a, b, need))
        return cached(self, a, b, need, exact_to)

    monkeypatch.setattr(collision_reach.Reach, "cached_bound", counted)
    model = load_model("humanoid" if robot == "humanoid" else str(G1))
    settings = CollisionSettings(detection_distance=0.08)
    q = model.home_q()
    choices, reach_asks = [], []
    for shortcut in (True, False):
        monkeypatch.setattr(collision_reach, "_BOUNDS", {})
        monkeypatch.setattr(collision_pairs, "_CHOSEN", collision_pairs._CHOSEN.__class__())
        if not shortcut:
            monkeypatch.setattr(collision_pairs, "_in_ranges", lambda mj, q: False)
        asked.clear()
        c = select_pairs(model, settings, q)
        choices.append((c.pairs, c.names, c.dropped, c.minimum))
        reach_asks.append(sum(need == 0.08 for _, _, need in asked))
    assert choices[0] == choices[1]
    assert any("joint stop" in why for *_, why in choices[0][2]) or robot == "humanoid"
    assert 0 < reach_asks[0] < reach_asks[1]  # some pairs' bounds spared, not all
