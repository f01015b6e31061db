"""Tests for jamrl.timing.random_jamming: H frames an episode, uniformly placed."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from jamrl.timing import RandomJamming, make_timing


def schedule(t: RandomJamming, row: int, horizon: int, extra: int = 0) -> np.ndarray:
    steps = np.arange(horizon + extra)
    return np.array([t.decide(np.array([row]), np.array([s]), None)[0][0] for s in steps])


@settings(max_examples=60)
@given(frames=st.integers(0, 60), horizon=st.integers(1, 120), seed=st.integers(0, 2**32 - 1))
def test_random_jams_exactly_min_h_horizon_frames(frames, horizon, seed):
    t = RandomJamming(budget=frames)
    t.start(1, None, "q", horizon=horizon)
    t.reset(0, seed=seed)
    s = schedule(t, 0, horizon, extra=3)
    assert s[:horizon].sum() == min(frames, horizon)
    assert not s[horizon:].any()  # nothing past the horizon


def test_random_potential_is_the_attack_mask():
    t = RandomJamming(budget=4)
    t.start(2, None, "q", horizon=10)
    t.reset(0, seed=0)
    t.reset(1, seed=1)
    for s in range(10):
        attack, c = t.decide(np.arange(2), np.full(2, s), None)
        assert attack.dtype == bool
        np.testing.assert_array_equal(c, attack.astype(float))


def test_random_is_reproducible_and_seed_dependent():
    t = RandomJamming(budget=5)
    t.start(1, None, "q", horizon=100)
    runs = []
    for seed in (3, 3, 4, 5):
        t.reset(0, seed=seed)
        runs.append(schedule(t, 0, 100))
    np.testing.assert_array_equal(runs[0], runs[1])
    assert not np.array_equal(runs[0], runs[2]) and not np.array_equal(runs[2], runs[3])


def test_random_rows_are_independent():
    t = RandomJamming(budget=5)
    t.start(2, None, "q", horizon=50)
    t.reset(0, seed=0)
    before = schedule(t, 0, 50)
    t.reset(1, seed=1)
    np.testing.assert_array_equal(schedule(t, 0, 50), before)
    assert schedule(t, 1, 50).sum() == 5


def test_random_steps_are_uniform_over_the_horizon():
    frames, horizon, resets = 10, 20, 2000
    t = RandomJamming(budget=frames)
    t.start(1, None, "q", horizon=horizon)
    counts = np.zeros(horizon)
    for seed in range(resets):
        t.reset(0, seed=seed)
        counts += schedule(t, 0, horizon)
    freq = counts / resets
    # Each step is attacked with probability H / T = 0.5; sd of a frequency ~ 0.011.
    np.testing.assert_allclose(freq, frames / horizon, atol=0.05)
    assert freq[:5].mean() == pytest.approx(freq[-5:].mean(), abs=0.05)  # no early bias


def test_random_parameters():
    with pytest.raises(ValueError):
        RandomJamming(budget=-1)
    assert RandomJamming().budget == 40  # the paper's H
    assert make_timing("random").budget == 40
    assert make_timing("random", budget=7).budget == 7  # budget sets H
    assert make_timing("random", budget=None).budget == 40
    with pytest.raises(TypeError, match=r"frames.*it takes: budget"):
        make_timing("random", frames=3)  # one name for H
    with pytest.raises(TypeError, match="beta"):
        make_timing("random", beta=0.5)
    assert not make_timing("random").needs_preferences
