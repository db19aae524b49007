"""Contact detection over whole arrays (issue 24 item 2) gives the flags of the frame-by-frame
hysteresis it replaced: on hand-made feet whose contacts are known, and on random walks against
that state machine written out here as the reference."""

from __future__ import annotations

import numpy as np

from treeik.retarget.contacts import ContactSettings, detect


def _frame_by_frame(positions: np.ndarray, heights: np.ndarray, fps: float,
                    s: ContactSettings) -> np.ndarray:  # fmt: skip
    """The module docstring's rules, one frame at a time (the code before it was vectorised);
    the bridging and minimum length by :func:`_bridged_then_kept`'s formulation."""
    T, C, _ = positions.shape
    speed = (
        np.linalg.norm(np.gradient(positions, 1.0 / fps, axis=0), axis=-1)
        if T > 1
        else np.zeros((T, C))
    )
    on = np.zeros((T, C), dtype=bool)
    for c in range(C):
        state, down = False, positions[0, c, :2]
        for t in range(T):
            xy, above = positions[t, c, :2], positions[t, c, 2] - heights[c]
            if state:
                state = not (
                    above > s.height_off
                    or speed[t, c] > s.speed_off
                    or np.linalg.norm(xy - down) > s.drift_off
                )
            elif above < s.height_on and speed[t, c] < s.speed_on:
                state, down = True, xy
            on[t, c] = state
        on[:, c] = _bridged_then_kept(on[:, c], s.bridge_frames, s.min_frames)
    return on


def _bridged_then_kept(on: np.ndarray, bridge: int, min_frames: int) -> np.ndarray:
    """Bridging and the minimum length, per frame from the nearest flags either side (not run
    by run as contacts.py does): a frame out of contact is bridged when contacts lie on both
    sides and the frames between them number at most ``bridge``; a frame in contact is kept
    when the frames between the nearest ones out of contact number at least ``min_frames``."""
    T = on.shape[0]
    idx = np.arange(T)

    def nearest(flags: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        before = np.maximum.accumulate(np.where(flags, idx, -1))  # at or before each frame
        after = np.minimum.accumulate(np.where(flags, idx, T)[::-1])[::-1]  # at or after
        return before, after

    before, after = nearest(on)
    bridged = on | ((before >= 0) & (after < T) & (after - before - 1 <= bridge))
    before, after = nearest(~bridged)
    return bridged & (after - before - 1 >= min_frames)


def test_hand_made_feet_have_their_known_contacts() -> None:
    """Foot 0 stands, jumps up 10 cm for 30 frames, lands; foot 1 slides 15 cm/s on the floor
    (a new touchdown each 2 cm of drift, the 1-frame breaks bridged); foot 2 stays up."""
    fps, T = 100.0, 100
    pos = np.zeros((T, 3, 3))
    pos[30:60, 0, 2] = 0.10
    pos[:, 1, 0] = 0.0015 * np.arange(T)
    pos[:, 2, 2] = 0.2
    on = detect(pos, np.zeros(3), fps, ContactSettings())
    # The jump's 5 m/s central differences at frames 29-30 and 59-60: out of contact from 29,
    # back at 61 (the first frame slow and low again).
    expect0 = np.zeros(T, dtype=bool)
    expect0[:29] = expect0[61:] = True
    assert on[:, 0].tolist() == expect0.tolist()
    # Drift past 2 cm after 14 frames (0.021 m), re-entry the next frame, the break bridged.
    assert on[:, 1].all()
    without_bridge = detect(pos, np.zeros(3), fps, ContactSettings(bridge_frames=0))[:, 1]
    assert np.flatnonzero(~without_bridge).tolist() == [14, 29, 44, 59, 74, 89]
    assert not on[:, 2].any()


def test_detection_equals_the_frame_by_frame_rules_on_random_walks() -> None:
    rng = np.random.default_rng(7)
    settings = [ContactSettings(), ContactSettings(bridge_frames=0, min_frames=1),
                ContactSettings(drift_off=0.005, min_frames=5)]  # fmt: skip
    contact_frames = 0
    for k in range(120):
        T, C = int(rng.integers(1, 700)), int(rng.integers(1, 5))
        pos = np.cumsum(rng.normal(scale=[0.004, 0.004, 0.006], size=(T, C, 3)), axis=0)
        pos[..., 2] = np.abs(pos[..., 2]) * rng.uniform(0.2, 3.0)
        heights = rng.uniform(0.0, 0.02, C)
        fps = float(rng.choice([30.0, 60.0, 120.0]))
        s = settings[k % len(settings)]
        got = detect(pos, heights, fps, s)
        assert np.array_equal(got, _frame_by_frame(pos, heights, fps, s)), (k, T, C)
        contact_frames += int(got.sum())
    assert contact_frames > 10_000  # the walks do touch down (and lift off)


def test_long_contacts_past_the_search_windows() -> None:
    """A contact of 5,000 frames and one that never ends: the doubling search windows (64,
    128, ... frames) find the lift-off exactly and run to the clip's end."""
    T = 9_000
    pos = np.zeros((T, 2, 3))
    pos[5_000:5_010, 0, 2] = 0.2
    on = detect(pos, np.zeros(2), 120.0, ContactSettings())
    assert np.array_equal(on, _frame_by_frame(pos, np.zeros(2), 120.0, ContactSettings()))
    assert on[:4_999, 0].all() and not on[4_999:5_011, 0].any() and on[5_011:, 0].all()
    assert on[:, 1].all()
