"""Rollouts of a victim under an attack: returns, attack rates and their spread.

Episode ``i`` of a run is seeded with ``seed + i`` (environment and attack
alike), so a run's numbers do not depend on how many environments step in
parallel: ``n_envs > 1`` runs a Gymnasium vector env and batches the victim's
inference, and gives the same episodes as ``n_envs = 1``.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import gymnasium as gym
import numpy as np
from gymnasium.vector import AsyncVectorEnv, AutoresetMode, SyncVectorEnv

from jamrl.attack import Attacker, AttackSpec, episode_horizon
from jamrl.errors import JamrlError
from jamrl.victims import Victim, as_victim, check_compatible

EnvSource = str | Callable[[], gym.Env[Any, Any]]

CLEAN = "never"
"""The timing name of the clean baseline, everywhere in jamrl (no frame is jammed)."""


@dataclass
class EvalResult:
    """Per-episode outcomes of one evaluation and their summary statistics.

    ``str(result)`` is a one-line summary: the attack's label, mean ± std over the
    episodes, and the attack rate.

    Attributes:
        returns, attacks, lengths: per episode, in episode order.
        seconds: wall time of the rollouts.
        timing, noise, budget: the attack (``"never"``, ``"none"``, None when clean).
        params: every attack parameter in force, defaults included.
        label: the attack's full label (``AttackSpec.label``; ``"never"`` when clean).
        seed: episode ``i`` was seeded ``seed + i``.
        extra: how it ran (``n_envs``, ``horizon``).
    """

    returns: np.ndarray
    attacks: np.ndarray
    lengths: np.ndarray
    seconds: float
    timing: str = CLEAN
    noise: str = "none"
    budget: int | None = None
    seed: int = 0
    params: dict[str, Any] = field(default_factory=dict)
    label: str = CLEAN
    extra: dict[str, Any] = field(default_factory=dict)

    def __str__(self) -> str:
        return (
            f"{self.label}: {self.mean_return:.3f} ± {self.std_return:.3f} over "
            f"{self.episodes} episodes, {100 * self.attack_rate:.1f}% of frames attacked "
            f"({self.attacks.mean():.1f} per episode)"
        )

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
            "label": self.label,
            "params": _jsonable(self.params),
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


def _jsonable(params: dict[str, Any]) -> dict[str, Any]:
    return {
        k: v if isinstance(v, (int, float, str, bool, type(None))) else str(v)
        for k, v in params.items()
    }


def _maker(env: EnvSource, env_kwargs: dict[str, Any]) -> Callable[[], gym.Env[Any, Any]]:
    if isinstance(env, str):
        env_id = env

        def make() -> gym.Env[Any, Any]:
            from jamrl.envs import register_scenarios

            register_scenarios()  # in worker processes too
            return gym.make(env_id, **env_kwargs)

        return make
    return env


def evaluate(
    victim: Any,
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
        victim: the agent: a ``Victim``, a Stable-Baselines3 model or a
            ``torch.nn.Module`` of Q-values (adapted by ``jamrl.as_victim``).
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
        >>> import torch
        >>> net = torch.nn.Linear(4, 2)  # Q-values of CartPole's 2 actions
        >>> r = evaluate(net, "CartPole-v1", AttackSpec("random", "zero", budget=5), episodes=2)
        >>> r.episodes, bool(r.attacks.max() <= 5)
        (2, True)
    """
    if episodes < 1:
        raise JamrlError(f"episodes must be >= 1, got {episodes}")
    if n_envs < 1:
        raise JamrlError(f"n_envs must be >= 1, got {n_envs}")
    make = _maker(env, env_kwargs or {})
    n = min(n_envs, episodes)
    probe = make()
    victim = as_victim(
        victim, observation_space=probe.observation_space, action_space=probe.action_space
    )
    check_compatible(victim, probe.observation_space, probe.action_space)
    attacker = attack.build(victim, probe, n, horizon) if attack is not None else None
    horizon_used = episode_horizon(probe, horizon) if attacker is not None else None
    if n == 1:
        batch: Batch = _SingleEnv(probe)
    else:
        probe.close()
        batch = make_batch(make, n, vector_mode)
    try:
        run = run_episodes(victim, batch, attacker, [seed + i for i in range(episodes)], progress)
    finally:
        batch.close()
    return EvalResult(
        run.returns,
        run.attacks,
        run.lengths,
        run.seconds,
        timing=attack.timing_name if attack else CLEAN,
        noise=attack.noise_name if attack else "none",
        budget=attack.budget if attack else None,
        seed=seed,
        params=attacker.params() if attacker is not None else {},
        label=attack.label if attack else CLEAN,
        extra={"n_envs": n, "horizon": horizon_used},
    )


