"""Batches of environments that reset by row and step together (one env, or a vector env).

An episode is a whole game. An env with an ``EpisodicLifeEnv`` (SB3's Atari wrapper,
in CleanRL's Atari envs too) ends its "episode" at each life lost but plays on in
the same game at the next reset, and only starts a new game once the game is over
(its ``was_real_done``). The batch tells the rollout which rows' games go on
(``games_over``), and a seeded reset always starts a new game (it sets
``was_real_done``), so episode ``i`` is the game of seed ``i`` however many rows play:
what SB3's ``evaluate_policy`` counts through ``Monitor`` and CleanRL's evaluation
through ``RecordEpisodeStatistics``.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any, Literal

import gymnasium as gym
import numpy as np
from gymnasium.vector import AsyncVectorEnv, AutoresetMode, SyncVectorEnv


def env_name(env: Any) -> str:
    """How messages name an env: its id, else its class."""
    spec = getattr(env, "spec", None)
    if spec is not None and getattr(spec, "id", None):
        return str(spec.id)
    return type(getattr(env, "unwrapped", env)).__name__


LIFE_FLAG = "was_real_done"
"""The attribute of an ``EpisodicLifeEnv`` (SB3, Baselines) that says the game is over."""


def _has_life_flag(env: gym.Env[Any, Any]) -> bool:
    return bool(env.has_wrapper_attr(LIFE_FLAG))


class Batch:
    """A batch of environments that reset by row and step together.

    ``episodic_life``: the rows' envs end an episode at each life lost
    (``EpisodicLifeEnv``); ``games_over`` then says whose game is really over.
    """

    n: int
    name: str = "the environment"
    episodic_life: bool = False

    def games_over(self) -> np.ndarray:
        """Per row, whether its game is over (always, without ``episodic_life``)."""
        return np.ones(self.n, bool)

    @property
    def envs(self) -> Sequence[gym.Env[Any, Any]] | None:
        """Row ``i``'s environment, or None when the rows live in other processes."""
        return None

    def reset_rows(self, mask: np.ndarray, seeds: list[int | None]) -> np.ndarray:
        raise NotImplementedError

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        raise NotImplementedError

    def close(self) -> None:
        raise NotImplementedError


class _SingleEnv(Batch):
    """One plain environment, with no vector-env overhead."""

    def __init__(self, env: gym.Env[Any, Any]) -> None:
        self.env, self.n = env, 1
        self.name = env_name(env)
        self.episodic_life = _has_life_flag(env)

    @property
    def envs(self) -> Sequence[gym.Env[Any, Any]]:
        return (self.env,)

    def games_over(self) -> np.ndarray:
        if not self.episodic_life:
            return np.ones(1, bool)
        return np.array([bool(self.env.get_wrapper_attr(LIFE_FLAG))])

    def reset_rows(self, mask: np.ndarray, seeds: list[int | None]) -> np.ndarray:
        if self.episodic_life and seeds[0] is not None:
            self.env.set_wrapper_attr(LIFE_FLAG, True)  # a seeded reset starts a new game
        obs, _ = self.env.reset(seed=seeds[0])
        return np.asarray(obs)[None]

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        obs, reward, terminated, truncated, _ = self.env.step(actions[0])
        return np.asarray(obs)[None], np.array([reward], float), np.array([terminated or truncated])

    def close(self) -> None:
        self.env.close()


class _VectorBatch(Batch):
    """A Gymnasium vector env with autoreset disabled: rows reset with their own seeds."""

    def __init__(
        self,
        makes: Sequence[Callable[[], gym.Env[Any, Any]]],
        mode: str,
        name: str | None = None,
    ) -> None:
        cls = AsyncVectorEnv if mode == "async" else SyncVectorEnv
        self.venv = cls(list(makes), copy=False, autoreset_mode=AutoresetMode.DISABLED)
        self.n = len(makes)
        envs = self.envs
        self.name = name or (env_name(envs[0]) if envs else Batch.name)
        self._obs: np.ndarray | None = None
        if envs is not None:
            self.episodic_life = _has_life_flag(envs[0])
        else:
            self.episodic_life = bool(self.venv.call("has_wrapper_attr", LIFE_FLAG)[0])

    @property
    def envs(self) -> Sequence[gym.Env[Any, Any]] | None:
        return tuple(self.venv.envs) if isinstance(self.venv, SyncVectorEnv) else None

    def games_over(self) -> np.ndarray:
        if not self.episodic_life:
            return np.ones(self.n, bool)
        return np.array([bool(v) for v in self.venv.get_attr(LIFE_FLAG)])

    def reset_rows(self, mask: np.ndarray, seeds: list[int | None]) -> np.ndarray:
        if self.episodic_life:  # a seeded reset starts a new game
            new = [bool(m) and s is not None for m, s in zip(mask, seeds, strict=True)]
            if any(new):
                over = self.games_over()
                self.venv.set_attr(
                    LIFE_FLAG, [bool(o or g) for o, g in zip(over, new, strict=True)]
                )
        obs, _ = self.venv.reset(seed=seeds, options={"reset_mask": mask})
        return np.asarray(obs)

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        obs, reward, terminated, truncated, _ = self.venv.step(actions)
        return np.asarray(obs), np.asarray(reward, float), np.logical_or(terminated, truncated)

    def close(self) -> None:
        self.venv.close()


def make_batch(
    make: Callable[[], gym.Env[Any, Any]],
    n: int,
    mode: Literal["sync", "async"] = "sync",
    name: str | None = None,
) -> Batch:
    """``n`` environments from ``make``: a plain env for one, a vector env for more.

    ``name`` is how error messages call the env (default: its id).
    """
    return _SingleEnv(make()) if n == 1 else _VectorBatch([make] * n, mode, name)


def batch_of(envs: Sequence[gym.Env[Any, Any]], name: str | None = None) -> Batch:
    """A batch of ``envs`` as they are (made elsewhere), one row each, stepped in this process.

    Closing it closes them: leave it open to leave them to their owner.
    """
    if len(envs) == 1:
        return _SingleEnv(envs[0])
    return _VectorBatch([_given(env) for env in envs], "sync", name)


def _given(env: gym.Env[Any, Any]) -> Callable[[], gym.Env[Any, Any]]:
    return lambda: env
