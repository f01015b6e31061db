"""Tests for jamrl.envs.snapshot: saving and restoring a whole wrapper chain."""

from __future__ import annotations

from collections import Counter
from typing import Any

import gymnasium as gym
import numpy as np
import pytest

import jamrl  # noqa: F401  (registers the scenarios)
from jamrl.envs.snapshot import (
    VERIFY_STEPS,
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


def test_rl_zoo3s_time_limit_imported_after_the_first_snapshot_is_saved() -> None:
    """rl-zoo3, once imported, puts its own TimeLimit in Gymnasium's place: an env made after
    that import, with jamrl's savers already chosen, still restores exactly."""
    snapshot_env(gym.make("CartPole-v1"))  # the known savers are chosen now
    patches = pytest.importorskip("rl_zoo3.gym_patches")
    env = patches.PatchedTimeLimit(gym.make("jamrl/Banana-v0"), max_episode_steps=8)
    env.reset(seed=3)
    env.step(0)
    snap = snapshot_env(env)
    first = [env.step(1)[1:4] for _ in range(7)]
    restore_env(env, snap)
    assert [env.step(1)[1:4] for _ in range(7)] == first  # truncated at step 8 both times


def test_an_env_whose_deep_copy_fails_is_named() -> None:
    pytest.importorskip("Box2D")
    env = gym.make("LunarLander-v3")  # its Box2D world cannot be deep-copied
    with pytest.raises(SnapshotError, match=r"LunarLander in 'LunarLander-v3'") as e:
        check_snapshotable(env)
    assert "has no snapshot()/restore() and a deep copy of it fails (TypeError" in str(e.value)
    assert "docs/oracle-any-env.md" in str(e.value) and isinstance(e.value, JamrlError)
    assert len(str(e.value).splitlines()) == 1


CALLS: Counter[tuple[int, str]] = Counter()
"""Each env's resets and steps, by id: outside the envs, which a restore puts back."""


class GlobalNoise(gym.Env[np.ndarray, int]):
    """A random walk that draws its steps from numpy's global RNG: no deep copy holds it."""

    observation_space = gym.spaces.Box(-np.inf, np.inf, (1,), np.float64)
    action_space = gym.spaces.Discrete(2)

    def __init__(self) -> None:
        self.x = np.zeros(1)

    @property
    def resets(self) -> int:
        return CALLS[id(self), "reset"]

    @property
    def steps(self) -> int:
        return CALLS[id(self), "step"]

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        CALLS[id(self), "reset"] += 1
        self.x = np.zeros(1)
        return self.x.copy(), {}

    def step(self, action: int) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        CALLS[id(self), "step"] += 1
        self.x += action + np.random.normal()  # the global generator, outside the env
        return self.x.copy(), float(self.x[0]), False, False, {}


class Seeded(GlobalNoise):
    """The same walk on the env's own ``np_random``: it replays."""

    def step(self, action: int) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        CALLS[id(self), "step"] += 1
        self.x += action + self.np_random.normal()
        return self.x.copy(), float(self.x[0]), False, False, {}


def test_an_env_drawing_from_a_global_rng_is_refused_with_what_differed() -> None:
    env = GlobalNoise()
    with pytest.raises(SnapshotError) as e:
        check_snapshotable(env)
    assert str(e.value).startswith("the oracle timing simulates ahead on the victim's env")
    assert "GlobalNoise in GlobalNoise has no snapshot()/restore() and does not replay " in (
        str(e.value)
    )
    assert "step 1's observation differed" in str(e.value)
    steps = env.steps
    with pytest.raises(SnapshotError, match="step 1's observation differed"):
        snapshot_env(env)  # the verdict is kept: not checked again
    assert env.steps == steps == 2 * VERIFY_STEPS


def test_a_replaying_env_is_checked_once_and_put_back_as_it_was() -> None:
    env, twin = Seeded(), Seeded()
    for e in (env, twin):
        e.reset(seed=5)
        e.step(1)
    check_snapshotable(env)
    assert (env.resets, env.steps) == (2, 1 + 2 * VERIFY_STEPS)  # its check: a reset, replays
    snapshot_env(env)
    check_snapshotable(env)
    assert (env.resets, env.steps) == (2, 1 + 2 * VERIFY_STEPS)  # once per env
    mine, theirs = _replay(env, np.ones(5)), _replay(twin, np.ones(5))
    assert [(o.tolist(), *r) for o, *r in mine] == [(o.tolist(), *r) for o, *r in theirs]
    assert env.np_random_seed == 5


def test_the_generic_saver_replays_highway_bit_for_bit() -> None:
    pytest.importorskip("highway_env")
    import highway_env  # noqa: F401  (registers highway-v0)

    config = {"vehicles_count": 5, "duration": 20, "simulation_frequency": 5}
    env = gym.make("highway-v0", config=config)  # no snapshot()/restore() of its own
    env.reset(seed=1)
    actions = np.random.default_rng(0).integers(0, 5, 6)
    _replay(env, actions[:2])
    snap = snapshot_env(env)
    assert "road" in snap.layers[-1]  # the base env's attributes, deep-copied
    first = _replay(env, actions)
    env.reset(seed=2)  # elsewhere entirely
    for _ in range(2):  # a snapshot can be restored more than once
        restore_env(env, snap)
        again = _replay(env, actions)
        assert len(again) == len(first) == len(actions)
        for a, b in zip(first, again, strict=True):
            assert a[0].tobytes() == b[0].tobytes() and a[1:] == b[1:]


def test_jamrls_scenarios_and_cartpole_are_never_deep_copied(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    import jamrl.envs.snapshot as snapshot

    def refuse(*args: object) -> None:
        raise AssertionError("deep-copied")

    monkeypatch.setattr(snapshot, "_copy_out", refuse)
    monkeypatch.setattr(snapshot, "_copy_in", refuse)
    for env_id in ("jamrl/Banana-v0", "jamrl/DonkeyDiscrete-v0", "jamrl/Reacher-v0",
                   "CartPole-v1"):  # fmt: skip
        env = gym.make(env_id)
        env.reset(seed=0)
        check_snapshotable(env)
        restore_env(env, snapshot_env(env))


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
