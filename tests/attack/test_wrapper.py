"""jamrl.attack.wrapper: TimedAttack in front of a victim."""

from __future__ import annotations

from collections.abc import Callable

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.wrappers import RecordEpisodeStatistics
from stable_baselines3.common.env_util import make_vec_env

from jamrl.attack import AttackSpec, TimedAttack
from jamrl.envs import register_scenarios
from jamrl.errors import VictimError
from jamrl.timing import lin_potential
from jamrl.victims.adapt import as_victim
from jamrl.victims.torch_modules import TorchVictim

BOX = gym.spaces.Box(-1, 1, (4,), np.float32)
CORE_TIMINGS = ["never", "always", "random", "lin", "wma"]


def test_timed_attack_shows_noise_only_on_attacked_steps(cartpole_linear_victim):
    clean_env = gym.make("CartPole-v1", max_episode_steps=40)
    env = TimedAttack(
        gym.make("CartPole-v1", max_episode_steps=40),
        cartpole_linear_victim,
        timing="random",
        noise="uniform",
        budget=8,
        eps=0.2,
    )
    assert env.attacker.timing.horizon == 40
    obs, info = env.reset(seed=3)
    clean, _ = clean_env.reset(seed=3)
    kinds, prev_attacks = [], 0
    for _ in range(100):
        assert set(info) >= {"attacked", "attacks", "potential"}
        assert isinstance(info["attacked"], bool)
        assert env.observation_space.contains(obs) and obs.dtype == np.float32
        kinds.append(info["attacked"])
        if info["attacked"]:
            assert not np.array_equal(obs, clean)
            assert np.abs(obs - clean).max() <= 0.2 + 1e-6
            assert info["attacks"] == prev_attacks + 1
            assert info["potential"] == 1.0
        else:
            np.testing.assert_array_equal(obs, clean)
            assert info["attacks"] == prev_attacks
            assert info["potential"] == 0.0
        assert info["attacks"] <= 8
        prev_attacks = info["attacks"]
        action = int(clean[2] + clean[3] > 0)  # balance on the true state: both envs agree
        obs, _, term, trunc, info = env.step(action)
        clean, _, cterm, ctrunc, _ = clean_env.step(action)
        assert (term, trunc) == (cterm, ctrunc)
        if term or trunc:
            break
    assert len(kinds) == 40  # the balancing policy lasts the (shortened) episode
    assert sum(kinds) == 8  # random: exactly H attacked frames over a full-length episode


def test_timed_attack_budget_and_reset(cartpole_linear_victim):
    env = TimedAttack(gym.make("CartPole-v1"), cartpole_linear_victim, "always", "zero", budget=3)
    for seed in (0, 1):
        obs, info = env.reset(seed=seed)
        history = [(info["attacked"], info["attacks"])]
        np.testing.assert_array_equal(obs, np.zeros(4))
        for _ in range(5):
            obs, _, term, trunc, info = env.step(0 if len(history) % 2 else 1)
            history.append((info["attacked"], info["attacks"]))
            if term or trunc:
                break
        assert history[:5] == [(True, 1), (True, 2), (True, 3), (False, 3), (False, 3)]
        assert not np.array_equal(obs, np.zeros(4))


def test_timed_attack_potential_is_the_timings_c_on_the_clean_obs(cartpole_linear_victim):
    clean_env = gym.make("CartPole-v1")
    env = TimedAttack(gym.make("CartPole-v1"), cartpole_linear_victim, "lin", "zero", beta=0.05)
    obs, info = env.reset(seed=0)
    clean, _ = clean_env.reset(seed=0)
    seen = set()
    for _ in range(30):
        c = lin_potential(cartpole_linear_victim.preferences(clean[None]), "q")[0]
        assert info["potential"] == pytest.approx(c, rel=1e-6)
        assert info["attacked"] == (c > 0.05)
        np.testing.assert_array_equal(obs, np.zeros(4) if info["attacked"] else clean)
        seen.add(info["attacked"])
        obs, _, term, trunc, info = env.step(0)
        clean, *_ = clean_env.step(0)
        if term or trunc:
            obs, info = env.reset(seed=1)
            clean, _ = clean_env.reset(seed=1)
    assert seen == {True, False}


