"""Rollouts of a victim under an attack: returns, attack rates and their spread.

Episode ``i`` of a run is seeded with ``seed + i`` (environment and attack
alike), so a run's numbers do not depend on how many environments step in
parallel: ``n_envs > 1`` runs a Gymnasium vector env and batches the victim's
inference, and gives the same episodes as ``n_envs = 1``.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Literal

import gymnasium as gym
import numpy as np
from gymnasium.vector import AsyncVectorEnv, AutoresetMode, SyncVectorEnv

from jamrl.attack import Attacker, AttackSpec, episode_horizon
from jamrl.victims import Victim, check_compatible

EnvSource = str | Callable[[], gym.Env[Any, Any]]


@dataclass
class EvalResult:
    """Per-episode outcomes of one evaluation and their summary statistics."""

    returns: np.ndarray
    attacks: np.ndarray
    lengths: np.ndarray
    seconds: float
    timing: str = "never"
    noise: str = "none"
    budget: int | None = None
    seed: int = 0
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def episodes(self) -> int:
        return len(self.returns)

    @property
    def steps(self) -> int:
        return int(self.lengths.sum())

    @property
    def mean_return(self) -> float:
        return float(self.returns.mean())

    @property
    def std_return(self) -> float:
        """Sample standard deviation over episodes (ddof = 1; 0 for one episode)."""
        return float(self.returns.std(ddof=1)) if self.episodes > 1 else 0.0

    @property
    def attack_rate(self) -> float:
        """Attacked frames / frames, over the whole run."""
        return float(self.attacks.sum() / max(self.steps, 1))

    def to_dict(self) -> dict[str, Any]:
        return {
            "timing": self.timing,
            "noise": self.noise,
            "budget": self.budget,
            "seed": self.seed,
            "episodes": self.episodes,
            "mean_return": self.mean_return,
            "std_return": self.std_return,
            "returns": self.returns.tolist(),
            "attacks": self.attacks.tolist(),
            "mean_attacks": float(self.attacks.mean()),
            "attack_rate": self.attack_rate,
            "lengths": self.lengths.tolist(),
            "steps": self.steps,
            "seconds": self.seconds,
            **self.extra,
        }


def _maker(env: EnvSource, env_kwargs: dict[str, Any]) -> Callable[[], gym.Env[Any, Any]]:
    if isinstance(env, str):
        env_id = env

        def make() -> gym.Env[Any, Any]:
            import jamrl  # noqa: F401 - registers the scenarios in worker processes

            return gym.make(env_id, **env_kwargs)

        return make
    return env


def evaluate(
    victim: Victim,
    env: EnvSource,
    attack: AttackSpec | None = None,
    episodes: int = 10,
    seed: int = 0,
    n_envs: int = 1,
    vector_mode: Literal["sync", "async"] = "sync",
    horizon: int | None = None,
    env_kwargs: dict[str, Any] | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> EvalResult:
    """Run ``episodes`` episodes of ``victim`` on ``env`` under ``attack``.

    Args:
        victim: the agent (see ``jamrl.victims.as_victim``).
        env: a Gymnasium id or a zero-argument factory.
        attack: the attack, or None for a clean run.
        episodes: number of episodes; episode i is seeded with ``seed + i``.
        seed: the base seed.
        n_envs: environments stepped together (a vector env when > 1).
        vector_mode: ``sync`` steps them in this process, ``async`` in subprocesses.
        horizon: the episode length T for the timings, if the spec has none.
        env_kwargs: keyword arguments for ``gym.make``.
        progress: called with (episodes done, episodes) after each episode.

    Example:
        >>> import gymnasium as gym, torch
        >>> from jamrl.victims import TorchVictim
        >>> env = gym.make("CartPole-v1")
        >>> v = TorchVictim(torch.nn.Linear(4, 2), "q", env.observation_space, env.action_space)
        >>> r = evaluate(v, "CartPole-v1", AttackSpec("random", "zero", budget=5), episodes=2)
        >>> r.episodes, bool(r.attacks.max() <= 5)
        (2, True)
    """
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    if n_envs < 1:
        raise ValueError(f"n_envs must be >= 1, got {n_envs}")
    make = _maker(env, env_kwargs or {})
    n = min(n_envs, episodes)
    probe = make()
    check_compatible(victim, probe.observation_space, probe.action_space)
    attacker = attack.build(victim, probe, n, horizon) if attack is not None else None
    horizon_used = episode_horizon(probe, horizon) if attacker is not None else None
    if n == 1:
        batch: _Batch = _SingleEnv(probe)
    else:
        probe.close()
        batch = _VectorBatch(make, n, vector_mode)
    start = time.perf_counter()
    try:
        returns, attacks, lengths = _rollout(victim, batch, attacker, episodes, seed, progress)
    finally:
        batch.close()
    return EvalResult(
        returns,
        attacks,
        lengths,
        time.perf_counter() - start,
        timing=attack.timing if attack else "none",
        noise=attack.noise if attack else "none",
        budget=attack.budget if attack else None,
        seed=seed,
        extra={"n_envs": n, "horizon": horizon_used},
    )


class _Batch:
    """A batch of environments that reset by row and step together."""

    n: int

    def reset_rows(self, mask: np.ndarray, seeds: list[int | None]) -> np.ndarray:
        raise NotImplementedError

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        raise NotImplementedError

    def close(self) -> None:
        raise NotImplementedError


class _SingleEnv(_Batch):
    """One plain environment, with no vector-env overhead."""

    def __init__(self, env: gym.Env[Any, Any]) -> None:
        self.env, self.n = env, 1

    def reset_rows(self, mask: np.ndarray, seeds: list[int | None]) -> np.ndarray:
        obs, _ = self.env.reset(seed=seeds[0])
        return np.asarray(obs)[None]

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        obs, reward, terminated, truncated, _ = self.env.step(actions[0])
        return np.asarray(obs)[None], np.array([reward], float), np.array([terminated or truncated])

    def close(self) -> None:
        self.env.close()


class _VectorBatch(_Batch):
    """A Gymnasium vector env with autoreset disabled: rows reset with their own seeds."""

    def __init__(self, make: Callable[[], gym.Env[Any, Any]], n: int, mode: str) -> None:
        cls = AsyncVectorEnv if mode == "async" else SyncVectorEnv
        self.venv = cls([make] * n, copy=False, autoreset_mode=AutoresetMode.DISABLED)
        self.n = n
        self._obs: np.ndarray | None = None

    def reset_rows(self, mask: np.ndarray, seeds: list[int | None]) -> np.ndarray:
        obs, _ = self.venv.reset(seed=seeds, options={"reset_mask": mask})
        return np.asarray(obs)

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        obs, reward, terminated, truncated, _ = self.venv.step(actions)
        return np.asarray(obs), np.asarray(reward, float), np.logical_or(terminated, truncated)

    def close(self) -> None:
        self.venv.close()


def _rollout(
    victim: Victim,
    batch: _Batch,
    attacker: Attacker | None,
    episodes: int,
    seed: int,
    progress: Callable[[int, int], None] | None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Step the batch until ``episodes`` episodes have finished."""
    n = batch.n
    returns = np.zeros(episodes)
    attacks = np.zeros(episodes, int)
    lengths = np.zeros(episodes, int)
    episode_of = np.arange(n)  # the episode each row plays; >= episodes when idle
    step_of = np.zeros(n, int)
    ret_of = np.zeros(n)
    rows = np.arange(n)
    obs = batch.reset_rows(np.ones(n, bool), [seed + i for i in range(n)])
    if attacker is not None:
        for row in range(n):
            attacker.reset(row, seed + row)
    next_episode, done_count = n, 0
    while done_count < episodes:
        if attacker is None:
            actions = victim.act(obs)
        else:
            actions, _ = attacker.act(obs, rows, step_of)
        obs, reward, done = batch.step(actions)
        ret_of += reward
        step_of += 1
        if not done.any():
            continue
        seeds: list[int | None] = [None] * n
        for row in (int(r) for r in np.flatnonzero(done)):
            ep = int(episode_of[row])
            if ep < episodes:
                returns[ep], lengths[ep] = ret_of[row], step_of[row]
                attacks[ep] = attacker.counts[row] if attacker is not None else 0
                done_count += 1
                if progress is not None:
                    progress(done_count, episodes)
            episode_of[row] = next_episode
            next_episode += 1
            seeds[row] = seed + int(episode_of[row]) if episode_of[row] < episodes else None
            if attacker is not None:
                attacker.reset(row, seed + int(episode_of[row]))
            ret_of[row], step_of[row] = 0.0, 0
        if done_count < episodes:
            fresh = batch.reset_rows(done, seeds)
            obs = np.where(_expand(done, obs.ndim), fresh, obs)
    return returns, attacks, lengths


def _expand(mask: np.ndarray, ndim: int) -> np.ndarray:
    return mask.reshape((-1,) + (1,) * (ndim - 1))
