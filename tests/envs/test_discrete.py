"""Tests for jamrl.envs.discrete: discrete action tables over continuous scenarios."""

from __future__ import annotations

import warnings
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import jamrl  # noqa: F401  (registers the scenarios)
from jamrl.envs.discrete import (
    DONKEY_STEERING,
    REACHER_ACTIONS,
    DiscreteActions,
    donkey_discrete_reference,
    make_donkey_discrete,
    make_reacher_discrete,
    nearest_action,
    reacher_discrete_reference,
)


class Recorder(gym.Env[np.ndarray, np.ndarray]):
    """A one-float environment that records the actions it receives."""

    def __init__(self, shape: tuple[int, ...] = (2,)) -> None:
        self.observation_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape, np.float32)
        self.received: list[np.ndarray] = []
        self.secret = "inner only"

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        return np.zeros(1, np.float32), {}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        self.received.append(np.array(action))
        return np.zeros(1, np.float32), float(np.sum(action)), False, False, {}


def test_reacher_table_is_the_full_ternary_grid() -> None:
    assert REACHER_ACTIONS.shape == (81, 4)
    assert REACHER_ACTIONS.dtype == np.float32
    assert len({tuple(r) for r in REACHER_ACTIONS}) == 81
    assert set(np.unique(REACHER_ACTIONS)) == {-1.0, 0.0, 1.0}
    np.testing.assert_array_equal(REACHER_ACTIONS[40], np.zeros(4))
    np.testing.assert_array_equal(REACHER_ACTIONS[0], -np.ones(4))
    np.testing.assert_array_equal(REACHER_ACTIONS[80], np.ones(4))
    np.testing.assert_array_equal(REACHER_ACTIONS[1], [-1, -1, -1, 0])  # last joint fastest


def test_donkey_table_is_evenly_spaced() -> None:
    assert DONKEY_STEERING.shape == (9, 1)
    np.testing.assert_allclose(DONKEY_STEERING[:, 0], np.linspace(-1, 1, 9))
    assert DONKEY_STEERING[4, 0] == 0.0


def test_the_wrapper_maps_indices_to_rows() -> None:
    table = np.array([[-1.0, 0.5], [0.0, 0.0], [1.0, -0.25]], np.float32)
    inner = Recorder()
    env = DiscreteActions(inner, table)
    assert env.action_space == gym.spaces.Discrete(3)
    assert env.observation_space == inner.observation_space
    env.reset(seed=0)
    for i in (2, 0, np.int64(1)):
        _, reward, *_ = env.step(i)
        np.testing.assert_array_equal(inner.received[-1], table[int(i)])
        assert reward == pytest.approx(float(table[int(i)].sum()))
    assert inner.received[-1].dtype == np.float32


def test_the_table_is_a_read_only_copy() -> None:
    table = np.zeros((2, 2), np.float32)
    env = DiscreteActions(Recorder(), table)
    table[0] = 1.0
    np.testing.assert_array_equal(env.actions[0], [0.0, 0.0])
    with pytest.raises(ValueError):
        env.actions[0, 0] = 1.0
    env.action(0)[0] = 5.0  # a copy: the table stays intact
    assert env.actions[0, 0] == 0.0


def test_a_flat_table_fits_a_one_dimensional_space() -> None:
    env = DiscreteActions(Recorder(shape=(1,)), [-1.0, 1.0])
    assert env.actions.shape == (2, 1)


