"""What ``evaluate`` and ``TimedAttack`` take as the env, resolved to one ``Source``.

* an env id (``jamrl.envs.make.make_env``: Gymnasium ids, jamrl's scenarios,
  ``atari:ID``, ``rlzoo:DIR``), with ``env_kwargs`` for ``gym.make``;
* a zero-argument factory (an env class taking no arguments is one);
* an env (``gym.make(...)``, wrapped or not): one episode at a time, reset with
  each episode's seed;
* a Gymnasium ``SyncVectorEnv`` (``gym.make_vec(..., vectorization_mode="sync")``):
  its envs, one row each;
* a Stable-Baselines3 ``DummyVecEnv`` (``make_vec_env``), inside ``VecFrameStack``,
  ``VecNormalize`` or ``VecTransposeImage`` or not: its envs, one row each, and the
  ``VecEnv`` wrappers above them (innermost first, as ``jamrl.envs.rlzoo.build`` gives
  them), which the victim takes as its processing.

A factory's envs are jamrl's: made as needed and closed. Envs passed stay the
caller's: jamrl resets and steps them, and never closes them. What cannot be taken
(envs in subprocesses, an array-stepped vector env, a vector-env wrapper) is a
``JamrlError`` that says what to pass instead.
"""

from __future__ import annotations

import sys
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, TypeAlias

import gymnasium as gym

from jamrl.errors import JamrlError

if TYPE_CHECKING:
    from stable_baselines3.common.vec_env import VecEnv

__all__ = ["EnvSource", "Source", "resolve"]

EnvSource: TypeAlias = (
    "str | Callable[[], gym.Env[Any, Any]] | gym.Env[Any, Any]"
    " | gym.vector.VectorEnv[Any, Any, Any] | VecEnv"
)
"""An env id, a zero-argument factory, an env, a Gymnasium vector env or an SB3 ``VecEnv``."""

WHAT_TO_PASS = (
    "pass an env id, a zero-argument factory, an env (gym.make(...)), a Gymnasium "
    "SyncVectorEnv or an SB3 DummyVecEnv"
)


@dataclass(frozen=True)
class Source:
    """An env source, resolved: a factory jamrl makes envs with, or the envs passed.

    Attributes:
        make: the factory (an id's or the one passed); None for envs passed.
        envs: the envs passed (one env, or a vector env's rows); empty for a factory.
        wrappers: an SB3 ``VecEnv``'s wrappers above its envs, innermost first.
        vector: whether a vector env was passed.
        env_id: the env id passed, if one was.
    """

    make: Callable[[], gym.Env[Any, Any]] | None
    envs: tuple[gym.Env[Any, Any], ...] = ()
    wrappers: tuple[Any, ...] = ()
    vector: bool = False
    env_id: str | None = None

    @property
    def owned(self) -> bool:
        """Whether jamrl makes, and so closes, the envs."""
        return self.make is not None

    def first(self) -> gym.Env[Any, Any]:
        """A first env: a new one from the factory, else the first env passed."""
        if self.make is None:
            return self.envs[0]
        env = self.make()
        if _is_vector(env):
            env.close()
            raise JamrlError(
                f"the env factory made a vector env ({type(env).__name__}): pass the vector "
                "env itself, or a factory of one env"
            )
        return env

    def n_envs(self, n_envs: Any = None, vector_mode: str = "sync") -> Any:
        """The number of rows a run steps: ``n_envs`` (default 1) for a factory, 1 for an env,
        a vector env's ``num_envs``; ``JamrlError`` on an ``n_envs`` or ``vector_mode``
        these envs cannot give. A factory's ``n_envs`` is not checked here (``check_run``)."""
        if self.make is not None:
            return 1 if n_envs is None else n_envs
        if self.vector:
            if vector_mode == "async":
                raise JamrlError(
                    "a vector env passed steps its envs in this process: vector_mode='async' "
                    "takes an env id or a factory (with n_envs=N)"
                )
            k = len(self.envs)
            if n_envs is not None and (isinstance(n_envs, bool) or n_envs != k):
                raise JamrlError(
                    f"n_envs={n_envs!r} conflicts with the vector env passed, which holds {k} "
                    "envs: leave n_envs out (it steps them all), or pass an env id or a factory"
                )
            return k
        if n_envs is not None and (isinstance(n_envs, bool) or n_envs != 1):
            raise JamrlError(
                f"n_envs={n_envs!r} needs more than the one env passed, which plays one episode "
                "at a time: pass an env id or a factory for n_envs > 1, or a vector env"
            )
        return 1


