"""Tests for jamrl.adversary.channel: a victim spec and a noise become act and jam."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

from jamrl.adversary.channel import open_black_box
from jamrl.victims import VictimError


def test_act_is_the_victims_choice_and_jam_the_noise(cartpole_linear_victim):
    env = gym.make("CartPole-v1")
    box = open_black_box(
        lambda: cartpole_linear_victim, "gaussian", env.observation_space, env.action_space,
        {"sigma": 2.0},
    )  # fmt: skip
    obs = np.random.default_rng(0).normal(0, 0.1, (5, 4)).astype(np.float32)
    np.testing.assert_array_equal(box.act(obs), cartpole_linear_victim.act(obs))
    noisy = box.jam(obs, np.random.default_rng(0))
    assert noisy.shape == obs.shape and noisy.dtype == obs.dtype and not np.allclose(noisy, obs)
    assert not box.jam_per_row
    assert open_black_box(
        lambda: cartpole_linear_victim, "uniform", env.observation_space, env.action_space
    ).jam_per_row


def test_fgsm_uses_the_victim_inside_jam(cartpole_linear_victim):
    env = gym.make("CartPole-v1")
    box = open_black_box(
        lambda: cartpole_linear_victim, "fgsm", env.observation_space, env.action_space
    )
    obs = np.zeros((2, 4), np.float32)
    delta = box.jam(obs, np.random.default_rng(0)) - obs
    np.testing.assert_allclose(np.abs(delta), 0.3, rtol=1e-6)


def test_spec_strings_load_victims(dqn_cartpole):
    env = gym.make("CartPole-v1")
    box = open_black_box(str(dqn_cartpole[1]), "zero", env.observation_space, env.action_space)
    assert box.act(np.zeros((3, 4), np.float32)).shape == (3,)


def test_bad_inputs(cartpole_linear_victim, ppo_pendulum):
    env = gym.make("CartPole-v1")
    spaces = (env.observation_space, env.action_space)
    with pytest.raises(KeyError, match="unknown noise"):
        open_black_box(lambda: cartpole_linear_victim, "loud", *spaces)
    with pytest.raises(VictimError, match="actions"):
        open_black_box(
            lambda: cartpole_linear_victim, "zero", env.observation_space, gym.spaces.Discrete(3)
        )
    with pytest.raises(VictimError, match="Box"):
        open_black_box(lambda: cartpole_linear_victim, "zero", gym.spaces.Discrete(2), spaces[1])
    pend = gym.make("Pendulum-v1")
    with pytest.raises(VictimError, match="discrete"):
        open_black_box(str(ppo_pendulum[1]), "fgsm", pend.observation_space, pend.action_space)
