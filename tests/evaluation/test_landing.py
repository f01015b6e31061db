"""jamrl.evaluation.landing: a rated run whose episodes end early is landed on R."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch

from jamrl import AttackSpec, evaluate
from jamrl.evaluation.landing import evaluate_landed
from jamrl.timing.rate_search import TOLERANCE
from jamrl.victims.adapt import as_victim

HORIZON = 1000


class Descent(gym.Env[np.ndarray, int]):
    """A lander's descent: the reading falls from 3 to about 0 and the episode ends early,
    after a seeded 300-600 steps, so the victim's potential is highest at the start and
    every later frame ranks low among the episode's earlier ones."""

    observation_space = gym.spaces.Box(-10.0, 10.0, (1,), np.float32)
    action_space: gym.spaces.Space[int] = gym.spaces.Discrete(2)  # type: ignore[assignment]

    def reset(self, *, seed: int | None = None, options: Any = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        self.t, self.length = 0, int(self.np_random.integers(300, 600))
        return self._obs(), {}

    def _obs(self) -> np.ndarray:
        jitter = self.np_random.uniform(0.0, 0.2)
        return np.array([3.0 * np.exp(-self.t / 100) + jitter], np.float32)

    def step(self, action: int) -> tuple[np.ndarray, float, bool, bool, dict]:
        self.t += 1
        return self._obs(), float(action), self.t >= self.length, False, {}


def make_env() -> gym.Env:
    return Descent()


@pytest.fixture(scope="module")
def victim() -> Any:
    net = torch.nn.Linear(1, 2)
    with torch.no_grad():
        net.weight.copy_(torch.tensor([[0.0], [1.0]]))
        net.bias.zero_()
    env = Descent()
    return as_victim(net, kind="q", observation_space=env.observation_space,
                     action_space=env.action_space)  # fmt: skip


def test_a_run_that_ends_early_is_landed_within_a_point(victim: Any) -> None:
    spec = AttackSpec("lin", "zero", rate=0.05)
    first = evaluate(victim, make_env, spec, episodes=6, seed=0, horizon=HORIZON)
    assert first.attack_rate < 0.05 - TOLERANCE  # the gap: frames saved, then unspent
    result, landing = evaluate_landed(victim, make_env, spec, episodes=6, seed=0, horizon=HORIZON)
    assert abs(result.attack_rate - 0.05) <= TOLERANCE
    assert landing.tries[0].share == first.attack_rate and landing.episode_rate > 0.05
    again = evaluate(victim, make_env, AttackSpec("lin", "zero", rate=landing.episode_rate),
                     episodes=6, seed=0, horizon=HORIZON)  # fmt: skip
    np.testing.assert_array_equal(again.attacks, result.attacks)  # the run kept, replayable


def test_a_run_on_its_rate_is_played_once(victim: Any) -> None:
    plays: list[str] = []

    def play(spec: AttackSpec, label: str) -> Any:
        plays.append(label)
        return evaluate(victim, make_env, spec, episodes=4, seed=0, horizon=HORIZON)

    _, landing = evaluate_landed(victim, make_env, AttackSpec("wma", "zero", rate=0.05), play)
    assert len(plays) == len(landing.tries) == 1 and landing.episode_rate == 0.05


def test_a_spec_without_a_rate_is_an_error(victim: Any) -> None:
    with pytest.raises(ValueError, match="sets no rate"):
        evaluate_landed(victim, make_env, AttackSpec("lin", "zero", beta=0.3))


class Walk(Descent):
    """MiniGrid Empty-5x5's walk for an agent that solves it: 6 steps every episode (the
    readings differ from walk to walk by their jitter)."""

    def reset(self, *, seed: int | None = None, options: Any = None) -> tuple[np.ndarray, dict]:
        obs, info = super().reset(seed=seed)
        self.length = 6
        return obs, info


def test_six_step_walks_are_landed_where_the_gate_alone_jams_almost_none(victim: Any) -> None:
    spec = AttackSpec("lin", "zero", rate=0.2)
    first = evaluate(victim, Walk, spec, episodes=12, seed=0, horizon=100)
    # the gate saves for a burst the 6 steps never reach: 2 frames of 72 (docs/rates.md)
    assert first.attack_rate == pytest.approx(2 / 72)
    result, _ = evaluate_landed(victim, Walk, spec, episodes=12, seed=0, horizon=100)
    assert result.attack_rate == pytest.approx(15 / 72) and set(result.lengths.tolist()) == {6}
    assert abs(result.attack_rate - 0.2) <= TOLERANCE  # 20.8%, as docs/rates.md quotes
    assert all(1 <= a <= 2 for a in result.attacks)  # a frame or two of every walk
