"""Tests for jamrl.adversary.rollout: lockstep episodes through act and jam only."""

from __future__ import annotations

import ast
import inspect

import gymnasium as gym
import numpy as np
import pytest

from jamrl.adversary import rollout as rollout_module
from jamrl.adversary.channel import open_black_box
from jamrl.adversary.policy import AdversaryArch, AdversaryPolicy
from jamrl.adversary.rollout import BlackBox, noise_rng, rollout
from jamrl.attack import AttackSpec
from jamrl.evaluate import evaluate

ENV = "CartPole-v1"


def arch(env: gym.Env, budget: int = 40, hidden: int = 8) -> AdversaryArch:
    return AdversaryArch.from_spaces(env.observation_space, env.action_space, budget, hidden)


def always(a: AdversaryArch) -> np.ndarray:
    theta = np.zeros(a.n_params)
    theta[-1] = 1.0
    return theta


def keep(obs: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    return obs


def test_rollout_knows_no_victim():
    tree = ast.parse(inspect.getsource(rollout_module))
    imported = {n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)}
    imported |= {a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
    assert not any("victims" in m or "torch" in m for m in imported if m)
    names = {n.id for n in ast.walk(tree) if isinstance(n, ast.Name)}
    names |= {n.attr for n in ast.walk(tree) if isinstance(n, ast.Attribute)}
    assert not names & {"Victim", "victim", "preferences", "torch_preferences", "q_net"}
    assert "victim" not in inspect.signature(rollout).parameters


def test_budget_counts_and_the_noisy_frames_reach_act(fixed_length_env):
    envs = [fixed_length_env(min_len=12, max_len=12) for _ in range(3)]
    a = arch(envs[0], budget=4, hidden=0)
    seen: list[np.ndarray] = []

    def act(obs: np.ndarray) -> np.ndarray:
        seen.append(obs.copy())
        return np.zeros(len(obs), int)

    box = BlackBox(act, lambda obs, rng: np.zeros_like(obs))
    thetas = np.stack([always(a), -always(a), always(a)])
    ep = rollout(envs, a, thetas, [0, 1, 2], box, budget=4, horizon=12)
    np.testing.assert_array_equal(ep.attacks, [4, 0, 4])
    np.testing.assert_array_equal(ep.lengths, [12, 12, 12])
    np.testing.assert_array_equal(ep.returns, [12.0, 12.0, 12.0])
    zeroed = np.array([[not s[i].any() for i in range(3)] for s in seen])
    np.testing.assert_array_equal(zeroed[:, 0], [True] * 4 + [False] * 8)
    assert not zeroed[:, 1].any()


def test_finished_rows_leave_the_batch(fixed_length_env):
    envs = [fixed_length_env(min_len=3, max_len=9) for _ in range(4)]
    a = arch(envs[0], hidden=0)
    sizes: list[int] = []

    def act(obs: np.ndarray) -> np.ndarray:
        sizes.append(len(obs))
        return np.ones(len(obs), int)

    ep = rollout(envs, a, np.zeros((4, a.n_params)), [5, 6, 7, 8], BlackBox(act, keep), 40, 9)
    assert sizes[0] == 4 and sizes[-1] == 1 and sorted(sizes, reverse=True) == sizes
    np.testing.assert_array_equal(ep.returns, 2.0 * ep.lengths)
    assert (ep.attacks == 0).all()


def test_rollout_needs_a_seed_and_an_env_per_row(fixed_length_env):
    env = fixed_length_env()
    a = arch(env)
    with pytest.raises(ValueError, match="one seed"):
        rollout([env], a, np.zeros((2, a.n_params)), [0, 1], BlackBox(np.asarray, keep), 40, 10)


@pytest.mark.parametrize("noise", ["zero", "uniform"])
def test_rollout_scores_as_evaluate_does(cartpole_linear_victim, noise):
    env = gym.make(ENV)
    a = arch(env)
    theta = np.random.default_rng(3).normal(0, 1, a.n_params)
    box = open_black_box(
        lambda: cartpole_linear_victim, noise, env.observation_space, env.action_space
    )
    envs = [gym.make(ENV) for _ in range(4)]
    ep = rollout(envs, a, np.tile(theta, (4, 1)), [10, 11, 12, 13], box, budget=5, horizon=500)
    spec = AttackSpec("pepg", noise, 5, params=(("adversary", AdversaryPolicy(a, theta)),))
    r = evaluate(cartpole_linear_victim, ENV, spec, episodes=4, seed=10, n_envs=2)
    np.testing.assert_array_equal(ep.returns, r.returns)
    np.testing.assert_array_equal(ep.attacks, r.attacks)
    np.testing.assert_array_equal(ep.lengths, r.lengths)


def test_noise_rng_is_the_attackers_stream():
    expected = np.random.default_rng(np.random.SeedSequence(7).spawn(2)[1]).random(3)
    np.testing.assert_array_equal(noise_rng(7).random(3), expected)