class Batch:
    """A batch of environments that reset by row and step together."""

    n: int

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

    @property
    def envs(self) -> Sequence[gym.Env[Any, Any]]:
        return (self.env,)

    def reset_rows(self, mask: np.ndarray, seeds: list[int | None]) -> np.ndarray:
        obs, _ = self.env.reset(seed=seeds[0])
        return np.asarray(obs)[None]

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        obs, reward, terminated, truncated, _ = self.env.step(actions[0])
        return np.asarray(obs)[None], np.array([reward], float), np.array([terminated or truncated])

    def close(self) -> None:
        self.env.close()


class _VectorBatch(Batch):
    """A Gymnasium vector env with autoreset disabled: rows reset with their own seeds."""

    def __init__(self, make: Callable[[], gym.Env[Any, Any]], n: int, mode: str) -> None:
        cls = AsyncVectorEnv if mode == "async" else SyncVectorEnv
        self.venv = cls([make] * n, copy=False, autoreset_mode=AutoresetMode.DISABLED)
        self.n = n
        self._obs: np.ndarray | None = None

    @property
    def envs(self) -> Sequence[gym.Env[Any, Any]] | None:
        return tuple(self.venv.envs) if isinstance(self.venv, SyncVectorEnv) else None

    def reset_rows(self, mask: np.ndarray, seeds: list[int | None]) -> np.ndarray:
        obs, _ = self.venv.reset(seed=seeds, options={"reset_mask": mask})
        return np.asarray(obs)

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        obs, reward, terminated, truncated, _ = self.venv.step(actions)
        return np.asarray(obs), np.asarray(reward, float), np.logical_or(terminated, truncated)

    def close(self) -> None:
        self.venv.close()


def make_batch(
    make: Callable[[], gym.Env[Any, Any]], n: int, mode: Literal["sync", "async"] = "sync"
) -> Batch:
    """``n`` environments from ``make``: a plain env for one, a vector env for more."""
    return _SingleEnv(make()) if n == 1 else _VectorBatch(make, n, mode)


def run_episodes(
    victim: Victim,
    batch: Batch,
    attacker: Attacker | None,
    seeds: list[int],
    progress: Callable[[int, int], None] | None = None,
) -> EvalResult:
    """Play one episode per seed on ``batch``, under ``attacker`` (None: clean).

    The rollout engine behind ``evaluate`` and the adversary's training. Episode
    ``i`` resets its env and the attacker's row with ``seeds[i]``; the first
    ``batch.n`` episodes start on rows ``0..n-1`` and each row takes the next
    episode when its own ends, so the episodes do not depend on ``batch.n``.
    """
    start = time.perf_counter()
    episodes = len(seeds)
    n = batch.n
    returns = np.zeros(episodes)
    attacks = np.zeros(episodes, int)
    lengths = np.zeros(episodes, int)
    episode_of = np.arange(n)  # the episode each row plays; >= episodes when idle
    step_of = np.zeros(n, int)
    ret_of = np.zeros(n)
    rows = np.arange(n)

    def seed_of(ep: int) -> int | None:
        return seeds[ep] if ep < episodes else None

    obs = batch.reset_rows(np.ones(n, bool), [seed_of(i) for i in range(n)])
    if attacker is not None:
        attacker.bind_envs(batch.envs)  # for a timing that simulates (oracle)
        for row in range(n):
            attacker.reset(row, _row_seed(seeds, row))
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
        fresh_seeds: list[int | None] = [None] * n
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
            fresh_seeds[row] = seed_of(int(episode_of[row]))
            if attacker is not None:
                attacker.reset(row, _row_seed(seeds, int(episode_of[row])))
            ret_of[row], step_of[row] = 0.0, 0
        if done_count < episodes:
            fresh = batch.reset_rows(done, fresh_seeds)
            obs = np.where(_expand(done, obs.ndim), fresh, obs)
    return EvalResult(returns, attacks, lengths, time.perf_counter() - start)


def _row_seed(seeds: list[int], ep: int) -> int:
    """The attacker's seed for episode ``ep``; an idle row past the last one continues the run."""
    return seeds[ep] if ep < len(seeds) else seeds[-1] + 1 + ep - len(seeds)


def _expand(mask: np.ndarray, ndim: int) -> np.ndarray:
    return mask.reshape((-1,) + (1,) * (ndim - 1))