def test_timed_attack_is_reproducible_under_a_reset_seed(cartpole_linear_victim):
    def run(seed: int) -> list[tuple[bool, float]]:
        env = TimedAttack(
            gym.make("CartPole-v1"), cartpole_linear_victim, "random", "uniform", budget=20
        )
        obs, info = env.reset(seed=seed)
        out = [(info["attacked"], float(obs.sum()))]
        for _ in range(40):
            obs, _, term, trunc, info = env.step(1 if obs[2] > 0 else 0)
            out.append((info["attacked"], float(obs.sum())))
            if term or trunc:
                obs, info = env.reset()
        return out

    assert run(5) == run(5)
    assert run(5) != run(6)


def test_timed_attack_adds_no_getattr_forwarding(cartpole_linear_victim):
    env = TimedAttack(gym.make("CartPole-v1"), cartpole_linear_victim, "always", "zero")
    assert not hasattr(type(env), "__getattr__")
    assert env.get_wrapper_attr("attacker") is env.attacker
    assert env.get_wrapper_attr("gravity") == pytest.approx(9.8)  # reaches the base env
    assert type(env.unwrapped).__name__ == "CartPoleEnv"
    with pytest.raises(AttributeError):
        env.gravity  # noqa: B018 - no silent forwarding


def test_timed_attack_rejects_a_victim_that_does_not_fit(cartpole_linear_victim, ppo_pendulum):
    with pytest.raises(VictimError):
        TimedAttack(gym.make("MountainCar-v0"), cartpole_linear_victim, "always", "zero")
    continuous = as_victim(ppo_pendulum[0])
    with pytest.raises(VictimError):
        TimedAttack(gym.make("Pendulum-v1"), continuous, "lin", "zero")
    env = TimedAttack(gym.make("Pendulum-v1"), continuous, "random", "zero", budget=2)
    obs, info = env.reset(seed=0)
    total = info["attacks"]
    for _ in range(199):
        obs, *_, info = env.step(continuous.act(obs[None])[0])
    assert info["attacks"] == 2 and total <= 2


def test_an_unknown_keyword_is_a_type_error_naming_it_and_the_valid_ones() -> None:
    env = gym.make("CartPole-v1")
    v = TorchVictim(torch.nn.Linear(4, 2), "q", env.observation_space, env.action_space)
    with pytest.raises(TypeError, match=r"beat; it takes: beta, temperature"):
        TimedAttack(env, v, timing="lin", noise="zero", beat=0.99)
    takes = r"eps; it takes: beta, temperature, spend, log_gap, rate, lead, sigma"
    with pytest.raises(TypeError, match=takes):
        AttackSpec("lin", "gaussian", eps=0.1)
    with pytest.raises(TypeError, match="budget=H"):
        AttackSpec("random", "zero", params={"budget": 3})
    spec = AttackSpec("lin", "gaussian", beta=0.5, sigma=2.0)
    attacker = spec.build(v, env)
    expected = {"beta": 0.5, "temperature": 1.0, "spend": "first", "sigma": 2.0, "budget": None}
    assert attacker.params() == expected


def test_the_wrapper_hands_over_the_victims_action() -> None:
    env = gym.make("CartPole-v1")
    v = TorchVictim(torch.nn.Linear(4, 2), "q", env.observation_space, env.action_space)
    wrapped = TimedAttack(env, v, timing="lin", noise="zero", beta=0.0)
    obs, info = wrapped.reset(seed=3)
    for _ in range(20):
        assert info["victim_action"] == int(v.act(obs[None])[0])
        obs, _, term, trunc, info = wrapped.step(info["victim_action"])
        if term or trunc:
            break


# --- the env as the caller has it (jamrl.envs.source) ---------------------------------------


def _factory(env_id: str) -> Callable[[], gym.Env]:
    return lambda: gym.make(env_id)


