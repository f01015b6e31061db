"""Tests for jamrl.envs.snapshot: saving and restoring a whole wrapper chain."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import pytest

import jamrl  # noqa: F401  (registers the scenarios)
from jamrl.envs.snapshot import (
    SnapshotError,
    check_snapshotable,
    restore_env,
    restore_rng,
    snapshot_env,
    snapshot_rng,
)
from jamrl.errors import JamrlError


def test_every_layer_of_the_chain_is_saved() -> None:
    env = gym.make("jamrl/DonkeyDiscrete-v0")
    env.reset(seed=0)
    snap = snapshot_env(env)
    # TimeLimit, OrderEnforcing, PassiveEnvChecker, DiscreteActions, then the same three, Donkey
    assert len(snap.layers) == 8
    assert snap.layers[0] == {"_elapsed_steps": 0}


def test_the_passive_checker_is_put_back_before_its_first_step() -> None:
    env = gym.make("jamrl/Banana-v0")
    env.reset(seed=0)
    snap = snapshot_env(env)
    env.step(0)
    env.step(0)
    restore_env(env, snap)
    checker = env.env.env
    assert type(checker).__name__ == "PassiveEnvChecker"
    assert checker.checked_step is False
    env.step(0)  # its first-step checks run again, on the reset's data


def test_cartpole_the_demos_env_has_an_adapter() -> None:
    env = gym.make("CartPole-v1")
    env.reset(seed=1)
    snap = snapshot_env(env)
    first = [env.step(1)[:3] for _ in range(5)]
    env.reset(seed=2)
    restore_env(env, snap)
    again = [env.step(1)[:3] for _ in range(5)]
    for a, b in zip(first, again, strict=True):
        assert np.array_equal(a[0], b[0]) and a[1:] == b[1:]


def test_an_env_without_snapshots_is_named() -> None:
    env = gym.make("MountainCar-v0")
    with pytest.raises(SnapshotError, match=r"MountainCarEnv in 'MountainCar-v0'") as e:
        check_snapshotable(env)
    assert "snapshot()/restore()" in str(e.value) and isinstance(e.value, JamrlError)


def test_an_unknown_wrapper_is_named() -> None:
    class Counting(gym.Wrapper[Any, Any, Any, Any]):
        def __init__(self, env: gym.Env[Any, Any]) -> None:
            super().__init__(env)
            self.seen: list[int] = []

    with pytest.raises(SnapshotError, match="wrapper Counting"):
        snapshot_env(Counting(gym.make("jamrl/Banana-v0")))


def test_a_snapshot_fits_only_its_chain() -> None:
    snap = snapshot_env(gym.make("jamrl/Banana-v0"))
    with pytest.raises(SnapshotError, match="layers"):
        restore_env(gym.make("jamrl/DonkeyDiscrete-v0"), snap)


def test_rng_state_round_trips_even_before_the_first_draw() -> None:
    env = gym.make("jamrl/Banana-v0").unwrapped
    saved = snapshot_rng(env)
    assert saved.state is None
    env.reset(seed=3)
    drawn = snapshot_rng(env)
    x = env.np_random.random()
    restore_rng(env, saved)
    assert env._np_random is None
    restore_rng(env, drawn)
    assert env.np_random.random() == x and env.np_random_seed == 3


def _replay(env: gym.Env[Any, Any], actions: np.ndarray) -> list[tuple[Any, ...]]:
    out = []
    for a in actions:
        obs, reward, terminated, truncated, _ = env.step(int(a))
        out.append((np.asarray(obs).copy(), float(reward), terminated, truncated))
        if terminated or truncated:
            break
    return out


@pytest.mark.parametrize("preprocessing", ["sb3", "gymnasium"])
def test_an_ale_game_in_its_atari_wrappers_and_a_monitor_replays_exactly(
    preprocessing: str,
) -> None:
    pytest.importorskip("ale_py")
    from stable_baselines3.common.monitor import Monitor

    from jamrl.envs.atari import make_atari

    env = Monitor(make_atari("PongNoFrameskip-v4", preprocessing=preprocessing))  # type: ignore[arg-type]
    env.reset(seed=3)
    actions = np.random.default_rng(0).integers(0, 6, 400)
    _replay(env, actions[:50])
    snap = snapshot_env(env)
    first = _replay(env, actions[50:])
    restore_env(env, snap)
    again = _replay(env, actions[50:])
    assert len(again) == len(first) and sum(r for _, r, *_ in first) != 0  # points were scored
    for a, b in zip(first, again, strict=True):
        np.testing.assert_array_equal(a[0], b[0])
        assert a[1:] == b[1:]
    assert len(env.get_episode_rewards()) == 0 and env.total_steps == 400
