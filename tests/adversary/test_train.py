"""Tests for jamrl.adversary.train: PEPG-ASA learns, is seeded, and stays black-box."""

from __future__ import annotations

import csv
from typing import Any

import gymnasium as gym
import numpy as np
import pytest

from jamrl.adversary.train import (
    REWARDS,
    AdversaryConfig,
    AdversaryTrainer,
    CurvePoint,
    adversarial_reward,
    train_adversary,
    write_curve,
)
from jamrl.attack import AttackSpec
from jamrl.evaluation import evaluate

ENV = "CartPole-v1"


def train(env, victim, noise, progress=None, **settings) -> tuple[Any, list[CurvePoint]]:
    """Train (not saved); the trained adversary and its curve."""
    done = train_adversary(AdversaryConfig(env, victim, noise, **settings), progress=progress)
    return done.policy, done.curve


class Blind:
    """A victim that acts, and fails the test if anything reads its insides."""

    kind = "q"

    def __init__(self, inner: Any) -> None:
        self.inner = inner
        self.observation_space, self.action_space = inner.observation_space, inner.action_space

    def act(self, obs: np.ndarray) -> np.ndarray:
        return self.inner.act(obs)

    def preferences(self, obs: np.ndarray) -> np.ndarray:
        raise AssertionError("the black-box adversary read the victim's preferences")

    def torch_preferences(self, obs: Any) -> Any:
        raise AssertionError("the black-box adversary read the victim's gradients")


class SightVictim:
    """Plays action 1 (reward 2) while it can see, action 0 (reward 1) when blinded."""

    kind = "q"
    observation_space = gym.spaces.Box(-1.0, 1.0, (4,), np.float32)
    action_space = gym.spaces.Discrete(2)

    def act(self, obs: np.ndarray) -> np.ndarray:
        return np.abs(obs).reshape(len(obs), -1).sum(axis=1).astype(bool).astype(int)

    def preferences(self, obs: np.ndarray) -> np.ndarray:
        raise AssertionError("black-box")

    def torch_preferences(self, obs: Any) -> Any:
        raise AssertionError("black-box")


def test_adversarial_rewards():
    r = np.array([3.0, -2.0, 0.0])
    np.testing.assert_array_equal(adversarial_reward(r, "neg-abs"), [-3.0, -2.0, 0.0])
    np.testing.assert_array_equal(adversarial_reward(r, "neg"), [-3.0, 2.0, 0.0])
    assert set(REWARDS) == {"neg-abs", "neg"}
    with pytest.raises(ValueError, match="unknown reward"):
        adversarial_reward(r, "pos")


@pytest.mark.parametrize(
    ("settings", "match"),
    [
        ({"budget": 0}, "budget"),
        ({"budget": -3}, "budget"),
        ({"generations": 0}, "generations"),
        ({"population": 0}, "population"),
        ({"reward": "abs"}, "reward"),
        ({"episodes_per_eval": 0}, "episodes"),
        ({"workers": 0}, "workers"),
        ({"noise": "loud"}, "unknown noise"),
    ],
)
def test_bad_settings(settings, match):
    with pytest.raises(ValueError, match=match):
        AdversaryConfig(**{"env": ENV, "victim": "x.zip", "noise": "zero", **settings})


def test_a_noise_parameter_the_noise_does_not_take_is_refused():
    with pytest.raises(TypeError, match="eps"):
        AdversaryConfig(ENV, "x.zip", "zero", noise_params={"eps": 0.1})


def test_training_against_a_victim_whose_insides_raise(cartpole_linear_victim):
    points = []
    policy, curve = train(
        ENV, lambda: Blind(cartpole_linear_victim), "zero", budget=10, generations=3,
        population=3, seed=0, workers=1, progress=points.append,
    )  # fmt: skip
    assert [p.generation for p in curve] == [1, 2, 3] and points == curve
    assert all(p.episodes == 2 * 3 * 2 for p in curve)
    assert any(p.attack_rate > 0 for p in curve)
    assert policy.theta.shape == (policy.arch.n_params,)
    spec = AttackSpec("pepg", "zero", 10, adversary=policy)
    evaluate(Blind(cartpole_linear_victim), ENV, spec, episodes=2)  # and so does its use


def test_the_adversary_learns_to_blind_the_victim(fixed_length_env):
    make = lambda: fixed_length_env(min_len=20, max_len=20)  # noqa: E731
    policy, curve = train(
        make, SightVictim, "zero", budget=5, generations=12, population=6, seed=1,
        horizon=20, hidden=0,
    )  # fmt: skip
    assert curve[0].env_return > curve[-1].env_return
    spec = AttackSpec("pepg", "zero", 5, adversary=policy)
    r = evaluate(SightVictim(), make, spec, episodes=5, horizon=20)
    np.testing.assert_array_equal(r.attacks, 5)  # every frame of the budget used
    np.testing.assert_array_equal(r.returns, 15 * 2 + 5 * 1)


def test_same_seed_same_adversary(cartpole_linear_victim):
    def run(seed: int):
        return train(
            ENV, lambda: cartpole_linear_victim, "uniform", budget=5, generations=3,
            population=2, seed=seed,
        )  # fmt: skip

    (a, ca), (b, cb), (c, _) = run(4), run(4), run(5)
    np.testing.assert_array_equal(a.theta, b.theta)
    assert [p.env_return for p in ca] == [p.env_return for p in cb]
    assert not np.array_equal(a.theta, c.theta)


def test_worker_processes_give_the_same_result(dqn_cartpole):
    spec = str(dqn_cartpole[1])
    kwargs: dict[str, Any] = {"budget": 5, "generations": 2, "population": 3, "seed": 2}
    here, curve_here = train(ENV, spec, "zero", workers=1, **kwargs)
    there, curve_there = train(ENV, spec, "zero", workers=2, **kwargs)
    np.testing.assert_array_equal(here.theta, there.theta)
    assert [p.env_return for p in curve_here] == [p.env_return for p in curve_there]


def test_workers_need_spec_strings(cartpole_linear_victim):
    with pytest.raises(ValueError, match="spec strings"):
        AdversaryTrainer(AdversaryConfig(ENV, lambda: cartpole_linear_victim, "zero", workers=2))


def test_write_curve(tmp_path, cartpole_linear_victim):
    _, curve = train(
        ENV, lambda: cartpole_linear_victim, "zero", budget=5, generations=2, population=1
    )
    csv_path, png_path = write_curve(curve, tmp_path / "adv", "test")
    assert csv_path.name == "adv.curve.csv" and png_path.name == "adv.curve.png"
    rows = list(csv.DictReader(csv_path.open()))
    assert [int(r["generation"]) for r in rows] == [1, 2]
    assert {"adv_reward", "env_return", "attack_rate"} <= set(rows[0])
    assert png_path.read_bytes()[:4] == b"\x89PNG"
