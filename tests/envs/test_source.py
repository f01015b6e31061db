"""jamrl.envs.source: every form of env, resolved to a factory or the envs passed."""

from __future__ import annotations

import gymnasium as gym
import pytest
from gymnasium.wrappers import RecordEpisodeStatistics
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import (
    DummyVecEnv,
    SubprocVecEnv,
    VecFrameStack,
    VecNormalize,
)

from jamrl.envs.source import resolve
from jamrl.errors import JamrlError

ID = "CartPole-v1"


def make() -> gym.Env:
    return gym.make(ID)


def test_an_id_is_a_factory_of_make_env_with_its_keywords_and_makes_nothing_yet() -> None:
    src = resolve("jamrl/Banana-v0", {"max_episode_steps": 7})
    assert src.owned and src.env_id == "jamrl/Banana-v0" and src.envs == ()
    env = src.first()
    assert env.spec is not None and env.spec.max_episode_steps == 7  # the scenario registered
    env.close()


def test_a_factory_is_kept_as_it_is_and_not_called() -> None:
    made = []

    def factory() -> gym.Env:
        made.append(1)
        return make()

    src = resolve(factory)
    assert src.make is factory and src.owned and made == []
    assert resolve(factory, {}).make is factory  # no keywords is no keywords


@pytest.mark.parametrize("wrap", [lambda e: e, RecordEpisodeStatistics], ids=["env", "wrapped"])
def test_an_env_is_the_one_row_and_stays_the_callers(wrap) -> None:
    env = wrap(make())
    src = resolve(env)
    assert src.envs == (env,) and not src.owned and not src.vector and src.wrappers == ()
    assert src.first() is env


def test_a_sync_vector_env_gives_its_envs() -> None:
    venv = gym.vector.SyncVectorEnv([make] * 3)
    src = resolve(venv)
    assert src.envs == tuple(venv.envs) and src.vector and not src.owned
    made = gym.make_vec(ID, 2, vectorization_mode="sync")
    assert resolve(made).envs == tuple(made.envs)


def test_an_sb3_dummy_vec_env_gives_its_envs_and_its_wrappers_innermost_first() -> None:
    venv = make_vec_env(ID, 2)
    assert isinstance(venv, DummyVecEnv)
    src = resolve(venv)
    assert src.envs == tuple(venv.envs) and src.wrappers == () and src.vector
    norm = VecNormalize(venv, training=False)
    stacked = VecFrameStack(norm, 3)
    src = resolve(stacked)
    assert src.envs == tuple(venv.envs) and src.wrappers == (norm, stacked)


def test_n_envs_a_factory_takes_any_an_env_one_a_vector_env_its_own() -> None:
    assert resolve(ID).n_envs() == 1 and resolve(make).n_envs(5) == 5
    assert resolve(make).n_envs(5, "async") == 5
    env = resolve(make())
    assert env.n_envs() == 1 and env.n_envs(1) == 1
    assert env.n_envs(1, "async") == 1  # one env: nothing to step in subprocesses
    venv = resolve(gym.vector.SyncVectorEnv([make] * 3))
    assert venv.n_envs() == 3 and venv.n_envs(3) == 3


@pytest.mark.parametrize("n_envs", [2, 0, True, 2.5])
def test_an_env_refuses_any_n_envs_but_one(n_envs) -> None:
    with pytest.raises(JamrlError, match=r"plays one episode at a time: pass an env id or a fact"):
        resolve(make()).n_envs(n_envs)


@pytest.mark.parametrize("n_envs", [1, 4, True])
def test_a_vector_env_refuses_another_n_envs_and_async(n_envs) -> None:
    src = resolve(gym.vector.SyncVectorEnv([make] * 3))
    with pytest.raises(JamrlError, match=r"conflicts with the vector env passed, which holds 3"):
        src.n_envs(n_envs)
    with pytest.raises(JamrlError, match=r"vector_mode='async' takes an env id or a factory"):
        src.n_envs(None, "async")


def test_env_kwargs_go_with_an_id_only() -> None:
    for env in (make, make(), gym.vector.SyncVectorEnv([make])):
        with pytest.raises(JamrlError, match=r"env_kwargs are gym.make's .* set them where"):
            resolve(env, {"max_episode_steps": 5})


def test_what_cannot_be_taken_is_one_line_saying_what_to_pass() -> None:
    cases = [
        (3, "cannot be of type int: pass an env id, a zero-argument factory"),
        (gym.make_vec(ID, 2), "CartPoleVectorEnv steps its envs as one array"),
        (
            gym.wrappers.vector.RecordEpisodeStatistics(gym.vector.SyncVectorEnv([make])),
            "vector-env wrapper RecordEpisodeStatistics: pass the vector env below it",
        ),
    ]
    for env, message in cases:
        with pytest.raises(JamrlError, match=message) as info:
            resolve(env)
        assert "\n" not in str(info.value)


def test_envs_in_subprocesses_are_refused() -> None:
    venv = gym.make_vec(ID, 1, vectorization_mode="async")
    try:
        with pytest.raises(JamrlError, match=r"AsyncVectorEnv's envs live in subprocesses"):
            resolve(venv)
    finally:
        venv.close()
    sub = SubprocVecEnv([make], start_method="fork")
    try:
        with pytest.raises(JamrlError, match=r"SubprocVecEnv's envs .* make it a DummyVecEnv"):
            resolve(VecFrameStack(sub, 2))  # under its wrappers too
    finally:
        sub.close()


def test_a_factory_of_a_vector_env_is_refused_when_called() -> None:
    src = resolve(lambda: make_vec_env(ID, 2))
    with pytest.raises(JamrlError, match=r"the env factory made a vector env \(DummyVecEnv\)"):
        src.first()