@pytest.mark.parametrize(
    ("table", "message"),
    [
        (np.zeros((3, 3)), "shape"),
        (np.zeros((0, 2)), "shape"),
        (np.array([[0.0, 2.0]]), "outside"),
    ],
)
def test_bad_tables_are_refused(table: np.ndarray, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        DiscreteActions(Recorder(), table)


def test_a_discrete_environment_is_refused() -> None:
    with pytest.raises(TypeError, match="Box"):
        DiscreteActions(gym.make("CartPole-v1"), np.zeros((2, 1)))


def test_out_of_range_actions_are_refused() -> None:
    env = DiscreteActions(Recorder(), np.zeros((2, 2)))
    with pytest.raises(ValueError, match="outside"):
        env.action(2)
    with pytest.raises(ValueError, match="outside"):
        env.action(-1)


def test_the_wrapper_does_not_forward_attributes() -> None:
    env = DiscreteActions(Recorder(), np.zeros((2, 2)))
    assert not hasattr(env, "secret")
    with pytest.raises(AttributeError):
        _ = env.secret  # type: ignore[attr-defined]
    assert "__getattr__" not in vars(DiscreteActions)
    assert env.get_wrapper_attr("secret") == "inner only"
    assert env.unwrapped.secret == "inner only"  # type: ignore[attr-defined]


def test_nearest_action_rounds_to_the_table() -> None:
    assert nearest_action(REACHER_ACTIONS, [0.2, -0.9, 0.6, 0.0]) == 40 - 9 + 3 + 0 + 0
    np.testing.assert_array_equal(
        REACHER_ACTIONS[nearest_action(REACHER_ACTIONS, [0.2, -0.9, 0.6, 0.0])], [0, -1, 1, 0]
    )
    assert nearest_action(DONKEY_STEERING, [-1.0]) == 0
    assert nearest_action(DONKEY_STEERING, [0.3]) == 5


@pytest.mark.parametrize(
    ("factory", "n", "base"),
    [(make_reacher_discrete, 81, "jamrl/Reacher-v0"), (make_donkey_discrete, 9, "jamrl/Donkey-v0")],
)
def test_factories_wrap_the_scenarios_and_pass_check_env(factory: Any, n: int, base: str) -> None:
    env = factory()
    assert isinstance(env, DiscreteActions)
    assert env.action_space == gym.spaces.Discrete(n)
    assert env.observation_space == gym.make(base).observation_space
    assert env.unwrapped.spec is not None and env.unwrapped.spec.id == base
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env, skip_render_check=True)
    # check_env only remarks that the environment has wrappers (gym.make's own).
    others = [str(w.message) for w in caught if "wrapper applied" not in str(w.message)]
    assert not others
    env.close()


@pytest.mark.parametrize("base", ["jamrl/Reacher-v0", "jamrl/Donkey-v0"])
def test_check_env_passes_on_the_wrapped_raw_scenario(base: str) -> None:
    table = REACHER_ACTIONS if "Reacher" in base else DONKEY_STEERING
    env = DiscreteActions(gym.make(base).unwrapped, table)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env, skip_render_check=True)
    assert not [str(w.message) for w in caught if "wrapper applied" not in str(w.message)]


def test_donkey_factory_refuses_throttle() -> None:
    with pytest.raises(ValueError, match="throttle"):
        make_donkey_discrete(throttle=True)


def test_factories_work_as_gymnasium_entry_points() -> None:
    ids = {
        "test/ReacherDiscrete-v0": ("jamrl.envs.discrete:make_reacher_discrete", 1000, 81),
        "test/DonkeyDiscrete-v0": ("jamrl.envs.discrete:make_donkey_discrete", 1250, 9),
    }
    for env_id, (entry, steps, n) in ids.items():
        if env_id not in gym.registry:
            gym.register(env_id, entry_point=entry, max_episode_steps=steps)
        env = gym.make(env_id)
        assert env.action_space == gym.spaces.Discrete(n)
        assert env.spec is not None and env.spec.max_episode_steps == steps
        env.close()


def test_rounded_reacher_reference_scores() -> None:
    env = make_reacher_discrete()
    env.reset(seed=3)
    total = 0.0
    for _ in range(300):
        _, r, term, trunc, _ = env.step(reacher_discrete_reference(env.unwrapped))
        total += float(r)
        assert not (term or trunc)
    assert total > 3.0  # scripted play earns ~10 per 300 steps; random play ~0


def test_rounded_donkey_reference_stays_on_the_road() -> None:
    env = make_donkey_discrete()
    env.reset(seed=0)
    for _ in range(200):
        _, r, term, _, _ = env.step(donkey_discrete_reference(env.unwrapped))
        assert not term
        assert float(r) > 0.0