FORMS: dict[str, Callable[[str], object]] = {
    "id": lambda env_id: env_id,
    "factory": _factory,
    "wrapped env": lambda env_id: RecordEpisodeStatistics(gym.make(env_id)),
    "SyncVectorEnv": lambda env_id: gym.vector.SyncVectorEnv([_factory(env_id)]),
    "make_vec": lambda env_id: gym.make_vec(env_id, 1, vectorization_mode="sync"),
    "make_vec_env": lambda env_id: make_vec_env(env_id, 1),
}
"""Every form of an env id that ``TimedAttack`` takes besides ``gym.make(id)``, made from it."""


def _episodes(env: gym.Env, seeds: tuple[int, ...] = (4, 5)) -> list[tuple]:
    """What the agent gets over one episode per seed, the victim's action taken each step."""
    out = []
    for seed in seeds:
        obs, info = env.reset(seed=seed)
        done = False
        while not done:
            out.append((obs.tobytes(), info["attacked"], info["attacks"]))
            obs, reward, term, trunc, info = env.step(info["victim_action"])
            out.append((float(reward), term, trunc))
            done = term or trunc
    return out


@pytest.mark.parametrize("form", list(FORMS))
@pytest.mark.parametrize("env_id", ["CartPole-v1", "jamrl/Banana-v0"])
def test_every_form_of_the_env_plays_as_the_env_does(env_id, form, linear_victim) -> None:
    register_scenarios()  # for gym.make
    space = gym.make(env_id).observation_space
    v = linear_victim(space, n_actions=2 if env_id == "CartPole-v1" else 4, seed=1)
    kw = {"timing": "lin", "noise": "uniform", "budget": 30, "eps": 0.5, "beta": 0.03}
    expected = _episodes(TimedAttack(gym.make(env_id), v, **kw))
    assert 0 < sum(step[1] for step in expected[::2]) < len(expected) // 2  # some jammed
    wrapped = TimedAttack(FORMS[form](env_id), v, **kw)
    assert wrapped.observation_space == space
    assert _episodes(wrapped) == expected


def test_a_vector_env_of_more_than_one_env_is_refused(cartpole_linear_victim) -> None:
    from jamrl.errors import JamrlError

    with pytest.raises(JamrlError, match=r"TimedAttack wraps one env, and the vector env passed"):
        TimedAttack(make_vec_env("CartPole-v1", 2), cartpole_linear_victim, "always", "zero")
    with pytest.raises(JamrlError, match=r"steps its envs as one array"):
        TimedAttack(gym.make_vec("CartPole-v1", 1), cartpole_linear_victim, "always", "zero")


def test_an_sb3_vec_frame_stack_is_the_victims_processing() -> None:
    from stable_baselines3.common.vec_env import VecFrameStack

    from jamrl.victims import FrameStack, ProcessedVictim, Processing

    venv = VecFrameStack(make_vec_env("CartPole-v1", 1), 3)
    inner = TorchVictim(torch.nn.Linear(12, 2), "q", venv.observation_space, venv.action_space)
    wrapped = TimedAttack(venv, inner, "random", "uniform", budget=5, eps=0.5)
    assert wrapped.observation_space.shape == (12,)  # what the victim reads: the stack
    proc = Processing([FrameStack(3, axis=-1)], gym.make("CartPole-v1").observation_space)
    by_hand = TimedAttack(
        gym.make("CartPole-v1"), ProcessedVictim(inner, proc), "random", "uniform", budget=5,
        eps=0.5,
    )  # fmt: skip
    assert _episodes(wrapped) == _episodes(by_hand)


def test_an_env_made_from_an_id_or_factory_is_closed_when_the_victim_does_not_fit(
    cartpole_linear_victim,
) -> None:
    closed = []

    def make() -> gym.Env:
        env = gym.make("MountainCar-v0")
        env.close = lambda: closed.append(1)  # type: ignore[method-assign]
        return env

    with pytest.raises(VictimError):
        TimedAttack(make, cartpole_linear_victim, "always", "zero")
    assert closed == [1]
    with pytest.raises(VictimError):
        TimedAttack("MountainCar-v0", cartpole_linear_victim, "always", "zero")
