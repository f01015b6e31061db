"""jamrl.envs.reward_floor: the least reward the rest of an episode can add."""

from __future__ import annotations

import gymnasium as gym

import jamrl  # noqa: F401  (registers the scenarios)
from jamrl.envs.reward_floor import rest_floor


def test_a_scenario_states_its_floor_and_an_unknown_wrapper_hides_it() -> None:
    assert rest_floor(gym.make("jamrl/DonkeyDiscrete-v0")) == -0.001
    assert rest_floor(gym.make("jamrl/ReacherDiscrete-v0")) == 0.0
    shaped = gym.make("jamrl/ReacherDiscrete-v0", distance_shaping=0.3)
    assert rest_floor(shaped) is None  # shaping subtracts a distance every step
    scaled = gym.wrappers.TransformReward(gym.make("jamrl/DonkeyDiscrete-v0"), lambda r: 10 * r)
    assert rest_floor(scaled) is None  # a wrapper that may change rewards: no floor
    assert rest_floor(gym.make("CartPole-v1")) is None  # a third-party env states none


def test_rl_zoo3s_time_limit_keeps_the_floor() -> None:
    """rl-zoo3, once imported, replaces Gymnasium's TimeLimit with its own, which changes only
    ``info`` (its ``gym_patches``): every env made after that still has its floor."""
    import pytest

    patches = pytest.importorskip("rl_zoo3.gym_patches")
    env = patches.PatchedTimeLimit(gym.make("jamrl/DonkeyDiscrete-v0"), max_episode_steps=50)
    assert rest_floor(env) == -0.001