def resolve(env: Any, env_kwargs: dict[str, Any] | None = None) -> Source:
    """The ``Source`` of ``env`` (any form this module lists); makes no env.

    ``env_kwargs`` go to ``gym.make`` with an env id and are refused with any other form.

    Examples:
        >>> import gymnasium as gym
        >>> resolve("CartPole-v1").n_envs(4)
        4
        >>> venv = gym.make_vec("CartPole-v1", 3, vectorization_mode="sync")
        >>> src = resolve(venv)
        >>> len(src.envs), src.n_envs(), src.owned
        (3, 3, False)
    """
    if isinstance(env, str):
        env_id, kwargs = env, dict(env_kwargs or {})

        def make() -> gym.Env[Any, Any]:
            from jamrl.envs.make import make_env

            return make_env(env_id, **kwargs)  # registers the scenarios, in workers too

        return Source(make, env_id=env_id)
    source = _source(env)
    if env_kwargs:
        form = "a vector env" if source.vector else "an env" if source.envs else "a factory"
        raise JamrlError(
            f"env_kwargs are gym.make's keyword arguments, for an env id; with {form}, "
            "set them where the env is made"
        )
    return source


def _source(env: Any) -> Source:
    if isinstance(env, gym.vector.VectorEnv):
        return _gymnasium_vector(env)
    vec_env = _sb3_vec_env_module()
    if vec_env is not None and isinstance(env, vec_env.VecEnv):
        return _sb3_vector(env, vec_env)
    if isinstance(env, gym.Env):
        return Source(None, (env,))
    if callable(env):
        return Source(env)
    raise JamrlError(f"the env cannot be of type {type(env).__name__}: {WHAT_TO_PASS}")


def _gymnasium_vector(venv: gym.vector.VectorEnv[Any, Any, Any]) -> Source:
    name = type(venv).__name__
    if isinstance(venv, gym.vector.VectorWrapper):
        raise JamrlError(
            f"jamrl cannot take the vector-env wrapper {name}: pass the vector env below it "
            "(with its work done by wrappers on each env: gym.make_vec(..., wrappers=[...]))"
        )
    if isinstance(venv, gym.vector.AsyncVectorEnv):
        raise JamrlError(
            "an AsyncVectorEnv's envs live in subprocesses, out of jamrl's reach: pass "
            "the env id or a factory with n_envs=N, vector_mode='async', or a SyncVectorEnv"
        )
    if not isinstance(venv, gym.vector.SyncVectorEnv):
        raise JamrlError(
            f"{name} steps its envs as one array, with no env to reset by row: pass the env "
            "id, or gym.make_vec(..., vectorization_mode='sync')"
        )
    return Source(None, tuple(venv.envs), vector=True)


def _sb3_vector(venv: Any, vec_env: Any) -> Source:
    wrappers: list[Any] = []
    while isinstance(venv, vec_env.VecEnvWrapper):
        wrappers.insert(0, venv)
        venv = venv.venv
    if not isinstance(venv, vec_env.DummyVecEnv):
        raise JamrlError(
            f"a {type(venv).__name__}'s envs live out of jamrl's reach: make it a DummyVecEnv "
            "(make_vec_env's default), or pass the env id or a factory with n_envs=N, "
            "vector_mode='async'"
        )
    return Source(None, tuple(venv.envs), tuple(wrappers), vector=True)


def _sb3_vec_env_module() -> Any:
    """SB3's ``vec_env`` module if it is imported (no SB3 VecEnv exists before), else None."""
    return sys.modules.get("stable_baselines3.common.vec_env")


def _is_vector(env: Any) -> bool:
    if isinstance(env, gym.vector.VectorEnv):
        return True
    vec_env = _sb3_vec_env_module()
    return vec_env is not None and isinstance(env, vec_env.VecEnv)
