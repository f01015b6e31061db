"""Tests for jamrl.timing.episode_plans: the oracle's whole-episode plans, side by side."""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
import numpy as np
import pytest

import jamrl  # noqa: F401  (registers the scenarios)
from jamrl.envs.snapshot import restore_env, snapshot_env
from jamrl.timing.episode_plans import Opening, _bars, best_opening, play_clean
from jamrl.victims.load import load_victim


def donkey(steps: int = 80) -> tuple[gym.Env[Any, Any], np.ndarray, Any]:
    env = gym.make("jamrl/DonkeyDiscrete-v0", max_episode_steps=steps)
    obs, _ = env.reset(seed=2021)
    return env, np.asarray(obs), load_victim("zoo:donkey-dqn")


def test_a_plan_covers_its_span_from_its_start_while_budget_lasts() -> None:
    burst, rest = Opening(3, 2), Opening(3, None)
    assert [burst.covers(t, 1) for t in range(7)] == [False] * 3 + [True] * 2 + [False] * 2
    assert rest.covers(100, 1) and not rest.covers(100, 0)


def test_a_clean_episode_cut_short_plays_on_to_the_same_end() -> None:
    env, obs, v = donkey()
    here = snapshot_env(env)
    act = lambda x: v.act(x[None])[0]  # noqa: E731
    whole = play_clean(env, obs, act, 80)
    restore_env(env, here)
    cut = play_clean(env, obs, act, 80, enough=lambda totals: len(totals) == 10)
    assert cut.length == 10 and not cut.ended and cut.resume is not None
    assert whole.ended and whole.length > 10
    on = play_clean(env, obs, act, 80, clean=cut)
    assert on.ended and on.totals == whole.totals
    for a, b in zip(on.readings, whole.readings, strict=True):
        np.testing.assert_array_equal(a, b)


def test_the_bars_are_what_the_plain_search_could_still_need() -> None:
    """With no plan played yet each bar is ``top - threshold``; a plan's return lowers the
    bars of the plans after it only (to it plus the threshold, at most)."""
    assert _bars([None, None], 5.0, 1.0) == [4.0, 4.0]
    assert _bars([2.0, None, math.inf, None], 5.0, 1.0) == [4.0, 2.0, 2.0, 2.0]
    assert _bars([None, 7.0, None], 5.0, 0.0) == [5.0, 5.0, 5.0]


@pytest.mark.parametrize("floor", [-0.001, None])
def test_the_clean_episode_stops_once_only_the_first_start_can_win(floor: Any) -> None:
    """With a floor on the rest of the reward, a lookahead that already crashed the car
    (a low ``top``) leaves only the plans from step 0: the clean episode stops at (c + 1) P
    steps; without a floor it is played to its end."""
    env, obs, v = donkey(400)
    lengths: list[int] = []

    def act(x: np.ndarray) -> Any:
        lengths.append(1)
        return v.act(x[None])[0]

    def act_many(xs: Any, jams: Any) -> list[Any]:
        return [v.act(x[None])[0] for x in xs]  # jams ignored: every plan plays the clean run

    best_opening(env, obs, act, act_many, left=5, plans=4, horizon=400, top=0.0,
                 threshold=0.0, floor=floor)  # fmt: skip
    assert (len(lengths) < 40) == (floor is not None)


def test_no_plan_is_chosen_that_does_not_beat_the_lookahead_by_the_threshold() -> None:
    env, obs, v = donkey()
    act = lambda x: v.act(x[None])[0]  # noqa: E731

    def many(xs: Any, jams: Any) -> list[Any]:
        return [act(np.zeros_like(x) if j else x) for x, j in zip(xs, jams, strict=True)]

    kw = {"left": 20, "plans": 4, "horizon": 80, "floor": -0.001}
    assert best_opening(env, obs, act, many, top=-math.inf, threshold=0.0, **kw) is None
    assert best_opening(env, obs, act, many, top=0.0, threshold=math.inf, **kw) is None
    here = snapshot_env(env)
    best = best_opening(env, obs, act, many, top=math.inf, threshold=0.0, **kw)
    assert best is not None and best.start == 0 and math.isfinite(best.loss_per_frame)
    restore_env(env, here)
